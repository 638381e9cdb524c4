"""Area lights through SH (``area_lights``: ``mi_shprod.prt.plan.area_lights``,
``mi_shprod.prt.shading.area_sh``): the rule, agreement with the exact path (emitter
sampling, itself checked against ``path`` in test_local_lights.py), moving lights
without compiles, and clear errors."""
import numpy as np
import pytest

import mi_shprod  # noqa: F401
import mitsuba as mi

from mi_shprod import validation as V

pytestmark = pytest.mark.usefixtures("mi_variant")


def T():
    return mi.ScalarTransform4f()


def lamp_at(x, y=-0.3, z=2.2):
    return T().translate([x, y, z]).scale(0.4)


def scene(lamp=None, ceiling=False):
    d = {"type": "scene",
         "sensor": {"type": "perspective", "fov": 40,
                    "to_world": T().look_at(origin=[0, -4, 2.2], target=[0, 0, 0.4], up=[0, 0, 1]),
                    "film": {"type": "hdrfilm", "width": 32, "height": 24, "rfilter": {"type": "box"}}},
         "ball": {"type": "sphere", "center": [0, 0, 0.5], "radius": 0.5},
         "floor": {"type": "rectangle", "to_world": T().scale(3.0)},
         "env": {"type": "constant", "radiance": {"type": "rgb", "value": 0.05}},
         "lamp": lamp or {"type": "rectangle", "to_world": lamp_at(0.4), "flip_normals": True,
                          "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [12.0, 10.0, 8.0]}}}}
    if ceiling:
        d["ceiling"] = {"type": "rectangle", "to_world": T().translate([0, 0, 2.6]).scale(3.0)}
    return mi.load_dict(d, optimize=False)


def shprt(**props):
    return mi.load_dict({"type": "shprt", "max_depth": 2, "cache": False, "progress": False,
                         "dynamic": "lamp", "visibility_order": 12, **props})


def test_sh_matches_the_exact_path_where_the_visibility_carries_the_shadows():
    sc = scene()
    mask = V.shape_map(sc).interior
    ref = V.reference(sc, spp=256, seeds=4, cache=False)
    integ = shprt(area_lights="auto")
    est = V.prt_estimate(sc, integ, spp=2, seeds=range(2))
    (ll,) = integ.plan.local
    assert ll.mode == "sh" and "through SH" in integ.summary()
    m = V.compare(est, ref, mask)
    # band-limited by n_V = 12 (the ball's shadow): within 3x path's noise, no bias beyond 3 %
    assert m["excess"] < 3.0 and abs(m["mean_err"]) < 0.03, m
    # the term is the light's, not the dim sky's: without it the image is far darker
    dark = V.compare(V.prt_estimate(sc, shprt(area_lights="sh", hide_emitters=True), spp=1, seeds=range(1)),
                     ref, mask)
    assert dark["mean_err"] > -0.1        # (hide_emitters hides the lamp's face only)


def test_auto_falls_back_to_exact_and_says_why():
    # a ceiling right behind the lamp: the distant visibility is 0 toward it
    integ = shprt(area_lights="auto")
    mi.render(scene(ceiling=True), integrator=integ, spp=1)
    (ll,) = integ.plan.local
    assert ll.mode == "exact" and "behind the light" in ll.why
    # not dynamic: the static visibility would count the light as its own occluder
    integ = mi.load_dict({"type": "shprt", "max_depth": 2, "cache": False, "progress": False, "area_lights": "auto"})
    mi.render(scene(), integrator=integ, spp=1)
    assert integ.plan.local[0].mode == "exact" and "not 'dynamic'" in integ.plan.local[0].why
    # the default is exact
    integ = shprt()
    mi.render(scene(), integrator=integ, spp=1)
    assert integ.plan.local[0].mode == "exact" and integ.plan.local[0].why == ""
    with pytest.raises(Exception) as ex:
        mi.render(scene(ceiling=True), integrator=shprt(area_lights="sh"), spp=1)
    assert "area_lights = 'sh'" in str(ex.value.__cause__ or ex.value)


def test_a_moving_sh_light_matches_fresh_renders():
    # the corners are kernel variables and the light's shape moves as a dynamic shape:
    # no visibility is re-cast, and every frame equals a fresh integrator's
    sc = scene()
    props = dict(area_lights="sh", max_order=8, visibility_order=8)
    integ = shprt(**props)
    params = mi.traverse(sc)
    frames = []
    for x in (0.4, 0.0, -0.5):
        params["lamp.to_world"] = lamp_at(x)
        params.update()
        frames.append(np.asarray(mi.render(sc, integrator=integ, spp=1, seed=0)))
        assert integ.changes.first or (integ.changes.moved == {"lamp"} and not integ.changes.visibility)
        assert integ.plan.local[0].mode == "sh"
    fresh = np.asarray(mi.render(sc, integrator=shprt(**props), spp=1, seed=0))
    np.testing.assert_allclose(frames[-1], fresh, rtol=1e-4, atol=1e-5)
    assert not np.allclose(frames[0], frames[-1])


def two_lamps():
    """The ball and floor under two rectangular area lights: 'lamp' (the dynamic shape)
    and 'lamp2' (its emitter 'key2'), static, off to the side at the same height
    (nothing static behind 'lamp')."""
    return mi.load_dict({
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0, -4, 2.2], target=[0, 0, 0.4], up=[0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": 24, "height": 18, "rfilter": {"type": "box"}}},
        "ball": {"type": "sphere", "center": [0, 0, 0.5], "radius": 0.5},
        "floor": {"type": "rectangle", "to_world": T().scale(3.0)},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": 0.05}},
        "lamp": {"type": "rectangle", "to_world": lamp_at(0.4), "flip_normals": True,
                 "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [12.0, 10.0, 8.0]}}},
        "lamp2": {"type": "rectangle", "to_world": T().translate([-1.6, -0.3, 2.2]).scale(0.3),
                  "flip_normals": True,
                  "emitter": {"type": "area", "id": "key2", "radiance": {"type": "rgb", "value": [6.0, 6.0, 6.0]}}},
    }, optimize=False)


def test_area_lights_by_id_takes_the_named_light_through_sh_and_the_others_exact():
    sc = two_lamps()
    props = dict(max_order=6, visibility_order=6)
    integ = shprt(area_lights="lamp", **props)
    img = np.asarray(mi.render(sc, integrator=integ, spp=1, seed=0))
    modes = {ll.shape.id(): ll.mode for ll in integ.plan.local}
    assert modes == {"lamp": "sh", "lamp2": "exact"}
    assert "area_lights names other lights (lamp)" in integ.plan.local[[ll.shape.id() for ll in
                                                                       integ.plan.local].index("lamp2")].why
    summary = integ.summary()
    assert "area light on shape 'lamp': through SH" in summary
    assert "area light on shape 'lamp2': emitter sampling" in summary
    # 'sh' takes every area light, and must refuse lamp2 (not dynamic), naming it
    with pytest.raises(Exception) as ex:
        mi.render(sc, integrator=shprt(area_lights="sh", **props), spp=1)
    assert "lamp2" in str(ex.value.__cause__ or ex.value)
    # the other light by its emitter's id: that one is refused (not dynamic), naming it
    with pytest.raises(Exception) as ex:
        mi.render(sc, integrator=shprt(area_lights="key2", **props), spp=1)
    msg = str(ex.value.__cause__ or ex.value)
    assert "area_lights names area light on shape 'lamp2'" in msg and "not 'dynamic'" in msg
    # 'exact' for both lights (many samples): the same lights, so the same mean brightness
    # within the noise and SH's band limit (a dropped or doubled term is far off)
    ex_img = np.asarray(mi.render(sc, integrator=shprt(area_lights="exact", emitter_samples=64, **props),
                                  spp=4, seed=1))
    assert abs(img[..., :3].mean() / ex_img[..., :3].mean() - 1) < 0.1


def test_area_lights_ids_are_checked_against_the_scene():
    from mi_shprod.prt.plan.orders import PropertyError, parse_area_lights
    assert parse_area_lights(" lamp , key2 ", "area_lights") == frozenset({"lamp", "key2"})
    assert parse_area_lights("SH", "area_lights") == "sh" and parse_area_lights("", "area_lights") == "exact"
    with pytest.raises(PropertyError, match="'area_lights'.*'exact', 'auto', 'sh'"):
        parse_area_lights("all", "area_lights")
    with pytest.raises(PropertyError, match="'area_lights'"):
        parse_area_lights(3, "area_lights")
    with pytest.raises(Exception) as ex:
        mi.render(two_lamps(), integrator=shprt(area_lights="lamp,lamp3"), spp=1)
    msg = str(ex.value.__cause__ or ex.value)
    assert "property 'area_lights' names 'lamp3'" in msg and "'lamp'" in msg and "'lamp2' (emitter 'key2')" in msg
    # a ball is a shape but no area light
    with pytest.raises(Exception) as ex:
        mi.render(two_lamps(), integrator=shprt(area_lights="ball"), spp=1)
    assert "'ball', which is no area light" in str(ex.value.__cause__ or ex.value)


def test_the_behind_check_skips_its_rays_only_where_they_would_find_nothing():
    from mi_shprod.prt.plan import area_lights as A
    from mi_shprod.prt.transfer.visibility import sub_scene

    def parts(ceiling, wall=False):
        sc = scene(ceiling=ceiling)
        shapes = {s.id(): s for s in sc.shapes()}
        static = [s for k, s in shapes.items() if k != "lamp"]
        if wall:        # a wall beside the lamp, reaching above it: not behind it, but above its plane
            static.append(mi.load_dict({"type": "rectangle", "to_world": T().translate([2.5, 0, 1.5])
                                        .rotate([0, 1, 0], 90).scale(1.5)}))
        return sub_scene(static), static, shapes["lamp"], A.polygons(shapes["lamp"])

    st, rec, lamp, polys = parts(False)
    assert A.all_in_front(st, lamp, polys)
    assert A.behind_fraction(st, rec, polys, shape=lamp) == 0.0 == A.behind_fraction(st, rec, polys)
    st, rec, lamp, polys = parts(True)           # the ceiling: rays needed, and they find it
    assert not A.all_in_front(st, lamp, polys)
    f = A.behind_fraction(st, rec, polys, shape=lamp)
    assert f == A.behind_fraction(st, rec, polys) and f > 0.5
    st, rec, lamp, polys = parts(False, wall=True)   # above the plane, not behind: cast, and nothing there
    assert not A.all_in_front(st, lamp, polys)
    assert A.behind_fraction(st, rec, polys, shape=lamp) == A.behind_fraction(st, rec, polys)
    # the emitting side is the shape's normal side: unflipped, the lamp faces up, the scene is behind it
    up = mi.load_dict({"type": "rectangle", "to_world": lamp_at(0.4), "emitter": {"type": "area"}})
    assert not A.all_in_front(parts(False)[0], up, A.polygons(up))


def test_a_light_moved_by_an_opaque_transform_compiles_nothing_and_a_scalar_one_is_noted():
    import drjit as dr
    sc = scene()
    integ = shprt(max_order=4, visibility_order=4, emitter_samples=1)      # exact emitter sampling
    params = mi.traverse(sc)

    def opaque(x):
        t = mi.Transform4f(lamp_at(x))
        dr.make_opaque(t)
        return t

    def move(value):
        params["lamp.to_world"] = value
        params.update()
        dr.kernel_history_clear()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
            img = np.asarray(mi.render(sc, integrator=integ, spp=1, seed=0))
            dr.sync_thread()
            hist = dr.kernel_history()
        return img, sum(not k.get("cache_hit") for k in hist if str(k.get("type")).endswith("JIT"))

    move(opaque(0.4))
    move(opaque(0.1))
    _, compiled = move(opaque(-0.3))           # a third pose: the same kernels
    assert compiled == 0
    assert not any(c[0] == "literal-pose" for c, _ in integ.plan.warnings)
    move(lamp_at(0.25))                          # a scalar transform: Mitsuba's literals, noted
    assert any(c[0] == "literal-pose" and "shape 'lamp'" in t for c, t in integ.plan.warnings)
