r"""Generalized SH products through spherical grids (paper Sections 4-6).

``product(*coeffs, p, t=None)`` computes ``⊗_k^p(f_1, ..., f_k)``: the order-p
truncated SH coefficients of ``F_1 ⋯ F_k`` for inputs of (possibly different)
orders ``n_1..n_k``, by SH → grid (forward), point-wise multiply, grid → SH
(inverse). ``t=None`` uses the exact grid ``t = n_G + p - 1``
(:mod:`mi_shprod.resolution`); an integer ``t`` or a ``(n_theta, n_phi)`` pair
selects the cheaper approximate variant.

``product_integral(*coeffs, t=None)`` returns ``∫ F_1 ⋯ F_k dΩ`` per lane
(``p = 1``; ``= 2√π g_0``), the rendering case.

Input forms, backends and precision: see :mod:`mi_shprod.forms`. Broadcast
inputs (1-D numpy vectors, or width-1 Dr.Jit Floats without gradients) have
their grid values computed once on the host in float64 and shared by all
lanes. Dr.Jit AD types are supported, forward and reverse: gradients flow to every
input through a custom op whose derivatives are SphGrid kernels on the same grid
(:mod:`mi_shprod.kernel_ad`), so the row loop stays symbolic and compiles as fast
as without AD.

Results are evaluated before they return (one kernel; the range check below reads
them), for numpy, tensor and SoA inputs alike; a result computed inside a symbolic
or frozen scope (where nothing may be evaluated) is returned lazy.

Dynamic range (float32 and float64, numpy, tensor and SoA inputs alike): for
finite inputs the result is the representable value whenever it exists, ±inf
when it exceeds the type's range, 0 when it underflows, never NaN; e.g. float32
inputs of magnitude 1e20 · 1e20 · 1e-30 give the ~1e10 integral (the grid values'
product 1e40 overflowed to inf and gave NaN before), 1e30 · 1e30 gives ±inf.
How: broadcast inputs and ``channels`` rows are scaled on the host by powers of
two to a largest coefficient in [0.5, 1) (their exponents restored at the end).
SoA/numpy lanes are computed unscaled, then a small second kernel flags every lane
whose result is non-finite (any overflow inside the product makes the integral
and the l = 0 output non-finite) or whose inputs are small enough for partial
products to underflow (:func:`mi_shprod.forms.extreme_lanes`); if any lane is
flagged, the call is recomputed (calls in symbolic scopes are computed this way
directly) with every lane input scaled per lane by
``2^-e`` (its largest coefficient brought to [1, 4)) and the result multiplied by
``2^Σe`` in at most three exact steps (:func:`mi_shprod.forms.scale_lanes`,
:func:`~mi_shprod.forms.restore_scale`). Powers of two are exact, so neither
path changes rounding, and the scale is a detached (piecewise constant) factor,
so gradients are those of the unscaled maths. Checking and rerunning (rather than
always scaling SoA inputs, which must read every coefficient before the row loop)
was chosen by measurement (docs/bench/products_README.md).
The rerun happens only for inputs of extreme range. ``method='gaunt'`` / ``'auto'``
run the same check on their Gaunt result and leave a call with a flagged lane to
SphGrid's scaled path (exact too). The scaled products stay in
range while ``k · log2(4 n² / 3.5) < 128`` in float32 (up to k = 10 inputs at
n = 64, broadcast ones included); beyond that an overflow can still give NaN.

Edge cases: empty batches give empty results of the output's shape (numpy
``(0,)`` / ``(0, p²)``, tensors likewise, width-0 Floats); input orders above
:data:`mi_shprod.sh.MAX_ORDER` (64) raise a ``ValueError`` naming the argument;
``product_integral_channels`` with only broadcast lane inputs is computed on the
host in float64.
"""
from __future__ import annotations

import math

import numpy as np

from . import kernel, kernel_ad
from .forms import (prepare, finish, check_form, check_max_order, scale_lanes, restore_scale, host_normalize,
                      extreme_lanes, can_synchronize)
from .quadrature import SphGrid
from .resolution import full_order, check_p, exact_resolution, grid_shape
from .sh import SQRT4PI, order_of

NUMPY_CHUNK = 1 << 20


def kernel_grid(orders, p, t=None):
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


def _is_exact_t(t):
    return t is None or (isinstance(t, str) and t == "exact")


def _np_dtype(P):
    import drjit as dr
    return np.float64 if dr.type_v(P.Float) == dr.VarType.Float64 else np.float32


def _normalized_bcast(P):
    """The host broadcast vectors scaled by powers of two (max |b| in [0.5, 1)), and
    the sum of their exponents (restored after the product)."""
    E = 0
    new = []
    for i, b in P.bcast:
        bn, e = host_normalize(b)
        new.append((i, bn))
        E += e
    return new, E


def _normalize_rows(rows):
    """float64 [C, m] rows scaled by powers of two, and their exponents [C]."""
    out = [host_normalize(r) for r in rows]
    return np.stack([o[0] for o in out]), [o[1] for o in out]


def _bcast_table(bcast, n_theta, n_phi):
    """float64 [1, n_theta, n_phi]: product of broadcast inputs' grid values."""
    g = SphGrid(n_theta, n_phi)
    B = np.ones((1, n_theta, n_phi))
    for _, b in bcast:
        B = B * g.forward(b)[None]
    return B


def _bcast_coeffs(bcast, channels=None):
    """float64 [C, n_B²]: exact full-order SH coefficients of the product of the
    broadcast inputs (times each channel), computed once on the host."""
    vecs = [b for _, b in bcast]
    rows = [None] if channels is None else list(channels)
    out = []
    for ch in rows:
        fs = vecs + ([ch] if ch is not None else [])
        if not fs:
            fs = [np.array([SQRT4PI])]  # the constant 1
        if len(fs) == 1:
            out.append(np.asarray(fs[0], dtype=np.float64))
            continue
        orders = [int(round(math.sqrt(f.size))) for f in fs]
        nB = full_order(orders)
        g = SphGrid(exact_resolution(orders, nB))
        G = np.ones(g.shape)
        for f in fs:
            G = G * g.forward(f)
        out.append(g.inverse(G, nB, exact=True))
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


class _Plan:
    """Host-side part of a product: grid, normalized broadcast tables, exponents."""


def _plan(P, p, t, channels=None):
    """Validate p and t, move width-1 Dr.Jit inputs to the host, and compute the
    host tables (scaled by powers of two; their exponents restore the result)."""
    orders = list(P.orders) + ([int(round(math.sqrt(channels.shape[1])))] if channels is not None else [])
    L = _Plan()
    L.p = p = check_p(p, orders)
    L.n_theta, L.n_phi = kernel_grid(orders, p, t)
    if P.kind != "numpy":
        _jit_broadcasts(P)
    bcast, E_host = _normalized_bcast(P)
    L.restore = bool(bcast) or channels is not None
    L.dot = p == 1 and (bcast or channels is not None)
    if L.dot:
        if channels is not None:
            channels, e_ch = _normalize_rows(channels)
        else:
            e_ch = [0]
        L.b, e_b = _normalize_rows(_bcast_coeffs(bcast, channels))
        _warn_float32_hdr(P, orders, L.b, L.n_theta, L.n_phi)
        L.e_rows = [E_host + ec + eb for ec, eb in zip(e_ch, e_b)]
    else:
        L.B = _bcast_table(bcast, L.n_theta, L.n_phi) if bcast else None
        L.e_rows = [E_host]
    return L


def _lanes(P, L, scaled, coef=1.0):
    """Kernel outputs: list over channels of lists of Floats, times ``coef``.

    For p = 1 the broadcast factor B (and the channels) enter in the SH domain:
    ∫ H·B = <h, b> with h the grid analysis of the lanes' product to B's order,
    an identity of the discrete sums on any grid (see :func:`kernel.sphgrid_soa`).
    ``scaled``: the lane inputs are scaled per lane by powers of two before the
    grid and the scale restored after (module docstring, "Dynamic range").
    """
    import drjit as dr
    lane = [cols for _, cols in P.lane]
    # inputs with gradients: the custom op (derivatives are SphGrid kernels too)
    run = kernel_ad.sphgrid_ad if any(dr.grad_enabled(v) for cols in lane for v in cols) else kernel.sphgrid_soa
    E_lane = None
    if scaled:
        lane, E_lane = scale_lanes(lane, P.Float)
    if L.dot:
        q = int(round(math.sqrt(L.b.shape[1])))
        outs = run(lane, q, L.n_theta, L.n_phi, P.Float, dot=L.b)
    else:
        outs = run(lane, L.p, L.n_theta, L.n_phi, P.Float, bcast=L.B)
    if coef != 1.0:
        outs = [[v * coef for v in o] for o in outs]
    if E_lane is not None or L.restore:
        outs = [restore_scale(o, E_lane, e, P.Float) for o, e in zip(outs, L.e_rows)]
    if P.width > 1:  # outputs that no grid point reached are width-1 literals
        outs = [[v if dr.width(v) == P.width else v + dr.zeros(P.Float, P.width) for v in o]
                for o in outs]
    return outs


def _checked(P, build, dc):
    """``build(scaled)`` -> result: run it unscaled and evaluate it; then a small
    kernel checks every lane (:func:`forms.extreme_lanes` on ``dc(result)``: the
    integrals / l = 0 outputs; and on the inputs), and if any lane is flagged the whole
    call runs again scaled (inputs of extreme dynamic range only). Inside symbolic
    or frozen scopes (no evaluation allowed) the scaled variant runs directly and
    stays lazy. Tensor inputs are checked too (with the single upload and in-kernel
    gathers the check measured faster than always scaling: docs/bench/products_README.md).
    """
    import drjit as dr
    if not can_synchronize():
        return build(True)
    res = build(False)
    dr.eval(res)
    flag = extreme_lanes([cols for _, cols in P.lane], dc(res), P.Float)
    if flag is not None and bool(dr.any(flag)):
        res = build(True)
        dr.eval(res)
    return res


def _empty(P, n_out, integral):
    """The empty result (batch of 0 lanes) in the input's form."""
    import drjit as dr
    if P.kind == "numpy":
        return np.zeros(P.batch_shape + (() if integral else (n_out,)), dtype=_np_dtype(P))
    if P.kind == "tensor":
        return P.Tensor(dr.zeros(P.Float, 0), shape=(0,) if integral else (0, n_out))
    if integral:
        return dr.zeros(P.Float, 0)
    return [dr.zeros(P.Float, 0) for _ in range(n_out)]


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
    # DR per channel over its non-zero grid values: an all-zero channel (or light)
    # has no dynamic range problem, and the median of a light that is zero over
    # part of the sphere is taken where it shines
    vals = np.abs(SphGrid(n_theta, n_phi).forward(b)).reshape(b.shape[0], -1)
    dr_ = 0.0
    for v in vals:
        nz = v[v > 0]
        if nz.size:
            dr_ = max(dr_, float(nz.max()) / float(np.median(nz)))
    if dr_ == 0.0:
        return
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
    """All-broadcast numpy inputs: the float64 reference path (one product), with
    the inputs scaled by powers of two and the scale restored by ``np.ldexp``."""
    p = check_p(p, P.orders)
    n_theta, n_phi = kernel_grid(P.orders, p, t)
    g = SphGrid(n_theta, n_phi)
    bcast, E = _normalized_bcast(P)
    G = np.ones((n_theta, n_phi))
    for _, b in bcast:
        G = G * g.forward(b)
    # an explicit t is the approximate variant: its aliased analysis is intended
    out = g.inverse(G, p, exact=True if _is_exact_t(t) else False)
    with np.errstate(over="ignore", under="ignore"):
        return np.ldexp(out, E)


def _cast(out, dt):
    with np.errstate(over="ignore", under="ignore"):   # beyond float32: ±inf / 0
        return np.asarray(out).astype(dt)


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


def _check_forms(coeffs, names):
    for c, name in zip(coeffs, names):
        check_form(c, name)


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
    _check_forms(coeffs, [f"coeffs[{i}]" for i in range(len(coeffs))])
    if _is_numpy_call(coeffs):
        r = _chunked(product, coeffs, dict(p=p, t=t))
        if r is not None:
            return r
    P = prepare(coeffs)
    if P.width == 0:
        p = check_p(p, P.orders)
        kernel_grid(P.orders, p, t)
        return _empty(P, p * p, False)
    if P.kind == "numpy" and not P.lane:
        out = _numpy_direct(P, p, t)
        return _cast(out, _np_dtype(P)).reshape(P.batch_shape + (out.shape[-1],))
    L = _plan(P, p, t)
    n_out = L.p * L.p
    coef = (1.0 / SQRT4PI) if L.p == 1 else 1.0

    def build(scaled):
        (outs,) = _lanes(P, L, scaled, coef)
        return outs

    res = _checked(P, build, lambda r: [r[0]])   # the l = 0 output
    return res if P.kind == "soa" else finish(P, res, n_out)


def _integral_result(P, res):
    if P.kind == "soa":
        return res[0]
    if P.kind == "tensor":
        return type(res)(res.array, shape=(P.width,))
    return res[..., 0]


def product_integral(*coeffs, t=None, method="sphgrid"):
    """``∫ F_1 ⋯ F_k dΩ`` per lane (the generalized product with p = 1, times 2√π).

    Same inputs as :func:`product`; returns numpy ``[...]``, a tensor ``[N]`` or a
    single Float for SoA input (evaluated; lazy inside symbolic scopes).

    ``method``: ``sphgrid`` (default), ``gaunt`` (the exact Gaunt triple product; three
    inputs, ``t`` not given; with one of them broadcast, e.g. lighting, the Gaunt tensor
    is contracted with it first: the bilinear form of :mod:`mi_shprod.bilinear`) or
    ``auto``: Gaunt where the measured crossover tables say it is faster (small orders,
    three inputs: :mod:`mi_shprod.crossover`), else SphGrid. All are exact; their results
    agree to rounding.
    """
    if method not in _METHODS:
        raise ValueError(f"method: must be one of {', '.join(_METHODS)}, got {method!r}")
    P = None
    if method != "sphgrid":
        res, P = _gaunt_or_none(coeffs, method, t)
        if res is not None:
            return res
    _check_forms(coeffs, [f"coeffs[{i}]" for i in range(len(coeffs))])
    if _is_numpy_call(coeffs):
        r = _chunked(product_integral, coeffs, dict(t=t))
        if r is not None:
            return r
    P = P or prepare(coeffs)     # inputs already validated and converted by the Gaunt check
    if P.width == 0:
        kernel_grid(P.orders, 1, t)
        return _empty(P, 1, True)
    if P.kind == "numpy" and not P.lane:
        out = _numpy_direct(P, 1, t)[..., 0] * SQRT4PI
        return _cast(out, _np_dtype(P)).reshape(P.batch_shape)
    L = _plan(P, 1, t)

    def build(scaled):
        (outs,) = _lanes(P, L, scaled)
        return outs

    res = _checked(P, build, lambda r: [r[0]])
    return _integral_result(P, finish(P, res, 1))


from .crossover import METHODS as _METHODS, auto_method as _auto_method  # noqa: E402


def _gaunt_or_none(coeffs, method, t):
    """``method`` 'gaunt' / 'auto' of :func:`product_integral`: (the Gaunt result, or None
    where SphGrid computes it ('auto' chose it, or the bilinear form flagged a lane); the
    prepared inputs, for SphGrid to reuse, or None). Three inputs with one broadcast: the
    bilinear form (up to :data:`bilinear.MAX_TERMS`)."""
    if method == "gaunt" and (len(coeffs) != 3 or t is not None):
        raise ValueError(f"method: 'gaunt' is the triple product integral (3 inputs, exact, no t); got "
                         f"{len(coeffs)} inputs{'' if t is None else f' and t={t}'}: use 'sphgrid' or 'auto'")
    if len(coeffs) != 3 or t is not None:
        return None, None                    # 'auto' without a Gaunt counterpart
    _check_forms(coeffs, [f"coeffs[{i}]" for i in range(len(coeffs))])
    P = prepare(coeffs)
    if P.kind != "numpy":
        _jit_broadcasts(P)
    bcast = len(P.bcast) == 1 and len(P.lane) == 2 and P.width > 0
    if bcast:
        from .bilinear import fits
        (_, b), = P.bcast
        (_, f), (_, g) = P.lane
        bcast = fits(b, order_of(len(f)), order_of(len(g)))
    if method == "auto":
        import drjit as dr
        backend = "cuda" if dr.backend_v(P.Float) == dr.JitBackend.CUDA else "llvm"
        if _auto_method(P.orders, backend, broadcast=bcast) != "gaunt":
            return None, P
    if bcast:
        return _bilinear(P), P  # None on flagged lanes: SphGrid's dynamic-range handling
    from .baselines.recursive import gaunt_triple_integral
    if P.kind != "numpy" and not can_synchronize():
        return None, P          # no range check possible here: SphGrid's scaled path
    out = gaunt_triple_integral(*coeffs)
    # the range check SphGrid does (forms.extreme_lanes): a call with a lane whose Gaunt
    # sum overflowed or whose inputs may underflow is left to SphGrid's scaled path
    if P.kind != "numpy":
        import drjit as dr
        dr.eval(out)
        flat = out.array if dr.is_tensor_v(out) else out
        flag = extreme_lanes([cols for _, cols in P.lane], [flat], P.Float)
        if flag is not None and bool(dr.any(flag)):
            return None, P
    elif _numpy_extreme(coeffs, out):
        return None, P
    # the same result dtype as SphGrid's (float32 unless an input is float64)
    return (_cast(out, _np_dtype(P)) if isinstance(out, np.ndarray) else out), P


def _numpy_extreme(coeffs, out) -> bool:
    """:func:`forms.extreme_lanes` for numpy inputs: a non-finite result, or inputs
    whose largest l <= 1 coefficients multiply below the normal range (+ margin)."""
    with np.errstate(all="ignore"):
        if not np.all(np.isfinite(out)):
            return True
        dt = np.result_type(*[np.asarray(c).dtype for c in coeffs])
        fi = np.finfo(dt if dt in (np.float32, np.float64) else np.float64)
        lo = fi.minexp + (26 if fi.bits == 32 else 60)
        e = 0
        for c in coeffs:
            m = np.max(np.abs(np.asarray(c, dtype=np.float64)[..., :4]), axis=-1)
            e = e + np.where(m > 0, np.minimum(np.floor(np.log2(np.where(m > 0, m, 1.0))), 0), 0)
        return bool(np.any(e <= lo))


def _bilinear(P):
    """∫ B F G with one broadcast input B as f^T M_B g (:mod:`mi_shprod.bilinear`), in the
    input's form; None when :func:`forms.extreme_lanes` flags a lane (overflow, or inputs
    small enough to underflow): the caller reruns with SphGrid, whose scaled path
    handles any finite input. In symbolic scopes (no check possible) the lanes are
    scaled per lane directly, as SphGrid does there."""
    import drjit as dr
    from .bilinear import bilinear_integral
    (_, b), = P.bcast
    (_, f), (_, g) = P.lane
    bn, e = host_normalize(b)        # M_b in range on the host; 2^e restored exactly
    checked = can_synchronize()
    E = None
    if not checked:                  # as SphGrid there: every lane scaled by powers of two
        (f, g), E = scale_lanes([f, g], P.Float)
    (v,) = restore_scale([bilinear_integral(bn, f, g, P.Float)], E, e, P.Float)
    if dr.width(v) != P.width:
        v = v + dr.zeros(P.Float, P.width)
    if checked:
        dr.eval(v)
        flag = extreme_lanes([f, g], [v], P.Float)   # overflow or underflow: SphGrid's checks
        if bool(dr.any(flag)):
            return None
    return _integral_result(P, finish(P, [v], 1))


def _check_channels(channels):
    """``channels`` as a float64 [C >= 1, n²] array; errors name ``channels``."""
    if isinstance(channels, np.ma.MaskedArray):
        raise TypeError("channels: numpy masked arrays are not supported (the mask would be ignored); "
                        "pass channels.filled(value) (an ndarray [C, n²])")
    try:
        a = np.asarray(channels)
    except (TypeError, ValueError) as e:  # objects numpy cannot convert, ragged lists
        raise TypeError(f"channels: expected a numpy array [C, n²], got {type(channels).__name__}") from e
    if a.dtype.kind == "c":
        raise TypeError(f"channels: expected real SH coefficients [C, n²], got complex dtype {a.dtype} "
                        "(pass the real part explicitly if that is meant)")
    if a.dtype.kind not in "fiu":
        raise TypeError(f"channels: expected real SH coefficients (float array [C, n²]), got dtype {a.dtype}")
    if a.ndim != 2:
        raise ValueError(f"channels: expected a numpy array [C, n²], got shape {a.shape}")
    if a.shape[0] == 0:
        raise ValueError(f"channels: needs at least one row (C >= 1 channels, shape [C, n²]), got shape {a.shape}")
    a = a.astype(np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError("channels: contains NaN or Inf; SH coefficients must be finite")
    check_max_order(order_of(a.shape[1], "channels"), "channels")
    return a


def _channels_host(P, channels, t):
    """All lane inputs broadcast (numpy vectors): ``Σ_grid w L_c ΠF`` per channel on
    the host in float64 (the same grid sums as the kernel path), scaled like it."""
    orders = list(P.orders) + [int(round(math.sqrt(channels.shape[1])))]
    n_theta, n_phi = kernel_grid(orders, 1, t)
    g = SphGrid(n_theta, n_phi)
    bcast, E = _normalized_bcast(P)
    ch, e_ch = _normalize_rows(channels)
    G = np.ones(g.shape)
    for _, b in bcast:
        G = G * g.forward(b)
    I = np.einsum("ij,ij,cij->c", g.quadrature_weights(), G, g.forward(ch))
    res = []
    with np.errstate(over="ignore", under="ignore"):
        for c in range(ch.shape[0]):
            v = _cast(np.ldexp(I[c], E + e_ch[c]), _np_dtype(P))
            res.append(np.broadcast_to(v, P.batch_shape).copy())
    return res


def product_integral_channels(channels, *lane_coeffs, t=None, per_channel=None):
    """``∫ L_c F_1 ⋯ F_k dΩ`` for every row ``c`` of ``channels`` (numpy [C, n_L²],
    e.g. RGB lighting shared by all lanes). The lanes' grid values are computed
    once and shared by all channels. Returns a list of C results in the form of
    ``lane_coeffs`` (Floats for SoA input, evaluated as in :func:`product_integral`).
    With only broadcast lane inputs
    (numpy vectors) the C integrals are computed on the host (numpy 0-d arrays).

    ``per_channel``: a list of C more inputs, channel c integrating
    ``L_c F_1 ⋯ F_k G_c`` (e.g. per-channel BRDF lobes against one visibility): the
    shared inputs' grid values are still computed once, in one kernel. The grid is
    exact for the largest ``G_c`` order.
    """
    if per_channel is not None:
        return _channels_split(channels, lane_coeffs, list(per_channel), t)
    channels = _check_channels(channels)
    if not lane_coeffs:
        raise ValueError("lane_coeffs: need at least one per-lane input")
    names = [f"lane_coeffs[{i}]" for i in range(len(lane_coeffs))]
    _check_forms(lane_coeffs, names)
    P = prepare(lane_coeffs, names=names)
    if P.width == 0:
        kernel_grid(list(P.orders) + [int(round(math.sqrt(channels.shape[1])))], 1, t)
        return [_empty(P, 1, True) for _ in range(channels.shape[0])]
    if P.kind == "numpy" and not P.lane:
        return _channels_host(P, channels, t)
    L = _plan(P, 1, t, channels=channels)

    def build(scaled):
        return _lanes(P, L, scaled)

    res = _checked(P, build, lambda r: [o[0] for o in r])
    return [_integral_result(P, finish(P, o, 1)) for o in res]


def _channels_split(channels, lane_coeffs, per_channel, t):
    """:func:`product_integral_channels` with per-channel inputs (its docstring)."""
    import drjit as dr
    channels = _check_channels(channels)
    C, k = channels.shape[0], len(lane_coeffs)
    if len(per_channel) != C:
        raise ValueError(f"per_channel: needs one input per row of channels ({C}), got {len(per_channel)}")
    names = [f"lane_coeffs[{i}]" for i in range(k)] + [f"per_channel[{c}]" for c in range(C)]
    coeffs = list(lane_coeffs) + per_channel
    _check_forms(coeffs, names)
    P = prepare(coeffs, names=names)
    if P.kind != "numpy":
        _jit_broadcasts(P)
    lane_idx = {i for i, _ in P.lane}
    grad = any(dr.grad_enabled(v) for _, cols in P.lane for v in cols)
    if grad or P.kind != "soa" or P.bcast or P.width == 0 or not all(k + c in lane_idx for c in range(C)):
        # not the one-kernel case (numpy or tensor inputs, broadcast or empty; inputs with
        # gradients, which the per-channel custom ops differentiate): per channel
        return [product_integral_channels(channels[c:c + 1], *lane_coeffs, per_channel[c], t=t)[0]
                for c in range(C)]
    n_L = int(round(math.sqrt(channels.shape[1])))
    orders = P.orders[:k] + [max(P.orders[k:])] + [n_L]
    check_p(1, orders)
    n_theta, n_phi = kernel_grid(orders, 1, t)
    ch, e_ch = _normalize_rows(channels)
    shared = [cols for i, cols in P.lane if i < k]
    own = [cols for i, cols in P.lane if i >= k]

    def build(scaled):
        sh, pc, E_sh, E_c = shared, own, None, [None] * C
        if scaled:
            sh, E_sh = scale_lanes(shared, P.Float) if shared else (shared, None)
            scaled_own = [scale_lanes([cols], P.Float) for cols in own]
            pc = [s_[0][0] for s_ in scaled_own]
            E_c = [s_[1] for s_ in scaled_own]
        outs = kernel.sphgrid_soa(sh, n_L, n_theta, n_phi, P.Float, dot=ch, per_channel=pc)
        res = []
        for c in range(C):
            E = E_c[c] if E_sh is None else (E_sh if E_c[c] is None else E_sh + E_c[c])
            o = restore_scale(outs[c], E, e_ch[c], P.Float)
            res.append(o[0] if dr.width(o[0]) == P.width else o[0] + dr.zeros(P.Float, P.width))
        return res
    return _checked(P, build, lambda r: list(r))
