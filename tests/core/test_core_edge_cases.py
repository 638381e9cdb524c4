"""Edge cases of the math core: dynamic range (overflow / underflow), ambiguous and
unsupported input forms, empty batches, all-broadcast channels, numpy dtypes,
the grid's exact analysis order, the largest SH order and the float32 HDR
warning. References are independent: scipy quadrature (tests/reference.py) or
exact identities."""
import math
import re
import warnings

import numpy as np
import pytest

import drjit as dr
import mi_shprod as ms
from mi_shprod.quadrature import SphGrid
from mi_shprod.sh import relative_error as rel
from reference import Quadrature, product_reference, real_sh_scipy

RNG = np.random.default_rng(4321)
SQ4PI = 2.0 * math.sqrt(math.pi)
ORDERS = (3, 4, 2)
N = 6


def soa(f, Float):
    f = np.asarray(f)
    return [Float(np.ascontiguousarray(f[:, k])) for k in range(f.shape[1])]


def to_np(vals, n=N):
    return np.stack([np.broadcast_to(np.asarray(v, dtype=np.float64).reshape(-1), (n,)) for v in vals], -1)


def _inputs(orders=ORDERS, n=N):
    return [RNG.uniform(-1, 1, (n, k * k)) for k in orders]


def _as_form(x, form, dtype):
    """numpy [N, n²] -> the requested input form in the requested precision."""
    x = np.asarray(x, dtype=dtype)
    double = dtype == np.float64
    Float = dr.llvm.Float64 if double else dr.llvm.Float
    if form == "numpy":
        return x
    if form == "tensor":
        return dr.tensor_t(Float)(x)
    return soa(x, Float)


def _out_np(out, form):
    if form == "soa":
        return to_np(out if isinstance(out, list) else [out])
    return np.asarray(out, dtype=np.float64)


# (scales of the three inputs, per precision): huge partial products, representable result
SCALES = {np.float32: (1e20, 1e20, 1e-30), np.float64: (1e200, 1e200, 1e-300)}
TOL = {np.float32: 2e-5, np.float64: 1e-12}


# --------------------------------------------------------------------------- 1. dynamic range
@pytest.mark.parametrize("dtype", [np.float32, np.float64], ids=["f32", "f64"])
@pytest.mark.parametrize("form", ["numpy", "tensor", "soa"])
def test_extreme_scales_give_the_representable_result(form, dtype):
    """1e20·1e20·1e-30 (float32; 1e200·1e200·1e-300 in float64): partial products
    overflow but the result (~1e10 / 1e100) is representable: no NaN, and it matches
    the scipy reference of the unscaled product times the product of the scales."""
    fs = _inputs()
    s = SCALES[dtype]
    total = (s[0] * s[2]) * s[1]                  # 1e10 / 1e100 (in this order: no float64 overflow)
    x = [_as_form(f * c, form, dtype) for f, c in zip(fs, s)]
    ref, _ = product_reference(fs, 3)
    for method in ("sphgrid", "gaunt", "auto"):     # every method: the Gaunt paths too
        I = _out_np(ms.product_integral(*x, method=method), form).reshape(-1)
        assert np.all(np.isfinite(I)), method
        assert rel(I / total, ref[:, 0] * SQ4PI) < TOL[dtype], method
    g = _out_np(ms.product(*x, p=3), form).reshape(N, 9)
    assert np.all(np.isfinite(g))
    assert rel(g / total, ref) < TOL[dtype]
    # channels: RGB lighting of magnitude 1e25 (1e250) times the two other inputs
    L = RNG.uniform(-1, 1, (3, 9))
    Ls = 1e25 if dtype == np.float32 else 1e250
    outs = ms.product_integral_channels((L * Ls).astype(dtype), x[1], x[2])
    for c in range(3):
        r = product_reference([np.broadcast_to(L[c], (N, 9)), fs[1], fs[2]], 1)[0][:, 0] * SQ4PI
        got = _out_np(outs[c], form).reshape(-1)
        assert np.all(np.isfinite(got))
        assert rel(got / (Ls * (s[1] * s[2])), r) < TOL[dtype]


@pytest.mark.parametrize("dtype", [np.float32, np.float64], ids=["f32", "f64"])
@pytest.mark.parametrize("form", ["numpy", "soa"])
def test_unrepresentable_result_is_inf_not_nan(form, dtype):
    """1e30·1e30 (float32) / 1e300·1e300 (float64): the true integral is out of range,
    so the result is ±inf with the reference's sign, never NaN."""
    fs = _inputs((3, 4))
    big = 1e30 if dtype == np.float32 else 1e300
    ref = product_reference(fs, 1)[0][:, 0]
    x = [_as_form(f * big, form, dtype) for f in fs]
    I = _out_np(ms.product_integral(*x), form).reshape(-1)
    assert not np.any(np.isnan(I))
    assert np.all(np.isinf(I)) and np.array_equal(np.sign(I), np.sign(ref))
    g = _out_np(ms.product(*x, p=2), form).reshape(N, 4)
    assert not np.any(np.isnan(g))


@pytest.mark.parametrize("form", ["numpy", "soa", "tensor"])
def test_intermediate_underflow_float32(form):
    """float32 1e-30·1e-30·1e20·1e20: the first partial product (1e-60) underflows,
    the result (~1e-20) is representable and must come out accurate, not 0."""
    fs = _inputs((3, 2, 3, 2))
    s = (1e-30, 1e-30, 1e20, 1e20)
    x = [_as_form(f * c, form, np.float32) for f, c in zip(fs, s)]
    ref = product_reference(fs, 1)[0][:, 0] * SQ4PI
    I = _out_np(ms.product_integral(*x), form).reshape(-1)
    assert rel(I / math.prod(s), ref) < 2e-5


def test_extreme_scales_keep_gradients():
    """AD through the scaled path: dI/df1 = ∫ y_j F2 F3 = order-n1 coefficients of F2·F3."""
    Float = dr.llvm.ad.Float64
    fs = _inputs()
    s = (1e200, 1e200, 1e-300)
    lanes = [soa(f * c, Float) for f, c in zip(fs, s)]
    dr.enable_grad(lanes[0])
    I = ms.product_integral(*lanes)
    ref_I = product_reference(fs, 1)[0][:, 0] * SQ4PI
    assert rel(np.asarray(I) / ((s[0] * s[2]) * s[1]), ref_I) < 1e-12
    dr.backward(dr.sum(I))
    g = to_np(dr.grad(lanes[0]))
    ref = product_reference([fs[1], fs[2]], 3)[0] * (s[1] * s[2])
    assert rel(g, ref) < 1e-12


# --------------------------------------------------------------------------- 2. ambiguous input
def test_list_of_numpy_arrays_rejected():
    cols = [RNG.uniform(-1, 1, 4) for _ in range(9)]      # SoA, but numpy: 9 columns of width 4
    f = RNG.uniform(-1, 1, (4, 9))
    for bad in (cols, tuple(cols)):
        with pytest.raises(TypeError, match=r"coeffs\[0\]: .*np\.stack\(cols, axis=-1\).*Dr\.Jit Floats"):
            ms.product_integral(bad, f)
        with pytest.raises(TypeError, match=r"coeffs\[1\]: .*np\.stack"):
            ms.product(f, bad, p=2)
        with pytest.raises(TypeError, match=r"lane_coeffs\[0\]: .*np\.stack"):
            ms.product_integral_channels(RNG.uniform(-1, 1, (3, 4)), bad)
    # plain nested Python float lists stay numpy-like input
    g = RNG.uniform(-1, 1, (4, 9))
    ref = product_reference([f, g], 1)[0][:, 0] * SQ4PI
    assert rel(ms.product_integral(f.tolist(), g.tolist()), ref) < 1e-12


@pytest.mark.parametrize("bad, where", [
    ([[1, 2, 3, 4], [1, 2]], r"\[0\] has 4 entries but .*\[1\] has 2"),
    ([[[1, 2, 3, 4]], [[1, 2, 3, 4], [1, 2, 3, 4]]], r"\[0\] has 1 entry but .*\[1\] has 2"),
    ([[1, 2, 3, 4], [1, 2, 3, [4]]], r"\[1\]\[0\] is a number but .*\[1\]\[3\] is a list"),
])
def test_ragged_nested_lists_are_one_clear_type_error(bad, where):
    """numpy refuses ragged lists with 'setting an array element with a sequence'; the
    products say which argument and which rows, and numpy's message is not chained."""
    import traceback
    f = RNG.uniform(-1, 1, (2, 4))
    calls = [(lambda: ms.product_integral(bad, f), "coeffs[0]"), (lambda: ms.product(f, bad, p=2), "coeffs[1]"),
             (lambda: ms.product(np.zeros(4), bad, p=1), "coeffs[1]"),             # numpy batching path
             (lambda: ms.product_integral(f, f, bad, method="auto"), "coeffs[2]")]   # Gaunt check path
    for call, name in calls:
        with pytest.raises(TypeError) as ex:
            call()
        msg = str(ex.value)
        assert msg.startswith(f"{name}: expected a numpy array [..., n²], got a ragged nested list"), msg
        assert re.search(where, msg), msg
        text = "".join(traceback.format_exception(ex.value))
        assert "setting an array element" not in text and "inhomogeneous" not in text, text


# --------------------------------------------------------------------------- 3. empty batches
def test_empty_batches():
    a, b = np.zeros((0, 9)), np.zeros((0, 16))
    I = ms.product_integral(a, b)
    assert isinstance(I, np.ndarray) and I.shape == (0,) and I.dtype == np.float64
    g = ms.product(a.astype(np.float32), b.astype(np.float32), p=3)
    assert g.shape == (0, 9) and g.dtype == np.float32
    assert ms.product(np.zeros((2, 0, 9)), np.zeros((16,)), p=2).shape == (2, 0, 4)
    T = dr.llvm.TensorXf
    ta, tb = T(a.astype(np.float32)), T(b.astype(np.float32))
    It = ms.product_integral(ta, tb)
    assert type(It) is T and tuple(It.shape) == (0,)
    gt = ms.product(ta, tb, p=3)
    assert type(gt) is T and tuple(gt.shape) == (0, 9)
    Float = dr.llvm.Float
    sa, sb = [Float() for _ in range(9)], [Float() for _ in range(16)]
    Is = ms.product_integral(sa, sb)
    assert dr.width(Is) == 0
    gs = ms.product(sa, sb, p=2)
    assert len(gs) == 4 and all(dr.width(v) == 0 for v in gs)
    outs = ms.product_integral_channels(np.ones((3, 4)), a, b)
    assert len(outs) == 3 and all(o.shape == (0,) for o in outs)
    with pytest.raises(ValueError, match=r"p: "):       # p is still validated
        ms.product(a, b, p=7)


# --------------------------------------------------------------------------- 4. channels
def test_channels_with_only_broadcast_lanes():
    L = RNG.uniform(-1, 1, (3, 16))
    v, r = RNG.uniform(-1, 1, 9), RNG.uniform(-1, 1, 4)
    refs = [product_reference([L[c][None], v[None], r[None]], 1)[0][0, 0] * SQ4PI for c in range(3)]
    out = ms.product_integral_channels(L, v, r)                       # numpy vectors
    assert len(out) == 3
    assert rel([float(o) for o in out], refs) < 1e-12
    Float = dr.llvm.Float64
    out = ms.product_integral_channels(L, [Float(x) for x in v], [Float(x) for x in r])  # width-1 Floats
    assert rel([float(np.asarray(o).reshape(-1)[0]) for o in out], refs) < 1e-12


def test_channels_errors():
    lane = soa(RNG.uniform(-1, 1, (4, 9)), dr.llvm.Float)
    with pytest.raises(ValueError, match=r"channels: .*at least one row"):
        ms.product_integral_channels(np.zeros((0, 9)), lane)
    with pytest.raises(TypeError, match=r"channels: .*complex"):
        ms.product_integral_channels(np.ones((3, 9)) * (1 + 1j), lane)
    with pytest.raises(TypeError, match=r"channels: .*masked"):
        ms.product_integral_channels(np.ma.masked_array(np.ones((3, 9)), mask=np.zeros((3, 9))), lane)


def test_mixed_ad_and_plain_tensors():
    fs = _inputs((3, 4))
    ref = product_reference(fs, 1)[0][:, 0] * SQ4PI
    a, b = dr.llvm.TensorXf(fs[0].astype(np.float32)), dr.llvm.ad.TensorXf(fs[1].astype(np.float32))
    dr.enable_grad(b)
    I = ms.product_integral(a, b)
    assert type(I) is dr.llvm.ad.TensorXf
    assert rel(np.asarray(I), ref) < 1e-5
    dr.backward(dr.sum(I.array))
    # dI/db = ∫ y_j F_a = coefficients of F_a at b's order (exact identity)
    ga = np.asarray(dr.grad(b)).reshape(N, 16)
    assert rel(ga, np.pad(fs[0], ((0, 0), (0, 7)))) < 1e-5
    # SoA: plain and AD Floats mixed too
    out = ms.product_integral(soa(fs[0], dr.llvm.Float64), soa(fs[1], dr.llvm.ad.Float64))
    assert rel(np.asarray(out), ref) < 1e-12


# --------------------------------------------------------------------------- 5. dtypes
@pytest.mark.parametrize("dt, out_dt", [(np.longdouble, np.float64), (">f8", np.float64), (">f4", np.float32)])
def test_numpy_dtypes_precision(dt, out_dt):
    fs = _inputs((3, 4))
    ref, _ = product_reference(fs, 3)
    x = [f.astype(dt) for f in fs]
    tol = 1e-12 if out_dt == np.float64 else 2e-6
    I = ms.product_integral(*x)
    assert I.dtype == out_dt and rel(I, ref[:, 0] * SQ4PI) < tol
    g = ms.product(*x, p=3)
    assert g.dtype == out_dt and rel(g, ref) < tol
    # all-broadcast (host path) too
    v = ms.product(x[0][0], x[1][0], p=3)
    assert v.dtype == out_dt and rel(v, ref[0]) < tol


def test_masked_arrays_rejected():
    f = RNG.uniform(-1, 1, (4, 9))
    m = np.ma.masked_array(f, mask=f > 0)
    with pytest.raises(TypeError, match=r"coeffs\[1\]: .*masked.*filled"):
        ms.product_integral(f, m)
    with pytest.raises(TypeError, match=r"coeffs\[0\]: .*masked"):
        ms.product(m, f, p=2)
    with pytest.raises(TypeError, match=r"coeffs\[1\]: .*masked"):   # mixed with Dr.Jit inputs
        ms.product_integral(soa(f, dr.llvm.Float64), m[0])


# --------------------------------------------------------------------------- 6. exact analysis order
@pytest.mark.parametrize("nt, nph", [(5, 9), (6, 12), (4, 16), (8, 9), (3, 3)])
def test_inverse_exact_up_to_round_trip_order(nt, nph):
    """The round trip of an order-p function is exact iff N_theta >= p and N_phi >= 2p - 1
    (grid values from scipy's SH, not from SphGrid.forward); p + 1 raises with exact=True."""
    g = SphGrid(nt, nph)
    q = min(nt, (nph + 1) // 2)
    assert g.max_exact_order == q
    th, ph = np.meshgrid(g.theta, g.phi, indexing="ij")
    for p, exact in ((q, True), (q + 1, False)):
        f = RNG.uniform(-1, 1, (2, p * p))
        vals = np.einsum("ijk,nk->nij", real_sh_scipy(p, th, ph), f)
        got = g.inverse(vals, p, exact=exact)
        if exact:
            assert rel(got, f) < 1e-12
        else:
            assert rel(got, f) > 1e-6         # really aliased: the bound is tight
    with pytest.raises(ValueError, match=rf"p: .*largest exact order is {q}\b"):
        g.inverse(vals, q + 1, exact=True)
    with pytest.warns(RuntimeWarning, match=rf"largest exact order is {q}\b"):
        g.inverse(vals, q + 1)


def test_approximate_t_paths_still_work():
    """An explicit small t is the approximate variant: no error, no warning, and the
    result equals the grid's quadrature sums (scipy Gauss-Legendre × uniform φ)."""
    f, h = RNG.uniform(-1, 1, 16), RNG.uniform(-1, 1, 25)
    for t in (7, (3, 8)):
        nt, nph = (t, t) if isinstance(t, int) else t
        nt, nph = ((nt + 1) // 2, nph) if isinstance(t, int) else (nt, nph)
        quad = Quadrature(nt, nph)
        ref = quad.project(quad.values(f) * quad.values(h), 8)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            out = ms.product(f, h, p=8, t=t)                       # host path
            out2 = ms.product(f[None].repeat(3, 0), h, p=8, t=t)    # kernel path
        assert rel(out, ref) < 1e-12 and rel(out2[1], ref) < 1e-12


# --------------------------------------------------------------------------- 7. largest order
def test_max_order_limit():
    from mi_shprod.sh import MAX_ORDER
    n = MAX_ORDER
    f, g = RNG.uniform(-1, 1, n * n), RNG.uniform(-1, 1, n * n)
    # at the limit: ∫ F G dΩ = <f, g> (orthonormality; host float64 path)
    assert abs(ms.product_integral(f, g) - f @ g) < 1e-10 * np.abs(f * g).sum()
    big = RNG.uniform(-1, 1, (2, (n + 1) ** 2))
    msg = rf"coeffs\[1\]: SH order {n + 1} .*MAX_ORDER={n}"
    with pytest.raises(ValueError, match=msg):
        ms.product_integral(RNG.uniform(-1, 1, (2, 4)), big)
    with pytest.raises(ValueError, match=msg):
        T = dr.llvm.TensorXf
        ms.product(T(RNG.uniform(-1, 1, (2, 4)).astype(np.float32)), T(big.astype(np.float32)), p=2)
    with pytest.raises(ValueError, match=rf"lane_coeffs\[0\]: SH order {n + 1} .*MAX_ORDER={n}"):
        ms.product_integral_channels(np.ones((1, 4)), soa(big, dr.llvm.Float64))
    with pytest.raises(ValueError, match=rf"n: SH order must be in \[1, MAX_ORDER={n}\]"):
        ms.eval_sh(n + 1, np.array([0.0, 0.0, 1.0]))


# --------------------------------------------------------------------------- 8. HDR warning
def test_no_hdr_warning_for_zero_lighting(monkeypatch):
    import sys
    monkeypatch.setattr(sys.modules["mi_shprod.product"], "_WARNED", set())
    n = 5
    lanes = [soa(RNG.uniform(-1, 1, (8, 9)).astype(np.float32), dr.llvm.Float) for _ in range(2)]
    L0 = np.r_[3.0, 0.2 * RNG.uniform(-1, 1, n * n - 1)]           # LDR light
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        I = ms.product_integral(np.zeros(n * n), *lanes)          # all-zero light
        assert np.all(np.asarray(I) == 0)
        outs = ms.product_integral_channels(np.stack([L0, np.zeros(n * n), np.zeros(n * n)]), *lanes)
        assert np.all(np.asarray(outs[1]) == 0) and np.all(np.asarray(outs[2]) == 0)
    # and a genuinely HDR channel next to zero ones still warns
    g = SphGrid(40)
    d = np.array([0.3, 0.2, 0.93]); d /= np.linalg.norm(d)
    hdr = g.inverse(1.0 + 1e4 * np.exp(10 * (g.directions() @ d - 1)), 12)
    with pytest.warns(RuntimeWarning, match="float32 product integral with HDR"):
        ms.product_integral_channels(np.stack([hdr, np.zeros(144), np.zeros(144)]), *lanes)


def test_extreme_scales_in_a_no_sync_scope():
    """Where nothing may be evaluated (symbolic / frozen scopes; here: synchronization
    forbidden) the scaled variant runs directly and the result stays lazy."""
    fs = _inputs()
    s = SCALES[np.float32]
    x = [soa((f * c).astype(np.float32), dr.llvm.Float) for f, c in zip(fs, s)]
    dr.eval(x)
    with dr.scoped_set_flag(dr.JitFlag.ForbidSynchronization, True):
        I = ms.product_integral(*x)
    ref = product_reference(fs, 1)[0][:, 0] * SQ4PI
    assert rel(np.asarray(I, np.float64) / ((s[0] * s[2]) * s[1]), ref) < TOL[np.float32]
