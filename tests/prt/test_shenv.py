"""The ``shenv`` emitter (SH coefficients as an environment): its radiance against
scipy's spherical harmonics, ``path`` under it against ``path`` under the same
band-limited map as an ``envmap`` (and band 0 against ``constant``), ``shprt``
against ``path`` on the same scene, its property errors, ``mi.traverse`` updates
(both integrators) and the gradients of :func:`coefficients_ad`."""
import math
import os

import numpy as np
import pytest

import mi_shprod  # noqa: F401  (registers 'shprt' and 'shenv')
import drjit as dr
import mitsuba as mi

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SPHERE_PLY = os.path.join(ROOT, "scenes", "assets", "sphere.ply")
pytestmark = [pytest.mark.usefixtures("mi_variant"),
              pytest.mark.skipif(not os.path.isfile(SPHERE_PLY), reason="scene assets not generated")]


def _real_sh_scipy(n, d):
    """Real orthonormal SH without the Condon-Shortley phase, flat index l² + l + m,
    θ from +z, from scipy's complex ``sph_harm_y`` (which has the phase)."""
    from scipy.special import sph_harm_y
    theta = np.arccos(np.clip(d[:, 2], -1, 1))
    phi = np.arctan2(d[:, 1], d[:, 0])
    out = np.zeros((d.shape[0], n * n))
    for l in range(n):
        for m in range(-l, l + 1):
            Y = sph_harm_y(l, abs(m), theta, phi)
            cs = (-1.0) ** abs(m)
            if m > 0:
                v = math.sqrt(2) * cs * Y.real
            elif m < 0:
                v = math.sqrt(2) * cs * Y.imag
            else:
                v = Y.real
            out[:, l * l + l + m] = v
    return out


def _rotation(axis, deg):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    return mi.ScalarTransform4f().rotate(a.tolist(), deg)


def _R(T):
    return np.array(T.matrix, dtype=np.float64).reshape(4, 4)[:3, :3]


def _coeffs(n=3, seed=0, dc=3.0):
    c = np.random.default_rng(seed).normal(size=(3, n * n)) * 0.3
    c[:, 0] = dc * np.array([1.0, 0.8, 1.2])
    return c


def _shenv(c, **kw):
    from mi_shprod.prt.lighting.shenv import shenv_dict
    return shenv_dict(c, **kw)


def _scene(env, integrator, w=32, h=24):
    T = mi.ScalarTransform4f
    return mi.load_dict({
        "type": "scene", "integrator": integrator,
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0, -4, 0.5], target=[0, 0, 0], up=[0, 0, 1]),
                   "sampler": {"type": "independent"},
                   "film": {"type": "hdrfilm", "width": w, "height": h, "rfilter": {"type": "box"}}},
        "ball": {"type": "ply", "filename": SPHERE_PLY,
                 "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.5, 0.3]}}},
        "env": env})


PATH = {"type": "path", "max_depth": 2}


def _shprt(**kw):
    return {"type": "shprt", "max_depth": 2, "progress": False, "cache": False, "visibility_order": 1, **kw}


def _render(scene, spp, seed=0):
    return np.asarray(mi.render(scene, spp=spp, seed=seed), dtype=np.float64)


def _rel(a, b):
    return float(np.abs(a - b).mean() / np.abs(b).mean())


# ------------------------------------------------------------------ radiance

def test_eval_matches_scipy_sh_at_rotated_directions():
    """F(d) = scale · Σ c y(to_world⁻¹ d) per channel, against scipy's basis."""
    from mi_shprod.prt.lighting.emitters import eval_radiance
    c = _coeffs(4, seed=1)
    T = _rotation([1, 2, 3], 40)
    em = mi.load_dict(_shenv(c, scale=1.5, to_world=T))
    d = np.random.default_rng(2).normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    got = eval_radiance(em, d)
    ref = 1.5 * c @ _real_sh_scipy(4, d @ _R(T)).T      # row-wise Rᵀ d
    assert np.abs(got - ref).max() < 1e-5 * np.abs(ref).max()


def test_grey_and_channels_last_layouts_are_accepted():
    from mi_shprod.prt.lighting.emitters import eval_radiance
    g = np.random.default_rng(3).normal(size=9)
    d = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]])
    a = eval_radiance(mi.load_dict(_shenv(g)), d)
    b = eval_radiance(mi.load_dict({"type": "shenv", "coeffs": mi.TensorXf(np.tile(g[:, None], (1, 3)))}), d)
    ref = g @ _real_sh_scipy(3, d).T
    assert np.allclose(a, ref[None], atol=1e-5) and np.allclose(b, a, atol=1e-6)


def test_traverse_exposes_coeffs_scale_and_to_world():
    em = mi.load_dict(_shenv(_coeffs(3)))
    p = mi.traverse(em)
    assert tuple(p["coeffs"].shape) == (9, 3) and isinstance(p["coeffs"], mi.TensorXf)
    assert p.flags("coeffs") & mi.ParamFlags.NonDifferentiable.value == 0
    assert "scale" in p and "to_world" in p
    assert em.is_environment()


def test_setting_coeffs_of_another_order_or_layout():
    """A new order through mi.traverse re-derives it; a [C, n²] tensor with gradients
    is brought to [n², C] by gathers, so its gradients still arrive."""
    from mi_shprod.prt.lighting.shenv import coefficients_ad, world_coefficients
    em = mi.load_dict(_shenv(_coeffs(3)))
    c2 = np.random.default_rng(1).normal(size=(3, 16))
    t = mi.TensorXf(c2.astype(np.float32))
    dr.enable_grad(t)
    p = mi.traverse(em)
    p["coeffs"] = t
    p.update()
    assert em.n == 4 and tuple(mi.traverse(em)["coeffs"].shape) == (16, 3)
    assert np.allclose(world_coefficients(em), c2, atol=1e-6)
    dr.backward(coefficients_ad(em)[1][5])
    g = np.asarray(dr.grad(t)).reshape(3, 16)
    assert g[1, 5] == 1.0 and np.count_nonzero(g) == 1


# ------------------------------------------------------------------ path

def test_band_zero_is_the_constant_environment_under_path():
    L = np.array([0.8, 1.0, 1.3])
    c = (2.0 * math.sqrt(math.pi) * L)[:, None]           # f_00 = 2√π L
    a = _render(_scene(_shenv(c), PATH), 64)
    b = _render(_scene({"type": "constant", "radiance": {"type": "rgb", "value": L.tolist()}}, PATH), 64)
    assert np.allclose(a[0, 0], L, rtol=1e-5)            # a background pixel
    assert _rel(a, b) < 0.02


def test_path_under_shenv_matches_path_under_the_band_limited_envmap():
    """The shenv evaluated on an envmap's pixels (Mitsuba's layout: row j at
    θ = jπ/(H-1), column i at φ = (i+½)2π/W, Y-up), rendered as an envmap."""
    from mi_shprod.geometry import envmap_angles, envmap_directions
    c = _coeffs(4, seed=4, dc=6.0)
    T = _rotation([0, 1, 1], 25)
    H, W = 65, 128
    th, ph = envmap_angles(np.arange(H), np.arange(W), H, W)
    d = envmap_directions(th, ph).reshape(-1, 3)
    bmp = (c @ _real_sh_scipy(4, d @ _R(T)).T).T.reshape(H, W, 3)
    assert bmp.min() > 0
    a = _render(_scene(_shenv(c, to_world=T), PATH), 128)
    b = _render(_scene({"type": "envmap", "bitmap": mi.Bitmap(bmp.astype(np.float32))}, PATH), 128)
    assert _rel(a, b) < 0.02, _rel(a, b)
    assert abs(a.mean() / b.mean() - 1) < 0.005


# ------------------------------------------------------------------ shprt

def test_shprt_matches_path_on_a_shenv_scene():
    c = _coeffs(3, seed=5)
    env = _shenv(c, to_world=_rotation([1, 0, 1], 60), scale=0.7)
    a = _render(_scene(env, PATH), 256)
    s = _scene(env, _shprt())
    b = _render(s, 4)
    assert s.integrator().plan.lighting.kind == "shenv"
    assert s.integrator().plan.lighting.order == 3
    assert _rel(b, a) < 0.03, _rel(b, a)
    assert abs(b.mean() / a.mean() - 1) < 0.005


def test_shprt_lighting_is_the_rotated_scaled_coefficients():
    from mi_shprod.prt.lighting.projection import project_lighting
    from mi_shprod.rotation import sh_rotation
    c = _coeffs(4, seed=6)
    T = _rotation([2, -1, 1], 70)
    L = project_lighting(_scene(_shenv(c, to_world=T, scale=2.0), PATH))
    ref = 2.0 * c @ sh_rotation(_R(T), 4).T
    assert L.kind == "shenv" and L.order == 4 and L.direct == []
    assert np.allclose(L.coeffs, ref, atol=1e-5)
    assert math.isclose(L.energy, float(np.sum(ref ** 2)), rel_tol=1e-5)
    assert project_lighting(_scene(_shenv(c), PATH), order=2).order == 2     # light_order caps it


def test_traverse_updates_rerender_in_path_and_shprt():
    """coeffs x 2 doubles both images (same seed: path is linear in the radiance);
    a new to_world relights shprt like path."""
    c = _coeffs(3, seed=7)
    sp, ss = _scene(_shenv(c), PATH), _scene(_shenv(c), _shprt())
    a0, b0 = _render(sp, 16), _render(ss, 4)
    for s in (sp, ss):
        p = mi.traverse(s)
        p["env.coeffs"] = mi.TensorXf(np.ascontiguousarray(2 * c.T, dtype=np.float32))
        p.update()
    a1, b1 = _render(sp, 16), _render(ss, 4)
    assert np.allclose(a1, 2 * a0, rtol=1e-4, atol=1e-5)
    assert np.allclose(b1, 2 * b0, rtol=1e-3, atol=1e-4)
    T = _rotation([1, 1, 0], 90)
    for s in (sp, ss):
        p = mi.traverse(s)
        p["env.to_world"] = mi.Transform4f(np.array(T.matrix))
        p["env.scale"] = 0.5
        p.update()
    a2, b2 = _render(sp, 256), _render(ss, 4)
    assert np.abs(b2 - b1).max() > 0.05
    assert _rel(b2, a2) < 0.03


# ------------------------------------------------------------------ files

def test_filename_npy_and_image(tmp_path):
    from mi_shprod.prt.lighting.projection import project_envmap
    from mi_shprod.prt.lighting.shenv import world_coefficients
    c = _coeffs(3, seed=8)
    np.save(tmp_path / "c.npy", c)
    em = mi.load_dict({"type": "shenv", "filename": str(tmp_path / "c.npy")})
    assert np.allclose(world_coefficients(em), c, atol=1e-6)
    img = (0.5 + np.random.default_rng(9).random((16, 32, 3))).astype(np.float32)
    mi.Bitmap(img).write(str(tmp_path / "sky.exr"))
    em = mi.load_dict({"type": "shenv", "filename": str(tmp_path / "sky.exr"), "order": 4})
    ref, _, _ = project_envmap(mi.load_dict({"type": "envmap", "filename": str(tmp_path / "sky.exr")}), 4)
    assert em.n == 4 and np.allclose(world_coefficients(em), ref, atol=1e-5)
    auto = mi.load_dict({"type": "shenv", "filename": str(tmp_path / "sky.exr"), "order": "auto",
                         "tolerance": 0.05})
    assert 1 <= auto.n <= 12


# ------------------------------------------------------------------ errors

@pytest.mark.parametrize("props, name", [
    ({"coeffs": np.ones((3, 5), np.float32)}, "'coeffs'"),          # 5 is no square
    ({"coeffs": np.full((3, 4), np.nan, np.float32)}, "'coeffs' must be finite"),
    ({"coeffs": np.ones((2, 2, 2), np.float32)}, "'coeffs'"),
    ({"filename": "x.exr", "order": 0}, "'order'"),
    ({"coeffs": np.ones((3, 4), np.float32), "order": 2}, "'order'"),
    ({"coeffs": np.ones((3, 4), np.float32), "to_world": lambda: mi.ScalarTransform4f().scale(2)}, "'to_world'"),
    ({}, "'coeffs'"),
])
def test_bad_properties_name_the_property(props, name):
    from mi_shprod.prt.lighting.shenv import shenv_class
    props = {k: mi.TensorXf(v) if isinstance(v, np.ndarray) else v() if callable(v) else v
             for k, v in props.items()}
    p = mi.Properties("shenv")
    for k, v in props.items():
        p[k] = v
    with pytest.raises(ValueError, match=name):
        shenv_class()(p)
    with pytest.raises((RuntimeError, ValueError), match=name):     # the parser wraps it
        mi.load_dict({"type": "shenv", **props})


def test_parse_coeffs_errors():
    from mi_shprod.prt.lighting.shenv import parse_coeffs
    with pytest.raises(ValueError, match="'coeffs'.*square"):
        parse_coeffs(np.ones(7))
    with pytest.raises(ValueError, match="finite"):
        parse_coeffs(np.array([np.inf, 0, 0, 0]))
    assert parse_coeffs(np.ones((4, 3))).shape == (3, 4)


# ------------------------------------------------------------------ gradients

def test_coefficients_ad_values_and_gradients():
    """The AD coefficients equal the host lighting; dr.backward of Σ w·c_world gives
    d/dcoeffs = scale · Dᵀ w (D: the core's sh_rotation) and d/dscale = Σ w·c_world / scale."""
    from mi_shprod.prt.lighting.shenv import coefficients_ad, world_coefficients
    from mi_shprod.rotation import sh_rotation
    n, s = 3, 1.7
    c = _coeffs(n, seed=10)
    T = _rotation([1, -2, 0.5], 50)
    em = mi.load_dict(_shenv(c, to_world=T, scale=s))
    p = mi.traverse(em)
    dr.enable_grad(p["coeffs"])
    dr.enable_grad(p["scale"])
    p.update()
    out = coefficients_ad(em)
    assert len(out) == 3 and all(len(r) == n * n and dr.width(r[0]) == 1 for r in out)
    vals = np.array([[float(v[0]) for v in row] for row in out])
    assert np.allclose(vals, world_coefficients(em), atol=1e-5)
    w = np.random.default_rng(11).normal(size=(3, n * n))
    loss = sum(float(w[ch, i]) * out[ch][i] for ch in range(3) for i in range(n * n))
    dr.backward(loss)
    D = sh_rotation(_R(T), n)
    g_ref = s * (w @ D)                                    # [C, n²]
    g = np.asarray(dr.grad(p["coeffs"]).array).reshape(n * n, 3).T
    assert np.allclose(g, g_ref, atol=1e-4)
    assert math.isclose(float(dr.grad(p["scale"])[0]), float(np.sum(w * vals)) / s, rel_tol=1e-4)


def test_eval_is_differentiable_in_coeffs():
    """dF(d)/dc_i = scale · y_i(R⁻¹ d): the gradient path ``prb`` uses."""
    c = _coeffs(3, seed=12)
    em = mi.load_dict(_shenv(c, scale=2.0))
    p = mi.traverse(em)
    dr.enable_grad(p["coeffs"])
    p.update()
    d = np.array([0.36, 0.48, 0.8])
    si = dr.zeros(mi.SurfaceInteraction3f, 1)
    si.wi = mi.Vector3f(*(-d).tolist())
    dr.backward(dr.sum(em.eval(si)[0]))
    g = np.asarray(dr.grad(p["coeffs"]).array).reshape(9, 3)
    assert np.allclose(g[:, 0], 2.0 * _real_sh_scipy(3, d[None])[0], atol=1e-5)
    assert np.allclose(g[:, 1:], 0.0)


# ------------------------------------------------------------------ variants

def test_mono_takes_grey_coefficients_and_spectral_is_refused():
    from mi_shprod.sh import Y00
    mi.set_variant("llvm_ad_mono")          # the mi_variant fixture restores the variant
    from mi_shprod.prt.lighting.emitters import eval_radiance
    em = mi.load_dict({"type": "shenv", "coeffs": mi.TensorXf(np.array([1.0, 0, 0.5, 0], np.float32))})
    assert tuple(mi.traverse(em)["coeffs"].shape) == (4, 1)
    assert np.allclose(eval_radiance(em, np.array([[0.0, 0.0, 1.0]])),
                       Y00 + 0.5 * math.sqrt(3 / (4 * math.pi)), atol=1e-6)
    mi.set_variant("llvm_ad_spectral")
    with pytest.raises(RuntimeError, match="'llvm_ad_spectral' variant is not supported"):
        mi.load_dict({"type": "shenv", "coeffs": mi.TensorXf(np.ones(4, np.float32))})
