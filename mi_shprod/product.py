r"""Generalized SH products through spherical grids (paper Sections 4-6).

``product(*coeffs, p, t=None)`` computes ``⊗_k^p(f_1, ..., f_k)``: the order-p
truncated SH coefficients of ``F_1 ⋯ F_k`` for inputs of (possibly different)
orders ``n_1..n_k``, by SH → grid (forward), point-wise multiply, grid → SH
(inverse). ``t=None`` uses the exact grid ``t = n_G + p - 1``
(:mod:`mi_shprod.resolution`); an integer ``t`` or a ``(n_theta, n_phi)`` pair
selects the cheaper approximate variant.

``product_integral(*coeffs, t=None)`` returns ``∫ F_1 ⋯ F_k dΩ`` per lane
(``p = 1``; ``= 2√π g_0``), the rendering case.

Input forms, backends and precision: see :mod:`mi_shprod.backend`. Broadcast
inputs (1-D numpy vectors, or width-1 Dr.Jit Floats without gradients) have
their grid values computed once on the host in float64 and shared by all
lanes. Dr.Jit AD types are supported: gradients flow to every input (the row
loop is then unrolled, since reverse-mode AD needs it).

Results of Dr.Jit inputs: ``product_integral`` is returned lazy (fuse it with
what follows); ``product`` with ``p > 1`` is evaluated in one kernel before it
returns (its ``p²`` outputs would otherwise each re-run the kernel).
"""
from __future__ import annotations

import math

import numpy as np

from . import kernel
from .backend import prepare, finish
from .grid import SphGrid
from .resolution import full_order, check_p, exact_resolution, grid_shape, is_exact

NUMPY_CHUNK = 1 << 20
_SQRT4PI = 2.0 * math.sqrt(math.pi)


def resolve_grid(orders, p, t):
    """(n_theta, n_phi) for ``t``.

    ``t=None``/``'exact'``: the exact grid for these orders and p, i.e.
    t = n_G + p - 1 with N_theta = ceil(t/2) and N_phi = t rounded up to even:
    an even N_phi is just as exact (N_phi >= t) and lets the kernel use the
    4-fold φ symmetry (half the φ work of an odd N_phi). An explicit t is used
    as given (N_phi = t), as in the paper's Table 1.
    """
    if t is None or (isinstance(t, str) and t == "exact"):
        nt, nph = grid_shape(exact_resolution(orders, p))
        return nt, nph + (nph % 2)
    return grid_shape(t)


def _bcast_table(P, n_theta, n_phi):
    """float64 [1, n_theta, n_phi]: product of broadcast inputs' grid values."""
    g = SphGrid(n_theta, n_phi)
    B = np.ones((1, n_theta, n_phi))
    for _, b in P.bcast:
        B = B * g.forward(b)[None]
    return B


def _bcast_coeffs(P, channels=None):
    """float64 [C, n_B²]: exact full-order SH coefficients of the product of the
    broadcast inputs (times each channel), computed once on the host."""
    vecs = [b for _, b in P.bcast]
    rows = [None] if channels is None else list(channels)
    out = []
    for ch in rows:
        fs = vecs + ([ch] if ch is not None else [])
        if not fs:
            fs = [np.array([2.0 * math.sqrt(math.pi)])]  # the constant 1
        if len(fs) == 1:
            out.append(np.asarray(fs[0], dtype=np.float64))
            continue
        orders = [int(round(math.sqrt(f.size))) for f in fs]
        nB = full_order(orders)
        g = SphGrid(exact_resolution(orders, nB))
        G = np.ones(g.shape)
        for f in fs:
            G = G * g.forward(f)
        out.append(g.inverse(G, nB))
    return np.stack(out)


def _jit_broadcasts(P):
    """Move width-1, non-differentiable Dr.Jit inputs to the host broadcast list."""
    import drjit as dr
    keep = []
    for i, cols in P.lane:
        if all(dr.width(v) == 1 for v in cols) and not any(dr.grad_enabled(v) for v in cols) and P.width > 1:
            vals = np.array([float(np.asarray(v).reshape(-1)[0]) for v in cols])
            P.bcast.append((i, vals))
        else:
            keep.append((i, cols))
    P.lane = keep


def _run(P, p, t, channels=None):
    """Kernel outputs: list over channels of (p² Floats | [integral]).

    For p = 1 the broadcast factor B (and the channels) enter in the SH domain:
    ∫ H·B = <h, b> with h the grid analysis of the lanes' product to B's order,
    an identity of the discrete sums on any grid (see :func:`kernel.sphgrid_soa`).
    """
    import drjit as dr
    orders = list(P.orders) + ([int(round(math.sqrt(channels.shape[1])))] if channels is not None else [])
    p = check_p(p, orders)
    n_theta, n_phi = resolve_grid(orders, p, t)
    if P.kind != "numpy":
        _jit_broadcasts(P)
    lane = [cols for _, cols in P.lane]
    unroll = any(dr.grad_enabled(v) for cols in lane for v in cols)
    if p == 1 and (P.bcast or channels is not None):
        b = _bcast_coeffs(P, channels)
        _warn_float32_hdr(P, orders, b, n_theta, n_phi)
        q = int(round(math.sqrt(b.shape[1])))
        outs = kernel.sphgrid_soa(lane, q, n_theta, n_phi, P.Float, dot=b, unroll=unroll)
    else:
        B = _bcast_table(P, n_theta, n_phi) if P.bcast else None
        outs = kernel.sphgrid_soa(lane, p, n_theta, n_phi, P.Float, bcast=B, unroll=unroll)
    if P.width > 1:  # outputs that no grid point reached are width-1 literals
        outs = [[v if dr.width(v) == P.width else v + dr.zeros(P.Float, P.width) for v in o]
                for o in outs]
    return outs, p


FLOAT32_HDR_LIMIT = 1e4
_WARNED = set()


def _warn_float32_hdr(P, orders, b, n_theta, n_phi):
    """Warn when a float32 product integral cannot be accurate (measured by
    ``python -m mi_shprod.bench stability``): with HDR broadcast lighting of
    dynamic range DR = max|L| / median|L| on the grid, the integral's relative
    error exceeds ~1e-4 once max(n_i) * DR >= 1e4 — mostly from rounding the
    inputs themselves to float32, so only float64 inputs avoid it."""
    import drjit as dr
    if dr.type_v(P.Float) != dr.VarType.Float32:
        return
    vals = np.abs(SphGrid(n_theta, n_phi).forward(b))
    med = float(np.median(vals))
    dr_ = float(vals.max()) / med if med > 0 else float("inf")
    key = (tuple(orders), round(math.log10(max(dr_, 1.0)), 1))
    if max(orders) * dr_ >= FLOAT32_HDR_LIMIT and key not in _WARNED:
        _WARNED.add(key)
        import warnings
        warnings.warn(
            f"mi_shprod: float32 product integral with HDR broadcast lighting (dynamic range "
            f"{dr_:.3g}, max order {max(orders)}): max(n_i) * DR >= {FLOAT32_HDR_LIMIT:g}, so expect "
            "relative errors above 1e-4 (float32 rounding of the inputs alone); use Float64 / "
            "float64 inputs for accurate integrals", RuntimeWarning, stacklevel=4)


def _numpy_direct(P, p, t):
    """All-broadcast numpy inputs: the float64 reference path (one product)."""
    p = check_p(p, P.orders)
    n_theta, n_phi = resolve_grid(P.orders, p, t)
    g = SphGrid(n_theta, n_phi)
    G = np.ones((n_theta, n_phi))
    for _, b in P.bcast:
        G = G * g.forward(b)
    return g.inverse(G, p)


def _chunked(fn, coeffs, kw):
    """Split big numpy batches into lane chunks (memory ≈ 4 n² k bytes per lane)."""
    arrs = [np.asarray(c) for c in coeffs]
    try:
        bshape = np.broadcast_shapes(*[a.shape[:-1] for a in arrs])
    except ValueError:
        return None  # prepare() reports it with the argument names
    N = int(np.prod(bshape))
    if N <= NUMPY_CHUNK:
        return None
    flat = [np.broadcast_to(a, bshape + a.shape[-1:]).reshape(N, a.shape[-1]) for a in arrs]
    parts = [fn(*[f[s:s + NUMPY_CHUNK] for f in flat], **kw) for s in range(0, N, NUMPY_CHUNK)]
    out = np.concatenate(parts, axis=0)
    return out.reshape(bshape + out.shape[1:])


def _is_numpy_call(coeffs):
    return all(isinstance(c, np.ndarray) or (isinstance(c, (list, tuple)) and not any(
        hasattr(v, "__dlpack__") and not isinstance(v, (int, float, np.ndarray)) for v in c)) for c in coeffs) \
        and any(isinstance(c, np.ndarray) for c in coeffs)


def product(*coeffs, p, t=None):
    """Generalized SH product ``⊗_k^p`` (paper Eq. 14) of the inputs.

    Parameters
    ----------
    *coeffs : k >= 1 SH coefficient inputs of orders n_1..n_k (see module doc).
    p : int, output order, ``1 <= p <= n_G = Σn_i - k + 1``.
    t : None/'exact' (exact: t = n_G + p - 1), an int grid parameter
        (N_theta = ceil(t/2), N_phi = t) or a (n_theta, n_phi) pair.

    Returns the order-p coefficients ``[..., p²]`` in the input's form.
    """
    if _is_numpy_call(coeffs):
        r = _chunked(product, coeffs, dict(p=p, t=t))
        if r is not None:
            return r
    P = prepare(coeffs)
    if P.kind == "numpy" and not P.lane:
        out = _numpy_direct(P, p, t)
        dt = np.float32 if all(np.asarray(c).dtype == np.float32 for c in coeffs) else np.float64
        return out.astype(dt).reshape(P.batch_shape + (out.shape[-1],))
    (outs,), p = _run(P, p, t)
    if p == 1:
        outs = [outs[0] * (1.0 / _SQRT4PI)]
    elif P.kind == "soa":
        import drjit as dr
        dr.eval(outs)
    return finish(P, outs, p * p)


def product_integral(*coeffs, t=None):
    """``∫ F_1 ⋯ F_k dΩ`` per lane (the generalized product with p = 1, times 2√π).

    Same inputs as :func:`product`; returns numpy ``[...]``, a tensor ``[N]`` or a
    single (lazy) Float for SoA input.
    """
    if _is_numpy_call(coeffs):
        r = _chunked(product_integral, coeffs, dict(t=t))
        if r is not None:
            return r
    P = prepare(coeffs)
    if P.kind == "numpy" and not P.lane:
        out = _numpy_direct(P, 1, t)[..., 0] * _SQRT4PI
        dt = np.float32 if all(np.asarray(c).dtype == np.float32 for c in coeffs) else np.float64
        return np.asarray(out, dtype=dt).reshape(P.batch_shape)
    (outs,), _ = _run(P, 1, t)
    res = finish(P, outs, 1)
    if P.kind == "soa":
        return res[0]
    if P.kind == "tensor":
        return type(res)(res.array, shape=(P.width,))
    return res[..., 0]


def product_integral_channels(channels, *lane_coeffs, t=None):
    """``∫ L_c F_1 ⋯ F_k dΩ`` for every row ``c`` of ``channels`` (numpy [C, n_L²],
    e.g. RGB lighting shared by all lanes). The lanes' grid values are computed
    once and shared by all channels. Returns a list of C results in the form of
    ``lane_coeffs`` (lazy Floats for SoA input).
    """
    channels = np.asarray(channels, dtype=np.float64)
    if channels.ndim != 2:
        raise ValueError(f"channels: expected a numpy array [C, n²], got shape {channels.shape}")
    if not np.all(np.isfinite(channels)):
        raise ValueError("channels: contains NaN or Inf; SH coefficients must be finite")
    from .sh import order_of
    order_of(channels.shape[1], "channels")
    if not lane_coeffs:
        raise ValueError("lane_coeffs: need at least one per-lane input")
    P = prepare(lane_coeffs, names=[f"lane_coeffs[{i}]" for i in range(len(lane_coeffs))])
    outs, _ = _run(P, 1, t, channels=channels)
    res = []
    for o in outs:
        r = finish(P, o, 1)
        res.append(r[0] if P.kind == "soa" else (type(r)(r.array, shape=(P.width,)) if P.kind == "tensor" else r[..., 0]))
    return res
