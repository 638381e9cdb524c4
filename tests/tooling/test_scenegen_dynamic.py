"""Shadow-field benchmark scenes (:mod:`mi_shprod.scenegen.dynamic`): vertex budgets
against the paper's Table 2(b)(c), loading, integrator properties, and the rigid
animation (poses, writing them into the scene without drift, clearances)."""
import os

import numpy as np
import pytest

import mi_shprod  # noqa: F401  (libLLVM selection before drjit/mitsuba)
from mi_shprod.scenegen import dynamic as D

LOADED = ("tiny", "balls3_n9_37k")      # the configurations loaded with Mitsuba here


@pytest.fixture(scope="module")
def mi():
    mitsuba = pytest.importorskip("mitsuba")
    try:
        mitsuba.set_variant("llvm_ad_rgb")
    except Exception as exc:  # pragma: no cover
        pytest.skip(f"llvm_ad_rgb unavailable: {exc}")
    return mitsuba


@pytest.fixture(scope="module")
def asset_dir(tmp_path_factory):
    return str(tmp_path_factory.mktemp("dynamic_assets"))


@pytest.fixture(scope="module")
def scenes(mi, asset_dir):
    return {c: mi.load_dict(D.dynamic_scene(c, res=(16, 12), asset_dir=asset_dir), optimize=False)
            for c in LOADED}


def _moved(p, c, R, t):
    return (p - c) @ R.T + c + t


# ----------------------------------------------------------------------------- tables

@pytest.mark.parametrize("config", list(D.CONFIGS))
def test_vertex_budget_matches_the_paper(config):
    cfg = D.get_config(config)
    total = sum(D.vertex_counts(config).values())
    assert total == cfg.vertices
    assert f" {total:,} " in D.__doc__          # the module docstring's table is up to date
    if cfg.paper_vertices is None:
        assert 2000 <= total <= 4000
    else:
        assert abs(total / cfg.paper_vertices - 1.0) < 0.03, (total, cfg.paper_vertices)
        assert D.paper_row(config)["paper_vertices"] == cfg.paper_vertices


def test_table_k_orders_and_paper_rows():
    k = {c: D.get_config(c).k for c in D.CONFIGS}
    assert k == {"k4_n10_36k": 4, "k6_n12_100k": 6, "k6_n15_78k": 6, "balls3_n9_37k": 6, "tiny": 5}
    assert {c: D.get_config(c).order for c in D.CONFIGS} == {
        "k4_n10_36k": 10, "k6_n12_100k": 12, "k6_n15_78k": 15, "balls3_n9_37k": 9, "tiny": 4}
    assert D.config_names() == ["k4_n10_36k", "k6_n12_100k", "k6_n15_78k", "balls3_n9_37k"]
    assert "tiny" in D.config_names(include_tiny=True)
    r = D.paper_row("k6_n12_100k")
    assert (r["paper_fps_accurate_shfft"], r["paper_fps_accurate_ours"], r["paper_fps_approx_trad"],
            r["paper_fps_approx_shfft"], r["paper_fps_approx_ours"]) == (3.17, 12.02, 1.66, 8.03, 44.75)
    assert r["paper_k"] == 6 and r["paper_order"] == 12
    assert D.paper_row("k4_n10_36k")["paper_fps_approx_ours"] == 119.15
    assert D.paper_row("k6_n15_78k")["paper_fps_approx_trad"] == 0.59
    assert D.paper_row("balls3_n9_37k")["paper_fps_accurate_ours"] == 145.56
    assert D.paper_row("tiny") == {}
    with pytest.raises(ValueError, match="k6_n12_100k"):
        D.get_config("k6_n12")


@pytest.mark.parametrize("config", list(D.CONFIGS))
def test_integrator_props_name_existing_ids(config):
    cfg = D.get_config(config)
    p = D.integrator_props(config, method="gaunt", foo=1)
    ids = [s.strip() for s in p["dynamic"].split(",")]
    assert ids == D.dynamic_ids(config) and len(ids) == cfg.k - 3 >= 1
    orders = dict(s.strip().split(":") for s in p["oof_orders"].split(","))
    assert list(orders) == ids and set(ids) <= set(cfg.shape_map)
    assert D.GROUND_ID not in ids
    assert p["type"] == "shprt" and p["shading"] == "vertex" and p["method"] == "gaunt"
    assert p["grid_t"] == "exact" and p["foo"] == 1
    assert p["light_order"] == p["visibility_order"] == p["brdf_order"] == cfg.order
    if config != "balls3_n9_37k":
        assert set(orders.values()) == {str(cfg.order)}


def test_balls_props():
    assert D.integrator_props("balls3_n9_37k") == {
        "type": "shprt", "max_depth": 2, "shading": "vertex", "dynamic": "ball3, ball5, ball9",
        "oof_orders": "ball3:3, ball5:5, ball9:9", "light_order": 9, "visibility_order": 9,
        "brdf_order": 9, "method": "sphgrid", "grid_t": "exact"}


# ----------------------------------------------------------------------------- loaded scenes

@pytest.mark.parametrize("config", LOADED)
def test_scene_loads_with_its_ids(mi, scenes, asset_dir, config):
    scene = scenes[config]
    counts = {s.id(): int(s.vertex_count()) for s in scene.shapes()}
    assert counts == D.vertex_counts(config)
    assert set(D.dynamic_ids(config)) <= set(counts)
    assert [e.id() for e in scene.emitters()] == [D.ENV_ID]
    files = D.asset_paths(config, asset_dir)
    sh = np.load(files[D.ENV_ID][:-4] + "_sh.npy")
    assert sh.shape == (3, D.get_config(config).order ** 2)
    assert all(os.path.isfile(f) for f in files.values())
    params = mi.traverse(scene)
    for sid in counts:
        assert f"{sid}.vertex_positions" in params
        p, _, n = D.rest_geometry(config, sid)      # numpy world geometry == what Mitsuba loaded
        np.testing.assert_allclose(np.array(params[f"{sid}.vertex_positions"]).reshape(-1, 3), p,
                                   atol=2e-6, rtol=0)
        np.testing.assert_allclose(np.array(params[f"{sid}.vertex_normals"]).reshape(-1, 3), n, atol=2e-5)


@pytest.mark.parametrize("config", LOADED)
def test_animator_applies_rigid_poses_without_drift(mi, scenes, config):
    scene = scenes[config]
    anim = D.Animator(scene, config)
    ids = D.dynamic_ids(config)
    rest = {sid: anim.positions(sid).copy() for sid in ids}
    ground = anim.positions(D.GROUND_ID).copy()
    poses = anim.apply(3)
    moved_any = False
    for sid in ids:
        R, t = poses[sid]
        c = anim.centres[sid]
        p = anim.positions(sid)
        np.testing.assert_allclose(p, _moved(rest[sid], c, R, t), atol=2e-6, rtol=0)
        moved_any |= bool(np.abs(p - rest[sid]).max() > 1e-3)
        n = np.array(anim.params[f"{sid}.vertex_normals"]).reshape(-1, 3)
        np.testing.assert_allclose(n, anim.rest[sid][1] @ R.T, atol=2e-6)
    assert moved_any
    np.testing.assert_array_equal(anim.positions(D.GROUND_ID), ground)     # static shapes untouched
    anim.apply(7)
    anim.apply(3)       # from the rest positions, not the current ones
    for sid in ids:
        R, t = poses[sid]
        np.testing.assert_allclose(anim.positions(sid), _moved(rest[sid], anim.centres[sid], R, t),
                                   atol=2e-6, rtol=0)
    anim.apply(0)
    for sid in ids:
        np.testing.assert_array_equal(anim.positions(sid), rest[sid])
    # the config path recomputes the rest positions from the generators
    D.apply_pose(anim.params, config, D.pose(config, 5))
    for sid in ids:
        R, t = D.pose(config, 5)[sid]
        np.testing.assert_allclose(anim.positions(sid), _moved(rest[sid], anim.centres[sid], R, t), atol=5e-6)
    anim.apply(0)
    # the scene's bounding box follows the moved vertices (params.update() ran)
    bb = scene.bbox()
    assert bb.valid()


@pytest.mark.parametrize("config", LOADED)
def test_moved_vertices_stay_above_the_ground(scenes, mi, config):
    params = mi.traverse(scenes[config])
    gz = np.array(params[f"{D.GROUND_ID}.vertex_positions"]).reshape(-1, 3)[:, 2].max()
    cfg = D.get_config(config)
    for f in range(D.DEFAULT_FRAMES):
        for sid, (R, t) in D.pose(config, f).items():
            p = D.rest_geometry(config, sid)[0]
            assert _moved(p, np.asarray(cfg.shape_map[sid].at), R, t)[:, 2].min() > gz + 0.02, (sid, f)


# ----------------------------------------------------------------------------- animation (numpy)

@pytest.mark.parametrize("config", list(D.CONFIGS))
def test_poses_are_rigid_periodic_and_start_at_rest(config):
    n = D.DEFAULT_FRAMES
    p0 = D.pose(config, 0, n)
    assert list(p0) == D.dynamic_ids(config)
    for R, t in p0.values():
        assert np.array_equal(R, np.eye(3)) and not np.any(t)
    for f in range(1, n):
        for sid, (R, t) in D.pose(config, f, n).items():
            assert R.shape == (3, 3) and t.shape == (3,) and R.dtype == np.float64
            np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
            assert abs(np.linalg.det(R) - 1.0) < 1e-12
            assert np.linalg.norm(t) > 0 or np.abs(R - np.eye(3)).max() > 0
    a, b = D.pose(config, 5, n), D.pose(config, 5 + n, n)
    for sid in a:
        np.testing.assert_allclose(a[sid][0], b[sid][0], atol=1e-12)
        np.testing.assert_allclose(a[sid][1], b[sid][1], atol=1e-12)
    again = D.pose(config, 5, n)
    assert all(np.array_equal(again[s][0], a[s][0]) and np.array_equal(again[s][1], a[s][1]) for s in a)


@pytest.mark.parametrize("config", list(D.CONFIGS))
def test_objects_keep_clear_of_each_other_and_the_ground(config):
    """Bounding spheres: dynamic ones disjoint from each other and from the static
    shapes', and above the ground plane z = 0, in every frame of the default loop."""
    cfg = D.get_config(config)
    b = D.bounds(config)
    dyn = cfg.dynamic_ids
    assert np.abs(D.rest_geometry(config, D.GROUND_ID)[0][:, 2]).max() == 0.0
    for f in range(D.DEFAULT_FRAMES):
        poses = D.pose(config, f)
        centre = {sid: b[sid][0] + (poses[sid][1] if sid in poses else 0.0) for sid in b}
        for i, sid in enumerate(dyn):
            assert centre[sid][2] - b[sid][1] > 0.02, (sid, f)
            for other in list(dyn[i + 1:]) + [s for s in b if s not in dyn]:
                gap = np.linalg.norm(centre[sid] - centre[other]) - b[sid][1] - b[other][1]
                assert gap > 0.05, (sid, other, f, gap)


@pytest.mark.parametrize("config", list(D.CONFIGS))
def test_ground_is_within_the_shadow_range(config):
    """Most ground vertices lie within 8 bounding radii (an OOF's range) of a dynamic object."""
    b = D.bounds(config)
    g = D.rest_geometry(config, D.GROUND_ID)[0]
    dist = np.min([np.linalg.norm(g - b[s][0], axis=1) / b[s][1] for s in D.dynamic_ids(config)], axis=0)
    assert (dist < 8.0).mean() > 0.95
    assert (dist < 4.0).mean() > 0.4
