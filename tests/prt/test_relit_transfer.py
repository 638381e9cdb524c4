"""Relit frames as dot products (``relit_transfer``, :mod:`mi_shprod.prt.shading.relit`):
the per-vertex transfer V ⊗ ρ kept while only the lighting changes gives the frames
the product gives, and is dropped whenever anything else changes.

The reference is the same integrator with ``relit_transfer = false`` (the product
integral every frame), itself checked against path elsewhere."""
import numpy as np
import pytest

import mi_shprod  # noqa: F401  (registers 'shprt')
import drjit as dr
import mitsuba as mi

from mi_shprod.prt.shading import relit as RL
from mi_shprod.scenegen import relight as SR

pytestmark = pytest.mark.usefixtures("mi_variant")

GLOSSY_RGB = {"type": "roughconductor", "material": "Au", "alpha": 0.3}


def _scene(material="diffuse", res=(40, 30), bsdf=None, cam=None):
    d = SR.relight_scene(f"tiny_{material}", res=res, spp=1)
    if bsdf is not None:
        d["teapot"]["bsdf"] = bsdf
    if cam is not None:
        d["camera"]["to_world"] = mi.ScalarTransform4f().look_at(origin=cam, target=[0, 0, 0.5], up=[0, 0, 1])
    return mi.load_dict(d)


def _integ(transfer, **kw):
    props = {"type": "shprt", "progress": False, "cache": False, "shading": "vertex",
             "relit_transfer": transfer, **SR.integrator_props("tiny_diffuse")}
    props.update(kw)
    return mi.load_dict(props)


def _frames(scene, integ, angles, between=None):
    """Render after turning the envmap to each angle; ``between(k, params)`` may
    change something else before frame k. Returns (images, dots per frame)."""
    params = mi.traverse(scene)
    T0 = mi.Transform4f(params["env.to_world"])
    imgs, dots = [], []
    for k, a in enumerate(angles):
        params["env.to_world"] = mi.Transform4f().rotate([0, 0, 1], a) @ T0
        if between is not None:
            between(k, params)
        params.update()
        imgs.append(np.array(mi.render(scene, integrator=integ, spp=1, seed=0)))
        dots.append(integ._vertex.frame.dots)
    return imgs, dots


def _close(a, b, rtol=2e-5):
    assert np.abs(a - b).max() <= rtol * max(np.abs(b).max(), 1e-12), np.abs(a - b).max()


@pytest.mark.parametrize("material,kw", [
    ("diffuse", {"method": "sphgrid"}),
    ("diffuse", {"method": "gaunt"}),
    ("glossy", {"method": "sphgrid"}),
    ("rgb", {"method": "sphgrid"}),                      # per-channel lobes: one T per channel
    ("diffuse", {"method": "sphgrid", "light_order": 8, "visibility_order": 2, "brdf_order": 3}),  # q = n_V+n_ρ−1
    ("diffuse", {"method": "sphgrid", "light_order": 3, "visibility_order": 4, "brdf_order": 4}),  # q = n_L
    ("diffuse", {"method": "sphgrid", "max_depth": 3}),  # bounced light: read from the frame
    ("glossy", {"method": "sphgrid", "max_depth": 3}),
])
def test_relit_frames_from_the_transfer_equal_the_product(material, kw):
    angles = [0, 40, 95, 170]
    mat = "glossy" if material == "rgb" else material
    bsdf = GLOSSY_RGB if material == "rgb" else None
    a, dots = _frames(_scene(mat, bsdf=bsdf), _integ(True, **kw), angles)
    b, ref_dots = _frames(_scene(mat, bsdf=bsdf), _integ(False, **kw), angles)
    assert dots[0] == 0 and all(d > 0 for d in dots[1:]) and not any(ref_dots)   # built on the 2nd frame
    assert not np.allclose(a[1], a[2])          # the lighting did change the image
    for x, y in zip(a, b):
        _close(x, y)


def test_the_transfer_is_dropped_when_the_camera_or_a_bsdf_changes():
    """A changed camera or reflectance: that frame is a product again (equal to a
    fresh render), the next relit one a dot product again."""
    def change(k, params):
        if k == 2:
            params["camera.to_world"] = mi.Transform4f().look_at(origin=[2.0, -3.0, 1.5], target=[0, 0, 0.5],
                                                                 up=[0, 0, 1])
        if k == 4:
            params["plane.bsdf.reflectance.value"] = mi.Color3f(0.2, 0.6, 0.3)
    angles = [0, 30, 60, 90, 120, 150]
    a, dots = _frames(_scene(), _integ(True, method="sphgrid"), angles, change)
    b, _ = _frames(_scene(), _integ(False, method="sphgrid"), angles, change)
    assert dots[0] == 0 and dots[1] > 0 and dots[2] == 0 and dots[3] > 0
    # the reflectance change drops the transfer of its group (here all three shapes')
    assert dots[4] == 0 and dots[5] == dots[3]
    for x, y in zip(a, b):
        _close(x, y)


def test_relit_frames_from_the_transfer_compile_nothing():
    scene, integ = _scene("glossy"), _integ(True, method="sphgrid")
    _frames(scene, integ, [0, 20, 40])
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()
    _frames(scene, integ, [60, 80, 100])
    hist = dr.kernel_history()
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    compiled = [h for h in hist if h.get("type") == dr.KernelType.JIT and not h.get("cache_hit")]
    assert integ._vertex.frame.dots > 0 and compiled == []


def test_what_keeps_the_product():
    """An approximate grid, gradients on a vertex-shaded BSDF, ``relit_transfer =
    false``: every frame is a product."""
    _, dots = _frames(_scene(), _integ(True, method="sphgrid", grid_t=9), [0, 30, 60])
    assert dots == [0, 0, 0]
    _, dots = _frames(_scene(), _integ(False, method="sphgrid"), [0, 30, 60])
    assert dots == [0, 0, 0]
    scene = _scene()
    params = mi.traverse(scene)
    dr.enable_grad(params["plane.bsdf.reflectance.value"])
    integ = _integ(True, method="sphgrid")
    for a in (0, 30, 60):
        params["env.to_world"] = mi.Transform4f().rotate([0, 0, 1], a)
        params.update()
        mi.render(scene, params, integrator=integ, spp=1, seed=0)
        assert integ._vertex.frame.dots == 0


def test_the_size_cap(monkeypatch):
    """A transfer past MAX_BYTES is not kept: the frames stay products."""
    monkeypatch.setattr(RL, "MAX_BYTES", 1000)
    _, dots = _frames(_scene(), _integ(True, method="sphgrid"), [0, 30, 60])
    assert dots == [0, 0, 0]
