"""relight: frames per second of ``shprt`` while the environment rotates (paper Table 2(a)).

For every configuration (``--configs``, :mod:`mi_shprod.scenegen.relight`: about
45k vertices at all orders 10 and about 99k vertices at all orders 15, each
``diffuse`` and ``glossy``), shading mode (``--modes``: ``pixel`` = every camera
sample, ``vertex`` = every mesh vertex, interpolated: the integrator's
``shading`` property) and product method
(``--methods``: ``sphgrid``, ``gaunt``), one integrator (light, visibility and
BRDF order = the configuration's order, exact grid)

1. renders the first frame: ``precompute_s`` (the integrator's ``prepare`` stage:
   lighting projection, BRDF orders, visibility; the visibility vectors go to a
   private cache ``DIR/cache``, emptied at the start, so the first run of each
   geometry pays for them: ``vis_cached``) and ``first_s`` (the whole first frame,
   precomputation and kernel compilation -- or a load from Dr.Jit's kernel
   cache -- included);
2. renders ``--warm`` unchanged frames: ``warm_*`` (change detection finds
   nothing, the shading runs again);
3. rotates the envmap about the world z axis through 360° over ``--frames``
   frames, the Mitsuba way::

       params = mi.traverse(scene)
       params['env.to_world'] = mi.Transform4f().rotate([0, 0, 1], angle) @ T0
       params.update()
       img = np.array(mi.render(scene, integrator=integ, spp=spp, seed=0))

   and times every frame (``frame``, wall clock, from setting the parameter to the
   image in numpy) split into ``update`` (``params.update()`` and the integrator's
   ``prepare`` stage less the lighting: change detection, groups), ``lighting``
   (``integ.timings['precompute.lighting']``: the SH rotation of the lighting, or
   a re-projection), ``shading`` (``integ.timings['shading']``: the shading pass,
   evaluated) and ``image`` (the copy to numpy). ``relit`` counts the frames whose
   lighting the integrator rotated instead of re-projecting
   (``integ.state.changes.lighting.relit`` of a new plan: a frame whose change
   the integrator did not see keeps the previous plan, and is not counted). The last frame is at
   360°, the starting orientation, so ``closure`` = max |frame_N − frame_0| /
   max frame_0 checks that the relit lighting came back (float32 rounding: ~1e-6).

``--relit-transfer on,off`` runs each variant with shprt's ``relit_transfer`` on (the
default: from the second relit frame on, vertex-shaded groups are a dot product
with their kept transfer, :mod:`mi_shprod.prt.shading.relit`) and off (the product
every frame: what measures the product methods themselves); the ``transfer`` column
says which. ``--freeze on,off`` likewise for shprt's ``freeze`` property (vertex
frames' camera pass replayed by ``dr.freeze``, :mod:`mi_shprod.prt.shading.frozen`,
or traced every frame); the ``freeze`` column says which, and ``frozen`` how many
relit frames were replayed.

Per run: median and minimum frame time, FPS = 1 / median frame (``fps_best`` =
1 / min), and ``relit/warm`` = median relit frame / median warm frame (how much
a rotation costs over an unchanged frame). Every frame uses seed 0 (the pixel
jitter stays put, as in an animation). A run whose warm and relit frames pass
``--run-budget-s`` stops early (``frames_done`` < ``frames``; at least one relit
frame); a run whose first frame's shading takes longer than ``--max-frame-s`` gets
one warm frame, and one whose median relit frame does skips the later runs of its
method at its order (e.g. ``gaunt`` at n = 15, whose kernel loops over the Gaunt
tensor: seconds per frame here), saying so in ``status``. The paper's
Table 2(a) FPS (GPU, per-vertex shading) are in the CSV for reference.

Outputs: the table on stdout (also ``DIR/relight.txt``), ``DIR/relight.csv`` (one
row per run), ``DIR/relight_frames.csv`` (one row per frame), ``DIR/relight.png``
(FPS and the per-frame time split); copied to ``docs/bench/`` (``--docs``; empty:
no copy; with ``--quick`` only when ``--docs`` is given).

``--light area``: a rectangular area light moves every frame instead (the paper's
Fig. 8(b)-style setting; :mod:`mi_shprod.bench.relight_area`, its own table and CSVs).
"""
from __future__ import annotations

import argparse
import gc
import os
import sys
import time

import numpy as np

from . import common
from . import relight_area as _area
from .dynamic import kernel_stats


DEFAULTS = dict(frames=8, warm=3, modes="pixel,vertex", methods="sphgrid,gaunt",
                configs="n10_45k_diffuse,n10_45k_glossy,n15_99k_diffuse,n15_99k_glossy",
                res="96x72", spp=1, run_budget_s=25.0, max_frame_s=2.0)
QUICK = dict(frames=3, warm=2, modes="pixel,vertex", methods="sphgrid,gaunt",
             configs="tiny_diffuse,tiny_glossy", res="32x24", spp=1, run_budget_s=10.0, max_frame_s=2.0)
MODES = ("pixel", "vertex")
METHODS = ("sphgrid", "gaunt", "recursive")

FIELDS = ["config", "geometry", "material", "order", "vertices", "mode", "method", "transfer", "freeze", "width", "height",
          "spp",
          "shading_points", "precompute_s", "vis_cached", "first_s", "warm_med_s", "warm_min_s",
          "frames", "frames_done", "frame_med_s", "frame_min_s", "fps", "fps_best", "warm_fps",
          "relit_warm_ratio", "lighting_med_ms", "update_med_ms", "shading_med_s", "image_med_ms",
          "relit", "frozen", "compiled_first", "compiled_later", "closure", "paper_vertices", "paper_fps_trad", "paper_fps_shfft", "paper_fps_ours",
          "threads", "status"]
FRAME_FIELDS = ["config", "mode", "method", "transfer", "freeze", "frame", "angle_deg", "frame_s", "update_s", "lighting_s",
                "shading_s", "image_s", "relit", "frozen", "compiled", "reused"]
COLS = [("config", "config", None), ("vertices", "vertices", None), ("mode", "mode", None),
        ("method", "method", None), ("transfer", "transfer", None), ("freeze", "freeze", None),
        ("shading_points", "points", None),
        ("precompute_s", "precomp[s]", "{:.2f}"), ("first_s", "first[s]", "{:.2f}"),
        ("frames_done", "frames", None), ("lighting_med_ms", "light[ms]", "{:.2f}"),
        ("update_med_ms", "update[ms]", "{:.1f}"), ("shading_med_s", "shade[s]", "{:.3f}"),
        ("image_med_ms", "image[ms]", "{:.2f}"), ("frame_med_s", "frame med[s]", "{:.3f}"),
        ("frame_min_s", "min[s]", "{:.3f}"), ("fps", "FPS", "{:.2f}"), ("warm_med_s", "warm[s]", "{:.3f}"),
        ("relit_warm_ratio", "relit/warm", "{:.2f}"), ("relit", "relit", None), ("frozen", "frozen", None),
        ("compiled_first", "compiled 1st", None), ("compiled_later", "compiled later", None),
        ("closure", "closure", "{:.0e}"), ("status", "status", None)]


# ----------------------------------------------------------------------------- helpers

def mode_props(mode: str) -> dict:
    """The integrator properties of a shading mode (``pixel`` | ``vertex``)."""
    return {"shading": mode}


# ----------------------------------------------------------------------------- one run

def run_one(scene, key, T0, config, mode, method, args, cache_dir, log, transfer="on", freeze="off"):
    """Precompute, warm frames and the rotation loop for one (configuration, mode,
    method, ``transfer``: the ``relit_transfer`` property on / off): (summary row,
    frame rows)."""
    import mitsuba as mi
    import drjit as dr
    from ..scenegen import relight as SR
    geo, mat = SR.parse_config(config)
    W, H = args.res_wh
    vcount = sum(int(s.vertex_count()) for s in scene.shapes() if s.is_mesh())
    row = dict(config=config, geometry=geo.name, material=mat, order=geo.order, vertices=vcount, mode=mode,
               method=method, transfer=transfer, freeze=freeze, width=W, height=H, spp=args.spp, frames=args.frames, threads=args.threads_used,
               shading_points=(W * H * args.spp if mode == "pixel" else vcount), **SR.paper_row(config))
    frames = []
    props = {**mode_props(mode), "relit_transfer": transfer == "on", "freeze": freeze == "on"}
    params = mi.traverse(scene)
    params[key] = mi.Transform4f(T0)
    params.update()
    integ = None
    try:
        integ = mi.load_dict({"type": "shprt", "progress": False, "cache": True, "cache_dir": cache_dir,
                              **SR.integrator_props(config, method=method), **props})

        def render():
            t0 = time.perf_counter()
            img = mi.render(scene, integrator=integ, spp=args.spp, seed=0)
            t1 = time.perf_counter()
            arr = np.array(img)
            dr.sync_thread()
            return arr, t1 - t0, time.perf_counter() - t1

        arr0, t_r, t_i = render()
        row["first_s"] = t_r + t_i
        row["precompute_s"] = integ.timings.get("prepare")
        row["vis_cached"] = int(all(e.vis.cached for e in integ.state.entries))
        slow = row["first_s"] - (row["precompute_s"] or 0.0) > args.max_frame_s
        warm = []
        t_loop = time.perf_counter()
        for _ in range(1 if slow else args.warm):
            _, t_r, t_i = render()
            warm.append(t_r + t_i)
        for i in range(1, args.frames + 1):
            angle = 360.0 * i / args.frames
            t0 = time.perf_counter()
            dr.kernel_history_clear()
            with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
                params[key] = common.z_rotation(angle, args.axis) @ mi.Transform4f(T0)
                params.update()
                t_upd = time.perf_counter() - t0
                before = integ.state
                arr, t_r, t_i = render()
                frame_s = time.perf_counter() - t0
                compiled = kernel_stats(dr.kernel_history())["compiled"]
            tm = integ.timings
            # a new plan = the change was seen; else the plan and its timings are the last frame's
            changed = integ.state is not before
            light = float(tm.get("precompute.lighting", 0.0)) if changed else 0.0
            ch = integ.state.changes
            reused = ch.reused() if changed else ["(no change detected)"]
            frames.append(dict(config=config, mode=mode, method=method, frame=i, angle_deg=angle,
                               frame_s=frame_s, update_s=t_upd + max(0.0, tm.get("prepare", 0.0) - light),
                               lighting_s=light, shading_s=float(tm.get("shading", 0.0)), image_s=t_i,
                               reused="; ".join(reused), relit=int(changed and ch.lighting.relit),
                               frozen=int(tm.get("frozen") == "replayed"),
                               compiled=compiled))
            if i == args.frames:
                row["closure"] = float(np.abs(arr - arr0).max() / max(float(np.abs(arr0).max()), 1e-30))
            if time.perf_counter() - t_loop > args.run_budget_s and i < args.frames:
                break
        ft = [f["frame_s"] for f in frames]
        row.update(
            warm_med_s=common.median(warm), warm_min_s=min(warm) if warm else None, frames_done=len(frames),
            frame_med_s=common.median(ft), frame_min_s=min(ft), fps=1.0 / common.median(ft), fps_best=1.0 / min(ft),
            warm_fps=1.0 / common.median(warm) if warm else None,
            relit_warm_ratio=common.median(ft) / common.median(warm) if warm else None,
            lighting_med_ms=1e3 * common.median([f["lighting_s"] for f in frames]),
            update_med_ms=1e3 * common.median([f["update_s"] for f in frames]),
            shading_med_s=common.median([f["shading_s"] for f in frames]),
            image_med_ms=1e3 * common.median([f["image_s"] for f in frames]),
            relit=f"{sum(f['relit'] for f in frames)}/{len(frames)}",
            frozen=f"{sum(f['frozen'] for f in frames)}/{len(frames)}",
            compiled_first=frames[0]["compiled"], compiled_later=sum(f["compiled"] for f in frames[1:]))
        row["status"] = "ok" if len(frames) == args.frames else \
            f"ok (stopped after {len(frames)} frames: --run-budget-s {args.run_budget_s:g})"
    except Exception as ex:
        row["status"] = f"error: {type(ex).__name__}: {str(ex).splitlines()[0][:160] if str(ex) else ''}"
    finally:
        params[key] = mi.Transform4f(T0)
        params.update()
        integ = None
        gc.collect()
    return row, frames


# ----------------------------------------------------------------------------- the benchmark

def run(args, log=common.progress):
    """Every (configuration, mode, method): (header, rows, frame rows)."""
    import mitsuba as mi
    from ..validation.scenefiles import envmap_param
    from ..scenegen import relight as SR
    t_start = time.perf_counter()
    configs, modes, cache_dir, header = _area.start(args)
    methods = common.choice_list(args.methods, METHODS, "method", command="bench relight")
    transfers = common.choice_list(args.relit_transfer, ("on", "off"), "relit_transfer", command="bench relight")
    freezes = common.choice_list(args.freeze, ("on", "off"), "freeze", command="bench relight")
    header.update(run_budget_s=args.run_budget_s, max_frame_s=args.max_frame_s)
    rows, frames = [], []
    slow = {}       # (method, order) -> median frame time of a run slower than --max-frame-s
    for c in configs:
        t0 = time.perf_counter()
        scene = mi.load_dict(SR.relight_scene(c, res=args.res_wh, spp=args.spp, asset_dir=args.asset_dir))
        emitter, key = envmap_param(scene)
        T0 = mi.Transform4f(mi.traverse(scene)[key])
        log(f"{c}: scene loaded in {time.perf_counter() - t0:.1f} s "
            f"({sum(int(s.vertex_count()) for s in scene.shapes() if s.is_mesh())} vertices; envmap '{key}')")
        for mode in modes:
            for method in methods:
                for tr in transfers:
                    for fz in freezes:
                        _run_variant(scene, key, T0, c, mode, method, tr, args, cache_dir, log, slow, rows, frames,
                                     freeze=fz)
        scene = None
        gc.collect()
    header["load_end"] = common.loadavg()
    header["elapsed_s"] = time.perf_counter() - t_start
    return header, rows, frames


def _run_variant(scene, key, T0, c, mode, method, tr, args, cache_dir, log, slow, rows, frames, freeze="off"):
    """One run (configuration ``c``, mode, method, relit transfer ``tr``, ``freeze``)
    appended to ``rows`` / ``frames``, or its skip row when its method was too slow
    at its order (``slow``: (method, order, transfer, freeze) -> median frame time)."""
    from ..scenegen import relight as SR
    geo, mat = SR.parse_config(c)
    order = geo.order
    label = f"{c} | {mode:<6} | {method:<8} | transfer {tr:<3} | freeze {freeze:<3} |"
    if (method, order, tr, freeze) in slow:
        row = dict(config=c, geometry=geo.name, material=mat, order=order, mode=mode, method=method, transfer=tr,
                   freeze=freeze, frames=args.frames,
                   status=f"skipped: a {method} frame at n={order} took "
                          f"{slow[method, order, tr, freeze]:.1f} s > --max-frame-s {args.max_frame_s:g}")
        rows.append(row)
        log(f"  {label} {row['status']}")
        return
    row, fr = run_one(scene, key, T0, c, mode, method, args, cache_dir, log, transfer=tr, freeze=freeze)
    rows.append(row)
    frames += [dict(f, transfer=tr, freeze=freeze) for f in fr]
    if (row.get("frame_med_s") or 0.0) > args.max_frame_s:
        slow[method, order, tr, freeze] = row["frame_med_s"]
    log(f"  {label} "
        + (f"precomp {common.fmt(row.get('precompute_s'))} s, first {common.fmt(row.get('first_s'))} s, "
           f"frame {common.fmt(row.get('frame_med_s'))} s ({common.fmt(row.get('fps'))} FPS), "
           f"warm {common.fmt(row.get('warm_med_s'))} s" if str(row.get("status", "")).startswith("ok")
           else row.get("status", "")))

def report(header, rows, frames, out_dir, docs_dir=None, plot=True, file=None):
    """Table on stdout and in ``relight.txt``, the CSVs and the plot; copied to
    ``docs_dir`` when given. Returns the paths written."""
    buf, p, f = common.tee(file)
    p("# mi_shprod relight benchmark: shprt frames while the envmap rotates about world z "
      f"(360 deg over {header['frames']} frames; {header['configs']})")
    p(f"# machine: {header['cpu']}, {header['cores']} CPU cores shared with other jobs; Dr.Jit LLVM "
      f"({header['variant']}), {header['threads']} threads; drjit {header['drjit']}, mitsuba {header['mitsuba']}; "
      f"load average start {header['load_start']}, end {header['load_end']}; elapsed {header['elapsed_s']:.0f} s")
    p(f"# {header['res']} px, {header['spp']} spp; all orders = the configuration's order, exact grid; "
      f"points: shading points per frame (pixel: camera samples; vertex: mesh vertices)")
    p("# precomp: prepare stage of the first frame (visibility cached after the first run of a geometry); "
      "first: whole first frame (precompute + kernel compilation or kernel-cache load)")
    p("# per relit frame (median): light = integ.timings['precompute.lighting'] (SH rotation), update = "
      "params.update() + the rest of prepare (change detection, groups), shade = integ.timings['shading'], "
      "image = copy to numpy; frame = wall clock of all of it; FPS = 1 / median frame")
    p("# compiled 1st / later: Dr.Jit kernels compiled (in neither kernel cache) in the first relit frame / "
      "in all later ones (kernel history)")
    p(f"# warm: median of {header['warm']} unchanged frames; relit/warm = median relit frame / warm frame; "
      "relit = frames whose lighting was rotated, not re-projected; closure = max|frame(360 deg) - frame(0)| "
      "/ max frame(0)")
    p(f"# a run stops after --run-budget-s {header['run_budget_s']:g} s of warm + relit frames; one whose median "
      f"frame exceeds --max-frame-s {header['max_frame_s']:g} s skips the later runs of its method at its order")
    p("# timings are from one run on a shared machine: compare within a table, do not take them as exact")
    p("")
    common.print_table(rows, COLS, file=f)
    paper = [r for r in rows if r.get("paper_fps_ours")]
    if paper:
        seen = set()
        p("")
        p("# paper Table 2(a) (GPU, per-vertex shading): FPS traditional / SHFFT / ours")
        for r in paper:
            if r["geometry"] not in seen:
                seen.add(r["geometry"])
                p(f"#   {r['geometry']}: {r['paper_vertices']} vertices, n = {r['order']}: "
                  f"{r['paper_fps_trad']} / {r['paper_fps_shfft']} / {r['paper_fps_ours']}")
    os.makedirs(out_dir, exist_ok=True)
    paths = [os.path.join(out_dir, n) for n in ("relight.csv", "relight_frames.csv", "relight.txt")]
    common.write_csv(paths[0], rows, FIELDS)
    common.write_csv(paths[1], frames, FRAME_FIELDS)
    with open(paths[2], "w") as fh:
        fh.write(buf.getvalue())
    if plot and any(r.get("fps") for r in rows):
        png = os.path.join(out_dir, "relight.png")
        plot_relight(header, rows, png)
        paths.append(png)
    return common.publish(paths, docs_dir)


def plot_relight(header, rows, path):
    """Left: FPS of every run (relit frames; the warm unchanged frame's FPS as a
    marker; hatched: per-vertex shading). Right: the shares of the median relit
    frame's lighting, update, shading and image stages (its time at the right). Draws the rows of :func:`run` or of ``relight.csv``; saves to ``path`` (and
    closes the figure) when given, else returns the figure."""
    import matplotlib
    if "matplotlib.pyplot" not in sys.modules:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FormatStrFormatter
    rr = [r for r in rows if common.finite(r.get("fps"))]
    labels = [f"{r['config']} | {r['mode']} | {r['method']}" for r in rr]
    y = np.arange(len(rr))[::-1]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12.5, 0.42 * len(rr) + 1.6), sharey=True)
    col = {"sphgrid": "tab:blue", "gaunt": "tab:orange", "recursive": "tab:green"}
    for yi, r in zip(y, rr):   # vertex-mode bars hatched
        a1.barh(yi, common.finite(r["fps"]), color=col.get(r["method"], "grey"), hatch="//" if r["mode"] == "vertex" else None,
                edgecolor="white")
    a1.plot([common.finite(r.get("warm_fps")) or np.nan for r in rr], y, "k|", ms=12, mew=2, label="warm (unchanged) frame")
    a1.set_yticks(y)
    a1.set_yticklabels(labels, fontsize=8)
    a1.set_xscale("log")
    a1.xaxis.set_major_formatter(FormatStrFormatter("%g"))
    a1.xaxis.set_minor_formatter(FormatStrFormatter(""))
    a1.set_xlabel("frames per second (relit: envmap rotated every frame)")
    a1.grid(alpha=0.3, axis="x", which="both")
    a1.legend(fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.0), frameon=False)
    parts = [("lighting_med_ms", 1e-3, "lighting (SH rotation)", "tab:red"),
             ("update_med_ms", 1e-3, "update (params, change detection)", "tab:grey"),
             ("shading_med_s", 1.0, "shading", "tab:blue"), ("image_med_ms", 1e-3, "image (to numpy)", "tab:green")]
    vals = np.array([[(common.finite(r.get(k)) or 0.0) * sc for k, sc, _, _ in parts] for r in rr])
    tot = np.maximum(vals.sum(1), 1e-12)
    left = np.zeros(len(rr))
    for j, (_, _, lab, c) in enumerate(parts):
        a2.barh(y, 100 * vals[:, j] / tot, left=left, color=c, label=lab)
        left += 100 * vals[:, j] / tot
    for yi, r, t in zip(y, rr, tot):
        a2.text(101, yi, f"{common.finite(r.get('frame_med_s')) or t:.3g} s", va="center", fontsize=7)
    a2.set_xlim(0, 118)
    a2.set_xlabel("share of the median relit frame [%] (its time at the right)")
    a2.grid(alpha=0.3, axis="x")
    a2.legend(fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=2, frameon=False)
    fig.suptitle(f"shprt relighting: {header.get('res')} px, {header.get('spp')} spp, "
                 f"{header.get('threads')} threads ({header.get('cpu', '')})", fontsize=9)
    fig.tight_layout()
    if path is None:
        return fig
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return None


# ----------------------------------------------------------------------------- CLI

def build_parser(prog="python -m mi_shprod.bench relight"):
    ap = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    common.add_output_options(ap, QUICK)
    ap.add_argument("--frames", type=int, help=f"relit frames over 360 deg (default {DEFAULTS['frames']})")
    ap.add_argument("--warm", type=int, help=f"unchanged warm frames (default {DEFAULTS['warm']})")
    ap.add_argument("--modes", help=f"subset of pixel,vertex (default {DEFAULTS['modes']})")
    ap.add_argument("--methods", help=f"subset of sphgrid,gaunt,recursive (default {DEFAULTS['methods']})")
    ap.add_argument("--configs", help="configurations <geometry>_<material>, geometry n10_45k | n15_99k | tiny, "
                                      f"material diffuse | glossy (default {DEFAULTS['configs']})")
    ap.add_argument("--res", help=f"WxH (default {DEFAULTS['res']})")
    ap.add_argument("--spp", type=int, help=f"samples per pixel (default {DEFAULTS['spp']})")
    ap.add_argument("--relit-transfer", default="on",
                    help="subset of on,off: shprt's relit_transfer property (on: relit vertex frames are dot "
                         "products with the kept transfer; off: a product every frame); default on")
    ap.add_argument("--freeze", default="off",
                    help="subset of on,off: shprt's freeze property (on: vertex frames' camera pass replayed "
                         "by dr.freeze; off: traced every frame, shprt's default); default off")
    ap.add_argument("--run-budget-s", type=float,
                    help=f"stop a run's warm + relit frames after this many seconds (default {DEFAULTS['run_budget_s']:g})")
    ap.add_argument("--max-frame-s", type=float,
                    help="a run whose median relit frame takes longer skips the later runs of its method at "
                         f"its order (default {DEFAULTS['max_frame_s']:g}); a first frame slower than this "
                         "gets one warm frame")
    ap.add_argument("--axis", default="0,0,1", help="rotation axis in world space (default 0,0,1: z up)")
    ap.add_argument("--asset-dir", default=None,
                    help="where the scene assets are written (default <cache>/scenegen)")
    ap.add_argument("--keep-vis-cache", action="store_true",
                    help="keep DIR/cache (visibility) from an earlier run: precompute times then show cache hits")
    ap.add_argument("--variant", default=None, help="Mitsuba variant (default llvm_ad_rgb, cuda_ad_rgb if present)")
    ap.add_argument("--no-plot", action="store_true")
    ap.add_argument("--light", choices=("env", "area"), default="env",
                    help="env: the envmap rotates (default); area: a rectangular area light moves every frame "
                         "(the paper's Fig. 8(b)-style setting, mi_shprod.bench.relight_area; its own defaults: "
                         + ", ".join(f"{k}={v}" for k, v in _area.DEFAULTS.items())
                         + "; with --quick: " + ", ".join(f"{k}={v}" for k, v in _area.QUICK.items()) + ")")
    ap.add_argument("--area-lights", help="--light area: subset of exact,sh (the area_lights property; default both)")
    ap.add_argument("--no-fresh-check", dest="fresh_check", action="store_false",
                    help="--light area: skip the fresh render of the last pose (fresh diff)")
    ap.add_argument("--lamp-transform", choices=("opaque", "scalar"), default="opaque",
                    help="--light area: write lamp.to_world as a dr.make_opaque'd Transform4f (default) or as "
                         "the ScalarTransform4f (Mitsuba then compiles each new pose into its kernels)")
    ap.add_argument("--keep-kernel-cache", action="store_true",
                    help="--light area: use Dr.Jit's default on-disk kernel cache (compile counts then show "
                         "earlier runs' kernels as cached); default: a fresh, empty one")
    return ap


def _fill_defaults(args):
    if args.light == "area":
        base = _area.QUICK if args.quick else _area.DEFAULTS
    else:
        base = QUICK if args.quick else DEFAULTS
        if args.area_lights is not None:
            raise SystemExit("bench relight: --area-lights needs --light area")
    if args.docs is None:   # a quick run must not replace the committed full-run tables
        args.docs = "" if args.quick else os.path.join(common.REPO, "docs", "bench")
    for k, v in base.items():
        if getattr(args, k, None) is None:
            setattr(args, k, v)
    if args.frames < 1 or args.warm < 1 or args.spp < 1:
        raise SystemExit("bench relight: --frames, --warm and --spp must be >= 1")
    try:
        args.axis = tuple(float(x) for x in args.axis.split(","))
        assert len(args.axis) == 3 and any(args.axis)
    except (ValueError, AssertionError):
        raise SystemExit(f"bench relight: --axis expects X,Y,Z (not all 0), got {args.axis!r}") from None
    return args


def main(argv=None) -> int:
    args = _fill_defaults(build_parser().parse_args(argv))
    if args.light == "area":
        common.fresh_kernel_cache(keep=args.keep_kernel_cache)     # before drjit is imported
        header, rows, frames = _area.run(args)
        _area.report(header, rows, frames, args.out, docs_dir=args.docs or None)
        return 0
    header, rows, frames = run(args)
    report(header, rows, frames, args.out, docs_dir=args.docs or None, plot=not args.no_plot)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
