"""Math core: SH basis, grids, exactness of generalized products, input forms,
errors and gradients — against independent scipy references (tests/reference.py)."""
import math

import numpy as np
import pytest

import mi_shprod as ms
import drjit as dr
from mi_shprod.quadrature import gauss_legendre, gauss_legendre_01, sphere_rule, SphGrid
from mi_shprod.sh import relative_error as rel
from reference import Quadrature, product_reference, real_sh_scipy

RNG = np.random.default_rng(1234)


def soa(f, Float):
    f = np.asarray(f)
    return [Float(np.ascontiguousarray(f[:, k])) for k in range(f.shape[1])]


def to_np(vals):
    arrs = [np.asarray(v, dtype=np.float64).reshape(-1) for v in vals]
    N = max(a.size for a in arrs)
    return np.stack([np.broadcast_to(a, (N,)) for a in arrs], axis=-1)


# --------------------------------------------------------------------------- SH basis
def random_dirs(n):
    d = RNG.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


@pytest.mark.parametrize("n", [1, 2, 5, 12, 20])
def test_eval_sh_matches_scipy(n):
    d = random_dirs(300)
    th, ph = np.arccos(d[:, 2]), np.arctan2(d[:, 1], d[:, 0])
    np.testing.assert_allclose(ms.eval_sh(n, d), real_sh_scipy(n, th, ph), atol=1e-12)


def test_eval_sh_axes_convention():
    c = math.sqrt(3 / (4 * math.pi))
    for axis, idx in ((0, 3), (1, 1), (2, 2)):   # y_1^1 ∝ x, y_1^-1 ∝ y, y_1^0 ∝ z
        d = np.zeros(3); d[axis] = 1.0
        y = ms.eval_sh(2, d)
        assert abs(y[idx] - c) < 1e-14
        assert np.all(np.abs(np.delete(y[1:], idx - 1)) < 1e-14)


def test_eval_sh_drjit_matches_numpy_and_drjit_sh_eval(backend, float_t):
    Float64 = float_t(backend, True, ad=False)
    Array3 = dr.cuda.Array3f64 if backend == "cuda" else dr.llvm.Array3f64
    d = random_dirs(100)
    v = Array3(*[Float64(d[:, i]) for i in range(3)])
    ours = to_np(ms.eval_sh(10, v))
    np.testing.assert_allclose(ours, ms.eval_sh(10, d), atol=1e-13)
    # Dr.Jit's own sh_eval (orders <= 10) includes the Condon–Shortley phase (-1)^m
    _, m = ms.sh_lm(10)
    theirs = to_np(dr.sh_eval(v, 9))
    np.testing.assert_allclose(ours, theirs * (-1.0) ** np.abs(m), atol=1e-6)


@pytest.mark.parametrize("n", [32, 64])
def test_eval_sh_orthonormal_high_order(n):
    q = Quadrature(n + 2, 2 * n + 4)
    dirs = np.stack([np.sin(q.theta) * np.cos(q.phi), np.sin(q.theta) * np.sin(q.phi), np.cos(q.theta)], -1)
    Y = ms.eval_sh(n, dirs).reshape(-1, n * n)
    G = (Y * q.w.reshape(-1, 1)).T @ Y
    assert np.abs(G - np.eye(n * n)).max() < 1e-10


@pytest.mark.parametrize("n, mode", [(16, "drjit"), (64, "numpy")])
def test_eval_sh_float32_poles_finite(n, mode):
    """float32 at and next to the poles, and near m = l: finite and accurate.
    (The same recurrence code runs for numpy float32 and Dr.Jit Float.)"""
    d = np.array([[0, 0, 1.0], [0, 0, -1.0], [1e-20, 0, 1.0], [0, 1e-7, -1.0], [1, 0, 0],
                  [0.6, 0.8, 0.0], [1e-3, 0, 1.0]])
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    if mode == "drjit":
        Float = dr.llvm.Float
        v = dr.llvm.Array3f(*[Float(d[:, i].astype(np.float32)) for i in range(3)])
        Y = to_np(ms.eval_sh(n, v))
    else:
        Y = ms.eval_sh(n, d.astype(np.float32))
        assert Y.dtype == np.float32
    assert np.all(np.isfinite(Y))
    Y64 = ms.eval_sh(n, d)
    assert np.abs(Y - Y64).max() < 1e-4 * np.abs(Y64).max()


# --------------------------------------------------------------------------- grids
@pytest.mark.parametrize("N", [1, 2, 7, 64, 255, 512])
def test_gauss_legendre_integrates_polynomials(N):
    from scipy.special import eval_legendre
    x, w = gauss_legendre(N)
    assert np.all(np.diff(x) < 0) and np.allclose(x, -x[::-1], atol=0)
    assert abs(w.sum() - 2) < 1e-13
    for k in range(1, 2 * N, max(1, (2 * N) // 40)):
        assert abs(np.dot(w, eval_legendre(k, x))) < 1e-13, k   # ∫P_k = 0 (k >= 1)


def test_gauss_legendre_matches_numpy():
    for N in (3, 10, 50):
        x, w = gauss_legendre(N)
        xr, wr = np.polynomial.legendre.leggauss(N)
        np.testing.assert_allclose(x[::-1], xr, atol=1e-14)
        np.testing.assert_allclose(w[::-1], wr, rtol=1e-12)


def _monomial_integral(a, b, c):
    """Closed form of ∫_{S²} x^a y^b z^c dΩ: 2 Γ(α)Γ(β)Γ(γ) / Γ(α+β+γ), α = (a+1)/2, ..."""
    if a % 2 or b % 2 or c % 2:
        return 0.0
    g = math.gamma
    return 2 * g((a + 1) / 2) * g((b + 1) / 2) * g((c + 1) / 2) / g((a + b + c + 3) / 2)


def _monomials(dirs, D):
    return {(a, b, e - a - b): dirs[:, 0] ** a * dirs[:, 1] ** b * dirs[:, 2] ** (e - a - b)
            for e in range(D + 1) for a in range(e + 1) for b in range(e - a + 1)}


@pytest.mark.parametrize("n_theta, n_phi, offset, rotated",
                         [(1, 1, 0.0, False), (3, 5, 0.0, False), (4, 8, 0.5, False), (6, 12, 0.5, True),
                          (9, 17, 0.0, True), (12, 20, 0.25, True)])
def test_sphere_rule_exact_for_spherical_polynomials(n_theta, n_phi, offset, rotated):
    """The GL(cos θ) × uniform-φ rule (any φ offset, any rotation of the rule)
    integrates every monomial x^a y^b z^c of degree <= min(2 N_θ - 1, N_φ - 1)
    exactly (closed form), and not all of degree D + 1."""
    frame = np.linalg.qr(RNG.normal(size=(3, 3)))[0] if rotated else None
    d, w = sphere_rule(n_theta, n_phi, phi_offset=offset, frame=frame)
    assert d.shape == (n_theta * n_phi, 3) and w.shape == (n_theta * n_phi,)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-15)
    D = min(2 * n_theta - 1, n_phi - 1)
    for (a, b, c), v in _monomials(d, D).items():
        assert abs(np.dot(w, v) - _monomial_integral(a, b, c)) < 1e-13, (a, b, c)
    if frame is None:   # degree D + 1: z^(2 N_θ) or Re (x + iy)^(N_φ) is not integrated exactly
        bad = d[:, 2] ** (2 * n_theta) if 2 * n_theta - 1 <= n_phi - 1 else \
            np.real((d[:, 0] + 1j * d[:, 1]) ** n_phi)
        exact = 4 * math.pi / (2 * n_theta + 1) if 2 * n_theta - 1 <= n_phi - 1 else 0.0
        assert abs(np.dot(w, bad) - exact) > 1e-6


def test_sphere_rule_forms():
    """Int θ = Gauss–Legendre in cos θ (the SphGrid's points); caller θ nodes and the
    frame (d = frame @ d) give the same rule; a graded θ map stays accurate."""
    g = SphGrid(7, 12)
    d, w = sphere_rule(7, 12)
    np.testing.assert_array_equal(d.reshape(7, 12, 3), g.directions())
    np.testing.assert_array_equal(w.reshape(7, 12), g.quadrature_weights())
    x, wx = gauss_legendre(7)
    d2, w2 = sphere_rule((np.arccos(x), wx), 12)
    assert np.abs(d2 - d).max() < 1e-15 and np.abs(w2 - w).max() < 1e-15
    R = np.linalg.qr(RNG.normal(size=(3, 3)))[0]
    dr_, _ = sphere_rule(7, 12, phi_offset=0.5, frame=R)
    np.testing.assert_allclose(dr_, sphere_rule(7, 12, phi_offset=0.5)[0] @ R.T, atol=1e-15)
    # θ = h(v) = π v², GL in v ∈ [0, 1] (nodes crowd the pole): weights w_v h'(v) sin θ
    v, wv = gauss_legendre_01(40)
    th = math.pi * v * v
    d3, w3 = sphere_rule((th, wv * 2 * math.pi * v * np.sin(th)), 24, phi_offset=0.5, frame=R)
    for (a, b, c), val in _monomials(d3, 8).items():
        assert abs(np.dot(w3, val) - _monomial_integral(a, b, c)) < 1e-12, (a, b, c)


def test_project_on_sphere_known_coefficients_and_energy():
    """f = 1 + 0.5 x + 0.3 y + 0.2 z (and its double as a second channel): c_00 = √(4π),
    (c_1,-1, c_10, c_11) = √(4π/3)·(0.3, 0.2, 0.5) (y_1 ∝ (y, z, x)), the rest 0; its
    energy ∫ f² dΩ = 4π (1 + (0.25 + 0.09 + 0.04) / 3); chunking does not matter."""
    def f(d):
        v = 1 + 0.5 * d[:, 0] + 0.3 * d[:, 1] + 0.2 * d[:, 2]
        return np.stack([v, 2 * v])
    want = np.zeros(9)
    want[0] = math.sqrt(4 * math.pi)
    want[1:4] = math.sqrt(4 * math.pi / 3) * np.array([0.3, 0.2, 0.5])
    e_want = 4 * math.pi * (1 + (0.25 + 0.09 + 0.04) / 3)
    from mi_shprod.quadrature import project_on_sphere
    for chunk in (7, 1 << 15):
        c, e = project_on_sphere(f, 3, 4, 8, chunk=chunk)
        assert c.shape == (2, 9) and e.shape == (2,)
        np.testing.assert_allclose(c[0], want, atol=1e-14)
        np.testing.assert_allclose(c[1], 2 * want, atol=1e-14)
        np.testing.assert_allclose(e, [e_want, 4 * e_want], rtol=1e-14)


def test_relative_error_values():
    """‖x − ref‖ / ‖ref‖ by hand: over everything, per row (NaN for a zero
    reference row), divided by a given scale; shapes must match."""
    ref = np.array([[3.0, 4.0], [0.0, 0.0]])
    x = np.array([[3.0, 5.0], [1.0, 0.0]])
    assert rel(x, ref) == pytest.approx(math.sqrt(2.0) / 5.0, rel=1e-15)
    per = rel(x, ref, axis=1)
    assert per[0] == pytest.approx(0.2, rel=1e-15) and np.isnan(per[1])
    np.testing.assert_allclose(rel(x, ref, axis=1, scale=np.array([2.0, 4.0])), [0.5, 0.25], rtol=1e-15)
    assert rel(x[0], ref[0], scale=10.0) == pytest.approx(0.1, rel=1e-15)
    assert rel(ref, ref) == 0.0
    with pytest.raises(ValueError, match="x: shape"):
        rel(x[:, :1], ref)


@pytest.mark.parametrize("n", [1, 5, 20, 64])
def test_grid_round_trip_float64(n):
    g = SphGrid(2 * n - 1)   # exact for p = n: N_theta >= n, N_phi >= 2n - 1
    f = RNG.uniform(-1, 1, (3, n * n))
    assert rel(g.inverse(g.forward(f), n), f) < 1e-10


@pytest.mark.parametrize("n", [4, 16, 24])
def test_grid_round_trip_kernel(n):
    Float64 = dr.llvm.Float64
    f = RNG.uniform(-1, 1, (4, n * n))
    out = to_np(ms.product(soa(f, Float64), p=n))
    assert rel(out, f) < 1e-10


def test_grid_shape_and_exact_resolution():
    assert ms.grid_shape(28) == (14, 28) and ms.grid_shape(27) == (14, 27)
    assert ms.full_order((3, 5, 9)) == 15
    assert ms.exact_resolution((3, 5, 9), 1) == 15
    assert ms.exact_resolution((10, 10), 10) == 3 * 10 - 2      # Table 1 (c)
    assert ms.exact_resolution((10,) * 3, 1) == 3 * 10 - 2      # Table 1 (d)
    assert ms.exact_resolution((10, 10), 19) == 4 * 10 - 3      # Table 1 (e)


# --------------------------------------------------------------------------- exactness
CASES = [((3, 5, 9), None), ((2, 3, 4, 5), None), ((10, 12), None), ((1, 6), None), ((7,), None)]


def _ps(orders):
    nG = ms.full_order(orders)
    return sorted({1, max(orders), nG})


@pytest.mark.parametrize("orders", [c[0] for c in CASES], ids=str)
def test_product_exact_at_bound(orders, double, Float):
    fs = [RNG.uniform(-1, 1, (16, n * n)) for n in orders]
    quad = Quadrature(ms.full_order(orders) + 4, 2 * ms.full_order(orders) + 8)
    tol = 1e-12 if double else 1e-5
    for p in _ps(orders):
        ref, full = product_reference(fs, p, quad)
        out = to_np(ms.product(*[soa(f, Float) for f in fs], p=p))
        # p = 1: measure against the norm of the full product (the integral may be ~0)
        scale = np.linalg.norm(full) if p == 1 else None
        assert rel(out, ref, scale=scale) <= tol, (p, rel(out, ref, scale=scale))
        if p == 1:
            I = np.asarray(ms.product_integral(*[soa(f, Float) for f in fs]), float)
            assert rel(I, ref[:, 0] * 2 * math.sqrt(math.pi), scale=np.linalg.norm(full)) <= tol


@pytest.mark.parametrize("orders", [(3, 5, 9), (2, 3, 4, 5), (10, 12), (4, 4)], ids=str)
def test_bound_is_tight(orders):
    fs = [RNG.uniform(-1, 1, (32, n * n)) for n in orders]
    for p in _ps(orders):
        ref, full = product_reference(fs, p)
        b = ms.exact_resolution(orders, p)
        scale = np.linalg.norm(full) if p == 1 else None
        below = ms.product(*fs, p=p, t=b - 1)
        assert rel(below, ref, scale=scale) > 1e-6, p          # not exact below the bound
        at = ms.product(*fs, p=p, t=b)
        assert rel(at, ref, scale=scale) < 1e-12, p


def test_approximate_error_falls_with_t():
    orders, p = (4, 6, 8), 4
    fs = [RNG.uniform(-1, 1, (64, n * n)) for n in orders]
    ref, _ = product_reference(fs, p)
    b = ms.exact_resolution(orders, p)
    errs = [rel(ms.product(*fs, p=p, t=t), ref) for t in range(b - 12, b + 1, 3)]
    assert all(e1 >= e2 for e1, e2 in zip(errs, errs[1:])), errs
    assert errs[-1] < 1e-12 < errs[0]


def test_resolution_pair_matches_numpy_grid():
    orders, p = (3, 4), 3
    fs = [RNG.uniform(-1, 1, (5, n * n)) for n in orders]
    for nt, nph in ((2, 3), (3, 8), (6, 5), (9, 17)):
        g = SphGrid(nt, nph)
        ref = g.inverse(g.forward(fs[0]) * g.forward(fs[1]), p, exact=False)  # approximate grids
        assert rel(ms.product(*fs, p=p, t=(nt, nph)), ref) < 1e-12


def test_float32_error_growth_reported(capsys):
    """Round trips in float32 across orders: bounded growth, no NaN/overflow."""
    Float = dr.llvm.Float
    errs = {}
    for n in (4, 8, 16, 24):
        f = RNG.uniform(-1, 1, (8, n * n))
        out = to_np(ms.product(soa(f.astype(np.float32), Float), p=n))
        assert np.all(np.isfinite(out))
        errs[n] = rel(out, f)
    with capsys.disabled():
        print("\nfloat32 SH->grid->SH round-trip rel. error:", {k: f"{v:.1e}" for k, v in errs.items()})
    assert errs[24] < 1e-5 and errs[4] < 1e-6


# --------------------------------------------------------------------------- input forms
def test_input_forms_agree(backend, float_t):
    orders = (3, 4, 2)
    fs = [RNG.uniform(-1, 1, (10, n * n)) for n in orders]
    ref, _ = product_reference(fs, 4)
    Float = float_t(backend, True)
    Tensor = dr.tensor_t(Float)
    out_np = ms.product(*fs, p=4)
    assert isinstance(out_np, np.ndarray) and out_np.shape == (10, 16) and out_np.dtype == np.float64
    out_t = ms.product(*[Tensor(f) for f in fs], p=4)
    assert type(out_t) is Tensor and tuple(out_t.shape) == (10, 16)
    out_s = ms.product(*[soa(f, Float) for f in fs], p=4)
    assert isinstance(out_s, list) and len(out_s) == 16
    for o in (out_np, np.asarray(out_t), to_np(out_s)):
        assert rel(o, ref) < 1e-12
    # numpy batch dimensions and float32
    f3 = [f.reshape(2, 5, -1).astype(np.float32) for f in fs]
    o3 = ms.product(*f3, p=4)
    assert o3.shape == (2, 5, 16) and o3.dtype == np.float32 and rel(o3.reshape(10, 16), ref) < 1e-5


def test_broadcast_forms(backend, float_t):
    orders = (5, 3, 4)
    fs = [RNG.uniform(-1, 1, (12, n * n)) for n in orders]
    light = fs[0][0]
    ref_full = [product_reference([np.broadcast_to(light, fs[0].shape), fs[1], fs[2]], p)[0] for p in (1, 3)]
    Float = float_t(backend, True)
    lanes = [soa(f, Float) for f in fs[1:]]
    for lf in (light, [Float(v) for v in light]):          # numpy 1-D, width-1 Floats
        I = np.asarray(ms.product_integral(lf, *lanes), float)
        assert rel(I, ref_full[0][:, 0] * 2 * math.sqrt(math.pi)) < 1e-12
        assert rel(to_np(ms.product(lf, *lanes, p=3)), ref_full[1]) < 1e-12
    # numpy broadcasting of a 1-D vector against a batch
    assert rel(ms.product(light, fs[1], fs[2], p=3), ref_full[1]) < 1e-12
    # channels (RGB lighting shared by all lanes)
    L = RNG.uniform(-1, 1, (3, 25))
    outs = ms.product_integral_channels(L, *lanes)
    for c in range(3):
        r = product_reference([np.broadcast_to(L[c], (12, 25)), fs[1], fs[2]], 1)[0][:, 0] * 2 * math.sqrt(math.pi)
        assert rel(np.asarray(outs[c], float), r) < 1e-12


def test_numpy_all_broadcast_single_vector():
    f, g = RNG.uniform(-1, 1, 9), RNG.uniform(-1, 1, 16)
    ref, _ = product_reference([f[None], g[None]], 4)
    out = ms.product(f, g, p=4)
    assert out.shape == (16,) and rel(out, ref[0]) < 1e-12
    assert np.ndim(ms.product_integral(f, g)) == 0


def test_large_numpy_batch_is_chunked(monkeypatch):
    import sys
    P = sys.modules["mi_shprod.product"]
    monkeypatch.setattr(P, "NUMPY_CHUNK", 7)
    fs = [RNG.uniform(-1, 1, (30, n * n)) for n in (3, 2)]
    ref, _ = product_reference(fs, 3)
    assert rel(ms.product(*fs, p=3), ref) < 1e-12


# --------------------------------------------------------------------------- errors
def test_bad_inputs():
    f3, f4 = RNG.uniform(-1, 1, (4, 9)), RNG.uniform(-1, 1, (4, 16))
    with pytest.raises(ValueError, match="perfect square"):
        ms.product(np.ones((4, 8)), f3, p=1)
    with pytest.raises(ValueError, match=r"p: .*\[1, n_G=6\]"):
        ms.product(f3, f4, p=7)
    with pytest.raises(ValueError, match=r"p: "):
        ms.product(f3, f4, p=0)
    with pytest.raises(ValueError, match=r"t: .*\[1, 4096\]"):
        ms.product(f3, f4, p=2, t=0)
    with pytest.raises(TypeError, match="t: "):
        ms.product(f3, f4, p=2, t=2.5)
    with pytest.raises(ValueError, match="neither match nor broadcast"):
        ms.product(f3, RNG.uniform(-1, 1, (5, 16)), p=2)
    bad = f3.copy(); bad[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"coeffs\[0\].*NaN"):
        ms.product(bad, f4, p=2)
    bad[1, 2] = np.inf
    with pytest.raises(ValueError, match="NaN or Inf"):
        ms.product_integral(f4, bad)
    with pytest.raises(ValueError, match="n: SH order"):
        ms.eval_sh(0, np.array([0, 0, 1.0]))
    Float = dr.llvm.Float
    a = soa(f3.astype(np.float32), Float)
    b = soa(RNG.uniform(-1, 1, (5, 16)).astype(np.float32), Float)
    with pytest.raises(ValueError, match="batch sizes"):
        ms.product_integral(a, b)
    with pytest.raises(TypeError, match="mixed precisions"):
        ms.product_integral(a, soa(f3, dr.llvm.Float64))
    with pytest.raises(TypeError, match=r"coeffs\[0\]: expected real SH coefficients"):
        ms.product_integral("abc", f3)
    with pytest.raises(TypeError, match=r"coeffs\[1\]: unsupported input type"):
        ms.product_integral(f3, {"a": 1})


@pytest.mark.skipif(not dr.has_backend(dr.JitBackend.CUDA), reason="no CUDA device/driver on this machine")
def test_mixed_backends_rejected():
    f = RNG.uniform(-1, 1, (4, 9)).astype(np.float32)
    with pytest.raises(TypeError, match="mixed backends"):
        ms.product_integral(soa(f, dr.llvm.Float), soa(f, dr.cuda.Float))


def test_nan_propagates_lazily_in_drjit():
    Float = dr.llvm.Float64
    f = RNG.uniform(-1, 1, (3, 9)); f[1, 0] = np.nan
    I = np.asarray(ms.product_integral(soa(f, Float), soa(RNG.uniform(-1, 1, (3, 4)), Float)))
    assert np.isnan(I[1]) and np.all(np.isfinite(I[[0, 2]]))


# --------------------------------------------------------------------------- gradients
def test_gradients_match_finite_differences():
    Float = dr.llvm.ad.Float64
    orders = (3, 2, 4)
    fs = [RNG.uniform(-1, 1, (5, n * n)) for n in orders]
    light = RNG.uniform(-1, 1, 9)
    lanes = [soa(f, Float) for f in fs[1:]]
    L = [Float(v) for v in light]
    dr.enable_grad(L, lanes)
    I = ms.product_integral(L, *lanes)
    loss = dr.sum(I * I)
    dr.backward(loss)
    g_light = np.array([float(np.asarray(dr.grad(v))[0]) for v in L])
    g_lane = to_np(dr.grad(lanes[0]))

    def loss_np(light_, f1_):
        I = ms.product_integral(np.broadcast_to(light_, (5, 9)), f1_, fs[2])
        return float(np.sum(I * I))
    h = 1e-6
    for k in range(9):
        e = np.zeros(9); e[k] = h
        fd = (loss_np(light + e, fs[1]) - loss_np(light - e, fs[1])) / (2 * h)
        assert abs(fd - g_light[k]) < 1e-6 * max(1, abs(fd))
    for lane, k in ((0, 1), (3, 2)):
        e = np.zeros_like(fs[1]); e[lane, k] = h
        fd = (loss_np(light, fs[1] + e) - loss_np(light, fs[1] - e)) / (2 * h)
        assert abs(fd - g_lane[lane, k]) < 1e-6 * max(1, abs(fd))
    # p > 1 product gradients too
    lanes2 = [soa(f, Float) for f in fs[:2]]
    dr.enable_grad(lanes2)
    out = ms.product(*lanes2, p=3)
    dr.backward(dr.sum(out[4]))
    assert np.abs(to_np(dr.grad(lanes2[0]))).max() > 0


# --------------------------------------------------------------------------- vs baselines
@pytest.mark.parametrize("k, n", [(3, 5), (5, 4), (3, 8)])
def test_sphgrid_at_3n_minus_2_beats_recursive(k, n):
    """Paper Sec. 7.2 / Table 1 (i): the approximate SphGrid product at t = 3n - 2
    has a lower error than the recursive approximation (truncate every step)."""
    from mi_shprod.baselines import recursive_product, gaunt_product
    fs = [RNG.uniform(-1, 1, (200, n * n)) for _ in range(k)]
    ref, _ = product_reference(fs, n)
    e_grid = rel(ms.product(*fs, p=n, t=3 * n - 2), ref)
    e_rec = rel(recursive_product(*fs, p=n), ref)
    assert e_grid < e_rec, (e_grid, e_rec)
    # and the exact Gaunt triple product agrees with the exact SphGrid one
    assert rel(gaunt_product(fs[0], fs[1], n), ms.product(fs[0], fs[1], p=n)) < 1e-12


def test_float32_hdr_integral_warns_and_float64_does_not():
    """bench stability: float32 p = 1 integrals with HDR lighting lose accuracy once
    max(n) * DR >= 1e4; the code says so (and stays quiet in float64 / LDR)."""
    import warnings
    n = 12
    d = np.array([0.3, 0.2, 0.93]); d /= np.linalg.norm(d)
    g = SphGrid(80)
    dirs = g.directions()
    L = g.inverse(1.0 + 1e4 * np.exp(10 * (dirs @ d - 1)), n)    # smooth lobe, DR ~ 1e4
    V = [RNG.uniform(-1, 1, (8, 16)).astype(np.float32) for _ in range(2)]
    lanes32 = [soa(v, dr.llvm.Float) for v in V]
    with pytest.warns(RuntimeWarning, match="float32 product integral with HDR"):
        ms.product_integral(L, *lanes32)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ms.product_integral(L, *[soa(v.astype(np.float64), dr.llvm.Float64) for v in V])
        ms.product_integral(np.r_[3.0, np.zeros(n * n - 1)], *lanes32)   # constant light
