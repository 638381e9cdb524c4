r"""The README picture: PRT | reference | difference of one scene, with the numbers printed.

:func:`side_by_side_report` renders a scene with ``shprt`` as the scene file
configures it (twice: the first render includes the precomputation and kernel
compilation, the second is warm) and with the path-traced reference
(:func:`~mi_shprod.validation.reference.reference`), compares them over the
interior object pixels (:attr:`~mi_shprod.validation.metrics.ShapeMap.interior`)
and over all object pixels, and writes the figure
(:func:`~mi_shprod.validation.figures.side_by_side`) and the printed lines next
to it. Command line: ``python -m mi_shprod validate [SCENE] [-o PNG]`` (defaults:
scene (a), ``docs/images/side_by_side.png``).
"""
from __future__ import annotations

import os
import sys

from .figures import side_by_side
from .metrics import compare, shape_map
from .prt_renders import render_prt
from .reference import DEFAULT_SEEDS, reference
from .scenes import ROOT, load_scene, prt_integrator, scene_file

DIFF_RANGE = 0.1        # ± range of the relative difference image


def side_by_side_report(scene_path: str | None = None, out_png: str = "docs/images/side_by_side.png",
                        out_txt: str | None = None, spp: int | None = None, ref_spp: int = 256,
                        ref_seeds=DEFAULT_SEEDS, cache_dir: str | None = None,
                        out=None, **params) -> dict:
    """Render ``scene_path`` (a file, a short name of
    :data:`~mi_shprod.validation.scenes.SCENES`; default: scene (a)) with ``shprt`` as
    the scene file configures it (:func:`~mi_shprod.validation.scenes.prt_integrator`)
    and with the path-traced reference (``ref_seeds`` × ``ref_spp``), write the
    PRT | reference | difference figure to ``out_png`` and the printed numbers to
    ``out_txt`` (default: ``out_png`` with ``.txt``). ``spp``: PRT samples per pixel
    (default: the scene's); ``params``: the file's load parameters; ``out``: the stream
    to print to (default stdout). Returns the metrics and timings."""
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
    integ = prt_integrator(scene_path, progress=False, **({"cache_dir": cache_dir} if cache_dir else {}))
    img0, t0 = render_prt(scene, integ, spp=spp, seed=0)        # precompute + kernel compilation
    img, t1 = render_prt(scene, integ, spp=spp, seed=0)         # warm: the same image, timed again
    ref = reference(scene_path, spp=ref_spp, seeds=ref_seeds, cache_dir=cache_dir, **params)
    smap = shape_map(scene)
    m = compare(img, ref, smap.interior)
    mo = compare(img, ref, smap.objects)
    rel = os.path.relpath(scene_path, ROOT) if os.path.abspath(scene_path).startswith(ROOT) else scene_path
    say(f"scene: {rel} ({W}x{H} px, box filter), variant {mi.variant()}, Mitsuba {mi.__version__}")
    say(integ.last_summary)
    say(f"shprt: {spp} spp; first render {t0['total']:.3f} s (precompute {t0['prepare']:.3f} s incl. "
        f"visibility {t0.get('precompute.visibility', 0):.3f} s, shading {t0['shading']:.3f} s incl. kernel "
        f"compilation); warm render {t1['total']:.3f} s (shading {t1['shading']:.3f} s)")
    say(f"reference: path, max_depth=2 (direct lighting with shadows), {len(ref.seeds)} seeds x {ref.spp} spp "
        f"= {ref.total_spp} spp, rendered in {ref.seconds:.3f} s{' (loaded from the cache)' if ref.cached else ''}")
    say(f"error over {m['pixels']} interior object pixels (linear radiance): relative MSE {m['rel_mse']:.3e}, "
        f"PSNR {m['psnr']:.2f} dB (linear, peak = reference max), mean error {100 * m['mean_err']:+.3f} % "
        f"({m['mean_z']:+.1f} x the reference's standard error of the mean)")
    say(f"  reference noise alone: relative MSE {m['noise_rel_mse']:.3e}, PSNR {m['noise_psnr']:.2f} dB "
        f"(standard error of the mean {100 * m['mean_se']:.3f} %)")
    say(f"error over all {mo['pixels']} object pixels (silhouettes included): relative MSE "
        f"{mo['rel_mse']:.3e}, PSNR {mo['psnr']:.2f} dB, mean error {100 * mo['mean_err']:+.3f} %")
    say(f"speed: reference / shprt = {ref.seconds / t0['total']:.1f}x (first render), "
        f"{ref.seconds / t1['total']:.1f}x (warm render)")
    say(f"difference image: luminance (PRT - reference) / mean reference luminance over the object "
        f"pixels, RdBu_r, range +-{DIFF_RANGE:.0%}")
    fig = side_by_side(out_png, img, ref, smap.objects, vmax=DIFF_RANGE, relative=True,
                       suptitle=f"{os.path.basename(scene_path)}: shprt {spp} spp vs path (max_depth=2) "
                                f"{ref.total_spp} spp; relative MSE {m['rel_mse']:.2e}, PSNR {m['psnr']:.1f} dB")
    import matplotlib.pyplot as plt
    plt.close(fig)
    with open(out_txt, "w") as f:
        f.write("\n".join(lines) + "\n")
    return {"metrics": m, "metrics_objects": mo, "timings_first": t0, "timings_warm": t1,
            "reference_seconds": ref.seconds, "reference_spp": ref.total_spp, "spp": spp,
            "out": [out_png, out_txt]}
