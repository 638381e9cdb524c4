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

Two forms (:func:`looped_form` picks one by the largest order):

* **unrolled** (small orders, the shading path): the row body is straight-line
  code as above. LLVM's compile time grows faster than its size (register
  allocation over thousands of values live across the row), so at n = 64 it
  takes minutes;
* **looped** (large orders): the row body is itself made of loops whose bodies do
  not grow with n², so the kernel stays a few thousand ops: the θ stage loops
  over m (the l sums unrolled, ``C_l^m`` gathered from the float64
  :func:`mi_shprod.sh.legendre_table`, the coefficients from the inputs packed
  into one array per input by :func:`_pack`), the full φ orbits loop over j
  (``cos/sin mφ_j`` gathered from a table), and the p > 1 analysis loops over m.
  Values passed between these loops (s_m of the row pair, the analysis sums S_m,
  the p² outputs) sit in Dr.Jit local buffers (``dr.alloc_local``) instead of
  registers. It compiles in seconds at n = 64 but runs several times slower
  than the unrolled form at the same order (gathers and buffer accesses instead
  of literal constants and registers). Both compute the same grid sums; the
  looped one's ``C_l^m`` are float64 values rounded once, the unrolled one's a
  float-precision recurrence.

Derivatives: :mod:`mi_shprod.kernel_ad`, a custom op whose derivatives are this
kernel again (Dr.Jit cannot differentiate a symbolic loop in reverse mode).
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from .quadrature import gauss_legendre
from .sh import SQRT2, Y00, legendre_q, legendre_table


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


LOOP_ORDER = 40


def looped_form(nc: int) -> bool:
    """Whether :func:`sphgrid_soa` runs the φ stage of a row as a nested loop over
    the symmetry orbits (True) or unrolled (False), for the largest order ``nc``
    of its inputs and output.

    Rule: looped from ``nc >= LOOP_ORDER``. The unrolled form's compile time
    grows steeply with the order (≈ n² straight-line ops per row, compiled
    super-linearly) while the looped form's stays a few seconds, but the looped
    form runs 6-12 times slower per lane. The threshold is the order from which
    a first call of 2^14 lanes (compile + one run) is about as fast looped as
    unrolled, and faster looped above it; below it (the shading path, n <= 16,
    and shprt's orders up to 32) the kernel is exactly the unrolled one, so
    repeated calls, which find the unrolled kernel in Dr.Jit's disk cache, keep
    its speed. The measured compile and run times behind the threshold are in
    docs/bench/compile_times.md.
    """
    return nc >= LOOP_ORDER


def sphgrid_soa(inputs, p, n_theta, n_phi, Float, bcast=None, dot=None, per_channel=None, looped=None):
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
    looped : None (by :func:`looped_form` of the largest order) or a bool forcing
             the φ stage's form (both give the same sums up to float rounding).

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
    if looped is None:
        looped = looped_form(nc)
    # looped form: the orbits of full size (j = 1 .. J, contiguous) run as a nested
    # loop over j; the smaller ones (j = 0, and j = N_phi/4) stay unrolled
    full = 4 if n_phi % 2 == 0 else 2
    loop_j = [j for j, orb in orbits if len(orb) == full] if looped else []
    lit_orbits = [(j, orb) for j, orb in orbits if not (looped and len(orb) == full)]
    if loop_j:
        assert loop_j == list(range(1, len(loop_j) + 1))
        J, M = len(loop_j), max(nc, p)
        trig_np = np.array([[_trig(n_phi, j, m)[k] for k in (0, 1) for m in range(M)] for j in loop_j])
        trig_table = Float(trig_np.ravel())
        # the orbit's points as offsets of j (same sign pattern for every full orbit)
        h = n_phi // 2
        q_of = [lambda j: j, lambda j: n_phi - j, lambda j: h - j, lambda j: h + j][:full]
        orb1 = dict(orbits)[1]
        assert [q for q, *_ in orb1] == [f(1) for f in q_of]
        loop_orb = [(k,) + tuple(t[1:]) for k, t in enumerate(orb1)]

    def theta_stage(f, Cl):
        """s_m at rows a and b of one input (even/odd l+m split)."""
        n = int(round(math.sqrt(len(f))))
        sa, sb = {}, {}
        for m in range(-(n - 1), n):
            _theta_m(f, n, m, Cl, zero, sa, sb)
        return n, sa, sb

    BUF = {}
    if looped:
        all_in = list(inputs) + list(per_channel or [])
        all_n = [int(round(math.sqrt(len(f)))) for f in all_in]
        W = max([1] + [dr.width(v) for fs in all_in for v in fs if not _is_lit(v)])
        lane = dr.arange(UInt32, W)
        packed = [_pack(f, W, Float, UInt32) for f in all_in]
        # C_l^m of the row pairs' first rows, [R, nc, nc] (float64 host table)
        Ctab = Float(np.ascontiguousarray(legendre_table(nc, np.ascontiguousarray(T[:, 0]).tobytes())).ravel())
        s_off = {}
        for i, n in enumerate(all_n):
            for row in (0, 1):
                for m in range(1 - n, n):
                    s_off[(i, row, m)] = len(s_off)
        # local (per-lane scratch) buffers: s_m of the row pair, the analysis sums
        # S_m of the row pair, the p² outputs (p > 1)
        BUF["s"] = dr.alloc_local(Float, len(s_off))
        if not integral:
            BUF["S"] = dr.alloc_local(Float, nchan_acc * 2 * (2 * p - 1))
            BUF["acc"] = dr.alloc_local(Float, nchan_acc * p * p, Float(0.0))

    def loop(state, cond, body, label):
        """dr.while_loop with the local buffers (BUF) carried in its state, as Dr.Jit
        requires for buffers written inside a loop."""
        names = sorted(BUF)
        k = len(state)

        def bd(*st):
            BUF.update(zip(names, st[k:]))
            out = body(*st[:k])
            return (*out, *[BUF[n] for n in names])
        res = dr.while_loop(state=(*state, *[BUF[n] for n in names]), cond=lambda *st: cond(*st[:k]),
                            body=bd, label=label)
        BUF.update(zip(names, res[k:]))
        return res[:k]

    def theta_loop(r, zr):
        """The θ stage of every input (looped form): a loop over m, the l sums
        unrolled, C_l^m gathered from ``Ctab`` and the coefficients from the packed
        inputs (zero where l < m); writes s_{±m} of rows a and b into ``BUF['s']``.
        The even/odd split is by the parity of l (E, O): s_m(a) = E + O and
        s_m(b) = (-1)^m (E - O), the same sums as :func:`_theta_m`'s e ± o.
        ``zr``: an opaque 0 added to the buffer indices (a variable index keeps LLVM
        from promoting the buffer to registers)."""
        def body(m):
            mo = (m & 1) == 1
            cb = r * (nc * nc) + m
            C = [dr.gather(Float, Ctab, cb + l * nc, m <= l) for l in range(nc)]
            for i, n in enumerate(all_n):
                for sg in (1, -1):
                    E = O = zero
                    for l in range(n):
                        act = m <= l
                        f = dr.gather(Float, packed[i], ((l * l + l) * W + lane) + (m * W if sg > 0 else -(m * W)), act)
                        if l % 2:
                            O = dr.fma(C[l], f, O)
                        else:
                            E = dr.fma(C[l], f, E)
                    d = E - O
                    ok = m < n
                    for row, v in ((0, E + O), (1, dr.select(mo, -d, d))):
                        o0 = s_off[(i, row, 0)]
                        BUF["s"].write(v, zr + (o0 + m if sg > 0 else o0 - m), ok)
            return (m + 1,)
        loop((UInt32(0),), lambda m: m < nc, body, "mi_shprod_sphgrid_theta")

    def s_maps(base):
        """S_in, S_ch of the looped form: views of ``BUF['s']`` at index offset ``base``."""
        S = [(n, _LocalMap(BUF, "s", base, {m: s_off[(i, 0, m)] for m in range(1 - n, n)}),
              _LocalMap(BUF, "s", base, {m: s_off[(i, 1, m)] for m in range(1 - n, n)}))
             for i, n in enumerate(all_n)]
        return S[:len(inputs)], (S[len(inputs):] if per_channel is not None else None)

    def sacc_maps(base):
        """Sacc of the looped form (p > 1): views of the local buffer ``BUF['S']``."""
        return [[_LocalMap(BUF, "S", base, {m: ((c * 2 + row) * (2 * p - 1) + m + p - 1) for m in range(1 - p, p)})
                 for row in (0, 1)] for c in range(nchan_acc)]

    def analysis_loop(r, wa, wb, zr):
        """Step 3 for p > 1 (looped form): a loop over m, the l terms unrolled,
        accumulating into ``BUF['acc']`` (the p² outputs: no registers across rows)."""
        wqa, wqb = wa * qw, wb * qw

        def body(m):
            mo = (m & 1) == 1
            cb = r * (nc * nc) + m
            C = [dr.gather(Float, Ctab, cb + l * nc, m <= l) for l in range(p)]
            for c in range(nchan_acc):
                for sg in (1, -1):
                    so = [zr + ((c * 2 + row) * (2 * p - 1) + p - 1) + (m if sg > 0 else -m) for row in (0, 1)]
                    sa, sb = BUF["S"].read(so[0]), BUF["S"].read(so[1])
                    Pm, Mm = wqa * sa + wqb * sb, wqa * sa - wqb * sb
                    Xe, Xo = dr.select(mo, Mm, Pm), dr.select(mo, Pm, Mm)   # even / odd l
                    for l in range(p):
                        act = (m <= l) if sg > 0 else ((m <= l) & (m > 0))
                        k = zr + ((c * p * p + l * l + l) + (m if sg > 0 else -m))
                        acc_l = BUF["acc"].read(k, act)
                        BUF["acc"].write(dr.fma(C[l], Xo if l % 2 else Xe, acc_l), k, act)
            return (m + 1,)
        loop((UInt32(0),), lambda m: m < p, body, "mi_shprod_sphgrid_analysis")

    def multiply_in(G, S, trig, orb):
        for n, sa, sb in S:
            for row, sv in ((0, sa), (1, sb)):
                for q, v in _synth_orbit(sv, n, trig, orb, zero).items():
                    G[row][q] = v if q not in G[row] else G[row][q] * v
        return G

    def orbit(r, S_in, S_ch, trig, orb, col, row_sum, Sacc):
        """One orbit: synthesize every input at its points, multiply, fold into the
        row sums (p = 1) or the analysis sums S_m. ``trig(m)``: (√2 cos mφ_j,
        √2 sin mφ_j); ``col(key)``: the grid column of the orbit point ``key``."""
        G = multiply_in([{}, {}], S_in, trig, orb)
        for c in range(nchan_acc):
            Gc = G if S_ch is None else multiply_in([dict(G[0]), dict(G[1])], [S_ch[c]], trig, orb)
            for row in (0, 1):
                g = Gc[row] or {q: Float(1.0) for q, *_ in orb}
                if bcast is not None:
                    off = 4 + (c * 2 + row) * n_phi
                    g = {q: v * const(r, off + col(q)) for q, v in g.items()}
                if integral:
                    tot = _tree_sum(list(g.values()))
                    rs = row_sum[c][row]
                    row_sum[c][row] = tot if rs is None else rs + tot
                else:
                    _analyse_orbit(g, p, trig, orb, Sacc[c][row])

    def orbit_loop(r, row_sum, zr):
        """The full orbits j = 1 .. J as a symbolic loop (the looped form): the s_m
        are read from ``BUF['s']`` and the analysis sums S_m accumulated in
        ``BUF['S']`` at an index offset ``zj`` (an opaque 0, updated in the loop so that LLVM neither
        hoists the reads out of it nor promotes the buffers to registers)."""
        keys = [(c, row) for c in range(nchan_acc) for row in (0, 1)]

        def body(jj, zj, *flat):
            rs = [[None, None] for _ in range(nchan_acc)]
            for i, v in enumerate(flat):
                rs[keys[i][0]][keys[i][1]] = v
            base = (jj - 1) * (2 * M)

            def trig(m):
                return dr.gather(Float, trig_table, base + m), dr.gather(Float, trig_table, base + M + m)
            S_in, S_ch = s_maps(zj)
            orbit(r, S_in, S_ch, trig, loop_orb, lambda k: q_of[k](jj), rs, None if integral else sacc_maps(zj))
            return (jj + 1, zj + (jj >> 31), *([rs[c][row] for c, row in keys] if integral else []))

        st = [row_sum[c][row] for c, row in keys] if integral else []
        res = loop((UInt32(1), zr, *st), lambda jj, *_: jj <= J, body, "mi_shprod_sphgrid_phi")
        if integral:
            for i, (c, row) in enumerate(keys):
                row_sum[c][row] = res[2 + i]
        return row_sum

    def row_body(r, acc, zr):
        x, sn, wa, wb = const(r, 0), const(r, 1), const(r, 2), const(r, 3)
        # 1. θ stage: s_m at rows a and b for every input (even/odd l+m split)
        if looped:
            theta_loop(r, zr)
            S_in, S_ch = s_maps(zr)
        else:
            Cl = legendre_q(nc, x, sn)   # C_l^m(θ_r) by the recurrence of mi_shprod.sh
            S_in = [theta_stage(f, Cl) for f in inputs]
            S_ch = [theta_stage(f, Cl) for f in per_channel] if per_channel is not None else None

        # 2. φ stage, one symmetry orbit at a time: synthesize every input at the
        #    orbit's points, multiply, and fold straight into the analysis sums.
        #    Unrolled form: every orbit with literal cos/sin mφ_j. Looped form: the
        #    small orbits (j = 0, N_phi/4) so, then the full ones as a nested loop.
        row_sum = [[None, None] for _ in range(nchan_acc)]
        Sacc = [[{}, {}] for _ in range(nchan_acc)]
        if looped and not integral:
            Sacc = sacc_maps(zr)
            for v in Sacc:
                for mp in v:
                    mp.fill(zero)
        for j, orb in lit_orbits:
            orbit(r, S_in, S_ch, lambda m, j=j: _trig(n_phi, j, m), orb, lambda q: q, row_sum, Sacc)
        if loop_j:
            row_sum = orbit_loop(r, row_sum, zr)

        # 3. θ analysis: accumulate ω_i C_l^m(θ_i) S_m(θ_i) into the outputs
        if looped and not integral:
            analysis_loop(r, wa, wb, zr)
            return acc
        out = []
        for c in range(nchan_acc):
            a = acc[c]
            if integral:
                out.append([_fma(wa * qw, row_sum[c][0], _fma(wb * qw, row_sum[c][1], a[0]))])
                continue
            cur = {(c, i): v for i, v in enumerate(a)}
            _analyse_theta(Sacc[c], range(-(p - 1), p), p, Cl, wa * qw, wb * qw, zero, cur, c)
            out.append([cur[(c, i)] for i in range(len(a))])
        return out

    # looped form with p > 1: the outputs accumulate in the local buffer Lacc
    nout = 1 if integral else (0 if looped else p * p)
    acc0 = [[Float(0.0) for _ in range(nout)] for _ in range(nchan_acc)]

    def cond(r, zr, *flat):
        return r < R

    def body(r, zr, *flat):
        acc = [list(flat[c * nout:(c + 1) * nout]) for c in range(nchan_acc)]
        acc = row_body(r, acc, zr)
        # looped form: the buffers' index offset 0 is state with an update Dr.Jit and
        # LLVM cannot see through (r < 2^31), so buffer accesses stay indexed
        return (r + 1, zr + (r >> 31) if looped else zr, *[v for a in acc for v in a])

    res = loop((UInt32(0), UInt32(0), *[v for a in acc0 for v in a]), cond, body, "mi_shprod_sphgrid")
    flat = res[2:]
    acc = [list(flat[c * nout:(c + 1) * nout]) for c in range(nchan_acc)]
    if looped and not integral:
        acc = [[BUF["acc"][c * p * p + i] for i in range(p * p)] for c in range(nchan_acc)]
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


_PACK_CHUNK = 64


def _pack(f, W, Float, UInt32):
    """One input's coefficients as one array, entry i of lane j at ``i * W + j``
    (so that the looped form can gather coefficient (l, m) with a computed index).
    Concatenated in chunks of _PACK_CHUNK: the chunks' copy kernels are all the same
    kernel (compiled once), where one concatenation of n² arrays would be one
    kernel of n² copies (13 s of compilation at n = 64)."""
    import drjit as dr
    cols = [v if (not _is_lit(v) and dr.width(v) == W) else dr.zeros(Float, W) + v for v in f]
    parts = []
    for i in range(0, len(cols), _PACK_CHUNK):
        part = dr.concat(cols[i:i + _PACK_CHUNK])
        dr.eval(part)
        parts.append(part)
    return parts[0] if len(parts) == 1 else dr.concat(parts)


class _LocalMap:
    """A dict-like view of entries of a Dr.Jit local buffer: key -> buf[base + off]
    (``bufs[name]``: looked up at each access, as the loops rebind the buffers)."""

    def __init__(self, bufs, name, base, offsets):
        self.bufs, self.name, self.base, self.offsets = bufs, name, base, offsets

    def __contains__(self, k):
        return k in self.offsets

    def __getitem__(self, k):
        return self.bufs[self.name][self.base + self.offsets[k]]

    def __setitem__(self, k, v):
        self.bufs[self.name][self.base + self.offsets[k]] = v

    def get(self, k, default=None):
        return self[k] if k in self.offsets else default

    def fill(self, v):
        for k in self.offsets:
            self[k] = v


def _theta_m(f, n, m, Cl, zero, sa, sb):
    """s_m at rows a and b of input ``f`` (order n) from ``Cl`` = C_l^|m| of row a:
    the even and odd l + m partial sums e, o give s_m(a) = e + o, s_m(b) = e - o."""
    am = abs(m)
    e = _fma_sum([(Cl[(l, am)], f[l * l + l + m]) for l in range(am, n, 2)], zero)
    od = [(Cl[(l, am)], f[l * l + l + m]) for l in range(am + 1, n, 2)]
    if od:
        o = _fma_sum(od, zero)
        sa[m], sb[m] = e + o, e - o
    else:
        sa[m] = sb[m] = e


def _analyse_theta(S, ms, p, Cl, wqa, wqb, zero, cur, c):
    """cur[(c, l² + l + m)] += C_l^|m| (ω_a S_m(a) ± ω_b S_m(b)) (× 2π/N_phi in wqa,
    wqb) for m in ``ms``, l < p: the sign is + for even l + m (P_l^m(-x) symmetry)."""
    Sa, Sb = S
    for m in ms:
        am = abs(m)
        sa_m, sb_m = Sa.get(m, zero), Sb.get(m, zero)
        Pm = wqa * sa_m + wqb * sb_m
        Mm = wqa * sa_m - wqb * sb_m
        for l in range(am, p):
            i = (c, l * l + l + m)
            cur[i] = _fma(Cl[(l, am)], Pm if (l + am) % 2 == 0 else Mm, cur[i])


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


def _nz(c):
    """False for a literal zero constant (its term is dropped), True otherwise."""
    return not _is_lit(c) or c != 0.0


def _synth_orbit(s, n, trig, orb, zero):
    """Values F(φ_q) = s_0 + √2 Σ_{m>0} (s_m cos mφ_q + s_-m sin mφ_q) at the points
    q of one symmetry orbit, from one evaluation at φ_j split by the parity of m.
    ``trig(m)`` = (√2 cos mφ_j, √2 sin mφ_j): literals (:func:`_trig`) or gathered."""
    parts = []
    for par in (0, 1):
        A = s[0] if par == 0 else None
        B = None
        for m in range(2 - par if par == 0 else 1, n, 2):
            c, sn = trig(m)
            if _nz(c):
                A = c * s[m] if A is None else _fma(c, s[m], A)
            if _nz(sn):
                B = sn * s[-m] if B is None else _fma(sn, s[-m], B)
        parts.append((A, B))
    (Ae, Be), (Ao, Bo) = parts
    out = {}
    for q, ce, co, se, so in orb:
        v = _lin([(ce, Ae), (co, Ao), (se, Be), (so, Bo)])
        out[q] = v if v is not None else zero
    return out


def _analyse_orbit(g, p, trig, orb, S):
    """Accumulate S_m += Σ_{q in orbit} g_q R_m(φ_q) for |m| < p (no 2π/N_phi);
    ``trig`` as in :func:`_synth_orbit` (m = 0 uses the literal 1)."""
    CE, CO, SE, SO = (_lin([(t[k], g[t[0]]) for t in orb]) for k in (1, 2, 3, 4))
    for m in range(0, p):
        c, sn = (1.0, 0.0) if m == 0 else trig(m)
        v = CE if m % 2 == 0 else CO
        if _nz(c) and v is not None:
            S[m] = c * v if m not in S else _fma(c, v, S[m])
        if m:
            v = SE if m % 2 == 0 else SO
            if _nz(sn) and v is not None:
                S[-m] = sn * v if -m not in S else _fma(sn, v, S[-m])
