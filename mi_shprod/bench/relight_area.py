"""relight --light area: frames of ``shprt`` while a rectangular area light moves
(the paper's Fig. 8(b)-style setting: its Table 2(a) relighting geometry lit by a
polygonal light).

For every configuration (``--configs``, :mod:`mi_shprod.scenegen.relight` with
:func:`~mi_shprod.scenegen.relight.area_light_scene`: the configuration's meshes,
the environment dimmed, a 1 × 1 ``rectangle`` ``area`` light above them), shading
mode (``--modes``: ``pixel`` | ``vertex``) and area-light path (``--area-lights``:
``exact`` = emitter sampling, ``sh`` = the polygon's analytic projection in the
product), one integrator (light, visibility and BRDF order = the configuration's
order, the lamp named in ``dynamic`` so that moving it re-casts no visibility)

1. renders the first frame (``first_s``: precomputation and compilation) and
   ``--warm`` unchanged frames (phase ``warm``, not in the summary);
2. moves the lamp to a new place every frame, the Mitsuba way::

       params = mi.traverse(scene)
       t = mi.Transform4f(lamp_transform(i))
       dr.make_opaque(t)               # --lamp-transform scalar: lamp_transform(i) as it is
       params['lamp.to_world'] = t
       params.update()
       img = np.array(mi.render(scene, integrator=integ, spp=spp, seed=0))

   and times every frame (``frame``, wall clock, from setting the parameter to the
   image in numpy), split into ``update`` (setting the parameter and
   ``params.update()``), ``plan`` (``integ.timings['prepare']``: change detection
   and what the change makes the plan redo, e.g. the SH light's rule check),
   ``shading`` (``integ.timings['shading']``: vertex colours and camera samples,
   evaluated) and ``image`` (the copy to numpy); ``compiled`` counts the Dr.Jit
   kernels each frame compiled (its kernel history: kernels in neither the memory
   nor the disk cache; the benchmark starts from an empty one unless
   ``--keep-kernel-cache``), and renders each pose once more unchanged (phase
   ``still``: ``warm_*``, the warm frame at the same pose, since the shading cost
   depends on where the light is);
3. renders the last pose with a fresh integrator (visibility from the private
   cache) and reports ``fresh_diff`` = max |moved − fresh| / max fresh (the moved
   frame must be the frame a fresh render gives; ``--no-fresh-check`` skips it).

Per run: FPS = 1 / median moved frame, ``moved/warm`` = median moved frame /
median ``still`` frame, ``compiled/frame`` = the moved frames' compiled kernels per
frame. The paper's Table 2(a) FPS for the configuration's geometry (GPU,
per-vertex shading; Fig. 8(b) is ``n15_99k``) sit beside each row. A run stops
adding moved frames after ``--run-budget-s``.

Outputs: the table on stdout (also ``DIR/relight_area.txt``),
``DIR/relight_area.csv`` (one row per run) and ``DIR/relight_area_frames.csv``
(one row per frame), copied to ``docs/bench/`` as ``bench relight`` does.
"""
from __future__ import annotations

import gc
import os
import shutil
import time

import numpy as np

from . import common

DEFAULTS = dict(frames=6, warm=1, modes="pixel,vertex", area_lights="exact,sh",
                configs="n15_99k_diffuse,n15_99k_glossy,n10_45k_diffuse,n10_45k_glossy",
                res="96x72", spp=1, run_budget_s=40.0)
QUICK = dict(frames=2, warm=1, modes="pixel,vertex", area_lights="exact,sh", configs="tiny_diffuse",
             res="24x18", spp=1, run_budget_s=10.0)
AREA_MODES = ("exact", "sh")

FIELDS = ["config", "geometry", "material", "order", "vertices", "mode", "area_lights", "path", "width",
          "height", "spp", "shading_points", "first_s", "first_compiled", "warm_med_s", "warm_compiled",
          "frames", "frames_done", "frame_med_s", "frame_min_s", "fps", "warm_fps", "moved_warm_ratio",
          "update_med_ms", "plan_med_ms", "shading_med_s", "image_med_ms", "compiled_per_frame",
          "compile_med_s", "fresh_diff", "paper_vertices", "paper_fps_ours", "threads", "status"]
FRAME_FIELDS = ["config", "mode", "area_lights", "phase", "frame", "frame_s", "update_s", "plan_s",
                "shading_s", "image_s", "vertex_s", "kernels", "compiled", "loaded", "compile_s",
                "plan_visibility_s", "plan_fields_s", "plan_indirect_s", "plan_area_s", "reused"]
COLS = [("config", "config", None), ("vertices", "vertices", None), ("mode", "mode", None),
        ("area_lights", "area_lights", None), ("path", "path", None), ("first_s", "first[s]", "{:.1f}"),
        ("frames_done", "frames", None), ("update_med_ms", "update[ms]", "{:.1f}"),
        ("plan_med_ms", "plan[ms]", "{:.1f}"), ("shading_med_s", "shade[s]", "{:.3f}"),
        ("image_med_ms", "image[ms]", "{:.2f}"), ("frame_med_s", "moved[s]", "{:.3f}"),
        ("warm_med_s", "warm[s]", "{:.3f}"), ("moved_warm_ratio", "moved/warm", "{:.2f}"),
        ("compiled_per_frame", "compiled/frame", "{:.1f}"), ("fps", "FPS", "{:.2f}"),
        ("paper_fps_ours", "paper FPS", "{:.2f}"), ("fresh_diff", "fresh diff", "{:.0e}"),
        ("status", "status", None)]


def integrator_props(config: str, mode: str, area_lights: str, cache_dir: str) -> dict:
    """The ``shprt`` properties of one run: the configuration's orders, the lamp
    ``dynamic``, the shading mode and the area-light path."""
    from ..scenegen import relight as SR
    return {"type": "shprt", "progress": False, "cache": True, "cache_dir": cache_dir,
            **SR.integrator_props(config, dynamic=SR.LAMP_ID, area_lights=area_lights, shading=mode)}


def lamp_value(pose: int, how: str = "opaque"):
    """The value written to ``lamp.to_world`` for frame ``pose``: ``scalar`` the
    ``ScalarTransform4f`` itself (Mitsuba then holds the pose as kernel literals, and
    every new pose compiles its emitter-sampling code again), ``opaque`` a
    ``Transform4f`` made opaque (``dr.make_opaque``: the pose is kernel data)."""
    import mitsuba as mi
    import drjit as dr
    from ..scenegen import relight as SR
    T = SR.lamp_transform(pose)
    if how == "scalar":
        return T
    t = mi.Transform4f(T)
    dr.make_opaque(t)
    return t


def run_one(scene, config, mode, area_lights, args, cache_dir):
    """First frame, warm frames, moved frames and the fresh-render check of one
    (configuration, mode, area-light path): (summary row, frame rows)."""
    import mitsuba as mi
    from ..scenegen import relight as SR
    from .dynamic import kernel_stats
    geo, mat = SR.parse_config(config)
    W, H = args.res_wh
    vcount = sum(int(s.vertex_count()) for s in scene.shapes() if s.is_mesh())
    paper = SR.paper_row(config)
    row = dict(config=config, geometry=geo.name, material=mat, order=geo.order, vertices=vcount, mode=mode,
               area_lights=area_lights, width=W, height=H, spp=args.spp, frames=args.frames,
               threads=args.threads_used, shading_points=(W * H * args.spp if mode == "pixel" else vcount),
               paper_vertices=paper.get("paper_vertices"), paper_fps_ours=paper.get("paper_fps_ours"))
    frames = []
    params = mi.traverse(scene)
    key = f"{SR.LAMP_ID}.to_world"
    params[key] = lamp_value(0, args.lamp_transform)
    params.update()
    integ = None
    try:
        integ = mi.load_dict(integrator_props(config, mode, area_lights, cache_dir))

        def frame(phase, index, pose=None):
            def move():
                params[key] = lamp_value(pose, args.lamp_transform)
                params.update()
            arr, ts, hist = common.timed_frame(scene, integ, args.spp, None if pose is None else move)
            tm = integ.timings
            fresh = bool(tm.get("precomputed"))
            ch = integ.changes
            rec = dict(config=config, mode=mode, area_lights=area_lights, phase=phase, frame=index,
                       frame_s=ts["frame_s"], update_s=ts["update_s"], plan_s=float(tm.get("prepare", 0.0)),
                       shading_s=float(tm.get("shading", 0.0)), image_s=ts["image_s"], vertex_s=tm.get("vertex"),
                       reused="; ".join(ch.reused()) if fresh and ch is not None else "",
                       **{f"plan_{k}_s": float(tm.get(f"precompute.{k}", 0.0))
                          for k in ("visibility", "fields", "indirect", "area")},
                       **kernel_stats(hist))
            frames.append(rec)
            return rec, arr

        rec, _ = frame("first", 0)
        row.update(first_s=rec["frame_s"], first_compiled=rec["compiled"])
        row["path"] = "/".join(ll.mode for ll in integ.plan.local if ll.kind == "area")
        for i in range(1, args.warm + 1):
            frame("warm", i)
        moved, still, arr = [], [], None
        t_loop = time.perf_counter()
        for i in range(1, args.frames + 1):
            rec, arr = frame("moved", i, pose=i)
            moved.append(rec)
            still.append(frame("still", i)[0])      # unchanged, at the same pose: the warm frame to compare
            if time.perf_counter() - t_loop > args.run_budget_s and i < args.frames:
                break
        ft = [f["frame_s"] for f in moved]
        wt = [f["frame_s"] for f in still]
        med = common.median

        row.update(
            warm_med_s=med(wt), warm_compiled=sum(f["compiled"] for f in still), frames_done=len(moved),
            frame_med_s=med(ft), frame_min_s=min(ft), fps=1.0 / med(ft), warm_fps=1.0 / med(wt) if wt else None,
            moved_warm_ratio=med(ft) / med(wt) if wt else None,
            update_med_ms=1e3 * med([f["update_s"] for f in moved]),
            plan_med_ms=1e3 * med([f["plan_s"] for f in moved]),
            shading_med_s=med([f["shading_s"] for f in moved]),
            image_med_ms=1e3 * med([f["image_s"] for f in moved]),
            compiled_per_frame=sum(f["compiled"] for f in moved) / len(moved),
            compile_med_s=med([f["compile_s"] for f in moved]))
        if args.fresh_check:
            integ2 = mi.load_dict(integrator_props(config, mode, area_lights, cache_dir))
            ref = np.array(mi.render(scene, integrator=integ2, spp=args.spp, seed=0))
            row["fresh_diff"] = float(np.abs(arr - ref).max() / max(float(np.abs(ref).max()), 1e-30))
            integ2 = None
        row["status"] = "ok" if len(moved) == args.frames else \
            f"ok (stopped after {len(moved)} frames: --run-budget-s {args.run_budget_s:g})"
    except Exception as ex:
        row["status"] = f"error: {type(ex).__name__}: {str(ex).splitlines()[0][:160] if str(ex) else ''}"
    finally:
        params[key] = lamp_value(0, args.lamp_transform)
        params.update()
        integ = None
        gc.collect()
    return row, frames


def start(args):
    """What both relight benchmarks do first: the variant and threads, the resolution,
    the configurations and modes checked, the private visibility cache emptied
    (unless ``--keep-vis-cache``): ``(configs, modes, cache_dir, header)`` (the
    machine, versions and common settings)."""
    import mitsuba as mi
    import drjit as dr
    from ..validation.scenefiles import pick_variant
    from ..scenegen import relight as SR
    variant = pick_variant(args.variant)
    mi.set_variant(variant)
    threads, _ = common.set_threads(args.threads)
    args.threads_used = threads
    args.res_wh = common.parse_res(args.res, "bench relight")
    configs = common.choice_list(args.configs, what="configuration", command="bench relight")
    for c in configs:
        try:
            SR.parse_config(c)
        except ValueError as ex:
            raise SystemExit(f"bench relight: {ex}") from None
    modes = common.choice_list(args.modes, ("pixel", "vertex"), "mode", command="bench relight")
    cache_dir = os.path.abspath(os.path.join(args.out, "cache"))
    if not args.keep_vis_cache and os.path.isdir(cache_dir):
        shutil.rmtree(cache_dir, ignore_errors=True)
    header = dict(cpu=common.cpu_model(), cores=os.cpu_count(), threads=threads, variant=variant,
                  drjit=dr.__version__, mitsuba=mi.__version__, load_start=common.loadavg(),
                  res=f"{args.res_wh[0]}x{args.res_wh[1]}", spp=args.spp, frames=args.frames, warm=args.warm,
                  configs=", ".join(configs))
    return configs, modes, cache_dir, header


def run(args, log=common.progress):
    """Every (configuration, mode, area-light path): (header, rows, frame rows)."""
    import mitsuba as mi
    from ..scenegen import relight as SR
    t_start = time.perf_counter()
    configs, modes, cache_dir, header = start(args)
    paths = common.choice_list(args.area_lights, AREA_MODES, "area-light path (--area-lights)",
                               command="bench relight")
    header.update(run_budget_s=args.run_budget_s, lamp_transform=args.lamp_transform,
                  kernel_cache="kept (Dr.Jit's on-disk cache)" if args.keep_kernel_cache else "fresh (empty at start)")
    rows, frames = [], []
    for c in configs:
        t0 = time.perf_counter()
        scene = mi.load_dict(SR.area_light_scene(c, res=args.res_wh, spp=args.spp, asset_dir=args.asset_dir),
                             optimize=False)
        log(f"{c}: scene loaded in {time.perf_counter() - t0:.1f} s "
            f"({sum(int(s.vertex_count()) for s in scene.shapes() if s.is_mesh())} vertices)")
        for mode in modes:
            for al in paths:
                row, fr = run_one(scene, c, mode, al, args, cache_dir)
                rows.append(row)
                frames += fr
                log(f"  {c} | {mode:<6} | {al:<5} | "
                    + (f"first {common.fmt(row.get('first_s'))} s, moved {common.fmt(row.get('frame_med_s'))} s "
                       f"({common.fmt(row.get('fps'))} FPS), warm {common.fmt(row.get('warm_med_s'))} s, "
                       f"{common.fmt(row.get('compiled_per_frame'))} compiled/frame"
                       if str(row.get("status", "")).startswith("ok") else row.get("status", "")))
        scene = None
        gc.collect()
    header["load_end"] = common.loadavg()
    header["elapsed_s"] = time.perf_counter() - t_start
    return header, rows, frames


def report(header, rows, frames, out_dir, docs_dir=None, file=None):
    """Table on stdout and in ``relight_area.txt``, and the CSVs; copied to
    ``docs_dir`` when given. Returns the paths written."""
    buf, p, f = common.tee(file)
    p("# mi_shprod relight benchmark, area light: shprt frames while a rectangular area light moves "
      f"(a new place every frame; {header['configs']})")
    p(f"# machine: {header['cpu']}, {header['cores']} CPU cores shared with other jobs; Dr.Jit LLVM "
      f"({header['variant']}), {header['threads']} threads; drjit {header['drjit']}, mitsuba {header['mitsuba']}; "
      f"load average start {header['load_start']}, end {header['load_end']}; elapsed {header['elapsed_s']:.0f} s")
    p(f"# {header['res']} px, {header['spp']} spp; all orders = the configuration's order; the lamp is 'dynamic'; "
      "path: the light's path taken (exact = emitter sampling, sh = analytic polygon SH in the product)")
    p("# per moved frame (median): update = set lamp.to_world + params.update(), plan = integ.timings['prepare'], "
      "shade = integ.timings['shading'], image = copy to numpy; moved = wall clock of all of it; FPS = 1 / moved")
    p("# warm: median of the unchanged frames rendered right after each moved one (same pose; vertex shading "
      "reuses its vertex colours there); compiled/frame: Dr.Jit kernels compiled per moved frame (kernel history)")
    p("# fresh diff: max|last moved frame - a fresh integrator's render of the same pose| / max")
    p(f"# lamp.to_world written as a {header['lamp_transform']} transform (opaque: dr.make_opaque'd Transform4f; "
      f"scalar: the ScalarTransform4f, whose values Mitsuba compiles into its kernels); kernel cache "
      f"{header['kernel_cache']}")
    p("# update is Mitsuba's own params.update() (the scene's ray-tracing acceleration structure is rebuilt "
      "when a shape moves), before shprt sees the frame")
    p("# paper FPS: the paper's Table 2(a) for the geometry (its GPU, per-vertex shading; Fig. 8(b) = n15_99k)")
    p("# timings are from one run on a shared machine: compare within a table, do not take them as exact")
    p("")
    common.print_table(rows, COLS, file=f)
    os.makedirs(out_dir, exist_ok=True)
    paths = [os.path.join(out_dir, n) for n in ("relight_area.csv", "relight_area_frames.csv", "relight_area.txt")]
    common.write_csv(paths[0], rows, FIELDS)
    common.write_csv(paths[1], frames, FRAME_FIELDS)
    with open(paths[2], "w") as fh:
        fh.write(buf.getvalue())
    return common.publish(paths, docs_dir)
