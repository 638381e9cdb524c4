r"""A plain numpy (BLAS-backed) batched SphGrid product: the same separable math
as :mod:`mi_shprod.kernel`, expressed as matrix products over the batch.

Per chunk of ``N`` lanes (one lane = one product) and input ``k`` of order n:

1. θ stage of the forward conversion (Eq. 25), one GEMM per azimuthal order m:
   ``s_m[N, N_theta] = X[:, l >= |m|] @ C_m[n - |m|, N_theta]`` where ``X`` holds
   the input coefficients regrouped by m (a single column permutation) and
   ``C_m[l, i] = C_l^|m|(θ_i)``; the results fill ``S[2n-1, N·N_theta]``;
2. φ stage, one GEMM: ``F[N_phi, N·N_theta] = R[N_phi, 2n-1] @ S``;
3. point-wise product of the k grids (in place);
4. inverse (Eq. 37), φ stage one GEMM ``T[2p-1, N·N_theta] = (2π/N_phi) R_p^T @ G``,
   θ stage one GEMM per m: ``g[:, l >= |m|] = T_m[N, N_theta] @ (ω C_m^T)``.

No parity/φ symmetry is used (plain dense matmuls). Everything runs in the
working precision (float32 when all inputs are float32, else float64; tables
are computed in float64 and rounded once).

Chunking and threads: lanes are processed in chunks whose temporaries stay
below ``max_bytes`` (hard limit, 256 MB by default); the default chunk aims at
:data:`TARGET_BYTES` (4 MiB) of temporaries, which keeps the grids in the
CPU's L2/L3 cache. With ``threads > 1`` the chunks are distributed over a pool of
Python threads (numpy releases the GIL inside BLAS and element-wise ops); BLAS
itself is then limited to one thread per worker through ``threadpoolctl``
when it is installed (small GEMMs parallelize poorly inside BLAS). With
``threads=None`` (default) chunks run sequentially and BLAS uses whatever
thread count it is configured with.

Functions: :func:`np_product` and :func:`np_product_integral` (numpy inputs
``[N, n_i²]``, or ``[n_i²]`` vectors broadcast to every lane), and
:func:`np_flops` (floating-point operations per lane of this implementation).
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from ..quadrature import gauss_legendre, azimuth_table
from ..resolution import check_p, exact_resolution, grid_shape
from ..sh import SQRT4PI, legendre_table, order_of

MAX_BYTES = 256 << 20      # hard limit on the temporaries of one chunk
TARGET_BYTES = 4 << 20     # default chunk: temporaries about this size (cache friendly)


def _m_perm(n: int):
    """(perm, offsets): flat SH indices regrouped by m = -(n-1)..n-1 (each group l = |m|..n-1)."""
    perm, offs = [], [0]
    for m in range(-(n - 1), n):
        perm += [l * l + l + m for l in range(abs(m), n)]
        offs.append(len(perm))
    return np.array(perm, dtype=np.int64), tuple(offs)


@lru_cache(maxsize=None)
def _forward_tables(n: int, n_theta: int, n_phi: int, dtype: str):
    """perm, offsets, [C_m [n-|m|, N_theta]] over m, R [N_phi, 2n-1] in ``dtype``."""
    x, _ = gauss_legendre(n_theta)
    C = legendre_table(n, np.ascontiguousarray(x).tobytes())   # [Nθ, l, |m|]
    perm, offs = _m_perm(n)
    Cm = tuple(np.ascontiguousarray(C[:, abs(m):, abs(m)].T, dtype=dtype) for m in range(-(n - 1), n))
    R = np.ascontiguousarray(azimuth_table(n_phi, n), dtype=dtype)
    return perm, offs, Cm, R


@lru_cache(maxsize=None)
def _inverse_tables(p: int, n_theta: int, n_phi: int, dtype: str):
    """perm, offsets, RpT [2p-1, N_phi] (times 2π/N_phi), [ω C_m^T [N_theta, p-|m|]] over m."""
    x, w = gauss_legendre(n_theta)
    C = legendre_table(p, np.ascontiguousarray(x).tobytes())
    perm, offs = _m_perm(p)
    WC = tuple(np.ascontiguousarray(w[:, None] * C[:, abs(m):, abs(m)], dtype=dtype)
               for m in range(-(p - 1), p))
    RpT = np.ascontiguousarray(azimuth_table(n_phi, p).T * (2.0 * math.pi / n_phi), dtype=dtype)
    return perm, offs, RpT, WC


def _prepare(coeffs, dtype):
    if len(coeffs) == 0:
        raise ValueError("coeffs: need at least one SH coefficient input")
    arrs = []
    for i, c in enumerate(coeffs):
        a = np.asarray(c)
        if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
            raise TypeError(f"coeffs[{i}]: expected real numbers, got dtype {a.dtype}")
        if a.ndim not in (1, 2):
            raise ValueError(f"coeffs[{i}]: expected an array [N, n²] or [n²], got shape {a.shape}")
        arrs.append(a)
    orders = [order_of(a.shape[-1], f"coeffs[{i}]") for i, a in enumerate(arrs)]
    Ns = {a.shape[0] for a in arrs if a.ndim == 2}
    if len(Ns) > 1:
        raise ValueError(f"coeffs: batch sizes {sorted(Ns)} differ (each input must be [N, n²] or [n²])")
    N = Ns.pop() if Ns else 1
    if dtype is None:
        dtype = np.float32 if all(a.dtype == np.float32 for a in arrs) else np.float64
    dtype = np.dtype(dtype)
    if dtype not in (np.float32, np.float64):
        raise TypeError(f"dtype: must be float32 or float64, got {dtype}")
    arrs = [np.broadcast_to(a.astype(dtype, copy=False).reshape(-1, a.shape[-1]), (N, a.shape[-1]))
            for a in arrs]
    return arrs, orders, N, dtype


def chunk_bytes_per_lane(orders, p, n_theta, n_phi, itemsize) -> int:
    """Bytes of temporaries per lane in one chunk (two grids, S/T, gathered inputs, output)."""
    nmax = max(list(orders) + [p])
    return itemsize * (2 * n_theta * n_phi + (2 * nmax - 1) * n_theta * 2
                       + nmax * nmax * 2 + p * p * 2)


def default_chunk(orders, p, n_theta, n_phi, itemsize, max_bytes=MAX_BYTES,
                  target_bytes=TARGET_BYTES) -> int:
    """Lanes per chunk: temporaries about ``min(target_bytes, max_bytes)``, at least 64 lanes
    (fewer only when ``max_bytes`` requires it)."""
    per_lane = chunk_bytes_per_lane(orders, p, n_theta, n_phi, itemsize)
    hard = max(1, int(max_bytes // per_lane))
    return max(1, min(hard, max(64, int(min(target_bytes, max_bytes) // per_lane))))


def _forward(X, n, n_theta, n_phi, dtype, out=None):
    """Grid values [N_phi, N·N_theta] of one input chunk X [N, n²]."""
    perm, offs, Cm, R = _forward_tables(n, n_theta, n_phi, dtype.str)
    N = X.shape[0]
    Xp = X[:, perm]                                   # one gather: columns grouped by m
    S = np.empty((2 * n - 1, N, n_theta), dtype=dtype)
    for k in range(2 * n - 1):
        np.matmul(Xp[:, offs[k]:offs[k + 1]], Cm[k], out=S[k])
    return np.matmul(R, S.reshape(2 * n - 1, N * n_theta), out=out)


def _inverse(G, N, p, n_theta, n_phi, dtype):
    """Order-p coefficients [N, p²] from grid values G [N_phi, N·N_theta]."""
    perm, offs, RpT, WC = _inverse_tables(p, n_theta, n_phi, dtype.str)
    T = RpT @ G                                       # [2p-1, N·Nθ]
    gp = np.empty((N, p * p), dtype=dtype)
    for k in range(2 * p - 1):
        gp[:, offs[k]:offs[k + 1]] = T[k].reshape(N, n_theta) @ WC[k]
    out = np.empty_like(gp)
    out[:, perm] = gp
    return out


def _run(arrs, orders, N, dtype, p, n_theta, n_phi, chunk, max_bytes, threads):
    if chunk is None:
        chunk = default_chunk(orders, p, n_theta, n_phi, dtype.itemsize, max_bytes)
    chunk = max(1, int(chunk))
    out = np.empty((N, p * p), dtype=dtype)
    # build the (cached) tables once, outside any worker thread
    for n in orders:
        _forward_tables(n, n_theta, n_phi, dtype.str)
    _inverse_tables(p, n_theta, n_phi, dtype.str)

    def work(s0):
        s1 = min(N, s0 + chunk)
        G = _forward(arrs[0][s0:s1], orders[0], n_theta, n_phi, dtype)
        if len(arrs) > 1:
            tmp = np.empty_like(G)
            for X, n in zip(arrs[1:], orders[1:]):
                G *= _forward(X[s0:s1], n, n_theta, n_phi, dtype, out=tmp)
        out[s0:s1] = _inverse(G, s1 - s0, p, n_theta, n_phi, dtype)

    starts = range(0, N, chunk)
    if threads is None or int(threads) <= 1 or len(starts) <= 1:
        for s0 in starts:
            work(s0)
        return out
    from concurrent.futures import ThreadPoolExecutor
    try:
        from threadpoolctl import threadpool_limits
        limit = threadpool_limits(1, user_api="blas")
    except ImportError:  # pragma: no cover - optional dependency
        limit = None
    try:
        with ThreadPoolExecutor(max_workers=int(threads)) as ex:
            list(ex.map(work, starts))
    finally:
        if limit is not None:
            limit.restore_original_limits()
    return out


def _grid(orders, p, t):
    if t is None or (isinstance(t, str) and t == "exact"):
        t = exact_resolution(orders, p)
    return grid_shape(t)


def np_product(*coeffs, p, t=None, dtype=None, chunk=None, max_bytes=MAX_BYTES, threads=None):
    """Order-p SH coefficients ``[N, p²]`` of the product of the inputs (numpy/BLAS).

    ``coeffs``: numpy arrays ``[N, n_i²]`` (or ``[n_i²]``, broadcast to all lanes).
    ``t``: None (exact grid ``t = n_G + p - 1``), an int or an ``(n_theta, n_phi)``
    pair, as in :func:`mi_shprod.product`. ``dtype``: working precision (default:
    float32 if every input is float32, else float64). ``chunk``: lanes per chunk
    (default: :func:`default_chunk`; temporaries never above ``max_bytes``).
    ``threads``: worker threads over chunks (see the module docstring).
    """
    arrs, orders, N, dtype = _prepare(coeffs, dtype)
    p = check_p(p, orders)
    n_theta, n_phi = _grid(orders, p, t)
    if chunk is not None:
        chunk = min(int(chunk), max(1, int(max_bytes // chunk_bytes_per_lane(
            orders, p, n_theta, n_phi, dtype.itemsize))))
    return _run(arrs, orders, N, dtype, p, n_theta, n_phi, chunk, max_bytes, threads)


def np_product_integral(*coeffs, t=None, dtype=None, chunk=None, max_bytes=MAX_BYTES, threads=None):
    """``∫ F_1 ⋯ F_k dΩ`` per lane, shape ``[N]`` (numpy/BLAS; p = 1). Arguments as
    for :func:`np_product`."""
    arrs, orders, N, dtype = _prepare(coeffs, dtype)
    n_theta, n_phi = _grid(orders, 1, t)
    if chunk is not None:
        chunk = min(int(chunk), max(1, int(max_bytes // chunk_bytes_per_lane(
            orders, 1, n_theta, n_phi, dtype.itemsize))))
    g = _run(arrs, orders, N, dtype, 1, n_theta, n_phi, chunk, max_bytes, threads)
    return g[:, 0] * dtype.type(SQRT4PI)


def np_flops(orders, p, t=None) -> int:
    """Floating-point operations per lane of :func:`np_product` (FMA = 2; dense GEMMs)."""
    n_theta, n_phi = _grid(orders, p, t)
    f = 0
    for n in orders:
        f += 2 * n_theta * n * n                      # θ stage: Σ_m (n-|m|) = n²
        f += 2 * n_phi * n_theta * (2 * n - 1)        # φ stage
    f += (len(orders) - 1) * n_theta * n_phi          # point-wise product
    f += 2 * (2 * p - 1) * n_theta * n_phi            # inverse φ stage
    f += 2 * n_theta * p * p                          # inverse θ stage
    return f
