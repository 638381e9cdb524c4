"""dynamic: frames per second of ``shprt`` while shadow-field objects move (paper Table 2(b)(c)).

For every configuration (``--configs``, :mod:`mi_shprod.scenegen.dynamic`; ``tiny``
for smoke tests) and variant (``--methods``): ``exact`` (``sphgrid``, exact grid:
the paper's "accurate" rows), ``approx`` (``sphgrid``, ``grid_t = 3n - 2``, n = the
configuration's order: "approximate") and ``recursive`` (pairwise Gaunt products
truncated to n: "traditional"), one ``shprt`` integrator (the configuration's
``integrator_props``: ``shading = vertex``, so a frame costs its vertex count, not
its pixels: ``--res`` 64x48 at 1 spp)

1. renders the first frame at the rest pose: ``first_s`` (all of it: visibility and
   occlusion fields -- cached on disk in ``DIR/cache``, emptied at the start, so the
   first variant of a configuration pays for them -- and kernel compilation, real
   since Dr.Jit's kernel cache is a fresh temporary folder unless
   ``--keep-kernel-cache``), ``precompute_s`` (its ``prepare`` stage) and
   ``first_compile_s`` (Dr.Jit's code generation + compilation: its kernel history);
2. moves the objects for ``--warmup`` untimed frames (Animator frames 1..W: kernels
   only a moved pose needs compile there);
3. times ``--frames`` moved frames (Animator frames W+1..W+N of a ``--loop``-frame
   loop), the Mitsuba way::

       anim = Animator(scene, config, loop)       # params = mi.traverse(scene)
       anim.apply(i)                              # vertex_positions / normals, params.update()
       img = np.array(mi.render(scene, integrator=integ, spp=spp, seed=0))

   ``frame`` = wall clock from ``anim.apply`` to the numpy image: ``update``
   (``anim.apply``), ``prep`` (``integ.timings['prepare']``: change detection, pose
   fits, static-shadow lattices), ``shade`` (``integ.timings['shading']``), copy;
4. renders as many *warm* frames (nothing changed: the vertex colours are reused)
   and *reshade* frames: the camera (``params['<sensor>.to_world']``) turns by 0.01°
   about the world z axis and back, alternately, so the state (poses, lattices) is
   reused but every vertex is shaded again with all its inputs (after two untimed
   ones: kernels that depend on the camera compile there); ``moved/reshade`` =
   median moved / median reshade frame: what the motion costs beyond the shading.

Per run: FPS = 1 / median moved frame (``fps_best``: 1 / fastest; ``fps_nocompile``:
of the moved frames that compiled no kernel); ``k``: the nominal inputs 3 + J (J
dynamic objects); ``lanes_by_k``: vertex lanes shaded with each number of inputs in
the last moved frame (``integ.timings['lanes_by_k']``: a lane out of an object's
field skips it, an object does not shadow itself, an unoccluded one has no V_self);
``compiled``: kernels compiled in the timed frames (per frame in
``dynamic_frames.csv``); the paper's FPS of the variant (RTX 4090; exact = accurate /
ours, approx = approximate / ours, recursive = approximate / traditional).

Errors: the ``approx`` and ``recursive`` images of the first timed frame (one pose
for every variant) against ``exact``'s by :func:`mi_shprod.validation.metrics.compare`
over the object pixels (``shape_map(scene).interior`` at that pose): ``rel_rmse`` =
sqrt(rel. MSE), ``psnr``; ``vrel_rmse``: the same over every vertex colour.

Each run executes in a child process given ``--run-timeout-s`` s, its first frame
``--first-timeout-s`` s (0: all in this process): one that does not finish in time
(``recursive`` at high orders compiles and runs its unrolled Gaunt kernels for
minutes) or crashes gets that status. The timed moved (and reshade) frames stop after
``--run-budget-s`` s (at least one; ``frames_done``).

Outputs: the table on stdout and in ``DIR/dynamic.txt``, ``DIR/dynamic.csv`` (a row
per run), ``DIR/dynamic_frames.csv`` (a row per frame rendered), ``DIR/dynamic.png``
(FPS, the paper's as markers; PSNR against ``exact``), copied to ``docs/bench/``
(``--docs``; empty: no copy; with ``--quick`` only when ``--docs`` is given).
"""
from __future__ import annotations

import argparse
import gc
import math
import os
import shutil
import sys
import time

import numpy as np

from . import common

DEFAULTS = dict(frames=8, warmup=3, methods="exact,approx,recursive",
                configs="k4_n10_36k,k6_n12_100k,k6_n15_78k,balls3_n9_37k", res="64x48", spp=1, loop=48,
                run_budget_s=60.0, run_timeout_s=600.0, first_timeout_s=200.0)
QUICK = dict(frames=3, warmup=1, methods="exact,approx,recursive", configs="tiny", res="32x24", spp=1, loop=48,
             run_budget_s=20.0, run_timeout_s=120.0, first_timeout_s=100.0)
METHODS = ("exact", "approx", "recursive")
#: the paper's column for each variant (Table 2(b)(c): accurate / approximate, ours / traditional)
PAPER_KEY = {"exact": "accurate_ours", "approx": "approx_ours", "recursive": "approx_trad"}
NUDGE_DEG = 0.01       # the reshade frames' camera turn about the world z axis

FIELDS = ["config", "order", "vertices", "k", "dynamic", "lanes_by_k", "k_max", "lanes", "method", "product", "t",
          "width", "height", "spp", "precompute_s", "first_s", "first_compile_s", "first_compiled", "warmup",
          "warmup_s", "warmup_compiled", "frames", "frames_done", "moved_ok", "frame_med_s", "frame_min_s", "fps",
          "fps_best", "nocompile_frames", "nocompile_med_s", "fps_nocompile", "update_med_ms", "prepare_med_ms",
          "shading_med_s", "vertex_med_s", "image_med_ms", "exec_med_s", "warm_med_s", "warm_fps", "warm_reused",
          "reshade_med_s", "reshade_fps", "reshade_reshaded", "moved_reshade_ratio", "compiled", "compile_s",
          "err_frame", "rel_rmse", "psnr", "vrel_rmse", "err_pixels", "paper_fps", "paper_scene", "paper_vertices",
          "paper_k", "paper_order", "paper_fps_accurate_shfft", "paper_fps_accurate_ours", "paper_fps_approx_trad",
          "paper_fps_approx_shfft", "paper_fps_approx_ours", "threads", "wall_s", "status"]
FRAME_FIELDS = ["config", "method", "phase", "frame", "frame_s", "update_s", "prepare_s", "shading_s", "vertex_s",
                "image_s", "precomputed", "moved", "vertex_reused", "lanes_by_k", "kernels", "compiled",
                "loaded", "compile_s", "exec_s"]
COLS = [("config", "config", None), ("vertices", "vertices", None), ("k", "k", None),
        ("lanes_by_k", "lanes by k", None), ("method", "method", None), ("t", "t", None),
        ("first_s", "first[s]", "{:.1f}"), ("precompute_s", "precomp[s]", "{:.1f}"),
        ("first_compile_s", "compile[s]", "{:.1f}"), ("frames_done", "frames", None),
        ("update_med_ms", "update[ms]", "{:.0f}"), ("prepare_med_ms", "prep[ms]", "{:.0f}"),
        ("shading_med_s", "shade[s]", "{:.3f}"), ("frame_med_s", "moved[s]", "{:.3f}"), ("fps", "FPS", "{:.2f}"),
        ("fps_nocompile", "FPS(no compile)", "{:.2f}"), ("reshade_med_s", "reshade[s]", "{:.3f}"),
        ("moved_reshade_ratio", "moved/reshade", "{:.2f}"), ("warm_med_s", "warm[s]", "{:.4f}"),
        ("compiled", "compiled", None), ("paper_fps", "paper FPS", "{:.2f}"), ("rel_rmse", "relRMSE", "{:.1e}"),
        ("psnr", "PSNR[dB]", "{:.1f}"), ("status", "status", None)]


# ----------------------------------------------------------------------------- helpers

def variant_props(method: str, order: int) -> dict:
    """The ``shprt`` product properties of a variant at SH order ``order``."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r} (choose from {', '.join(METHODS)})")
    return dict(method="recursive" if method == "recursive" else "sphgrid",
                grid_t=3 * int(order) - 2 if method == "approx" else "exact")


def lanes_text(lanes_by_k) -> str:
    """``{k: lanes}`` -> ``'4:1070 5:4068 6:73098'``."""
    return " ".join(f"{k}:{v}" for k, v in sorted((lanes_by_k or {}).items()))


def kernel_stats(hist) -> dict:
    """One frame's Dr.Jit kernel history: JIT kernels launched, compiled (in neither
    cache), loaded from disk (Dr.Jit reports those with ``cache_hit`` and
    ``cache_disk`` set), code generation + compile seconds of those not in memory,
    summed execution seconds."""
    jit = [k for k in hist if str(k.get("type")).endswith("JIT")]
    miss = [k for k in jit if not k.get("cache_hit") or k.get("cache_disk")]
    return dict(kernels=len(jit), compiled=sum(not k.get("cache_hit") for k in jit),
                loaded=sum(bool(k.get("cache_disk")) for k in jit),
                compile_s=1e-3 * sum(float(k.get("codegen_time") or 0.0) + float(k.get("backend_time") or 0.0)
                                     for k in miss),
                exec_s=1e-3 * sum(float(k.get("execution_time") or 0.0) for k in jit))


class Camera:
    """The sensor's ``to_world`` in ``params``: :meth:`nudge` ``(j)`` turns it by
    :data:`NUDGE_DEG` about the world z axis for even ``j`` and back for odd ``j``
    (so every reshade frame sees a camera different from the previous frame's)."""

    def __init__(self, scene, params):
        import mitsuba as mi
        self.params = params
        self.key = f"{scene.sensors()[0].id()}.to_world"
        if self.key not in params:
            raise KeyError(f"the sensor's '{self.key}' is not in the scene's parameters")
        self.T0 = mi.Transform4f(params[self.key])

    def nudge(self, j: int = 1):
        """Even ``j``: the turned camera; odd ``j`` (the default): the original one."""
        import mitsuba as mi
        T = mi.Transform4f(self.T0)
        self.params[self.key] = common.z_rotation(NUDGE_DEG) @ T if j % 2 == 0 else T
        self.params.update()


def prt_cache(args) -> str:
    """``DIR/cache``, the integrators' private visibility / field cache: emptied
    unless ``--keep-vis-cache``."""
    path = os.path.abspath(os.path.join(args.out, "cache"))
    if os.path.isdir(path) and not args.keep_vis_cache:
        shutil.rmtree(path, ignore_errors=True)
    return path


def load(config, args):
    """``(scene, Animator, Camera)`` of a configuration at ``args.res_wh`` / ``args.spp``."""
    import mitsuba as mi
    from ..scenegen import dynamic as SD
    scene = mi.load_dict(SD.dynamic_scene(config, res=args.res_wh, spp=args.spp, asset_dir=args.asset_dir),
                         optimize=False)
    anim = SD.Animator(scene, config, args.loop)
    return scene, anim, Camera(scene, anim.params)


def errors(img, ref, vert, vref, mask) -> dict:
    """``rel_rmse`` / ``psnr`` of an image against the reference over ``mask`` and
    ``vrel_rmse`` of the vertex colours."""
    from ..validation.metrics import compare
    out = {}
    if img is not None and ref is not None and mask is not None and mask.any():
        m = compare(img, ref, mask)
        out.update(rel_rmse=math.sqrt(m["rel_mse"]), psnr=m["psnr"], err_pixels=m["pixels"])
    if vert is not None and vref is not None and vert.shape == vref.shape:
        from .api import relative_error
        e = relative_error(vert, vref)
        out["vrel_rmse"] = e if np.isfinite(e) else None
    return out


# ----------------------------------------------------------------------------- one run

def base_row(config, method, args) -> dict:
    """The settings columns of a run's row (and the paper's figures)."""
    from ..scenegen import dynamic as SD
    cfg, paper = SD.get_config(config), SD.paper_row(config)
    t = variant_props(method, cfg.order)["grid_t"] if method != "recursive" else "-"
    return dict(config=config, order=cfg.order, vertices=cfg.vertices, k=cfg.k, dynamic=len(cfg.dynamic_ids),
                method=method, product=variant_props(method, cfg.order)["method"], t=t, width=args.res_wh[0],
                height=args.res_wh[1], spp=args.spp, warmup=args.warmup, frames=args.frames,
                threads=args.threads_used, paper_fps=paper.get(f"paper_fps_{PAPER_KEY[method]}"), **paper)


def run_one(scene, anim, cam, config, method, args, cache_dir, log=common.progress, phase=None):
    """First frame, warm-up, moved, warm and reshade frames of one (configuration,
    variant): ``(summary row, frame rows, kept)``; ``kept`` holds the image and the
    vertex colours of the first timed frame (``err_frame``) for the error columns.
    ``phase(name)`` is told where the run is."""
    import mitsuba as mi
    from ..scenegen import dynamic as SD
    cfg = SD.get_config(config)
    props = variant_props(method, cfg.order)
    row = base_row(config, method, args)
    row["vertices"] = sum(int(s.vertex_count()) for s in scene.shapes())
    frames, kept = [], {}
    phase = phase or (lambda name: None)
    t_run = time.perf_counter()
    anim.apply(0)
    cam.nudge()
    integ = None
    try:
        integ = mi.load_dict({**SD.integrator_props(config, **props), "progress": False, "cache": True,
                              "cache_dir": cache_dir})

        def frame(kind, index, change=None):
            arr, ts, hist = common.timed_frame(scene, integ, args.spp, change)
            tm = integ.timings
            rec = dict(config=config, method=method, phase=kind, frame=index, frame_s=ts["frame_s"],
                       update_s=ts["update_s"],
                       prepare_s=float(tm.get("prepare", 0.0)), shading_s=float(tm.get("shading", 0.0)),
                       vertex_s=tm.get("vertex"), image_s=ts["image_s"], precomputed=int(bool(tm.get("precomputed"))),
                       moved=len(tm.get("moved") or []), vertex_reused=int(bool(tm.get("vertex_reused"))),
                       lanes_by_k=lanes_text(tm.get("lanes_by_k")), _lanes=dict(tm.get("lanes_by_k") or {}),
                       **kernel_stats(hist))
            frames.append(rec)
            return rec, arr

        phase("first frame")
        rec, _ = frame("first", 0)
        row.update(first_s=rec["frame_s"], precompute_s=rec["prepare_s"], first_compile_s=rec["compile_s"],
                   first_compiled=rec["compiled"])
        log(f"  {config} | {method:<9} | first frame {rec['frame_s']:.1f} s (prepare {rec['prepare_s']:.1f} s, "
            f"{rec['compiled']} kernels compiled in {rec['compile_s']:.1f} s)")
        phase("warm-up frames")
        for i in range(1, args.warmup + 1):
            frame("warmup", i, lambda i=i: anim.apply(i))
        phase("moved frames")
        moved = []
        t_loop = time.perf_counter()
        for j in range(args.frames):
            i = args.warmup + 1 + j
            rec, arr = frame("moved", i, lambda i=i: anim.apply(i))
            moved.append(rec)
            if j == 0:
                vf = integ.vertex_frame
                kept = dict(frame=i, image=arr, vertex=None if vf is None else np.concatenate(
                    [vf.colours_of(it.entry.name) for it in vf.items]))
            if time.perf_counter() - t_loop > args.run_budget_s and j + 1 < args.frames:
                break
        n = len(moved)
        phase("warm frames")
        warm = [frame("warm", args.warmup + n)[0] for _ in range(n)]
        phase("reshade frames")
        for j in range(2):      # both camera poses once, untimed (kernels that depend on the camera)
            frame("reshade-warmup", args.warmup + n, lambda j=j: cam.nudge(j))
        reshade = []
        t_re = time.perf_counter()
        for j in range(n):
            reshade.append(frame("reshade", args.warmup + n, lambda j=j: cam.nudge(j))[0])
            if time.perf_counter() - t_re > args.run_budget_s:
                break
        def med(rs, key="frame_s", scale=1.0):
            vals = [f[key] for f in rs if f[key] is not None]
            return scale * common.median(vals) if vals else None
        last, warmup, timed = moved[-1]["_lanes"], [f for f in frames if f["phase"] == "warmup"], moved + reshade
        row.update(
            warmup_s=sum(f["frame_s"] for f in warmup), warmup_compiled=sum(f["compiled"] for f in warmup),
            frames_done=n, frame_med_s=med(moved), frame_min_s=min(f["frame_s"] for f in moved),
            update_med_ms=med(moved, "update_s", 1e3), prepare_med_ms=med(moved, "prepare_s", 1e3),
            shading_med_s=med(moved, "shading_s"), vertex_med_s=med(moved, "vertex_s"),
            image_med_ms=med(moved, "image_s", 1e3), exec_med_s=med(moved, "exec_s"),
            moved_ok=f"{sum(f['moved'] == cfg.k - 3 for f in moved)}/{n}",
            lanes_by_k=lanes_text(last), k_max=max(last) if last else None, lanes=sum(last.values()),
            warm_med_s=med(warm), warm_reused=f"{sum(f['vertex_reused'] for f in warm)}/{n}",
            reshade_med_s=med(reshade),
            reshade_reshaded=f"{sum(not f['vertex_reused'] for f in reshade)}/{len(reshade)}",
            compiled=sum(f["compiled"] for f in timed), compile_s=sum(f["compile_s"] for f in timed),
            err_frame=kept.get("frame"), nocompile_frames=sum(f["compiled"] == 0 for f in moved),
            nocompile_med_s=med([f for f in moved if f["compiled"] == 0]))
        row.update(fps=1.0 / row["frame_med_s"], fps_best=1.0 / row["frame_min_s"],
                   warm_fps=1.0 / row["warm_med_s"], reshade_fps=1.0 / row["reshade_med_s"],
                   moved_reshade_ratio=row["frame_med_s"] / row["reshade_med_s"],
                   fps_nocompile=1.0 / row["nocompile_med_s"] if row["nocompile_med_s"] else None)
        notes = []
        if n < args.frames:
            notes.append(f"stopped after {n} moved frames: --run-budget-s {args.run_budget_s:g}")
        if row["moved_ok"] != f"{n}/{n}":
            notes.append(f"all {cfg.k - 3} dynamic shapes moved in {row['moved_ok']} frames")
        if row["warm_reused"] != f"{n}/{n}" or row["reshade_reshaded"] != f"{len(reshade)}/{len(reshade)}":
            notes.append(f"vertex colours reused in {row['warm_reused']} warm frames, recomputed in "
                         f"{row['reshade_reshaded']} reshade frames")
        row["status"] = "ok" + (f" ({'; '.join(notes)})" if notes else "")
    except Exception as ex:
        row["status"] = f"error: {type(ex).__name__}: {str(ex).splitlines()[0][:160] if str(ex) else ''}"
        import traceback
        log(f"  {config} | {method} | " + traceback.format_exc())
    finally:
        anim.apply(0)
        cam.nudge()
        integ = None
        gc.collect()
    row["wall_s"] = time.perf_counter() - t_run
    for f in frames:
        f.pop("_lanes", None)
    return row, frames, kept


def _child(config, method, args, cache_dir, queue):
    """A run in a child process: messages ``('phase', name)`` then ``('result', (row,
    frames, kept))`` on ``queue``."""
    try:
        import mi_shprod  # noqa: F401  (libLLVM selection before drjit/mitsuba)
        import mitsuba as mi
        mi.set_variant(args.variant_used)
        common.set_threads(args.threads)
        scene, anim, cam = load(config, args)
        res = run_one(scene, anim, cam, config, method, args, cache_dir,
                      phase=lambda name: queue.put(("phase", name)))
    except BaseException as ex:   # noqa: BLE001  (reported by the parent)
        import traceback
        queue.put(("error", f"{type(ex).__name__}: {ex}\n{traceback.format_exc()}"))
        return
    queue.put(("result", res))


def run_isolated(config, method, args, cache_dir, log):
    """:func:`run_one` in a spawned child process, given ``--run-timeout-s`` seconds
    (and ``--first-timeout-s`` for its first frame): ``(row, frames, kept)``; a
    timeout, crash or error gives a row with the run's settings and its status."""
    def deadline(where, since, t0):
        end, limit_by = t0 + args.run_timeout_s, "--run-timeout-s"
        if where == "first frame" and 0 < args.first_timeout_s and since + args.first_timeout_s < end:
            end, limit_by = since + args.first_timeout_s, "--first-timeout-s"
        return end, limit_by
    run = common.run_in_child(_child, (config, method, args, cache_dir), deadline)
    if run.result is not None:
        return run.result
    row = dict(base_row(config, method, args), wall_s=run.seconds)
    if run.err is not None:
        log(f"  {config} | {method} | child error:\n{run.err}")
    row["status"] = run.status({"--run-timeout-s": args.run_timeout_s, "--first-timeout-s": args.first_timeout_s})
    return row, [], {}


# ----------------------------------------------------------------------------- the benchmark

def run(args, log=common.progress):
    """Every (configuration, variant): (header, rows, frame rows)."""
    import mitsuba as mi
    import drjit as dr
    from ..validation.scenefiles import pick_variant
    from ..scenegen import dynamic as SD
    from ..validation.metrics import shape_map
    t_start = time.perf_counter()
    args.variant_used = variant = pick_variant(args.variant)
    mi.set_variant(variant)
    args.threads_used = threads = common.set_threads(args.threads)[0]
    args.res_wh = common.parse_res(args.res, "bench dynamic")
    configs = common.choice_list(args.configs, command="bench dynamic")
    methods = common.choice_list(args.methods, command="bench dynamic")
    try:
        [SD.get_config(c) for c in configs] + [variant_props(m, 1) for m in methods]
    except ValueError as ex:
        raise SystemExit(f"bench dynamic: {ex}") from None
    cache_dir = prt_cache(args)
    header = dict(variant=variant, threads=threads, cpu=common.cpu_model(), cores=os.cpu_count(),
                  load_start=common.loadavg(), mitsuba=mi.__version__, drjit=dr.__version__,
                  res="x".join(map(str, args.res_wh)), spp=args.spp, frames=args.frames, warmup=args.warmup,
                  loop=args.loop, configs=", ".join(configs), run_budget_s=args.run_budget_s,
                  run_timeout_s=args.run_timeout_s, first_timeout_s=args.first_timeout_s,
                  kernel_cache=os.environ.get("DRJIT_CACHE_DIR") or "default")
    rows, frames = [], []
    for c in configs:
        t0 = time.perf_counter()
        scene = anim = cam = None
        if args.run_timeout_s <= 0:
            scene, anim, cam = load(c, args)
        log(f"{c}: {SD.get_config(c).vertices} vertices, k = {SD.get_config(c).k}, n = {SD.get_config(c).order}"
            + (f"; scene loaded in {time.perf_counter() - t0:.1f} s" if scene is not None else ""))
        runs, kept = [], {}
        for m in methods:
            if scene is not None:
                row, fr, kp = run_one(scene, anim, cam, c, m, args, cache_dir, log)
            else:
                row, fr, kp = run_isolated(c, m, args, cache_dir, log)
            runs.append(row)
            frames += fr
            kept[m] = kp
            log(f"  {c} | {m:<9} | " + (
                f"first {common.fmt(row.get('first_s'))} s, moved {common.fmt(row.get('frame_med_s'))} s "
                f"({common.fmt(row.get('fps'))} FPS), reshade {common.fmt(row.get('reshade_med_s'))} s, "
                f"{row.get('compiled')} kernels compiled in timed frames"
                if str(row.get("status", "")).startswith("ok") else row.get("status", "")))
        ref = kept.get("exact") or {}
        frames_kept = {k.get("frame") for k in kept.values() if k}
        if ref and len(frames_kept) == 1:
            msc, manim, _ = load(c, args)      # the object pixels at the compared pose
            manim.apply(ref["frame"])
            mask = shape_map(msc).interior
            for row in runs:
                kp = kept.get(row["method"]) or {}
                if kp and row["method"] != "exact":
                    row.update(errors(kp["image"], ref["image"], kp.get("vertex"), ref.get("vertex"), mask))
        rows += runs
        scene = anim = cam = None
        gc.collect()
    header.update(load_end=common.loadavg(), elapsed_s=time.perf_counter() - t_start)
    return header, rows, frames


def report(header, rows, frames, out_dir, docs_dir=None, plot=True, file=None):
    """Table on stdout and in ``dynamic.txt``, the CSVs and the plot; copied to
    ``docs_dir`` when given. Returns the paths written."""
    buf, p, f = common.tee(file)
    p("# mi_shprod dynamic benchmark: shprt (shading = vertex) while the shadow-field objects move "
      f"(Animator frames of a {header['loop']}-frame loop; {header['configs']})")
    p("# machine: {cpu} ({cores} CPU cores, shared with other jobs), {variant} with {threads} Dr.Jit threads, "
      "mitsuba {mitsuba}, drjit {drjit}; load average {load_start} at the start, {load_end} at the end; "
      "{elapsed_s:.0f} s in all".format(**header))
    p(f"# {header['res']} px, {header['spp']} spp; orders = the configuration's n; exact: sphgrid exact grid; approx: "
      "sphgrid grid_t = 3n - 2; recursive: pairwise truncated Gaunt products; k: nominal inputs 3 + J; lanes by k: "
      "vertex lanes shaded with k inputs in the last moved frame (integ.timings['lanes_by_k'])")
    p("# first: the first frame (rest pose): precomp = its prepare stage (visibility and occlusion fields, "
      "cached on disk after the first variant of a configuration), compile = Dr.Jit code generation + "
      f"compilation in it (kernel cache: {'fresh' if header['kernel_cache'] != 'default' else 'default'})")
    p(f"# then {header['warmup']} untimed warm-up moved frames, {header['frames']} timed moved frames (median): "
      "update = Animator.apply (new vertex buffers, params.update()), prep = integ.timings['prepare'] (pose fits, "
      "static-shadow lattices), shade = integ.timings['shading'], "
      "moved = wall clock from Animator.apply to the image in numpy; FPS = 1 / median moved frame (no compile: "
      "of the moved frames that compiled no kernel)")
    p(f"# reshade: camera turned by {NUDGE_DEG:g} deg (state reused, every vertex shaded again); moved/reshade "
      "= median moved / median reshade frame; warm: nothing changed (vertex colours reused); compiled: kernels "
      "compiled during the timed moved + reshade frames")
    p("# paper FPS: Table 2(b)(c), RTX 4090 (exact = accurate/ours, approx = approximate/ours, recursive = "
      "approximate/traditional); relRMSE, PSNR: image of the first timed frame against exact's, object pixels")
    p(f"# a run's moved frames stop after --run-budget-s {header['run_budget_s']:g} s; " + (
        "each run in a child process given --run-timeout-s {run_timeout_s:g} s, its first frame --first-timeout-s "
        "{first_timeout_s:g} s".format(**header) if header["run_timeout_s"] > 0 else "all runs in one process")
      + "; one run on a shared machine: compare the timings within the table, they are not exact\n")
    common.print_table(rows, COLS, file=f)
    errs = [r for r in rows if common.finite(r.get("psnr")) is not None or common.finite(r.get("vrel_rmse")) is not None]
    if errs:
        p("\n# error against exact (first timed frame): image rel. RMSE / PSNR over the object pixels; "
          "vertex colours rel. RMSE")
    for r in errs:
        p(f"#   {r['config']} {r['method']:<9} (frame {r.get('err_frame')}, {r.get('err_pixels', '-')} px): "
          f"{common.fmt(r.get('rel_rmse'), '{:.2e}')} / {common.fmt(r.get('psnr'), '{:.1f}')} dB; "
          f"vertices {common.fmt(r.get('vrel_rmse'), '{:.2e}')}")
    paper = {r["config"]: r for r in rows if r.get("paper_scene")}
    if paper:
        p("\n# paper Table 2(b)(c) (RTX 4090, FPS): accurate SHFFT / ours; approximate traditional / SHFFT / ours")
    for c, r in paper.items():
        v = {k: common.fmt(common.finite(r.get(f"paper_fps_{k}")), "{:g}") for k in
             ("accurate_shfft", "accurate_ours", "approx_trad", "approx_shfft", "approx_ours")}
        p(f"#   {c} ({r['paper_scene']}: {r['paper_vertices']} vertices, k = {r['paper_k']}, n = {r['paper_order']}): "
          "{accurate_shfft} / {accurate_ours}; {approx_trad} / {approx_shfft} / {approx_ours}".format(**v))
    os.makedirs(out_dir, exist_ok=True)
    paths = [os.path.join(out_dir, n) for n in ("dynamic.csv", "dynamic_frames.csv", "dynamic.txt")]
    for path, data, fields in zip(paths, (rows, frames), (FIELDS, FRAME_FIELDS)):
        common.write_csv(path, data, fields)
    with open(paths[2], "w") as fh:
        fh.write(buf.getvalue())
    if plot and any(common.finite(r.get("fps")) for r in rows):
        png = os.path.join(out_dir, "dynamic.png")
        plot_dynamic(header, rows, png)
        paths.append(png)
    return common.publish(paths, docs_dir)


def plot_dynamic(header, rows, path):
    """Left: FPS of the moved frames per configuration and variant (bars; the reshade
    frames' as ticks, the paper's as diamonds). Right: PSNR of ``approx`` and
    ``recursive`` against ``exact``. Saves to ``path`` (and closes the figure) when
    given, else returns the figure. Draws the rows of :func:`run` or of ``dynamic.csv``."""
    import matplotlib
    if "matplotlib.pyplot" not in sys.modules:   # no display needed (unless pyplot is in use)
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    configs = list(dict.fromkeys(r["config"] for r in rows))
    methods = [m for m in METHODS if any(r["method"] == m for r in rows)]
    col = {"exact": "tab:blue", "approx": "tab:orange", "recursive": "tab:green"}
    by = {(r["config"], r["method"]): r for r in rows}
    x = np.arange(len(configs))
    w = 0.8 / max(1, len(methods))
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12.5, 5.0), gridspec_kw=dict(width_ratios=[2, 1]))
    for j, m in enumerate(methods):
        xs = x - 0.4 + w * (j + 0.5)
        get = [by.get((c, m), {}) for c in configs]
        fps = [common.finite(r.get("fps")) for r in get]
        a1.bar(xs, [v or 0.0 for v in fps], w, color=col[m], label=f"{m} (moved frames)")
        for xi, r, v in zip(xs, get, fps):
            if v is None and r.get("status"):
                a1.text(xi, 1.0, str(r["status"]).split(":")[0], rotation=90, ha="center", va="bottom", fontsize=6)
        a1.plot(xs, [common.finite(r.get("reshade_fps")) or np.nan for r in get], "k_", ms=14 * w / 0.27, mew=1.5,
                label="reshade frame" if j == 0 else None)
        a1.plot(xs, [common.finite(r.get("paper_fps")) or np.nan for r in get], "D", color=col[m], mec="black", ms=6,
                label=f"paper ({PAPER_KEY[m].replace('_', ' / ')})")
    a1.set_yscale("log")
    a1.set_xticks(x)
    a1.set_xticklabels(configs, fontsize=8)
    a1.set_ylabel("frames per second")
    a1.grid(alpha=0.3, axis="y", which="both")
    a1.legend(fontsize=7, ncol=3, loc="lower center", bbox_to_anchor=(0.5, 1.0), frameon=False,
              title="FPS while the objects move (per-vertex shading)", title_fontsize=8)
    others = [m for m in methods if m != "exact"]
    w2 = 0.8 / max(1, len(others))
    for j, m in enumerate(others):
        ps = [common.finite(by.get((c, m), {}).get("psnr")) for c in configs]
        xs = x - 0.4 + w2 * (j + 0.5)
        a2.bar(xs, [v if v is not None and math.isfinite(v) else 0.0 for v in ps], w2, color=col[m], label=m)
        for xi, c, v in zip(xs, configs, ps):
            if v is None:
                a2.text(xi, 1.0, str(by.get((c, m), {}).get("status") or "-").split(":")[0], rotation=90,
                        ha="center", va="bottom", fontsize=6)
    a2.set_xticks(x)
    a2.set_xticklabels(configs, fontsize=8, rotation=20)
    a2.set_ylabel("PSNR against exact [dB] (object pixels)")
    a2.grid(alpha=0.3, axis="y")
    if others:
        a2.legend(fontsize=7)
    a2.set_title("image error of the first timed frame", fontsize=9)
    fig.suptitle(f"shprt shadow fields: {header.get('res')} px, {header.get('spp')} spp, "
                 f"{header.get('threads')} threads ({header.get('cpu', '')})", fontsize=9)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=90)
        plt.close(fig)
        return None
    return fig


# ----------------------------------------------------------------------------- CLI

def build_parser(prog="python -m mi_shprod.bench dynamic"):
    ap = argparse.ArgumentParser(prog=prog, epilog=__doc__, description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    common.add_output_options(ap, QUICK)
    ap.add_argument("--frames", type=int, help=f"timed moved frames (default {DEFAULTS['frames']}; as many warm "
                                               "and reshade frames)")
    ap.add_argument("--warmup", type=int, help=f"untimed moved frames first (default {DEFAULTS['warmup']}; 0: none)")
    ap.add_argument("--methods", help=f"subset of exact,approx,recursive (default {DEFAULTS['methods']})")
    ap.add_argument("--configs", help="configurations of mi_shprod.scenegen.dynamic: k4_n10_36k, k6_n12_100k, "
                                      f"k6_n15_78k, balls3_n9_37k, tiny (default {DEFAULTS['configs']})")
    ap.add_argument("--res", help=f"WxH (default {DEFAULTS['res']})")
    ap.add_argument("--spp", type=int, help=f"samples per pixel (default {DEFAULTS['spp']})")
    ap.add_argument("--loop", type=int, help=f"Animator frames per animation loop (default {DEFAULTS['loop']})")
    ap.add_argument("--run-budget-s", type=float,
                    help="stop a run's timed moved frames (and its reshade frames) after this many seconds "
                         f"(default {DEFAULTS['run_budget_s']:g}; at least one of each)")
    ap.add_argument("--run-timeout-s", type=float,
                    help="run each (configuration, method) in a child process and give up on it after this "
                         f"many seconds (default {DEFAULTS['run_timeout_s']:g}; 0: every run in this process, "
                         "no timeout)")
    ap.add_argument("--keep-vis-cache", action="store_true",
                    help="keep DIR/cache (visibility, occlusion fields) from an earlier run")
    ap.add_argument("--keep-kernel-cache", action="store_true",
                    help="use Dr.Jit's default on-disk kernel cache (first-frame compile times then show cache "
                         "hits) instead of a fresh temporary one")
    ap.add_argument("--first-timeout-s", type=float,
                    help="with --run-timeout-s: give up on a run whose first frame takes longer (default "
                         f"{DEFAULTS['first_timeout_s']:g}; 0: no separate limit)")
    ap.add_argument("--asset-dir", help="folder of the scene assets (default <cache>/scenegen)")
    ap.add_argument("--variant", help="Mitsuba variant (default: llvm_ad_rgb, or cuda_ad_rgb where a GPU exists)")
    ap.add_argument("--no-plot", action="store_true", help="no dynamic.png")
    return ap


def _fill_defaults(args):
    common.fill_defaults(args, QUICK, DEFAULTS)
    if args.frames < 1 or args.warmup < 0 or args.spp < 1 or args.loop < 1:
        raise SystemExit("bench dynamic: --frames, --spp and --loop must be >= 1, --warmup >= 0")
    return args


def main(argv=None) -> int:
    args = _fill_defaults(build_parser().parse_args(argv))
    common.fresh_kernel_cache(args.keep_kernel_cache)   # before drjit is imported (run())
    report(*run(args), args.out, docs_dir=args.docs or None, plot=not args.no_plot)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
