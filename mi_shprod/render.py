"""Rendering driver behind ``python -m mi_shprod render`` and ``demo``.

* :func:`render_file` loads a scene (``optimize=False``, so shape ids survive),
  renders it with ``shprt`` (the scene's own ``shprt`` integrator and its
  properties when it has one, else a default ``shprt``), writes an EXR and a
  PNG, prints the per-shape orders and grids, and the time of every stage; with
  ``reference=True`` also renders Mitsuba's ``path`` integrator with
  ``max_depth = 2`` (direct lighting only, the integrand PRT computes) at a
  high sample count and prints the error and the speed ratio.
* Errors: the project's one definition, :func:`mi_shprod.validate.compare`, over
  the pixels wholly covered by objects (:func:`mi_shprod.validate.shape_map`
  ``.objects``; the background is the envmap itself): ``rel_mse`` = Σ(x − r)² / Σ r²
  and ``psnr`` = 10 log10(peak² / MSE) on linear radiance with peak = the
  reference's maximum over those pixels. The reference's own Monte-Carlo noise is
  part of both, so its sample count is printed next to them.
* Times: ``shading`` is the integrator's own ``timings['shading']`` (from the end
  of the precomputation until the image is evaluated), the one definition used
  everywhere.
"""
from __future__ import annotations

import logging
import os
import sys
import time

import numpy as np

DEFAULT_SCENE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                             "scenes", "scene_a_diffuse.xml")


def pick_variant(variant: str | None = None) -> str:
    import mitsuba as mi
    import drjit as dr
    if variant:
        if variant not in mi.variants():
            raise SystemExit(f"mi_shprod: variant '{variant}' is not available "
                             f"(available: {', '.join(mi.variants())})")
        if variant.startswith("cuda") and not dr.has_backend(dr.JitBackend.CUDA):
            raise SystemExit(f"mi_shprod: variant '{variant}' needs a CUDA GPU, but no CUDA device "
                             "(or driver) was found on this machine; use an llvm_* variant such as "
                             "'llvm_ad_rgb'")
        return variant
    if dr.has_backend(dr.JitBackend.CUDA) and "cuda_ad_rgb" in mi.variants():
        return "cuda_ad_rgb"
    return "llvm_ad_rgb"


def srgb(img: np.ndarray) -> np.ndarray:
    """Linear RGB -> sRGB-encoded display values in [0, 1] (clipped)."""
    x = np.clip(np.asarray(img, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def metrics(img, ref, mask=None) -> dict:
    """:func:`mi_shprod.validate.compare` (the one definition of every error figure)
    plus the mean RGB of both images over ``mask`` (None: all pixels)."""
    from .validate import compare
    m = compare(img, ref, mask)
    a = np.asarray(img, dtype=np.float64)[..., :3]
    r = np.asarray(ref, dtype=np.float64)[..., :3]
    sel = np.ones(a.shape[:2], bool) if mask is None else np.asarray(mask, bool)
    m.update(mean_rgb=a[sel].mean(0).tolist(), ref_mean_rgb=r[sel].mean(0).tolist())
    return m


def write_images(img, path_exr: str) -> tuple[str, str]:
    """Write ``img`` as EXR and as an sRGB PNG next to it; returns both paths."""
    import mitsuba as mi
    os.makedirs(os.path.dirname(os.path.abspath(path_exr)), exist_ok=True)
    arr = np.ascontiguousarray(np.asarray(img, dtype=np.float32)[..., :3])
    mi.Bitmap(arr).write(path_exr)
    png = os.path.splitext(path_exr)[0] + ".png"
    disp = (srgb(arr) * 255.0 + 0.5).astype(np.uint8)
    mi.Bitmap(disp, pixel_format=mi.Bitmap.PixelFormat.RGB).write(png)
    return path_exr, png


def load_scene(path: str, **params):
    import mitsuba as mi
    if not os.path.isfile(path):
        raise SystemExit(f"mi_shprod: scene file not found: {path}")
    return mi.load_file(path, optimize=False, **params)


def prt_integrator(scene, **props):
    """The scene's shprt integrator (if it has one and no props are given), else a new one."""
    import mitsuba as mi
    from .prt.integrator import integrator_class
    cls = integrator_class()
    integ = scene.integrator()
    if isinstance(integ, cls) and not props:
        return integ
    return mi.load_dict({"type": "shprt", **props})


def render_prt(scene, spp: int | None = None, integrator=None, seed: int = 0):
    """Render with shprt; returns (numpy image, integrator, seconds)."""
    import mitsuba as mi
    import drjit as dr
    integ = integrator or prt_integrator(scene)
    t0 = time.perf_counter()
    img = mi.render(scene, integrator=integ, spp=spp or 0, seed=seed)
    img = np.array(img)
    dr.sync_thread()
    secs = time.perf_counter() - t0
    return img, integ, secs


def render_reference(scene, spp: int, hide_emitters: bool = False, seed: int = 1):
    """Mitsuba's path tracer, direct lighting only (max_depth = 2)."""
    import mitsuba as mi
    import drjit as dr
    path = mi.load_dict({"type": "path", "max_depth": 2, "hide_emitters": hide_emitters})
    t0 = time.perf_counter()
    img = np.array(mi.render(scene, integrator=path, spp=spp, seed=seed))
    dr.sync_thread()
    return img, time.perf_counter() - t0


def _stage_lines(integ, seconds):
    t = integ.timings
    keys = [("precompute.lighting", "lighting projection"), ("precompute.brdf", "BRDF orders"),
            ("precompute.visibility", "visibility precompute"), ("prepare", "precompute total"),
            ("shading", "shading (render)")]
    lines = [f"  {label:<24} {t[k]:8.3f} s" for k, label in keys if k in t]
    lines.append(f"  {'total (shprt)':<24} {seconds:8.3f} s")
    return lines


def render_file(scene_path: str, out: str | None = None, spp: int | None = None,
                variant: str | None = None, reference: bool = False, ref_spp: int = 1024,
                props: dict | None = None, out_stream=None, quiet: bool = False) -> dict:
    """Render one scene file with shprt (and optionally the reference); returns a report dict."""
    import mi_shprod  # noqa: F401  (libLLVM selection + registration)
    import mitsuba as mi
    out_stream = out_stream or sys.stdout

    def say(*a):
        if not quiet:
            print(*a, file=out_stream, flush=True)

    v = pick_variant(variant)
    mi.set_variant(v)
    t0 = time.perf_counter()
    scene = load_scene(scene_path)
    t_load = time.perf_counter() - t0
    # shprt properties the scene file keeps as <default name="shprt_NAME" .../>
    # (see scenes/README.md), overridden by explicit props
    from .validate import prt_properties
    file_props = prt_properties(scene_path) if scene_path.endswith(".xml") else {}
    integ = prt_integrator(scene, **{**file_props, **(props or {})})
    spp_eff = spp or scene.sensors()[0].sampler().sample_count()
    say(f"mi_shprod: {os.path.basename(scene_path)} | variant {v} | "
        f"{scene.sensors()[0].film().crop_size()[0]}x{scene.sensors()[0].film().crop_size()[1]} px, "
        f"{spp_eff} spp | scene load {t_load:.2f} s")
    img, integ, secs = render_prt(scene, spp_eff, integ)
    say(integ.last_summary)
    say("stages:")
    for line in _stage_lines(integ, secs):
        say(line)
    stem = os.path.splitext(os.path.basename(scene_path))[0]
    out = out or os.path.join("out", stem + ".exr")
    exr, png = write_images(img, out)
    say(f"wrote {exr} and {png}")
    report = {"scene": scene_path, "variant": v, "spp": spp_eff, "timings": dict(integ.timings),
              "seconds": secs, "out": [exr, png], "summary": integ.last_summary}
    if reference:
        hide = bool(getattr(integ, "config", None) and integ.config.hide_emitters)
        ref, rsecs = render_reference(scene, ref_spp, hide)
        rexr, rpng = write_images(ref, os.path.splitext(out)[0] + "_ref.exr")
        from .validate import shape_map
        objects = shape_map(scene).objects
        mask = objects if objects.any() else None
        m = metrics(img, ref, mask)
        shading = integ.timings.get("shading", secs)
        say(f"reference: path, max_depth=2 (direct lighting), {ref_spp} spp: {rsecs:.3f} s "
            f"-> {rexr}")
        where = f"{m['pixels']} object pixels" if mask is not None else f"all {m['pixels']} pixels"
        say(f"error vs reference over {where}: relative MSE {m['rel_mse']:.3e}, "
            f"PSNR {m['psnr']:.2f} dB (linear, peak = reference max); mean RGB shprt "
            f"{np.round(m['mean_rgb'], 4).tolist()} vs reference {np.round(m['ref_mean_rgb'], 4).tolist()}")
        say(f"speed: reference / shprt = {rsecs / secs:.1f}x (total incl. precompute), "
            f"{rsecs / max(shading, 1e-9):.1f}x (shading only)")
        report.update(reference_seconds=rsecs, reference_spp=ref_spp, metrics=m,
                      reference_out=[rexr, rpng])
    return report


def demo_scene_dict():
    """Fallback scene (used when scenes/scene_a_diffuse.xml is missing)."""
    import mitsuba as mi
    T = mi.ScalarTransform4f
    env = np.ones((32, 64, 3), dtype=np.float32)
    env[:12] *= 3.0
    return {
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0, -4, 2.5], target=[0, 0, 0.5], up=[0, 0, 1]),
                   "sampler": {"type": "independent", "sample_count": 16},
                   "film": {"type": "hdrfilm", "width": 192, "height": 144, "rfilter": {"type": "box"}}},
        "env": {"type": "envmap", "bitmap": mi.Bitmap(env)},
        "ball": {"type": "sphere", "to_world": T().translate([0, 0, 0.6]).scale(0.6),
                 "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.4, 0.3]}}},
        "ground": {"type": "rectangle", "to_world": T().scale(3.0),
                   "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.6, 0.6]}}},
    }


def demo(spp: int = 16, ref_spp: int = 1024, variant: str | None = None, out: str | None = None) -> dict:
    """The README's main job: render the default scene with shprt and compare with
    the path tracer (direct lighting); prints orders, grids, times and errors."""
    if os.path.isfile(DEFAULT_SCENE):
        return render_file(DEFAULT_SCENE, out=out or os.path.join("out", "demo.exr"), spp=spp,
                           variant=variant, reference=True, ref_spp=ref_spp)
    import mi_shprod  # noqa: F401
    import mitsuba as mi
    mi.set_variant(pick_variant(variant))
    scene = mi.load_dict(demo_scene_dict())
    img, integ, secs = render_prt(scene, spp, mi.load_dict({"type": "shprt"}))
    print(integ.last_summary)
    for line in _stage_lines(integ, secs):
        print(line)
    ref, rsecs = render_reference(scene, ref_spp)
    from .validate import shape_map
    m = metrics(img, ref, shape_map(scene).objects)
    out = out or os.path.join("out", "demo.exr")
    write_images(img, out)
    write_images(ref, os.path.splitext(out)[0] + "_ref.exr")
    print(f"reference ({ref_spp} spp): {rsecs:.3f} s; over {m['pixels']} object pixels: relative MSE "
          f"{m['rel_mse']:.3e}, PSNR {m['psnr']:.2f} dB (linear, peak = reference max); "
          f"speed ratio {rsecs / secs:.1f}x")
    return {"metrics": m, "seconds": secs, "reference_seconds": rsecs}


def setup_logging(verbose: bool):
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING, format="%(message)s")
