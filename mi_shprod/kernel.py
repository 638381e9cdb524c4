r"""The vectorized SphGrid product kernel (Dr.Jit, LLVM and CUDA alike).

One lane = one product (e.g. one shading point). Inputs arrive in
structure-of-arrays form: input k is a list of ``n_k**2`` Dr.Jit ``Float``
arrays of width N (or 1). The kernel runs, per lane:

1. forward (Eq. 25) for every input on the rows of the grid,
2. the point-wise product (Eq. 39), times a precomputed *broadcast* table (the
   product of all inputs shared by every lane, e.g. lighting: computed once on
   the host, in float64, never per lane),
3. the inverse (Eq. 37) to order p, accumulated over rows.

Structure (what keeps it small and fast):

* a ``dr.while_loop`` over **pairs of θ rows** ``(i, N_theta-1-i)``: Gauss–Legendre
  nodes are symmetric (``x_{N-1-i} = -x_i``) and ``P_l^m(-x) = (-1)^{l+m} P_l^m(x)``,
  so one gathered row of ``C_l^m`` serves both rows, split into even/odd
  ``l+m`` partial sums (half the θ work). The middle row of an odd grid is a
  pair whose second weight is 0.
* per row the constants (``C_l^m(x_i)``, the two row weights, broadcast-table
  rows) are *gathered* from one small table indexed by the loop counter;
* the φ sums are unrolled with literal ``cos mφ_j``/``sin mφ_j`` and use the
  φ symmetry ``φ_{N-j} = -φ_j`` (cos even, sin odd): half the φ work.

Kernel size is ``O(Σ n_k² + N_phi Σ n_k + p²)`` ops (not ``O(t)`` times that), so
the first call compiles quickly up to n = 20 and beyond.

With ``unroll=True`` (used automatically for AD inputs, since reverse-mode AD
through a symbolic loop is not available) the row loop is a Python loop with
literal constants instead.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from .grid import gauss_legendre, azimuth_table
from .sh import legendre_table

SQRT2 = math.sqrt(2.0)


@lru_cache(maxsize=None)
def _row_table(n_theta: int, nc: int) -> np.ndarray:
    """Per row pair r: [w_a, w_b, C_l^m(x_r) for m<=l<nc (l-major)], float64."""
    x, w = gauss_legendre(n_theta)
    R = (n_theta + 1) // 2
    C = legendre_table(nc, np.ascontiguousarray(x).tobytes())
    cols = [(l, m) for l in range(nc) for m in range(l + 1)]
    T = np.zeros((R, 2 + len(cols)))
    for r in range(R):
        rb = n_theta - 1 - r
        T[r, 0] = w[r]
        T[r, 1] = w[rb] if rb != r else 0.0
        for c, (l, m) in enumerate(cols):
            T[r, 2 + c] = C[r, l, m]
    T.setflags(write=False)
    return T


def _lm_col(l, m):
    return 2 + l * (l + 1) // 2 + m


@lru_cache(maxsize=None)
def _phi_consts(n_phi: int, nmax: int):
    """cos(m φ_j), sin(m φ_j) for j in the half grid, m < nmax (Python floats)."""
    half = n_phi // 2  # j = 1..half pair with n_phi - j (j == n_phi - j when even and j == half)
    cos = [[math.cos(2 * math.pi * j * m / n_phi) for m in range(nmax)] for j in range(half + 1)]
    sin = [[math.sin(2 * math.pi * j * m / n_phi) for m in range(nmax)] for j in range(half + 1)]
    return half, cos, sin


def _is_lit(v):
    return isinstance(v, float)


def _fma_sum(terms, zero):
    """Σ a*b over (a, b) pairs, dropping exact-zero literal coefficients."""
    acc = None
    for a, b in terms:
        if _is_lit(a) and a == 0.0:
            continue
        acc = a * b if acc is None else _fma(a, b, acc)
    return zero if acc is None else acc


def _fma(a, b, c):
    import drjit as dr
    if _is_lit(a) and _is_lit(b):
        return a * b + c
    return dr.fma(a, b, c)


def sphgrid_soa(inputs, p, n_theta, n_phi, Float, bcast=None, unroll=False):
    """Order-p SH coefficients of the product of the ``inputs`` on an
    ``n_theta × n_phi`` grid.

    Parameters
    ----------
    inputs : list of lists of Float — lane inputs (input k: n_k² Floats).
    p      : output order (p = 1: returns the *integral* ∫ΠF dΩ, not g_0).
    Float  : the Dr.Jit Float type (backend and precision) to compute in.
    bcast  : None or float64 array [C, n_theta, n_phi] of the product of the
             broadcast inputs' grid values, one table per output channel.
    Returns a list over channels C (1 without bcast) of lists of p² Floats
    (p = 1: of one Float, the integral).
    """
    import drjit as dr
    UInt32 = dr.uint32_array_t(Float)
    orders = [int(round(math.sqrt(len(f)))) for f in inputs]
    nc = max(orders + [p])
    T = _row_table(n_theta, nc)
    R = T.shape[0]
    half, cosv, sinv = _phi_consts(n_phi, max(nc, 1) + 1)
    C = 1 if bcast is None else bcast.shape[0]
    qw = 2 * math.pi / n_phi
    integral = p == 1

    # broadcast table rows: for row pair r, [row a (n_phi), row b (n_phi)] per channel
    if bcast is not None:
        B = np.zeros((R, C, 2, n_phi))
        for r in range(R):
            B[r, :, 0] = bcast[:, r]
            B[r, :, 1] = bcast[:, n_theta - 1 - r]
        B = B.reshape(R, -1)
        T = np.concatenate([T, B], axis=1)
    stride = T.shape[1]
    boff = stride - (C * 2 * n_phi if bcast is not None else 0)

    if not unroll:
        table = Float(np.ascontiguousarray(T, dtype=np.float64).ravel())
        def const(r, c):
            return dr.gather(Float, table, r * stride + c)
    else:
        def const(r, c):
            return float(T[r, c])

    zero = Float(0.0)

    def row_body(r, acc):
        wa, wb = const(r, 0), const(r, 1)
        Cget = {}
        def Cl(l, m):
            k = (l, m)
            if k not in Cget:
                Cget[k] = const(r, _lm_col(l, m))
            return Cget[k]
        # product over inputs of grid values at rows a and b: lists over j
        Ga = Gb = None
        for f in inputs:
            n = int(round(math.sqrt(len(f))))
            # s_m at rows a, b for m in [-(n-1), n-1]
            sa, sb = {}, {}
            for m in range(-(n - 1), n):
                am = abs(m)
                ev = [(Cl(l, am), f[l * l + l + m]) for l in range(am, n) if (l + am) % 2 == 0]
                od = [(Cl(l, am), f[l * l + l + m]) for l in range(am, n) if (l + am) % 2 == 1]
                e = _fma_sum(ev, zero)
                o = _fma_sum(od, zero) if od else None
                sa[m] = e if o is None else e + o
                sb[m] = e if o is None else e - o
            Fa, Fb = _synth(sa, n, n_phi, half, cosv, sinv, zero), _synth(sb, n, n_phi, half, cosv, sinv, zero)
            Ga = Fa if Ga is None else [x * y for x, y in zip(Ga, Fa)]
            Gb = Fb if Gb is None else [x * y for x, y in zip(Gb, Fb)]
        if Ga is None:
            Ga = [Float(1.0)] * n_phi
            Gb = [Float(1.0)] * n_phi
        out = []
        for c in range(C):
            if bcast is not None:
                o0 = boff + c * 2 * n_phi
                ga = [Ga[j] * const(r, o0 + j) for j in range(n_phi)]
                gb = [Gb[j] * const(r, o0 + n_phi + j) for j in range(n_phi)]
            else:
                ga, gb = Ga, Gb
            a = acc[c]
            if integral:
                sa0 = _tree_sum(ga)
                sb0 = _tree_sum(gb)
                out.append([_fma(wa * qw, sa0, _fma(wb * qw, sb0, a[0]))])
                continue
            Sa, Sb = _analyse(ga, p, n_phi, half, cosv, sinv), _analyse(gb, p, n_phi, half, cosv, sinv)
            new = list(a)
            for m in range(-(p - 1), p):
                am = abs(m)
                P = wa * Sa[m] + wb * Sb[m]
                M = wa * Sa[m] - wb * Sb[m]
                for l in range(am, p):
                    i = l * l + l + m
                    new[i] = _fma(Cl(l, am), (P if (l + am) % 2 == 0 else M) * qw, new[i])
            out.append(new)
        return out

    nout = 1 if integral else p * p
    acc0 = [[Float(0.0) for _ in range(nout)] for _ in range(C)]
    if unroll:
        acc = acc0
        for r in range(R):
            acc = row_body(r, acc)
    else:
        flat0 = [v for a in acc0 for v in a]

        def cond(r, *flat):
            return r < R

        def body(r, *flat):
            acc = [list(flat[c * nout:(c + 1) * nout]) for c in range(C)]
            acc = row_body(r, acc)
            return (r + 1, *[v for a in acc for v in a])

        res = dr.while_loop(state=(UInt32(0), *flat0), cond=cond, body=body,
                            label="mi_shprod_sphgrid")
        flat = res[1:]
        acc = [list(flat[c * nout:(c + 1) * nout]) for c in range(C)]
    return acc


def _tree_sum(vals):
    vals = list(vals)
    while len(vals) > 1:
        nxt = [vals[i] + vals[i + 1] for i in range(0, len(vals) - 1, 2)]
        if len(vals) % 2:
            nxt.append(vals[-1])
        vals = nxt
    return vals[0]


def _synth(s, n, n_phi, half, cosv, sinv, zero):
    """F(φ_j) = s_0 + √2 Σ_m>0 (s_m cos mφ_j + s_-m sin mφ_j), using φ symmetry."""
    F = [None] * n_phi
    for j in range(half + 1):
        jb = (n_phi - j) % n_phi
        A = s[0]
        Bs = None
        for m in range(1, n):
            c = SQRT2 * cosv[j][m]
            if abs(c) > 1e-15:
                A = _fma(c, s[m], A)
            sn = SQRT2 * sinv[j][m]
            if abs(sn) > 1e-15:
                Bs = sn * s[-m] if Bs is None else _fma(sn, s[-m], Bs)
        if Bs is None:
            F[j] = A
            F[jb] = A
        else:
            F[j] = A + Bs
            F[jb] = A - Bs
    return F


def _analyse(g, p, n_phi, half, cosv, sinv):
    """S_m = Σ_j g_j R_m(φ_j) for |m| < p (without the 2π/N_phi factor)."""
    E, O = {}, {}
    for j in range(half + 1):
        jb = (n_phi - j) % n_phi
        if jb == j:
            E[j] = g[j]
            O[j] = None
        elif j < jb:
            E[j] = g[j] + g[jb]
            O[j] = g[j] - g[jb]
    S = {}
    for m in range(0, p):
        acc = None
        for j, e in E.items():
            c = cosv[j][m] * (SQRT2 if m else 1.0)
            if abs(c) > 1e-15:
                acc = c * e if acc is None else _fma(c, e, acc)
        S[m] = acc if acc is not None else 0.0 * g[0]
        if m:
            acc = None
            for j, o in O.items():
                if o is None:
                    continue
                sn = SQRT2 * sinv[j][m]
                if abs(sn) > 1e-15:
                    acc = sn * o if acc is None else _fma(sn, o, acc)
            S[-m] = acc if acc is not None else 0.0 * g[0]
    return S
