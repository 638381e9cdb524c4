"""Visibility modes (mi_shprod.visibility): render-time vs per-vertex visibility on a
self-occluding mesh, against Mitsuba's path tracer; ``flip_normals``; two-sided
surfaces; shape classes.

The self-occluding mesh is a tube around a trefoil torus knot
(``scenegen.meshes.torus_knot``: 3072 vertices, 16 vertices around the tube),
standing over a ground rectangle. It is used twice: as generated ("outward":
faces wind counter-clockwise seen from outside, agreeing with the vertex
normals) and with every face's vertex order reversed but the same outward vertex
normals ("inward"), as meshes exported with the opposite winding convention come.
Mitsuba shades both identically (shading uses the vertex normals; its shadow
rays are offset to the side of the direction whatever the winding), so
visibility must not depend on the winding either.
"""
import math
import struct
import zlib

import numpy as np
import pytest

import mi_shprod  # noqa: F401
import drjit as dr
import mitsuba as mi

from mi_shprod.prt.transfer import visibility as VZ
from mi_shprod import validation as VA
from mi_shprod.scenegen import envmaps as E
from mi_shprod.scenegen import meshes as M
from mi_shprod.sh import eval_sh

SQRT4PI = 2 * math.sqrt(math.pi)

pytestmark = pytest.mark.usefixtures("mi_variant")


def _tf():
    return mi.ScalarTransform4f()


@pytest.fixture(scope="module")
def knot_files(tmp_path_factory):
    """PLY files of the knot: outward, inward (faces reversed, same normals), rewound
    (faces reversed *and* normals negated: the inside-out mesh that flip_normals fixes),
    and the outward / rewound ones without vertex normals."""
    d = tmp_path_factory.mktemp("knot")
    v, f, n = M.torus_knot()
    files = {"outward": (v, f, n), "inward": (v, f[:, ::-1], n), "rewound": (v, f[:, ::-1], -n),
             "outward_nonormals": (v, f, None), "rewound_nonormals": (v, f[:, ::-1], None)}
    out = {}
    for name, (vv, ff, nn) in files.items():
        path = d / f"knot_{name}.ply"
        M.write_ply(path, vv, np.ascontiguousarray(ff), nn)
        out[name] = str(path)
    return out


KNOT_LIFT = 0.9       # the knot spans z in [-0.65, 0.65]: its lowest point is 0.05 above the ground
CAMERA = dict(origin=[0.5, -4.2, 3.0], target=[0.0, 0.0, 0.6], up=[0, 0, 1])


def _knot_scene(path, env=None, camera=False, flip=False):
    d = {"type": "scene",
         "env": env if env is not None else {"type": "constant"},
         "knot": {"type": "ply", "filename": path, "flip_normals": flip,
                  "to_world": _tf().translate([0, 0, KNOT_LIFT]),
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.5, 0.3]}}},
         "ground": {"type": "rectangle", "to_world": _tf().scale(2.5),
                    "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.6, 0.6]}}}}
    if camera:
        d["cam"] = {"type": "perspective", "fov": 40, "fov_axis": "x",
                    "to_world": _tf().look_at(**CAMERA),
                    "film": {"type": "hdrfilm", "width": 48, "height": 36, "rfilter": {"type": "box"}}}
    return mi.load_dict(d)


def _shape(scene, sid):
    return [s for s in scene.shapes() if s.id() == sid][0]


def _np3(v):
    return np.stack([np.asarray(v[j]) for j in range(3)], -1).astype(np.float64)


def _soa(V):
    return np.stack([np.asarray(c) for c in V], -1).astype(np.float64)


def _cosine_lobe(n, N):
    """SH coefficients [B, n²] of max(0, N·ω)/π (zonal profile rotated to each N)."""
    x, w = np.polynomial.legendre.leggauss(64)
    g = np.where(x > 0, x / np.pi, 0.0)
    A = np.array([2 * np.pi * math.sqrt((2 * l + 1) / (4 * np.pi)) *
                  np.sum(w * g * np.polynomial.legendre.legval(x, [0] * l + [1])) for l in range(n)])
    ls = np.floor(np.sqrt(np.arange(n * n))).astype(int)
    return eval_sh(n, N) * (A[ls] * np.sqrt(4 * np.pi / (2 * ls + 1)))[None]


def _knot_hits(scene, count=4000, seed=1):
    """Surface interactions (and barycentrics) of rays from the camera position that hit the knot."""
    rng = np.random.default_rng(seed)
    tgt = np.stack([rng.uniform(-1.6, 1.6, count), rng.uniform(-1.6, 1.6, count),
                    rng.uniform(0.3, 1.5, count)], -1)
    o = np.array(CAMERA["origin"], float)
    d = tgt - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ray = mi.Ray3f(mi.Point3f(*[np.full(count, c, np.float32) for c in o]),
                   mi.Vector3f(*[np.ascontiguousarray(d[:, j], dtype=np.float32) for j in range(3)]))
    pi = scene.ray_intersect_preliminary(ray)
    si = pi.compute_surface_interaction(ray)
    sel = dr.compress(si.is_valid() & (si.shape == mi.ShapePtr(_shape(scene, "knot"))))
    return dr.gather(mi.SurfaceInteraction3f, si, sel), dr.gather(mi.Point2f, mi.Point2f(pi.prim_uv), sel)


# ---------------------------------------------------------------------------
# A. render-time visibility on a self-occluding mesh

@pytest.mark.parametrize("winding", ["outward", "inward"])
def test_render_time_visibility_matches_per_vertex(knot_files, winding):
    """V at ~2400 camera-visible knot points, three ways, with the same 32x64 rule at order 12:
    per vertex + interpolation (V_vtx), cast at render time (V_pix), and cast with the
    per-vertex code at the points themselves (V_pt, origin p + n_s·eps, horizon of n_s).
    Compared through the cosine-weighted transfer T = ∫ V max(0, n_s·ω)/π dω (the image
    under white constant light and albedo 1), T ∈ [0, 1].

    Bound. |T_pt − T_vtx| is by definition the per-vertex interpolation error (measured
    here). T_pix and T_pt see the same directions from the same point and differ only
    (a) in the wedge between the horizons of the geometric normal n_g and the shading
    normal n_s, where spawn_ray (like the path tracer's shadow rays) sends the ray into
    the surface: for an angle α between them its cosine-weighted measure is
    ∫ sin²(e_max(φ))/2 dφ/π ≤ tan²α/4 (e_max = atan(tan α |cos φ|) over the half circle
    of φ where the wedge lies); (b) in the ray origins (spawn_ray's offset vs
    p + n_s·eps), which changes only rays grazing nearby geometry. So
    mean|T_pix − T_pt| ≤ mean(tan²α/4) + δ and, by the triangle inequality,
    mean|T_pix − T_vtx| ≤ mean|T_pt − T_vtx| + mean(tan²α/4) + δ, with δ = 1e-3 for (b)
    and the order-12 truncation ringing of the lobe (measured: 1.7e-3 ≤ 2.7e-3 + δ and
    4.3e-3 ≤ 2.9e-3 + 2.7e-3 + δ). Before the fix, the inward knot gave
    mean|T_pix − T_vtx| = 0.23: render-time rays were cast into the tube and every
    outward direction counted as unoccluded.
    """
    sc = _knot_scene(knot_files[winding])
    knot = _shape(sc, "knot")
    n = 12
    rule = VZ.SphereRule(n, 2048)
    eps = VZ.default_eps(sc)
    P, N, F = VZ.mesh_vertex_data(knot)
    cv, hits = VZ.project_points(sc, P, N, n, rule, eps)
    assert hits > 0.3 * P.shape[0]            # the knot does occlude itself
    si, uv = _knot_hits(sc)
    assert dr.width(si) > 1000
    faces = mi.UInt32(np.ascontiguousarray(F.reshape(-1), dtype=np.uint32))
    V_vtx = _soa(VZ.interpolate(VZ.to_buffers(cv), faces, si.prim_index, uv))
    V_pix = _soa(VZ.shading_point_visibility(sc, si, n, VZ.SphereRule(n, 2048)))
    Ps, Ns, Ng = _np3(si.p), _np3(si.sh_frame.n), _np3(si.n)
    V_pt, _ = VZ.project_points(sc, Ps, Ns, n, rule, eps)
    rho = _cosine_lobe(n, Ns)
    T_vtx, T_pix, T_pt = ((V * rho).sum(1) for V in (V_vtx, V_pix, V_pt))
    c = np.clip(np.abs(np.sum(Ng * Ns, 1)), 1e-6, 1.0)
    wedge = (1 - c * c) / (c * c) / 4
    delta = 1e-3
    interp = np.mean(np.abs(T_pt - T_vtx))
    assert 0.5 < T_vtx.mean() < 0.95           # sanity: a self-shadowed knot, not V ≡ 1
    assert np.mean(np.abs(T_pix - T_pt)) <= wedge.mean() + delta
    assert np.mean(np.abs(T_pix - T_vtx)) <= interp + wedge.mean() + delta
    assert abs(T_pix.mean() - T_vtx.mean()) <= interp + wedge.mean() + delta
    assert np.max(np.abs(T_pix - T_vtx)) < 0.05


@pytest.fixture(scope="module")
def knot_env():
    """The order-5 band-limited preset env_bl5 on a 64x128 map (exactly order 5 at the
    pixel centres; the path tracer sees its bilinear interpolation)."""
    order, kw = E.BANDLIMITED_PRESETS["env_bl5"]
    img = E.bandlimited_envmap(E.design_bandlimited(order, **kw), 64, 128)
    return {"type": "envmap", "bitmap": mi.Bitmap(img)}


@pytest.fixture(scope="module")
def path_refs():
    return {}


@pytest.mark.parametrize("winding", ["outward", "inward"])
@pytest.mark.parametrize("mode", ["vertex", "pixel"])
def test_knot_over_ground_matches_path(knot_files, knot_env, path_refs, winding, mode):
    """shprt (orders n_L = 5 (exact for the map), n_V = 8, n_ρ = 6; 2 x 16 spp) vs Mitsuba's
    ``path`` (max_depth = 2; 4 x 128 spp) on a 48x36 film, over interior object pixels.

    Bound. For two independent estimates of the same pixels E[rel MSE] = bias + σ²_ref +
    σ²_prt, the noise terms being ``total_noise_rel_mse`` (measured per pixel from the
    seeds; ~3.6e-4 here). The bias left at these orders (V truncated at 8, the cosine lobe
    at 6, the envmap's bilinear residual) was measured at ≲ 0.1 x the noise (per vertex
    3.5e-4, render time 3.7e-4 vs noise 3.6e-4; orders 12/12 change neither), and the
    relative MSE of ~700 pixels x 3 channels fluctuates by ~10 % around its mean, so
    rel MSE ≤ 2 x noise leaves margin for both while any real shadow error fails: the
    inward knot at render time was 2.1e-2 (60 x the noise), the knot 11 % too bright.
    The knot's mean brightness must agree within 1 % (measured: +0.05 %, -0.16 %; the
    mean's standard error is ~0.1 %).
    """
    sc = _knot_scene(knot_files[winding], env=knot_env, camera=True)
    if winding not in path_refs:
        path_refs[winding] = VA.reference(sc, spp=128, seeds=range(1001, 1005), cache=False)
    ref = path_refs[winding]
    integ = mi.load_dict({"type": "shprt", "max_depth": 2, "light_order": 5, "visibility_order": 8, "brdf_order": 6,
                          "pixel_visibility": "all" if mode == "pixel" else "",
                          "cache": False, "progress": False})
    est = VA.prt_estimate(sc, integ, spp=16, seeds=range(2))
    smap = VA.shape_map(sc)
    m_all = VA.compare(est, ref, smap.interior)
    m_knot = VA.compare(est, ref, smap.shape("knot") & smap.interior)
    assert m_knot["pixels"] > 200
    assert m_all["rel_mse"] <= 2.0 * m_all["total_noise_rel_mse"], m_all
    assert abs(m_knot["mean_err"]) <= 0.01, m_knot


# ---------------------------------------------------------------------------
# B. flip_normals

@pytest.mark.parametrize("normals", ["vertex_normals", "no_normals"])
def test_flip_normals_rewound_mesh_same_vertex_visibility(knot_files, normals):
    """The knot turned inside out (faces reversed, normals negated) and loaded with
    flip_normals=True is the original surface as Mitsuba shades it: same normals, same
    per-vertex visibility (identical rays: equal up to float32 rounding of the normals)."""
    suffix = "" if normals == "vertex_normals" else "_nonormals"
    sc0 = _knot_scene(knot_files["outward" + suffix])
    sc1 = _knot_scene(knot_files["rewound" + suffix], flip=True)
    k0, k1 = _shape(sc0, "knot"), _shape(sc1, "knot")
    assert not k0.has_flipped_normals() and k1.has_flipped_normals()
    P0, N0, _ = VZ.mesh_vertex_data(k0)
    P1, N1, _ = VZ.mesh_vertex_data(k1)
    np.testing.assert_array_equal(P0, P1)
    np.testing.assert_allclose(N1, N0, atol=1e-6)
    rule = VZ.SphereRule(6, 512)
    eps = VZ.default_eps(sc0)
    c0, h0 = VZ.project_points(sc0, P0, N0, 6, rule, eps)
    c1, h1 = VZ.project_points(sc1, P1, N1, 6, rule, eps)
    assert h0 > 0.3 * P0.shape[0]
    assert h1 == h0
    np.testing.assert_allclose(c1, c0, atol=1e-5)
    # and the normals are the ones Mitsuba shades with
    si, _ = _knot_hits(sc1, count=500)
    Ns = _np3(si.sh_frame.n)
    Pv = _np3(si.p)
    nearest = np.argmin(((Pv[:, None, :] - P1[None, ::7, :]) ** 2).sum(-1), axis=1) * 7
    assert np.mean(np.sum(Ns * N1[nearest], 1) > 0.5) > 0.95


@pytest.mark.parametrize("kind", ["sphere", "rectangle", "cube", "ply"])
def test_sample_shape_points_follow_flip_normals(kind, tmp_path):
    """sample_shape_points returns Mitsuba's sample_position().n, which already follows
    flip_normals (sphere, rectangle, cube and meshes alike)."""
    shape = {"type": kind}
    if kind == "ply":
        v, f, n = M.icosphere(2)
        M.write_ply(tmp_path / "ico.ply", v, f, n)
        shape["filename"] = str(tmp_path / "ico.ply")
    pts = []
    for flip in (False, True):
        sc = mi.load_dict({"type": "scene", "s": {**shape, "flip_normals": flip}})
        pts.append(VZ.sample_shape_points(sc.shapes()[0], 64))
    (P0, N0), (P1, N1) = pts
    np.testing.assert_allclose(P1, P0, atol=1e-6)
    np.testing.assert_allclose(N1, -N0, atol=1e-6)


# ---------------------------------------------------------------------------
# C. two-sided surfaces

def _plane_points(xs, z=0.0):
    P = np.stack([xs, 0 * xs, 0 * xs + z], -1).astype(np.float64)
    N = np.tile([0.0, 0.0, 1.0], (len(xs), 1))
    return P, N


def _cap_v00(r, dist):
    """v_00 of V = 1 - (a sphere of radius r at distance dist): 2√π (1 - Ω/4π)."""
    omega = 2 * math.pi * (1 - math.sqrt(1 - (r / dist) ** 2))
    return SQRT4PI * (1 - omega / (4 * math.pi))


def _plane_scene(below=True, above=False):
    d = {"type": "scene", "env": {"type": "constant"},
         "plane": {"type": "rectangle", "to_world": _tf().scale(3)}}
    if below:
        d["under"] = {"type": "sphere", "radius": 0.5, "center": [0, 0, -1.0]}
    if above:
        d["over"] = {"type": "sphere", "radius": 0.4, "center": [0.6, 0, 1.2]}
    return mi.load_dict(d)


def test_two_sided_plane_with_occluder_below():
    """A two-sided plane (normal +z) with an occluder only below it: the one-sided
    visibility is exactly unoccluded (below its horizon V = 1), the two-sided one sees
    the occluder through the back side; upward directions are the same in both."""
    sc = _plane_scene(below=True)
    xs = np.array([0.2, 0.45, 0.7, 2.5])     # off-axis: the cap's rim is not a θ ring of the rule
    P, N = _plane_points(xs)
    eps = VZ.default_eps(sc)
    assert not VZ.probe_occluded(sc, P, N, eps)
    assert VZ.probe_occluded(sc, P, N, eps, two_sided=True)
    rule = VZ.SphereRule(4, 20000)
    one, h1 = VZ.project_points(sc, P, N, 4, rule, eps)
    two, h2 = VZ.project_points(sc, P, N, 4, rule, eps, two_sided=True)
    assert h1 == 0 and np.all(one[:, 0] == np.float32(SQRT4PI)) and np.all(one[:, 1:] == 0)
    assert h2 >= 3
    for k, x in enumerate(xs[:3]):
        assert two[k, 0] == pytest.approx(_cap_v00(0.5, math.hypot(x, 1.0)), abs=3e-3)
        assert two[k, 0] < SQRT4PI - 0.05
    # the occluder is below: y_1^0 ∝ z weighs the missing (lower) directions negatively
    assert np.all(two[:3, 2] > 0)
    up = rule.dirs[:, 2] > 0
    O1 = VZ.cast(sc, P, N, rule.dirs, eps)
    O2 = VZ.cast(sc, P, N, rule.dirs, eps, two_sided=True)
    np.testing.assert_array_equal(O2[:, up], O1[:, up])
    assert not O1[:, ~up].any() and O2[:3, ~up].any()


def test_two_sided_equals_one_sided_without_occluder_below():
    """Occluder only above: the two-sided rays below the horizon all escape, so the
    coefficients equal the one-sided ones exactly; with occluders on both sides the
    upper hemisphere still agrees ray for ray."""
    xs = np.linspace(-1.0, 1.5, 6)
    P, N = _plane_points(xs)
    rule = VZ.SphereRule(6, 4096)
    sc = _plane_scene(below=False, above=True)
    eps = VZ.default_eps(sc)
    one, h1 = VZ.project_points(sc, P, N, 6, rule, eps)
    two, h2 = VZ.project_points(sc, P, N, 6, rule, eps, two_sided=True)
    assert h1 > 0 and h2 == h1
    np.testing.assert_array_equal(two, one)
    sc = _plane_scene(below=True, above=True)
    up = rule.dirs[:, 2] > 0
    O1 = VZ.cast(sc, P, N, rule.dirs, eps)
    O2 = VZ.cast(sc, P, N, rule.dirs, eps, two_sided=True)
    np.testing.assert_array_equal(O2[:, up], O1[:, up])
    assert O1[:, up].any() and O2[:, ~up].any()


def test_two_sided_down_facing_ground_sees_object_above():
    """A rectangle ground whose normal points down (as a twosided BSDF allows) under a
    sphere: one-sided it is 'unoccluded' (the sphere is below its horizon); two-sided it
    has the up-facing ground's visibility, ray for ray."""
    sc_dn = mi.load_dict({"type": "scene", "env": {"type": "constant"},
                          "ground": {"type": "rectangle", "flip_normals": True, "to_world": _tf().scale(3)},
                          "ball": {"type": "sphere", "radius": 0.5, "center": [0, 0, 1.0]}})
    ground = _shape(sc_dn, "ground")
    P, N = VZ.sample_shape_points(ground, 256)
    assert np.allclose(N, [0, 0, -1])
    eps = VZ.default_eps(sc_dn)
    assert not VZ.probe_occluded(sc_dn, P, N, eps)
    assert VZ.probe_occluded(sc_dn, P, N, eps, two_sided=True)
    rule = VZ.SphereRule(5, 2048)
    two, hits = VZ.project_points(sc_dn, P, N, 5, rule, eps, two_sided=True)
    up_facing, hits_up = VZ.project_points(sc_dn, P, -N, 5, rule, eps)
    assert hits > 0 and hits == hits_up
    np.testing.assert_array_equal(two, up_facing)


@pytest.mark.parametrize("side", ["front", "back"])
def test_render_time_two_sided_matches_precomputation(side):
    """shading_point_visibility(two_sided=True) at hits on a plane with occluders on both
    sides, seen from above and from below, equals the precomputation at those points
    (spawn_ray offsets each ray to the side it leaves from); one-sided likewise."""
    sc = _plane_scene(below=True, above=True)
    xs = np.linspace(-1.2, 1.2, 13).astype(np.float32)
    z0, dz = (3.0, -1.0) if side == "front" else (-3.0, 1.0)
    # from below, aim between the under-sphere's silhouette and the plane's edge
    ys = 0.3 if side == "front" else 0.8
    ray = mi.Ray3f(mi.Point3f(xs, ys, z0), mi.Vector3f(0, 0, dz))
    si = sc.ray_intersect(ray)
    m = si.is_valid() & (si.shape == mi.ShapePtr(_shape(sc, "plane")))
    g = np.asarray(m)
    assert g.sum() >= 6
    P, Ng = _np3(si.p), _np3(si.n)
    assert np.allclose(Ng[g], [0, 0, 1])
    rule = VZ.SphereRule(4, 2048)
    got = {}
    for two in (False, True):
        got[two] = _soa(VZ.shading_point_visibility(sc, si, 4, rule, m, two_sided=two))
        ref, _ = VZ.project_points(sc, P, Ng, 4, rule, 1e-4, two_sided=two)
        np.testing.assert_allclose(got[two][g], ref[g], atol=0.03)
    # the two-sided vector also sees the sphere under the plane (≥ 0.26 sr from these points,
    # at most 1.76 away: v_00 lower by ≥ 2√π·0.26/4π ≈ 0.074)
    assert np.all(got[True][g, 0] < got[False][g, 0] - 0.05)


# ---------------------------------------------------------------------------
# D. shape classes

def _write_obj(path):
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n")


def _write_serialized(path):
    """A one-triangle Mitsuba .serialized file (format v4, float32 positions)."""
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], "<f4")
    f = np.array([[0, 1, 2]], "<u4")
    body = struct.pack("<I", 0x1000) + b"tri\x00" + struct.pack("<QQ", 3, 1) + v.tobytes() + f.tobytes()
    path.write_bytes(struct.pack("<HH", 0x041C, 4) + zlib.compress(body) + struct.pack("<QI", 0, 1))


def _write_curve(path):
    path.write_text("0 0 0 0.1\n1 0 0 0.1\n2 1 0 0.1\n3 1 1 0.1\n")


# (scene-file type, class_name, per-vertex visibility?)
SHAPE_KINDS = [
    ("sphere", "Sphere", False), ("rectangle", "Rectangle", False), ("disk", "Disk", False),
    ("cube", "Cube", False), ("cylinder", "Cylinder", False), ("ply", "PLYMesh", True),
    ("obj", "OBJMesh", True), ("serialized", "SerializedMesh", True),
    ("bsplinecurve", "BSplineCurve", False), ("linearcurve", "LinearCurve", False),
    ("ellipsoids", "Ellipsoids", False), ("ellipsoidsmesh", "EllipsoidsMesh", False),
    ("sdfgrid", "SDFGrid", False),
]


@pytest.mark.parametrize("kind,cls,per_vertex", SHAPE_KINDS, ids=[k[0] for k in SHAPE_KINDS])
def test_shape_class_and_uses_vertices(kind, cls, per_vertex, tmp_path):
    d = {"type": kind}
    if kind == "ply":
        v, f, n = M.icosphere(1)
        M.write_ply(tmp_path / "s.ply", v, f, n)
        d["filename"] = str(tmp_path / "s.ply")
    elif kind == "obj":
        _write_obj(tmp_path / "q.obj")
        d["filename"] = str(tmp_path / "q.obj")
    elif kind == "serialized":
        _write_serialized(tmp_path / "t.serialized")
        d["filename"] = str(tmp_path / "t.serialized")
    elif kind in ("bsplinecurve", "linearcurve"):
        _write_curve(tmp_path / "c.txt")
        d["filename"] = str(tmp_path / "c.txt")
    elif kind in ("ellipsoids", "ellipsoidsmesh"):
        d["data"] = mi.TensorXf(np.array([[0, 0, 0, 1, 1, 1, 1, 0, 0, 0]], np.float32))
    elif kind == "sdfgrid":
        x = np.linspace(-1, 1, 8)
        X, Y, Z = np.meshgrid(x, x, x, indexing="ij")
        d["grid"] = mi.TensorXf((np.sqrt(X ** 2 + Y ** 2 + Z ** 2) - 0.6)[..., None].astype(np.float32))
    shape = mi.load_dict(d)
    assert VZ.shape_class(shape) == cls == shape.class_name()
    assert VZ.uses_vertices(shape) is per_vertex


def test_python_mesh_uses_vertices():
    v, f, n = M.icosphere(1)
    m = mi.Mesh("ico", v.shape[0], f.shape[0])
    p = mi.traverse(m)
    p["vertex_positions"] = mi.Float(v.reshape(-1).astype(np.float32))
    p["faces"] = mi.UInt32(f.reshape(-1).astype(np.uint32))
    p.update()
    assert VZ.shape_class(m) == "Mesh"
    assert VZ.uses_vertices(m)
