"""The rendering-like SH input generators of :mod:`mi_shprod.bench.inputs`:
projections against closed forms and independent quadratures; and the
benchmarks' own helpers: the flop count taken from the traced kernel, the
Pareto front, the names the notebook imports, and that the dispatcher loads
no drjit (fast: < 15 s)."""
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from scipy import integrate, special

import mi_shprod  # noqa: F401  (selects libLLVM before drjit loads)
from mi_shprod import eval_sh
from mi_shprod.sh import relative_error
from mi_shprod.bench import inputs as I


def _zonal_ref(l, g, a, b):
    """2π sqrt((2l+1)/4π) ∫_a^b g(x) P_l(x) dx: the (l, 0) coefficient about +z."""
    v, _ = integrate.quad(lambda x: g(x) * special.eval_legendre(l, x), a, b, limit=200,
                          epsabs=1e-14, epsrel=1e-13)
    return 2 * math.pi * math.sqrt((2 * l + 1) / (4 * math.pi)) * v


def _zonal_only(c, n):
    """(zonal coefficients f_l0, max |non-zonal|) of one coefficient vector."""
    idx = [l * l + l for l in range(n)]
    rest = np.delete(c, idx)
    return c[idx], (np.max(np.abs(rest)) if rest.size else 0.0)


@pytest.mark.parametrize("alpha", [0.1, 0.7, math.pi / 2, 2.5])
def test_cap_about_z_matches_closed_form(alpha):
    n = 12
    c = I.cap_coeffs(n, [[0.0, 0.0, 1.0]], alpha)[0]
    z, rest = _zonal_only(c, n)
    ref = [_zonal_ref(l, lambda x: 1.0, math.cos(alpha), 1.0) for l in range(n)]
    np.testing.assert_allclose(z, ref, rtol=0, atol=1e-13)
    assert rest < 1e-14
    # f_00 = (cap area) / (2√π)
    assert abs(c[0] - 2 * math.pi * (1 - math.cos(alpha)) / (2 * math.sqrt(math.pi))) < 1e-14


def test_half_space_is_cap_of_90_degrees():
    rng = np.random.default_rng(3)
    d = I.random_directions(rng, 5)
    np.testing.assert_allclose(I.half_spaces(np.random.default_rng(3), 5, 7), I.cap_coeffs(7, d, math.pi / 2),
                               atol=1e-15)


@pytest.mark.parametrize("s", [1, 2, 7, 40])
def test_phong_lobe_about_z_matches_quadrature(s):
    n = 10
    c = I.lobe_coeffs(n, [[0.0, 0.0, 1.0]], s)[0]
    z, rest = _zonal_only(c, n)
    ref = [_zonal_ref(l, lambda x: x ** s, 0.0, 1.0) for l in range(n)]
    np.testing.assert_allclose(z, ref, rtol=0, atol=1e-13)
    assert rest < 1e-14


def test_clamped_cosine_known_values():
    # ∫_0^1 x P_0 = 1/2, ∫ x P_1 = 1/3, ∫ x P_2 = 1/8, ∫ x P_3 = 0
    c = I.lobe_coeffs(4, [[0.0, 0.0, 1.0]], 1.0)[0]
    for l, v in zip(range(4), (0.5, 1 / 3, 1 / 8, 0.0)):
        assert abs(c[l * l + l] - 2 * math.pi * math.sqrt((2 * l + 1) / (4 * math.pi)) * v) < 1e-15


@pytest.mark.parametrize("lam", [1.0, 20.0, 300.0])
def test_gaussian_lobe_matches_bessel_closed_form(lam):
    # ∫_{-1}^{1} e^{λ(x-1)} P_l(x) dx = 2 e^{-λ} i_l(λ) (modified spherical Bessel)
    n = 16
    c = I.gaussian_lobe_coeffs(n, [[0.0, 0.0, 1.0]], lam, amplitude=3.0, ambient=0.5)[0]
    z, rest = _zonal_only(c, n)
    ref = np.array([2 * math.pi * math.sqrt((2 * l + 1) / (4 * math.pi)) * 3.0 * 2 * math.exp(-lam)
                    * special.spherical_in(l, lam) for l in range(n)])
    ref[0] += 0.5 * 2 * math.sqrt(math.pi)
    np.testing.assert_allclose(z, ref, rtol=1e-12, atol=1e-14)
    assert rest < 1e-13


def test_rotated_zonal_is_the_rotated_function():
    """f_lm = g_l y_lm(d): the synthesized function equals Σ g_l (2l+1)/4π P_l(d·ω)."""
    rng = np.random.default_rng(0)
    n = 9
    d = I.random_directions(rng, 6)
    alpha = rng.uniform(0.2, 2.0, 6)
    f = I.cap_coeffs(n, d, alpha)
    gl = I.zonal_integrals(n, lambda x: np.ones_like(x), np.cos(alpha), 1.0, nodes=8)
    w = I.random_directions(rng, 50)
    got = eval_sh(n, w) @ f.T                                            # [50, 6]
    P = np.polynomial.legendre.legvander(w @ d.T, n - 1)                # [50, 6, n] (numpy's P_l)
    want = np.einsum("wdl,dl->wd", P, gl * (2 * np.arange(n) + 1) / (4 * math.pi))
    np.testing.assert_allclose(got, want, atol=1e-12)


def test_legendre_p_is_the_unnormalized_legendre_polynomial():
    """I.legendre_p (from the package's normalized recurrence) against numpy's P_l."""
    x = np.linspace(-1.0, 1.0, 400).reshape(20, 20)
    np.testing.assert_allclose(I.legendre_p(40, x), np.polynomial.legendre.legvander(x, 39),
                               rtol=0, atol=1e-13)
    assert I.legendre_p(1, x).shape == x.shape + (1,)
    np.testing.assert_allclose(I.legendre_p(1, x), 1.0, rtol=1e-15)


def test_grid_projection_of_caps_is_accurate_and_converges():
    rng = np.random.default_rng(1)
    n = 8
    d = I.random_directions(rng, 64)
    alpha = rng.uniform(math.radians(10), math.radians(90), 64)
    exact = I.cap_coeffs(n, d, alpha)

    def err(t):
        g = I.cap_on_grid(n, d, alpha, t=t)
        return relative_error(g, exact, axis=1)

    e128, e256 = err(None), err(256)          # default grid: t = max(128, 8n) = 128
    assert e128.mean() < 2e-3 and e128.max() < 1e-2, (e128.mean(), e128.max())
    assert e256.mean() < 0.5 * e128.mean()    # ~second order in the grid spacing


def test_blockers_visibility_is_plausible():
    rng = np.random.default_rng(2)
    n = 6
    V = I.blockers(rng, 40, n)
    area = V[:, 0] * 2 * math.sqrt(math.pi)          # ∫ V dΩ
    assert np.all(area > 0) and np.all(area <= 2 * math.pi + 1e-3)   # at most the upper hemisphere
    # no blockers: exactly the horizon half-space (same normals: same random stream)
    H = I.blockers(np.random.default_rng(5), 16, n, count=(0, 0))
    np.testing.assert_allclose(H, I.half_spaces(np.random.default_rng(5), 16, n), atol=3e-3)
    # without the horizon, one blocker: the complement of a cap
    V1 = I.blockers(np.random.default_rng(7), 8, n, count=(1, 1), horizon=False)
    assert np.all(np.abs(V1[:, 1:]).max(axis=1) < 2.0)
    assert np.all(V1[:, 0] * 2 * math.sqrt(math.pi) > 4 * math.pi * (1 - 0.5 * (1 - math.cos(math.radians(45)))) - 1e-2)


def test_hdr_lighting_spans_the_dynamic_range():
    rng = np.random.default_rng(4)
    n = 24
    L = I.hdr_lighting(rng, 4, n, dynamic_range=1e4, sharpness=20.0)
    # the band-limited lobe of λ = 20 is resolved at n = 24: peak ~1e4, floor ~1
    w = I.random_directions(rng, 4000)
    vals = eval_sh(n, w) @ L.T
    assert 0.5 < vals.min() and vals.max() < 1.01e4
    # some of the 4000 directions fall inside every lobe (width ~0.2 rad): bright there
    assert np.all(vals.max(axis=0) > 1e3)


@pytest.mark.parametrize("name", I.FAMILIES)
def test_families_shapes(name):
    orders = (3, 5, 4)
    xs = I.family(name, np.random.default_rng(0), 7, orders)
    assert len(xs) == 3
    for x, n in zip(xs, orders):
        assert x.shape == (7, n * n) and x.dtype == np.float64 and np.all(np.isfinite(x))
    if name == "uniform":
        assert all(np.all(np.abs(x) <= 1) for x in xs)
    with pytest.raises(ValueError):
        I.family("nope", np.random.default_rng(0), 2, (2,))


# ----------------------------------------------------------------------------- benchmark helpers

@pytest.mark.parametrize("orders, p, t", [((3, 3), 3, None), ((3, 3, 3), 1, None), ((4, 6, 8), 4, 11),
                                          ((5, 5), 5, (6, 14))])
def test_flop_count_reads_the_traced_kernel(orders, p, t):
    from mi_shprod.bench import api, flops
    d = flops.sphgrid_flops(orders, p, t, detail=True)
    nt, nph = api.kernel_grid(orders, p, t)
    assert (d["n_theta"], d["n_phi"]) == (nt, nph)
    assert d["rows_from_ir"] and d["rows"] == d["rows_grid"] == (nt + 1) // 2   # one trip per θ row pair
    assert d["per_row"] > 0 and d["total"] == d["per_row"] * d["rows"] == flops.sphgrid_flops(orders, p, t)
    assert d["with_outside"] - d["total"] == d["outside"] >= 0


def test_ir_helpers_on_a_hand_written_loop():
    from mi_shprod.bench import flops
    ir = "\n".join([
        "entry:", "    %a = fmul <16 x float> %x, %y",
        "l_1_cond:", "    ; Symbolic loop: mi_shprod_sphgrid",
        "    %r2 = phi <16 x i32> [ %r0, %entry ], [ %r9, %l_1_end ]",
        "    %r3_1 = insertelement <16 x i32> undef, i32 7, i32 0",
        "    %r3 = shufflevector <16 x i32> %r3_1, <16 x i32> undef, <16 x i32> zeroinitializer",
        "    %p4 = icmp ult <16 x i32> %r2, %r3", "    br i1 %p4, label %l_1_body, label %l_1_done",
        "l_1_body:", "    %f5 = call <16 x float> @llvm.fma.v16f32(<16 x float> %a, <16 x float> %b, <16 x float> %c)",
        "    %f6 = fadd <16 x float> %f5, %a", "    %f7 = fneg <16 x float> %f6",
        "l_1_end:", "    br label %l_1_cond", "l_1_done:", "    %f8 = fsub <16 x float> %f6, %a"])
    assert flops.ir_flops(ir) == (3, 2)
    assert flops.ir_loop_trips(ir) == 7
    assert flops.ir_loop_trips(ir, label="other") is None


def test_pareto_front_and_render_names():
    from mi_shprod.bench.render import build_parser, plot_pareto, plot_times  # noqa: F401  (the notebook's)
    from mi_shprod.bench.render_sweep import pareto
    rows = [dict(status="ok", shading_s=t, rel_mse=e) for t, e in
            ((1.0, 0.1), (2.0, 0.05), (3.0, 0.0499), (0.5, 0.2), (4.0, 0.2), (5.0, 0.01))]
    rows.append(dict(status="error: x", shading_s=0.1, rel_mse=0.0))
    assert pareto(rows) == [3, 0, 1, 5]      # 0.0499 is within 1 % of 0.05: not a new level
    assert build_parser().parse_args([]).scenes is None


def test_the_dispatcher_and_commands_load_no_drjit():
    """So that a command can still point DRJIT_CACHE_DIR at a fresh folder (no re-exec)."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    code = ("import sys, mi_shprod.bench.__main__ as m, importlib\n"
            "[importlib.import_module(mod) for mod, _ in m.COMMANDS.values()]\n"
            "print('drjit' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, PYTHONPATH=root), cwd=root)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "False"
