"""The ``aovs`` property of shprt: visibility / transfer / orders channels in the film,
checked against independent references (analytic sphere occlusion, cosine-weighted
ray casting with ``scene.ray_test``, the summary's orders)."""
import math
import os

import numpy as np
import pytest

import mi_shprod  # noqa: F401  (registers 'shprt')
import drjit as dr
import mitsuba as mi

from mi_shprod.prt.transfer import brdf as _brdf
from mi_shprod.prt import integrator as IG
from mi_shprod.prt.transfer import visibility as _vis
from mi_shprod.prt.plan.orders import PropertyError

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SPHERE_PLY = os.path.join(ROOT, "scenes", "assets", "sphere.ply")
PLANE_PLY = os.path.join(ROOT, "scenes", "assets", "plane.ply")
pytestmark = [pytest.mark.usefixtures("mi_variant"),
              pytest.mark.skipif(not os.path.isfile(SPHERE_PLY), reason="scene assets not generated")]

R, H = 0.4, 0.6          # the ball: radius, height of its centre over the floor (z = 0)
AOVS = "visibility, transfer, orders"
CHANNELS = ["visibility", "transfer", "orders.nL", "orders.nV", "orders.nrho"]
N_V_FLOOR, N_V_BALL = 10, 3   # per-shape overrides: kept as given (not capped)


def _scene():
    T = mi.ScalarTransform4f
    rng = np.random.default_rng(3)
    env = (0.3 + rng.random((16, 32, 3))).astype(np.float32)
    env[:5] *= 4.0
    return mi.load_dict({
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 60,
                   "to_world": T().look_at(origin=[0, -5, 2.5], target=[0, 2, 0], up=[0, 0, 1]),
                   "sampler": {"type": "independent", "sample_count": 1},
                   "film": {"type": "hdrfilm", "width": 48, "height": 36, "rfilter": {"type": "box"}}},
        "env": {"type": "envmap", "bitmap": mi.Bitmap(env), "to_world": T().rotate([1, 0, 0], 90)},
        "ball": {"type": "ply", "filename": SPHERE_PLY, "to_world": T().translate([0, 0, H]).scale(R),
                 "bsdf": {"type": "diffuse"}},
        # 51 x 51 vertices over [-12, 12]^2: wide enough that the far floor is unoccluded
        "floor": {"type": "ply", "filename": PLANE_PLY, "to_world": T().scale(12),
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.5, 0.4]}}}},
        optimize=False)


def _shprt(aovs="", **kw):
    d = {"type": "shprt", "max_depth": 2, "light_order": 4, "visibility_orders": f"floor:{N_V_FLOOR}, ball:{N_V_BALL}",
         "cache": False, "progress": False, "visibility_samples": 16384, "aovs": aovs}
    d.update(kw)
    return mi.load_dict(d)


def _render(scene, integ):
    return np.array(mi.render(scene, integrator=integ, spp=1, seed=0))


@pytest.fixture(scope="module")
def setup():
    import mitsuba as mi_
    prev = mi_.variant()
    mi_.set_variant("llvm_ad_rgb")
    scene = _scene()
    plain = _shprt()
    integ = _shprt(AOVS)
    # the hit positions of the same camera samples (same sampler, seed, spp)
    pos = np.array(mi.render(scene, integrator=mi.load_dict({"type": "aov", "aovs": "p:position"}),
                             spp=1, seed=0))[..., -3:]
    out = {"scene": scene, "plain": plain, "integ": integ, "pos": pos,
           "rgb": _render(scene, plain), "img": _render(scene, integ)}   # the film's last render
    yield out
    if prev is not None:
        mi_.set_variant(prev)


def _channels(img):
    return {c: img[..., 3 + i] for i, c in enumerate(CHANNELS)}


def test_channels_in_the_film_and_rgb_unchanged(setup):
    integ, img, rgb = setup["integ"], setup["img"], setup["rgb"]
    assert integ.aov_names() == CHANNELS and setup["plain"].aov_names() == []
    assert rgb.shape == (36, 48, 3) and img.shape == (36, 48, 3 + len(CHANNELS))
    bmp = setup["scene"].sensors()[0].film().bitmap()
    assert [bmp.struct_()[i].name for i in range(bmp.channel_count())] == ["R", "G", "B"] + CHANNELS
    # (5) no AOVs requested -> the same image; the AOVs do not change the RGB channels
    np.testing.assert_array_equal(img[..., :3], rgb)
    np.testing.assert_array_equal(_render(setup["scene"], setup["plain"]), rgb)


def test_transfer_far_floor_is_one_and_under_the_ball_below(setup):
    ch, P = _channels(setup["img"]), setup["pos"]
    hit = np.linalg.norm(P, axis=-1) > 0
    floor = hit & (np.abs(P[..., 2]) < 1e-4)
    D = np.linalg.norm(P - np.array([0.0, 0.0, H]), axis=-1)
    # the exact occluded cosine-weighted fraction of a floor point by a sphere fully
    # above its horizon is (R/D)^2 cos(theta_c) = R^2 H / D^3: <= 2.8e-4 for D > 7;
    # the order-10 truncated lobe adds at most Ω·max|P_10 ρ| over the ball's
    # elevations (<= 8.2°) ~ 0.01·0.05 = 5e-4: within 1e-3 of 1
    far = floor & (D > 7)
    assert far.sum() > 50
    assert np.abs(ch["transfer"][far] - 1.0).max() < 1e-3
    assert np.abs(ch["visibility"][far] - 1.0).max() < 1e-3
    near = floor & (np.hypot(P[..., 0], P[..., 1]) < 0.3)   # right under the ball: 1 - (R/H)^2 ~ 0.56
    assert near.sum() >= 2
    assert ch["transfer"][near].max() < 0.75
    np.testing.assert_allclose(ch["transfer"][near], 1 - R * R * H / D[near] ** 3, atol=0.06)
    # one-sided V counts the lower hemisphere as unoccluded: visibility in [0.5, 1]
    assert ch["visibility"][floor].min() >= 0.5 - 1e-4 and ch["visibility"][hit].max() <= 1 + 1e-4
    for c in CHANNELS:
        assert np.all(ch[c][~hit] == 0.0), c       # misses: 0


def test_orders_are_the_groups_orders(setup):
    integ, ch, P = setup["integ"], _channels(setup["img"]), setup["pos"]
    hit = np.linalg.norm(P, axis=-1) > 0
    floor = hit & (np.abs(P[..., 2]) < 1e-4)
    ball = hit & ~floor
    assert ball.sum() > 10 and floor.sum() > 100
    rows = {ln.split()[0]: ln.split() for ln in integ.summary().splitlines()
            if ln.strip().split(" ")[0] in ("ball", "floor")}
    groups = {e.name: integ.state.group_of(e) for e in integ.state.entries}
    for name, m in (("floor", floor), ("ball", ball)):
        g = groups[name]
        want = (g.n_L, g.n_V, g.n_rho)
        assert tuple(int(x) for x in rows[name][3:6]) == want      # the summary's n_L n_V n_rho
        got = np.stack([ch["orders.nL"][m], ch["orders.nV"][m], ch["orders.nrho"][m]], -1)
        assert np.all(got == np.array(want, dtype=np.float32)), (name, np.unique(got, axis=0))
    assert groups["floor"].n_V == N_V_FLOOR and groups["ball"].n_V == N_V_BALL


def _cosine_dirs(k=64, seed=1):
    """k*k stratified (jittered) cosine-weighted directions about +z, numpy [k², 3]."""
    rng = np.random.default_rng(seed)
    u = (np.arange(k)[:, None] + rng.random((k, k))) / k
    v = (np.arange(k)[None, :] + rng.random((k, k))) / k
    r, phi = np.sqrt(u.ravel()), 2 * np.pi * v.ravel()
    return np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(0.0, 1 - r * r))], -1)


def _reference_transfer(scene, si, i, dirs):
    """Monte-Carlo ∫ V max(0, n·ω) dω / π at lane i of ``si``: the unoccluded fraction of
    cosine-weighted rays from the hit (Mitsuba's spawn_ray offset), one wavefront."""
    n = [float(si.sh_frame.n[j][i]) for j in range(3)]
    fr = mi.Frame3f(mi.Vector3f(*n))
    S = dirs.shape[0]
    pick = dr.zeros(mi.UInt32, S) + i
    sii = dr.gather(mi.SurfaceInteraction3f, si, pick)
    d = fr.to_world(mi.Vector3f(*(np.ascontiguousarray(dirs[:, j], dtype=np.float32) for j in range(3))))
    hit = scene.ray_test(sii.spawn_ray(d))
    return 1.0 - float(np.mean(np.asarray(hit, dtype=np.float64)))


def _rays_to(points, normals):
    """Rays from 1 cm above the given mesh vertices (their normal side) that hit the
    mesh 2e-4 beside them, inside a triangle (a ray aimed at a vertex may slip between
    its triangles): the interpolated V there is the vertex's to ~1e-4."""
    side = np.cross(normals, np.array([0.3, 0.5, 0.8]))
    side /= np.linalg.norm(side, axis=1, keepdims=True)
    o = points + 0.01 * normals + 0.004 * side
    d = points + 2e-4 * np.cross(normals, side) - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    f = lambda a: mi.Vector3f(*(np.ascontiguousarray(a[:, j], dtype=np.float32) for j in range(3)))  # noqa: E731
    return mi.RayDifferential3f(mi.Point3f(f(o)), f(d))


def test_transfer_matches_ray_cast_reference(setup):
    scene, integ = setup["scene"], setup["integ"]
    shapes = {s.id(): s for s in scene.shapes()}
    Pf, Nf, _ = _vis.mesh_vertex_data(shapes["floor"])
    Pb, Nb, _ = _vis.mesh_vertex_data(shapes["ball"])
    # mesh vertices, so the interpolated V is the vertex's own (no interpolation error):
    # floor under / beside the ball, ball points facing down (the floor occludes) and sideways
    rf = np.hypot(Pf[:, 0], Pf[:, 1])
    pick_f = [int(np.argmin(np.abs(rf - r) + 10 * (Pf[:, 1] < -1e-3))) for r in (0.0, 0.48, 0.96, 1.5)]
    pick_b = [int(np.argmin(Nb[:, 2])), int(np.argmin(np.abs(Nb[:, 2] + 0.5))), int(np.argmin(np.abs(Nb[:, 2])))]
    P = np.concatenate([Pf[pick_f], Pb[pick_b]])
    Nn = np.concatenate([Nf[pick_f], Nb[pick_b]])
    ray = _rays_to(P, Nn)
    L, valid, aov = integ.sample(scene, scene.sensors()[0].sampler(), ray)
    t_aov = np.asarray(aov[CHANNELS.index("transfer")], dtype=np.float64)
    assert np.all(np.asarray(valid))
    si = scene.ray_intersect(mi.Ray3f(ray))
    np.testing.assert_allclose(np.stack([np.asarray(si.p[j]) for j in range(3)], -1), P, atol=3e-4)
    dirs = _cosine_dirs()
    t_ref = np.array([_reference_transfer(scene, si, i, dirs) for i in range(len(P))])
    # Tolerance. The AOV is Σ_{i<n²} v_i ρ_i = ⟨P_n V, ρ⟩, the truth ⟨V, ρ⟩; the difference
    # ⟨(1-P_n)V, (1-P_n)ρ⟩ is at most ‖(1-P_n)(V - 1/2)‖·‖(1-P_n)ρ‖ <= √π·‖(1-P_n)ρ‖ for any
    # binary V (‖V - 1/2‖ = √(4π)/2), where ‖(1-P_n)ρ‖² = Σ_{l>=n} (2l+1)/(4π) A_l² of the
    # clamped-cosine lobe: 0.0089 at n = 10 (bound 0.016), 0.041 at n = 3 (bound 0.072).
    # Add 0.01 for the rest: the projection rule of the precomputed V (Gauss-Legendre
    # 91 x 182 on a step function) and the stratified reference (4096 jittered cosine
    # directions: only strata the silhouettes cross add variance, σ ~ 0.002).
    A = _brdf.diffuse_zonal(400)
    ls = np.arange(400)

    def tail(n):
        return math.sqrt(max(0.0, float(np.sum((A ** 2 * (2 * ls + 1) / (4 * math.pi))[n:]))))
    tol = np.array([math.sqrt(math.pi) * tail(N_V_FLOOR)] * len(pick_f)
                   + [math.sqrt(math.pi) * tail(N_V_BALL)] * len(pick_b)) + 0.01
    err = np.abs(t_aov - t_ref)
    assert np.all(err <= tol), (t_aov, t_ref, err, tol)
    # and at the floor points, against the exact occlusion of a sphere: 1 - R²H/D³
    D = np.linalg.norm(P[:len(pick_f)] - np.array([0.0, 0.0, H]), axis=1)
    np.testing.assert_allclose(t_aov[:len(pick_f)], 1 - R * R * H / D ** 3, rtol=0, atol=tol[0])
    # the references span occluded and nearly unoccluded points
    assert t_ref.min() < 0.2 and t_ref[0] < 0.7 and t_ref[len(pick_f) - 1] > 0.9


def test_bad_aov_name_is_a_clear_error():
    with pytest.raises(Exception) as ex:
        mi.load_dict({"type": "shprt", "max_depth": 2, "aovs": "visibility, albedo"})
    msg = str(ex.value)
    assert "'aovs'" in msg and "albedo" in msg and "visibility, transfer, orders" in msg
    with pytest.raises(PropertyError, match="given twice"):
        IG.Config(aovs="transfer,transfer")
    assert IG.Config(aovs=" orders ,visibility").aovs == ("orders", "visibility")
    assert IG.Config().aovs == ()


def test_vertex_shading_aovs(setup):
    scene = setup["scene"]
    vinteg = _shprt(AOVS, shading="vertex")
    img = _render(scene, vinteg)
    assert vinteg.timings["vertex_lanes"] > 0            # the colours were shaded per vertex
    vplain = _shprt(shading="vertex")
    np.testing.assert_array_equal(img[..., :3], _render(scene, vplain))
    # the AOVs come from the same interpolated per-vertex V as with shading='pixel'
    np.testing.assert_allclose(img[..., 3:], setup["img"][..., 3:], rtol=0, atol=1e-5)
    ch, P = _channels(img), setup["pos"]
    floor = (np.linalg.norm(P, axis=-1) > 0) & (np.abs(P[..., 2]) < 1e-4)
    assert ch["transfer"][floor].min() < 0.75 and np.all(ch["orders.nV"][floor] == N_V_FLOOR)
