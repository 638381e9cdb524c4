r"""The README picture and the demo's numbers: ``shprt`` against the path tracer, with
and without interreflection.

Every comparison renders Mitsuba's ``path`` at the ``shprt`` integrator's own
``max_depth`` (``path``'s meaning; default -1, all bounces; see
:func:`~mi_shprod.validation.prt_renders.depth_text`). Where that ``max_depth`` adds
bounced light, ``shprt`` also renders once more with the same properties and
``max_depth = 2`` (direct light only;
:func:`~mi_shprod.validation.prt_renders.direct_integrator`), and both images are
compared with the one reference, so the printed lines and the figure show what
interreflection buys.

* :func:`side_by_side_report` renders a scene with ``shprt`` as the scene file
  configures it (twice: the first render includes the precomputation and kernel
  compilation, the second is warm), the direct-light image and the path-traced
  reference (:func:`~mi_shprod.validation.reference.reference`), compares them over
  the interior object pixels (:attr:`~mi_shprod.validation.metrics.ShapeMap.interior`)
  and over all object pixels, and writes the figure and the printed lines next to it:
  with interreflection, the images over their differences
  (:func:`~mi_shprod.validation.figures.comparison_grid`: shprt | shprt at
  ``max_depth = 2`` | path); without, PRT | reference | difference
  (:func:`~mi_shprod.validation.figures.side_by_side`). Command line:
  ``python -m mi_shprod validate [SCENE] [-o PNG]`` (defaults: scene (a),
  ``docs/images/side_by_side.png``).
* :func:`reference_comparison`: the lines ``python -m mi_shprod render --reference``
  and ``demo`` print after their render (over the object pixels).
"""
from __future__ import annotations

import os
import sys
import time

import numpy as np

from .figures import comparison_grid, side_by_side
from .metrics import compare, shape_map
from .prt_renders import DIRECT_DEPTH, depth_text, direct_integrator, interreflects, render_prt
from .reference import DEFAULT_SEEDS, reference, split_spp
from .scenes import ROOT, load_scene, prt_integrator, prt_properties, scene_file

DIFF_RANGE = 0.1        # ± range of the relative difference image
DIRECT = depth_text(DIRECT_DEPTH)


def _gain(m, md) -> str:
    """How much interreflection lowers the relative MSE (``md``: without it)."""
    return (f"interreflection lowers the relative MSE {md['rel_mse'] / m['rel_mse']:.1f}x"
            if m["rel_mse"] > 0 else "")


def reference_comparison(say, source, scene, img, integ, props, spp: int, seconds: float, stem: str,
                         write, ref_spp: int = 1024, ref_seeds: int = 4, ref_cache: bool = True) -> dict:
    """Compare a ``shprt`` render ``img`` of ``scene`` (loaded from ``source``, a file
    or a dict) with ``path`` at the integrator's ``max_depth`` (``ref_spp`` samples per
    pixel split over ``ref_seeds`` seeds, :func:`~.reference.split_spp`; cached unless
    ``ref_cache`` is false) and, where it interreflects, with ``shprt`` at
    ``max_depth = 2`` with the integrator's properties ``props`` (None: not known, so
    not rendered); print the lines with ``say``. ``write(image, path, aovs)`` writes
    ``<stem>_ref`` and ``<stem>_direct``. Returns the entries of the command's report."""
    depth = int(integ.config.max_depth)
    k, per = split_spp(ref_spp, ref_seeds)
    ref = reference(source, spp=per, seeds=k, max_depth=depth, hide_emitters=bool(integ.config.hide_emitters),
                    cache=ref_cache)
    rexr, rpng = write(ref, stem + "_ref.exr")
    smap = shape_map(scene)
    mask = smap.objects if smap.objects.any() else None
    m = compare(img, ref, mask)
    shading = integ.timings.get("shading", seconds)
    say(f"reference: path, {depth_text(depth)} like shprt, {k} seeds x {per} spp = {ref.total_spp} spp: "
        f"{ref.seconds:.3f} s{' (loaded from the cache)' if ref.cached else ''} -> {rexr}")
    where = (f"{m['pixels']} object pixels (wholly covered by shapes; background excluded)"
             if mask is not None else f"all {m['pixels']} pixels (no pixel is wholly covered by a shape)")
    say(f"error vs reference over {where}: relative MSE {m['rel_mse']:.3e}, "
        f"PSNR {m['psnr']:.2f} dB (linear, peak = reference max); reference noise alone: relative MSE "
        f"{m['noise_rel_mse']:.3e}")
    out = {"max_depth": depth, "reference_seconds": ref.seconds, "reference_spp": ref.total_spp,
           "reference_cached": ref.cached, "metrics": m, "reference_out": [rexr, rpng]}
    if interreflects(depth) and props is None:
        say("  without interreflection: not rendered (the scene's shprt properties could not be read)")
    elif interreflects(depth):
        d_integ = direct_integrator(props)
        t0 = time.perf_counter()
        d_img, _ = render_prt(scene, d_integ, spp=spp, seed=0)
        d_secs = time.perf_counter() - t0
        dexr, dpng = write(d_img, stem + "_direct.exr", aovs=d_integ.aov_names())
        md = compare(d_img, ref, mask)
        say(f"  shprt at {DIRECT}, without interreflection (the same properties otherwise; {d_secs:.3f} s -> "
            f"{dexr}): relative MSE {md['rel_mse']:.3e}, PSNR {md['psnr']:.2f} dB; mean error "
            f"{100 * md['mean_err']:+.2f} % without vs {100 * m['mean_err']:+.2f} % with; {_gain(m, md)}")
        out.update(metrics_direct=md, direct_out=[dexr, dpng], direct_seconds=d_secs)
    say(f"mean RGB shprt {np.round(m['mean_rgb'], 4).tolist()} vs reference "
        f"{np.round(m['ref_mean_rgb'], 4).tolist()} (mean error {100 * m['mean_err']:+.2f} %)")
    say(f"speed: reference / shprt = {ref.seconds / seconds:.1f}x (total incl. precompute), "
        f"{ref.seconds / max(shading, 1e-9):.1f}x (shading only)")
    return out


def side_by_side_report(scene_path: str | None = None, out_png: str = "docs/images/side_by_side.png",
                        out_txt: str | None = None, spp: int | None = None, ref_spp: int = 256,
                        ref_seeds=DEFAULT_SEEDS, cache_dir: str | None = None,
                        out=None, **params) -> dict:
    """Render ``scene_path`` (a file, a short name of
    :data:`~mi_shprod.validation.scenes.SCENES`; default: scene (a)) with ``shprt`` as
    the scene file configures it (:func:`~mi_shprod.validation.scenes.prt_integrator`),
    where its ``max_depth`` interreflects also at ``max_depth = 2``, and with the
    path-traced reference at that ``max_depth`` (``ref_seeds`` × ``ref_spp``), write the
    figure to ``out_png`` and the printed numbers to ``out_txt`` (default: ``out_png``
    with ``.txt``). ``spp``: PRT samples per pixel (default: the scene's); ``params``:
    the file's load parameters; ``out``: the stream to print to (default stdout).
    Returns the metrics and timings."""
    import mitsuba as mi
    out = out or sys.stdout
    scene_path = scene_file(scene_path)
    out_txt = out_txt or os.path.splitext(out_png)[0] + ".txt"
    lines = []

    def say(s=""):
        lines.append(s)
        print(s, file=out, flush=True)

    scene = load_scene(scene_path, **params)
    film = scene.sensors()[0].film()
    W, H = (int(v) for v in film.crop_size())
    spp = spp or int(scene.sensors()[0].sampler().sample_count())
    extra = {"progress": False, **({"cache_dir": cache_dir} if cache_dir else {})}
    integ = prt_integrator(scene_path, **extra)
    depth = int(integ.config.max_depth)
    img0, t0 = render_prt(scene, integ, spp=spp, seed=0)        # precompute + kernel compilation
    img, t1 = render_prt(scene, integ, spp=spp, seed=0)         # warm: the same image, timed again
    direct = interreflects(depth)
    if direct:
        d_integ = direct_integrator({**prt_properties(scene_path), **extra})
        d_img, td = render_prt(scene, d_integ, spp=spp, seed=0)
    ref = reference(scene_path, spp=ref_spp, seeds=ref_seeds, max_depth=depth,
                    hide_emitters=bool(integ.config.hide_emitters), cache_dir=cache_dir, **params)
    smap = shape_map(scene)
    m = compare(img, ref, smap.interior)
    mo = compare(img, ref, smap.objects)
    rel = os.path.relpath(scene_path, ROOT) if os.path.abspath(scene_path).startswith(ROOT) else scene_path
    say(f"scene: {rel} ({W}x{H} px, box filter), variant {mi.variant()}, Mitsuba {mi.__version__}")
    say(integ.last_summary)
    say(f"shprt: {spp} spp; first render {t0['total']:.3f} s (precompute {t0['prepare']:.3f} s incl. "
        f"visibility {t0.get('precompute.visibility', 0):.3f} s, interreflection "
        f"{t0.get('precompute.indirect', 0):.3f} s, shading {t0['shading']:.3f} s incl. kernel "
        f"compilation); warm render {t1['total']:.3f} s (shading {t1['shading']:.3f} s)")
    if direct:
        say(f"shprt at {DIRECT}, without interreflection (the scene file's properties otherwise): render "
            f"{td['total']:.3f} s (shading {td['shading']:.3f} s)")
    say(f"reference: path, {depth_text(depth)} like shprt, {len(ref.seeds)} seeds x {ref.spp} spp "
        f"= {ref.total_spp} spp, rendered in {ref.seconds:.3f} s{' (loaded from the cache)' if ref.cached else ''}")
    say(f"error over {m['pixels']} interior object pixels (linear radiance): relative MSE {m['rel_mse']:.3e}, "
        f"PSNR {m['psnr']:.2f} dB (linear, peak = reference max), mean error {100 * m['mean_err']:+.3f} % "
        f"({m['mean_z']:+.1f} x the reference's standard error of the mean)")
    say(f"  reference noise alone: relative MSE {m['noise_rel_mse']:.3e}, PSNR {m['noise_psnr']:.2f} dB "
        f"(standard error of the mean {100 * m['mean_se']:.3f} %)")
    result = {"max_depth": depth}
    if direct:
        md = compare(d_img, ref, smap.interior)
        say(f"  shprt at {DIRECT}, without interreflection: relative MSE {md['rel_mse']:.3e}, PSNR {md['psnr']:.2f} dB, "
            f"mean error {100 * md['mean_err']:+.3f} %; {_gain(m, md)}")
        result.update(metrics_direct=md, timings_direct=td)
    say(f"error over all {mo['pixels']} object pixels (silhouettes included): relative MSE "
        f"{mo['rel_mse']:.3e}, PSNR {mo['psnr']:.2f} dB, mean error {100 * mo['mean_err']:+.3f} %")
    say(f"speed: reference / shprt = {ref.seconds / t0['total']:.1f}x (first render), "
        f"{ref.seconds / t1['total']:.1f}x (warm render)")
    say(f"difference images: luminance (PRT - reference) / mean reference luminance over the object "
        f"pixels, RdBu_r, range +-{DIFF_RANGE:.0%}")
    name = os.path.basename(scene_path)
    if direct:
        label = f"shprt, {depth_text(depth)}"
        images = {label: img, f"shprt, {DIRECT}": d_img}
        notes = {label: f"rel. MSE {m['rel_mse']:.2e}, PSNR {m['psnr']:.1f} dB",
                 f"shprt, {DIRECT}": f"rel. MSE {md['rel_mse']:.2e}, PSNR {md['psnr']:.1f} dB"}
        fig = comparison_grid(images, ref, smap.objects, vmax=DIFF_RANGE, relative=True, notes=notes,
                              ref_label=f"reference: path, {depth_text(depth)}", path=out_png, dpi=100,
                              panel_in=max(2.5, W / 80),
                              suptitle=f"{name}: shprt {spp} spp with and without interreflection vs path "
                                       f"{ref.total_spp} spp (errors over the interior object pixels)")
    else:
        fig = side_by_side(out_png, img, ref, smap.objects, vmax=DIFF_RANGE, relative=True,
                           suptitle=f"{name}: shprt {spp} spp vs path ({depth_text(depth)}) {ref.total_spp} "
                                    f"spp; relative MSE {m['rel_mse']:.2e}, PSNR {m['psnr']:.1f} dB")
    import matplotlib.pyplot as plt
    plt.close(fig)
    with open(out_txt, "w") as f:
        f.write("\n".join(lines) + "\n")
    result.update(metrics=m, metrics_objects=mo, timings_first=t0, timings_warm=t1,
                  reference_seconds=ref.seconds, reference_spp=ref.total_spp, spp=spp, out=[out_png, out_txt])
    return result
