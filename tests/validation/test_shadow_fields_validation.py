"""Shadow fields against the path tracer: after dynamic shapes move (translation and
rotation), shprt matches `path` (max_depth 2) under band-limited lighting as
closely as a static precomputation of the moved scene does, and the error falls
as the occlusion fields' order rises."""
import os

import numpy as np
import pytest

import mi_shprod  # noqa: F401
import mitsuba as mi

from mi_shprod import validation as V

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
ASSETS = os.path.join(ROOT, "scenes", "assets")
pytestmark = [pytest.mark.usefixtures("mi_variant"), pytest.mark.slow,
              pytest.mark.skipif(not os.path.isfile(os.path.join(ASSETS, "env_bl5.exr")),
                                 reason="scene assets not generated")]


def _scene():
    T = mi.ScalarTransform4f
    return mi.load_dict({
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0, -4.2, 2.6], target=[0, 0, 0.4], up=[0, 0, 1]),
                   "sampler": {"type": "independent", "sample_count": 4},
                   "film": {"type": "hdrfilm", "width": 48, "height": 36, "rfilter": {"type": "box"}}},
        "env": {"type": "envmap", "filename": os.path.join(ASSETS, "env_bl5.exr"),
                "to_world": T().rotate([1, 0, 0], 90)},
        "torus": {"type": "ply", "filename": os.path.join(ASSETS, "torus.ply"),
                  "to_world": T().translate([-0.2, 0.1, 0.75]).rotate([1, 0, 0], 60).scale(0.5),
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.5, 0.3]}}},
        "ball": {"type": "ply", "filename": os.path.join(ASSETS, "sphere.ply"),
                 "to_world": T().translate([0.9, 0.5, 0.45]).scale(0.35),
                 "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.3, 0.5, 0.8]}}},
        "floor": {"type": "ply", "filename": os.path.join(ASSETS, "plane.ply"), "to_world": T().scale(3)}},
        optimize=False)


def _rot(axis, deg):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    t = np.radians(deg)
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


def _move(params, key, rest, R, t):
    P0, N0 = rest
    c = P0.mean(0)
    params[f"{key}.vertex_positions"] = mi.Float(np.ascontiguousarray(((P0 - c) @ R.T + c + t).reshape(-1),
                                                                   dtype=np.float32))
    params[f"{key}.vertex_normals"] = mi.Float(np.ascontiguousarray((N0 @ R.T).reshape(-1), dtype=np.float32))


def _props(**kw):
    d = {"type": "shprt", "max_depth": 2, "light_order": 5, "visibility_order": 8, "brdf_order": 4, "cache": False,
         "progress": False, "visibility_samples": 2048}
    d.update(kw)
    return mi.load_dict(d)


def test_moved_shapes_match_path_like_a_static_precomputation_and_improve_with_oof_order():
    scene = _scene()
    mask = V.shape_map(scene).interior
    params = mi.traverse(scene)
    rest = {k: (np.array(params[f"{k}.vertex_positions"], dtype=np.float64).reshape(-1, 3),
                np.array(params[f"{k}.vertex_normals"], dtype=np.float64).reshape(-1, 3)) for k in ("torus", "ball")}
    orders = (2, 4, 8)
    dyn = {n: _props(dynamic="torus, ball", oof_orders=f"torus:{n}, ball:{n}") for n in orders}
    results = {}
    for frame, moves in enumerate([
            {"torus": (_rot([0, 0, 1], 40), np.array([0.3, -0.2, 0.1])), "ball": (np.eye(3), np.array([-0.5, -0.6, 0]))},
            {"torus": (_rot([1, 0.5, 0], 75), np.array([-0.2, 0.3, 0.15])),
             "ball": (_rot([0, 1, 0], 30), np.array([-1.4, 0.2, 0.0]))}]):
        for k, (R, t) in moves.items():
            _move(params, k, rest[k], R, t)
        params.update()
        ref = V.reference(scene, spp=128, seeds=4, cache=False)
        static = V.compare(V.prt_estimate(scene, _props(), spp=4, seeds=range(2)), ref, mask)
        for n in orders:
            est = V.prt_estimate(scene, dyn[n], spp=4, seeds=range(2))
            assert dyn[n].state.dynamic is not None and dyn[n].state.changes.visibility_reused or frame == 0
            results[(frame, n)] = V.compare(est, ref, mask)
        results[(frame, "static")] = static
        top = results[(frame, orders[-1])]
        # at the static run's visibility order the moved frame is as close to path as static PRT
        assert top["rel_mse"] < 2.0 * static["rel_mse"] + 2e-4, (frame, top["rel_mse"], static["rel_mse"])
        print(frame, {k: (round(v["rel_mse"], 6), round(v["mean_err"], 4)) for k, v in results.items()})
        # no bias of its own beyond static PRT's (truncated visibility and BRDF)
        assert abs(top["mean_err"] - static["mean_err"]) < 0.01 + 3 * top["mean_se"], (frame, top["mean_err"])
        # and the error falls as the fields' order rises
        errs = [results[(frame, n)]["rel_mse"] for n in orders]
        assert errs[0] > errs[1] > errs[2], (frame, errs)
    print({k: round(v["rel_mse"], 6) for k, v in results.items()})
