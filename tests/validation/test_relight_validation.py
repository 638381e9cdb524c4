"""Relit frames against the path tracer: rotated and swapped band-limited lighting
match `path` (max_depth 2) at that lighting as closely as the unchanged frame does."""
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
                   "to_world": T().look_at(origin=[0, -4, 2.2], target=[0, 0, 0.5], up=[0, 0, 1]),
                   "sampler": {"type": "independent", "sample_count": 4},
                   "film": {"type": "hdrfilm", "width": 48, "height": 36, "rfilter": {"type": "box"}}},
        "env": {"type": "envmap", "filename": os.path.join(ASSETS, "env_bl5.exr"),
                "to_world": T().rotate([1, 0, 0], 90)},
        "ball": {"type": "ply", "filename": os.path.join(ASSETS, "sphere.ply"),
                 "to_world": T().translate([0, 0, 0.8]).scale(0.6),
                 "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.5, 0.3]}}},
        "floor": {"type": "ply", "filename": os.path.join(ASSETS, "plane.ply"), "to_world": T().scale(3)}})


def test_relit_frames_match_path_as_well_as_the_unchanged_frame():
    scene = _scene()
    integ = mi.load_dict({"type": "shprt", "max_depth": 2, "light_order": 5, "visibility_order": 10, "brdf_order": 6,
                          "cache": False, "progress": False, "visibility_samples": 4096})
    mask = V.shape_map(scene).interior
    params = mi.traverse(scene)
    data0 = np.array(params["env.data"])
    results = {}
    for state in ("unchanged", "rotated 70", "rotated 200", "swapped bitmap"):
        if state.startswith("rotated"):
            ang = float(state.split()[1]) - sum(float(k.split()[1]) for k in results if k.startswith("rotated"))
            params["env.to_world"] = mi.Transform4f().rotate([0, 0, 1], ang) @ params["env.to_world"]
            params.update()
        elif state == "swapped bitmap":       # the same band-limited map, mirrored in azimuth
            params["env.data"] = mi.TensorXf(np.ascontiguousarray(data0[:, ::-1]))
            params.update()
        img = V.prt_estimate(scene, integ, spp=4, seeds=range(3))
        ref = V.reference(scene, spp=128, seeds=4, cache=False)
        results[state] = V.compare(img, ref, mask)
        if state != "unchanged":
            changes = integ.state.changes
            assert changes.visibility_reused
            if state.startswith("rotated"):
                assert changes.lighting.relit
    base = results["unchanged"]
    for state, m in results.items():
        # excess = rel. MSE / the noise of both estimates (1 = nothing but noise)
        assert m["excess"] < max(2.0, 1.5 * base["excess"]), (state, m["excess"], base["excess"])
        assert abs(m["mean_err"]) < 0.01 + 3 * m["mean_se"], (state, m["mean_err"])
