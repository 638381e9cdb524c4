"""The measurements of ``bench render``: the settings of the sweep and of the FPS
table, the path-traced reference and its metrics (:mod:`mi_shprod.validation`),
and one scene's sweep (:func:`run_scene`) and the FPS rows (:func:`run_fps`).
What every column means: :mod:`mi_shprod.bench.render`. (:mod:`mi_shprod.validation`
imports Mitsuba, so it is imported where it is used, not with this module.)"""
from __future__ import annotations

import gc
import glob
import math
import os
import time

import numpy as np

from . import common

REF_SEEDS = 8        # the reference: --ref-spp samples per pixel as this many seeds
MASK_SUB = 4         # sub-pixel rays per pixel side of the metric mask (validation.shape_map)

# scene-specific mixed orders (sweep and FPS): label, shprt properties
MIXED = {
    "scene_a_diffuse": ("mixed L9 V9 R(teapot 11, torus 5, plane 5) [Fig.1a-like]",
                        dict(light_order=9, visibility_order=9, brdf_order=5,
                             brdf_orders="teapot:11, torus:5, plane:5")),
    "scene_a_sky": ("mixed L12 V8 R3",
                    dict(light_order=12, visibility_order=8, brdf_order=3)),
    "scene_b_glossy": ("mixed L7 V9 R(teapot 11, sphere 3, plane 3)",
                       dict(light_order=7, visibility_order=9, brdf_order=3,
                            brdf_orders="teapot:11, sphere:3, plane:3")),
    "scene_c_spheres": ("mixed L9 V(3,5,9; plane 9) R3 [Fig.11-like]",
                        dict(light_order=9, brdf_order=3, visibility_order=9,
                             visibility_orders="sphere_3:3, sphere_5:5, sphere_9:9, plane:9")),
}

# FPS settings: (scene stem, label, properties)
FPS_SETTINGS = [
    ("scene_a_diffuse", "n=10 sphgrid exact [Table 2a]",
     dict(light_order=10, visibility_order=10, brdf_order=10, method="sphgrid")),
    ("scene_a_diffuse", "n=10 gaunt (traditional)",
     dict(light_order=10, visibility_order=10, brdf_order=10, method="gaunt")),
    ("scene_a_diffuse", "n=10 recursive",
     dict(light_order=10, visibility_order=10, brdf_order=10, method="recursive")),
    ("scene_a_diffuse", "n=10 sphgrid t=19 (approx.)",
     dict(light_order=10, visibility_order=10, brdf_order=10, method="sphgrid", grid_t=19)),
    ("scene_a_diffuse", MIXED["scene_a_diffuse"][0], MIXED["scene_a_diffuse"][1]),
    ("scene_c_spheres", MIXED["scene_c_spheres"][0], MIXED["scene_c_spheres"][1]),
    ("scene_b_glossy", MIXED["scene_b_glossy"][0], MIXED["scene_b_glossy"][1]),
    ("scene_a_diffuse", "auto tol=0.01 (default)", dict()),
]
QUICK_FPS = (0, 4, 5)


# ----------------------------------------------------------------------------- helpers

def _floats(s):
    return [float(x) for x in str(s).split(",") if x.strip()]


def _ints(s):
    return [int(x) for x in str(s).split(",") if x.strip()]


def scene_files(names=None):
    """The scene files of the run: every ``*.xml`` of the scenes folder
    (:func:`mi_shprod.validation.scenes_dir`), or those named (stem, short name
    without ``scene_``, or file name)."""
    from .. import validation as V
    files = sorted(glob.glob(os.path.join(V.scenes_dir(), "*.xml")))
    if not names:
        return files
    out = []
    for n in names:
        hit = [f for f in files if os.path.splitext(os.path.basename(f))[0] in (n, f"scene_{n}")
               or os.path.basename(f) == n]
        if not hit:
            raise SystemExit(f"bench render: unknown scene {n!r} (have: "
                             f"{', '.join(os.path.splitext(os.path.basename(f))[0] for f in files)})")
        out += hit
    return out


class Setting:
    def __init__(self, family, label, props, order=None, tolerance=None):
        self.family, self.label, self.props = family, label, dict(props)
        self.method = self.props.get("method", "sphgrid")
        self.grid_t = self.props.get("grid_t", "exact")
        self.order, self.tolerance = order, tolerance


def sweep_settings(stem, orders, tolerances, fractions, methods):
    out = []
    for tol in tolerances:
        out.append(Setting("auto", f"auto tol={tol:g}", dict(tolerance=tol), tolerance=tol))
    if stem in MIXED:
        lab, props = MIXED[stem]
        out.append(Setting("mixed", lab, props))
    for n in orders:
        base = dict(light_order=n, visibility_order=n, brdf_order=n)
        t_ex = 3 * n - 2
        if "sphgrid" in methods:
            out.append(Setting("uniform", f"n={n} sphgrid exact", dict(base, method="sphgrid"), order=n))
            ts = sorted({max(2, math.ceil(f * t_ex)) for f in fractions} - {t_ex}, reverse=True)
            for t in ts:
                if t < t_ex:
                    out.append(Setting("uniform", f"n={n} sphgrid t={t}",
                                       dict(base, method="sphgrid", grid_t=t), order=n))
        for m in ("gaunt", "recursive"):
            if m in methods:
                out.append(Setting("uniform", f"n={n} {m}", dict(base, method=m), order=n))
    return out


def _uniq(vals):
    u = sorted(set(vals))
    return ",".join(str(v) for v in u)


def describe_state(state):
    """Orders and grids actually used (from the integrator's frame plan)."""
    ents = state.entries
    nV = [(e.vis.order if e.vis.mode != "none" else 1) for e in ents]
    nR = [e.brdf_order for e in ents]
    groups = list(state.groups.values())
    return dict(n_L=state.lighting.order, n_V=_uniq(nV), n_rho=_uniq(nR),
                t_used=_uniq([g.t for g in groups]), t_exact=_uniq([g.t_exact for g in groups]),
                groups=len(groups), vis_cached=int(all(e.vis.cached for e in ents)))


def get_reference(scene_path, scene, spp, cache_dir, res):
    """The path-traced reference of a scene and the pixels the metrics use.

    :func:`mi_shprod.validation.reference` (``path``, max_depth = 2, emitters hidden)
    with ``spp`` samples per pixel split over :data:`REF_SEEDS` seeds, cached on disk
    (``cache_dir``: None = the validation's default); the mask is the object-interior
    pixels of :func:`~mi_shprod.validation.shape_map`. Returns (reference, mask, info
    dict: source, cached, seconds, spp, noise_rel_mse, mask_pixels)."""
    from .. import validation as V
    k, per_seed = V.split_spp(spp, REF_SEEDS)
    t0 = time.perf_counter()
    ref = V.reference(scene_path, spp=per_seed, seeds=k, max_depth=2, hide_emitters=True,
                      cache_dir=cache_dir, resx=res[0], resy=res[1])
    secs = time.perf_counter() - t0
    mask = V.shape_map(scene, sub=MASK_SUB).interior
    info = dict(source="mi_shprod.validation.reference (interior-pixel mask)", cached=ref.cached,
                seconds=secs if ref.cached else ref.seconds, spp=ref.total_spp,
                noise_rel_mse=ref.noise(mask)["rel_mse"], mask_pixels=int(mask.sum()))
    return ref, mask, info


def count_hits(scene):
    """Camera samples that hit a surface (aov sh_normal at 1 spp, box filter)."""
    import mitsuba as mi
    aov = mi.load_dict({"type": "aov", "aovs": "nn:sh_normal"})
    img = np.array(aov.render(scene, seed=0, spp=1))
    return int(np.count_nonzero(np.linalg.norm(img[..., :3], axis=-1) > 0.5))


def time_render(integ, scene, spp, seed):
    """(seconds, image as numpy) of one render, the copy to numpy and the wait for
    the device included."""
    return common.timed(common.synced(lambda: np.array(integ.render(scene, seed=seed, spp=spp))))


def kernel_breakdown(integ, scene, spp):
    """One more steady render with Dr.Jit's kernel history: launches, JIT kernels,
    their summed execution time, the largest one, and the rest of the wall time
    (tracing, Python, scheduling: ``host_ms``)."""
    import drjit as dr
    dr.sync_thread()
    try:
        dr.kernel_history_clear()
    except Exception:
        pass
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
        secs, _ = time_render(integ, scene, spp, seed=99)
        hist = dr.kernel_history()
    jit = [k for k in hist if str(k.get("type")).endswith("JIT")]
    ex = [float(k.get("execution_time") or 0.0) for k in jit]
    tot = float(sum(float(k.get("execution_time") or 0.0) for k in hist))
    kinds = [str(k.get("type")) for k in hist]
    return dict(kernel_launches=len(hist), jit_kernels=len(jit), jit_exec_ms=sum(ex),
                memcpy=sum(k.endswith("Memcpy") for k in kinds), memset=sum(k.endswith("Memset") for k in kinds),
                max_kernel_ms=max(ex) if ex else 0.0, host_ms=max(0.0, secs * 1e3 - tot))


FRONT_MARGIN = 0.01   # a slower setting joins the front only if its error is this much lower (relative)


def pareto(rows, margin=FRONT_MARGIN):
    """Indices (into rows) of the Pareto front by (shading_s, rel_mse): sorted by
    time, a row joins when its error is below ``(1 - margin)`` times the best error
    of every faster row (so methods with the same result up to float32 rounding
    do not all count)."""
    ok = [(r["shading_s"], r["rel_mse"], i) for i, r in enumerate(rows)
          if r.get("status") == "ok" and r.get("rel_mse") is not None and math.isfinite(r["rel_mse"])]
    ok.sort()
    front, best = [], math.inf
    for t, e, i in ok:
        if e < best * (1.0 - margin):
            front.append(i)
            best = e
    return front


# ----------------------------------------------------------------------------- the sweep

def run_scene(path, args, res, bench_cache, ref_cache, log):
    """The sweep of one scene file: (rows, reference info)."""
    from .. import validation as V
    import mitsuba as mi
    stem = os.path.splitext(os.path.basename(path))[0]
    W, H = res
    scene = V.load_scene(path, resx=W, resy=H, spp=args.spp)
    ref, mask, rinfo = get_reference(path, scene, args.ref_spp, ref_cache, res)
    t_scene = time.perf_counter()   # the budget covers the sweep, not the (cached) reference
    rsecs = "cached" if rinfo.get("cached") else f"{rinfo.get('seconds', float('nan')):.1f} s"
    log(f"{stem}: reference ({rinfo.get('source')}, {args.ref_spp} spp): {rsecs}, "
        f"noise rel. MSE {common.fmt(rinfo.get('noise_rel_mse'), '{:.2e}')}")
    hits = count_hits(scene)
    hit_frac = hits / float(W * H)
    settings = sweep_settings(stem, _ints(args.orders), _floats(args.tolerances),
                              _floats(args.t_fractions), args.methods.split(","))
    rows, cold, blocked = [], {}, {}
    for s in settings:
        row = dict(scene=stem, family=s.family, setting=s.label, method=s.method,
                   grid_t=s.grid_t, order=s.order if s.order is not None else "",
                   tolerance=s.tolerance if s.tolerance is not None else s.props.get("tolerance", ""),
                   width=W, height=H, spp=args.spp, shading_points=W * H * args.spp,
                   hit_points=int(round(hit_frac * W * H * args.spp)), ref_spp=rinfo.get("spp", args.ref_spp),
                   ref_noise_rel_mse=rinfo.get("noise_rel_mse"), mask_pixels=rinfo.get("mask_pixels"),
                   threads=args.threads_used)
        el = time.perf_counter() - t_scene
        if el > args.scene_budget_s:
            row["status"] = f"skipped (scene budget {args.scene_budget_s:.0f} s used)"
            rows.append(row)
            continue
        if s.order is not None and s.method in blocked and s.order > blocked[s.method]:
            row["status"] = (f"skipped ({s.method} first render at n={blocked[s.method]} "
                             f"> {args.max_first_s:.0f} s)")
            rows.append(row)
            continue
        props = {"type": "shprt", "max_depth": 2, "progress": False, "cache": True,     # the reference's depth
                 "cache_dir": os.path.join(bench_cache, stem), "hide_emitters": True, **s.props}
        try:
            integ = mi.load_dict(props)
            t0 = time.perf_counter()
            img = integ.render(scene, seed=0, spp=args.spp)
            np.array(img)
            first_total = time.perf_counter() - t0
            tm = dict(integ.timings)
            state = integ.state
            row.update(describe_state(state))
            row["precompute_s"] = tm.get("prepare")
            row["first_render_s"] = first_total - tm.get("prepare", 0.0)
            # settings with the same visibility orders share the cached vectors (the cache
            # key is the order each shape precomputes: max_order for auto, else its order)
            vkey = tuple(sorted((e.name, "auto" if e.vis_auto else e.vis.order) for e in state.entries))
            if not row["vis_cached"]:
                cold.setdefault(vkey, row["precompute_s"])
            row["precompute_cold_s"] = cold.get(vkey)
            times, arr = [], None
            for r in range(args.repeat):
                dt, arr = time_render(integ, scene, args.spp, seed=r + 1)
                times.append(dt)
            row["shading_s"] = min(times)
            row["shading_median_s"] = common.median(times)
            row["fps"] = 1.0 / row["shading_s"]
            row["mpoints_per_s"] = row["shading_points"] / row["shading_s"] / 1e6
            m = V.compare(arr, ref, mask)
            row.update(rel_mse=m["rel_mse"], psnr=m["psnr"], mean_err=m.get("mean_err"),
                       excess=m.get("excess"))
            row["status"] = "ok"
            if s.order is not None and row["first_render_s"] > args.max_first_s:
                blocked[s.method] = s.order
        except Exception as ex:
            row["status"] = f"error: {type(ex).__name__}: {str(ex).splitlines()[0][:120]}"
        finally:
            integ = None
            gc.collect()
        rows.append(row)
        log(f"  {stem} | {s.label:<44} | {row['status']:<8} "
            f"pre {common.fmt(row.get('precompute_s'))} s, first {common.fmt(row.get('first_render_s'))} s, "
            f"frame {common.fmt(row.get('shading_s'))} s, relMSE {common.fmt(row.get('rel_mse'), '{:.2e}')}")
    for i in pareto(rows):
        rows[i]["pareto"] = 1
    for r in rows:
        r.setdefault("pareto", 0)
    return rows, rinfo


def run_fps(args, log, bench_cache):
    """The FPS rows (:data:`FPS_SETTINGS`; with ``--quick`` those of :data:`QUICK_FPS`)."""
    from .. import validation as V
    import mitsuba as mi
    W, H = common.parse_res(args.fps_res, "bench render", "--fps-res")
    out = []
    todo = [FPS_SETTINGS[i] for i in (QUICK_FPS if args.quick else range(len(FPS_SETTINGS)))]
    scenes, baselines = {}, {}
    for stem, label, props in todo:
        path = os.path.join(V.scenes_dir(), stem + ".xml")
        if not os.path.isfile(path):
            continue
        if stem not in scenes:
            scenes[stem] = V.load_scene(path, resx=W, resy=H, spp=1)
            hits = count_hits(scenes[stem])
            aov = mi.load_dict({"type": "aov", "aovs": "nn:sh_normal"})
            time_render(aov, scenes[stem], 1, 0)
            baselines[stem] = (hits, min(time_render(aov, scenes[stem], 1, s)[0] for s in range(1, 4)))
        scene = scenes[stem]
        hits, base = baselines[stem]
        row = dict(scene=stem, setting=label, method=props.get("method", "sphgrid"), width=W, height=H,
                   spp=1, shading_points=W * H, hit_points=hits, baseline_s=base,
                   threads=args.threads_used)
        try:
            integ = mi.load_dict({"type": "shprt", "max_depth": 2, "progress": False, "cache": True,
                                  "cache_dir": os.path.join(bench_cache, stem), **props})
            t0 = time.perf_counter()
            np.array(integ.render(scene, seed=0, spp=1))
            first = time.perf_counter() - t0
            row["precompute_s"] = integ.timings.get("prepare")
            row["first_render_s"] = first - integ.timings.get("prepare", 0.0)
            row.update({k: v for k, v in describe_state(integ.state).items()
                        if k in ("n_L", "n_V", "n_rho", "t_used")})
            times = [time_render(integ, scene, 1, seed=r + 1)[0] for r in range(args.fps_repeat)]
            row["shading_s"] = min(times)
            row["shading_median_s"] = common.median(times)
            row["fps"] = 1.0 / row["shading_s"]
            row["mpoints_per_s"] = W * H / row["shading_s"] / 1e6
            row.update(kernel_breakdown(integ, scene, 1))
            row["status"] = "ok"
        except Exception as ex:
            row["status"] = f"error: {type(ex).__name__}: {str(ex).splitlines()[0][:120]}"
        finally:
            integ = None
            gc.collect()
        out.append(row)
        log(f"  FPS | {stem} | {label:<44} | {row['status']} {common.fmt(row.get('fps'))} FPS")
    return out
