"""render: speed and accuracy of the ``shprt`` integrator on the scenes of ``scenes/``.

For every scene (``--scenes``; default every ``*.xml`` of the scenes folder,
:func:`mi_shprod.validation.scenes_dir`), at a modest
resolution (``--res``, ``--spp``), and for every setting of a grid

* ``auto`` orders at a few tolerances (``--tolerances``; sphgrid, exact grid),
* uniform orders n_L = n_V = n_ρ = n (``--orders``) with ``method`` =
  ``sphgrid`` on the exact grid (t = 3n - 2), ``sphgrid`` on approximate grids
  t = ⌈f·(3n - 2)⌉ (``--t-fractions``), ``gaunt`` and ``recursive``,
* one scene-specific mixed-order setting (the paper's Fig. 1 / Fig. 11 style),

it measures

* ``precompute_s``: the integrator's ``prepare`` stage of the first render
  (lighting projection, BRDF orders, visibility; ``integrator.timings``). The
  visibility vectors go to a private on-disk cache (``DIR/cache/<scene>``, emptied
  at the start of the run), so only the first setting with each set of visibility
  orders (per shape: its order, or max_order for auto) pays for them:
  ``precompute_cold_s`` is that cold time (the one to compare), ``vis_cached``
  says whether this row hit the cache;
* ``first_render_s``: the first shading pass (tracing + kernel compilation or a
  load from Dr.Jit's on-disk kernel cache, plus the run);
* ``shading_s``: steady-state time per frame of the shading stage alone: the
  same integrator renders again (``--repeat`` times, min reported) with its
  precomputation kept in memory; ``fps`` = 1 / shading_s. Measured around
  ``integrator.render(..., evaluate=True)`` and the copy to numpy (note:
  under ``mi.render`` the integrator is called with ``evaluate=False``, so its
  own ``timings['shading']`` would miss the kernel execution);
* ``rel_mse``, ``psnr``, ``mean_err``, ``excess`` against Mitsuba's ``path``
  with ``max_depth = 2`` (direct lighting: the integral PRT computes) at
  ``--ref-spp`` samples per pixel: :func:`mi_shprod.validation.reference`
  (split over up to 8 seeds, emitters hidden, cached on disk) and the project's one
  metric definition, :func:`mi_shprod.validation.compare`, over the pixels wholly
  inside one shape (:func:`~mi_shprod.validation.shape_map` ``.interior``:
  silhouettes, where a few-spp render is dominated by pixel sampling, are left
  out): ``rel_mse`` = Σ(x − r)² / Σ r² (linear RGB), ``psnr`` =
  10 log10(peak² / MSE) with peak the reference's maximum over the mask,
  ``excess`` = rel_mse / the reference's own noise rel. MSE
  (``ref_noise_rel_mse``; 1 = at the noise floor). Emitters are hidden in both
  images.

A scene stops when it has used ``--scene-budget-s``; a method whose first
render takes longer than ``--max-first-s`` is not run at higher orders of that
scene (rows marked ``skipped``). The Pareto front of every scene (the fastest
setting at each error level: no other setting is both faster and more accurate)
is printed and plotted; errors within 1 % of each other count as one level.

Frames per second of the shading stage alone at the paper's settings (Table 2):
the teapot scene (``scene_a_diffuse``) at n = 10 for every component and at
mixed orders (Fig. 1(a): lighting 9, teapot BRDF 11, the others 5; Fig. 11:
lighting 9, the three spheres' visibility at 3/5/9), at ``--fps-res`` and 1 spp.
The number of shading points (pixels × spp; ``hit_points``: those on a surface)
is printed so the FPS can be compared with the paper's (printed beside them):
PRT here shades per pixel sample, the paper per vertex.

Modules: :mod:`.render_sweep` (settings, reference, measurements),
:mod:`.render_report` (tables, CSVs), :mod:`.render_plots` (:func:`plot_pareto`,
:func:`plot_times`, also importable from here); this one is the command line.

Outputs: tables on stdout (also ``DIR/render.txt``), ``DIR/render.csv`` (all
rows), ``DIR/render_pareto.csv``, ``DIR/render_fps.csv``,
``DIR/render_pareto.png``, ``DIR/render_times.png``; copied to ``docs/bench/``
(``--docs``; empty string: no copy; ``--quick`` copies only when ``--docs`` is given).
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import time

from . import common
from .render_plots import plot_pareto, plot_times
from .render_report import report
from .render_sweep import run_fps, run_scene, scene_files

__all__ = ["build_parser", "main", "run", "report", "plot_pareto", "plot_times", "DEFAULTS", "QUICK"]


DEFAULTS = dict(res="128x96", spp=4, ref_spp=1024, orders="3,5,8,10",
                tolerances="0.1,0.03,0.01,0.003,0.001", t_fractions="0.5,0.75",
                methods="sphgrid,gaunt,recursive", fps_res="256x192", fps_repeat=5,
                scene_budget_s=150.0, max_first_s=40.0, repeat=5)
QUICK = dict(res="64x48", spp=4, ref_spp=512, orders="3,6", tolerances="0.1,0.01",
             t_fractions="0.5", methods="sphgrid,gaunt,recursive", fps_res="128x96", fps_repeat=3,
             scene_budget_s=30.0, max_first_s=15.0, repeat=2)


# ----------------------------------------------------------------------------- CLI

def build_parser(prog="python -m mi_shprod.bench render"):
    ap = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--scenes", nargs="*", help="scene stems (e.g. scene_a_diffuse or a_diffuse); "
                                                "default: every scenes/*.xml")
    common.add_output_options(ap, QUICK)
    ap.add_argument("--res", help=f"sweep resolution WxH (default {DEFAULTS['res']})")
    ap.add_argument("--spp", type=int, help=f"PRT samples per pixel (default {DEFAULTS['spp']})")
    ap.add_argument("--ref-spp", type=int, help=f"reference spp (default {DEFAULTS['ref_spp']})")
    ap.add_argument("--orders", help=f"uniform orders n (default {DEFAULTS['orders']})")
    ap.add_argument("--tolerances", help=f"auto tolerances (default {DEFAULTS['tolerances']})")
    ap.add_argument("--t-fractions", help="approximate grids t = ceil(f*(3n-2)) "
                                          f"(default {DEFAULTS['t_fractions']})")
    ap.add_argument("--methods", help=f"subset of sphgrid,gaunt,recursive (default {DEFAULTS['methods']})")
    ap.add_argument("--repeat", type=int, help=f"steady renders per setting, min reported (default {DEFAULTS['repeat']})")
    ap.add_argument("--scene-budget-s", type=float,
                    help=f"stop a scene's sweep after this many seconds (default {DEFAULTS['scene_budget_s']:.0f})")
    ap.add_argument("--max-first-s", type=float,
                    help="skip higher orders of a method whose first render took longer "
                         f"(default {DEFAULTS['max_first_s']:.0f})")
    ap.add_argument("--fps-res", help=f"FPS resolution (default {DEFAULTS['fps_res']}, 1 spp)")
    ap.add_argument("--fps-repeat", type=int, help=f"FPS steady renders (default {DEFAULTS['fps_repeat']})")
    ap.add_argument("--no-fps", action="store_true", help="skip the FPS table")
    ap.add_argument("--no-sweep", action="store_true", help="only the FPS table")
    ap.add_argument("--variant", default=None, help="Mitsuba variant (default llvm_ad_rgb, cuda_ad_rgb if present)")
    ap.add_argument("--ref-cache", default=None,
                    help="cache folder of the references (default: mi_shprod.validation.reference's, "
                         "the disk cache directory: $MI_SHPROD_CACHE, else $XDG_CACHE_HOME/mi_shprod or ~/.cache/mi_shprod; files under refs/)")
    ap.add_argument("--keep-vis-cache", action="store_true",
                    help="keep DIR/cache (visibility vectors) from an earlier run: precompute times then "
                         "show cache hits")
    ap.add_argument("--no-plot", action="store_true")
    return ap


def _fill_defaults(args):
    base = QUICK if args.quick else DEFAULTS
    if args.docs is None:   # a quick run must not replace the committed full-run tables
        args.docs = "" if args.quick else os.path.join(common.REPO, "docs", "bench")
    for k, v in base.items():
        if getattr(args, k, None) is None:
            setattr(args, k, v)
    return args


def run(args):
    """The sweep of every scene and the FPS table: (header, rows, fps_rows)."""
    import mitsuba as mi
    import drjit as dr
    from ..validation.scenefiles import pick_variant
    t_start = time.perf_counter()
    variant = pick_variant(args.variant)
    mi.set_variant(variant)
    threads, _ = common.set_threads(args.threads)
    args.threads_used = threads
    files = scene_files(args.scenes)
    res = common.parse_res(args.res, "bench render")
    bench_cache = os.path.abspath(os.path.join(args.out, "cache"))
    if not args.keep_vis_cache and os.path.isdir(bench_cache):
        shutil.rmtree(bench_cache, ignore_errors=True)
    header = dict(cpu=common.cpu_model(), cores=os.cpu_count(), threads=threads, variant=variant,
                  drjit=dr.__version__, mitsuba=mi.__version__, load_start=common.loadavg(),
                  res=f"{res[0]}x{res[1]}", spp=args.spp, ref_spp=args.ref_spp, repeat=args.repeat,
                  fps_repeat=args.fps_repeat,
                  scene_list=[os.path.splitext(os.path.basename(f))[0] for f in files])
    header["scenes"] = ", ".join(header["scene_list"])
    rows, sources = [], set()
    if not args.no_sweep:
        for f in files:
            rr, rinfo = run_scene(f, args, res, bench_cache, args.ref_cache, common.progress)
            rows += rr
            sources.add(str(rinfo.get("source")))
    header["ref_source"] = ", ".join(sorted(sources)) or "-"
    fps_rows = [] if args.no_fps else run_fps(args, common.progress, bench_cache)
    header["load_end"] = common.loadavg()
    header["elapsed_s"] = time.perf_counter() - t_start
    return header, rows, fps_rows


def main(argv=None) -> int:
    args = _fill_defaults(build_parser().parse_args(argv))
    header, rows, fps_rows = run(args)
    report(header, rows, fps_rows, args.out, docs_dir=args.docs or None, plot=not args.no_plot)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
