"""shprt's interreflection against Mitsuba's path tracer at the same ``max_depth``.

* The bounced light alone: ``path`` at max_depth 3 minus ``path`` at 2 (two
  independent estimates, so the difference's standard error is known) against
  shprt's ``indirect`` AOV at max_depth 3, per shape, on a smooth mesh on a floor
  under a constant environment and under a sky whose sun is shaded exactly
  (``sun_threshold``): the sun's bounce included.
* The whole image at path's default depth (-1) on the validation scenes: within the
  noise bound of the comparison (``excess`` = rel. MSE / the comparison's own noise,
  see tests/validation/test_validation.py) and no worse than the direct-light model
  against ``path`` at max_depth 2; and the error against ``path`` at its default
  depth falls as shprt's max_depth rises (2, 3, -1).
"""
import os

import numpy as np
import pytest

import mi_shprod  # noqa: F401
import mitsuba as mi

from mi_shprod import validation as V

pytestmark = [pytest.mark.usefixtures("mi_variant"), pytest.mark.slow]

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CACHE = os.environ.get("MI_SHPROD_CACHE") or os.path.join(ROOT, ".cache", "mi_shprod")


def say(*a):
    print(*a, flush=True)


def smooth_ball_on_floor(tmp_path, sky: bool):
    from mi_shprod.scenegen import envmaps as E
    from mi_shprod.scenegen import meshes as M
    T = mi.ScalarTransform4f
    v, f, _ = M.icosphere(4)
    path = str(tmp_path / "ball.ply")
    M.write_ply(path, v, f, normals=M.vertex_normals(v, f))
    env = {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}} if not sky else \
        {"type": "envmap", "bitmap": mi.Bitmap(E.sky_envmap(128, 256, sun_dir=[0.5, -0.6, 0.62], sun_radius_deg=1.5,
                                                             sun_radiance=2500.0, glow=0.0))}
    return mi.load_dict({
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0, -4.2, 2.6], target=[0, 0, 0.5], up=[0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": 48, "height": 36, "rfilter": {"type": "box"}}},
        "env": env,
        "ball": {"type": "ply", "filename": path, "to_world": T().translate([0, 0, 0.75]).scale(0.6),
                 "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.6, 0.5]}}},
        "floor": {"type": "rectangle", "to_world": T().scale(3),
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.6}}}}, optimize=False)


@pytest.mark.parametrize("sky", [False, True], ids=["constant", "sky+sun"])
def test_bounced_light_matches_path_three_minus_two(tmp_path, sky):
    scene = smooth_ball_on_floor(tmp_path, sky)
    sm = V.shape_map(scene)
    r2 = V.reference(scene, spp=256, seeds=8, max_depth=2, cache=False)
    r3 = V.reference(scene, spp=256, seeds=8, max_depth=3, cache=False)
    integ = mi.load_dict({"type": "shprt", "max_depth": 3, "cache": False, "progress": False, "aovs": "indirect",
                          "clamp_negative": False, **({"sun_threshold": 50.0} if sky else {})})
    img = np.asarray(mi.render(scene, integrator=integ, spp=16))
    if sky:
        assert len(integ.plan.lighting.direct) == 1          # the sun is shaded exactly, and bounces
    bounced = img[..., 3:6]
    for name in ("ball", "floor"):
        m = sm.shape(name)
        want = float((r3.mean - r2.mean)[m].mean())
        se = float(np.sqrt(np.sum(r3.stderr[m] ** 2 + r2.stderr[m] ** 2))) / m.sum() / 3
        got = float(bounced[m].mean())
        say(f"{'sky' if sky else 'constant'} {name}: bounced light path(3)-path(2) {want:.5f} ± {se:.5f}, "
            f"shprt {got:.5f} (ratio {got / want:.4f})")
        assert want > 5 * se
        assert abs(got - want) < 0.03 * want + 3 * se


def ref_of(path, depth, **res):
    return V.reference(path, spp=128, seeds=tuple(range(1001, 1009)), max_depth=depth, cache_dir=CACHE, **res)


def excess(path, scene, mask, shprt_depth, path_depth, **res):
    props = V.prt_properties(path)
    integ = mi.load_dict({"type": "shprt", "progress": False, "cache_dir": CACHE, **props, "max_depth": shprt_depth})
    est = V.prt_estimate(scene, integ, spp=8, seeds=range(2))
    return V.compare(est, ref_of(path, path_depth, **res), mask), integ


@pytest.mark.parametrize("name, bound", [("scene_a_diffuse", 2.0), ("scene_c_spheres", 3.0),
                                         ("scene_b_glossy", 3.0)])
def test_default_depth_matches_path_default_depth(name, bound):
    res = dict(resx=64, resy=48)
    path = os.path.join(ROOT, "scenes", name + ".xml")
    scene = V.load_scene(path, **res)
    mask = V.shape_map(scene).interior
    full, integ = excess(path, scene, mask, -1, -1, **res)
    direct_model, _ = excess(path, scene, mask, 2, 2, **res)
    before, _ = excess(path, scene, mask, 2, -1, **res)
    say(f"{name}: shprt -1 vs path -1: {V.format_metrics(full)}")
    say(f"{name}: shprt 2 vs path 2 (direct model): excess {direct_model['excess']:.2f}; "
        f"shprt 2 vs path -1 (no interreflection): rel MSE {before['rel_mse']:.2e}, mean {100 * before['mean_err']:+.2f}%")
    assert integ.plan.indirect.transfer.bounces >= 1 and integ.plan.indirect.transfer.converged
    assert full["excess"] < bound, full
    assert full["excess"] < 1.5 * direct_model["excess"] + 0.2
    assert full["rel_mse"] < before["rel_mse"]
    assert abs(full["mean_err"]) < abs(before["mean_err"])


def test_error_against_default_depth_falls_with_max_depth():
    res = dict(resx=64, resy=48)
    path = os.path.join(ROOT, "scenes", "scene_a_diffuse.xml")
    scene = V.load_scene(path, **res)
    mask = V.shape_map(scene).interior
    errs = {d: excess(path, scene, mask, d, -1, **res)[0]["rel_mse"] for d in (2, 3, 4, -1)}
    say(f"scene_a_diffuse vs path -1: rel MSE by shprt max_depth {errs}")
    assert errs[2] > errs[3] > errs[4] >= errs[-1] * 0.98      # the last two within noise of each other
    same, _ = excess(path, scene, mask, 3, 3, **res)
    assert same["excess"] < 2.0, same            # the same truncated transport: path at 3
