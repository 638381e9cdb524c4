"""Shadow fields (``dynamic`` shapes): rigid poses, occlusion-field lookups against
direct ray casting, and frame sequences that move shapes the Mitsuba way and must
match a fresh static precomputation of the moved scene without re-casting rays."""
import os

import numpy as np
import pytest

import mi_shprod  # noqa: F401
import mitsuba as mi

from mi_shprod.prt.plan import dynamic as DY
from mi_shprod.prt.transfer import oof as OF
from mi_shprod.prt.transfer import rigid as RG
from mi_shprod.prt.transfer import visibility as VI
from mi_shprod.prt.plan.orders import PropertyError
from mi_shprod.scenegen import meshes as M

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SPHERE_PLY = os.path.join(ROOT, "scenes", "assets", "sphere.ply")
PLANE_PLY = os.path.join(ROOT, "scenes", "assets", "plane.ply")
pytestmark = [pytest.mark.usefixtures("mi_variant"),
              pytest.mark.skipif(not os.path.isfile(SPHERE_PLY), reason="scene assets not generated")]



def _rot(axis, deg):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    t = np.radians(deg)
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


# ---------------------------------------------------------------------------- rigid poses

def test_rigid_fit_recovers_rotation_and_translation_and_refuses_the_rest():
    rng = np.random.default_rng(1)
    P = rng.normal(size=(500, 3))
    R, t = _rot([1, 2, -0.5], 73.0), np.array([0.3, -2.0, 5.0])
    Q = (P @ R.T + t).astype(np.float32)          # as a float32 vertex buffer holds it
    pose = RG.fit_rigid(P, Q)
    np.testing.assert_allclose(pose.R, R, atol=1e-6)
    np.testing.assert_allclose(pose.t, t, atol=1e-5)
    with pytest.raises(RG.NonRigidError, match="'blob'.*did not move rigidly"):
        RG.fit_rigid(P, 1.05 * Q, name="blob")
    with pytest.raises(RG.NonRigidError, match="vertex count"):
        RG.fit_rigid(P, Q[:-1], name="blob")
    with pytest.raises(RG.NonRigidError, match="did not move rigidly"):      # a mirror image
        RG.fit_rigid(P, P * np.array([-1.0, 1.0, 1.0]), name="blob")
    M0 = np.eye(4)
    M0[:3, :3] = 0.5 * _rot([0, 0, 1], 10)
    M0[:3, 3] = [1, 2, 3]
    A = np.eye(4)
    A[:3, :3], A[:3, 3] = R, t
    rel = RG.relative_transform(M0, A @ M0)
    np.testing.assert_allclose(rel.R, R, atol=1e-9)
    np.testing.assert_allclose(rel.t, t, atol=1e-9)
    S = np.diag([2.0, 2.0, 2.0, 1.0])
    with pytest.raises(RG.NonRigidError, match="not a rotation"):
        RG.relative_transform(M0, S @ M0, name="ball")


# ---------------------------------------------------------------------------- the field itself

def _torus_scene():
    v, f, _ = M.torus(1.0, 0.35, 48, 24)
    mesh = mi.Mesh("torus", v.shape[0], f.shape[0], has_vertex_normals=False)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(np.ascontiguousarray(v.reshape(-1), dtype=np.float32))
    params["faces"] = mi.UInt32(np.ascontiguousarray(f.reshape(-1), dtype=np.uint32))
    params.update()
    return mesh, v


def test_field_lookup_matches_direct_casting_and_moves_with_its_pose():
    """OOF lookups at random points around a torus against the torus's own visibility
    cast at those points (same rule): the interpolation error is small, V ≡ 1 beyond
    the outer radius, and a posed lookup equals casting against the moved torus."""
    import drjit as dr
    mesh, v = _torus_scene()
    n = 6
    c, r = OF.bounding_sphere(v)
    grid = OF.FieldGrid(c, r, shells=24, directions=48)
    rule = VI.SphereRule(n, 1024)
    field = OF.OcclusionField("torus", n, grid, OF.compute_table(mesh, grid, n, rule, 1e-5))
    rng = np.random.default_rng(5)
    d = rng.normal(size=(300, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    dist = r * np.exp(rng.uniform(np.log(1.3), np.log(6.0), 300))
    P = c + d * dist[:, None]
    Nz = np.tile([0.0, 0.0, 1.0], (len(P), 1))
    direct, _ = VI.project_points(VI.sub_scene([mesh]), P, Nz, n, rule, 1e-5, two_sided=True)

    def look(points, pose):
        out = OF.lookup(field, pose, mi.Point3f(*(np.ascontiguousarray(points[:, j], np.float32) for j in range(3))))
        dr.eval(out)
        return np.stack([np.asarray(o) for o in out], -1)
    got = look(P, RG.Pose())
    err = np.linalg.norm(got - direct, axis=1) / (2 * np.sqrt(np.pi))
    assert np.median(err) < 0.02 and err.max() < 0.15, (np.median(err), err.max())
    # the DC term: occluded solid-angle fractions agree on average to 1 %
    assert abs(np.mean(got[:, 0] - direct[:, 0])) / (2 * np.sqrt(np.pi)) < 0.01
    far = c + d[:20] * (grid.outer * 1.01)
    np.testing.assert_allclose(look(far, RG.Pose())[:, 0], 2 * np.sqrt(np.pi), rtol=1e-5)
    # moved: rotate about the torus centre and translate; cast against the moved mesh
    R, t = _rot([1, 0.3, 0.2], 60.0), np.array([0.4, -0.7, 1.1])
    pose = RG.Pose(R, c + t - R @ c)
    moved = pose.apply(v)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(np.ascontiguousarray(moved.reshape(-1), dtype=np.float32))
    params.update()
    Pm = pose.apply(P)
    direct_m, _ = VI.project_points(VI.sub_scene([mesh]), Pm, Nz, n, rule, 1e-5, two_sided=True)
    got_m = look(Pm, pose)
    err_m = np.linalg.norm(got_m - direct_m, axis=1) / (2 * np.sqrt(np.pi))
    assert np.median(err_m) < 0.02 and err_m.max() < 0.15, (np.median(err_m), err_m.max())
    # and it is the unmoved lookup rotated (the rotation is exact up to float32)
    from mi_shprod.rotation import sh_rotate
    np.testing.assert_allclose(got_m, sh_rotate(got.astype(np.float64), R), atol=2e-4)


# ---------------------------------------------------------------------------- frame sequences

def _scene(analytic=False, res=(40, 30)):
    T = mi.ScalarTransform4f
    rng = np.random.default_rng(3)
    env = (0.2 + rng.random((16, 32, 3))).astype(np.float32)
    env[:6] *= 5.0
    ball = ({"type": "sphere", "center": [0.0, 0.0, 0.8], "radius": 0.5} if analytic else
            {"type": "ply", "filename": SPHERE_PLY, "to_world": T().translate([0, 0, 0.8]).scale(0.5)})
    ball["bsdf"] = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.8, 0.4, 0.2]}}
    return mi.load_dict({
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 45,
                   "to_world": T().look_at(origin=[0, -4, 2.5], target=[0, 0, 0.4], up=[0, 0, 1]),
                   "sampler": {"type": "independent", "sample_count": 1},
                   "film": {"type": "hdrfilm", "width": res[0], "height": res[1], "rfilter": {"type": "box"}}},
        "env": {"type": "envmap", "bitmap": mi.Bitmap(env), "to_world": T().rotate([1, 0, 0], 90)},
        "ball": ball,
        "knot": {"type": "ply", "filename": SPHERE_PLY, "to_world": T().translate([1.2, 0.6, 0.5]).scale(0.4),
                 "bsdf": {"type": "diffuse"}},
        "floor": {"type": "ply", "filename": PLANE_PLY, "to_world": T().scale(3)}}, optimize=False)


def _props(**kw):
    d = {"type": "shprt", "max_depth": 2, "light_order": 5, "visibility_order": 6, "cache": False, "progress": False,
         "visibility_samples": 512, "oof_shells": 12, "oof_directions": 24}
    d.update(kw)
    return d


def _render(scene, integ):
    return np.array(mi.render(scene, integrator=integ, spp=1, seed=0))


def _move(scene, key, R, t, rest):
    """Rigidly move mesh ``key`` from its rest positions/normals: R about its centre, then t."""
    params = mi.traverse(scene)
    P0, N0 = rest
    c = P0.mean(0)
    params[f"{key}.vertex_positions"] = mi.Float(np.ascontiguousarray(((P0 - c) @ R.T + c + t).reshape(-1),
                                                                   dtype=np.float32))
    params[f"{key}.vertex_normals"] = mi.Float(np.ascontiguousarray((N0 @ R.T).reshape(-1), dtype=np.float32))
    params.update()


def _rest(scene, key):
    params = mi.traverse(scene)
    return (np.array(params[f"{key}.vertex_positions"], dtype=np.float64).reshape(-1, 3),
            np.array(params[f"{key}.vertex_normals"], dtype=np.float64).reshape(-1, 3))


def _rel(a, b):
    return float(np.abs(a - b).mean() / max(np.abs(b).mean(), 1e-12))


@pytest.mark.parametrize("shading", ["pixel", "vertex"])
def test_moved_frames_cast_no_receiver_rays_and_match_a_fresh_static_precomputation(shading, monkeypatch):
    scene = _scene()
    integ = mi.load_dict(_props(dynamic="ball, knot", shading=shading))
    first = _render(scene, integ)
    static0 = _render(scene, mi.load_dict(_props(shading=shading)))
    assert _rel(first, static0) < 0.02
    rest_b, rest_k = _rest(scene, "ball"), _rest(scene, "knot")
    casts = []
    orig = VI.project_points
    monkeypatch.setattr(VI, "project_points", lambda s, P, *a, **k: casts.append(P.shape[0]) or orig(s, P, *a, **k))
    monkeypatch.setattr(VI, "shading_point_visibility", lambda *a, **k: pytest.fail("render-time rays cast"))
    for i, (Rb, tb, Rk, tk) in enumerate([
            (_rot([0, 0, 1], 35), np.array([0.5, 0.2, 0.0]), np.eye(3), np.zeros(3)),
            (_rot([1, 1, 0], 80), np.array([-0.6, 0.4, 0.3]), _rot([0, 1, 0], 45), np.array([-0.5, -0.4, 0.1]))]):
        casts.clear()
        _move(scene, "ball", Rb, tb, rest_b)
        _move(scene, "knot", Rk, tk, rest_k)
        img = _render(scene, integ)
        # only the static-shadow lattices (27 points per moved shape) were cast
        assert casts and all(c == 27 for c in casts), casts
        assert integ.timings["precomputed"] and set(integ.timings["moved"]) <= {"ball", "knot"}
        assert integ.state.changes.visibility_reused
        assert max(integ.timings["lanes_by_k"]) >= 4        # L, ρ, V and at least one field
        monkeypatch.undo()
        fresh = _render(scene, mi.load_dict(_props(shading=shading)))
        assert _rel(img, fresh) < 0.02, (i, _rel(img, fresh))
        assert _rel(img, first) > 0.02                      # the shadows did move
        monkeypatch.setattr(VI, "project_points", lambda s, P, *a, **k: casts.append(P.shape[0]) or orig(s, P, *a, **k))
        monkeypatch.setattr(VI, "shading_point_visibility", lambda *a, **k: pytest.fail("render-time rays cast"))
    # a warm frame after the moves is the same image and precomputes nothing
    again = _render(scene, integ)
    assert not integ.timings["precomputed"]
    np.testing.assert_allclose(again, img, rtol=1e-5, atol=1e-6)


def test_analytic_dynamic_sphere_follows_to_world():
    scene = _scene(analytic=True)
    integ = mi.load_dict(_props(dynamic="ball", nonrigid="error"))
    _render(scene, integ)
    params = mi.traverse(scene)
    params["ball.to_world"] = mi.Transform4f().translate([0.6, -0.3, 0.2]) @ params["ball.to_world"]
    params.update()
    img = _render(scene, integ)
    assert integ.timings["moved"] == ["ball"]
    fresh = _render(scene, mi.load_dict(_props()))
    assert _rel(img, fresh) < 0.02
    params["ball.to_world"] = params["ball.to_world"] @ mi.Transform4f().scale(1.5)   # not rigid
    params.update()
    with pytest.raises(Exception) as ex:
        _render(scene, integ)
    cause = ex.value if isinstance(ex.value, RG.NonRigidError) else ex.value.__cause__
    assert isinstance(cause, RG.NonRigidError) and "not a rotation" in str(cause)


def test_nonrigid_change_is_an_error_or_a_recomputation_with_a_warning(caplog):
    scene = _scene()
    strict = mi.load_dict(_props(dynamic="ball", nonrigid="error"))
    lenient = mi.load_dict(_props(dynamic="ball"))
    _render(scene, strict)
    _render(scene, lenient)
    P0, N0 = _rest(scene, "ball")
    params = mi.traverse(scene)
    params["ball.vertex_positions"] = mi.Float(np.ascontiguousarray((P0 * np.array([1.0, 1.0, 1.4])).reshape(-1),
                                                                   dtype=np.float32))
    params.update()
    with pytest.raises(Exception) as ex:
        _render(scene, strict)
    cause = ex.value if isinstance(ex.value, RG.NonRigidError) else ex.value.__cause__
    assert isinstance(cause, RG.NonRigidError) and "'ball'" in str(cause)
    with caplog.at_level("WARNING", logger="mi_shprod"):
        img = _render(scene, lenient)
    assert any("did not move rigidly" in r.getMessage() for r in caplog.records)
    fresh = _render(scene, mi.load_dict(_props()))
    assert _rel(img, fresh) < 0.02


def test_a_moved_static_shape_is_recomputed_and_methods_agree():
    scene = _scene()
    integ = mi.load_dict(_props(dynamic="ball", shading="vertex"))
    _render(scene, integ)
    _move(scene, "knot", _rot([0, 0, 1], 20), np.array([-0.3, 0.2, 0.0]), _rest(scene, "knot"))
    img = _render(scene, integ)
    assert not integ.state.changes.visibility_reused
    fresh = _render(scene, mi.load_dict(_props(shading="vertex")))
    assert _rel(img, fresh) < 0.02
    _move(scene, "ball", _rot([1, 0, 0], 50), np.array([0.4, 0.0, 0.1]), _rest(scene, "ball"))
    imgs = {m: _render(scene, mi.load_dict(_props(dynamic="ball", shading="vertex", method=m)))
            for m in ("sphgrid", "gaunt", "recursive")}
    # exact SphGrid vs the traditional pairwise products truncated to the largest order
    assert _rel(imgs["gaunt"], imgs["recursive"]) < 1e-4
    assert _rel(imgs["recursive"], imgs["sphgrid"]) < 0.05


def _message(fn):
    """The message of what ``fn`` raises, with its cause (``mi.render`` wraps errors)."""
    with pytest.raises(Exception) as ex:
        fn()
    return str(ex.value) + " | " + str(ex.value.__cause__)


def test_bad_dynamic_properties_name_the_problem():
    scene = _scene()
    assert "'dynamic' names shape id 'nope'" in _message(lambda: _render(scene, mi.load_dict(_props(dynamic="nope"))))
    assert "'oof_orders' names shape 'knot', which is not dynamic" in _message(
        lambda: _render(scene, mi.load_dict(_props(dynamic="ball", oof_orders="knot:3"))))
    assert "static_shadows" in _message(lambda: mi.load_dict(_props(dynamic="ball", static_shadows="sometimes")))
    from mi_shprod.prt.plan.properties import Config
    with pytest.raises(PropertyError, match="'all' is not accepted"):
        Config(dynamic="all")


def test_fields_are_cached_per_settings_and_reused_by_a_fresh_integrator(tmp_path):
    scene = _scene()
    cache = {"cache": True, "cache_dir": str(tmp_path)}
    a = mi.load_dict(_props(dynamic="ball", oof_orders="ball:3", **cache))
    img_a = _render(scene, a)
    assert not {d.name: d.field for d in a.state.dynamic.shapes.values()}["ball"].cached
    b = mi.load_dict(_props(dynamic="ball", oof_orders="ball:3", **cache))
    img_b = _render(scene, b)
    fields = {d.name: d.field for d in b.state.dynamic.shapes.values()}
    assert fields["ball"].cached and fields["ball"].order == 3
    np.testing.assert_allclose(img_b, img_a, rtol=1e-5, atol=1e-6)
    # other settings on the same cache directory: their own entries, their own images
    c = mi.load_dict(_props(dynamic="ball", oof_orders="ball:6", **cache))
    img_c = _render(scene, c)
    fc = {d.name: d.field for d in c.state.dynamic.shapes.values()}["ball"]
    assert not fc.cached and fc.order == 6
    nocache = _render(scene, mi.load_dict(_props(dynamic="ball", oof_orders="ball:6")))
    np.testing.assert_allclose(img_c, nocache, rtol=1e-5, atol=1e-6)
    assert _rel(img_c, img_a) > 1e-3
    # the summary reports each field (order, grid, memory)
    assert "OOF order 6" in c.summary() and "shells" in c.summary()


def test_objects_meeting_in_new_combinations_compile_no_kernel():
    """Kernels depend on the orders, never on which objects are near which: after
    warm-up frames that show each group lanes far from every field, near one, and
    both, moving the objects into combinations never seen before (both fields over
    the same floor lanes, the ball wholly inside the knot's field, one object alone
    far away) launches no kernel this process had not launched before."""
    import drjit as dr
    scene = _scene(res=(24, 18))
    integ = mi.load_dict(_props(dynamic="ball, knot", oof_extent=2.0, static_shadows="none"))
    rest_b, rest_k = _rest(scene, "ball"), _rest(scene, "knot")
    I = np.eye(3)

    def frame(tb, tk):
        _move(scene, "ball", I, np.asarray(tb, float), rest_b)
        _move(scene, "knot", I, np.asarray(tk, float), rest_k)
        dr.kernel_history_clear()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
            _render(scene, integ)
            hist = dr.kernel_history()
        # new to this process: compiled, or loaded from Dr.Jit's disk cache (which
        # reports cache_hit too), so a warm disk cache cannot hide a new kernel
        return [(k.get("size"), k.get("operation_count")) for k in hist
                if str(k.get("type")).endswith("JIT") and (not k.get("cache_hit") or k.get("cache_disk"))]

    # warm-up: at rest (floor lanes near one field each), the ball resting on the
    # knot above the floor (the two partly near each other), both far away
    for tb, tk in (((0, 0, 0), (0, 0, 0)), ((1.2, 0.6, 0.5), (0, 0, 0)), ((20, 0, 0), (-20, 0, 0))):
        frame(tb, tk)
    for tb, tk in (((1.0, 0.5, -0.2), (0, 0, 0)), ((20, 0, 0), (0, 0, 0)), ((0, 0, 0), (-20, 0, 0)),
                   ((0.6, 0.3, -0.2), (-0.5, -0.2, 0.0))):
        compiled = frame(tb, tk)
        assert compiled == [], (tb, tk, compiled)
        if tb[0] != 20 and tk[0] != -20:
            # the floor (V = 1 against the static shapes) near a field: L, rho and both fields
            assert max(integ.timings["lanes_by_k"]) == 2 + 2
