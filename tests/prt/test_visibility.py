"""Visibility precomputation and interpolation (mi_shprod.visibility)."""
import math
import os

import numpy as np
import pytest

import mi_shprod  # noqa: F401
import drjit as dr
import mitsuba as mi

from mi_shprod.prt.transfer import visibility as VZ

ASSETS = os.path.join(os.path.dirname(__file__), "..", "..", "scenes", "assets")
SPHERE_PLY = os.path.join(ASSETS, "sphere.ply")
PLANE_PLY = os.path.join(ASSETS, "plane.ply")
SQRT4PI = 2 * math.sqrt(math.pi)

needs_assets = pytest.mark.skipif(not (os.path.isfile(SPHERE_PLY) and os.path.isfile(PLANE_PLY)),
                                  reason="scene assets not generated")


pytestmark = pytest.mark.usefixtures("mi_variant")


def _scene(**shapes):
    return mi.load_dict({"type": "scene", "env": {"type": "constant"}, **shapes})


@needs_assets
def test_unoccluded_convex_mesh_is_exactly_one():
    sc = _scene(ball={"type": "ply", "filename": SPHERE_PLY})
    mesh = sc.shapes()[0]
    P, N, F = VZ.mesh_vertex_data(mesh)
    eps = VZ.default_eps(sc)
    assert not VZ.probe_occluded(sc, P, N, eps)
    rule = VZ.SphereRule(6, 512)
    coeffs, hit_points = VZ.project_points(sc, P, N, 6, rule, eps)
    assert hit_points == 0
    expected = np.zeros(36, np.float32)
    expected[0] = SQRT4PI
    assert np.array_equal(coeffs, np.broadcast_to(expected, coeffs.shape))


def test_unoccluded_analytic_sphere_probe():
    sc = _scene(ball={"type": "sphere"})
    P, N = VZ.sample_shape_points(sc.shapes()[0], 256)
    assert np.allclose(np.linalg.norm(P, axis=1), 1, atol=1e-5)
    assert not VZ.probe_occluded(sc, P, N, VZ.default_eps(sc))


def test_occluded_fraction_matches_sphere_solid_angle():
    # points on the ground under an analytic sphere (radius r, centre height h)
    r, h = 0.5, 1.5
    sc = _scene(ball={"type": "sphere", "radius": r, "center": [0, 0, h]},
                ground={"type": "rectangle", "to_world": mi.ScalarTransform4f().scale(5)})
    xs = np.array([0.0, 0.4, 0.8])
    P = np.stack([xs, 0 * xs, 0 * xs + 1e-4], -1)
    N = np.tile([0.0, 0.0, 1.0], (3, 1))
    coeffs, _ = VZ.project_points(sc, P, N, 3, VZ.SphereRule(3, 20000), 1e-4)
    for k, x in enumerate(xs):
        dist = math.hypot(x, h)
        omega = 2 * math.pi * (1 - math.sqrt(1 - (r / dist) ** 2))
        # x = 0: the cap's rim is a θ ring of the rule, the worst case (half a ring)
        tol = 1e-2 if x == 0 else 3e-3
        assert coeffs[k, 0] == pytest.approx(SQRT4PI * (1 - omega / (4 * math.pi)), abs=tol)


@needs_assets
def test_interpolation_reproduces_vertex_values():
    sc = mi.load_dict({"type": "scene", "env": {"type": "constant"},
                       "ball": {"type": "ply", "filename": SPHERE_PLY,
                                "to_world": mi.ScalarTransform4f().translate([0, 0, 1.2]).scale(0.5)},
                       "plane": {"type": "ply", "filename": PLANE_PLY,
                                 "to_world": mi.ScalarTransform4f().scale(2)}})
    plane = [s for s in sc.shapes() if s.id() == "plane"][0]
    P, N, F = VZ.mesh_vertex_data(plane)
    coeffs, hits = VZ.project_points(sc, P, N, 4, VZ.SphereRule(4, 512), VZ.default_eps(sc))
    assert hits > 0 and coeffs[:, 0].min() < SQRT4PI - 0.05
    bufs = VZ.to_buffers(coeffs)
    faces = mi.UInt32(F.reshape(-1).astype(np.uint32))
    nf = F.shape[0]
    prim = mi.UInt32(np.repeat(np.arange(nf, dtype=np.uint32), 3))
    bary = np.tile(np.array([[0, 0], [1, 0], [0, 1]], np.float32), (nf, 1))
    uv = mi.Point2f(bary[:, 0], bary[:, 1])
    out = VZ.interpolate(bufs, faces, prim, uv)
    got = np.stack([np.asarray(v) for v in out], -1)
    np.testing.assert_array_equal(got, coeffs[F.reshape(-1)])
    # an interior point is the barycentric mix
    uvc = mi.Point2f(0.25, 0.5)
    mid = np.stack([np.asarray(v) for v in VZ.interpolate(bufs, faces, mi.UInt32(7), uvc)], -1)[0]
    f = F[7]
    np.testing.assert_allclose(mid, 0.25 * coeffs[f[0]] + 0.25 * coeffs[f[1]] + 0.5 * coeffs[f[2]],
                               rtol=1e-5, atol=1e-6)


def test_shading_point_visibility_matches_precomputation():
    sc = _scene(ball={"type": "sphere", "radius": 0.5, "center": [0, 0, 1.0]},
                ground={"type": "rectangle", "to_world": mi.ScalarTransform4f().scale(5)})
    xs = np.linspace(-1, 1, 9).astype(np.float32)
    ray = mi.Ray3f(mi.Point3f(xs, 0.3, 3.0), mi.Vector3f(0, 0, -1))
    # hits on the ground only (x = ±1 and y = 0.3 miss the ball from above? use masks)
    si = sc.ray_intersect(ray)
    ground = si.shape == mi.ShapePtr([s for s in sc.shapes() if s.id() == "ground"][0])
    rule = VZ.SphereRule(4, 2048)
    V = VZ.shading_point_visibility(sc, si, 4, rule, ground)
    got = np.stack([np.asarray(v) for v in V], -1)
    P = np.stack([np.asarray(si.p[j]) for j in range(3)], -1).astype(np.float64)
    N = np.stack([np.asarray(si.n[j]) for j in range(3)], -1).astype(np.float64)
    ref, _ = VZ.project_points(sc, P, N, 4, rule, 1e-4)
    g = np.asarray(ground)
    assert g.sum() >= 3
    np.testing.assert_allclose(got[g], ref[g], atol=0.03)


def test_pixel_shapes_and_rules():
    sc = _scene(ball={"type": "sphere"}, box={"type": "cube"}, rect={"type": "rectangle"})
    assert not any(VZ.uses_vertices(s) for s in sc.shapes())
    r = VZ.SphereRule(9, 100)
    assert r.n_theta == 9 and r.n_phi == 18
    # the rule integrates the order-9 basis products exactly
    Y = mi_shprod.eval_sh(9, r.dirs)
    G = (Y * r.weights[:, None]).T @ Y
    np.testing.assert_allclose(G, np.eye(81), atol=1e-12)


def test_small_projections_and_the_kept_basis_match_a_direct_sum(monkeypatch):
    # a 27-point lattice's projection (one BLAS thread) and the kept basis: the same
    # coefficients as V = 1 - sum_k w_k y(w_k) O_k from the casts and SH evaluated anew
    from mi_shprod.sh import eval_sh
    sc = _scene(ball={"type": "sphere", "center": [0, 0, 0], "radius": 0.5})
    g = np.linspace(-1.2, 1.2, 3)
    P = np.stack(np.meshgrid(g, g, g + 2.0, indexing="ij"), -1).reshape(-1, 3)
    N = np.tile([0.0, 0.0, 1.0], (27, 1))
    rule = VZ.SphereRule(5, 800)
    c1, hits = VZ.project_points(sc, P, N, 5, rule, 1e-4, two_sided=True)
    assert hits > 0
    B = rule.weighted_basis(5)
    assert B is VZ.SphereRule(5, 800).weighted_basis(5) and not B.flags.writeable      # kept, read-only
    O = VZ.cast(sc, P, N, rule.dirs, 1e-4, two_sided=True)
    Yw = eval_sh(5, rule.dirs) * rule.weights[:, None]
    ref = -(O.astype(np.float64) @ Yw)
    ref[:, 0] += SQRT4PI
    np.testing.assert_allclose(c1, ref, atol=2e-5)
    # the large-product path gives the same coefficients
    monkeypatch.setattr(VZ, "SMALL_PRODUCT", 0)
    c2, _ = VZ.project_points(sc, P, N, 5, rule, 1e-4, two_sided=True)
    np.testing.assert_allclose(c2, c1, atol=1e-6)
