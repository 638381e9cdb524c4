"""Gradients to the lighting through shprt: an envmap's ``data``, ``scale`` and
``to_world``, a constant emitter's radiance and a directional light's irradiance
and direction, reverse and forward, against central differences of images
rendered with the gradient pass's camera samples (``seed_grad``; shprt is
deterministic, and linear in ``data``, ``scale`` and radiance, so a large step
is exact); against ``prb`` on a convex diffuse scene; and the renders that
refuse them, naming the parameter and the reason."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

import mi_shprod  # noqa: F401  (registers 'shprt')
import drjit as dr
import mitsuba as mi

from mi_shprod.prt.common.errors import GradientError

sys.path.insert(0, os.path.dirname(__file__))
from test_gradients import ROOT, SPHERE_PLY, scene_dict, shprt, _chain  # noqa: E402

pytestmark = [pytest.mark.usefixtures("mi_variant"),
              pytest.mark.skipif(not os.path.isfile(SPHERE_PLY), reason="scene assets not generated")]

SEED_GRAD = 7
H, W = 24, 32


def _weights(mask=None, seed=1):
    w = np.random.default_rng(seed).random((H, W, 3)).astype(np.float32)
    return w if mask is None else w * mask[..., None]


def _object_mask(scene):
    """Pixels whose every camera sample hits an object (eroded hit mask): the
    background's own gradient is Mitsuba's envmap lookup, whose derivative with
    respect to to_world has kinks a central difference straddles."""
    from scipy.ndimage import binary_erosion
    depth = mi.render(scene, integrator=mi.load_dict({"type": "aov", "aovs": "dd:depth"}), spp=1)
    return binary_erosion(np.array(depth)[..., 0] > 0, np.ones((3, 3))).astype(np.float32)


def _loss_fd(scene, integ, params, wts):
    """The weighted mean image (float64 on the host) rendered with seed SEED_GRAD."""
    with dr.suspend_grad():
        img = mi.render(scene, params, integrator=integ, spp=2, seed=SEED_GRAD)
    return float((np.array(img, dtype=np.float64) * wts).mean())


def _loss_ad(scene, integ, params, wts):
    img = mi.render(scene, params, integrator=integ, spp=2, seed_grad=SEED_GRAD)
    return dr.mean(img * mi.TensorXf(wts), axis=None)


def _tensor_gradient_check(scene, integ, key, entries, wts, h, spp=2, rtol=1e-3):
    """Reverse-mode gradient of the weighted mean image with respect to the tensor
    parameter ``key`` at ``entries`` against central differences of step ``h``
    (the image is linear in it: the step's size does not matter)."""
    params = mi.traverse(scene)
    base = np.array(params[key])
    x = mi.TensorXf(base)
    dr.enable_grad(x)
    params[key] = x
    params.update()
    img = mi.render(scene, params, integrator=integ, spp=spp, seed_grad=SEED_GRAD)
    dr.backward(dr.mean(img * mi.TensorXf(wts), axis=None))
    G = dr.grad(x).numpy()
    for e in entries:
        vals = []
        for s in (h, -h):
            d = base.copy()
            d[e] += s
            params[key] = mi.TensorXf(d)
            params.update()
            with dr.suspend_grad():
                img = mi.render(scene, params, integrator=integ, spp=spp, seed=SEED_GRAD)
            vals.append(float((np.array(img, dtype=np.float64) * wts).mean()))
        fd = (vals[0] - vals[1]) / (2 * h)
        assert abs(fd) > 1e-6, (e, fd)
        assert abs(G[e] - fd) < rtol * abs(fd) + 1e-9, (e, G[e], fd)
    params[key] = mi.TensorXf(base)
    params.update()


@pytest.mark.parametrize("mode", ["pixel", "vertex"])
def test_envmap_data_gradient_matches_finite_differences(mode):
    """Reverse mode through the Dr.Jit twin of the projection: three pixels (near
    the pole, in the body and at a wrap column), object and background pixels."""
    scene = mi.load_dict(scene_dict())
    _tensor_gradient_check(scene, shprt(sun_threshold=0, shading=mode), "env.data",
                           [(2, 5, 0), (8, 20, 1), (12, 32, 2)], _weights(), 1.0)


def test_envmap_scale_and_rotation_gradients_match_finite_differences():
    """``scale`` (the image is linear in it) and a rotation angle of ``to_world``
    (through the SH rotation's derivative; a small central step) on object pixels."""
    scene = mi.load_dict(scene_dict())
    integ = shprt(sun_threshold=0)
    params = mi.traverse(scene)
    wts = _weights(_object_mask(scene))
    s = mi.Float(1.3)
    dr.enable_grad(s)
    params["env.scale"] = s
    params.update()
    dr.backward(_loss_ad(scene, integ, params, wts))
    g = float(dr.grad(s)[0])
    vals = []
    for v in (1.3 + 0.2, 1.3 - 0.2):
        params["env.scale"] = mi.Float(v)
        params.update()
        vals.append(_loss_fd(scene, integ, params, wts))
    fd = (vals[0] - vals[1]) / 0.4
    assert fd > 1e-3 and abs(g - fd) < 1e-4 * fd, (g, fd)

    axis = (np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])).tolist()

    def turn(a):
        params["env.to_world"] = mi.Transform4f().rotate(axis, a)
        params.update()
    a = mi.Float(10.0)
    dr.enable_grad(a)
    turn(a)
    dr.backward(_loss_ad(scene, integ, params, wts))
    g = float(dr.grad(a)[0])
    vals = []
    for v in (10.1, 9.9):
        turn(v)
        vals.append(_loss_fd(scene, integ, params, wts))
    fd = (vals[0] - vals[1]) / 0.2
    assert abs(fd) > 1e-5 and abs(g - fd) < 1e-2 * abs(fd), (g, fd)


def _constant_scene(floor=True):
    d = scene_dict()
    d.pop("env")
    if not floor:
        d.pop("floor")
    d["sky"] = {"type": "constant", "radiance": {"type": "rgb", "value": [0.4, 0.5, 0.6]}}
    d["sun"] = {"type": "directional", "direction": [0.3, 0.4, -1.0],
                "irradiance": {"type": "rgb", "value": [2.0, 1.8, 1.5]}}
    return mi.load_dict(d)


@pytest.mark.parametrize("key", ["sky.radiance.value", "sun.irradiance.value"])
def test_constant_and_directional_radiance_gradients_match_finite_differences(key):
    scene = _constant_scene()
    integ = shprt()
    params = mi.traverse(scene)
    wts = _weights()
    base = [float(v) for v in np.array(params[key]).reshape(-1)]
    x = mi.Color3f(*base)
    dr.enable_grad(x)
    params[key] = x
    params.update()
    dr.backward(_loss_ad(scene, integ, params, wts))
    g = np.array(dr.grad(x)).reshape(-1)
    for c in range(3):
        vals = []
        for h in (0.1, -0.1):
            v = list(base)
            v[c] += h
            params[key] = mi.Color3f(*v)
            params.update()
            vals.append(_loss_fd(scene, integ, params, wts))
        fd = (vals[0] - vals[1]) / 0.2
        assert fd > 1e-4 and abs(g[c] - fd) < 1e-3 * fd, (c, g[c], fd)


def test_directional_light_direction_gradient_matches_finite_differences():
    """On the ball alone: its shadow on a floor would move with the light, a
    visibility discontinuity that a central difference sees and AD (as prb's)
    does not differentiate; the convex ball's terminator is smooth (f cos → 0)."""
    scene = _constant_scene(floor=False)
    integ = shprt()
    params = mi.traverse(scene)
    wts = _weights(_object_mask(scene))
    d0 = np.array([0.3, 0.4, -1.0])

    def aim(a):
        params["sun.to_world"] = mi.Transform4f().rotate([1, 0, 0], a) @ \
            mi.Transform4f().look_at(origin=[0, 0, 0], target=d0.tolist(), up=[0, 1, 0])
        params.update()
    a = mi.Float(0.0)
    dr.enable_grad(a)
    aim(a)
    dr.backward(_loss_ad(scene, integ, params, wts))
    g = float(dr.grad(a)[0])
    vals = []
    for v in (0.2, -0.2):
        aim(v)
        vals.append(_loss_fd(scene, integ, params, wts))
    fd = (vals[0] - vals[1]) / 0.4
    assert abs(fd) > 1e-5 and abs(g - fd) < 2e-2 * abs(fd), (g, fd)


_FORWARD = r"""
import json, sys
sys.path.insert(0, sys.argv[1])
import numpy as np, drjit as dr, mitsuba as mi
import mi_shprod
mi.set_variant("llvm_ad_rgb")
import test_gradients as G
scene = mi.load_dict(G.scene_dict())
integ = G.shprt(sun_threshold=0)
params = mi.traverse(scene)
x = mi.TensorXf(params["env.data"]); dr.enable_grad(x); params["env.data"] = x; params.update()
delta = np.zeros(x.shape, np.float32); delta[4:9, 6:20] = 1.0
dr.set_grad(x, mi.TensorXf(delta))
img = mi.render(scene, params, integrator=integ, spp=2, seed_grad=7)
fwd = float(dr.mean(dr.forward_to(img), axis=None).array[0])
base = np.array(dr.detach(x))
def at(h):
    params["env.data"] = mi.TensorXf(base + h * delta); params.update()
    with dr.suspend_grad():
        return float(np.array(mi.render(scene, params, integrator=integ, spp=2, seed=7), dtype=np.float64).mean())
print(json.dumps({"fwd": fwd, "fd": (at(0.5) - at(-0.5)) / 1.0}))
"""


def test_forward_mode_envmap_data_matches_finite_differences():
    """Forward mode along a block of pixels (in a child process: a Dr.Jit abort
    fails one test, not the run)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")]))
    r = subprocess.run([sys.executable, "-c", _FORWARD, os.path.dirname(__file__)],
                       capture_output=True, text=True, timeout=300, env=env, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["fd"] > 1e-3
    assert abs(out["fwd"] - out["fd"]) < 1e-3 * out["fd"], out


def test_envmap_gradient_agrees_with_prb_on_a_convex_diffuse_ball():
    """Direct light only (max_depth 2) on a diffuse ball alone (no occluder, so V ≡ 1):
    the derivative of the mean image along smooth perturbations of the bitmap (its
    bands ≤ 2, which the order-3 lighting and the cosine lobe carry exactly) from
    shprt equals prb's, within prb's Monte-Carlo error."""
    d = scene_dict(w=24, h=24)
    d.pop("floor")
    scene = mi.load_dict(d)
    params = mi.traverse(scene)
    base = np.array(params["env.data"])
    Hm, Wm = base.shape[0], base.shape[1] - 2
    th = (np.arange(Hm) * np.pi / (Hm - 1))[:, None]
    ph = ((np.arange(-1, Wm + 1) + 0.5) * 2 * np.pi / Wm)[None, :]
    # band-1 functions of the map's local frame (cos θ, sin θ cos φ, sin θ sin φ)
    dirs = [np.cos(th) + 0 * ph, np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph)]
    grads = {}
    for name, integ, spp in (("shprt", shprt(sun_threshold=0, brdf_order=3), 2),
                             ("prb", mi.load_dict({"type": "prb", "max_depth": 2}), 256)):
        x = mi.TensorXf(base)
        dr.enable_grad(x)
        params["env.data"] = x
        params.update()
        img = mi.render(scene, params, integrator=integ, spp=spp, seed_grad=SEED_GRAD)
        dr.backward(dr.mean(img, axis=None))
        grads[name] = dr.grad(x).numpy()
    params["env.data"] = mi.TensorXf(base)
    params.update()
    for k, fn in enumerate(dirs):
        delta = np.repeat(fn[..., None], 3, axis=2)
        a, b = float((grads["shprt"] * delta).sum()), float((grads["prb"] * delta).sum())
        assert abs(a - b) < 0.01 * abs(a) + 1e-3 * float(np.abs(grads["shprt"]).sum()), (k, a, b)


def test_albedo_gradient_agrees_with_prb_on_a_convex_diffuse_ball():
    """A material parameter against prb the same way: the diffuse reflectance's
    gradient of the mean image (direct light, V ≡ 1; the cosine lobe and the
    lighting at order 8, whose truncation leaves well under 1 % of the integral)."""
    d = scene_dict(w=24, h=24)
    d.pop("floor")
    scene = mi.load_dict(d)
    params = mi.traverse(scene)
    key = "ball.bsdf.reflectance.value"
    base = mi.Color3f(params[key])
    grads = {}
    for name, integ, spp in (("shprt", shprt(sun_threshold=0, brdf_order=8, light_order=8), 2),
                             ("prb", mi.load_dict({"type": "prb", "max_depth": 2}), 256)):
        x = mi.Color3f(base)
        dr.enable_grad(x)
        params[key] = x
        params.update()
        img = mi.render(scene, params, integrator=integ, spp=spp, seed_grad=SEED_GRAD)
        dr.backward(dr.mean(img, axis=None))
        grads[name] = np.array(dr.grad(x)).reshape(-1)
    a, b = grads["shprt"], grads["prb"]
    assert np.all(a > 0.01)
    assert np.abs(a - b).max() < 0.01 * a.max(), (a, b)


# ------------------------------------------------------------------ refusals

def _raises(scene, params, integ, *words):
    with pytest.raises(Exception) as ex:
        img = mi.render(scene, params, integrator=integ, spp=1, seed_grad=SEED_GRAD)
        dr.backward(dr.mean(img, axis=None))
    errs = [e for e in _chain(ex.value) if isinstance(e, GradientError)]
    assert errs, repr(ex.value)
    for w in words:
        assert w in str(errs[0]), (w, str(errs[0]))


def test_lighting_gradients_with_bounced_light_raise():
    scene = mi.load_dict(scene_dict())
    params = mi.traverse(scene)
    dr.enable_grad(params["env.scale"])
    params.update()
    _raises(scene, params, shprt(sun_threshold=0, max_depth=3), "env", "scale", "max_depth=3")


def test_lighting_gradients_with_a_split_sun_raise():
    """A sun split off the map is taken from the bitmap on the host: refused."""
    d = scene_dict()
    env = np.full((16, 32, 3), 0.2, np.float32)
    env[4, 10] = 5000.0
    d["env"] = {"type": "envmap", "bitmap": mi.Bitmap(env)}
    scene = mi.load_dict(d)
    params = mi.traverse(scene)
    dr.enable_grad(params["env.data"])
    params.update()
    _raises(scene, params, shprt(sun_threshold=10.0), "env", "data", "sun_threshold=0")


def test_shenv_coefficient_gradients_match_finite_differences():
    """The first-class SH lighting: gradients on an shenv's coefficients (the
    image is linear in them) and on its rotation, the pixel products and the
    visible background both."""
    from mi_shprod.prt.lighting.shenv import shenv_dict
    rng = np.random.default_rng(3)
    n = 3
    c0 = 0.3 * rng.standard_normal((3, n * n))
    c0[:, 0] = 2.0
    d = scene_dict()
    d["env"] = shenv_dict(c0, to_world=mi.ScalarTransform4f().rotate([0, 0, 1], 20))
    scene = mi.load_dict(d)
    _tensor_gradient_check(scene, shprt(), "env.coeffs", [(0, 0), (2, 1), (7, 2)], _weights(), 0.5)


def test_a_local_light_gradient_raises_naming_it():
    """Local lights are read on the host for the bounced light and their samples
    are not differentiated: a gradient on a point light's intensity is refused."""
    d = scene_dict()
    d["lamp"] = {"type": "point", "position": [1.0, -1.0, 2.5], "intensity": {"type": "rgb", "value": 5.0}}
    scene = mi.load_dict(d)
    params = mi.traverse(scene)
    dr.enable_grad(params["lamp.intensity.value"])
    params.update()
    _raises(scene, params, shprt(sun_threshold=0), "lamp", "intensity")


def test_envmap_gradient_with_a_moving_shadow_field_matches_finite_differences():
    """With a dynamic shape, lanes in range of its field shade a product of more
    inputs (the field joins V and ρ): the gradient pass projects that product to
    the lighting's order too."""
    from test_shadow_fields import _props, _scene
    scene = _scene()
    integ = mi.load_dict(_props(dynamic="ball", sun_threshold=0))
    wts = np.random.default_rng(1).random((30, 40, 3)).astype(np.float32)
    _tensor_gradient_check(scene, integ, "env.data", [(3, 5, 0)], wts, 1.0, spp=1)
    assert max(integ.timings["lanes_by_k"]) >= 4          # lanes with the field in the product
