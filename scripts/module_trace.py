"""Which of the package's modules one frame passes through: ``python
scripts/module_trace.py`` renders a warm relit frame (an envmap rotated through
``mi.traverse``; pixel and vertex shading) and a moved-object frame (shadow
fields, the ``tiny`` configuration) and prints, per frame, the ``mi_shprod``
modules whose Python functions ran and the number of switches between modules
(consecutive calls in different modules): a measure of how far a frame's flow
is spread over the code."""
from __future__ import annotations

import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def trace(fn):
    mods, switches, last = {}, 0, None

    def prof(frame, event, arg):
        nonlocal switches, last
        if event != "call":
            return
        m = frame.f_globals.get("__name__", "")
        if not m.startswith("mi_shprod"):
            return
        mods[m] = mods.get(m, 0) + 1
        if last is not None and m != last:
            switches += 1
        last = m
    sys.setprofile(prof)
    try:
        fn()
    finally:
        sys.setprofile(None)
    return mods, switches


def main():
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import mi_shprod  # noqa: F401
    from mi_shprod.scenegen import dynamic as D
    out = {}
    for shading in ("pixel", "vertex"):
        scene = mi.load_file(os.path.join(ROOT, "scenes", "scene_a_diffuse.xml"), optimize=False,
                             resx=32, resy=24)
        integ = mi.load_dict({"type": "shprt", "shading": shading, "progress": False})
        params = mi.traverse(scene)
        key = f"{scene.emitters()[0].id()}.to_world"

        def relit():
            params[key] = mi.Transform4f().rotate([0, 0, 1], 10) @ params[key]
            params.update()
            mi.render(scene, integrator=integ, spp=1)
        for _ in range(3):
            relit()
        out[f"relit ({shading})"] = trace(relit)
    d = D.dynamic_scene("tiny", res=(32, 24), spp=1)
    d["integrator"] = D.integrator_props("tiny", progress=False)
    scene = mi.load_dict(d, optimize=False)
    anim = D.Animator(scene, "tiny")
    frame = [0]

    def moved():
        frame[0] += 1
        anim.apply(frame[0])
        mi.render(scene, spp=1)
    for _ in range(3):
        moved()
    out["moved (vertex)"] = trace(moved)
    for k, (mods, sw) in out.items():
        print(f"{k:<16} {len(mods):>3} modules, {sw:>5} module switches: {', '.join(sorted(mods))}")


if __name__ == "__main__":
    main()
