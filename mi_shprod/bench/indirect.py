"""indirect: what ``shprt``'s interreflection (``max_depth``) costs to precompute, to keep and per frame.

Scenes (``--scenes``, :data:`SCENES`): a diffuse, star-shaped "blob" (a unit sphere
pushed out into six smooth lobes with small bumps, so that its creases face each
other, like a scanned statuette; :func:`blob_mesh`, a latitude-longitude grid with
closed poles) at about 36k vertices (``blob36k``: the Stanford bunny's 35,947) on
its own, and at about 100k vertices standing on a diffuse analytic floor
(``blob100k_floor``: a ``rectangle``, whose bounced light is tabulated on its
(u, v) grid), both under ``scenes/assets/env_bl5.exr`` (``envmap``, id ``env``);
``--quick`` uses ``blob1k`` and ``blob4k_floor``. The meshes are written as PLY
files into ``DIR/indirect_assets/``.

Every (scene, ``max_depth``) runs in a *fresh child process* (so that its peak
memory is its own), in this order: ``max_depth = 2`` (direct light only: it
computes the visibility, kept in a private disk cache ``DIR/indirect_cache``,
emptied at the start and removed at the end), then each of ``--depths`` (default
3, 4, 5, 6: 1-4 bounces, and -1: all bounces until one adds less than
``tolerance``). A child

1. loads the scene and reads the process's peak RSS
   (``resource.getrusage(RUSAGE_SELF).ru_maxrss``: *host* memory): ``rss_load``;
2. renders one frame with a direct-only ``shprt`` (``max_depth = 2``; the
   visibility loaded from the cache, except in the ``max_depth = 2`` child, which
   computes it): peak RSS ``rss_direct``;
3. keeps that integrator and renders the first frame of a second ``shprt`` with
   the child's ``max_depth`` (``indirect_samples`` = ``--samples``, the visibility
   loaded from the cache, the interreflected transfer computed: its disk-cache
   key holds the bounce count, so no run finds another's): peak RSS ``rss_peak``;
   ``rss_increase = rss_peak - rss_direct`` is the precompute's peak host memory
   beyond a direct-only frame's (the second plan's own copy of the loaded
   visibility, n_V² floats per node, included). Its times: ``indirect_s``
   (``integ.plan.timings['indirect']``: the transfer, its disk-cache write and
   this frame's view of it), ``transfer_s`` (``IndirectTransfer.seconds``: the
   ray casting and the bounces), ``compile_s`` (Dr.Jit code generation and
   compilation in that frame, from its kernel history: a kernel compiled once is
   loaded from the benchmark's kernel cache by the later children); the
   transfer's ``bounces``, ``added`` (per bounce ||T_b|| / ||T_0||),
   ``converged``, ``rays``, ``hits``, ``nodes`` and ``memory_bytes()``;
4. renders ``--warm`` unchanged frames (*warm*: the second and later renders),
   one untimed relit frame (kernels only a rotation needs compile there; its
   time is ``relit_first_s``) and ``--relit`` frames that each rotate the envmap
   by a further 30 degrees about the world z axis, the Mitsuba way, each frame
   with both integrators in alternating order (so that a comparison of the two
   does not depend on what the shared machine did between two processes)::

       params = mi.traverse(scene)
       params['env.to_world'] = mi.Transform4f().rotate([0, 0, 1], 30 * (i + 1)) @ T0
       params.update()
       img = np.array(mi.render(scene, integrator=integ, spp=spp, seed=0))

   each timed from setting the parameter (a change's time counts for both) to the image in numpy, with the Dr.Jit
   compilation inside it (kernel history): ``params.update()`` of an envmap
   whose ``to_world`` holds new literal values compiles a small kernel for every
   new angle (Mitsuba's, about 40 ms here), so ``relit_nocompile_ratio`` also
   gives the relit frame without its compilation.

Per row: ``warm_med_s`` / ``relit_med_s`` (medians), ``relit_warm_ratio`` =
relit / warm (``relit_ok``: at most :data:`RELIT_LIMIT`), ``relit_update_ms``,
``relit_compile_ms``, ``relit_prepare_ms``, ``relit_shading_s`` (the relit frame's
parts, medians), ``warm_vs_direct`` / ``relit_vs_direct`` = this depth's warm /
relit frame over the direct-only one's in the same process (``direct_warm_med_s``,
``direct_relit_med_s``; 1 in the ``max_depth = 2`` row).
``bytes_per_node`` = ``memory_bytes() / nodes`` (nodes: the mesh vertices plus the
floor's grid nodes) and ``rss_bytes_per_node`` = ``rss_increase / nodes``.

Outputs: the two tables (precompute and memory; frames) on stdout and in
``DIR/indirect.txt``, ``DIR/indirect.csv`` (a row per (scene, max_depth)),
``DIR/indirect.png`` (precompute seconds and peak memory against the bounces,
per scene), copied to ``docs/bench/`` (``--docs``; empty: no copy; with
``--quick`` only when ``--docs`` is given).
"""
from __future__ import annotations

import argparse
import gc
import os
import shutil
import sys
import time

import numpy as np

from . import common
from .indirect_report import FIELDS, RELIT_DEG, RELIT_LIMIT, _mb  # noqa: F401  (shared with the report)

# name: (latitude rings, longitude segments, floor); vertices = rings * segments + 2
SCENES = {
    "blob36k": (150, 240, False),
    "blob100k_floor": (250, 400, True),
    "blob1k": (30, 48, False),
    "blob4k_floor": (50, 80, True),
}
DEFAULTS = dict(scenes="blob36k,blob100k_floor", depths="3,4,5,6,-1", res="256x192", spp=1, warm=3, relit=4,
                samples=512, run_timeout_s=900.0)
QUICK = dict(scenes="blob1k,blob4k_floor", depths="3,4,-1", res="64x48", spp=1, warm=2, relit=2,
             samples=512, run_timeout_s=300.0)
GEN_VERSION = 1         # of the blob meshes (in their file names)
ENV = os.path.join(common.REPO, "scenes", "assets", "env_bl5.exr")
ENV_ID = "env"
BLOB_ALBEDO = (0.8, 0.7, 0.6)
FLOOR_ALBEDO = (0.7, 0.7, 0.7)



# ----------------------------------------------------------------------------- the scenes

_LOBES = np.array([[0.3, 0.2, 1], [-0.3, 0.25, 1], [1, 0, 0.1], [-0.6, -0.8, -0.2], [0.2, -1, 0.3],
                   [0, 0.9, -0.5]], dtype=np.float64)
_LOBES /= np.linalg.norm(_LOBES, axis=1, keepdims=True)


def blob_radius(d):
    """The blob's radius toward unit directions ``d`` [N, 3]: 1 pushed out into six
    smooth lobes (``0.55 max(0, d.c)^6`` each) with ``0.04`` bumps."""
    return 1.0 + 0.55 * (np.clip(d @ _LOBES.T, 0.0, None) ** 6).sum(1) \
        + 0.04 * np.sin(9 * d[:, 0]) * np.sin(9 * d[:, 1]) * np.sin(9 * d[:, 2])


def _directions(rings, segments):
    th = np.arange(1, rings + 1) * np.pi / (rings + 1)
    ph = np.arange(segments) * 2 * np.pi / segments
    T, P = np.meshgrid(th, ph, indexing="ij")
    d = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    return np.concatenate([[[0.0, 0.0, 1.0]], d, [[0.0, 0.0, -1.0]]])


def blob_zmin() -> float:
    """The lowest z of the (analytic) blob: its meshes, whose vertices lie on it, stay above."""
    d = _directions(400, 800)
    return float((d[:, 2] * blob_radius(d)).min())


def blob_mesh(rings: int, segments: int):
    """A closed, star-shaped blob (:func:`blob_radius`): ``rings`` latitude rings of
    ``segments`` vertices plus the two poles (``rings * segments + 2`` vertices).
    Faces wound outward, angle-weighted vertex normals: ``(v [V,3], f [F,3] int32,
    n [V,3])``."""
    from ..scenegen import meshes as M
    d = _directions(rings, segments)
    v = d * blob_radius(d)[:, None]
    j = np.arange(segments)

    def idx(i, jj):
        return 1 + i * segments + (jj % segments)
    faces = [np.stack([np.zeros(segments, np.int64), idx(0, j), idx(0, j + 1)], -1)]
    for i in range(rings - 1):
        a, b, c, e = idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)
        faces += [np.stack([a, b, c], -1), np.stack([a, c, e], -1)]
    last = len(d) - 1
    faces.append(np.stack([np.full(segments, last), idx(rings - 1, j + 1), idx(rings - 1, j)], -1))
    f = np.concatenate(faces).astype(np.int32)
    if M.signed_volume(v, f) < 0:
        f = np.ascontiguousarray(f[:, ::-1])
    return v, f, M.vertex_normals(v, f)


def vertex_count(scene: str) -> int:
    rings, segments, _ = SCENES[scene]
    return rings * segments + 2


def write_assets(scenes, asset_dir) -> dict:
    """The blob PLY of every scene in ``asset_dir`` (written when missing): {scene: path}."""
    from ..scenegen import meshes as M
    os.makedirs(asset_dir, exist_ok=True)
    out = {}
    for s in scenes:
        rings, segments, _ = SCENES[s]
        path = os.path.join(asset_dir, f"blob_{rings}x{segments}_v{GEN_VERSION}.ply")
        if not os.path.isfile(path):
            v, f, n = blob_mesh(rings, segments)
            tmp = f"{path}.{os.getpid()}.tmp"
            M.write_ply(tmp, v, f, normals=n)
            os.replace(tmp, path)
        out[s] = path
    return out


def scene_dict(scene: str, ply: str, res=(256, 192), spp: int = 1) -> dict:
    """The scene of ``scene`` for ``mi.load_dict(..., optimize=False)``: the blob
    (id ``blob``, resting on z = 0), the floor (``floor``, a ``rectangle`` 8 x 8) when
    the scene has one, the envmap ``env`` and a camera."""
    import mitsuba as mi
    T = mi.ScalarTransform4f
    W, H = (int(x) for x in res)
    _, _, floor = SCENES[scene]
    zmin = blob_zmin()
    d = {
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0, -5, 3], target=[0, 0, 0.8], up=[0, 0, 1]),
                   "sampler": {"type": "independent", "sample_count": int(spp)},
                   "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}}},
        ENV_ID: {"type": "envmap", "filename": ENV},
        "blob": {"type": "ply", "filename": ply, "to_world": T().translate([0, 0, -0.7 * zmin]).scale(0.7),
                 "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": list(BLOB_ALBEDO)}}},
    }
    if floor:
        d["floor"] = {"type": "rectangle", "to_world": T().scale(4.0),
                      "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": list(FLOOR_ALBEDO)}}}
    return d


# ----------------------------------------------------------------------------- one (scene, max_depth): a child

def _rss_bytes() -> int:
    """This process's peak resident set size so far (host memory; Linux reports KiB)."""
    import resource
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(r) * (1 if sys.platform == "darwin" else 1024)




def base_row(spec) -> dict:
    s = spec["scene"]
    return dict(scene=s, vertices=vertex_count(s), floor=int(SCENES[s][2]), max_depth=spec["depth"],
                samples=spec["samples"], width=spec["res"][0], height=spec["res"][1], spp=spec["spp"],
                threads=spec.get("threads_used"))


def run_config(spec, phase=lambda name: None) -> dict:
    """One (scene, max_depth) in this process (meant to be a fresh one: the RSS
    columns are this process's peaks): the row of :data:`FIELDS`."""
    import mitsuba as mi
    import drjit as dr
    from ..validation.scenefiles import envmap_param, pick_variant
    from .dynamic import kernel_stats
    t_run = time.perf_counter()
    variant = pick_variant(spec.get("variant"))
    mi.set_variant(variant)
    threads, _ = common.set_threads(spec.get("threads"))
    blas = threads
    if spec.get("blas_threads"):
        from threadpoolctl import threadpool_limits
        threadpool_limits(int(spec["blas_threads"]), user_api="blas")
        blas = int(spec["blas_threads"])
    spec = dict(spec, threads_used=threads)
    row = base_row(spec)
    row.update(variant=variant, drjit=dr.__version__, mitsuba=mi.__version__, blas_threads=blas)
    depth, spp = int(spec["depth"]), int(spec["spp"])
    scene = mi.load_dict(scene_dict(spec["scene"], spec["ply"], spec["res"], spp), optimize=False)
    _, key = envmap_param(scene)
    params = mi.traverse(scene)
    T0 = mi.Transform4f(params[key])
    gc.collect()
    rss_load = _rss_bytes()

    def integrator(d):
        return mi.load_dict({"type": "shprt", "max_depth": int(d), "indirect_samples": int(spec["samples"]),
                             "cache": True, "cache_dir": spec["cache_dir"], "progress": False})

    def render(integ):
        t0 = time.perf_counter()
        img = mi.render(scene, integrator=integ, spp=spp, seed=0)
        arr = np.array(img)
        dr.sync_thread()
        return time.perf_counter() - t0, arr

    # 1. a direct-only frame: the baseline peak (and, in the max_depth = 2 child, the visibility)
    phase("direct frame")
    direct = integ = integrator(2)
    t_first, _ = render(integ)
    row.update(direct_prepare_s=integ.plan.timings.get("precompute"),
               vis_cached=int(all(e.vis.cached for e in integ.state.entries)))
    rss_direct = _rss_bytes()
    row.update(rss_load_mb=_mb(rss_load), rss_direct_mb=_mb(rss_direct))
    if depth == 2:
        row.update(first_s=t_first, bounces=0, rss_peak_mb=_mb(rss_direct))
    else:
        # 2. the interreflected transfer: the first frame of max_depth = depth (the direct-only
        # integrator stays: its frames are interleaved with this one's below)
        phase("interreflection")
        integ = integrator(depth)
        dr.sync_thread()
        dr.kernel_history_clear()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
            t_first, _ = render(integ)
            hist = dr.kernel_history()
        rss_peak = _rss_bytes()
        rec = integ.plan.indirect
        tr = rec.transfer if rec is not None else None
        if tr is None:
            raise RuntimeError(f"max_depth={depth}: the plan has no interreflected transfer")
        row.update(first_s=t_first, indirect_s=integ.plan.timings.get("indirect"), transfer_s=tr.seconds,
                   compile_s=kernel_stats(hist)["compile_s"], bounces=int(tr.bounces),
                   converged=int(bool(tr.converged)), added_pct=";".join(f"{100 * a:.3g}" for a in tr.added),
                   nodes=int(tr.nodes), n_L=int(tr.n_L), rays=int(tr.rays), hits=int(tr.hits),
                   hit_frac=tr.hits / tr.rays if tr.rays else None, transfer_cached=int(bool(tr.cached)),
                   transfer_bytes=int(tr.memory_bytes()),
                   bytes_per_node=tr.memory_bytes() / tr.nodes if tr.nodes else None,
                   rss_peak_mb=_mb(rss_peak), rss_increase_mb=_mb(max(0, rss_peak - rss_direct)),
                   rss_bytes_per_node=max(0, rss_peak - rss_direct) / tr.nodes if tr.nodes else None)
    if row.get("n_L") is None:
        row["n_L"] = int(integ.plan.lighting.order)
    # 3. warm frames (nothing changed) and relit frames (the envmap turned a further 30 degrees each)
    phase("frames")

    def history(fn):
        """``(seconds, compile seconds, kernels compiled or loaded)`` of ``fn()``."""
        dr.sync_thread()
        dr.kernel_history_clear()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
            t0 = time.perf_counter()
            fn()
            t = time.perf_counter() - t0
            ks = kernel_stats(dr.kernel_history())
        return t, ks["compile_s"], ks["compiled"] + ks["loaded"]

    def frame(it, update=(0.0, 0.0, 0)):
        """One timed frame of integrator ``it``; ``update``: the scene change before it
        (:func:`history` of it), counted in."""
        before = it.state
        t, c, n = history(lambda: render(it))
        return dict(frame_s=update[0] + t, update_s=update[0], prepare_s=float(it.timings.get("prepare", 0.0)),
                    shading_s=float(it.timings.get("shading", 0.0)), compile_s=update[1] + c,
                    compiled=update[2] + n, relit=int(it.state is not before and it.state.changes.lighting.relit))

    def turn(angle):
        def go():
            params[key] = common.z_rotation(angle) @ mi.Transform4f(T0)
            params.update()
        return go

    def pair(i, change=None):
        """``(this depth's frame, the direct-only frame)`` after ``change`` (shared: its
        time is in both), rendered in alternating order; one frame for max_depth 2."""
        u = history(change) if change is not None else (0.0, 0.0, 0)
        if integ is direct:
            f = frame(integ, u)
            return f, f
        order = (integ, direct) if i % 2 == 0 else (direct, integ)
        out = {id(it): frame(it, u) for it in order}
        return out[id(integ)], out[id(direct)]

    warm = [pair(i) for i in range(int(spec["warm"]))]
    relit = []
    try:
        first = pair(0, turn(RELIT_DEG))            # untimed: kernels only a rotation needs compile here
        row["relit_first_s"] = first[0]["frame_s"]
        for i in range(2, int(spec["relit"]) + 2):
            relit.append(pair(i, turn(RELIT_DEG * i)))
    finally:
        params[key] = mi.Transform4f(T0)
        params.update()
    dwarm, drelit = [g for _, g in warm], [g for _, g in relit]
    warm, relit = [f for f, _ in warm], [f for f, _ in relit]

    def med(rs, k, scale=1.0):
        return scale * common.median([r[k] for r in rs]) if rs else None
    wm, rm = med(warm, "frame_s"), med(relit, "frame_s")
    rest = common.median([r["frame_s"] - r["compile_s"] for r in relit]) if relit else None
    dwm, drm = med(dwarm, "frame_s"), med(drelit, "frame_s")
    row.update(warm_med_s=wm, warm_min_s=min(w["frame_s"] for w in warm) if warm else None,
               warm_shading_s=med(warm, "shading_s"), warm_compiled=sum(w["compiled"] for w in warm),
               relit_med_s=rm, relit_min_s=min(r["frame_s"] for r in relit) if relit else None,
               relit_update_ms=med(relit, "update_s", 1e3), relit_prepare_ms=med(relit, "prepare_s", 1e3),
               relit_shading_s=med(relit, "shading_s"), relit_compile_ms=med(relit, "compile_s", 1e3),
               relit_compiled=sum(r["compiled"] for r in relit),
               relit_warm_ratio=rm / wm if wm and rm else None,
               relit_warm_min_ratio=min(r["frame_s"] for r in relit) / min(w["frame_s"] for w in warm)
               if warm and relit else None,
               relit_nocompile_ratio=rest / wm if wm and rest else None,
               relit=f"{sum(r['relit'] for r in relit)}/{len(relit)}",
               direct_warm_med_s=dwm, direct_relit_med_s=drm,
               warm_vs_direct=wm / dwm if wm and dwm else None, relit_vs_direct=rm / drm if rm and drm else None)
    row["relit_ok"] = None if row["relit_warm_ratio"] is None else int(row["relit_warm_ratio"] <= RELIT_LIMIT)
    notes = []
    if depth != 2 and row.get("transfer_cached"):
        notes.append("transfer loaded from the disk cache: not a compute time")
    if depth != 2 and not row.get("vis_cached"):
        notes.append("visibility not cached")
    row["status"] = "ok" + (f" ({'; '.join(notes)})" if notes else "")
    row["wall_s"] = time.perf_counter() - t_run
    return row


def _child(spec, queue):
    """:func:`run_config` in a spawned child: ``('phase', name)`` messages, then
    ``('result', row)`` or ``('error', text)`` on ``queue``."""
    try:
        import mi_shprod  # noqa: F401  (libLLVM selection before drjit/mitsuba)
        row = run_config(spec, phase=lambda name: queue.put(("phase", name)))
    except BaseException as ex:   # noqa: BLE001  (reported by the parent)
        import traceback
        queue.put(("error", f"{type(ex).__name__}: {ex}\n{traceback.format_exc()}"))
        return
    queue.put(("result", row))


def run_isolated(spec, timeout_s: float, log=common.progress) -> dict:
    """:func:`run_config` in a fresh (spawned) process given ``timeout_s`` seconds:
    its row, or a row with the settings and a status saying what went wrong."""
    run = common.run_in_child(_child, (spec,), lambda where, since, t0: (t0 + timeout_s, "--run-timeout-s"))
    if run.result is not None:
        return run.result
    row = dict(base_row(spec), wall_s=run.seconds)
    if run.err is not None:
        log(f"  {spec['scene']} | max_depth {spec['depth']} | child error:\n{run.err}")
    row["status"] = run.status({"--run-timeout-s": timeout_s})
    return row


# ----------------------------------------------------------------------------- the benchmark

def parse_depths(s) -> list:
    """``--depths``: comma-separated ``max_depth`` values, -1 or >= 3 (2, the direct-only
    baseline, always runs first)."""
    out = []
    for x in common.choice_list(s, what="depth", command="bench indirect"):
        try:
            d = int(x)
        except ValueError:
            raise SystemExit(f"bench indirect: --depths expects integers, got {x!r}") from None
        if d != -1 and d < 3:
            raise SystemExit(f"bench indirect: --depths: {d} adds no bounce (use -1 or >= 3; 2 always runs)")
        if d not in out:
            out.append(d)
    return out


def run(args, log=common.progress):
    """Every (scene, max_depth), each in a fresh process: ``(header, rows)``."""
    t_start = time.perf_counter()
    scenes = common.choice_list(args.scenes, list(SCENES), "scene", command="bench indirect")
    depths = [2] + parse_depths(args.depths)
    res = common.parse_res(args.res, "bench indirect")
    cache_dir = os.path.abspath(os.path.join(args.out, "indirect_cache"))
    shutil.rmtree(cache_dir, ignore_errors=True)
    plys = write_assets(scenes, os.path.abspath(os.path.join(args.out, "indirect_assets")))
    header = dict(cpu=common.cpu_model(), cores=os.cpu_count(), load_start=common.loadavg(),
                  res=f"{res[0]}x{res[1]}", spp=args.spp, warm=args.warm, relit=args.relit, samples=args.samples,
                  scenes=", ".join(scenes), depths=", ".join(map(str, depths)),
                  kernel_cache=os.environ.get("DRJIT_CACHE_DIR") or "default")
    rows = []
    try:
        for s in scenes:
            log(f"{s}: {vertex_count(s)} mesh vertices{' + floor' if SCENES[s][2] else ''}")
            for d in depths:
                spec = dict(scene=s, ply=plys[s], depth=d, res=res, spp=args.spp, warm=args.warm, relit=args.relit,
                            samples=args.samples, cache_dir=cache_dir, threads=args.threads, variant=args.variant,
                            blas_threads=args.blas_threads)
                row = run_isolated(spec, args.run_timeout_s, log)
                rows.append(row)
                for k in ("variant", "drjit", "mitsuba", "blas_threads"):
                    if row.get(k):
                        header.setdefault(k, row[k])
                if "threads" not in header and row.get("threads"):
                    header["threads"] = row["threads"]
                log(f"  {s} | max_depth {d:>2} | " + (
                    (f"bounces {row.get('bounces')} ({row.get('added_pct')} %), indirect "
                     f"{common.fmt(row.get('indirect_s'))} s, transfer {common.fmt(_mb(row.get('transfer_bytes')))} MB, "
                     f"peak RSS +{common.fmt(row.get('rss_increase_mb'))} MB; " if d != 2 else
                     f"direct precompute {common.fmt(row.get('direct_prepare_s'))} s; ")
                    + f"warm {common.fmt(row.get('warm_med_s'))} s, relit {common.fmt(row.get('relit_med_s'))} s"
                    if str(row.get("status", "")).startswith("ok") else row.get("status", "")))
    finally:
        shutil.rmtree(cache_dir, ignore_errors=True)
    header.update(load_end=common.loadavg(), elapsed_s=time.perf_counter() - t_start)
    return header, rows


def build_parser(prog="python -m mi_shprod.bench indirect"):
    ap = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    common.add_output_options(ap, QUICK)
    ap.add_argument("--scenes", help=f"subset of {', '.join(SCENES)} (default {DEFAULTS['scenes']})")
    ap.add_argument("--depths", help="max_depth values, -1 or >= 3 (2, direct only, always runs first; "
                                     f"default {DEFAULTS['depths']})")
    ap.add_argument("--samples", type=int, help=f"shprt's indirect_samples (default {DEFAULTS['samples']})")
    ap.add_argument("--res", help=f"WxH (default {DEFAULTS['res']})")
    ap.add_argument("--spp", type=int, help=f"samples per pixel (default {DEFAULTS['spp']})")
    ap.add_argument("--warm", type=int, help=f"unchanged warm frames (default {DEFAULTS['warm']})")
    ap.add_argument("--relit", type=int, help=f"relit frames, {RELIT_DEG:g} deg apart (default {DEFAULTS['relit']})")
    ap.add_argument("--run-timeout-s", type=float,
                    help=f"give up on a (scene, max_depth) child after this many seconds "
                         f"(default {DEFAULTS['run_timeout_s']:g})")
    ap.add_argument("--blas-threads", type=int, default=None,
                    help="numpy's BLAS threads in the children (default: as many as --threads; the "
                         "interreflection's per-frame view is a BLAS product)")
    ap.add_argument("--keep-kernel-cache", action="store_true",
                    help="use Dr.Jit's default on-disk kernel cache instead of a fresh temporary one "
                         "(compile_s then shows cache hits)")
    ap.add_argument("--variant", default=None, help="Mitsuba variant (default llvm_ad_rgb, cuda_ad_rgb if present)")
    ap.add_argument("--no-plot", action="store_true", help="no indirect.png")
    return ap


def _fill_defaults(args):
    common.fill_defaults(args, QUICK, DEFAULTS)
    if args.warm < 1 or args.relit < 1 or args.spp < 1 or args.samples < 16:
        raise SystemExit("bench indirect: --warm, --relit and --spp must be >= 1, --samples >= 16")
    return args


def main(argv=None) -> int:
    args = _fill_defaults(build_parser().parse_args(argv))
    common.fresh_kernel_cache(args.keep_kernel_cache)   # before drjit is imported (the children inherit it)
    header, rows = run(args)
    from .indirect_report import report           # the table and plot (imported where used)
    report(header, rows, args.out, docs_dir=args.docs or None, plot=not args.no_plot)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
