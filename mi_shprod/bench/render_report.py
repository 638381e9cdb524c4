"""Tables and files of ``bench render``: the per-scene sweep tables, the Pareto
fronts and the FPS table on stdout and in ``render.txt``, the CSVs
(``render.csv``, ``render_pareto.csv``, ``render_fps.csv``) and the figures of
:mod:`mi_shprod.bench.render_plots`."""
from __future__ import annotations

import os
import shutil

from . import common
from .render_plots import plot_pareto, plot_times

PAPER_TABLE2 = [  # (setting, vertices, FPS of 'ours accurate' on the paper's GPU)
    ("n=10, Bunny & Teapot (Table 2a)", 45488, 108.29),
    ("generalized: Dragon & Lucy & Teapot, L9 (Fig. 1a)", 100781, 171.18),
    ("generalized: Three balls, L9 OOF 3/5/9 (Fig. 11)", 36945, 145.56),
]

FIELDS = ["scene", "family", "setting", "method", "grid_t", "order", "tolerance", "n_L", "n_V", "n_rho",
          "t_used", "t_exact", "groups", "width", "height", "spp", "shading_points", "hit_points",
          "precompute_s", "precompute_cold_s", "vis_cached", "first_render_s", "shading_s",
          "shading_median_s", "fps", "mpoints_per_s", "rel_mse", "psnr", "mean_err", "excess", "mask_pixels",
          "ref_spp", "ref_noise_rel_mse", "pareto", "threads", "status"]
FPS_FIELDS = ["scene", "setting", "method", "n_L", "n_V", "n_rho", "t_used", "width", "height", "spp",
              "shading_points", "hit_points", "precompute_s", "first_render_s", "shading_s",
              "shading_median_s", "fps", "mpoints_per_s", "baseline_s", "kernel_launches", "jit_kernels",
              "memcpy", "memset", "jit_exec_ms", "max_kernel_ms", "host_ms", "threads", "status"]


SWEEP_COLS = [("setting", "setting", None), ("n_L", "n_L", None), ("n_V", "n_V", None),
              ("n_rho", "n_rho", None), ("t_used", "t", None), ("precompute_cold_s", "precomp cold[s]", "{:.2f}"),
              ("first_render_s", "first[s]", "{:.2f}"), ("shading_s", "frame[s]", "{:.3f}"),
              ("fps", "FPS", "{:.1f}"), ("rel_mse", "rel MSE", "{:.2e}"), ("psnr", "PSNR[dB]", "{:.1f}"),
              ("excess", "excess", "{:.1f}"), ("front", "front", None), ("status", "status", None)]
PARETO_COLS = [("scene", "scene", None), ("setting", "setting", None), ("n_L", "n_L", None),
               ("n_V", "n_V", None), ("n_rho", "n_rho", None), ("t_used", "t", None),
               ("shading_s", "frame[s]", "{:.3f}"), ("fps", "FPS", "{:.1f}"),
               ("precompute_cold_s", "precomp cold[s]", "{:.2f}"), ("rel_mse", "rel MSE", "{:.2e}"),
               ("psnr", "PSNR[dB]", "{:.1f}"), ("excess", "excess", "{:.1f}")]
FPS_COLS = [("scene", "scene", None), ("setting", "setting", None), ("n_L", "n_L", None),
            ("n_V", "n_V", None), ("n_rho", "n_rho", None), ("t_used", "t", None),
            ("shading_points", "points", None), ("hit_points", "hits", None),
            ("shading_s", "frame[s]", "{:.4f}"), ("fps", "FPS", "{:.1f}"),
            ("mpoints_per_s", "Mpts/s", "{:.2f}"), ("baseline_s", "aov[s]", "{:.4f}"),
            ("jit_kernels", "JIT", None), ("kernel_launches", "launches", None), ("memcpy", "memcpy", None),
            ("memset", "memset", None),
            ("max_kernel_ms", "max kern[ms]", "{:.1f}"), ("jit_exec_ms", "JIT sum[ms]", "{:.1f}"),
            ("host_ms", "host[ms]", "{:.1f}")]


def report(header, rows, fps_rows, out_dir, docs_dir=None, plot=True, file=None):
    buf, p, f = common.tee(file)
    p(f"# mi_shprod render benchmark: shprt vs path (max_depth=2) on {header['scenes']}")
    p(f"# machine: {header['cpu']}, {header['cores']} CPU cores shared with other jobs; Dr.Jit LLVM "
      f"({header['variant']}), {header['threads']} threads; drjit {header['drjit']}, "
      f"mitsuba {header['mitsuba']}; load average start {header['load_start']}, end {header['load_end']}; "
      f"elapsed {header['elapsed_s']:.0f} s")
    p(f"# sweep: {header['res']} px, {header['spp']} spp (PRT); reference: path max_depth=2, "
      f"{header['ref_spp']} spp, cached on disk ({header['ref_source']}); emitters hidden in both")
    p("# precomp cold: the prepare stage (lighting, BRDF, visibility) of the first setting with these "
      "visibility orders (not cached); "
      "first: first shading pass (trace + compile/kernel-cache load); frame: steady shading time per "
      f"frame, min of {header['repeat']} renders with the precompute kept; FPS = 1/frame")
    p("# rel MSE = sum (x-r)^2 / sum r^2 (linear RGB); PSNR = 10 log10(peak^2/MSE), peak = reference max; "
      "excess = rel MSE / the reference's own noise rel. MSE (1 = at the noise floor); "
      "over the metric pixels (pixels wholly inside one shape); front: * = on the Pareto front")
    p("# timings are from one run on a shared machine: compare within a table, do not take them as exact")
    for stem in header["scene_list"]:
        rr = [dict(r, front="*" if r.get("pareto") else "") for r in rows if r["scene"] == stem]
        if not rr:
            continue
        noise = rr[0].get("ref_noise_rel_mse")
        p("")
        p(f"## {stem}  ({rr[0]['width']}x{rr[0]['height']} px x {rr[0]['spp']} spp = "
          f"{rr[0]['shading_points']} shading points, ~{rr[0]['hit_points']} on surfaces; "
          f"{rr[0].get('mask_pixels')} metric pixels; reference noise rel. MSE {common.fmt(noise, '{:.1e}')})")
        common.print_table(rr, SWEEP_COLS, file=f)
    front = sorted((r for r in rows if r.get("pareto")),
                   key=lambda r: (header["scene_list"].index(r["scene"]), r["shading_s"]))
    p("")
    p("## Pareto front per scene (fastest setting for each error level; frame = steady shading s/frame)")
    common.print_table(front, PARETO_COLS, file=f)
    if fps_rows:
        p("")
        p(f"## FPS of the shading stage alone ({fps_rows[0]['width']}x{fps_rows[0]['height']} px, 1 spp = "
          f"{fps_rows[0]['shading_points']} shading points; hits = those on a surface, the ones PRT shades; "
          f"frame = min of {header['fps_repeat']} steady renders)")
        p("# aov[s]: the same frame with Mitsuba's aov integrator (camera rays + intersection + film only); "
          "JIT / launches: Dr.Jit JIT kernels / all launches (incl. memcpy/memset) per frame; "
          "max kern / JIT sum: their execution times; host: wall time minus all kernel time "
          "(Python tracing, scheduling)")
        common.print_table(fps_rows, FPS_COLS, file=f)
        p("# compare per shading point: shprt shades every camera sample (the 'points' above), the paper every "
          "vertex; paper (Table 2, 'ours accurate', GPU): " + "; ".join(
            f"{s}: {v} vertices at {fp} FPS = {v * fp / 1e6:.2f} M points/s" for s, v, fp in PAPER_TABLE2))
    os.makedirs(out_dir, exist_ok=True)
    files = []
    csv_path = os.path.join(out_dir, "render.csv")
    common.write_csv(csv_path, rows, FIELDS)
    files.append(csv_path)
    pc = os.path.join(out_dir, "render_pareto.csv")
    common.write_csv(pc, front, FIELDS)
    files.append(pc)
    if fps_rows:
        fc = os.path.join(out_dir, "render_fps.csv")
        common.write_csv(fc, fps_rows, FPS_FIELDS)
        files.append(fc)
    if plot:
        for fn, name in ((plot_pareto, "render_pareto.png"), (plot_times, "render_times.png")):
            png = os.path.join(out_dir, name)
            try:
                fn(header, rows, png)
                files.append(png)
            except Exception as ex:  # pragma: no cover
                p(f"# plot {name} failed: {type(ex).__name__}: {ex}")
    txt = os.path.join(out_dir, "render.txt")
    files.append(txt)
    p("")
    for fp in files:
        p(f"# wrote {fp}")
    if docs_dir:
        p(f"# copied to {docs_dir}/")
    with open(txt, "w") as fh:
        fh.write(buf.getvalue())
    if docs_dir:
        os.makedirs(docs_dir, exist_ok=True)
        for fp in files:
            shutil.copy2(fp, os.path.join(docs_dir, os.path.basename(fp)))
    return files
