"""Gradients through shprt: every parameter with gradients enabled either receives
the gradient finite differences give, or the render raises GradientError naming
it; never a silent zero. Forward mode runs in a child process, so that a Dr.Jit
abort (which kills the process) fails one test instead of the whole run."""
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
from mi_shprod.prt.common.fingerprints import fingerprint, grad_enabled

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SPHERE_PLY = os.path.join(ROOT, "scenes", "assets", "sphere.ply")
pytestmark = [pytest.mark.usefixtures("mi_variant"),
              pytest.mark.skipif(not os.path.isfile(SPHERE_PLY), reason="scene assets not generated")]


def scene_dict(rfilter="box", ball_bsdf=None, w=32, h=24):
    """A textured-sky envmap, a PLY ball and an analytic floor (a rectangle, which
    has a ``to_world`` parameter; the PLY has ``vertex_positions``)."""
    T = mi.ScalarTransform4f
    rng = np.random.default_rng(0)
    env = (0.5 + rng.random((16, 32, 3))).astype(np.float32)
    env[:5] *= 3.0
    return {"type": "scene",
            "sensor": {"type": "perspective", "fov": 45,
                       "to_world": T().look_at(origin=[0, -4, 2.0], target=[0, 0, 0.5], up=[0, 0, 1]),
                       "sampler": {"type": "independent", "sample_count": 1},
                       "film": {"type": "hdrfilm", "width": w, "height": h, "rfilter": {"type": rfilter}}},
            "env": {"type": "envmap", "bitmap": mi.Bitmap(env)},
            "ball": {"type": "ply", "filename": SPHERE_PLY, "to_world": T().translate([0, 0, 0.8]).scale(0.5),
                     "bsdf": ball_bsdf or {"type": "diffuse",
                                           "reflectance": {"type": "rgb", "value": [0.7, 0.4, 0.3]}}},
            "floor": {"type": "rectangle", "to_world": T().scale(3),
                      "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.6, 0.6]}}}}


def shprt(**props):
    return mi.load_dict({"type": "shprt", "max_depth": 2, "progress": False, "cache": False,
                         "light_order": 3, "visibility_order": 3, "visibility_samples": 256,
                         "pixel_visibility_samples": 256, **props})


def _chain(ex):
    """The exception and its causes (mi.render wraps the integrator's error)."""
    while ex is not None:
        yield ex
        ex = ex.__cause__ or ex.__context__


# ------------------------------------------------------------------ the gradient guard

def test_grad_enabled_sees_every_kind_of_parameter_value():
    """Flat arrays, colours, tensors and transforms (no Dr.Jit array type: their
    values live in ``.matrix``) with gradients; Python values and scalar
    transforms without."""
    t = mi.Transform4f().translate([1, 2, 3])
    values = [mi.Float(1, 2), mi.Color3f(0.5), mi.TensorXf(np.ones((2, 2, 3), np.float32)), t]
    for v in values:
        assert not grad_enabled(v)
    dr.enable_grad(t.matrix)
    for v in values[:3]:
        dr.enable_grad(v)
    for v in values:
        assert grad_enabled(v), type(v)
    for v in (1.0, 3, "box", True, None, mi.ScalarTransform4f().scale(2)):
        assert not grad_enabled(v)


@pytest.mark.parametrize("key", ["floor.to_world", "ball.vertex_positions"])
def test_a_parameter_that_cannot_receive_a_gradient_raises_naming_it(key):
    """The visibility runs on the host: a gradient on a shape's geometry would be
    zero, and so would one on an emitter parameter the lighting's derivative does
    not cover. A transform (``to_world``) used to pass unseen; each must raise
    GradientError naming the parameter. (The envmap's data, scale and to_world do
    receive gradients: tests/prt/test_light_gradients.py.)"""
    scene = mi.load_dict(scene_dict())
    integ = shprt()
    params = mi.traverse(scene)
    dr.enable_grad(params[key])
    params.update()
    obj, name = key.split(".", 1)
    assert name in fingerprint(scene.emitters()[0] if obj == "env" else
                               next(s for s in scene.shapes() if s.id() == obj),
                               exclude_nested=obj != "env").grad_params
    with pytest.raises(Exception) as ex:
        mi.render(scene, params, integrator=integ, spp=1)
    errs = [e for e in _chain(ex.value) if isinstance(e, GradientError)]
    assert errs, repr(ex.value)
    msg = str(errs[0])
    assert f"'{obj}'" in msg and name in msg


# ------------------------------------------------------------------ forward mode, box filter

_CHILD = r"""
import json, sys
sys.path.insert(0, sys.argv[1])
import mi_shprod, drjit as dr, mitsuba as mi, numpy as np
mi.set_variant("llvm_ad_rgb")
import test_gradients as G
scene = mi.load_dict(G.scene_dict(rfilter=sys.argv[2]))
integ = G.shprt()
params = mi.traverse(scene)
key = "floor.bsdf.reflectance.value"
dr.enable_grad(params[key]); params.update()
dr.set_grad(params[key], mi.Color3f(1, 0, 0))
img = mi.render(scene, params, integrator=integ, spp=1, seed_grad=7)
fwd = float(dr.mean(dr.forward_to(img).array)[0])
dr.disable_grad(params[key]); params.update()
img = mi.render(scene, params, integrator=integ, spp=1)
dr.enable_grad(params[key]); params.update()
img = mi.render(scene, params, integrator=integ, spp=1, seed_grad=7)
dr.backward(dr.mean(img.array))
rev = float(np.array(dr.grad(params[key])).reshape(-1)[0])
dr.disable_grad(params[key])
base = [float(v) for v in np.array(params[key]).reshape(-1)]
def mean_at(r):
    params[key] = mi.Color3f(r, base[1], base[2]); params.update()
    return float(np.mean(np.array(mi.render(scene, integrator=integ, spp=1, seed=7))))
h = 0.05
fd = (mean_at(base[0] + h) - mean_at(base[0] - h)) / (2 * h)
print(json.dumps({"fwd": fwd, "rev": rev, "fd": fd}))
"""


@pytest.mark.parametrize("rfilter", ["box", "gaussian"])
def test_forward_mode_with_each_reconstruction_filter_matches_finite_differences(rfilter):
    """Forward-mode AD with the box filter aborted the process (a differentiated
    scatter into the shading result, whose lazy tangent the box filter's block
    put read in the same kernel). In a child process: it must finish, and the
    forward and reverse gradients of the mean image with respect to the floor's
    red reflectance must equal a central difference (the image is linear in it)
    of images rendered with the gradient pass's camera samples (``seed_grad``)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")]))
    r = subprocess.run([sys.executable, "-c", _CHILD, os.path.dirname(__file__), rfilter],
                       capture_output=True, text=True, timeout=300, env=env, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["fd"] > 0.01
    for mode in ("fwd", "rev"):
        assert abs(out[mode] - out["fd"]) < 1e-3 * out["fd"], out


# ------------------------------------------------------------------ BSDF parameters

SEED_GRAD = 7   # mi.render's gradient pass takes its own camera samples: finite differences use them


def _kappa(alpha):
    from mi_shprod.prt.transfer import brdf as B
    return B.kappa_for_width(B.lobe_width(mi.load_dict({"type": "roughconductor", "alpha": alpha})))


def test_the_lobe_projection_op_has_the_derivative_of_the_projection():
    """project_lobe_ad (the custom op: symbolic loops in all passes) against central
    differences of project_lobe at three view elevations of a coloured GGX lobe."""
    from mi_shprod.prt.transfer import brdf as B
    from mi_shprod.prt.transfer.lobe_ad import project_lobe_ad
    bsdf = mi.load_dict({"type": "roughconductor", "alpha": 0.2, "material": "Au"})
    shape = mi.load_dict({"type": "sphere", "bsdf": bsdf})
    n, kappa = 8, 3.0
    c = np.array([0.95, 0.6, 0.25])

    def si():
        s = B._canonical_si(np.stack([np.sqrt(1 - c * c), np.zeros(3), c], -1))
        s.shape = mi.ShapePtr(shape)
        return s
    rng = np.random.default_rng(3)
    w = [[mi.Float(rng.uniform(-1, 1, 3)) for _ in range(n * n)] for _ in range(3)]

    def loss(rho):
        return dr.sum(sum(r * x for rc, wc in zip(rho, w) for r, x in zip(rc, wc)))
    params = mi.traverse(bsdf)
    key = "alpha.value"
    dr.enable_grad(params[key])
    params.update()
    dr.backward(loss(project_lobe_ad(si(), n, 1.0, kappa, [params[key]])))
    rev = float(dr.grad(params[key])[0])
    dr.set_grad(params[key], 1.0)
    fwd = float(dr.forward_to(loss(project_lobe_ad(si(), n, 1.0, kappa, [params[key]])))[0])
    dr.disable_grad(params[key])

    def at(a):
        params[key] = a
        params.update()
        return float(loss(B.project_lobe(si(), n, 1.0, kappa))[0])
    h = 1e-3
    fd = (at(0.2 + h) - at(0.2 - h)) / (2 * h)
    assert abs(fd) > 1.0
    assert abs(rev - fd) < 1e-3 * abs(fd) and abs(fwd - fd) < 1e-3 * abs(fd), (rev, fwd, fd)


def _alpha_gradient(props, alpha, spp, mode):
    """d mean(image) / d alpha of the ball's roughconductor by AD (``mode``), with
    the central difference of images rendered without gradients (so with the lobe
    table where the plan has one), and the per-pixel scale of the difference."""
    import time
    scene = mi.load_dict(scene_dict(ball_bsdf={"type": "roughconductor", "alpha": alpha}))
    integ = mi.load_dict({"type": "shprt", "max_depth": 2, "progress": False, "cache": False, **props})
    params = mi.traverse(scene)
    key = "ball.bsdf.alpha.value"
    dr.enable_grad(params[key])
    params.update()
    t0 = time.perf_counter()
    if mode == "reverse":
        img = mi.render(scene, params, integrator=integ, spp=spp, seed_grad=SEED_GRAD)
        dr.backward(dr.mean(img.array))
        ad = float(dr.grad(params[key])[0])
    else:
        dr.set_grad(params[key], 1.0)
        img = mi.render(scene, params, integrator=integ, spp=spp, seed_grad=SEED_GRAD)
        ad = float(np.mean(np.array(dr.forward_to(img))))
    seconds = time.perf_counter() - t0
    dr.disable_grad(params[key])

    def at(a):
        params[key] = a
        params.update()
        return np.array(mi.render(scene, integrator=integ, spp=spp, seed=SEED_GRAD))
    h = 0.003
    d = (at(alpha + h) - at(alpha - h)) / (2 * h)
    return ad, float(d.mean()), float(np.abs(d).mean()), seconds, integ


@pytest.mark.parametrize("mode", ["reverse", "forward"])
def test_roughness_gradient_at_the_default_orders_matches_finite_differences(mode):
    """A roughconductor's alpha at the default (auto) orders: n_rho = n_L = 12 here.
    The lobe comes from its elevation table; the gradient pass recomputes the
    table's rows with the projection op, so it differentiates the image a render
    without gradients shades. It used to be silently zero (the table is host
    data), and per-point projection unrolled by AD did not finish in minutes.
    alpha = 0.32: the lobe's grading κ (a step function of alpha) is the same
    at alpha ± h, so the difference sees no jump."""
    alpha = 0.32
    assert _kappa(alpha - 0.003) == _kappa(alpha) == _kappa(alpha + 0.003)
    ad, fd, scale, seconds, integ = _alpha_gradient({}, alpha, 2, mode)
    ball = next(e for e in integ.state.entries if e.name == "ball")
    assert ball.brdf_order_raw == 12 and ball.brdf_record.table is not None and not ball.brdf_record.sampled
    assert abs(fd) > 0.01
    assert abs(ad - fd) < 0.01 * scale, (ad, fd, scale)
    assert seconds < 60, seconds   # bounded: unrolled by AD it ran for many minutes


def test_roughness_gradient_without_tables_matches_finite_differences():
    """brdf_tables off: each shading point's lobe is projected with the op."""
    ad, fd, scale, _, integ = _alpha_gradient({"brdf_tables": False, "brdf_order": 6,
                                               "light_order": 6, "visibility_order": 4}, 0.32, 1, "forward")
    assert next(e for e in integ.state.entries if e.name == "ball").brdf_record.table is None
    assert abs(fd) > 0.01
    assert abs(ad - fd) < 0.01 * scale, (ad, fd, scale)


@pytest.mark.parametrize("case", ["interreflection", "lobe sampling"])
def test_bsdf_gradients_that_would_be_incomplete_raise_naming_the_parameter(case):
    """Bounced light (precomputed on the host from the BSDFs) and lobes shaded by BSDF
    sampling do not carry BSDF gradients: the render raises instead of returning a
    gradient with a part missing."""
    bsdf = {"type": "roughconductor", "alpha": 0.3}
    props = dict(progress=False, cache=False, light_order=4, visibility_order=3, brdf_order=4)
    if case == "interreflection":
        props["max_depth"] = 3
    else:
        props.update(max_depth=2, lobe_sampling="ball")
    scene = mi.load_dict(scene_dict(ball_bsdf=bsdf))
    integ = mi.load_dict({"type": "shprt", **props})
    params = mi.traverse(scene)
    dr.enable_grad(params["ball.bsdf.alpha.value"])
    params.update()
    with pytest.raises(Exception) as ex:
        mi.render(scene, params, integrator=integ, spp=1)
    errs = [e for e in _chain(ex.value) if isinstance(e, GradientError)]
    assert errs, repr(ex.value)
    msg = str(errs[0])
    assert "'ball'" in msg and "alpha" in msg
    assert ("max_depth=2" in msg) if case == "interreflection" else ("lobe_sampling='never'" in msg)


def test_a_textured_roughness_gradient_matches_finite_differences():
    """alpha from a bitmap texture (a TensorXf nested in the BSDF; the lobe varies
    over the surface, so each shading point's is projected with the op): the
    gradient summed over the texels against the difference of a uniform shift."""
    rng = np.random.default_rng(1)
    tex = (0.25 + 0.15 * rng.random((4, 4, 1))).astype(np.float32)
    bsdf = {"type": "roughconductor", "alpha": {"type": "bitmap", "bitmap": mi.Bitmap(tex), "raw": True}}
    scene = mi.load_dict(scene_dict(ball_bsdf=bsdf))
    integ = mi.load_dict({"type": "shprt", "max_depth": 2, "progress": False, "cache": False,
                          "brdf_order": 6, "light_order": 6, "visibility_order": 4})
    params = mi.traverse(scene)
    key = "ball.bsdf.alpha.data"
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params, integrator=integ, spp=1, seed_grad=SEED_GRAD)
    dr.backward(dr.mean(img.array))
    ad = float(np.sum(np.array(dr.grad(params[key]))))
    assert next(e for e in integ.state.entries if e.name == "ball").brdf_record.table is None
    dr.disable_grad(params[key])

    def at(d):
        params[key] = mi.TensorXf(tex + d)
        params.update()
        return np.array(mi.render(scene, integrator=integ, spp=1, seed=SEED_GRAD))
    h = 0.003
    d = (at(h) - at(-h)) / (2 * h)
    assert abs(d.mean()) > 0.01
    assert abs(ad - d.mean()) < 0.01 * np.abs(d).mean(), (ad, d.mean())


@pytest.mark.parametrize("bsdf, key", [({"type": "principled", "roughness": 0.4}, "roughness.value"),
                                       ({"type": "roughplastic", "alpha": 0.25}, "diffuse_reflectance.value"),
                                       ({"type": "plastic"}, "diffuse_reflectance.value")])
def test_other_bsdf_parameters_match_finite_differences(bsdf, key):
    """A principled roughness (its lobe projected per point: the plan gives it no
    table), a rough and a smooth plastic's diffuse base (the smooth one's coating
    is shaded exactly at each hit)."""
    scene = mi.load_dict(scene_dict(ball_bsdf=bsdf))
    integ = mi.load_dict({"type": "shprt", "max_depth": 2, "progress": False, "cache": False,
                          "brdf_order": 6, "light_order": 6, "visibility_order": 4})
    params = mi.traverse(scene)
    key = "ball.bsdf." + key
    base = float(np.array(params[key]).reshape(-1)[0])
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params, integrator=integ, spp=1, seed_grad=SEED_GRAD)
    dr.backward(dr.mean(img.array))
    ad = float(np.sum(np.array(dr.grad(params[key]))))
    dr.disable_grad(params[key])
    T = type(params[key])

    def at(v):
        params[key] = T(v)
        params.update()
        return np.array(mi.render(scene, integrator=integ, spp=1, seed=SEED_GRAD))
    h = 0.003
    d = (at(base + h) - at(base - h)) / (2 * h)
    assert abs(d.mean()) > 0.005
    assert abs(ad - d.mean()) < 0.01 * np.abs(d).mean(), (ad, d.mean())


def test_a_parameter_the_plugin_differentiates_in_part_raises():
    """roughplastic's alpha: Mitsuba computes its transmittance tables from alpha
    without AD, so bsdf.eval's derivative is incomplete (for any integrator). The
    probe finds it and the render raises naming it."""
    scene = mi.load_dict(scene_dict(ball_bsdf={"type": "roughplastic", "alpha": 0.25}))
    params = mi.traverse(scene)
    dr.enable_grad(params["ball.bsdf.alpha"])
    params.update()
    with pytest.raises(Exception) as ex:
        mi.render(scene, params, integrator=shprt(brdf_order=4), spp=1)
    errs = [e for e in _chain(ex.value) if isinstance(e, GradientError)]
    assert errs, repr(ex.value)
    assert "'ball'" in str(errs[0]) and "alpha" in str(errs[0]) and "RoughPlastic" in str(errs[0])


def test_the_derivative_probe_restores_the_parameter_and_its_gradient():
    """derivative_check perturbs the BSDF's parameter through mi.traverse (which
    aliases the member) and must put back the very variable, gradient enabled,
    also when run with AD suspended (as in mi.render's primal pass)."""
    from mi_shprod.prt.transfer import lobe_ad
    bsdf = mi.load_dict({"type": "roughconductor", "alpha": 0.3})
    params = mi.traverse(bsdf)
    v = params["alpha.value"]
    dr.enable_grad(v)
    params.update()
    before = (v.index, v.index_ad)
    lobe_ad._CHECKED.pop(("RoughConductor", "alpha.value"), None)
    with dr.suspend_grad():
        assert lobe_ad.derivative_check(bsdf, "alpha.value") is None
    w = mi.traverse(bsdf)["alpha.value"]
    assert (w.index, w.index_ad) == before and float(w[0]) == pytest.approx(0.3)
    with dr.resume_grad():
        assert dr.grad_enabled(w)
    lobe_ad._CHECKED.pop(("RoughPlastic", "alpha"), None)
    assert "RoughPlastic" in lobe_ad.derivative_check(mi.load_dict({"type": "roughplastic", "alpha": 0.25}), "alpha")
