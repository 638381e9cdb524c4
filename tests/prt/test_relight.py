"""Relighting through Mitsuba's parameter API: a rotated or rescaled envmap reuses
the previous projection (SH rotation, no re-projection) and matches a fresh
integrator; a swapped bitmap re-projects only the lighting."""
import os

import numpy as np
import pytest

import mi_shprod  # noqa: F401
import mitsuba as mi

from mi_shprod.prt.plan.changes import Lighting

from mi_shprod.prt.lighting import projection as LG
from mi_shprod.prt.plan import frame as PC

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SPHERE_PLY = os.path.join(ROOT, "scenes", "assets", "sphere.ply")
PLANE_PLY = os.path.join(ROOT, "scenes", "assets", "plane.ply")
pytestmark = [pytest.mark.usefixtures("mi_variant"),
              pytest.mark.skipif(not os.path.isfile(SPHERE_PLY), reason="scene assets not generated")]


def _scene():
    T = mi.ScalarTransform4f
    rng = np.random.default_rng(3)
    env = (0.3 + rng.random((32, 64, 3))).astype(np.float32)
    env[:10] *= 4.0
    return mi.load_dict({
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 45,
                   "to_world": T().look_at(origin=[0, -4, 2], target=[0, 0, 0.5], up=[0, 0, 1]),
                   "sampler": {"type": "independent", "sample_count": 1},
                   "film": {"type": "hdrfilm", "width": 32, "height": 24, "rfilter": {"type": "box"}}},
        "env": {"type": "envmap", "bitmap": mi.Bitmap(env), "to_world": T().rotate([1, 0, 0], 90)},
        "ball": {"type": "ply", "filename": SPHERE_PLY, "to_world": T().translate([0, 0, 0.8]).scale(0.5),
                 "bsdf": {"type": "roughconductor", "alpha": 0.3}},
        "floor": {"type": "ply", "filename": PLANE_PLY, "to_world": T().scale(3)}})


def _shprt(**kw):
    return mi.load_dict({"type": "shprt", "max_depth": 2, "light_order": 6, "visibility_order": 6, "cache": False,
                         "progress": False, "visibility_samples": 256, **kw})


def _render(scene, integ):
    return np.array(mi.render(scene, integrator=integ, spp=1, seed=0))


@pytest.mark.parametrize("depth", [2, -1], ids=["direct", "all-bounces"])
@pytest.mark.parametrize("change", ["rotate", "scale", "rotate+scale"])
def test_rotated_or_rescaled_envmap_is_relit_without_reprojection(change, depth, monkeypatch):
    scene = _scene()
    integ = _shprt(max_depth=depth)
    _render(scene, integ)
    calls = []
    orig = LG.project_lighting
    monkeypatch.setattr(PC._lighting, "project_lighting", lambda *a, **k: calls.append(1) or orig(*a, **k))
    params = mi.traverse(scene)
    if "rotate" in change:
        params["env.to_world"] = mi.Transform4f().rotate([0, 0, 1], 37) @ params["env.to_world"]
    if "scale" in change:
        params["env.scale"] = 1.7
    params.update()
    img = _render(scene, integ)
    assert calls == [] and integ.state.changes.lighting.relit
    assert integ.state.changes.visibility_reused
    if depth != 2:          # the interreflected transfer is reused, re-applied to the new lighting
        assert integ.state.changes.indirect is False and integ.state.indirect.transfer.bounces >= 1
    monkeypatch.undo()
    fresh = _render(scene, _shprt(max_depth=depth))
    np.testing.assert_allclose(img, fresh, rtol=1e-4, atol=1e-5 * fresh.max())
    # and the relit coefficients equal a fresh projection: the rotation is exact, what
    # differs is Mitsuba's float32 envmap lookup at the rotated nodes (~1e-7 relative)
    L0 = LG.project_lighting(scene, order=6)
    np.testing.assert_allclose(integ.state.lighting.coeffs, L0.coeffs, atol=2e-6 * np.abs(L0.coeffs).max())


def test_swapped_bitmap_reprojects_only_the_lighting():
    scene = _scene()
    integ = _shprt()
    _render(scene, integ)
    params = mi.traverse(scene)
    params["env.data"] = mi.TensorXf(np.ascontiguousarray(np.array(params["env.data"])[::-1]))
    params.update()
    img = _render(scene, integ)
    assert integ.state.changes.visibility_reused and integ.state.changes.lighting == Lighting.REPROJECTED
    np.testing.assert_allclose(img, _render(scene, _shprt()), rtol=1e-4, atol=1e-5 * img.max())


@pytest.mark.parametrize("method, depth", [("sphgrid", 2), ("gaunt", 2), ("sphgrid", -1)])
def test_relit_frames_reuse_the_compiled_kernels(method, depth):
    """Lighting enters the kernels as opaque values: once a relit frame has run, the
    next relit frames (other rotations) compile nothing new in shprt's render, with
    SphGrid and with the Gaunt path (its per-channel dots of V ⊗ ρ with the lighting),
    and with interreflection (its per-node bounced light is new data, not new code).
    (Mitsuba's own envmap update after ``params.update()`` bakes the new transform
    into one small kernel of its own; that one is run before the render and not
    counted.)"""
    import drjit as dr
    scene = _scene()
    integ = _shprt(method=method, max_depth=depth,
                   **({"light_order": 4, "visibility_order": 4} if method == "gaunt" else {}))
    params = mi.traverse(scene)
    missed = []

    def relit_frame(deg, record=False):
        params["env.to_world"] = mi.Transform4f().rotate([0, 0, 1], deg) @ params["env.to_world"]
        params.update()
        dr.eval()
        dr.kernel_history_clear()
        _render(scene, integ)
        if record:
            hist = [h for h in dr.kernel_history() if h.get("type") == dr.KernelType.JIT]
            assert hist, "no kernels launched?"
            # a kernel loaded from Dr.Jit's disk cache is new to the process as well
            missed.extend(h["hash"] for h in hist if not h["cache_hit"] or h.get("cache_disk"))

    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        _render(scene, integ)
        relit_frame(10)
        relit_frame(10)
        for deg in (33, 71, 5):
            relit_frame(deg, record=True)
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert not missed, missed
    assert {integ.state.group_of(e).method for e in integ.state.entries} == {method}
