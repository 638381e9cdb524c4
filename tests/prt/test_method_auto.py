"""shprt with method='auto': small-order groups use the Gaunt triple product, others
SphGrid, and the image equals the all-SphGrid one."""
import os

import numpy as np
import pytest

import mi_shprod  # noqa: F401
import mitsuba as mi

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SPHERE_PLY = os.path.join(ROOT, "scenes", "assets", "sphere.ply")
pytestmark = [pytest.mark.usefixtures("mi_variant"),
              pytest.mark.skipif(not os.path.isfile(SPHERE_PLY), reason="scene assets not generated")]


def test_auto_method_per_group_matches_sphgrid():
    T = mi.ScalarTransform4f
    rng = np.random.default_rng(1)
    scene = mi.load_dict({
        "type": "scene",
        "sensor": {"type": "perspective", "to_world": T().look_at(origin=[0, -4, 2], target=[0, 0, 0.4], up=[0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": 32, "height": 24, "rfilter": {"type": "box"}}},
        "env": {"type": "envmap", "bitmap": mi.Bitmap((0.3 + rng.random((16, 32, 3))).astype(np.float32))},
        "ball": {"type": "ply", "filename": SPHERE_PLY, "to_world": T().translate([0, 0, 0.6]).scale(0.5),
                 "bsdf": {"type": "roughconductor", "alpha": 0.3}},
        "floor": {"type": "rectangle", "to_world": T().scale(3)}}, optimize=False)
    props = {"type": "shprt", "max_depth": 2, "cache": False, "progress": False, "light_order": 4, "visibility_order": 4,
             "brdf_orders": "ball:8"}
    auto = mi.load_dict({**props, "method": "auto"})
    img = np.array(mi.render(scene, integrator=auto, spp=2))
    methods = {e.name: auto.state.group_of(e).method for e in auto.state.entries}
    assert methods == {"floor": "gaunt", "ball": "sphgrid"}, methods
    assert "Gaunt (exact)" in auto.summary()
    ref = np.array(mi.render(scene, integrator=mi.load_dict({**props, "method": "sphgrid"}), spp=2))
    np.testing.assert_allclose(img, ref, rtol=2e-4, atol=2e-5 * ref.max())
