"""Interreflection (``max_depth``): the bounce rule, the furnace, reuse across frames
and the disk cache, the shading modes and the glossy receivers' order.

Independent references: a white furnace (albedo 1 in a constant environment: the
exact radiance is the environment's everywhere), Mitsuba's ``path`` at the same
``max_depth`` (tests/validation/test_interreflection_validation.py) and, for the
glossy inner product, the package's SphGrid product integral."""
import math
import re

import numpy as np
import pytest

import mi_shprod  # noqa: F401
import mitsuba as mi

from mi_shprod.prt.plan import indirect as plan_ind
from mi_shprod.prt.plan.properties import Config, PropertyError
from mi_shprod.prt.transfer import indirect as ind
from mi_shprod.prt.transfer import visibility as vis
from mi_shprod.sh import SQRT4PI

pytestmark = pytest.mark.usefixtures("mi_variant")

def T():
    return mi.ScalarTransform4f()


def shprt(**props):
    return mi.load_dict({"type": "shprt", "progress": False, "cache": False, **props})


def torus_furnace(albedo=1.0, W=48, H=36):
    """A closed torus (one-sided, outward normals) in a constant environment of radiance 1."""
    return mi.load_dict({
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 35,
                   "to_world": T().look_at(origin=[0, -3.2, 2.2], target=[0, 0, 0], up=[0, 0, 1]),
                   "sampler": {"type": "independent", "sample_count": 4},
                   "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}}},
        "torus": {"type": "ply", "filename": _asset("torus.ply"),
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": albedo}}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
    }, optimize=False)


def _asset(name):
    import os
    return os.path.join(os.path.dirname(__file__), "..", "..", "scenes", "assets", name)


def ball_on_floor(floor="rectangle", W=40, H=30, bsdf=None):
    """A diffuse sphere resting on a floor under the band-limited test envmap."""
    return mi.load_dict({
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0, -4, 2], target=[0, 0, 0.4], up=[0, 0, 1]),
                   "sampler": {"type": "independent", "sample_count": 4},
                   "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}}},
        "ball": {"type": "sphere", "center": [0, 0, 0.5], "radius": 0.5,
                 "bsdf": bsdf or {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.8, 0.6, 0.4]}}},
        "floor": {"type": floor, "to_world": T().scale(3.0),
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.7, 0.7]}}},
        "env": {"type": "envmap", "filename": _asset("env_bl5.exr")},
    }, optimize=False)


# ---------------------------------------------------------------------------- the rule

def test_default_max_depth_is_paths_default():
    path = str(mi.load_dict({"type": "path"}))
    want = int(re.search(r"max_depth\s*=\s*(-?\d+)", path).group(1))
    want = want - (1 << 32) if want >= (1 << 31) else want      # printed as an unsigned 32-bit integer
    assert Config().max_depth == want == -1


@pytest.mark.parametrize("depth, bounces", [(-1, None), (0, 0), (1, 0), (2, 0), (3, 1), (4, 2), (7, 5)])
def test_bounces_are_max_depth_minus_two(depth, bounces):
    assert plan_ind.bounces_for(depth) == bounces


@pytest.mark.parametrize("bad", [-2, "two", 1.5, True, None])
def test_max_depth_errors_name_the_property_and_range(bad):
    with pytest.raises(PropertyError, match=r"max_depth.*-1 \(all bounces\) or an integer >= 0"):
        Config(max_depth=bad)


def test_indirect_samples_and_order_are_checked():
    with pytest.raises(PropertyError, match="indirect_samples"):
        Config(indirect_samples=3)
    with pytest.raises(PropertyError, match="indirect_order"):
        Config(indirect_order=0)


def test_all_bounces_stop_once_two_in_a_row_add_less_than_tolerance():
    s = torus_furnace(albedo=0.9)
    node = [ind.NodeShape(0, s.shapes()[0], "vertex", 0, False)]
    eps = vis.default_eps(s)
    for tol in (0.05, 0.01):
        tr = ind.precompute(s, node, 2, 3, 256, eps, None, tol)
        a = tr.added
        assert a[-1] + a[-2] < tol, (tol, a)
        assert all(a[b] + (a[b - 1] if b else 0.0) >= tol for b in range(len(a) - 1)), (tol, a)
        assert tr.bounces == len(a) and tr.converged
    fixed = ind.precompute(s, node, 2, 3, 256, eps, 2, 0.5, keep_direct=True)
    assert fixed.bounces == len(fixed.added) == 2          # a fixed count ignores the tolerance
    one = ind.precompute(s, node, 2, 3, 256, eps, 1, 0.5)
    assert one.bounces == 1
    # T_ind(2 bounces) - T_ind(1 bounce) is the second bounce alone: its area-weighted
    # size over T_0's is what 'added' reports for it
    P, _, F = vis.mesh_vertex_data(s.shapes()[0])
    area = ind._node_areas(node, [(P, None, F)])
    d = fixed.T[0].astype(np.float64) - one.T[0]
    T0 = fixed.extra["T0"].astype(np.float64)
    r = math.sqrt(np.sum(area[:, None] * d * d) / np.sum(area[:, None] * T0 * T0))
    assert r == pytest.approx(fixed.added[1], rel=1e-3)


# ---------------------------------------------------------------------------- furnace

def test_white_furnace_nodes_sum_to_the_environment():
    """Albedo 1 in a constant environment of radiance 1: the exact solution is
    radiance 1 everywhere, so T_0·L + T_ind·L = 1 at every node (all bounces)."""
    s = torus_furnace(albedo=1.0)
    node = [ind.NodeShape(0, s.shapes()[0], "vertex", 0, False)]
    tr = ind.precompute(s, node, 2, 3, 1024, vis.default_eps(s), None, 1e-3, keep_direct=True)
    L = np.zeros((3, 4))
    L[:, 0] = SQRT4PI
    total = tr.extra["T0"] @ L[0] + tr.apply(L)[0][0]
    direct = tr.extra["T0"] @ L[0]
    assert direct.min() < 0.8                       # the torus's hole sees itself: bounces matter
    dev = np.abs(total - 1.0)
    # a coarse mesh's smooth normals send a few grazing rays into the neighbouring face
    # (its back side, black, as in Mitsuba's path): up to ~5 % at 1 % of the torus's nodes
    assert abs(total.mean() - 1.0) < 0.005 and np.percentile(dev, 95) < 0.01 and dev.max() < 0.06 \
        and total.max() < 1.005, \
        (total.mean(), total.min(), total.max())


def test_white_furnace_image_and_monotone_bounces():
    from mi_shprod.validation import shape_map
    s = torus_furnace(albedo=1.0)
    inside = shape_map(s).interior
    means = {}
    for d in (2, 3, 4, -1):
        img = np.asarray(mi.render(s, integrator=shprt(max_depth=d, tolerance=1e-3), spp=4))
        means[d] = float(img[inside].mean())
    assert means[2] < means[3] < means[4] < means[-1]
    assert means[2] < 0.97 and abs(means[-1] - 1.0) < 0.005, means
    ref = np.asarray(mi.render(s, integrator=mi.load_dict({"type": "path"}), spp=256))
    assert abs(means[-1] - float(ref[inside].mean())) < 0.005


def test_max_depth_zero_and_one_match_paths_meaning():
    s = ball_on_floor()
    zero = np.asarray(mi.render(s, integrator=shprt(max_depth=0), spp=1))
    assert not zero.any()
    one = np.asarray(mi.render(s, integrator=shprt(max_depth=1), spp=4))
    ref = np.asarray(mi.render(s, integrator=mi.load_dict({"type": "path", "max_depth": 1}), spp=4))
    from mi_shprod.validation import shape_map
    sm = shape_map(s)
    assert not one[sm.objects].any() and not ref[sm.interior].any()
    bg = sm.background
    assert bg.any() and np.allclose(one[bg], ref[bg], rtol=0.05, atol=1e-3)


# ---------------------------------------------------------------------------- frames

def test_relit_frame_reuses_the_transfer_and_matches_a_fresh_render(tmp_path):
    s = ball_on_floor()
    integ = shprt(analytic_grid=32)
    mi.render(s, integrator=integ, spp=1)
    first = integ.plan
    assert first.indirect is not None and first.indirect.transfer.bounces >= 1
    params = mi.traverse(s)
    params["env.to_world"] = mi.Transform4f().rotate([0, 0, 1], 70) @ params["env.to_world"]
    params.update()
    img = np.asarray(mi.render(s, integrator=integ, spp=1))
    assert integ.changes.lighting.relit
    assert integ.plan.indirect.record is first.indirect.record          # the transfer, by reference
    assert integ.plan.indirect is not first.indirect                    # applied to the new lighting
    fresh = np.asarray(mi.render(s, integrator=shprt(analytic_grid=32), spp=1))
    assert np.abs(img - fresh).max() <= 2e-3 * max(float(fresh.max()), 1e-6)
    # an unchanged frame reuses the view itself
    mi.render(s, integrator=integ, spp=1)
    assert integ.changes.none


def test_a_second_render_loads_the_transfer_from_the_disk_cache(tmp_path):
    s = ball_on_floor()
    props = dict(cache=True, cache_dir=str(tmp_path), analytic_grid=32)
    a = shprt(**props)
    ia = np.asarray(mi.render(s, integrator=a, spp=1))
    assert not a.plan.indirect.transfer.cached
    b = shprt(**props)
    ib = np.asarray(mi.render(s, integrator=b, spp=1))
    assert b.plan.indirect.transfer.cached
    assert np.array_equal(ia, ib)
    # a different sender albedo is a different entry (not the cached one)
    params = mi.traverse(s)
    params["floor.bsdf.reflectance.value"] = mi.Color3f(0.2, 0.2, 0.2)
    params.update()
    c = shprt(**props)
    mi.render(s, integrator=c, spp=1)
    assert not c.plan.indirect.transfer.cached


def test_changing_a_bsdf_recomputes_the_transfer_in_the_same_integrator():
    s = ball_on_floor()
    integ = shprt(analytic_grid=32, max_depth=3)      # one bounce: linear in the floor's albedo
    mi.render(s, integrator=integ, spp=1)
    rec = integ.plan.indirect.record
    ball = next(e.index for e in integ.plan.shapes if e.name == "ball")
    before = integ.plan.indirect.values[ball].copy()
    params = mi.traverse(s)
    params["floor.bsdf.reflectance.value"] = mi.Color3f(0.05, 0.05, 0.05)
    params.update()
    mi.render(s, integrator=integ, spp=1)
    assert integ.plan.indirect.record is not rec
    after = integ.plan.indirect.values[ball]
    # the ball's one-bounce light comes off the floor: 14x darker floor, 14x less light
    assert float(after.sum()) == pytest.approx(float(before.sum()) * 0.05 / 0.7, rel=2e-3)


def test_bounced_aov_is_the_difference_to_direct_only():
    s = ball_on_floor()
    full = shprt(analytic_grid=32, clamp_negative=False, aovs="indirect")
    img = np.asarray(mi.render(s, integrator=full, spp=4, seed=3))
    direct = np.asarray(mi.render(s, integrator=shprt(analytic_grid=32, clamp_negative=False, max_depth=2),
                                  spp=4, seed=3))
    rgb, bounced = img[..., :3], img[..., 3:6]
    assert float(bounced.max()) > 0.01
    assert np.allclose(rgb - direct, bounced, atol=1e-4 * max(1.0, float(rgb.max())))


def test_vertex_shading_carries_the_bounced_light_too():
    import os
    scene = os.path.join(os.path.dirname(__file__), "..", "..", "scenes", "scene_a_diffuse.xml")
    s = mi.load_file(scene, optimize=False, resx=48, resy=36)
    imgs = {}
    for shading in ("pixel", "vertex"):
        for d in (2, -1):
            imgs[shading, d] = np.asarray(mi.render(s, integrator=shprt(shading=shading, max_depth=d), spp=4))
    for shading in ("pixel", "vertex"):
        gain = imgs[shading, -1].mean() / imgs[shading, 2].mean()
        assert gain > 1.01, (shading, gain)
    gp = imgs["pixel", -1].mean() - imgs["pixel", 2].mean()
    gv = imgs["vertex", -1].mean() - imgs["vertex", 2].mean()
    assert gv == pytest.approx(gp, rel=0.1)


# ---------------------------------------------------------------------------- glossy receivers

def glossy_scene():
    return ball_on_floor(bsdf={"type": "roughconductor", "material": "Au", "alpha": 0.3})


def test_glossy_receiver_order_is_capped_by_its_brdf_order():
    s = glossy_scene()
    integ = shprt(analytic_grid=24, brdf_order=3, indirect_order=4)
    mi.render(s, integrator=integ, spp=1)
    assert integ.plan.indirect.transfer.n_I == 3            # min(indirect_order, n_rho)
    integ = shprt(analytic_grid=24, brdf_order=3, indirect_order=2)
    mi.render(s, integrator=integ, spp=1)
    assert integ.plan.indirect.transfer.n_I == 2
    integ = shprt(analytic_grid=24, brdf_order=5)
    mi.render(s, integrator=integ, spp=1)
    assert 1 <= integ.plan.indirect.transfer.n_I <= 5        # auto: within the cap
    assert integ.plan.indirect.transfer.M.shape[2] == integ.plan.indirect.transfer.n_I ** 2


def test_glossy_inner_product_equals_the_sphgrid_product_integral():
    """The shading's ∫ L_ind ρ (an inner product over the common bands) against the
    package's SphGrid product integral of the two functions at their own orders."""
    from mi_shprod.product import product_integral
    rng = np.random.default_rng(3)
    a = rng.normal(size=(64, 9))          # n_I = 3
    b = rng.normal(size=(64, 25))         # n_rho = 5
    dot = np.sum(a * b[:, :9], axis=1)
    ref = product_integral(a, b)
    assert np.allclose(dot, ref, rtol=1e-4, atol=1e-4)


def test_glossy_receiver_gets_bounced_light():
    s = glossy_scene()
    integ = shprt(analytic_grid=24, clamp_negative=False, aovs="indirect")
    img = np.asarray(mi.render(s, integrator=integ, spp=2))
    ball = next(e.index for e in integ.plan.shapes if e.name == "ball")
    L_ind = integ.plan.indirect.values[ball]            # [C, nodes, n_I²]: the incident SH per node
    assert L_ind.ndim == 3 and float(L_ind[..., 0].max()) > 0.01      # the lit floor below the ball
    assert float(img[..., 3:6].max()) > 0.005


# ---------------------------------------------------------------------------- dynamic, export, summary

def test_dynamic_shapes_are_left_out_of_the_bounced_light_and_said_so():
    s = mi.load_dict({
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0, -4, 2], target=[0, 0, 0.4], up=[0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": 32, "height": 24}},
        "ball": {"type": "sphere", "center": [0, 0, 0.5], "radius": 0.5, "bsdf": {"type": "diffuse"}},
        "wall": {"type": "rectangle", "to_world": T().translate([0, 1.5, 1]) @ T().rotate([1, 0, 0], 90),
                 "bsdf": {"type": "diffuse"}},
        "floor": {"type": "rectangle", "to_world": T().scale(3.0), "bsdf": {"type": "diffuse"}},
        "env": {"type": "envmap", "filename": _asset("env_bl5.exr")},
    }, optimize=False)
    integ = shprt(dynamic="ball", analytic_grid=24, oof_shells=4, oof_directions=8)
    mi.render(s, integrator=integ, spp=1)
    view = integ.plan.indirect
    assert view.record.dynamic == ("ball",)
    assert "interreflection among static shapes only" in integ.summary()
    floor = next(e.index for e in integ.plan.shapes if e.name == "floor")
    assert float(view.values[floor].max()) > 1e-3          # the wall's light reaches the floor
    E0 = {k: v.copy() for k, v in view.values.items()}
    params = mi.traverse(s)
    params["ball.to_world"] = mi.Transform4f().translate([0.8, 0.0, 0.0]) @ params["ball.to_world"]
    params.update()
    mi.render(s, integrator=integ, spp=1)
    assert integ.changes.moved == {"ball"}
    # nothing bounced off the ball was ever in the floor's light, so none is left behind
    assert integ.plan.indirect.record is view.record
    for k, v in integ.plan.indirect.values.items():
        assert np.array_equal(v, E0[k])


def test_exported_transfer_includes_the_bounced_part(tmp_path):
    import os
    from mi_shprod.prt.transfer_io import export_transfer, load_transfer, shade_transfer
    scene = os.path.join(os.path.dirname(__file__), "..", "..", "scenes", "scene_a_diffuse.xml")
    s = mi.load_file(scene, optimize=False, resx=32, resy=24)
    integ = shprt()
    mi.render(s, integrator=integ, spp=1)
    path = str(tmp_path / "t.npz")
    export_transfer(integ, path)
    data = load_transfer(path)
    inter = data["meta"]["interreflection"]
    assert inter["bounces"] == integ.plan.indirect.transfer.bounces >= 1 and inter["max_depth"] == -1
    plane = data["shapes"]["plane"]
    assert plane["transfer_indirect"].shape == (3,) + plane["transfer"].shape
    with_b = shade_transfer(plane, data["lighting"])
    without = shade_transfer({"transfer": plane["transfer"]}, data["lighting"])
    assert float((with_b - without).max()) > 0
    # the bounced radiance of the file = the render's bounced light at the vertices
    idx = next(e.index for e in integ.plan.shapes if e.name == "plane")
    E = integ.plan.indirect.values[idx]              # [C, vertices]
    assert np.allclose((with_b - without).T, E, rtol=1e-3, atol=1e-5)


def test_summary_says_what_light_transport_is_modelled():
    s = ball_on_floor()
    integ = shprt(analytic_grid=24)
    mi.render(s, integrator=integ, spp=1)
    text = integ.summary()
    tr = integ.plan.indirect.transfer
    assert f"direct + {tr.bounces} interreflection bounce(s)" in text
    assert "not carried:" in text
    integ2 = shprt(analytic_grid=24, max_depth=2)
    mi.render(s, integrator=integ2, spp=1)
    assert "direct light only" in integ2.summary() and integ2.plan.indirect is None


def test_render_time_visibility_shapes_are_named_as_receiving_none():
    s = ball_on_floor()
    integ = shprt(analytic_grid=24, pixel_visibility="ball")
    mi.render(s, integrator=integ, spp=1)
    assert integ.plan.indirect.record.excluded == ("ball",)
    assert any("receive(s) no bounced light" in w for w in integ.plan.warning_texts())


def test_bounce_operators_built_in_blocks_equal_one_block(monkeypatch):
    """The operators are assembled in blocks of hits (bounded memory); a receiver's
    hits may straddle two blocks: the transfer must not depend on the block size."""
    s = torus_furnace(albedo=0.8)
    node = [ind.NodeShape(0, s.shapes()[0], "vertex", 0, False)]
    eps = vis.default_eps(s)
    whole = ind.precompute(s, node, 3, 3, 256, eps, 3, 0.01)
    orig = ind._operators
    monkeypatch.setattr(ind, "_operators", lambda cat, noded, nodes, C: orig(cat, noded, nodes, C, block=37))
    blocks = ind.precompute(s, node, 3, 3, 256, eps, 3, 0.01)
    assert np.abs(whole.T).max() > 0.01
    np.testing.assert_allclose(blocks.T, whole.T, rtol=1e-5, atol=1e-7)


def test_sender_albedo_is_read_from_its_texture():
    """A floor textured half black, half white bounces onto a ball above its white half
    as a uniform white floor does there, and onto one above the black half nearly nothing."""
    def scene(floor_bsdf, x):
        return mi.load_dict({
            "type": "scene",
            "ball": {"type": "sphere", "center": [x, 0, 0.3], "radius": 0.3,
                     "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.5}}},
            "floor": {"type": "rectangle", "to_world": T().scale(3.0), "bsdf": floor_bsdf},
            "env": {"type": "constant"}}, optimize=False)
    half = np.zeros((8, 8, 3), np.float32)
    half[:, 4:] = 1.0                                     # u >= 0.5 (x > 0): white
    tex = {"type": "diffuse", "reflectance": {"type": "bitmap", "bitmap": mi.Bitmap(half), "filter_type": "nearest"}}
    white = {"type": "diffuse", "reflectance": {"type": "rgb", "value": 1.0}}

    def ball_light(bsdf, x):
        s = scene(bsdf, x)
        integ = shprt(analytic_grid=24, max_depth=3)
        mi.render(s, integrator=integ, sensor=mi.load_dict({"type": "perspective", "film": {
            "type": "hdrfilm", "width": 4, "height": 4}}), spp=1)
        ball = next(e.index for e in integ.plan.shapes if e.name == "ball")
        return float(integ.plan.indirect.values[ball].mean())
    on_white, uniform, on_black = ball_light(tex, 1.5), ball_light(white, 1.5), ball_light(tex, -1.5)
    assert on_white == pytest.approx(uniform, rel=0.05)
    assert on_black < 0.1 * uniform
