"""Procedural scenes: meshes, env maps (direction convention), XML scenes."""
import hashlib
import math

import numpy as np
import pytest

import mi_shprod  # noqa: F401  (libLLVM selection before drjit/mitsuba)
from mi_shprod.scenegen import (ASSETS_DIR, BANDLIMITED_PRESETS, SCENE_FILES, SCENES_DIR,
                                generate_all)
from mi_shprod.scenegen import envmaps as E
from mi_shprod.scenegen import meshes as M
from mi_shprod.scenegen import teapot_data
from mi_shprod.sh import eval_sh

MAX_ASSET_BYTES = 5 * 1024 * 1024


@pytest.fixture(scope="module")
def mi():
    mitsuba = pytest.importorskip("mitsuba")
    try:
        mitsuba.set_variant("llvm_ad_rgb")
    except Exception as exc:  # pragma: no cover
        pytest.skip(f"llvm_ad_rgb unavailable: {exc}")
    return mitsuba


def _random_dirs(n, seed=0):
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _eval_emitter(mi, emitter, d):
    import drjit as dr
    si = dr.zeros(mi.SurfaceInteraction3f, len(d))
    si.wi = mi.Vector3f(-np.ascontiguousarray(d.T, dtype=np.float32))
    return np.array(emitter.eval(si)).T.astype(np.float64)


def _load_envmap(mi, name):
    return mi.load_dict({"type": "envmap", "filename": str(ASSETS_DIR / f"{name}.exr")})


# --------------------------------------------------------------------------- #
# Assets
# --------------------------------------------------------------------------- #
def _assert_same_numbers(fa, fb):
    import mitsuba as mi
    suffix = fa.suffix
    if suffix == ".npy":
        np.testing.assert_allclose(np.load(fa), np.load(fb), rtol=1e-9, atol=1e-12)
    elif suffix == ".exr":
        a = np.array(mi.Bitmap(str(fa)), copy=True)
        b = np.array(mi.Bitmap(str(fb)), copy=True)
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    elif suffix == ".ply":
        ma = mi.load_dict({"type": "ply", "filename": str(fa)})
        mb = mi.load_dict({"type": "ply", "filename": str(fb)})
        pa, pb = (np.array(mi.traverse(m)["vertex_positions"]) for m in (ma, mb))
        np.testing.assert_allclose(pa, pb, rtol=1e-5, atol=1e-6)
        fa_, fb_ = (np.array(mi.traverse(m)["faces"]) for m in (ma, mb))
        np.testing.assert_array_equal(fa_, fb_)
    elif suffix == ".json":
        import json
        ja, jb = json.loads(fa.read_text()), json.loads(fb.read_text())
        assert ja.get("meshes") == jb.get("meshes")
    else:
        raise AssertionError(f"{fa.name} differs from a fresh regeneration")


def test_assets_regenerate_identically(tmp_path):
    """`python -m mi_shprod.scenegen` output == the committed assets (byte for byte)."""
    manifest = generate_all(tmp_path, verbose=False)
    produced = sorted(p.name for p in tmp_path.iterdir())
    committed = sorted(p.name for p in ASSETS_DIR.iterdir() if p.is_file())
    assert produced == committed
    for name in produced:
        a = hashlib.sha256((tmp_path / name).read_bytes()).hexdigest()
        b = hashlib.sha256((ASSETS_DIR / name).read_bytes()).hexdigest()
        if a != b:  # another numpy/BLAS may round differently: compare numbers
            _assert_same_numbers(tmp_path / name, ASSETS_DIR / name)
    total = sum((ASSETS_DIR / n).stat().st_size for n in committed)
    assert total < MAX_ASSET_BYTES
    assert 2000 <= manifest["meshes"]["teapot"]["vertices"] <= 6000
    assert 2000 <= manifest["meshes"]["plane"]["vertices"] <= 4000


# --------------------------------------------------------------------------- #
# Meshes
# --------------------------------------------------------------------------- #
def _check_oriented_manifold(v, f, n):
    # every edge used at most twice, and twice only in opposite directions
    de = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]).astype(np.int64)
    _, cnt = np.unique(de, axis=0, return_counts=True)
    assert cnt.max() == 1, "an edge is traversed twice in the same direction"
    ue = np.sort(de, axis=1)
    _, cnt = np.unique(ue, axis=0, return_counts=True)
    assert cnt.max() <= 2, "non-manifold edge"
    assert M.signed_volume(v, f) > 0
    fn = M.face_normals(v, f)
    assert np.all(np.isfinite(fn)) and np.all(np.linalg.norm(fn, axis=1) > 0.99)
    dots = np.einsum("fkc,fc->fk", n[f], fn)
    assert dots.min() > 0.5, f"vertex normal disagrees with a face normal (min dot {dots.min()})"
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)


def _body_radius(z):
    """Radius of the (rotationally symmetric) teapot body at height z."""
    P = teapot_data.CONTROL_POINTS
    t = np.linspace(0, 1, 2001)
    B = M._bernstein(t)
    zs, rs = [], []
    for row in (teapot_data.PATCHES0[4][:, 0], teapot_data.PATCHES0[8][:, 0]):
        prof = P[row]                                  # profile in the xz plane (y = 0)
        zs.append(B @ prof[:, 2])
        rs.append(B @ prof[:, 0])
    zs, rs = np.concatenate(zs), np.concatenate(rs)
    order = np.argsort(zs)
    return np.interp(z, zs[order], rs[order])


def test_teapot_closed_and_outward():
    v, f, n = M.teapot(res=12)
    assert 2000 <= len(v) <= 6000
    _check_oriented_manifold(v, f, n)
    # documented openings only: spout base + both handle ends (24 vertices each),
    # each lying inside (or flush with) the body surface
    loops = M.boundary_loops(f)
    assert sorted(len(lp) for lp in loops) == [24, 24, 24]
    for lp in loops:
        p = v[lp]
        r = np.hypot(p[:, 0], p[:, 1])
        assert np.all(r <= _body_radius(p[:, 2]) + 0.02), "an opening is outside the body"
        assert np.all((p[:, 2] > 0.5) & (p[:, 2] < 2.3))
    # close to the pot: bbox of the classic data
    assert np.allclose(v.min(0), [-3.0, -2.0, 0.0], atol=0.02)
    assert v[:, 2].max() == pytest.approx(3.15, abs=1e-6)
    # lid gap and spout tip are closed: no boundary at z = 2.4
    assert not any(np.all(np.abs(v[lp, 2] - 2.4) < 1e-6) for lp in loops)


def test_teapot_data_shape():
    assert teapot_data.PATCHES0.shape == (32, 4, 4)
    assert teapot_data.CONTROL_POINTS.shape == (306, 3)
    assert teapot_data.PATCHES0.min() == 0 and teapot_data.PATCHES0.max() == 305


def test_teapot_ply_matches_generator(mi):
    v, f, n = M.teapot(res=12)
    shape = mi.load_dict({"type": "ply", "filename": str(ASSETS_DIR / "teapot.ply")})
    params = mi.traverse(shape)
    pv = np.array(params["vertex_positions"]).reshape(-1, 3)
    pf = np.array(params["faces"]).reshape(-1, 3)
    pn = np.array(params["vertex_normals"]).reshape(-1, 3)
    assert shape.vertex_count() == len(v) and shape.face_count() == len(f)
    assert np.allclose(pv, v, atol=1e-6) and np.array_equal(pf, f)
    assert np.allclose(pn, n, atol=1e-6)


@pytest.mark.parametrize("name", ["sphere", "torus", "plane", "teapot"])
def test_mesh_assets_load(mi, name):
    path = ASSETS_DIR / f"{name}.ply"
    v, f, n = M.read_ply(path)
    shape = mi.load_dict({"type": "ply", "filename": str(path)})
    assert shape.vertex_count() == len(v) and shape.face_count() == len(f)
    assert shape.has_vertex_normals()
    pv = np.array(mi.traverse(shape)["vertex_positions"]).reshape(-1, 3)
    assert np.array_equal(pv.astype(np.float32), v.astype(np.float32))


def test_closed_primitives():
    v, f, n = M.icosphere(3)
    assert len(v) == 642 and len(f) == 1280
    _check_oriented_manifold(v, f, n)
    assert M.boundary_loops(f) == []
    assert M.signed_volume(v, f) == pytest.approx(4 / 3 * math.pi, rel=0.02)
    v, f, n = M.torus(1.0, 0.35, 48, 24)
    _check_oriented_manifold(v, f, n)
    assert M.boundary_loops(f) == []
    assert M.signed_volume(v, f) == pytest.approx(2 * math.pi ** 2 * 0.35 ** 2, rel=0.02)


def test_ground_plane():
    v, f, n = M.ground_plane(size=2.0, n=51, grading=0.4)
    assert len(v) == 2601 and len(f) == 5000
    assert np.all(M.face_normals(v, f)[:, 2] > 0.999) and np.all(n[:, 2] == 1.0)
    assert np.allclose([v[:, 0].min(), v[:, 0].max()], [-1, 1])
    xs = np.unique(v[:, 0])
    d = np.diff(xs)
    assert d[len(d) // 2] < 0.5 * d[0]        # denser towards the centre
    assert len(M.boundary_loops(f)) == 1


def test_ply_roundtrip(tmp_path):
    v, f, n = M.torus(1.0, 0.3, 12, 8)
    p = tmp_path / "t.ply"
    M.write_ply(p, v, f, n)
    v2, f2, n2 = M.read_ply(p)
    assert np.allclose(v, v2, atol=1e-6) and np.array_equal(f, f2) and np.allclose(n, n2, atol=1e-6)
    assert p.read_bytes().startswith(b"ply\nformat binary_little_endian 1.0\n")


# --------------------------------------------------------------------------- #
# Environment maps: the direction convention
# --------------------------------------------------------------------------- #
def test_envmap_data_layout(mi):
    H, W = 6, 8
    img = np.zeros((H, W, 3), np.float32)
    img[..., 0] = np.arange(H)[:, None]
    img[..., 1] = np.arange(W)[None, :]
    em = mi.load_dict({"type": "envmap", "bitmap": mi.Bitmap(img)})
    data = np.array(mi.traverse(em)["data"])
    assert data.shape == (H, W + 2, 3)
    assert np.array_equal(data[:, 1:W + 1], img)          # same rows, bitmap cols 1..W
    assert np.array_equal(data[:, 0], img[:, W - 1]) and np.array_equal(data[:, W + 1], img[:, 0])


def test_envmap_pixel_centres_exact(mi):
    """emitter.eval at envmap_world_dirs(pixel) returns that pixel's value."""
    img = E.read_exr(ASSETS_DIR / "env_bl5.exr")
    H, W = img.shape[:2]
    d = E.envmap_world_dirs(H, W).reshape(-1, 3)
    val = _eval_emitter(mi, _load_envmap(mi, "env_bl5"), d)
    assert np.allclose(val, img.reshape(-1, 3), rtol=1e-4, atol=1e-5)
    # and the replica of the bilinear lookup agrees everywhere
    dr_ = _random_dirs(20000, 1)
    val = _eval_emitter(mi, _load_envmap(mi, "env_bl5"), dr_)
    assert np.allclose(val, E.envmap_lookup(img, dr_), rtol=1e-4, atol=1e-5)


def test_envmap_world_convention_axes(mi, tmp_path):
    """f = 1 + 0.5 x + 0.3 y + 0.2 z written through SH: z-up world, no frame change."""
    c = np.zeros((3, 4))
    c[:, 0] = math.sqrt(4 * math.pi)                       # 1
    k = math.sqrt(4 * math.pi / 3)                         # y_1^m = c·(y, z, x)
    c[:, 1], c[:, 2], c[:, 3] = 0.3 * k, 0.2 * k, 0.5 * k
    img = E.bandlimited_envmap(c, 64, 128)
    path = tmp_path / "axes.exr"
    E.write_exr(path, img)
    em = mi.load_dict({"type": "envmap", "filename": str(path)})
    axes = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    val = _eval_emitter(mi, em, axes)[:, 0]
    assert np.allclose(val, [1.5, 0.5, 1.3, 0.7, 1.2, 0.8], atol=2e-3)


def test_envmap_helpers_with_to_world(mi, tmp_path):
    """With a rotated emitter the helpers still give world-convention SH maps."""
    c = np.load(ASSETS_DIR / "env_bl5_sh.npy")
    T = mi.ScalarTransform4f().rotate([1, 0, 0], 90).rotate([0, 0, 1], 30)
    img = E.bandlimited_envmap(c, 128, 256, to_world=T)
    path = tmp_path / "rot.exr"
    E.write_exr(path, img)
    em = mi.load_dict({"type": "envmap", "filename": str(path), "to_world": T})
    d = _random_dirs(20000, 5)
    val = _eval_emitter(mi, em, d)
    assert np.allclose(val, E.envmap_lookup(img, d, to_world=T), rtol=1e-4, atol=1e-5)
    ref = E.reconstruct_sh(c, d)
    assert np.abs(val - ref).max() / ref.max() < 1.5e-3


@pytest.mark.parametrize("name", sorted(BANDLIMITED_PRESETS))
def test_bandlimited_envmap_matches_sh(mi, name):
    order = BANDLIMITED_PRESETS[name][0]
    c = np.load(ASSETS_DIR / f"{name}_sh.npy")
    assert c.shape == (3, order * order)
    img = E.read_exr(ASSETS_DIR / f"{name}.exr")
    # pixels are exact SH reconstructions at the pixel's world direction
    H, W = img.shape[:2]
    ref_px = eval_sh(order, E.envmap_world_dirs(H, W)) @ c.T
    assert np.allclose(img, ref_px, rtol=1e-6, atol=1e-6)
    # non-negative everywhere (dense check on the SH function itself)
    dense = E.reconstruct_sh(c, _random_dirs(200000, 2))
    assert dense.min() > 0
    # Mitsuba's emitter at random world directions ~ Σ c_i y_i(d)
    d = _random_dirs(50000, 3)
    val = _eval_emitter(mi, _load_envmap(mi, name), d)
    ref = E.reconstruct_sh(c, d)
    err = np.abs(val - ref).max() / ref.max()
    assert err < 1.5e-3, f"{name}: max |eval - SH| / max = {err:.2e}"


def test_sky_envmap(mi):
    img = E.read_exr(ASSETS_DIR / "env_sky.exr")
    assert img.shape == (256, 512, 3) and np.all(np.isfinite(img)) and img.min() > 0
    H, W = img.shape[:2]
    dirs = E.envmap_world_dirs(H, W)
    j, i = np.unravel_index(np.argmax(img[..., 0]), (H, W))
    e, a = math.radians(E.SUN_ELEV), math.radians(E.SUN_AZIM)
    sun = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
    assert dirs[j, i] @ sun > math.cos(math.radians(2.5))
    assert img.max() > 100                                 # HDR sun
    sky = img[dirs[..., 2] > 0.3].mean()
    ground = img[dirs[..., 2] < -0.3].mean()
    assert sky > 2 * ground
    val = _eval_emitter(mi, _load_envmap(mi, "env_sky"), sun[None])
    assert val.min() > 100


# --------------------------------------------------------------------------- #
# Scenes
# --------------------------------------------------------------------------- #
EXPECTED_IDS = {
    "scene_a_diffuse.xml": {"teapot", "torus", "plane"},
    "scene_a_sky.xml": {"teapot", "torus", "plane"},
    "scene_b_glossy.xml": {"teapot", "sphere", "plane"},
    "scene_c_spheres.xml": {"sphere_3", "sphere_5", "sphere_9", "plane"},
}


def test_scene_list():
    assert set(SCENE_FILES) == set(EXPECTED_IDS)
    for name in SCENE_FILES:
        text = (SCENES_DIR / name).read_text()
        assert '<integrator type="$integrator"/>' in text
        assert '<default name="integrator" value="shprt"/>' in text
        assert '<rfilter type="box"/>' in text and 'type="envmap"' in text
        for bad in ('"dielectric"', '"conductor"', '"thindielectric"'):
            assert bad not in text


@pytest.mark.parametrize("name", SCENE_FILES)
def test_scene_loads_and_renders(mi, name):
    scene = mi.load_file(str(SCENES_DIR / name), integrator="path", spp=4, resx=32, resy=24)
    assert {s.id() for s in scene.shapes()} == EXPECTED_IDS[name]
    assert any(e.is_environment() for e in scene.emitters())
    img = np.array(mi.render(scene, seed=0))
    assert img.shape == (24, 32, 3)
    assert np.all(np.isfinite(img)) and img.min() >= 0
    assert 0.05 < img.mean() < 5.0
