"""``sun_threshold = auto`` (the default): an envmap's compact sun is split off and
shaded exactly where SH at the lighting's order cannot capture ``1 − tolerance`` of
the map's energy, and only then (the rule: :mod:`mi_shprod.prt.lighting.direct`)."""
import math
import os

import numpy as np
import pytest

import mi_shprod  # noqa: F401
import mitsuba as mi

from mi_shprod.prt.lighting import direct as DI
from mi_shprod.prt.lighting import projection as LG
from mi_shprod.prt.plan.properties import Config, PropertyError, convert
from mi_shprod.scenegen import envmaps as E

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
ASSETS = os.path.join(ROOT, "scenes", "assets")
pytestmark = [pytest.mark.usefixtures("mi_variant"),
              pytest.mark.skipif(not os.path.isfile(os.path.join(ASSETS, "sphere.ply")),
                                 reason="scene assets not generated")]

SUN = np.array((-0.663, 0.383, 0.643)) / np.linalg.norm((-0.663, 0.383, 0.643))


def _sky(H=128, W=256, radius=1.5, sun=3000.0):
    """The project's HDR test sky with a bare sun disk (as tests/prt/test_direct.py)."""
    return E.sky_envmap(H, W, sun_dir=SUN, sun_radius_deg=radius, sun_radiance=sun, glow=0.0)


def _env_scene(img):
    return mi.load_dict({"type": "scene", "env": {"type": "envmap", "bitmap": mi.Bitmap(np.asarray(img, np.float32))}})


def _file_scene(name):
    return mi.load_dict({"type": "scene", "env": {"type": "envmap", "filename": os.path.join(ASSETS, name)}})


def _spy(monkeypatch):
    calls = []
    orig = DI.envmap_sun
    monkeypatch.setattr(DI, "envmap_sun", lambda *a, **k: calls.append(a[1]) or orig(*a, **k))
    return calls


def test_the_property_accepts_auto_zero_or_a_number():
    assert Config().sun_threshold == "auto"                      # the new default
    assert Config(sun_threshold=0).sun_threshold == 0.0
    assert Config(sun_threshold="50").sun_threshold == 50.0
    assert Config(sun_threshold=" AUTO ").sun_threshold == "auto"
    assert convert("sun_threshold", "auto") == "auto" and convert("sun_threshold", "20") == 20.0
    for bad in ("sometimes", -1.0, float("inf"), True):
        with pytest.raises(PropertyError, match="sun_threshold"):
            Config(sun_threshold=bad)


def test_auto_splits_a_compact_sun_and_zero_does_not(monkeypatch):
    sc = _env_scene(_sky())
    L = LG.project_lighting(sc)                                   # default: auto
    assert len(L.direct) == 1 and L.sun_auto["split"] and L.sun_auto["threshold"] == 50.0
    assert math.degrees(math.acos(min(1.0, float(L.direct[0].direction @ SUN)))) < 0.5
    assert L.sun_auto["before"] < 0.1 < 0.99 < L.sun_auto["after"]   # 4.8 % -> 99.99 % of the energy
    assert L.captured > 0.9 and L.split_note.startswith("auto: SH at n_L=12 captures")
    assert "split off the brightest compact lobe" in L.split_note
    # the same lobe as the explicit threshold 50 finds
    L50 = LG.project_lighting(sc, sun_threshold=50.0)
    np.testing.assert_allclose(L.direct[0].irradiance, L50.direct[0].irradiance, rtol=1e-12)
    np.testing.assert_allclose(L.coeffs, L50.coeffs, rtol=1e-12, atol=1e-12)
    # 0: never split, the whole map in SH (which rings: 4.8 % captured at max_order)
    calls = _spy(monkeypatch)
    L0 = LG.project_lighting(sc, sun_threshold=0.0)
    assert not L0.direct and L0.sun_auto is None and not L0.reached and L0.captured < 0.1 and calls == []


def test_auto_leaves_a_band_limited_map_in_sh(monkeypatch):
    calls = _spy(monkeypatch)
    L = LG.project_lighting(_file_scene("env_bl5.exr"))
    assert L.reached and L.order == 5 and not L.direct and L.sun_auto is None and L.split_note == ""
    assert calls == []                                            # nothing was even looked for
    # an explicit order that captures it: no split either; one that does not: tried, no lobe
    assert LG.project_lighting(_file_scene("env_bl5.exr"), order=5).sun_auto is None
    # one that does not: tried; its brightest region (within LOBE_MAX_RADIUS) is split
    # off and sampled, since SH at order 3 gets less of the map right without it
    L3 = LG.project_lighting(_file_scene("env_bl5.exr"), order=3)
    assert L3.sun_auto is not None and L3.sun_auto["split"] and calls == [10.0]
    assert len(L3.direct) == 1 and isinstance(L3.direct[0], DI.LobeLight)
    assert L3.sun_auto["after"] > L3.sun_auto["before"] and "sampled its pixels" in L3.split_note


def test_auto_with_an_explicit_light_order_splits_where_that_order_cannot_carry_the_sun():
    L = LG.project_lighting(_env_scene(_sky()), order=8)
    assert L.order == 8 and len(L.direct) == 1 and L.sun_auto["split"] and "n_L=8" in L.split_note


def test_the_decision_rule_at_its_boundary():
    # try a split only below 1 - tolerance (the comparison of auto orders) ...
    assert not DI.split_wanted(0.99, 0.01) and not DI.split_wanted(1.0, 0.01)
    assert DI.split_wanted(0.99 - 1e-9, 0.01) and DI.split_wanted(0.0, 0.01)
    assert not DI.split_wanted(0.95, 0.05) and DI.split_wanted(0.9499, 0.05)
    # ... and keep it only if the image gets more right with it
    assert DI.split_improves(0.065, 0.998) and not DI.split_improves(0.5, 0.5)
    assert not DI.split_improves(0.5, 0.49)
    # the threshold ladder: the first of 50, 20, 10 x median that the peak exceeds
    for peak, want in ((1e4, 50.0), (30.0, 20.0), (15.0, 10.0), (9.0, None)):
        img = np.ones((16, 32, 3), np.float32)
        img[5, 7] = peak
        s, ratio = DI.auto_threshold(mi.load_dict({"type": "envmap", "bitmap": mi.Bitmap(img)}))
        assert s == want and ratio == pytest.approx(peak, rel=1e-6)


def test_a_map_just_reaching_the_tolerance_is_not_split_one_just_below_is():
    """A constant sky plus a 1.5-degree sun of radiance a: the SH lighting at max_order
    captures exactly 1 - tolerance at a = a*, found in closed form (coefficients and
    energies are linear / quadratic in a); 2 % below a* nothing is split, 2 % above it is."""
    tol, H, W = 0.05, 64, 128
    disk = _sky(H, W, sun=1.0) - _sky(H, W, sun=0.0)
    bg = np.full((H, W, 3), 0.25)

    def proj(img):
        return LG.project_envmap(mi.load_dict({"type": "envmap", "bitmap": mi.Bitmap(img.astype(np.float32))}), 12)
    cB, eB, _ = proj(bg)
    cD, eD, _ = proj(disk)
    _, eS, _ = proj(bg + disk)
    EB, ED = eB.sum(), eD.sum()
    X = (eS.sum() - EB - ED) / 2
    k = 1 - tol
    a = max(np.roots([(cD ** 2).sum() - k * ED, 2 * ((cB * cD).sum() - k * X), (cB ** 2).sum() - k * EB]).real)
    assert a * disk.max() > 20 * 0.25          # bright enough to be a sun (the ladder's 20 x median)
    for f, split in ((0.98, False), (1.02, True)):
        sc = _env_scene(bg + f * a * disk)
        whole = LG.project_lighting(sc, tolerance=tol, sun_threshold=0.0)
        assert whole.reached is not split and (whole.captured < k) is split      # the premise
        L = LG.project_lighting(sc, tolerance=tol)
        assert bool(L.direct) is split and (L.sun_auto is not None) is split
        if split:
            assert L.sun_auto["split"] and L.sun_auto["after"] > k > L.sun_auto["before"]


def _wide_scene(radius=18.7, sun=100.0, res=(8, 8)):
    T = mi.ScalarTransform4f
    return mi.load_dict({"type": "scene",
                         "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": res[0],
                                                                      "height": res[1]}},
                         "env": {"type": "envmap", "bitmap": mi.Bitmap(_sky(radius=radius, sun=sun))},
                         "ball": {"type": "sphere", "to_world": T().translate([0, 0, 4])}})


def test_a_wide_bright_lobe_is_split_off_and_sampled_and_the_summary_says_so():
    """A bright region 18.7 degrees in radius (a cathedral window) is too wide for one
    direction and too sharp for SH: auto splits it off as a LobeLight of its pixels."""
    integ = mi.load_dict({"type": "shprt", "max_depth": 2, "cache": False, "progress": False})
    integ.prepare_scene(_wide_scene())
    L = integ.state.lighting
    assert L.sun_auto["split"] and len(L.direct) == 1
    lobe = L.direct[0]
    assert isinstance(lobe, DI.LobeLight) and DI.SUN_MAX_RADIUS < lobe.radius_deg <= DI.LOBE_MAX_RADIUS
    # its centroid is the window's centre; its power is the pixels' (one pmf, sum 1)
    assert float(lobe.direction @ SUN) > math.cos(math.radians(1.0))
    np.testing.assert_allclose(lobe.irradiance, lobe.power.sum(0))
    assert abs(lobe.pmf.sum() - 1) < 1e-12 and (lobe.pmf >= 0).all()
    # the nodes' stratified set: its channel sums add up to the lobe's power exactly
    d, w = lobe.node_samples(16)
    assert d.shape == (16, 3) and np.allclose(np.linalg.norm(d, axis=1), 1)
    np.testing.assert_allclose(w.sum(), lobe.power.sum(), rtol=1e-10)
    # the energy counted as captured is the lobe's own SH energy, below a point light's
    assert 0 < lobe.sh_energy(12) < DI.DirectLight(lobe.direction, lobe.irradiance, "x").sh_energy(12)
    s = integ.last_summary
    assert "sampled its pixels" in s and "sampled over its" in s and "WARNING: lighting" not in s


def test_the_lobe_size_rules_at_their_boundaries(monkeypatch):
    """One direction up to SUN_MAX_RADIUS, sampled up to LOBE_MAX_RADIUS, SH beyond:
    moving either limit just past the lobe's measured radius flips the outcome."""
    img = _sky(radius=18.7, sun=100.0)
    sc = _env_scene(img)
    em = sc.environment()
    _, light, _ = DI.envmap_sun(em, 50.0, 3)
    r = light.radius_deg
    monkeypatch.setattr(DI, "SUN_MAX_RADIUS", r + 1e-6)
    _, point, _ = DI.envmap_sun(em, 50.0, 3)
    assert type(point) is DI.DirectLight and abs(point.radius_deg - r) < 1e-9
    np.testing.assert_allclose(point.irradiance, light.irradiance, rtol=1e-9)
    monkeypatch.setattr(DI, "SUN_MAX_RADIUS", r - 1e-6)
    assert isinstance(DI.envmap_sun(em, 50.0, 3)[1], DI.LobeLight)
    monkeypatch.setattr(DI, "LOBE_MAX_RADIUS", r - 1e-6)
    sub, none, why = DI.envmap_sun(em, 50.0, 3)
    assert sub is None and none is None and "not compact" in why


def test_a_bright_region_wider_than_the_lobe_limit_stays_in_sh_and_the_warning_says_why():
    sc = _wide_scene(radius=DI.LOBE_MAX_RADIUS + 8)
    integ = mi.load_dict({"type": "shprt", "max_depth": 2, "cache": False, "progress": False})
    integ.prepare_scene(sc)
    L = integ.state.lighting
    assert not L.direct and not L.sun_auto["split"] and "not compact" in L.sun_auto["why"]
    s = integ.last_summary
    assert "sun_threshold: auto:" in s and "no split" in s
    assert "WARNING: lighting order" in s and "sun_threshold=auto split nothing off" in s and "not compact" in s
    # with 0 the warning points at auto instead
    zero = mi.load_dict({"type": "shprt", "max_depth": 2, "cache": False, "progress": False, "sun_threshold": 0})
    zero.prepare_scene(sc)
    assert "sun_threshold='auto' (the default)" in zero.last_summary


def _ball_scene():
    T = mi.ScalarTransform4f
    return mi.load_dict({
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0, -4.2, 2.6], target=[0, 0, 0.4], up=[0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": 48, "height": 36, "rfilter": {"type": "box"}}},
        "env": {"type": "envmap", "bitmap": mi.Bitmap(_sky())},
        "ball": {"type": "ply", "filename": os.path.join(ASSETS, "sphere.ply"),
                 "to_world": T().translate([0, 0, 0.6]).scale(0.5),
                 "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.5, 0.3]}}},
        "floor": {"type": "ply", "filename": os.path.join(ASSETS, "plane.ply"), "to_world": T().scale(3)}},
        optimize=False)


def test_relight_turns_an_auto_split_sun_with_the_map():
    scene = _ball_scene()
    props = {"type": "shprt", "max_depth": 2, "cache": False, "progress": False, "light_order": 8,
             "visibility_order": 6}
    integ = mi.load_dict(props)
    mi.render(scene, integrator=integ, spp=1)
    assert integ.state.lighting.sun_auto["split"]
    params = mi.traverse(scene)
    params["env.to_world"] = mi.Transform4f().rotate([0, 0, 1], 50) @ params["env.to_world"]
    params.update()
    relit = np.array(mi.render(scene, integrator=integ, spp=1))
    assert integ.state.changes.lighting.relit
    assert integ.state.lighting.sun_auto["split"] and "sun_threshold: auto:" in integ.summary()
    fresh_integ = mi.load_dict(props)
    fresh = np.array(mi.render(scene, integrator=fresh_integ, spp=1))
    np.testing.assert_allclose(integ.state.lighting.direct[0].direction,
                               fresh_integ.state.lighting.direct[0].direction, atol=1e-4)
    np.testing.assert_allclose(relit, fresh, rtol=2e-3, atol=2e-3 * fresh.max())


@pytest.mark.slow
def test_default_settings_match_path_under_a_sunny_sky():
    """At default settings (sun_threshold auto) the sunny sky renders like path (max_depth
    2) within the bounds of test_direct's split-sun test; with 0 it rings."""
    from mi_shprod import validation as V
    scene = _ball_scene()
    mask = V.shape_map(scene).interior
    ref = V.reference(scene, spp=256, seeds=4, cache=False)
    out = {}
    for label, props in (("auto", {}), ("zero", {"sun_threshold": 0.0})):
        integ = mi.load_dict({"type": "shprt", "max_depth": 2, "cache": False, "progress": False,
                              "visibility_samples": 1024, **props})
        out[label] = V.compare(V.prt_estimate(scene, integ, spp=4, seeds=range(2)), ref, mask), integ
    m, integ = out["auto"]
    assert m["excess"] < 2.0, m["excess"]
    assert abs(m["mean_err"]) < 0.01 + 3 * m["mean_se"], m
    assert "sun_threshold: auto:" in integ.summary() and "WARNING: lighting" not in integ.summary()
    assert out["zero"][0]["excess"] > 4.0, out["zero"][0]["excess"]


@pytest.mark.parametrize("depth", [2, -1])
def test_a_sampled_lobe_renders_like_path(depth):
    """The cathedral window: within 2x path's noise at max_depth 2 and at all bounces
    (its bounced light through the nodes' stratified pixels), where SH alone (0) is
    far off (its shadow blurs away)."""
    from mi_shprod import validation as V
    img = _sky(radius=18.7, sun=100.0)
    scene = _ball_scene()
    params = mi.traverse(scene)
    params["env.data"] = _with_wrap(img)
    params.update()
    mask = V.shape_map(scene).interior
    ref = V.reference(scene, spp=256, seeds=4, max_depth=depth, cache=False)
    out = {}
    for label, props in (("auto", {}), ("zero", {"sun_threshold": 0.0})):
        integ = mi.load_dict({"type": "shprt", "max_depth": depth, "cache": False, "progress": False,
                              "visibility_samples": 1024, **props})
        out[label] = V.compare(V.prt_estimate(scene, integ, spp=4, seeds=range(2)), ref, mask), integ
    m, integ = out["auto"]
    assert isinstance(integ.state.lighting.direct[0], DI.LobeLight)
    assert m["excess"] < 2.0, m["excess"]
    assert abs(m["mean_err"]) < 0.01 + 3 * m["mean_se"], m
    assert out["zero"][0]["excess"] > 4.0, out["zero"][0]["excess"]


def _with_wrap(img):
    """An envmap bitmap as Mitsuba 3.9's ``data`` parameter holds it (a wrap column each side)."""
    a = np.asarray(img, np.float32)
    return mi.TensorXf(np.concatenate([a[:, -1:], a, a[:, :1]], axis=1))


def test_relight_turns_a_sampled_lobe_with_the_map():
    """A rotated map turns the lobe's pixels (LobeLight.transformed): the relit frame
    equals a fresh render of the rotated scene (same samples, same pixels)."""
    scene = _ball_scene()
    params = mi.traverse(scene)
    params["env.data"] = _with_wrap(_sky(radius=18.7, sun=100.0))
    params.update()
    props = {"type": "shprt", "max_depth": 2, "cache": False, "progress": False, "light_order": 8,
             "visibility_order": 6}
    integ = mi.load_dict(props)
    mi.render(scene, integrator=integ, spp=2)
    assert isinstance(integ.state.lighting.direct[0], DI.LobeLight)
    params["env.to_world"] = mi.Transform4f().rotate([0, 0, 1], 50) @ params["env.to_world"]
    params.update()
    relit = np.array(mi.render(scene, integrator=integ, spp=2))
    assert integ.state.changes.lighting.relit
    fresh_integ = mi.load_dict(props)
    fresh = np.array(mi.render(scene, integrator=fresh_integ, spp=2))
    a, b = integ.state.lighting.direct[0], fresh_integ.state.lighting.direct[0]
    np.testing.assert_allclose(a.directions, b.directions, atol=1e-5)
    np.testing.assert_allclose(relit, fresh, rtol=2e-3, atol=2e-3 * fresh.max())
