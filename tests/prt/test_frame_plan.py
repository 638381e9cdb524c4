"""The frame plan's rules, pinned so that a rule off by one fails a test: the order
lookup and the exact caps (:func:`orders_for`), the caps' extra orders from shadow
fields, the Gaunt path's truncation, the static-shadow lattice, the plan's reuse
by reference and its typed changes, and warnings once per cause.

The caps are checked twice: as a pure function (the exact order each rule gives)
and in renders, where a capped order must give the image of the uncapped one
(the cap is exact) while one order lower must not (the cap is tight)."""
import logging
import math
import os

import numpy as np
import pytest

import mi_shprod  # noqa: F401
import mitsuba as mi

from mi_shprod.prt.plan import dynamic as DY
from mi_shprod.prt.plan import orders as O
from mi_shprod.prt.plan.changes import Changes, Lighting
from mi_shprod.prt.plan.properties import Config
from mi_shprod.prt.shading import fields as FL
from mi_shprod.prt.shading.pixel import gaunt_truncation
from mi_shprod.prt.transfer import rigid as RG
from mi_shprod.prt.transfer import visibility as VI
from mi_shprod.sh import eval_sh

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SPHERE_PLY = os.path.join(ROOT, "scenes", "assets", "sphere.ply")
PLANE_PLY = os.path.join(ROOT, "scenes", "assets", "plane.ply")
pytestmark = [pytest.mark.usefixtures("mi_variant"),
              pytest.mark.skipif(not os.path.isfile(SPHERE_PLY), reason="scene assets not generated")]


# ---------------------------------------------------------------------------- order rules (pure)

def test_requested_order_override_beats_global_and_says_its_source():
    table = {"teapot": 7, "ball": None}
    assert O.requested(table, 5, "teapot") == (7, O.SHAPE)
    assert O.requested(table, 5, "ball") == (None, O.AUTO_SOURCE)      # 'ball:auto' overrides the global 5
    assert O.requested(table, 5, "floor") == (5, O.GLOBAL)
    assert O.requested(table, None, "floor") == (None, O.AUTO_SOURCE)
    assert O.requested(table, 5, "") == (5, O.GLOBAL)                  # unnamed shapes take the global


def _one(nL, nV, nR, extra=0, cap_L=True, cap_V=True, cap_R=True):
    fo = O.orders_for(O.Request(nL, cap_L), [O.ShapeRequest(O.Request(nV, cap_V), O.Request(nR, cap_R), extra)])
    return fo, fo.shapes[0]


@pytest.mark.parametrize("nL,nR,extra", [(3, 3, 0), (5, 2, 0), (2, 4, 3), (4, 1, 6)])
def test_visibility_cap_is_n_L_plus_n_rho_minus_1_plus_extra(nL, nR, extra):
    bound = nL + nR - 1 + extra
    for nV in (bound - 1, bound, bound + 1, bound + 7):
        _, s = _one(nL, nV, nR, extra, cap_L=False, cap_R=False)
        assert s.n_V == min(nV, bound) and s.vis_capped == (nV > bound)
    _, s = _one(nL, bound + 3, nR, extra, cap_L=False, cap_V=False, cap_R=False)
    assert s.n_V == bound + 3 and not s.vis_capped                      # a per-shape order is kept


def test_brdf_cap_is_n_L_plus_n_V_minus_1_plus_extra():
    _, s = _one(3, 12, 3, cap_L=False)
    assert (s.n_V, s.n_rho) == (5, 3) and s.vis_capped and not s.brdf_capped
    for nR in (13, 14, 15, 20):                                          # bound 3 + 12 - 1 = 14
        _, s = _one(3, 12, nR, cap_L=False)
        assert (s.n_V, s.n_rho, s.brdf_capped) == (12, min(nR, 14), nR > 14)
    _, s = _one(3, 12, 20, cap_L=False, cap_R=False)
    assert s.n_rho == 20 and not s.brdf_capped                           # a per-shape order is kept
    fo = O.orders_for(O.Request(3, False), [O.ShapeRequest(O.Request(4, False), O.Request(20, True), 2)])
    assert fo.shapes[0].n_rho == 3 + 4 - 1 + 2 and fo.shapes[0].brdf_capped
    fo = O.orders_for(O.Request(3, False), [O.ShapeRequest(None, O.Request(20, True))])
    assert fo.shapes[0] == O.ShapeOrders(1, 3, False, True)             # V = 1: n_rho <= n_L


def test_lighting_cap_is_the_largest_shape_bound_and_only_for_auto_lighting():
    shapes = [O.ShapeRequest(O.Request(2, False), O.Request(3, False)),        # 2 + 3 - 1 = 4
              O.ShapeRequest(None, O.Request(4, False), 2),                     # 1 + 4 - 1 + 2 = 6
              O.ShapeRequest(O.Request(3, False), O.Request(2, False))]         # 4
    fo = O.orders_for(O.Request(12, True), shapes)
    assert fo.n_L == 6 and fo.light_capped
    assert O.orders_for(O.Request(6, True), shapes).light_capped is False
    assert O.orders_for(O.Request(7, True), shapes).n_L == 6
    assert O.orders_for(O.Request(12, False), shapes).n_L == 12


def test_extra_orders_of_fields_and_the_static_lattice():
    class F:
        def __init__(self, order):
            self.order = order

    class D:
        def __init__(self, order):
            self.field = F(order)

    dyn = DY.DynamicState()
    dyn.shapes = {0: D(4), 2: D(6)}
    base = lambda i, dynamic: type("B", (), {"index": i, "dynamic": dynamic})()  # noqa: E731
    lat = Config(static_shadows="lattice", max_order=9)
    none = Config(static_shadows="none", max_order=9)
    assert DY.extra_orders(none, dyn, base(1, False)) == (4 - 1) + (6 - 1)   # both fields
    assert DY.extra_orders(none, dyn, base(0, True)) == 6 - 1                 # never its own
    assert DY.extra_orders(lat, dyn, base(0, True)) == (6 - 1) + (9 - 1)      # + its lattice
    assert DY.extra_orders(lat, dyn, base(1, False)) == (4 - 1) + (6 - 1)    # static: no lattice
    assert DY.extra_orders(lat, None, base(1, False)) == 0


def test_gaunt_truncation_is_the_order_of_v_times_rho_below_n_L():
    assert gaunt_truncation(8, 2, 2) == 3
    assert gaunt_truncation(3, 5, 4) == 3
    assert gaunt_truncation(6, 3, 4) == 6


def test_lattice_nodes_are_the_cell_centres_of_the_moved_cube():
    c, h = np.array([0.3, -1.0, 2.0]), 1.7
    nodes, step = DY.lattice_nodes(c, h)
    edges = np.linspace(-h, h, 4)
    centres = 0.5 * (edges[1:] + edges[:-1])                  # independent: 3 cells per axis
    want = np.array([[a, b, d] for a in centres for b in centres for d in centres]) + c
    np.testing.assert_allclose(nodes, want, atol=1e-12)
    assert step == pytest.approx(2 * h / 3)


# ---------------------------------------------------------------------------- rules in renders

def _scene(ball_bsdf=None, env_scale=1.0):
    T = mi.ScalarTransform4f
    rng = np.random.default_rng(3)
    env = (0.3 + rng.random((16, 32, 3))).astype(np.float32)
    env[:5] *= 4.0
    return mi.load_dict({
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 45,
                   "to_world": T().look_at(origin=[0, -4, 2], target=[0, 0, 0.5], up=[0, 0, 1]),
                   "sampler": {"type": "independent", "sample_count": 1},
                   "film": {"type": "hdrfilm", "width": 24, "height": 18, "rfilter": {"type": "box"}}},
        "env": {"type": "envmap", "bitmap": mi.Bitmap(env), "scale": env_scale,
                "to_world": T().rotate([1, 0, 0], 90)},
        "ball": {"type": "ply", "filename": SPHERE_PLY, "to_world": T().translate([0, 0, 0.8]).scale(0.5),
                 "bsdf": ball_bsdf or {"type": "diffuse"}},
        "floor": {"type": "ply", "filename": PLANE_PLY, "to_world": T().scale(3)}}, optimize=False)


def _render(scene, **props):
    integ = mi.load_dict({"type": "shprt", "max_depth": 2, "cache": False, "progress": False, "visibility_samples": 256,
                          **props})
    return np.array(mi.render(scene, integrator=integ, spp=1, seed=0)), integ


def _rel(a, b):
    return float(np.abs(a - b).max() / np.abs(b).max())


def test_visibility_cap_is_exact_and_tight_in_a_render():
    """With n_L = n_ρ = 3 the exact cap of a global n_V = 9 is 5: the image equals the
    uncapped per-shape n_V = 9 (bands >= 5 integrate to zero), while n_V = 4 differs."""
    scene = _scene()
    base = dict(light_order=3, brdf_order=3)
    capped, integ = _render(scene, visibility_order=9, **base)
    floor = next(e for e in integ.state.entries if e.name == "floor")
    assert floor.vis.order == 5 and floor.vis.capped
    full, integ9 = _render(scene, visibility_orders="floor:9, ball:9", **base)
    assert next(e for e in integ9.state.entries if e.name == "floor").vis.order == 9
    low, _ = _render(scene, visibility_orders="floor:4, ball:4", **base)
    assert _rel(capped, full) < 2e-5
    assert _rel(low, full) > 1e-3


def test_gaunt_path_truncation_matches_sphgrid_where_it_binds():
    """light_order 8 against n_V = n_ρ = 2: the Gaunt path's V ⊗ ρ has order 3 < 8;
    it must equal SphGrid's exact product (a truncation one band lower does not)."""
    scene = _scene()
    props = dict(light_order=8, visibility_order=2, brdf_order=2)
    g, integ = _render(scene, method="gaunt", **props)
    assert {integ.state.group_of(e).method for e in integ.state.entries} == {"gaunt"}
    s, _ = _render(scene, method="sphgrid", **props)
    assert _rel(g, s) < 2e-5
    lo, _ = _render(scene, method="sphgrid", light_order=2, visibility_order=2, brdf_order=2)
    assert _rel(lo, s) > 1e-3          # bands 2 of the lighting matter: q = 2 would be wrong


@pytest.mark.parametrize("moved", [False, True])
def test_static_lattice_interpolates_the_cast_visibility_at_its_nodes(moved):
    """The lattice of a dynamic shape's static shadows sits around its *moved* field
    (cell centres of the cube about the posed centre) and its interpolation at those
    nodes is the visibility cast there."""
    scene = _scene()
    static = VI.sub_scene([s for s in scene.shapes() if s.id() == "floor"])
    cfg = Config(static_shadows="lattice", visibility_order=4, visibility_samples=256)

    class Grid:
        center, radius = np.array([0.2, -0.1, 0.6]), 0.7

    d = type("D", (), {})()
    d.field = type("F", (), {"grid": Grid})()
    t = np.array([0.9, -0.4, 0.35]) if moved else np.zeros(3)
    c = np.cos(0.7)
    d.pose = RG.Pose(np.array([[c, -np.sin(0.7), 0], [np.sin(0.7), c, 0], [0, 0, 1]]) if moved else None, t)
    d.entry = type("B", (), {"shape": next(iter(scene.shapes())), "name": "ball"})()
    DY.static_lattice(cfg, static, 1e-4, d)
    assert d.static_term is not None and d.static_order == 4
    centre = d.pose.apply(Grid.center)
    np.testing.assert_allclose(d.static_term[2], centre, atol=1e-12)
    nodes, _ = DY.lattice_nodes(centre, Grid.radius)
    got = np.array(FL.lattice_lanes(d.static_term, mi.Point3f(*(nodes[:, j].astype(np.float32)
                                                                 for j in range(3)))))
    Nn = np.tile([0.0, 0.0, 1.0], (len(nodes), 1))
    want, _ = VI.project_points(static, nodes, Nn, 4, VI.SphereRule(4, 256), 1e-4, two_sided=True)
    assert np.abs(want[:, 1:]).max() > 1e-2          # the floor shadows the nodes unevenly
    np.testing.assert_allclose(got.T, want[:, :16], atol=1e-5)


# ---------------------------------------------------------------------------- reuse and changes

def test_plan_reuses_unchanged_records_by_reference_and_types_its_changes():
    scene = _scene(ball_bsdf={"type": "roughconductor", "alpha": 0.5})
    integ = mi.load_dict({"type": "shprt", "max_depth": 2, "cache": False, "progress": False, "light_order": 4,
                          "visibility_order": 4, "visibility_samples": 256})
    mi.render(scene, integrator=integ, spp=1)
    p0 = integ.state
    assert p0.changes.first and p0.changes.lighting == Lighting.REPROJECTED
    assert p0.changes.brdfs == {"ball", "floor"} and p0.changes.visibility == {"ball", "floor"}
    mi.render(scene, integrator=integ, spp=1)
    assert integ.state is p0 and integ.changes == Changes() and integ.changes.none

    params = mi.traverse(scene)
    params["env.to_world"] = mi.Transform4f().rotate([0, 0, 1], 30) @ params["env.to_world"]
    params.update()
    mi.render(scene, integrator=integ, spp=1)
    p1 = integ.state
    ch = p1.changes
    assert ch.lighting == Lighting.ROTATED and ch.lighting.relit and not ch.first
    assert not ch.brdfs and not ch.visibility and ch.visibility_reused
    for a, b in zip(p0.shapes, p1.shapes):
        assert a.vis_record is b.vis_record and a.brdf_record is b.brdf_record
    assert p1.lighting_raw is not p0.lighting_raw

    params["env.scale"] = 2.0
    params["env.to_world"] = mi.Transform4f().rotate([0, 0, 1], 10) @ params["env.to_world"]
    params.update()
    mi.render(scene, integrator=integ, spp=1)
    assert integ.state.changes.lighting == Lighting.ROTATED | Lighting.SCALED

    params["ball.bsdf.alpha.value"] = 0.3
    params.update()
    mi.render(scene, integrator=integ, spp=1)
    p3 = integ.state
    assert p3.changes.brdfs == {"ball"} and p3.changes.lighting == Lighting.NONE
    assert p3.shapes[0].vis_record is p1.shapes[0].vis_record
    ball = [i for i, e in enumerate(p3.shapes) if e.name == "ball"][0]
    floor = 1 - ball
    assert p3.shapes[ball].brdf_record is not p1.shapes[ball].brdf_record
    assert p3.shapes[floor].brdf_record is p1.shapes[floor].brdf_record
    assert "reused from the previous frame: lighting, visibility" in integ.summary()

    params["floor.vertex_positions"] = params["floor.vertex_positions"] * 1.0 + 0.01
    params.update()
    mi.render(scene, integrator=integ, spp=1)
    assert integ.state.changes.visibility == {"ball", "floor"} and not integ.state.changes.visibility_reused


def test_warnings_are_given_once_per_cause(caplog):
    """A relit frame with the same cause does not warn again; a new cause does."""
    scene = _scene()
    integ = mi.load_dict({"type": "shprt", "max_depth": 2, "cache": False, "progress": False, "light_order": 2,
                          "visibility_order": 2, "brdf_order": 2, "grid_t": 1, "visibility_samples": 64})
    with caplog.at_level(logging.WARNING, logger="mi_shprod"):
        mi.render(scene, integrator=integ, spp=1)
        first = [r.getMessage() for r in caplog.records if "grid_t" in r.getMessage()]
        assert len(first) == 1
        params = mi.traverse(scene)
        for k in range(3):
            params["env.to_world"] = mi.Transform4f().rotate([0, 0, 1], 20) @ params["env.to_world"]
            params.update()
            mi.render(scene, integrator=integ, spp=1)
        again = [r.getMessage() for r in caplog.records if "grid_t" in r.getMessage()]
        assert again == first
    assert "grid_t=1 is far below" in integ.summary()      # the summary still says it every frame


def test_shadow_fields_raise_the_caps_of_every_shape_they_can_shade(tmp_path):
    """Receivers of the ``tiny`` configuration may meet both dynamic shapes' fields
    (order 4 each): their visibility cap is n_L + n_ρ − 1 + 2·(4 − 1) = 9, so a
    global visibility_order 6 stays 6 (without the fields' orders it would be capped
    to 3); a dynamic shape meets the other's field and its own static-shadow lattice."""
    from mi_shprod.scenegen import dynamic as D
    d = D.dynamic_scene("tiny", res=(16, 12), spp=1)
    d["integrator"] = D.integrator_props("tiny", light_order=2, brdf_order=2, visibility_order=6,
                                         cache_dir=str(tmp_path), progress=False, shading="pixel",
                                         static_shadows="none")
    scene = mi.load_dict(d, optimize=False)
    integ = scene.integrator()
    mi.render(scene, spp=1)
    orders = {e.name: (e.vis.order, e.vis.capped) for e in integ.state.entries if e.vis.mode != "none"}
    fields = {dd.name: dd.field.order for dd in integ.state.dynamic.shapes.values()}
    assert fields == {"ball": 4, "ring": 4}
    for name, (n, capped) in orders.items():
        bound = 2 + 2 - 1 + (2 * 3 if name not in fields else 3)
        assert n == min(6, bound) and capped == (6 > bound), (name, n, bound)


def test_an_error_inside_mi_render_is_said_through_mitsubas_logger():
    """mi.render wraps the integrator's exception in drjit.custom(...); the real
    message must reach Mitsuba's appenders at Error level (before the raise)."""
    class Catch(mi.Appender):
        def __init__(self):
            super().__init__()
            self.lines = []

        def append(self, level, text):
            self.lines.append((level, text))

        def log_progress(self, *a):
            pass

    scene = mi.load_dict({"type": "scene", "env": {"type": "constant"},
                          "vase": {"type": "sphere", "bsdf": {"type": "dielectric"}},
                          "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 4, "height": 4}}})
    catch = Catch()
    logger = mi.logger()
    logger.add_appender(catch)
    try:
        with pytest.raises(Exception) as ex:
            mi.render(scene, integrator=mi.load_dict({"type": "shprt", "max_depth": 2, "cache": False}), spp=1)
    finally:
        logger.remove_appender(catch)
    assert "vase" in str(ex.value.__cause__)
    errors = [t for lv, t in catch.lines if lv == mi.LogLevel.Error]
    assert any("shprt: " in t and "vase" in t and "SmoothDielectric" in t for t in errors), catch.lines


def test_lighting_energy_warning_counts_lights_shaded_exactly():
    """A sun split off the map carries most of the light: the residual's missing SH
    energy is then no risk to the image, and the warning is not given."""
    from types import SimpleNamespace as NS
    from mi_shprod.prt.plan import summary as SU
    n = 12
    d = np.array([[0.3, -0.4, 0.866]])
    d /= np.linalg.norm(d)
    # the energy of a band-limited direction: Σ_{l<n} Σ_m y_lm(d)² = n²/(4π) (addition theorem)
    assert float((eval_sh(n, d) ** 2).sum()) == pytest.approx(n * n / (4 * math.pi), rel=1e-9)
    from mi_shprod.prt.lighting.direct import DirectLight
    sun = DirectLight(d[0], np.array([30.0, 28.0, 25.0]), "sun")
    assert sun.sh_energy(n) == pytest.approx(float((30.0 ** 2 + 28.0 ** 2 + 25.0 ** 2) * (eval_sh(n, d) ** 2).sum()))
    cfg = Config(tolerance=0.01)

    def plan(direct, captured):
        L = NS(order=n, captured=captured, reached=False, energy=2.0, direct=direct, kind="envmap")
        return NS(config=cfg, lighting=L, entries=[], groups={})
    assert [c for c, _ in SU.warnings(plan([], 0.024))] == [("lighting-energy", "envmap", n)]
    assert SU.warnings(plan([sun], 0.024)) == []
    assert SU.captured_with_direct(plan([sun], 0.024).lighting) > 0.99
    weak = DirectLight(d[0], np.array([0.01, 0.01, 0.01]), "weak")
    w = SU.warnings(plan([weak], 0.024))
    assert len(w) == 1 and "counted as captured" in w[0][1]
