"""Analytic receivers on their (u, v) grid (``analytic_grid``): visibility precomputed at
the grid's nodes and interpolated at ``si.uv`` instead of rays cast every frame; the
same shading as render-time rays, no rays on warm frames, every analytic class and
orientation, settings sharing a cache."""
import os

import numpy as np
import pytest

import mi_shprod  # noqa: F401
import mitsuba as mi

from mi_shprod.prt.transfer import visibility as VI

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SPHERE_PLY = os.path.join(ROOT, "scenes", "assets", "sphere.ply")
pytestmark = [pytest.mark.usefixtures("mi_variant"),
              pytest.mark.skipif(not os.path.isfile(SPHERE_PLY), reason="scene assets not generated")]


def _scene():
    T = mi.ScalarTransform4f
    rng = np.random.default_rng(2)
    env = (0.3 + rng.random((16, 32, 3))).astype(np.float32)
    env[:6] *= 4.0
    return mi.load_dict({
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0, -4.2, 2.6], target=[0, 0, 0.4], up=[0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": 40, "height": 30, "rfilter": {"type": "box"}}},
        "env": {"type": "envmap", "bitmap": mi.Bitmap(env), "to_world": T().rotate([1, 0, 0], 90)},
        "ball": {"type": "ply", "filename": SPHERE_PLY, "to_world": T().translate([0, 0, 0.55]).scale(0.5)},
        "sph": {"type": "sphere", "center": [1.2, 0.6, 0.35], "radius": 0.35},
        "disk": {"type": "disk", "to_world": T().translate([-1.3, 0.8, 0.02]).scale(0.6)},
        "floor": {"type": "rectangle", "to_world": T().scale(3)}}, optimize=False)


def _shprt(**kw):
    return mi.load_dict({"type": "shprt", "max_depth": 2, "progress": False, "light_order": 5, "visibility_order": 7,
                         "visibility_samples": 1024, "pixel_visibility_samples": 1024, **kw})


def _render(scene, integ, spp=4):
    return np.array(mi.render(scene, integrator=integ, spp=spp, seed=1))


def test_uv_grid_shades_like_render_time_rays_and_casts_none_when_warm(monkeypatch):
    scene = _scene()
    grid = _shprt(cache=False)
    img = _render(scene, grid)
    modes = {e.name: e.vis.mode for e in grid.state.entries}
    assert modes["floor"] == "uvgrid" and modes["sph"] in ("uvgrid", "none") and modes["ball"] == "vertex"
    rays = _render(scene, _shprt(cache=False, analytic_grid=0))
    # same rule size at the nodes as per pixel: what differs is bilinear interpolation
    # between nodes 9 cm apart on a 6 m floor (and the per-pixel rays' own noise)
    rel = float(np.abs(img - rays).mean() / rays.mean())
    assert rel < 0.01, rel
    monkeypatch.setattr(VI, "shading_point_visibility", lambda *a, **k: pytest.fail("render-time rays cast"))
    again = _render(scene, grid)
    np.testing.assert_allclose(again, img, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("kind", ["rectangle", "sphere", "disk", "cylinder"])
@pytest.mark.parametrize("flip", [False, True])
def test_grid_nodes_carry_the_normals_hits_shade_with(kind, flip):
    """At every grid node the stored normal is the one a camera ray hitting that point
    shades with (flip_normals included), and the node lies on the shape."""
    shape = mi.load_dict({"type": kind, "flip_normals": flip})
    P, Nn = VI.uv_grid_points(shape, 8)
    assert P.shape == (81, 3) and np.allclose(np.linalg.norm(Nn, axis=1), 1.0, atol=1e-5)
    scene = VI.sub_scene([shape])
    pick = np.arange(0, 81, 7)
    o = P[pick] + Nn[pick] * 0.05
    ray = mi.Ray3f(mi.Point3f(*(np.ascontiguousarray(o[:, j], np.float32) for j in range(3))),
                   mi.Vector3f(*(np.ascontiguousarray(-Nn[pick, j], np.float32) for j in range(3))))
    si = scene.ray_intersect(ray)
    ok = np.asarray(si.is_valid())
    hitn = np.stack([np.asarray(si.sh_frame.n[j]) for j in range(3)], -1)
    hitp = np.stack([np.asarray(si.p[j]) for j in range(3)], -1)
    assert ok.mean() > 0.8
    np.testing.assert_allclose(np.sum(hitn[ok] * Nn[pick][ok], axis=1), 1.0, atol=2e-3)
    np.testing.assert_allclose(hitp[ok], P[pick][ok], atol=2e-3)


def test_settings_sharing_a_cache_each_give_their_cold_image(tmp_path):
    scene = _scene()
    shared = str(tmp_path / "shared")
    for grid in (64, 0, 16, 64):
        img = _render(scene, _shprt(cache_dir=shared, analytic_grid=grid))
        cold = _render(scene, _shprt(cache_dir=str(tmp_path / f"cold{grid}"), analytic_grid=grid))
        np.testing.assert_allclose(img, cold, rtol=1e-5, atol=1e-6)
