"""Render a fixed set of shprt frames and save or compare them: the check that a
refactor of ``mi_shprod/prt`` changes no image.

    python scripts/frame_regression.py save  OUT.npz
    python scripts/frame_regression.py check OUT.npz [--tol 1e-6]

The frames: the four validation scenes of ``scenes/`` (pixel shading, one also
per vertex and with AOVs), a relight sequence (envmap rotated, rescaled, its
bitmap swapped; a BSDF changed) and a shadow-field sequence (the ``tiny``
configuration of :mod:`mi_shprod.scenegen.dynamic` moved through four poses).
Each sequence shares one integrator, so reuse between frames is exercised.
``check`` prints the relative MSE per frame and exits 1 above ``--tol``.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def frames():
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import mi_shprod  # noqa: F401
    from mi_shprod.scenegen import dynamic as D
    cache = tempfile.mkdtemp(prefix="frame-regression-")
    common = {"progress": False, "cache_dir": cache}

    def render(scene, integ, spp=2):
        return np.array(mi.render(scene, integrator=integ, spp=spp, seed=3))

    for name in ("scene_a_diffuse", "scene_a_sky", "scene_b_glossy", "scene_c_spheres"):
        scene = mi.load_file(os.path.join(ROOT, "scenes", name + ".xml"), optimize=False,
                             resx=64, resy=48)
        yield name, render(scene, mi.load_dict({"type": "shprt", **common}))
        if name == "scene_a_diffuse":
            yield name + "/vertex", render(scene, mi.load_dict({"type": "shprt", "shading": "vertex", **common}))
            yield name + "/aovs", render(scene, mi.load_dict(
                {"type": "shprt", "aovs": "visibility, transfer, orders", **common}))
            yield name + "/gaunt", render(scene, mi.load_dict({"type": "shprt", "method": "gaunt", **common}))
            yield name + "/t8", render(scene, mi.load_dict({"type": "shprt", "grid_t": 8, **common}))

    # relight sequence
    scene = mi.load_file(os.path.join(ROOT, "scenes", "scene_b_glossy.xml"), optimize=False,
                         resx=64, resy=48)
    integ = mi.load_dict({"type": "shprt", "brdf_orders": "teapot:11, sphere:3", **common})
    params = mi.traverse(scene)
    eid = scene.emitters()[0].id()
    env_key = f"{eid}.to_world"
    yield "relight/0", render(scene, integ)
    params[env_key] = mi.Transform4f().rotate([0, 0, 1], 37) @ params[env_key]
    params.update()
    yield "relight/rotated", render(scene, integ)
    params[f"{eid}.scale"] = 1.7
    params.update()
    yield "relight/scaled", render(scene, integ)
    data = np.array(params[f"{eid}.data"])
    params[f"{eid}.data"] = mi.TensorXf(np.ascontiguousarray(data[:, ::-1]))
    params.update()
    yield "relight/swapped", render(scene, integ)
    rk = next((k for k in params.keys() if k.endswith("reflectance.value")), None)
    if rk is not None:
        params[rk] = mi.Color3f(0.2, 0.6, 0.3)
        params.update()
        yield "relight/bsdf", render(scene, integ)

    # shadow-field sequence (vertex shading) and the same in pixel shading
    for shading in ("vertex", "pixel"):
        d = D.dynamic_scene("tiny", res=(48, 36), spp=1)
        d["integrator"] = D.integrator_props("tiny", cache_dir=cache, progress=False, shading=shading)
        scene = mi.load_dict(d, optimize=False)
        anim = D.Animator(scene, "tiny")
        for f in range(4):
            anim.apply(f * 3)
            yield f"dynamic-{shading}/{f}", np.array(mi.render(scene, spp=1, seed=f))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=("save", "check"))
    ap.add_argument("path")
    ap.add_argument("--tol", type=float, default=1e-6)
    a = ap.parse_args(argv)
    got = {}
    for k, img in frames():
        got[k] = img.astype(np.float64)
        print(f"{k:<28} {img.shape} mean {img[..., :3].mean():.6g}", flush=True)
    if a.mode == "save":
        np.savez_compressed(a.path, **{k.replace("/", "|"): v for k, v in got.items()})
        return 0
    ref = {k.replace("|", "/"): v for k, v in np.load(a.path).items()}
    worst = 0.0
    for k, v in got.items():
        r = ref.get(k)
        if r is None or r.shape != v.shape:
            print(f"{k:<28} MISSING or shape differs")
            worst = np.inf
            continue
        rel = float(np.mean((v - r) ** 2) / max(np.mean(r ** 2), 1e-30))
        worst = max(worst, rel)
        print(f"{k:<28} rel. MSE {rel:.2e}")
    for k in ref:
        if k not in got:
            print(f"{k:<28} not rendered now")
            worst = np.inf
    print(f"worst rel. MSE {worst:.2e} (tol {a.tol:g})")
    return 0 if worst <= a.tol else 1


if __name__ == "__main__":
    sys.exit(main())
