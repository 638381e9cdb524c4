"""Local lights (point, spot, area: ``mi_shprod.prt.lighting.local``) against Mitsuba's
``path``, and across frames.

Independent references: ``path`` at the same ``max_depth`` (its own emitter
sampling with MIS), the emitter's radiance read from its parameters, and a fresh
integrator for frames after a change made the Mitsuba way."""
import numpy as np
import pytest

import mi_shprod  # noqa: F401
import mitsuba as mi

from mi_shprod import validation as V
from mi_shprod.prt.plan.changes import Lighting as LightingChange

pytestmark = pytest.mark.usefixtures("mi_variant")


def T():
    return mi.ScalarTransform4f()


def shprt(**props):
    return mi.load_dict({"type": "shprt", "progress": False, "cache": False, **props})


def lamp_scene(light, W=40, H=30, env=None):
    """A diffuse ball on a floor (both analytic) lit by ``light`` (an emitter dict)."""
    d = {"type": "scene",
         "sensor": {"type": "perspective", "fov": 40,
                    "to_world": T().look_at(origin=[0, -4, 2.2], target=[0, 0, 0.4], up=[0, 0, 1]),
                    "sampler": {"type": "independent", "sample_count": 4},
                    "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}}},
         "ball": {"type": "sphere", "center": [0, 0, 0.5], "radius": 0.5,
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.5, 0.3]}}},
         "floor": {"type": "rectangle", "to_world": T().scale(3.0),
                   "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.6}}},
         "lamp": light}
    if env is not None:
        d["env"] = env
    return mi.load_dict(d, optimize=False)


POINT = {"type": "point", "position": [1.2, -0.8, 2.0], "intensity": {"type": "rgb", "value": [8.0, 7.0, 5.0]}}


def SPOT():
    return {"type": "spot", "to_world": T().look_at(origin=[0.5, -1.5, 2.5], target=[0, 0, 0.3], up=[0, 0, 1]),
            "intensity": {"type": "rgb", "value": 25.0}, "cutoff_angle": 20.0, "beam_width": 14.0}


def AREA():
    return {"type": "rectangle", "to_world": T().translate([0.4, -0.3, 2.2]).scale(0.4),
            "flip_normals": True, "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 12.0}}}


@pytest.mark.parametrize("light", ["point", "spot", "area"])
def test_local_light_direct_matches_path(light):
    # max_depth 2: direct light only, where emitter sampling is all that either does
    scene = lamp_scene({"point": lambda: POINT, "spot": SPOT, "area": AREA}[light]())
    integ = shprt(max_depth=2)
    est = V.prt_estimate(scene, integ, spp=8, seeds=range(2))
    ref = V.reference(scene, spp=256, seeds=2, cache=False)
    m = V.compare(est, ref, V.shape_map(scene).interior)
    assert [ll.kind for ll in integ.state.local] == ["area" if light == "area" else "delta"]
    assert m["excess"] < 2.0 and abs(m["mean_err"]) < 3 * m["mean_se"] + 0.005, m


def test_spot_light_is_dark_outside_its_cone():
    scene = lamp_scene(SPOT())
    img = np.asarray(mi.render(scene, integrator=shprt(max_depth=2), spp=4))
    ref = np.asarray(mi.render(scene, integrator=mi.load_dict({"type": "path", "max_depth": 2}), spp=64))
    dark = ref[..., 0] == 0.0                  # outside the cone (and the background)
    lit = ref[..., 0] > 0.3 * ref[..., 0].max()     # well inside the cone
    assert dark.sum() > 50 and lit.sum() > 50
    assert np.all(img[dark] == 0.0) and np.all(img[lit, 0] > 0.0)


def test_moving_a_point_light_is_read_live_and_matches_a_fresh_render():
    # max_depth -1: the bounced light depends on the light too and must follow it
    scene = lamp_scene(POINT)
    integ = shprt()
    mi.render(scene, integrator=integ, spp=1)
    first = integ.plan
    params = mi.traverse(scene)
    params["lamp.position"] = mi.Point3f(-1.0, -1.0, 1.5)
    params.update()
    moved = np.asarray(mi.render(scene, integrator=integ, spp=2, seed=3))
    ch = integ.changes
    assert ch.local and not ch.visibility and ch.lighting == LightingChange.NONE and ch.indirect is False
    assert integ.plan.indirect.record is first.indirect.record          # the transfer is kept
    assert not np.allclose(integ.plan.indirect.values[1], first.indirect.values[1])   # its light is not
    fresh = np.asarray(mi.render(scene, integrator=shprt(), spp=2, seed=3))
    np.testing.assert_allclose(moved, fresh, rtol=1e-5, atol=1e-6)
    again = mi.render(scene, integrator=integ, spp=1)
    assert integ.changes.none and again is not None


def test_area_light_shape_shows_its_radiance_unless_hidden():
    scene = lamp_scene({"type": "rectangle", "to_world": T().translate([1.2, -0.5, 0.6]).rotate([1, 0, 0], 60)
                        .scale(0.4), "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [3, 2, 1]}}},
                       env={"type": "constant", "radiance": {"type": "rgb", "value": 0.2}})
    img = np.asarray(mi.render(scene, integrator=shprt(max_depth=2), spp=4))
    hid = np.asarray(mi.render(scene, integrator=shprt(max_depth=2, hide_emitters=True), spp=4))
    ref = np.asarray(mi.render(scene, integrator=mi.load_dict({"type": "path", "max_depth": 2}), spp=64))
    bright = ref[..., 0] > 2.9                 # the emitter's front face: radiance 3 (+ a little reflected)
    assert bright.sum() > 20
    np.testing.assert_allclose(img[bright], ref[bright], rtol=0.05)
    assert np.all(hid[bright, 0] < 0.5)


def test_cornell_box_matches_path_at_both_depths():
    # Mitsuba's own tutorial scene (an area light on a rectangle inside a closed box):
    # direct light within noise of path(2), all bounces within noise of path(-1)
    d = mi.cornell_box()
    d["sensor"]["film"]["width"] = d["sensor"]["film"]["height"] = 32
    d["sensor"]["film"]["rfilter"] = {"type": "box"}
    scene = mi.load_dict(d, optimize=False)
    mask = V.shape_map(scene).interior
    ref2 = V.reference(scene, spp=256, seeds=2, cache=False)
    est2 = V.prt_estimate(scene, shprt(max_depth=2), spp=8, seeds=range(2))
    m2 = V.compare(est2, ref2, mask)
    assert m2["excess"] < 2.0, m2
    ref = V.reference(scene, spp=256, seeds=2, max_depth=-1, cache=False)
    integ = shprt()
    est = V.prt_estimate(scene, integ, spp=8, seeds=range(2))
    direct = V.compare(est2, ref, mask)["mean_err"]
    m = V.compare(est, ref, mask)
    assert direct < -0.15, direct                      # path(-1) is far brighter than direct light
    # the boxes (cubes: 24-vertex meshes) carry their bounced light on refined lattices
    assert {ns.mode for ns in integ.plan.indirect.record.transfer.shapes} == {"uvgrid", "lattice"}
    assert m["excess"] < 2.0 and abs(m["mean_err"]) < 0.02, m
    assert integ.plan.indirect.record.transfer.operator is not None


def test_cornell_box_as_loaded_matches_path_at_all_bounces():
    # as a user loads it (optimize=True: the walls and both boxes merged into one
    # mesh): the small boxes' lattice takes the spacing of the merged mesh's diagonal
    # (lattice.DENSITY), fine enough for their bounced light
    d = mi.cornell_box()
    d["sensor"]["film"]["width"] = d["sensor"]["film"]["height"] = 48
    d["sensor"]["film"]["rfilter"] = {"type": "box"}
    scene = mi.load_dict(d)
    mask = V.shape_map(scene).interior
    ref = V.reference(scene, spp=256, seeds=4, max_depth=-1, cache=False)
    m = V.compare(V.prt_estimate(scene, shprt(), spp=8, seeds=range(2)), ref, mask)
    assert m["excess"] < 2.0 and abs(m["mean_err"]) < 0.02, m


@pytest.mark.parametrize("dynamic", [True, False])
def test_moving_an_area_light_matches_fresh_renders(dynamic):
    # named in 'dynamic', the light's shape moves through its shadow field (no ray
    # re-cast); otherwise every visibility is re-cast and a note says how to avoid it
    scene = lamp_scene(AREA(), W=32, H=24, env={"type": "constant", "radiance": {"type": "rgb", "value": 0.05}})
    props = {"max_order": 6, **({"dynamic": "lamp"} if dynamic else {})}
    integ = shprt(**props)
    mi.render(scene, integrator=integ, spp=1)
    params = mi.traverse(scene)
    for k in range(2 if dynamic else 1):
        params["lamp.to_world"] = T().translate([0.4 - 0.5 * (k + 1), -0.3, 2.0]).scale(0.4)
        params.update()
        img = np.asarray(mi.render(scene, integrator=integ, spp=2, seed=k))
        ch = integ.changes
        if dynamic:
            assert ch.moved == {"lamp"} and not ch.visibility and ch.indirect is False, ch
        else:
            assert "lamp" in ch.visibility
            assert any("name them in 'dynamic'" in w for w in integ.plan.warning_texts())
        fresh = np.asarray(mi.render(scene, integrator=shprt(**props), spp=2, seed=k))
        np.testing.assert_allclose(img, fresh, rtol=1e-4, atol=1e-5)


def test_relighting_the_sky_keeps_the_local_lights_bounced_part():
    # the local lights' bounce does not depend on the SH lighting: a sky change
    # re-applies the transfer and reuses their part (no shadow ray per node again)
    scene = lamp_scene(POINT, W=24, H=18, env={"type": "constant", "radiance": {"type": "rgb", "value": 0.2}})
    integ = shprt(max_order=6)
    mi.render(scene, integrator=integ, spp=1)
    before = integ.plan.indirect
    params = mi.traverse(scene)
    params["env.radiance.value"] = mi.Color3f(0.5, 0.4, 0.3)
    params.update()
    img = np.asarray(mi.render(scene, integrator=integ, spp=2, seed=1))
    after = integ.plan.indirect
    assert after is not before and after.exact is before.exact and after.exact
    fresh = np.asarray(mi.render(scene, integrator=shprt(max_order=6), spp=2, seed=1))
    np.testing.assert_allclose(img, fresh, rtol=1e-5, atol=1e-6)
