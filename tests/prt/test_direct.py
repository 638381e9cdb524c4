"""Exact direct terms beside SH: directional lights, sunsky's sun, a sharp sun pulled out
of an envmap (sun_threshold), plastic's Dirac coating. Against Mitsuba's path tracer
(max_depth 2) within a few times the noise, where SH alone rings."""
import math
import os

import numpy as np
import pytest

import mi_shprod  # noqa: F401
import mitsuba as mi

from mi_shprod import validation as V
from mi_shprod.prt.lighting import direct as DI
from mi_shprod.prt.lighting import projection as LG
from mi_shprod.scenegen import envmaps as E

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
ASSETS = os.path.join(ROOT, "scenes", "assets")
pytestmark = [pytest.mark.usefixtures("mi_variant"),
              pytest.mark.skipif(not os.path.isfile(os.path.join(ASSETS, "sphere.ply")),
                                 reason="scene assets not generated")]


SUN = (-0.663, 0.383, 0.643)   # world z-up direction toward the sun (elevation 40 deg)


def sharp_sky(radius=1.5, sun=3000.0, H=128, W=256):
    """The project's HDR test sky (:func:`mi_shprod.scenegen.envmaps.sky_envmap`, world
    z-up with the identity ``to_world``) with a bare sun disk (no glow) of ``radius``
    degrees and radiance ``sun``; returns (image, unit sun direction)."""
    s = np.array(SUN) / np.linalg.norm(SUN)
    return E.sky_envmap(H, W, sun_dir=s, sun_radius_deg=radius, sun_radiance=sun, glow=0.0), s


def _scene(emitter, bsdf=None, extra=None):
    T = mi.ScalarTransform4f
    d = {"type": "scene",
         "sensor": {"type": "perspective", "fov": 40,
                    "to_world": T().look_at(origin=[0, -4.2, 2.6], target=[0, 0, 0.4], up=[0, 0, 1]),
                    "film": {"type": "hdrfilm", "width": 48, "height": 36, "rfilter": {"type": "box"}}},
         "env": emitter,
         "ball": {"type": "ply", "filename": os.path.join(ASSETS, "sphere.ply"),
                  "to_world": T().translate([0, 0, 0.6]).scale(0.5),
                  "bsdf": bsdf or {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.5, 0.3]}}},
         "floor": {"type": "ply", "filename": os.path.join(ASSETS, "plane.ply"), "to_world": T().scale(3)}}
    d.update(extra or {})
    return mi.load_dict(d, optimize=False)


def _sky_env():
    return {"type": "envmap", "bitmap": mi.Bitmap(sharp_sky()[0])}


def _vs_path(scene, **props):
    integ = mi.load_dict({"type": "shprt", "max_depth": 2, "cache": False, "progress": False, "visibility_samples": 1024,
                          **props})
    mask = V.shape_map(scene).interior
    ref = V.reference(scene, spp=256, seeds=4, cache=False)
    return V.compare(V.prt_estimate(scene, integ, spp=4, seeds=range(2)), ref, mask), integ


def test_envmap_sun_detection_finds_the_disk_and_its_irradiance():
    img, s = sharp_sky(radius=2.0)
    em = mi.load_dict({"type": "envmap", "bitmap": mi.Bitmap(img)})
    sub, light, note = DI.envmap_sun(em, 50.0, 3)
    assert sub is not None and note == ""
    assert math.degrees(math.acos(min(1.0, float(light.direction @ s)))) < 0.3
    # irradiance: ∫ (map − filled map) dω as Mitsuba evaluates both (bilinear lookups),
    # by dense quadrature over a 6-degree cap around the sun
    x, w = np.polynomial.legendre.leggauss(200)
    r = math.radians(6.0) * 0.5 * (x + 1)
    wr = math.radians(6.0) * 0.5 * w * np.sin(r)
    ph = (np.arange(400) + 0.5) * 2 * math.pi / 400
    u = np.cross(s, [0.0, 0.0, 1.0])
    u /= np.linalg.norm(u)
    v = np.cross(s, u)
    R, P = np.meshgrid(r, ph, indexing="ij")
    dirs = (np.cos(R)[..., None] * s + np.sin(R)[..., None] * (np.cos(P)[..., None] * u
                                                               + np.sin(P)[..., None] * v)).reshape(-1, 3)
    wts = (wr[:, None] * np.full(400, 2 * math.pi / 400)).reshape(-1)
    expect = (LG.eval_radiance(em, dirs) - LG.eval_radiance(sub, dirs)) @ wts
    np.testing.assert_allclose(light.irradiance, expect, rtol=0.02)
    # the filled map has no sun left: its brightest pixel is sky
    assert np.array(mi.traverse(sub)["data"]).max() < 5.0
    # a region wider than a sun is sampled (a LobeLight); wider than a lobe, left in
    # SH with the reason
    wide, _ = sharp_sky(radius=25.0, sun=100.0)
    _, light1, _ = DI.envmap_sun(mi.load_dict({"type": "envmap", "bitmap": mi.Bitmap(wide)}), 50.0, 3)
    assert isinstance(light1, DI.LobeLight)
    broad, _ = sharp_sky(radius=DI.LOBE_MAX_RADIUS + 5, sun=100.0)
    sub2, light2, note2 = DI.envmap_sun(mi.load_dict({"type": "envmap", "bitmap": mi.Bitmap(broad)}), 50.0, 3)
    assert sub2 is None and light2 is None and "not compact" in note2
    # and a soft sky has none
    soft = sharp_sky(sun=1.0)[0]
    assert DI.envmap_sun(mi.load_dict({"type": "envmap", "bitmap": mi.Bitmap(soft)}), 50.0, 3)[0] is None


@pytest.mark.slow
def test_split_sun_matches_path_where_sh_alone_rings():
    scene = _scene(_sky_env())
    sh_only, _ = _vs_path(scene, sun_threshold=0.0)             # the whole map in SH (auto would split)
    split, integ = _vs_path(scene, sun_threshold=50.0)
    assert sh_only["excess"] > 4.0, sh_only["excess"]          # SH at max_order rings
    assert split["excess"] < 2.0, split["excess"]               # within the noise of both
    assert abs(split["mean_err"]) < 0.01 + 3 * split["mean_se"]
    s = integ.summary()
    assert "exact direct terms" in s and "sun of envmap 'env'" in s
    # plastic: the coating's mirror reflection of the sky (and sun) is exact too
    plastic = _scene(_sky_env(), bsdf={"type": "plastic"})
    m, integ = _vs_path(plastic, sun_threshold=50.0)
    assert m["excess"] < 2.0, m["excess"]
    assert "Dirac reflection lobe" in integ.summary()


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["directional", "sunsky"])
def test_directional_and_sunsky_match_path(kind):
    if kind == "directional":
        scene = _scene({"type": "constant", "radiance": 0.2},
                       extra={"key": {"type": "directional", "direction": [-0.4, 0.3, -0.8],
                                      "irradiance": {"type": "rgb", "value": [4, 3.5, 3]}}})
    else:
        scene = _scene({"type": "sunsky", "sun_direction": [0.4, -0.3, 0.8]})
    m, integ = _vs_path(scene)
    assert m["excess"] < 2.0 and abs(m["mean_err"]) < 0.01 + 3 * m["mean_se"], m
    lights = integ.state.lighting.direct
    assert len(lights) == 1
    want = np.array([0.4, -0.3, 0.8]) / np.linalg.norm([0.4, -0.3, 0.8])
    np.testing.assert_allclose(lights[0].direction, want, atol=1e-3)
    if kind == "sunsky":
        assert 0.2 < lights[0].radius_deg < 0.4      # Mitsuba's sun disk (~0.27 deg)


def test_directional_only_scene_and_relit_sun(tmp_path):
    key = {"type": "directional", "direction": [-0.4, 0.3, -0.8], "irradiance": 3.0}
    scene = _scene(key)
    integ = mi.load_dict({"type": "shprt", "max_depth": 2, "cache": False, "progress": False})
    img = np.array(mi.render(scene, integrator=integ, spp=2))
    ref = np.array(mi.render(scene, integrator=mi.load_dict({"type": "direct", "emitter_samples": 1,
                                                                  "bsdf_samples": 0}), spp=2))
    # a directional light is shaded exactly: the same image as Mitsuba's direct integrator
    np.testing.assert_allclose(img, ref, rtol=2e-3, atol=2e-4)
    assert integ.state.lighting.kind == "none"
    # a rotated envmap with its sun split off: the sun turns with it (no re-projection)
    scene = _scene(_sky_env())
    integ = mi.load_dict({"type": "shprt", "max_depth": 2, "cache": False, "progress": False, "sun_threshold": 50.0,
                          "light_order": 8, "visibility_order": 6})
    np.array(mi.render(scene, integrator=integ, spp=1))
    params = mi.traverse(scene)
    params["env.to_world"] = mi.Transform4f().rotate([0, 0, 1], 50) @ params["env.to_world"]
    params.update()
    relit = np.array(mi.render(scene, integrator=integ, spp=1))
    assert integ.state.changes.lighting.relit
    fresh_integ = mi.load_dict({"type": "shprt", "max_depth": 2, "cache": False, "progress": False, "sun_threshold": 50.0,
                                "light_order": 8, "visibility_order": 6})
    fresh = np.array(mi.render(scene, integrator=fresh_integ, spp=1))
    np.testing.assert_allclose(integ.state.lighting.direct[0].direction,
                               fresh_integ.state.lighting.direct[0].direction, atol=1e-4)
    np.testing.assert_allclose(relit, fresh, rtol=2e-3, atol=2e-3 * fresh.max())


def test_local_lights_are_not_part_of_the_sh_lighting():
    # a point light is shaded by emitter sampling (mi_shprod.prt.lighting.local):
    # neither SH lighting nor an exact directional term
    L = LG.project_lighting(_scene({"type": "point", "position": [0, 0, 3]}), order=2)
    assert L.kind == "none" and not L.direct and not np.any(L.coeffs)
