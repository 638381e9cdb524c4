r"""The table and plot of ``python -m mi_shprod.bench indirect`` (:mod:`.indirect`)."""
from __future__ import annotations

import os
import sys

import numpy as np

from . import common

# the columns and constants of the benchmark (mi_shprod.bench.indirect imports them)
RELIT_DEG = 30.0        # the envmap's further rotation per relit frame
RELIT_LIMIT = 2.0       # the brief: a relit frame costs at most twice a warm one
FIELDS = ["scene", "vertices", "floor", "nodes", "n_L", "max_depth", "bounces", "converged", "added_pct",
          "samples", "rays", "hits", "hit_frac", "first_s", "indirect_s", "transfer_s", "compile_s",
          "direct_prepare_s", "vis_cached", "transfer_cached", "transfer_bytes", "bytes_per_node",
          "rss_load_mb", "rss_direct_mb", "rss_peak_mb", "rss_increase_mb", "rss_bytes_per_node",
          "width", "height", "spp", "warm_med_s", "warm_min_s", "warm_shading_s", "warm_compiled", "relit_med_s",
          "relit_min_s", "relit_update_ms", "relit_prepare_ms", "relit_shading_s", "relit_compile_ms", "relit_compiled",
          "relit_first_s", "relit_warm_ratio", "relit_warm_min_ratio", "relit_nocompile_ratio", "relit_ok", "relit", "warm_vs_direct",
          "relit_vs_direct", "direct_warm_med_s", "direct_relit_med_s", "threads", "blas_threads", "wall_s",
          "status"]
PRE_COLS = [("scene", "scene", None), ("vertices", "vertices", None), ("nodes", "nodes", None),
            ("max_depth", "max_depth", None), ("bounces", "bounces", None), ("added_pct", "added[%]", None),
            ("rays", "rays", None), ("hit_frac", "hits", "{:.1%}"), ("direct_prepare_s", "direct[s]", "{:.2f}"),
            ("indirect_s", "indirect[s]", "{:.2f}"), ("transfer_s", "transfer[s]", "{:.2f}"),
            ("compile_s", "compile[s]", "{:.2f}"), ("bytes_per_node", "B/node", "{:.0f}"),
            ("transfer_bytes", "transfer[MB]", None), ("rss_direct_mb", "RSS direct[MB]", "{:.0f}"),
            ("rss_increase_mb", "RSS +[MB]", "{:.0f}"), ("rss_bytes_per_node", "RSS+ B/node", "{:.0f}"),
            ("status", "status", None)]
FRAME_COLS = [("scene", "scene", None), ("max_depth", "max_depth", None), ("bounces", "bounces", None),
              ("warm_med_s", "warm[ms]", None), ("warm_shading_s", "warm shade[ms]", None),
              ("relit_med_s", "relit[ms]", None), ("relit_update_ms", "update[ms]", "{:.1f}"),
              ("relit_compile_ms", "compile[ms]", "{:.1f}"), ("relit_prepare_ms", "prep[ms]", "{:.1f}"),
              ("relit_shading_s", "shade[ms]", None), ("relit_warm_ratio", "relit/warm", "{:.2f}"),
              ("relit_warm_min_ratio", "min/min", "{:.2f}"), ("relit_nocompile_ratio", "-compile", "{:.2f}"),
              ("relit_ok", "<=2x", None), ("relit", "relit", None), ("direct_warm_med_s", "direct warm[ms]", None),
              ("direct_relit_med_s", "direct relit[ms]", None), ("warm_vs_direct", "warm/direct", "{:.2f}"),
              ("relit_vs_direct", "relit/direct", "{:.2f}")]


def _mb(b):
    return None if b is None else b / 2 ** 20



def _display(rows):
    """Copies of the rows with the table's units (ms, MB) and '-' where a direct-only
    row has no interreflection."""
    out = []
    for r in rows:
        r = dict(r)
        for k in ("warm_med_s", "warm_shading_s", "relit_med_s", "relit_shading_s", "direct_warm_med_s",
                  "direct_relit_med_s"):
            if common.finite(r.get(k)) is not None:
                r[k] = f"{1e3 * r[k]:.1f}"
        if common.finite(r.get("transfer_bytes")) is not None:
            r["transfer_bytes"] = f"{_mb(r['transfer_bytes']):.1f}"
        if r.get("max_depth") != 2:        # the direct-only precompute (visibility computed) is the depth-2 row's
            r["direct_prepare_s"] = None
        if common.finite(r.get("rays")) is not None:
            r["rays"] = f"{r['rays'] / 1e6:.2f}M"
        out.append(r)
    return out


def report(header, rows, out_dir, docs_dir=None, plot=True, file=None):
    """The tables on stdout and in ``indirect.txt``, the CSV and the plot; copied to
    ``docs_dir`` when given. Returns the paths written."""
    buf, p, f = common.tee(file)
    p(f"# mi_shprod indirect benchmark: shprt interreflection (max_depth {header['depths']}; "
      f"{header['scenes']}), each (scene, max_depth) in a fresh process")
    p(f"# machine: {header['cpu']}, {header['cores']} CPU cores shared with other jobs, no GPU used; Dr.Jit LLVM "
      f"({header.get('variant', '?')}), {header.get('threads', '?')} threads, BLAS (numpy) "
      f"{header.get('blas_threads', '?')} threads; drjit {header.get('drjit', '?')}, "
      f"mitsuba {header.get('mitsuba', '?')}; load average start {header['load_start']}, end {header['load_end']}; "
      f"elapsed {header['elapsed_s']:.0f} s")
    p(f"# diffuse blob (+ diffuse floor: a rectangle, bounced light on its (u, v) grid) under scenes/assets/env_bl5.exr; "
      f"indirect_samples {header['samples']}; default tolerance; {header['res']} px, {header['spp']} spp")
    p("")
    p("# (a) precompute and memory of the interreflected transfer (first frame of max_depth; visibility loaded "
      "from the run's disk cache)")
    p("# direct: precompute of a direct-only frame (max_depth 2 row: visibility computed; other rows: loaded); "
      "indirect = plan.timings['indirect'] (transfer + cache write + view); transfer = IndirectTransfer.seconds "
      "(rays + bounces); compile: Dr.Jit compilation in that frame")
    p("# added: ||T_b|| / ||T_0|| per bounce; hit: share of the cast rays that hit a surface; nodes: mesh vertices "
      "+ floor grid nodes; B/node = memory_bytes() / nodes")
    p("# RSS: HOST memory, peak resident set (ru_maxrss) of the child process: direct = after the direct-only frame, "
      "+ = peak after the max_depth frame minus direct (the precompute's peak beyond a direct frame)")
    p("")
    common.print_table(_display(rows), PRE_COLS, file=f)
    p("")
    p("# (b) per-frame cost (each child also keeps a max_depth 2 integrator: both render every frame, in "
      "alternating order)")
    p(f"# warm = median of {header['warm']} unchanged frames (second and later renders); "
      f"relit = median of {header['relit']} frames that each turn the envmap a further {RELIT_DEG:g} deg about z "
      "(from setting params to the numpy image), after one untimed turn")
    p("# per relit frame (medians): update = setting params[env.to_world] + params.update(), compile = Dr.Jit "
      "compilation in the frame (kernel history), prep / shade = integ.timings['prepare'] / ['shading']")
    p(f"# relit/warm: median relit / median warm frame (<=2x: at most {RELIT_LIMIT:g}); min/min: fastest relit / "
      "fastest warm frame; -compile: median (relit frame - its compilation) / warm; relit: frames whose lighting "
      "was rotated; warm/direct, relit/direct: against the direct-only (max_depth 2) integrator's frames, "
      "rendered in the same process, interleaved")
    p("")
    common.print_table(_display(rows), FRAME_COLS, file=f)
    p("")
    p("# timings are from one run on a shared machine: compare within a table, do not take them as exact")
    os.makedirs(out_dir, exist_ok=True)
    paths = [os.path.join(out_dir, n) for n in ("indirect.csv", "indirect.txt")]
    common.write_csv(paths[0], rows, FIELDS)
    with open(paths[1], "w") as fh:
        fh.write(buf.getvalue())
    if plot and any(common.finite(r.get("indirect_s")) for r in rows):
        png = os.path.join(out_dir, "indirect.png")
        plot_indirect(header, rows, png)
        paths.append(png)
    return common.publish(paths, docs_dir)


def plot_indirect(header, rows, path):
    """Left: precompute seconds of the interreflected transfer (``indirect_s``) against
    the bounces, a line per scene (fixed ``max_depth`` as dots, ``-1`` as a star at the
    bounces it added). Right: the precompute's peak host memory (RSS increase) and the
    transfer's size. Draws the rows of :func:`run` or of ``indirect.csv``; saves to
    ``path`` (and closes the figure) when given, else returns the figure."""
    import matplotlib
    if "matplotlib.pyplot" not in sys.modules:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def num(v):
        return common.finite(v)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    for i, s in enumerate(scenes):
        c = f"C{i}"
        rr = [r for r in rows if r["scene"] == s and num(r.get("indirect_s")) and num(r.get("bounces"))]
        fixed = sorted((r for r in rr if int(float(r["max_depth"])) != -1), key=lambda r: num(r["bounces"]))
        allb = [r for r in rr if int(float(r["max_depth"])) == -1]
        lab = f"{s} ({rr[0]['nodes'] if rr else '?'} nodes)"
        if fixed:
            b = [num(r["bounces"]) for r in fixed]
            a1.plot(b, [num(r["indirect_s"]) for r in fixed], "o-", color=c, label=lab)
            a1.plot(b, [num(r["transfer_s"]) or np.nan for r in fixed], ".:", color=c, alpha=0.7)
            a2.plot(b, [num(r.get("rss_increase_mb")) or np.nan for r in fixed], "o-", color=c, label=f"{s}: peak RSS +")
            a2.plot(b, [(num(r.get("transfer_bytes")) or np.nan) / 2 ** 20 for r in fixed], "s--", color=c,
                    alpha=0.7, label=f"{s}: transfer memory_bytes")
        base = [r for r in rows if r["scene"] == s and int(float(r["max_depth"])) == 2
                and num(r.get("direct_prepare_s"))]
        if base:
            a1.axhline(num(base[0]["direct_prepare_s"]), color=c, ls="--", lw=1, alpha=0.6)
        for r in allb:
            a1.plot([num(r["bounces"])], [num(r["indirect_s"])], "*", color=c, ms=14, mec="k")
            a1.annotate("-1", (num(r["bounces"]), num(r["indirect_s"])), textcoords="offset points", xytext=(6, 6),
                        fontsize=8)
            a2.plot([num(r["bounces"])], [num(r.get("rss_increase_mb")) or np.nan], "*", color=c, ms=14, mec="k")
    a1.plot([], [], "k*", ms=10, label="max_depth -1 (at its bounce count)")
    a1.plot([], [], "k.:", label="transfer_s (rays + bounces)")
    a1.plot([], [], "k--", lw=1, alpha=0.6, label="direct-only precompute (max_depth 2)")
    a1.set_xlabel("interreflection bounces (max_depth - 2)")
    a1.set_ylabel("precompute of the transfer [s] (indirect_s)")
    a1.set_yscale("log")
    a1.grid(alpha=0.3, which="both")
    a1.legend(fontsize=7)
    a2.set_xlabel("interreflection bounces (max_depth - 2)")
    a2.set_ylabel("host memory [MB]")
    a2.set_yscale("log")
    a2.grid(alpha=0.3, which="both")
    a2.legend(fontsize=7)
    from matplotlib.ticker import FormatStrFormatter, LogLocator, MaxNLocator
    for a in (a1, a2):
        a.xaxis.set_major_locator(MaxNLocator(integer=True))
        a.yaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
        a.yaxis.set_major_formatter(FormatStrFormatter("%g"))
        a.yaxis.set_minor_formatter(FormatStrFormatter(""))
    fig.suptitle(f"shprt interreflection precompute: indirect_samples {header.get('samples')}, "
                 f"{header.get('threads')} threads ({header.get('cpu', '')}, {header.get('cores')} shared cores)",
                 fontsize=9)
    fig.tight_layout()
    if path is None:
        return fig
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return None


# ----------------------------------------------------------------------------- CLI

