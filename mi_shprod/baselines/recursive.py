r"""Traditional SH product baselines: Gaunt-tensor products (Ng et al. 2004) and
the recursive approximation of multiple products (paper Section 3.2, Eq. 13).

Functions
---------
* :func:`gaunt_product` ``(f1, f2, p)``: order-p truncated coefficients of F1·F2,
  ``g_k = Σ_{i,j} G[i,j,k] f1_i f2_j`` with the real Gaunt tensor of
  :mod:`mi_shprod.baselines.gaunt` -- exact for every ``1 <= p <= n1 + n2 - 1``.
* :func:`gaunt_triple_integral` ``(f1, f2, f3)``: ``∫ F1 F2 F3 dΩ =
  Σ G[i,j,k] f1_i f2_j f3_k`` per lane -- exact.
* :func:`recursive_product` ``(*coeffs, p)``: ``(((f1 ⊗ f2) ⊗ f3) ⊗ ...)``,
  truncating every intermediate (approximate for three or more inputs; see its
  docstring for the truncation rule).

Input forms (the same as :mod:`mi_shprod.product`; the Dr.Jit forms are
normalized by :func:`mi_shprod.forms.prepare`)
--------------------------------------------------------------------------
* numpy arrays ``[..., n_i²]`` with broadcasting batch shapes: computed in
  float64 numpy (vectorized over the batch, chunked to bound memory), returns a
  float64 numpy array. NaN/Inf raise ``ValueError``.
* Dr.Jit tensors ``TensorXf``/``TensorXf64`` ``[N, n_i²]`` (``[n_i²]``
  broadcasts): returns the same tensor type.
* structure of arrays: a list/tuple of ``n_i²`` Dr.Jit Floats of width N (width 1
  broadcasts): returns a list of Floats (a single Float for the triple
  integral).
* a 1-D numpy vector ``[n_i²]`` next to Dr.Jit inputs broadcasts to all lanes
  (it becomes width-1 opaque variables, so new values do not recompile kernels).

Backend (LLVM/CUDA) and precision (float32/float64) follow the Dr.Jit inputs;
Gaunt values are float64 constants rounded to the working precision.

Dr.Jit kernels (``kernel=`` keyword)
------------------------------------
``"unrolled"``: a straight-line kernel of FMAs over the sparse tensor, traced
  per call (Python loop at *trace* time only), terms grouped by output index k
  and, inside, by i: ``g_k = Σ_i f1_i · (Σ_j G_ijk f2_j)`` (about one FMA per
  nonzero, Gaunt values as literals). Up to :data:`CHUNK_TERMS` nonzeros the
  outputs stay lazy and fuse into the caller's kernel; beyond that, groups of
  outputs are ``dr.eval``-ed every ~CHUNK_TERMS terms, because LLVM compile
  time grows faster than linearly with kernel size. Compiled kernels are cached
  by Dr.Jit in memory and on disk (``~/.drjit``), so compilation is paid once per
  machine and (orders, precision); later calls only trace and run.
``"loop"``: one small symbolic-loop kernel over ``p²·N`` lanes, ordered as
  (block of :data:`LOOP_BLOCK` lanes, k, lane) so a SIMD packet shares k; each
  lane loops over the nonzeros of its k, gathering the packed (i, j) index, the
  Gaunt value and both coefficients. It compiles in milliseconds for any order
  but is gather-bound (~4 gathers per term and lane); result evaluated. Not
  reverse-mode differentiable (Dr.Jit refuses ``dr.backward`` through this
  loop); the unrolled kernel is, so use ``kernel="unrolled"`` under AD.
``"auto"`` (default): unrolled when the tensor has at most
  :data:`UNROLL_MAX_NNZ` nonzeros (orders up to 10 at p = n), or on LLVM when
  N >= :data:`UNROLL_MIN_LANES` (there the one-time compile is repaid by the
  faster later calls); else loop (small batches of high orders, and CUDA, where
  gathers are cheap and huge kernels compile slowly). Timings of both kernels:
  ``python -m mi_shprod.bench products`` (docs/bench).
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from .gaunt import gaunt_tensor
from ..forms import finish, numpy_inputs, prepare
from ..resolution import check_p
from ..sh import order_of

UNROLL_MAX_NNZ = 65536   # "auto": unrolled kernel up to this many Gaunt nonzeros ...
UNROLL_MIN_LANES = 1 << 16  # ... or, on LLVM, from this many lanes on (see module docstring)
CHUNK_TERMS = 4096       # unrolled kernel: dr.eval a group of outputs every ~this many terms
NUMPY_CHUNK = 1 << 22    # numpy: at most this many (row, nonzero) products in flight
LOOP_BLOCK = 16          # loop kernel: lanes per block sharing k (a power of two >= SIMD width)
KERNELS = ("auto", "unrolled", "loop")


# ----------------------------------------------------------------------------- input handling

def _is_drjit_input(c) -> bool:
    import sys
    dr = sys.modules.get("drjit")
    if dr is None:
        return False
    if dr.is_array_v(c):
        return True
    return isinstance(c, (list, tuple)) and any(dr.is_array_v(v) for v in c)


def _check_kernel(kernel) -> str:
    if kernel not in KERNELS:
        raise ValueError(f"kernel: must be one of {KERNELS}, got {kernel!r}")
    return kernel


def _np_inputs(coeffs, names):
    """Validated float64 arrays, their orders and the broadcast batch shape."""
    arrs, orders, bshape = numpy_inputs(coeffs, names)
    return [a.astype(np.float64, copy=False) for a in arrs], orders, bshape


# ----------------------------------------------------------------------------- numpy kernels

@lru_cache(maxsize=None)
def _segments(n1: int, n2: int, p: int):
    """(starts, ks): start offset of each run of equal k in the (k, i, j)-sorted COO."""
    G = gaunt_tensor(n1, n2, p)
    if G.nnz == 0:  # pragma: no cover
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    starts = np.flatnonzero(np.r_[True, G.k[1:] != G.k[:-1]])
    return starts, G.k[starts]


def _np_product(a: np.ndarray, b: np.ndarray, p: int) -> np.ndarray:
    """float64 numpy Gaunt product of a [..., n1²] and b [..., n2²] -> [bshape, p²]."""
    n1, n2 = order_of(a.shape[-1]), order_of(b.shape[-1])
    G = gaunt_tensor(n1, n2, p)
    bshape = np.broadcast_shapes(a.shape[:-1], b.shape[:-1])
    B = math.prod(bshape)
    a_one = math.prod(a.shape[:-1]) == 1
    b_one = math.prod(b.shape[:-1]) == 1
    if a_one or b_one:
        # one side is a single vector: contract it first into a dense matrix M, then one GEMM
        if a_one:
            M = np.bincount(G.j * (p * p) + G.k, weights=G.val * a.reshape(-1)[G.i],
                            minlength=n2 * n2 * p * p).reshape(n2 * n2, p * p)
            other = np.broadcast_to(b, bshape + (n2 * n2,)).reshape(B, n2 * n2)
        else:
            M = np.bincount(G.i * (p * p) + G.k, weights=G.val * b.reshape(-1)[G.j],
                            minlength=n1 * n1 * p * p).reshape(n1 * n1, p * p)
            other = np.broadcast_to(a, bshape + (n1 * n1,)).reshape(B, n1 * n1)
        return (other @ M).reshape(bshape + (p * p,))
    A2 = np.broadcast_to(a, bshape + (n1 * n1,)).reshape(B, n1 * n1)
    B2 = np.broadcast_to(b, bshape + (n2 * n2,)).reshape(B, n2 * n2)
    out = np.zeros((B, p * p))
    starts, ks = _segments(n1, n2, p)
    rows = max(1, NUMPY_CHUNK // max(G.nnz, 1))
    for r0 in range(0, B, rows):  # chunks of the batch (bounded memory), vectorized inside
        sl = slice(r0, min(B, r0 + rows))
        prod = A2[sl][:, G.i] * (B2[sl][:, G.j] * G.val)
        out[sl][:, ks] = np.add.reduceat(prod, starts, axis=1)
    return out.reshape(bshape + (p * p,))


def _np_dot(g: np.ndarray, f: np.ndarray) -> np.ndarray:
    q = min(g.shape[-1], f.shape[-1])
    return np.einsum("...k,...k->...", g[..., :q], f[..., :q])


# ----------------------------------------------------------------------------- Dr.Jit operands

def _addr_bcast(c, n):
    return c


def _addr_coef_major(N):
    return lambda c, n: c * N + n


def _addr_row_major(nc):
    return lambda c, n: n * nc + c


def _addr_blocked(nc, blk):
    """Layout of the loop kernel's output: lane blocks of ``blk``, coefficient, lane."""
    sh = blk.bit_length() - 1
    return lambda c, n: (n >> sh) * (nc * blk) + c * blk + (n & (blk - 1))


class _Op:
    """A Dr.Jit SH operand of order n over N lanes: columns (list of n² Floats,
    width N or 1) and/or a flat buffer with an address function
    ``addr(c, lane) -> index`` (Python callable on Dr.Jit UInt32 / ints)."""

    def __init__(self, n, Float, N, cols=None, flat=None):
        self.n, self.Float, self.N = n, Float, N
        self._cols = cols
        self._flat = flat  # (buf, addr)

    def cols(self):
        if self._cols is None:
            import drjit as dr
            buf, addr = self._flat
            UInt32 = dr.uint32_array_t(self.Float)
            if addr is _addr_bcast:
                self._cols = [dr.gather(self.Float, buf, UInt32(c)) for c in range(self.n ** 2)]
            else:
                lane = dr.arange(UInt32, self.N)
                self._cols = [dr.gather(self.Float, buf, addr(c, lane)) for c in range(self.n ** 2)]
        return self._cols

    def flat(self):
        if self._flat is None:
            import drjit as dr
            cols, nc = self._cols, self.n ** 2
            widths = {dr.width(v) for v in cols}
            if widths == {1}:
                buf = dr.concat(cols) if nc > 1 else cols[0] + 0.0
                self._flat = (buf, _addr_bcast)
            else:
                N = self.N
                buf = dr.zeros(self.Float, nc * N)
                idx = dr.arange(dr.uint32_array_t(self.Float), N)
                for c, v in enumerate(cols):
                    if dr.width(v) != N:
                        v = v + dr.zeros(self.Float, N)
                    dr.scatter(buf, v, idx + c * N)
                self._flat = (buf, _addr_coef_major(N))
            dr.eval(self._flat[0])
        return self._flat


def _dr_prepare(coeffs, names):
    """forms.prepare + conversion to _Op operands (in argument order)."""
    import drjit as dr
    P = prepare(list(coeffs), names=list(names))
    ops = [None] * len(coeffs)
    for i, cols in P.lane:
        ops[i] = _Op(P.orders[i], P.Float, P.width, cols=list(cols))
        c = coeffs[i]
        if P.kind == "tensor" and len(c.shape) == 2 and c.shape[0] == P.width and type(c.array) is P.Float:
            ops[i]._flat = (c.array, _addr_row_major(P.orders[i] ** 2))  # [N, n²] read as is
    for i, vec in P.bcast:
        # width-1 opaque variables: new lighting values do not change the kernel
        ops[i] = _Op(P.orders[i], P.Float, P.width,
                     cols=[dr.opaque(P.Float, float(v)) for v in np.asarray(vec, np.float64)])
    return P, ops


@lru_cache(maxsize=None)
def _unrolled_plan(n1: int, n2: int, p: int):
    """For every output k: tuple of (i, js, vals) groups (Python lists for fast tracing)."""
    G = gaunt_tensor(n1, n2, p)
    plan = [[] for _ in range(p * p)]
    I, J, K, V = G.i.tolist(), G.j.tolist(), G.k.tolist(), G.val.tolist()
    cur = None
    for i, j, k, v in zip(I, J, K, V):
        if cur is None or cur[0] != k or cur[1] != i:
            cur = (k, i, [], [])
            plan[k].append(cur)
        cur[2].append(j)
        cur[3].append(v)
    return tuple(tuple((i, js, vs) for _, i, js, vs in groups) for groups in plan)


def _product_unrolled(A: _Op, B: _Op, p: int) -> _Op:
    import drjit as dr
    Float = A.Float
    plan = _unrolled_plan(A.n, B.n, p)
    nnz = gaunt_tensor(A.n, B.n, p).nnz
    ca, cb = A.cols(), B.cols()
    chunked = nnz > CHUNK_TERMS
    if chunked:
        # Inputs are read by several kernels: materialize them once, through a copy
        # kernel (x * opaque 1) so they live in Dr.Jit's 64-byte aligned memory.
        # Arrays wrapping numpy memory may be unaligned, which changes the generated
        # IR (load alignment) and hence the kernel hashes: the on-disk kernel cache
        # would then miss in every new process.
        one = dr.opaque(Float, 1.0)
        ca = [v * one for v in ca]
        cb = [v * one for v in cb]
        dr.eval(ca, cb)
    outs, pending, count = [], [], 0
    for groups in plan:
        g = None
        for i, js, vs in groups:
            h = cb[js[0]] * vs[0]
            for j, v in zip(js[1:], vs[1:]):
                h = dr.fma(cb[j], v, h)
            g = ca[i] * h if g is None else dr.fma(ca[i], h, g)
            count += len(js)
        if g is None:  # pragma: no cover - every k < (n1+n2-1)² has terms
            g = Float(0.0)
        outs.append(g)
        if chunked:
            pending.append(g)
            if count >= CHUNK_TERMS:
                dr.eval(pending)
                pending, count = [], 0
    if chunked and pending:
        dr.eval(pending)
    return _Op(p, Float, A.N, cols=outs)


_LOOP_TABLES: dict = {}


def _loop_tables(n1: int, n2: int, p: int, Float):
    """Dr.Jit copies of the COO: packed (i<<16 | j), values, per-k [start, end)."""
    import drjit as dr
    key = (n1, n2, p, Float)
    if key not in _LOOP_TABLES:
        G = gaunt_tensor(n1, n2, p)
        UInt32 = dr.uint32_array_t(Float)
        ks = np.arange(p * p)
        start = np.searchsorted(G.k, ks, side="left").astype(np.uint32)
        end = np.searchsorted(G.k, ks, side="right").astype(np.uint32)
        ij = ((G.i.astype(np.uint64) << 16) | G.j.astype(np.uint64)).astype(np.uint32)
        dtype = np.float64 if dr.type_v(Float) == dr.VarType.Float64 else np.float32
        T = (UInt32(ij), Float(G.val.astype(dtype)), UInt32(start), UInt32(end))
        dr.eval(T)
        _LOOP_TABLES[key] = T
    return _LOOP_TABLES[key]


def _product_loop(A: _Op, B: _Op, p: int) -> _Op:
    import drjit as dr
    Float, N = A.Float, A.N
    UInt32 = dr.uint32_array_t(Float)
    P2, blk = p * p, LOOP_BLOCK
    if blk < 1 or blk & (blk - 1):
        raise ValueError(f"LOOP_BLOCK must be a power of two, got {blk}")
    nb = -(-N // blk)
    if nb * blk * max(P2, A.n ** 2, B.n ** 2) >= 2 ** 32:
        raise ValueError(f"kernel='loop': N = {N} lanes times {max(p, A.n, B.n) ** 2} coefficients "
                         "overflows 32-bit indices; split the batch")
    ij, vals, start, end = _loop_tables(A.n, B.n, p, Float)
    abuf, aaddr = A.flat()
    bbuf, baddr = B.flat()
    # lane = (lane block, k, lane in block): a SIMD packet shares k (uniform trip count)
    # and consecutive packets sweep k over the same lanes (their inputs stay in cache)
    sh = blk.bit_length() - 1
    lane = dr.arange(UInt32, nb * P2 * blk)
    r = lane >> sh
    blk_id = r // P2
    k = r - blk_id * P2
    n = dr.minimum((blk_id << sh) + (lane & (blk - 1)), N - 1)  # padding lanes repeat the last
    t = dr.gather(UInt32, start, k)
    e = dr.gather(UInt32, end, k)

    def cond(t, acc):
        return t < e

    def body(t, acc):
        q = dr.gather(UInt32, ij, t)
        a = dr.gather(Float, abuf, aaddr(q >> 16, n))
        b = dr.gather(Float, bbuf, baddr(q & 0xFFFF, n))
        v = dr.gather(Float, vals, t)
        return t + 1, dr.fma(v * a, b, acc)

    _, acc = dr.while_loop((t, dr.zeros(Float, nb * P2 * blk)), cond, body, label="gaunt_product")
    dr.eval(acc)
    return _Op(p, Float, N, flat=(acc, _addr_blocked(P2, blk)))


def choose_kernel(nnz: int, N: int, Float=None, llvm: bool | None = None) -> str:
    """The ``kernel="auto"`` rule (see the module docstring): ``"unrolled"`` up to
    ``UNROLL_MAX_NNZ`` nonzeros, or on LLVM from ``UNROLL_MIN_LANES`` lanes on, else
    ``"loop"``. The backend comes from ``Float`` or, without one, from ``llvm``."""
    if nnz <= UNROLL_MAX_NNZ:
        return "unrolled"
    if llvm is None:
        import drjit as dr
        llvm = dr.backend_v(Float) == dr.JitBackend.LLVM
    if llvm and N >= UNROLL_MIN_LANES:
        return "unrolled"
    return "loop"


def _dr_product(A: _Op, B: _Op, p: int, kernel: str) -> _Op:
    if kernel == "auto":
        kernel = choose_kernel(gaunt_tensor(A.n, B.n, p).nnz, A.N, A.Float)
    return _product_unrolled(A, B, p) if kernel == "unrolled" else _product_loop(A, B, p)


def _dr_dot(R: _Op, C: _Op):
    import drjit as dr
    q = min(R.n, C.n)
    cr, cc = R.cols(), C.cols()
    s = cr[0] * cc[0]
    for k in range(1, q * q):
        s = dr.fma(cr[k], cc[k], s)
    return s


def _dr_finish(P, R: _Op):
    """Return R in the input form of P (SoA list or tensor [N, p²])."""
    import drjit as dr
    if P.kind == "tensor" and R._cols is None:
        buf, addr = R._flat  # loop kernel layout -> row-major [N, p²] by one gather
        nc, N = R.n ** 2, R.N
        UInt32 = dr.uint32_array_t(R.Float)
        r = dr.arange(UInt32, N * nc)
        row = r // nc
        return P.Tensor(dr.gather(R.Float, buf, addr(r - row * nc, row)), shape=(N, nc))
    return finish(P, R.cols(), R.n ** 2)


def _dr_finish_scalar(P, s):
    import drjit as dr
    if dr.width(s) != P.width:
        s = s + dr.zeros(P.Float, P.width)
    if P.kind == "tensor":
        return P.Tensor(s, shape=(P.width,))
    return s


# ----------------------------------------------------------------------------- public API

def gaunt_product(f1, f2, p, *, kernel: str = "auto"):
    """Order-p truncated SH coefficients of F1·F2 via the real Gaunt tensor.

    ``g_k = Σ_{i,j} G[i,j,k] f1_i f2_j`` for ``k < p²`` (Ng et al. 2004), exact for
    any input orders n1, n2 and ``1 <= p <= n1 + n2 - 1`` (p = 1 gives
    ``g_0 = ⟨f1, f2⟩ / (2√π)``). Input/output forms and ``kernel`` are described
    in the module docstring.
    """
    _check_kernel(kernel)
    names = ("f1", "f2")
    if not any(_is_drjit_input(c) for c in (f1, f2)):
        (a, b), orders, _ = _np_inputs((f1, f2), names)
        p = check_p(p, orders)
        return _np_product(a, b, p)
    P, (A, B) = _dr_prepare((f1, f2), names)
    p = check_p(p, P.orders)
    return _dr_finish(P, _dr_product(A, B, p, kernel))


def gaunt_triple_integral(f1, f2, f3, *, kernel: str = "auto"):
    """``∫ F1 F2 F3 dΩ = Σ_{i,j,k} G[i,j,k] f1_i f2_j f3_k`` per lane (exact).

    Computed as ``⟨f1 ⊗_q f2, f3⟩`` with ``q = min(n3, n1 + n2 - 1)`` (the
    truncation loses nothing: higher bands of either side integrate to zero).
    Returns a numpy array of the batch shape (0-d for three vectors), a tensor
    ``[N]``, or one Float for SoA inputs.
    """
    _check_kernel(kernel)
    names = ("f1", "f2", "f3")
    if not any(_is_drjit_input(c) for c in (f1, f2, f3)):
        (a, b, c), (n1, n2, n3), _ = _np_inputs((f1, f2, f3), names)
        g = _np_product(a, b, min(n3, n1 + n2 - 1))
        return _np_dot(g, c)
    P, (A, B, C) = _dr_prepare((f1, f2, f3), names)
    R = _dr_product(A, B, min(C.n, A.n + B.n - 1), kernel)
    return _dr_finish_scalar(P, _dr_dot(R, C))


def _recursive_orders(orders, p):
    """Truncation order of every fold step (see recursive_product)."""
    Q = max(p, max(orders))
    steps, a = [], orders[0]
    for idx, n in enumerate(orders[1:], start=2):
        q = p if idx == len(orders) else min(Q, a + n - 1)
        steps.append(q)
        a = q
    return steps


def recursive_product(*coeffs, p=None, kernel: str = "auto"):
    """Recursive approximation of the k-multiple product (paper Eq. 13).

    Folds left, ``(((f1 ⊗ f2) ⊗ f3) ⊗ ... ⊗ fk)``, each ``⊗`` a Gaunt product
    whose output is truncated.

    **Truncation rule.** With ``Q = max(p, n_1, ..., n_k)``:

    * every intermediate ``f1 ⊗ ... ⊗ f_j`` (j < k) is truncated to order
      ``min(Q, a + n_j - 1)``, where ``a`` is the order of the previous
      intermediate (``a + n_j - 1`` is the full order of that step, so the
      ``min`` only avoids padding with zeros);
    * the last step is truncated to ``p``.

    Hence all inputs n_i = n with p = n reduce to the classical "truncate to n
    after every step"; mixed orders behave like padding every input to the
    highest order and applying the classical scheme, and ``p`` larger than
    every n_i keeps intermediates at order p (``p = n_G`` is exact). With two
    inputs this is exactly :func:`gaunt_product`.

    ``p`` (keyword only) defaults to ``max(n_i)``; it must lie in
    ``[1, n_G = Σ n_i - k + 1]``. Input forms and ``kernel`` as in the module
    docstring; one input returns its first ``p²`` coefficients.
    """
    _check_kernel(kernel)
    if len(coeffs) == 0:
        raise ValueError("coeffs: recursive_product needs at least one SH coefficient input")
    names = tuple(f"coeffs[{i}]" for i in range(len(coeffs)))
    if not any(_is_drjit_input(c) for c in coeffs):
        arrs, orders, bshape = _np_inputs(coeffs, names)
        p = check_p(max(orders) if p is None else p, orders)
        acc = arrs[0]
        for b, q in zip(arrs[1:], _recursive_orders(orders, p)):
            acc = _np_product(acc, b, q)
        if len(arrs) == 1:
            acc = acc[..., :p * p]
        return np.array(np.broadcast_to(acc, bshape + (p * p,)), dtype=np.float64)
    P, ops = _dr_prepare(coeffs, names)
    p = check_p(max(P.orders) if p is None else p, P.orders)
    acc = ops[0]
    for b, q in zip(ops[1:], _recursive_orders(P.orders, p)):
        acc = _dr_product(acc, b, q, kernel)
    if len(ops) == 1:
        acc = _Op(p, acc.Float, acc.N, cols=acc.cols()[:p * p])
    return _dr_finish(P, acc)
