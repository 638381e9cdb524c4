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

Derivatives: :mod:`mi_shprod.kernel_ad`, a custom op whose derivatives are this
kernel again (Dr.Jit cannot differentiate a symbolic loop in reverse mode).
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from .quadrature import gauss_legendre
from .sh import SQRT2, Y00, legendre_q


@lru_cache(maxsize=None)
def _row_table(n_theta: int) -> np.ndarray:
    """Per row pair r: [x_r, sin θ_r, ω_a, ω_b] (float64); ω_b = 0 for the middle row."""
    x, w = gauss_legendre(n_theta)
    R = (n_theta + 1) // 2
    T = np.zeros((R, 4))
    for r in range(R):
        rb = n_theta - 1 - r
        T[r] = x[r], math.sqrt(max(0.0, 1.0 - x[r] ** 2)), w[r], (w[rb] if rb != r else 0.0)
    T.setflags(write=False)
    return T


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


def sphgrid_soa(inputs, p, n_theta, n_phi, Float, bcast=None, dot=None, per_channel=None):
    """SH coefficients of the product of the ``inputs`` on an ``n_theta × n_phi`` grid.

    Parameters
    ----------
    inputs : list of lists of Float — lane inputs (input k: n_k² Floats).
    p      : output order. p = 1 returns the *integral* ∫ΠF dΩ (not g_0).
    Float  : the Dr.Jit Float type (backend and precision) to compute in.
    bcast  : None or float64 [C, n_theta, n_phi]: grid values of the product of
             the broadcast inputs, one table per output channel (gathered per row).
    dot    : None or float64 [C, q²]: instead of returning the order-p result,
             return ``Σ_k dot[c, k] h_k`` per channel c, where ``h`` is the order-q
             (q = p) grid analysis of the lanes' product. With ``dot = b`` the SH
             coefficients of a broadcast factor B this *is* the grid sum
             Σ w H·B = ∫ H B dΩ on this grid, for any grid, because B's grid
             values equal Σ b_k y_k exactly (used for lighting: no per-row table).
    per_channel : None or a list of C lane inputs (with ``dot``): channel c integrates
             the shared inputs' product times its own input (e.g. RGB BRDF lobes
             against one visibility): the shared inputs' θ and φ work is done once.

    Returns a list over channels C of lists of output Floats (p²; one for p = 1
    or with ``dot``).
    """
    import drjit as dr
    UInt32 = dr.uint32_array_t(Float)
    orders = [int(round(math.sqrt(len(f)))) for f in inputs]
    nc = max(orders + [p])
    T = _row_table(n_theta)
    R = T.shape[0]
    C = 1 if bcast is None else bcast.shape[0]
    if dot is not None:
        C = dot.shape[0]
    qw = 2 * math.pi / n_phi
    integral = p == 1
    orbits = _orbits(n_phi)

    if bcast is not None:
        Bt = np.zeros((R, C, 2, n_phi))
        for r in range(R):
            Bt[r, :, 0] = bcast[:, r]
            Bt[r, :, 1] = bcast[:, n_theta - 1 - r]
        T = np.concatenate([T, Bt.reshape(R, -1)], axis=1)
    stride = T.shape[1]

    table = Float(np.ascontiguousarray(T, dtype=np.float64).ravel())

    def const(r, c):
        return dr.gather(Float, table, r * stride + c)

    zero = Float(0.0)
    if per_channel is not None:
        if dot is None or len(per_channel) != C:
            raise ValueError("per_channel: needs dot with one row per channel input")
        nc = max([nc] + [int(round(math.sqrt(len(f)))) for f in per_channel])
    # accumulators are per channel only with bcast or per-channel inputs
    nchan_acc = C if (bcast is not None or per_channel is not None) else 1

    def theta_stage(f, Cl):
        """s_m at rows a and b of one input (even/odd l+m split)."""
        n = int(round(math.sqrt(len(f))))
        sa, sb = {}, {}
        for m in range(-(n - 1), n):
            am = abs(m)
            e = _fma_sum([(Cl[(l, am)], f[l * l + l + m]) for l in range(am, n, 2)], zero)
            od = [(Cl[(l, am)], f[l * l + l + m]) for l in range(am + 1, n, 2)]
            if od:
                o = _fma_sum(od, zero)
                sa[m], sb[m] = e + o, e - o
            else:
                sa[m] = sb[m] = e
        return n, sa, sb

    def multiply_in(G, S, j, orb):
        for n, sa, sb in S:
            for row, sv in ((0, sa), (1, sb)):
                for q, v in _synth_orbit(sv, n, n_phi, j, orb, zero).items():
                    G[row][q] = v if q not in G[row] else G[row][q] * v
        return G

    def row_body(r, acc):
        x, sn, wa, wb = const(r, 0), const(r, 1), const(r, 2), const(r, 3)
        Cl = legendre_q(nc, x, sn)   # C_l^m(θ_r) by the recurrence of mi_shprod.sh
        # 1. θ stage: s_m at rows a and b for every input (even/odd l+m split)
        S_in = [theta_stage(f, Cl) for f in inputs]
        S_ch = [theta_stage(f, Cl) for f in per_channel] if per_channel is not None else None

        # 2. φ stage, one symmetry orbit at a time: synthesize every input at the
        #    orbit's points, multiply, and fold straight into the analysis sums.
        row_sum = [[None, None] for _ in range(nchan_acc)]
        Sacc = [[{}, {}] for _ in range(nchan_acc)]
        for j, orb in orbits:
            G = multiply_in([{}, {}], S_in, j, orb)
            for c in range(nchan_acc):
                Gc = G if S_ch is None else multiply_in([dict(G[0]), dict(G[1])], [S_ch[c]], j, orb)
                for row in (0, 1):
                    g = Gc[row] or {q: Float(1.0) for q, *_ in orb}
                    if bcast is not None:
                        off = 4 + (c * 2 + row) * n_phi
                        g = {q: v * const(r, off + q) for q, v in g.items()}
                    if integral:
                        tot = _tree_sum(list(g.values()))
                        rs = row_sum[c][row]
                        row_sum[c][row] = tot if rs is None else rs + tot
                    else:
                        _analyse_orbit(g, p, n_phi, j, orb, Sacc[c][row])

        # 3. θ analysis: accumulate ω_i C_l^m(θ_i) S_m(θ_i) into the outputs
        out = []
        for c in range(nchan_acc):
            a = acc[c]
            if integral:
                out.append([_fma(wa * qw, row_sum[c][0], _fma(wb * qw, row_sum[c][1], a[0]))])
                continue
            Sa, Sb = Sacc[c]
            new = list(a)
            for m in range(-(p - 1), p):
                am = abs(m)
                sa_m, sb_m = Sa.get(m, zero), Sb.get(m, zero)
                Pm = (wa * qw) * sa_m + (wb * qw) * sb_m
                Mm = (wa * qw) * sa_m - (wb * qw) * sb_m
                for l in range(am, p):
                    i = l * l + l + m
                    new[i] = _fma(Cl[(l, am)], Pm if (l + am) % 2 == 0 else Mm, new[i])
            out.append(new)
        return out

    nout = 1 if integral else p * p
    acc0 = [[Float(0.0) for _ in range(nout)] for _ in range(nchan_acc)]

    def cond(r, *flat):
        return r < R

    def body(r, *flat):
        acc = [list(flat[c * nout:(c + 1) * nout]) for c in range(nchan_acc)]
        acc = row_body(r, acc)
        return (r + 1, *[v for a in acc for v in a])

    res = dr.while_loop(state=(UInt32(0), *[v for a in acc0 for v in a]),
                        cond=cond, body=body, label="mi_shprod_sphgrid")
    flat = res[1:]
    acc = [list(flat[c * nout:(c + 1) * nout]) for c in range(nchan_acc)]
    if dot is None:
        return acc
    out = []
    for c in range(C):
        a = acc[c if per_channel is not None else 0]
        h = a if not integral else [a[0] * Y00]
        ops = _opaque_coeffs(Float, dot[c])   # opaque scalars: new lighting reuses the kernel
        terms = [(ops[k], h[k]) for k in range(len(h))]
        out.append([_fma_sum(terms, zero)])
    return out


_OPAQUE = {}


def _opaque_coeffs(Float, coeffs):
    """Kernel variables holding ``coeffs`` (:func:`mi_shprod.forms.kernel_scalars`; cached:
    the same lighting in the next frame uploads nothing)."""
    from .forms import kernel_scalars
    key = (Float, np.asarray(coeffs, dtype=np.float64).tobytes())
    hit = _OPAQUE.get(key)
    if hit is None:
        if len(_OPAQUE) > 64:
            _OPAQUE.clear()
        hit = _OPAQUE[key] = kernel_scalars(Float, coeffs)
    return hit


def _tree_sum(vals):
    vals = list(vals)
    while len(vals) > 1:
        nxt = [vals[i] + vals[i + 1] for i in range(0, len(vals) - 1, 2)]
        if len(vals) % 2:
            nxt.append(vals[-1])
        vals = nxt
    return vals[0]


@lru_cache(maxsize=None)
def _orbits(n_phi: int):
    """φ symmetry classes: [(j, [(q, ce, co, se, so), ...]), ...].

    For a representative φ_j, every grid point φ_q of its orbit satisfies
    cos(mφ_q) = c·cos(mφ_j), sin(mφ_q) = s·sin(mφ_j) with signs (ce, se) for
    even m and (co, so) for odd m: q = -j (mirror), and for even N_phi also
    q = N/2 - j and q = N/2 + j (φ → π ∓ φ). Each point appears in one orbit.
    """
    N = n_phi
    seen, out = set(), []
    h = N // 2
    reps = range(0, (h // 2) + 1) if N % 2 == 0 else range(0, (N - 1) // 2 + 1)
    for j in reps:
        rel = [(j, 1, 1, 1, 1), ((N - j) % N, 1, 1, -1, -1)]
        if N % 2 == 0:
            rel += [((h - j) % N, 1, -1, -1, 1), ((h + j) % N, 1, -1, 1, -1)]
        orb = []
        for q, ce, co, se, so in rel:
            if q in seen:
                continue
            seen.add(q)
            orb.append((q, ce, co, se, so))
        out.append((j, orb))
    assert len(seen) == N
    return tuple(out)


def _lin(terms):
    """Σ sign * value for (sign, value) with sign in {+1, -1} (None values skipped)."""
    acc = None
    for sg, v in terms:
        if v is None:
            continue
        if acc is None:
            acc = v if sg > 0 else -v
        else:
            acc = acc + v if sg > 0 else acc - v
    return acc


@lru_cache(maxsize=None)
def _trig(n_phi: int, j: int, m: int):
    """(√2 cos mφ_j, √2 sin mφ_j), with round-off zeros snapped to 0."""
    c = SQRT2 * math.cos(2 * math.pi * j * m / n_phi)
    s = SQRT2 * math.sin(2 * math.pi * j * m / n_phi)
    return (0.0 if abs(c) < 1e-13 else c), (0.0 if abs(s) < 1e-13 else s)


def _synth_orbit(s, n, n_phi, j, orb, zero):
    """Values F(φ_q) = s_0 + √2 Σ_{m>0} (s_m cos mφ_q + s_-m sin mφ_q) at the points
    q of one symmetry orbit, from one evaluation at φ_j split by the parity of m."""
    parts = []
    for par in (0, 1):
        A = s[0] if par == 0 else None
        B = None
        for m in range(2 - par if par == 0 else 1, n, 2):
            c, sn = _trig(n_phi, j, m)
            if c:
                A = c * s[m] if A is None else _fma(c, s[m], A)
            if sn:
                B = sn * s[-m] if B is None else _fma(sn, s[-m], B)
        parts.append((A, B))
    (Ae, Be), (Ao, Bo) = parts
    out = {}
    for q, ce, co, se, so in orb:
        v = _lin([(ce, Ae), (co, Ao), (se, Be), (so, Bo)])
        out[q] = v if v is not None else zero
    return out


def _analyse_orbit(g, p, n_phi, j, orb, S):
    """Accumulate S_m += Σ_{q in orbit} g_q R_m(φ_q) for |m| < p (no 2π/N_phi)."""
    CE, CO, SE, SO = (_lin([(t[k], g[t[0]]) for t in orb]) for k in (1, 2, 3, 4))
    for m in range(0, p):
        c, sn = _trig(n_phi, j, m)
        if m == 0:
            c = 1.0
        v = CE if m % 2 == 0 else CO
        if c and v is not None:
            S[m] = c * v if m not in S else _fma(c, v, S[m])
        if m:
            v = SE if m % 2 == 0 else SO
            if sn and v is not None:
                S[-m] = sn * v if -m not in S else _fma(sn, v, S[-m])
