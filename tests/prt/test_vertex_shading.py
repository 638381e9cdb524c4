"""shprt's per-vertex shading mode (``shading='vertex'``, the paper's Table 2(a)):
vertex colours once per frame, interpolated at the camera hits.

Every scene here renders the two modes with the same seed, so their camera
samples are identical and image differences are shading differences only."""
import os

import numpy as np
import pytest

import mi_shprod  # noqa: F401  (registers 'shprt')
import drjit as dr
import mitsuba as mi

from mi_shprod import validation as VV
from mi_shprod.prt.shading import pixel as SH
from mi_shprod.prt.shading import vertex as VS
from mi_shprod.prt.transfer import visibility as VIS
from mi_shprod.scenegen import meshes as MESH

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
ASSETS = os.path.join(ROOT, "scenes", "assets")
PLANE_PLY = os.path.join(ASSETS, "plane.ply")
ENV_BL5 = os.path.join(ASSETS, "env_bl5.exr")
pytestmark = [pytest.mark.usefixtures("mi_variant"),
              pytest.mark.skipif(not (os.path.isfile(PLANE_PLY) and os.path.isfile(ENV_BL5)),
                                 reason="scene assets not generated")]

CAM_A = (0.0, -4.0, 2.0)
CAM_B = (3.5, 2.0, 1.0)
BALL_AT, BALL_R = (0.0, 0.0, 0.8), 0.6
DIFFUSE = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.5, 0.3]}}
GREY = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.6, 0.6]}}


@pytest.fixture(scope="module")
def ico(tmp_path_factory):
    """``ico(level)``: path of an icosphere PLY (10·4^level + 2 vertices, exact normals)."""
    d = tmp_path_factory.mktemp("ico")

    def make(level):
        p = d / f"ico{level}.ply"
        if not p.exists():
            v, f, n = MESH.icosphere(level)
            MESH.write_ply(str(p), v, f, n)
        return str(p)
    return make


def sensor(origin=CAM_A, target=(0, 0, 0.8), w=48, h=36, spp=4, fov=40):
    return {"type": "perspective", "fov": fov,
            "to_world": mi.ScalarTransform4f().look_at(origin=list(origin), target=list(target), up=[0, 0, 1]),
            "sampler": {"type": "independent", "sample_count": spp},
            "film": {"type": "hdrfilm", "width": w, "height": h, "rfilter": {"type": "box"}}}


def scene_dict(ball_ply=None, bsdf=DIFFUSE, plane=True, **kw):
    d = {"type": "scene", "sensor": sensor(**kw), "env": {"type": "envmap", "filename": ENV_BL5}}
    if ball_ply is not None:
        d["ball"] = {"type": "ply", "filename": ball_ply, "bsdf": bsdf,
                     "to_world": mi.ScalarTransform4f().translate(list(BALL_AT)).scale(BALL_R)}
    if plane:
        d["plane"] = {"type": "ply", "filename": PLANE_PLY, "to_world": mi.ScalarTransform4f().scale(3),
                      "bsdf": GREY}
    return d


def shprt(**kw):
    props = {"type": "shprt", "max_depth": 2, "cache": False, "progress": False, "light_order": 5,
             "visibility_order": 6, "visibility_samples": 512}
    props.update(kw)
    return mi.load_dict(props)


def render(scene, integ, spp=4, seed=0):
    return np.array(mi.render(scene, integrator=integ, spp=spp, seed=seed), dtype=np.float64)


def shape_of(scene, name):
    return next(s for s in scene.shapes() if s.id() == name)


def front_facing_pixels(scene, name, camera):
    """Pixels (eroded by one) whose every sub-sample hits a triangle of ``name`` with
    all three vertex normals facing the camera: away from silhouettes, where vertex
    mode darkens triangles that have a back-facing (radiance 0) vertex."""
    sm = VV.shape_map(scene, sub=4)
    P, N, F = VIS.mesh_vertex_data(shape_of(scene, name))
    front = np.sum(N * (np.asarray(camera) - P), 1) > 0
    ok = front[F].all(1)
    k = sm.names.index(name)
    clean = ((sm.hits == k) & ok[np.where(sm.hits == k, sm.prims, 0)]).all(-1)
    out = clean.copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            out &= np.roll(np.roll(clean, dy, 0), dx, 1)
    out[[0, -1], :] = False
    out[:, [0, -1]] = False
    return out


def vertex_check(integ, scene, name, camera, count=400):
    """Largest difference (relative to the largest colour) between the vertex colours
    of ``name`` and pixel-mode shading of camera rays aimed next to those vertices
    (barycentrics 0.9998/0.0001/0.0001 in an incident face: rays aimed exactly at a
    vertex can slip through the shared vertex), over front-facing vertices the ray
    reaches. Also returns the checked vertices' colours."""
    P, N, F = VIS.mesh_vertex_data(shape_of(scene, name))
    col = integ.vertex_frame.colours_of(name)
    cam = np.asarray(camera, dtype=np.float64)
    face = np.zeros(P.shape[0], np.int64)
    for k in range(3):
        face[F[:, k]] = np.arange(F.shape[0])
    to_cam = cam - P
    front = np.where(np.sum(N * to_cam, 1) > 0.2 * np.linalg.norm(to_cam, axis=1))[0]
    sel = front[:: max(1, len(front) // count)]
    f = F[face[sel]]
    q = 0.9998 * P[sel] + 0.0001 * (P[f].sum(1) - P[sel])
    d = q - cam
    dist = np.linalg.norm(d, axis=1)
    d /= dist[:, None]
    f32 = np.float32
    ray = mi.Ray3f(mi.Point3f(*[np.full(len(sel), x, f32) for x in cam]),
                   mi.Vector3f(*[np.ascontiguousarray(d[:, j], f32) for j in range(3)]))
    si = scene.ray_intersect(ray)
    reach = np.asarray(si.is_valid()) & (np.abs(np.asarray(si.t) - dist) < 1e-4)
    L, _ = integ.shader.radiance(scene, ray)            # the pixel path (vertex=None)
    L = np.asarray(L, dtype=np.float64).T
    assert reach.sum() > 0.5 * len(sel)
    c = col[sel][reach]
    return float(np.abs(c - L[reach]).max() / L[reach].max()), c


class LaneRecorder:
    """Records the lane count of every product (``Shader._integrals`` call)."""

    def __init__(self, monkeypatch):
        self.calls = []
        orig = SH.Shader._integrals

        def rec(shader, g, V, lobes, shared, extra=()):
            arrays = list(V or []) + [x for lobe in lobes for x in lobe]
            self.calls.append((g.site, tuple(e.name for e in g.members), max(dr.width(x) for x in arrays)))
            return orig(shader, g, V, lobes, shared, extra)
        monkeypatch.setattr(SH.Shader, "_integrals", rec)

    def take(self):
        out, self.calls = self.calls, []
        return out


# ------------------------------------------------------------------------- accuracy

def test_vertex_and_pixel_images_agree_within_the_interpolation_bound(ico):
    """Unoccluded diffuse icosphere (V ≡ 1) under the order-5 band-limited env_bl5.

    Pixel mode shades E(n(x)) at the interpolated normal; vertex mode interpolates
    E(n_i) linearly. E(n) = a·Σ_{l<n_ρ} Â_l L_lm y_lm(n) is a spherical polynomial of
    degree D = n_ρ - 1 = 2, so along any great circle it is a trigonometric polynomial
    of degree <= D and Bernstein's inequality bounds its second derivative by
    D²·max|E - c| = D²·range(E)/2 (c = mid-range). Linear interpolation on a triangle
    errs by at most R²/2·max|∂²E| with R the radius of the smallest enclosing circle
    (Waldron 1998); icosphere triangles are acute and nearly equilateral, R = h/√3 for
    the longest edge h (in radians on the unit sphere, the normal's angle: the bound
    is scale free). So  |vertex - pixel| <= h²/6 · D² · range/2  per channel, minus
    the O(h³) term from the non-uniform speed of normalize() along a chord, and a
    pixel (an average of such points) obeys it too. Measured: the error is 0.49× the
    bound at level 4 and 5, and falls 4.0× per level (h halves): second order.
    Silhouette triangles (a vertex facing away: radiance 0 there) are excluded."""
    errs = {}
    for level in (4, 5):
        v, f, _ = MESH.icosphere(level)
        h = float(np.linalg.norm(v[f] - v[np.roll(f, 1, 1)], axis=2).max())
        scene = mi.load_dict(scene_dict(ico(level), plane=False, origin=(0, -4, 1.0),
                                        target=BALL_AT, w=64, h=64, fov=25))
        integ = shprt(shading="vertex", brdf_order=3)
        img = {"pixel": render(scene, shprt(shading="pixel", brdf_order=3)), "vertex": render(scene, integ)}
        col = integ.vertex_frame.colours_of("ball")
        assert integ.state.entries[0].vis.mode == "none"             # V ≡ 1, shaded per vertex
        P, N, _ = VIS.mesh_vertex_data(shape_of(scene, "ball"))
        front = np.sum(N * (np.array([0, -4, 1.0]) - P), 1) > 0
        rng = col[front].max(0) - col[front].min(0)                 # range of E per channel
        bound = h * h / 6 * 2 ** 2 * rng / 2
        mask = front_facing_pixels(scene, "ball", (0, -4, 1.0))
        assert mask.sum() > 1000
        err = np.abs(img["vertex"] - img["pixel"])[mask].max(0)
        assert np.all(err <= bound), (level, err, bound)
        assert np.all(err > 0.05 * bound)                           # the bound is not vacuous
        errs[level] = err.max()
    assert errs[4] / errs[5] > 2.5                                   # second order in h


def test_vertex_mode_against_path_within_the_stated_bound(ico):
    """Diffuse icosphere (level 5) on a plane, with shadows (per-vertex visibility),
    against Mitsuba's ``path`` (max_depth 2, 8 seeds × 256 spp).

    Bound: the reference's own noise plus PRT's truncation error (orders 5/8/6 on this
    band-limited envmap; measured excess 7e-5 in pixel mode), relative MSE <= noise +
    2e-4; and vertex mode within 2 % of pixel mode's relative MSE, since the
    interpolation error (< 3e-4 absolute on the ball, previous test; the plane is flat,
    where both modes are equal) is ~1e-7 relative squared against the truncation's
    ~1e-4. Measured: 2.368e-4 in both modes (noise 1.565e-4), mean error +0.02 %."""
    d = scene_dict(ico(5))
    ref = VV.reference(d, spp=256, seeds=8, cache=False)
    scene = mi.load_dict(d)
    mask = VV.shape_map(scene).interior
    m = {mode: VV.compare(render(scene, shprt(shading=mode, visibility_order=8, brdf_order=6,
                                              visibility_samples=2048)), ref, mask)
         for mode in ("pixel", "vertex")}
    v, p = m["vertex"], m["pixel"]
    assert v["pixels"] > 500
    assert v["rel_mse"] <= v["noise_rel_mse"] + 2e-4, v
    assert abs(v["mean_err"]) < 0.01, v
    assert abs(v["rel_mse"] - p["rel_mse"]) <= 0.02 * p["rel_mse"], (v, p)


# ------------------------------------------------------------------------- the vertex's own shading point

def test_glossy_vertex_colours_follow_the_camera(ico, monkeypatch):
    """Rough copper ball: each vertex colour equals pixel-mode shading at that vertex
    seen from the camera (wi = the direction to the camera), for two cameras, and the
    colours change when the camera moves. Control: with wi fixed to camera A's
    direction, rendering from camera B fails the same check by far."""
    bsdf = {"type": "roughconductor", "alpha": 0.3, "material": "Cu"}
    cols, errs, scenes = {}, {}, {}
    for cam in (CAM_A, CAM_B):
        scenes[cam] = scene = mi.load_dict(scene_dict(ico(5), bsdf, origin=cam))
        integ = shprt(shading="vertex", brdf_order=8)
        img = render(scene, integ)
        assert integ.timings["vertex_lanes"] == 10242 + 2601
        errs[cam], _ = vertex_check(integ, scene, "ball", cam)
        cols[cam] = integ.vertex_frame.colours_of("ball")
        pix = render(scene, shprt(shading="pixel", brdf_order=8))
        mask = front_facing_pixels(scene, "ball", cam)
        assert VV.compare(img, pix, mask)["rel_mse"] < 1e-5
    # 2e-3: the lobe projection rule turns with the tangent frame (uv-less mesh:
    # Frame3f(n) at the vertex, dp/du of the face at the hit); measured 3e-4
    assert max(errs.values()) < 2e-3, errs
    change = np.abs(cols[CAM_A] - cols[CAM_B]).max() / cols[CAM_A].max()
    assert change > 0.3, change                                     # the camera moved the highlights

    # control: wi fixed (toward camera A) while rendering from camera B
    scene = scenes[CAM_B]
    a = VS.Camera(scenes[CAM_A].sensors()[0])
    toward = VS.Camera.toward
    monkeypatch.setattr(VS.Camera, "toward", lambda self, p: toward(a, p))
    fixed = shprt(shading="vertex", brdf_order=8)
    render(scene, fixed)
    err_fixed, _ = vertex_check(fixed, scene, "ball", CAM_B)
    assert err_fixed > 20 * 2e-3, err_fixed


@pytest.mark.parametrize("method", ["sphgrid", "gaunt", "recursive"])
def test_every_product_method_shades_the_vertices(ico, method):
    """The vertex colours go through the same product step as pixel shading, with the
    group's method: each equals that method's pixel shading next to the vertex, and
    the exact methods agree with each other."""
    scene = mi.load_dict(scene_dict(ico(3), {"type": "roughconductor", "alpha": 0.4}, w=24, h=18))
    # sun_threshold 0: at light_order 3 auto would split the map's bright region off
    # (shaded at the hits, not in the vertex colours this compares)
    orders = dict(light_order=3, visibility_order=3, brdf_order=3, sun_threshold=0)
    integ = shprt(shading="vertex", method=method, **orders)
    render(scene, integ)
    for name in ("ball", "plane"):
        err, _ = vertex_check(integ, scene, name, CAM_A)
        assert err < 2e-3, (name, err)
    if method == "gaunt":
        ref = shprt(shading="vertex", method="sphgrid", **orders)
        render(scene, ref)
        np.testing.assert_allclose(integ.vertex_frame.colours_of("ball"), ref.vertex_frame.colours_of("ball"),
                                   rtol=1e-4, atol=1e-5)


def test_textured_mesh_uses_the_vertex_texture_coordinates():
    """A uv-mapped grid with a bitmap reflectance: the vertex colours are the texture
    at the vertex uv (si.uv from the texcoords, si.shape set), as pixel shading there."""
    n = 17
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    P = np.stack([u.ravel() * 2 - 1, v.ravel() * 2 - 1, np.zeros(n * n)], -1)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    F = np.concatenate([np.stack([a, a + n, a + n + 1], -1), np.stack([a, a + n + 1, a + 1], -1)])
    tex = np.random.default_rng(3).uniform(0.1, 0.9, (4, 4, 3)).astype(np.float32)
    props = mi.Properties()
    props["bsdf"] = mi.load_dict({"type": "diffuse", "reflectance": {
        "type": "bitmap", "bitmap": mi.Bitmap(tex), "filter_type": "bilinear"}})
    mesh = mi.Mesh("grid", n * n, len(F), props, has_vertex_normals=False, has_vertex_texcoords=True)
    prm = mi.traverse(mesh)
    prm["vertex_positions"] = mi.Float(P.astype(np.float32).ravel())
    prm["vertex_texcoords"] = mi.Float(np.stack([u.ravel(), v.ravel()], -1).astype(np.float32).ravel())
    prm["faces"] = mi.UInt32(F.astype(np.uint32).ravel())
    prm.update()
    cam = (0.3, -1.5, 2.5)
    scene = mi.load_dict({"type": "scene", "sensor": sensor(cam, (0, 0, 0), 32, 32),
                          "env": {"type": "envmap", "filename": ENV_BL5}, "grid": mesh})
    integ = shprt(shading="vertex", brdf_order=3)
    render(scene, integ)
    err, c = vertex_check(integ, scene, "grid", cam)
    assert err < 1e-4, err
    assert c[:, 0].max() / c[:, 0].min() > 2                        # the texture varies across vertices


# ------------------------------------------------------------------------- cost

def test_product_lanes_per_frame_equal_the_vertex_count_independent_of_spp(ico, monkeypatch):
    """Vertex mode evaluates one product lane per vertex per frame, whatever the spp
    and the number of passes; pixel mode one per camera hit. Within a render() call
    the colours are shared by all passes; the next call recomputes them unless
    nothing changed (same frame plan, same camera), when they are reused."""
    rec = LaneRecorder(monkeypatch)
    vertices = 2562 + 2601
    d = scene_dict(ico(4), w=32, h=24)
    for spp, wavefront in ((1, 0), (16, 0), (16, 32 * 24 * 4)):
        scene = mi.load_dict(d)
        integ = shprt(shading="vertex", max_wavefront=wavefront)
        render(scene, integ, spp=spp)
        calls = rec.take()
        assert integ.timings["passes"] == (4 if wavefront else 1)
        assert all(site == "vertex" for site, _, _ in calls)
        assert sum(w for _, _, w in calls) == vertices, (spp, calls)
        assert integ.timings["vertex_lanes"] == vertices
    # pixel mode: lanes grow with spp
    px = []
    for spp in (1, 16):
        render(mi.load_dict(d), shprt(shading="pixel"), spp=spp)
        px.append(sum(w for _, _, w in rec.take()))
    assert px[1] > 12 * px[0]

    # across render() calls: reused while nothing changed, recomputed after a change
    scene = mi.load_dict(d)
    integ = shprt(shading="vertex")
    first = render(scene, integ)
    rec.take()
    again = render(scene, integ)
    assert rec.take() == [] and integ.timings["vertex_reused"]
    np.testing.assert_array_equal(first, again)
    params = mi.traverse(scene)
    params["sensor.to_world"] = mi.ScalarTransform4f().look_at(origin=list(CAM_B), target=[0, 0, 0.8],
                                                               up=[0, 0, 1])
    params.update()
    render(scene, integ)
    assert sum(w for _, _, w in rec.take()) == vertices and not integ.timings["vertex_reused"]
    params["env.scale"] = 2.0
    params.update()
    brighter = render(scene, integ)
    # relit, same camera: the second frame in a row with these inputs keeps the
    # transfer and takes one dot per vertex instead of a product (shading.relit)
    assert rec.take() == [] and integ.vertex_frame.dots == vertices
    params["env.scale"] = 1.0
    params.update()
    np.testing.assert_allclose(brighter, 2 * render(scene, integ), rtol=1e-5, atol=1e-6)
    # without it, every relit frame is a product over the vertices
    integ = shprt(shading="vertex", relit_transfer=False)
    render(scene, integ)
    rec.take()
    params["env.scale"] = 2.0
    params.update()
    render(scene, integ)
    assert sum(w for _, _, w in rec.take()) == vertices and integ.vertex_frame.dots == 0


def test_analytic_shapes_still_shade_per_pixel(monkeypatch):
    """An analytic sphere (render-time visibility, occluded by the plane) on a
    mesh plane: in vertex mode the plane is shaded per vertex, the sphere per hit
    exactly as in pixel mode; on the flat plane both modes agree (V interpolates
    linearly and the diffuse lobe is the same at every point)."""
    rec = LaneRecorder(monkeypatch)
    d = scene_dict(None)
    d["orb"] = {"type": "sphere", "center": list(BALL_AT), "radius": BALL_R, "bsdf": DIFFUSE}
    scene = mi.load_dict(d)
    img, lanes = {}, {}
    for mode in ("pixel", "vertex"):
        integ = shprt(shading=mode)
        img[mode] = render(scene, integ)
        lanes[mode] = rec.take()
    sites = {e.name: e.site for e in integ.state.entries}
    assert sites == {"orb": "pixel", "plane": "vertex"}
    assert "per pixel (no per-vertex visibility): orb" in integ.last_summary
    sm = VV.shape_map(scene)
    np.testing.assert_allclose(img["vertex"][sm.shape("orb")], img["pixel"][sm.shape("orb")],
                               rtol=1e-5, atol=1e-7)
    plane = sm.interior & sm.shape("plane")
    np.testing.assert_allclose(img["vertex"][plane], img["pixel"][plane], rtol=1e-4, atol=1e-6)

    def orb_lanes(calls):
        return sum(w for _, names, w in calls if "orb" in names)
    assert orb_lanes(lanes["vertex"]) == orb_lanes(lanes["pixel"]) > 0
    assert sum(w for site, _, w in lanes["vertex"] if site == "vertex") == 2601


def test_two_sided_mesh_shades_the_side_facing_the_camera():
    """A plane seen from below: two-sided diffuse shades its lower side per vertex as
    pixel mode does; one-sided diffuse is black from below in both modes."""
    for bsdf, lit in (({"type": "twosided", "bsdf": GREY}, True), (GREY, False)):
        d = scene_dict(None, origin=(0.5, -3, -1.5), target=(0, 0, 0), w=32, h=24)
        d["plane"]["bsdf"] = bsdf
        scene = mi.load_dict(d)
        img = {m: render(scene, shprt(shading=m)) for m in ("pixel", "vertex")}
        mask = VV.shape_map(scene).interior
        assert mask.sum() > 100
        np.testing.assert_allclose(img["vertex"][mask], img["pixel"][mask], rtol=1e-4, atol=1e-6)
        assert (img["vertex"][mask].mean() > 0.05) == lit


def test_bsdf_gradients_flow_through_the_vertex_colours(ico):
    """mi.render with a gradient-enabled reflectance (primal under suspend_grad, then
    the backward re-render): the vertex colours are recomputed with AD, not reused
    from the primal pass, and the gradient matches pixel mode's."""
    grads = {}
    for mode in ("pixel", "vertex"):
        scene = mi.load_dict(scene_dict(ico(3), w=24, h=18))
        params = mi.traverse(scene)
        key = "plane.bsdf.reflectance.value"
        dr.enable_grad(params[key])
        params.update()
        img = mi.render(scene, params, integrator=shprt(shading=mode), spp=1)
        dr.backward(dr.mean(img.array))
        grads[mode] = np.array(dr.grad(params[key])).reshape(-1)
    assert np.all(grads["vertex"] > 0)
    np.testing.assert_allclose(grads["vertex"], grads["pixel"], rtol=1e-3)


def test_bogus_shading_is_refused_naming_the_property():
    with pytest.raises(Exception) as ex:
        mi.load_dict({"type": "shprt", "max_depth": 2, "shading": "bogus"})
    assert "shading" in str(ex.value) and "pixel" in str(ex.value) and "vertex" in str(ex.value)
