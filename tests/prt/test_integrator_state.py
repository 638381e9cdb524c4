"""shprt across frames and runs: the disk cache, change detection (O(1) per frame,
only the changed part redone), gradients, shaded sides, ringing, bounded memory.

Each test reproduces a defect that once gave a silently wrong image."""
import json
import logging
import os
import subprocess
import sys

import numpy as np
import pytest

import mi_shprod  # noqa: F401  (registers 'shprt')
import drjit as dr
import mitsuba as mi

from mi_shprod.prt import integrator as IG  # noqa: F401
from mi_shprod.prt.plan import frame as PC
from mi_shprod.prt.lighting import projection as LG

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
ASSETS = os.path.join(ROOT, "scenes", "assets")
SPHERE_PLY = os.path.join(ASSETS, "sphere.ply")
PLANE_PLY = os.path.join(ASSETS, "plane.ply")
pytestmark = [pytest.mark.usefixtures("mi_variant"),
              pytest.mark.skipif(not os.path.isfile(SPHERE_PLY), reason="scene assets not generated")]
def T():
    return mi.ScalarTransform4f()


def sensor(w=32, h=24, spp=1, origin=(0, -4, 2.0), target=(0, 0, 0.5), rfilter="box"):
    return {"type": "perspective", "fov": 45,
            "to_world": T().look_at(origin=list(origin), target=list(target), up=[0, 0, 1]),
            "sampler": {"type": "independent", "sample_count": spp},
            "film": {"type": "hdrfilm", "width": w, "height": h, "rfilter": {"type": rfilter}}}


def env_image(seed=0, H=16, W=32):
    rng = np.random.default_rng(seed)
    img = (0.5 + rng.random((H, W, 3))).astype(np.float32)
    img[: H // 3] *= 3.0
    return img


def scene_dict(floor_kind="rectangle", ball_bsdf=None, env=None, **extra):
    d = {"type": "scene", "sensor": sensor(),
         "env": {"type": "envmap", "bitmap": mi.Bitmap(env_image() if env is None else env)},
         "ball": {"type": "ply", "filename": SPHERE_PLY,
                  "to_world": T().translate([0, 0, 0.8]).scale(0.5),
                  "bsdf": ball_bsdf or {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.4, 0.3]}}}}
    if floor_kind == "rectangle":
        d["floor"] = {"type": "rectangle", "to_world": T().scale(3),
                      "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.6, 0.6]}}}
    elif floor_kind == "mesh":
        d["floor"] = {"type": "ply", "filename": PLANE_PLY, "to_world": T().scale(3),
                      "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.6, 0.6]}}}
    d.update(extra)
    return d


def shprt(**props):
    return mi.load_dict({"type": "shprt", "max_depth": 2, "progress": False, "visibility_samples": 256,
                         "pixel_visibility_samples": 256, **props})


def render(scene, integ, spp=1, seed=0):
    return np.array(mi.render(scene, integrator=integ, spp=spp, seed=seed))


def vis_orders(integ):
    return {e.name: (e.vis.mode, e.vis.order) for e in integ.state.entries}


def rel_mse(a, b):
    return float(np.sum((a - b) ** 2) / np.sum(b ** 2))


def path_reference(scene, spp=256):
    return render(scene, mi.load_dict({"type": "path", "max_depth": 2}), spp=spp, seed=7)


# ------------------------------------------------------------------------- the disk cache

@pytest.mark.parametrize("grid", [0, 64])         # render-time rays / the floor's (u, v) grid
@pytest.mark.parametrize("explicit", [12, 4])     # 12 = max_order: the order an auto run projects at
def test_explicit_then_auto_on_a_shared_cache_matches_a_cold_cache(tmp_path, explicit, grid):
    """An explicit visibility_order run must not leave entries that a later 'auto'
    run of the same scene reads (they hold no probe coefficients): the auto orders and
    the image must be those of a cold cache."""
    scene = mi.load_dict(scene_dict("rectangle"))
    cold = shprt(cache_dir=str(tmp_path / "cold"), analytic_grid=grid)
    img_cold = render(scene, cold)
    want = vis_orders(cold)
    # the ball shadows the floor
    assert want["floor"][0] == ("uvgrid" if grid else "pixel") and want["floor"][1] > 1
    shared = str(tmp_path / "shared")
    render(scene, shprt(cache_dir=shared, visibility_order=explicit, analytic_grid=grid))
    warm = shprt(cache_dir=shared, analytic_grid=grid)
    img = render(scene, warm)
    assert vis_orders(warm) == want
    np.testing.assert_allclose(img, img_cold, rtol=1e-6, atol=1e-7)


def _entries(d):
    return sorted(p for p in d.rglob("*.npz"))


@pytest.mark.parametrize("damage", ["truncated", "random bytes", "wrong shape", "nan", "wrong meta"])
def test_damaged_cache_entries_are_recomputed_with_a_note(tmp_path, caplog, damage):
    scene = mi.load_dict(scene_dict("mesh"))
    props = dict(cache_dir=str(tmp_path), visibility_order=5, light_order=4)
    ref = render(scene, shprt(**props))
    files = _entries(tmp_path)
    assert files
    for p in files:
        raw = p.read_bytes()
        with np.load(p) as z:
            meta = json.loads(str(z["__meta__"]))
            coeffs = z["coeffs"]
        if damage == "truncated":
            p.write_bytes(raw[: len(raw) // 2])
        elif damage == "random bytes":
            p.write_bytes(np.random.default_rng(0).bytes(len(raw)))
        else:
            if damage == "wrong shape":
                coeffs = np.zeros((3, coeffs.shape[1]), np.float32)
            elif damage == "nan":
                coeffs = np.full_like(coeffs, np.nan)
            else:
                meta["order"] = meta["order"] + 1
            with open(p, "wb") as f:
                np.savez(f, __meta__=np.array(json.dumps(meta)), coeffs=coeffs)
    integ = shprt(**props)
    with caplog.at_level(logging.WARNING, logger="mi_shprod"):
        img = render(scene, integ)
    if damage == "nan" or damage == "wrong shape":
        # only entries that held coefficients are damaged by these
        assert any("invalid" in r.getMessage() for r in caplog.records)
    else:
        assert sum("invalid" in r.getMessage() for r in caplog.records) >= len(files)
    assert not any(e.vis.cached for e in integ.state.entries if e.vis.mode == "vertex")
    np.testing.assert_allclose(img, ref, rtol=1e-6, atol=1e-7)
    # and the entries were overwritten with valid ones: a third run hits them all
    again = shprt(**props)
    np.testing.assert_allclose(render(scene, again), ref, rtol=1e-6, atol=1e-7)
    assert all(e.vis.cached for e in again.state.entries)


def test_unusable_cache_directory_falls_back_with_a_warning(tmp_path, caplog):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    scene = mi.load_dict(scene_dict("mesh"))
    with caplog.at_level(logging.WARNING, logger="mi_shprod"):
        img = render(scene, shprt(cache_dir=str(blocker / "cache"), visibility_order=3, light_order=3))
    assert np.all(np.isfinite(img)) and img.max() > 0
    assert any("without the disk cache" in r.getMessage() for r in caplog.records)


# ------------------------------------------------------------------------- change detection

class _Counter:
    def __init__(self, fn):
        self.fn, self.calls = fn, 0

    def __call__(self, *a, **k):
        self.calls += 1
        return self.fn(*a, **k)


@pytest.fixture
def counters(monkeypatch):
    c = {"lighting": _Counter(LG.project_lighting), "geometry": _Counter(PC.geometry_hashes),
         "brdf": _Counter(PC._brdf.classify)}
    monkeypatch.setattr(PC._lighting, "project_lighting", c["lighting"])
    monkeypatch.setattr(PC, "geometry_hashes", c["geometry"])
    monkeypatch.setattr(PC._brdf, "classify", c["brdf"])
    return c


def _calls(c):
    return {k: v.calls for k, v in c.items()}


def _fresh(scene, **props):
    return render(scene, shprt(cache=False, **props))


def test_warm_frames_hash_nothing_and_each_change_redoes_only_its_part(counters):
    props = dict(light_order=4, visibility_order=4)
    scene = mi.load_dict(scene_dict("mesh", ball_bsdf={"type": "roughconductor", "alpha": 0.6}))
    integ = shprt(cache=False, **props)
    render(scene, integ)
    first = integ.state
    base = _calls(counters)
    assert base == {"lighting": 1, "geometry": 1, "brdf": 2}
    for _ in range(3):                                   # warm frames: nothing recomputed or hashed
        render(scene, integ)
    assert integ.state is first and _calls(counters) == base

    params = mi.traverse(scene)
    steps = [
        ("env.data", lambda: mi.TensorXf(np.ascontiguousarray(np.array(params["env.data"])[::-1])),
         {"lighting": 1}),
        # a rotation or a new scale is relit from the previous projection (no projection)
        ("env.to_world", lambda: mi.Transform4f().rotate([0, 0, 1], 40) @ params["env.to_world"], {}),
        ("env.scale", lambda: 2.5, {}),
        ("ball.bsdf.alpha.value", lambda: 0.1, {"brdf": 1}),
        ("ball.vertex_positions", lambda: params["ball.vertex_positions"] + 0.15, {"geometry": 1}),
    ]
    for key, value, delta in steps:
        before = _calls(counters)
        params[key] = value()
        params.update()
        img = render(scene, integ)
        got = {k: _calls(counters)[k] - before[k] for k in before}
        assert got == {k: delta.get(k, 0) for k in before}, (key, got)
        fresh = _fresh(scene, **props)
        np.testing.assert_allclose(img, fresh, rtol=2e-5, atol=2e-6, err_msg=key)


def test_bsdf_changes_through_traverse_update_order_lobe_and_colour():
    """A rough conductor made sharper (alpha 0.6 -> 0.1) must get the auto BRDF order
    and lobe width of a fresh integrator, and a grey one made red must stop sharing
    one product for all channels."""
    scene = mi.load_dict(scene_dict("mesh", ball_bsdf={
        "type": "roughconductor", "alpha": 0.6, "material": "none",
        "specular_reflectance": {"type": "rgb", "value": [0.8, 0.8, 0.8]}}))
    integ = shprt(cache=False, light_order=5, visibility_order=3)
    render(scene, integ)
    ball = lambda i: next(e for e in i.state.entries if e.name == "ball")  # noqa: E731
    n0, k0 = ball(integ).brdf_order_raw, ball(integ).kappa
    assert ball(integ).brdf.gray
    params = mi.traverse(scene)
    params["ball.bsdf.alpha.value"] = 0.1
    params["ball.bsdf.specular_reflectance.value"] = mi.Color3f(0.9, 0.2, 0.2)
    params.update()
    img = render(scene, integ)
    fresh = shprt(cache=False, light_order=5, visibility_order=3)
    ref = render(scene, fresh)
    assert ball(integ).brdf_order_raw == ball(fresh).brdf_order_raw > n0
    assert ball(integ).kappa == ball(fresh).kappa != k0
    assert not ball(integ).brdf.gray
    np.testing.assert_allclose(img, ref, rtol=2e-5, atol=2e-6)


def test_gradient_enabled_lighting_renders_the_same_image():
    """Lighting with gradients enabled (tests/prt/test_light_gradients.py checks the
    gradients themselves) changes nothing in the image of a render."""
    scene = mi.load_dict(scene_dict("mesh"))
    integ = shprt(cache=False, light_order=3, visibility_order=3, sun_threshold=0)
    ref = render(scene, integ)
    params = mi.traverse(scene)
    x = mi.TensorXf(params["env.data"])
    dr.enable_grad(x)
    params["env.data"] = x
    params.update()
    np.testing.assert_array_equal(render(scene, integ), ref)


def test_diffuse_reflectance_still_receives_gradients():
    scene = mi.load_dict(scene_dict("mesh"))
    integ = shprt(cache=False, light_order=3, visibility_order=3)
    params = mi.traverse(scene)
    key = "floor.bsdf.reflectance.value"
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params, integrator=integ, spp=1)
    dr.backward(dr.mean(img.array))
    g = np.array(dr.grad(params[key]))
    assert np.all(np.isfinite(g)) and np.all(g > 0)
    # finite differences on the red channel
    dr.disable_grad(params[key])
    base = np.array(params[key])

    def mean_at(v):
        params[key] = mi.Color3f(*v)
        params.update()
        return float(np.mean(render(scene, integ)))
    h = 0.05
    up, dn = base.copy(), base.copy()
    up[0] += h
    dn[0] -= h
    fd = (mean_at(up) - mean_at(dn)) / (2 * h)
    assert abs(g.reshape(-1)[0] - fd) < 0.02 * abs(fd)


# ------------------------------------------------------------------------- ringing

def _sun_env():
    from mi_shprod.scenegen.envmaps import sky_envmap
    return sky_envmap(64, 128, sun_radius_deg=3.0).astype(np.float32)


def test_sharp_sun_warns_and_radiance_is_clamped_at_zero(caplog):
    scene = mi.load_dict(scene_dict("mesh", env=_sun_env(),
                                    ball_bsdf={"type": "roughconductor", "alpha": 0.05}))
    # the sun in SH (it rings) and the ball's lobe in SH too (sampled, it could not go negative)
    common = dict(cache=False, visibility_order=4, max_order=8, sun_threshold=0, lobe_sampling="never")
    with caplog.at_level(logging.WARNING, logger="mi_shprod"):
        integ = shprt(**common)
        img = render(scene, integ)
    assert "WARNING" in integ.last_summary and "captures" in integ.last_summary
    assert any("captures" in r.getMessage() for r in caplog.records)
    assert img.min() >= 0.0
    raw = render(scene, shprt(clamp_negative=False, **common))
    neg = float(np.mean(raw < 0))
    assert neg > 0.0                                           # ringing gives negatives without the clamp
    np.testing.assert_allclose(img, np.maximum(raw, 0.0), rtol=1e-6, atol=1e-7)
    hann = render(scene, shprt(clamp_negative=False, light_window="hann", **common))
    assert float(np.mean(hann < 0)) < neg
    assert "hann" in shprt(light_window="hann", **common).config.light_window


def test_light_window_factors():
    n = 9
    for kind in ("hann", "lanczos"):
        s = LG.band_window(kind, n)
        assert s[0] == 1.0 and np.all(np.diff(s) < 0) and 0 < s[-1] < 0.25
    np.testing.assert_array_equal(LG.band_window("none", n), np.ones(n))
    with pytest.raises(Exception, match="light_window"):
        shprt(light_window="blackman")


# ------------------------------------------------------------------------- bounded memory

def test_render_is_split_into_passes_with_the_same_estimate():
    scene = mi.load_dict({"type": "scene", "sensor": sensor(16, 12, origin=(0, -3, 0), target=(0, 0, 0)),
                          "env": {"type": "constant"},
                          "ball": {"type": "sphere", "to_world": T().scale(2.0)}})
    one = shprt(cache=False, max_wavefront=0)
    many = shprt(cache=False, max_wavefront=16 * 12 * 3)           # 3 spp per pass
    a = render(scene, one, spp=16)
    b = render(scene, many, spp=16)
    assert one.timings["passes"] == 1 and many.timings["passes"] == 6
    # the ball covers the whole film and the constant lighting makes shading exact
    np.testing.assert_allclose(b, a, rtol=1e-5)


_MEM_SCRIPT = r"""
import sys
import mi_shprod, mitsuba as mi, drjit as dr, numpy as np
mi.set_variant('llvm_ad_rgb')
spp, wave = int(sys.argv[1]), int(sys.argv[2])
def T():
    return mi.ScalarTransform4f()
scene = mi.load_dict({'type': 'scene',
    'sensor': {'type': 'perspective', 'to_world': T().look_at(origin=[0, -3, 0], target=[0, 0, 0], up=[0, 0, 1]),
               'film': {'type': 'hdrfilm', 'width': 128, 'height': 128}},
    'env': {'type': 'constant'}, 'ball': {'type': 'sphere'}})
integ = mi.load_dict({'type': 'shprt', 'cache': False, 'max_wavefront': wave})
img = mi.render(scene, integrator=integ, spp=spp)
dr.eval(img)
# VmHWM: peak RSS of this process image (ru_maxrss would include the forking parent's)
hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM')][0]
print('RSS_MB', int(hwm.split()[1]) / 1024.0)
"""


def _peak_mb(spp, wave):
    r = subprocess.run([sys.executable, "-c", _MEM_SCRIPT, str(spp), str(wave)], capture_output=True,
                       text=True, timeout=300, env=dict(os.environ, PYTHONPATH=ROOT))
    assert r.returncode == 0, r.stderr
    return float(r.stdout.split("RSS_MB")[-1])


@pytest.mark.slow
@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="needs Linux /proc for peak RSS")
def test_peak_memory_stays_bounded_as_spp_grows():
    wave = 1 << 16
    small = _peak_mb(8, wave)
    large = _peak_mb(256, wave)                  # 32x the samples, same wavefront
    unbounded = _peak_mb(256, 0)                 # one pass: what the split avoids
    # 128x128x256 = 4.2M samples; one pass holds ~100+ B per sample
    assert unbounded > small + 250, (small, unbounded)
    assert large < small + 100, (small, large)


# ------------------------------------------------------------------------- shaded sides

def _knot_ply(tmp_path, inward=False):
    from mi_shprod.scenegen.meshes import torus_knot, write_ply
    v, f, n = torus_knot(n_seg=96, n_ring=10)
    if inward:                                  # a scan whose faces wind inward
        f = f[:, ::-1]
    path = tmp_path / ("knot_in.ply" if inward else "knot.ply")
    write_ply(str(path), v, f, -n if inward else n)
    return str(path)


def _knot_scene(ply, flip=False):
    return mi.load_dict(scene_dict("mesh", ball={"type": "ply", "filename": ply, "flip_normals": flip,
                                                 "to_world": T().translate([0, 0, 0.9]).scale(0.6),
                                                 "bsdf": {"type": "diffuse"}}))


def test_flip_normals_mesh_renders_like_the_rewound_mesh_and_keys_its_own_cache(tmp_path):
    props = dict(light_order=4, visibility_order=6, cache_dir=str(tmp_path / "c"))
    ref_integ = shprt(**props)
    ref = render(_knot_scene(_knot_ply(tmp_path)), ref_integ, spp=2)
    want = next(e for e in ref_integ.state.entries if e.name == "ball").vis.occluded_fraction
    inward = _knot_ply(tmp_path, inward=True)
    # the same file without and with flip_normals share the cache directory:
    # the flipped one must not read the other's entry
    render(_knot_scene(inward, flip=False), shprt(**props), spp=2)
    flipped = shprt(**props)
    img = render(_knot_scene(inward, flip=True), flipped, spp=2)
    assert not any(e.vis.cached for e in flipped.state.entries if e.name == "ball")
    knot = next(e for e in flipped.state.entries if e.name == "ball")
    assert knot.vis.mode == "vertex" and want > 0.1                     # the knot shadows itself
    assert abs(knot.vis.occluded_fraction - want) < 1e-3 * want         # ... and flipped, just as much
    np.testing.assert_allclose(img, ref, rtol=2e-3, atol=2e-4 * ref.max())


@pytest.mark.parametrize("grid", [0, 64])         # render-time rays / the floor's (u, v) grid
@pytest.mark.parametrize("case", ["floor facing down", "seen from below"])
def test_two_sided_receivers_are_shadowed_on_the_side_that_is_shaded(case, grid):
    two = {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6] * 3}}}
    if case == "floor facing down":     # geometric normal -z, camera and ball above
        floor = {"type": "rectangle", "to_world": T().rotate([1, 0, 0], 180).scale(3), "bsdf": two}
        d = scene_dict(None, floor=floor)
    else:                               # camera below the floor, occluder below it too
        floor = {"type": "rectangle", "to_world": T().scale(3), "bsdf": two}
        d = scene_dict(None, floor=floor, sensor=sensor(origin=(0, -4, -2.0), target=(0, 0, -0.5)))
        d["ball"]["to_world"] = T().translate([0, 0, -0.8]).scale(0.5)
    scene = mi.load_dict(d)
    integ = shprt(cache=False, light_order=5, visibility_order=8, pixel_visibility_samples=1024,
                  analytic_grid=grid)
    img = render(scene, integ, spp=8)
    st = {e.name: e for e in integ.state.entries}
    assert st["floor"].vis.mode == ("uvgrid" if grid else "pixel")     # not "unoccluded (V=1)"
    ref = path_reference(scene, spp=512)
    from mi_shprod.validation import shape_map
    m = shape_map(scene).shape("floor")
    err = rel_mse(img[m], ref[m])
    # the missing shadow measured 2.6e-2 (and 1.155x path in the shadow); what is
    # left is the reference's noise at 512 spp and per-pixel sampling (~5e-4)
    assert err < 3e-3, err


def test_cache_hits_when_the_scene_lists_its_shapes_in_another_order(tmp_path):
    d = scene_dict("mesh")
    props = dict(cache_dir=str(tmp_path), visibility_order=4, light_order=3)
    first = shprt(**props)
    a = render(mi.load_dict(d), first)
    reordered = dict(reversed(list(d.items())))              # shapes inserted the other way round
    scene_b = mi.load_dict(reordered)
    assert [s.id() for s in scene_b.shapes()] != [e.name for e in first.state.entries]   # really reordered
    second = shprt(**props)
    b = render(scene_b, second)
    assert all(e.vis.cached for e in second.state.entries if e.vis.mode == "vertex")
    np.testing.assert_allclose(b, a, rtol=1e-6, atol=1e-7)


def test_timings_say_whether_a_frame_precomputed():
    scene = mi.load_dict(scene_dict("mesh"))
    integ = shprt(cache=False, light_order=3, visibility_order=3)
    render(scene, integ)
    assert integ.timings["precomputed"] and integ.timings["precompute.visibility"] > 0
    render(scene, integ)
    assert not integ.timings["precomputed"] and integ.timings["precompute.visibility"] == 0.0


def test_shapegroup_instances_render_and_dynamic_shapes_beside_them_are_refused():
    # an instanced shape is shaded (tests/prt/test_instances.py checks it against path):
    # a diffuse (0.5) unit sphere alone in a constant L = 1 reflects 0.5
    scene = mi.load_dict({"type": "scene", "sensor": sensor(8, 6), "env": {"type": "constant"},
                          "grp": {"type": "shapegroup", "b": {"type": "sphere"}},
                          "copy1": {"type": "instance", "shapegroup": {"type": "ref", "id": "grp"}},
                          "other": {"type": "sphere", "center": [4, 0, 0]}})
    img = render(scene, shprt(cache=False))
    assert abs(float(img[3, 4, 0]) - 0.5) < 0.02
    # shadow fields do not support instances: refused, naming an instance and 'dynamic'
    with pytest.raises(Exception) as ex:
        render(scene, shprt(cache=False, dynamic="other"))
    msg = str(ex.value) + str(ex.value.__cause__)
    assert "copy1" in msg and "instanc" in msg and "dynamic" in msg and "not implemented" not in msg


@pytest.mark.parametrize("prop", ["brdf_orders", "visibility_orders", "pixel_visibility"])
def test_unknown_shape_id_says_how_to_keep_ids(prop):
    scene = mi.load_dict(scene_dict("mesh"))
    value = "teapot:5" if prop != "pixel_visibility" else "teapot"
    with pytest.raises(Exception) as ex:
        render(scene, shprt(cache=False, **{prop: value}))
    msg = str(ex.value) + str(ex.value.__cause__)
    assert prop in msg and "teapot" in msg and "mi.load_dict(scene_dict, optimize=False)" in msg


def test_global_orders_only_raise_what_a_shape_can_use_and_overrides_are_kept():
    """brdf_order / visibility_order given globally are capped exactly like auto
    orders (n_rho <= n_L + n_V - 1, n_V <= n_L + n_rho - 1: higher bands integrate
    to zero), so raising them for a glossy object does not make a diffuse ground pay;
    per-shape overrides stay as given. The image is unchanged (the cap is exact)."""
    scene = mi.load_dict(scene_dict("mesh", ball_bsdf={"type": "roughconductor", "alpha": 0.1}))
    base = dict(cache=False, light_order=3, visibility_order=4)
    capped = shprt(brdf_order=12, **base)
    img = render(scene, capped)
    ent = {e.name: e for e in capped.state.entries}
    assert ent["floor"].brdf_order == 3 + 4 - 1 and ent["floor"].brdf_capped     # n_L + n_V - 1
    assert ent["ball"].brdf_order == 6
    kept = shprt(brdf_order=12, brdf_orders="floor:12", **base)
    img_kept = render(scene, kept)
    assert {e.name: e for e in kept.state.entries}["floor"].brdf_order == 12     # override as given
    np.testing.assert_allclose(img, img_kept, rtol=2e-4, atol=2e-5 * img_kept.max())
