"""render: speed and accuracy of the ``shprt`` integrator on the scenes of ``scenes/``.

For every scene (``--scenes``; default all ``scenes/*.xml``), at a modest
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
  ``--ref-spp`` samples per pixel, rendered once and cached on disk. With
  :mod:`mi_shprod.validate` present (the normal case) the reference is
  :func:`mi_shprod.validate.reference` (8 seeds × ref_spp/8, emitters hidden)
  and the metrics are :func:`mi_shprod.validate.compare` over the pixels wholly
  inside one shape (:func:`~mi_shprod.validate.shape_map` ``.interior``:
  silhouettes, where a few-spp render is dominated by pixel sampling, are left
  out): ``rel_mse`` = Σ(x − r)² / Σ r² (linear RGB), ``psnr`` =
  10 log10(peak² / MSE) with peak the reference's maximum, ``excess`` =
  rel_mse / the reference's own noise rel. MSE (``ref_noise_rel_mse``; 1 = at
  the noise floor). Without it: :func:`reference_image` (two halves, noise =
  their rel. MSE / 4) and :func:`mi_shprod.render.metrics` over all pixels.
  Emitters are hidden in both images.

A scene stops when it has used ``--scene-budget-s``; a method whose first
render takes longer than ``--max-first-s`` is not run at higher orders of that
scene (rows marked ``skipped``). The Pareto front of every scene (the fastest
setting at each error level: no other setting is both faster and more accurate)
is printed and plotted; errors within 1 % of each other count as one level.

Frames per second of the shading stage alone at the paper's settings (Table 2):
the teapot scene (``scene_a_diffuse``) at n = 10 for every component (paper:
45,488 vertices on a GPU, 108 FPS with SphGrid) and at mixed orders (Fig. 1(a):
lighting 9, teapot BRDF 11, the others 5; Fig. 11: lighting 9, the three
spheres' visibility at 3/5/9), at ``--fps-res`` and 1 spp. The number of shading
points (pixels × spp; ``hit_points``: those on a surface) is printed so the
FPS can be compared: PRT here shades per pixel sample, the paper per vertex.

Outputs: tables on stdout (also ``DIR/render.txt``), ``DIR/render.csv`` (all
rows), ``DIR/render_pareto.csv``, ``DIR/render_fps.csv``,
``DIR/render_pareto.png``, ``DIR/render_times.png``; copied to ``docs/bench/``
(``--docs``; empty string: no copy; ``--quick`` copies only when ``--docs`` is given).
"""
from __future__ import annotations

import argparse
import gc
import glob
import io
import math
import os
import shutil
import sys
import time

import numpy as np

from . import common

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SCENES_DIR = os.path.join(REPO, "scenes")

DEFAULTS = dict(res="128x96", spp=4, ref_spp=1024, orders="3,5,8,10",
                tolerances="0.1,0.03,0.01,0.003,0.001", t_fractions="0.5,0.75",
                methods="sphgrid,gaunt,recursive", fps_res="256x192", fps_repeat=5,
                scene_budget_s=150.0, max_first_s=40.0, repeat=5)
QUICK = dict(res="64x48", spp=4, ref_spp=512, orders="3,6", tolerances="0.1,0.01",
             t_fractions="0.5", methods="sphgrid,gaunt,recursive", fps_res="128x96", fps_repeat=3,
             scene_budget_s=30.0, max_first_s=15.0, repeat=2)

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


# ----------------------------------------------------------------------------- helpers

def _parse_res(s):
    try:
        w, h = (int(x) for x in s.lower().split("x"))
        return w, h
    except Exception:
        raise SystemExit(f"bench render: --res expects WxH, got {s!r}")


def _floats(s):
    return [float(x) for x in str(s).split(",") if x.strip()]


def _ints(s):
    return [int(x) for x in str(s).split(",") if x.strip()]


def scene_files(names=None):
    files = sorted(glob.glob(os.path.join(SCENES_DIR, "*.xml")))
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
    """Orders and grids actually used (from the integrator's PRTScene)."""
    ents = state.entries
    nV = [(e.vis.order if e.vis.mode != "none" else 1) for e in ents]
    nR = [e.brdf_order for e in ents]
    groups = list(state.groups.values())
    return dict(n_L=state.lighting.order, n_V=_uniq(nV), n_rho=_uniq(nR),
                t_used=_uniq([g.t for g in groups]), t_exact=_uniq([g.t_exact for g in groups]),
                groups=len(groups), vis_cached=int(all(e.vis.cached for e in ents)))


def _scene_hash(scene, extra):
    """Hash of everything Mitsuba exposes of the loaded scene (geometry, BSDFs,
    emitters, sensor) plus ``extra``: the reference cache key."""
    import mitsuba as mi
    from ..prt.cache import Hasher
    h = Hasher("bench-reference", extra, mi.__version__)
    params = mi.traverse(scene)
    for k in sorted(params.keys()):
        v = params[k]
        try:
            h.update((k, np.asarray(v).astype(np.float32)))
        except Exception:
            h.update((k, str(v)))
    for s in scene.shapes():
        h.update((s.id(), str(s.bsdf()).split("\n")[0]))
    return h.hexdigest()


def reference_image(scene, spp, seed=1, hide_emitters=True, cache_dir=None, log=None):
    """Path-traced reference (``path``, max_depth = 2) of a loaded scene, cached on disk.

    The image is the mean of two renders at spp/2 with seeds ``seed`` and
    ``seed + 1``; returns (image [H, W, 3] float32, info dict with ``noise_rel_mse``
    = relative MSE between the halves / 4, i.e. the expected relative MSE of the
    mean against the noise-free image, ``seconds`` and ``cached``).
    """
    import mitsuba as mi
    import drjit as dr
    from ..prt.cache import Cache
    from ..render import metrics
    cache = Cache(cache_dir)
    film = scene.sensors()[0].film()
    key = _scene_hash(scene, ("path", 2, int(spp), int(seed), bool(hide_emitters),
                              tuple(int(x) for x in film.crop_size())))
    hit = cache.load(key)
    if hit is not None:
        a, meta = hit
        return a["image"], dict(meta, cached=True)
    integ = mi.load_dict({"type": "path", "max_depth": 2, "hide_emitters": bool(hide_emitters)})
    half = max(1, int(spp) // 2)
    t0 = time.perf_counter()
    imgs = []
    for s in (seed, seed + 1):
        img = integ.render(scene, seed=s, spp=half)
        imgs.append(np.array(img, dtype=np.float64)[..., :3])
        dr.sync_thread()
    secs = time.perf_counter() - t0
    ref = 0.5 * (imgs[0] + imgs[1])
    noise = metrics(imgs[0], imgs[1])["rel_mse"] / 4.0
    meta = dict(noise_rel_mse=float(noise), seconds=float(secs), spp=2 * half, seed=int(seed))
    cache.save(key, {"image": ref.astype(np.float32)}, meta)
    return ref.astype(np.float32), dict(meta, cached=False)


class RefHandle:
    """A reference image and how to compare a PRT image with it (``compare(img)``:
    rel_mse, psnr, mean_err, noise_rel_mse, excess, pixels)."""

    def __init__(self, source, image, info, compare):
        self.source, self.image, self.info, self._compare = source, image, info, compare

    def compare(self, img):
        return self._compare(img)


def get_reference(scene_path, scene, spp, cache_dir, res):
    """The validation module's reference and metrics (:func:`mi_shprod.validate.reference`,
    8 seeds × spp/8, object-interior mask of :func:`~mi_shprod.validate.shape_map`,
    :func:`~mi_shprod.validate.compare`) when that module exists, else the
    benchmark's own (:func:`reference_image`, all pixels, :func:`mi_shprod.render.metrics`)."""
    try:
        from .. import validate as V
    except Exception:
        V = None
    if V is not None and all(hasattr(V, a) for a in ("reference", "shape_map", "compare")):
        try:
            k = 8
            t0 = time.perf_counter()
            ref = V.reference(scene_path, spp=max(1, int(spp) // k), seeds=tuple(range(1001, 1001 + k)),
                              max_depth=2, hide_emitters=True, resx=res[0], resy=res[1])
            secs = time.perf_counter() - t0
            mask = V.shape_map(scene, sub=4).interior
            info = dict(source="mi_shprod.validate.reference (interior-pixel mask)", cached=ref.cached,
                        seconds=ref.seconds if not ref.cached else secs, spp=ref.total_spp,
                        noise_rel_mse=ref.noise(mask)["rel_mse"], mask_pixels=int(mask.sum()))

            def cmp(img, _ref=ref, _mask=mask):
                m = V.compare(img, _ref, _mask)
                return dict(rel_mse=m["rel_mse"], psnr=m["psnr"], mean_err=m.get("mean_err"),
                            noise_rel_mse=m.get("noise_rel_mse"), excess=m.get("excess"),
                            pixels=m.get("pixels"))
            return RefHandle(info["source"], ref.mean, info, cmp)
        except Exception as ex:  # pragma: no cover - depends on the other module
            common.progress(f"mi_shprod.validate reference/metrics failed ({type(ex).__name__}: {ex}); "
                            "using the benchmark's own cached reference")
    from ..render import metrics
    img, info = reference_image(scene, spp, hide_emitters=True, cache_dir=cache_dir)
    info["source"] = "bench.render.reference_image (all pixels)"
    info["mask_pixels"] = int(img.shape[0] * img.shape[1])

    def cmp(x, _ref=img, _noise=info.get("noise_rel_mse")):
        m = metrics(x, _ref)
        return dict(rel_mse=m["rel_mse"], psnr=m["psnr"], noise_rel_mse=_noise,
                    excess=m["rel_mse"] / _noise if _noise else None, pixels=info["mask_pixels"],
                    mean_err=float(np.sum(np.asarray(x)[..., :3]) / np.sum(_ref[..., :3]) - 1.0))
    return RefHandle(info["source"], img, info, cmp)


def count_hits(scene, spp=1):
    """Camera samples that hit a surface (aov sh_normal at 1 spp, box filter)."""
    import mitsuba as mi
    aov = mi.load_dict({"type": "aov", "aovs": "nn:sh_normal"})
    img = np.array(aov.render(scene, seed=0, spp=1))
    return int(np.count_nonzero(np.linalg.norm(img[..., :3], axis=-1) > 0.5)), img.shape[1], img.shape[0]


def time_render(integ, scene, spp, seed):
    import drjit as dr
    t0 = time.perf_counter()
    img = integ.render(scene, seed=seed, spp=spp)
    arr = np.array(img)
    dr.sync_thread()
    return time.perf_counter() - t0, arr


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
    import mitsuba as mi
    from ..render import load_scene
    stem = os.path.splitext(os.path.basename(path))[0]
    W, H = res
    scene = load_scene(path, resx=W, resy=H, spp=args.spp)
    R = get_reference(path, scene, args.ref_spp, ref_cache, res)
    t_scene = time.perf_counter()   # the budget covers the sweep, not the (cached) reference
    rinfo = R.info
    rsecs = "cached" if rinfo.get("cached") else f"{rinfo.get('seconds', float('nan')):.1f} s"
    log(f"{stem}: reference ({rinfo.get('source')}, {args.ref_spp} spp): {rsecs}, "
        f"noise rel. MSE {common.fmt(rinfo.get('noise_rel_mse'), '{:.2e}')}")
    hits, _, _ = count_hits(scene)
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
        props = {"type": "shprt", "progress": False, "cache": True,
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
            row["shading_median_s"] = float(np.median(times))
            row["fps"] = 1.0 / row["shading_s"]
            row["mpoints_per_s"] = row["shading_points"] / row["shading_s"] / 1e6
            m = R.compare(arr)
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
    import mitsuba as mi
    from ..render import load_scene
    W, H = _parse_res(args.fps_res)
    out = []
    todo = [FPS_SETTINGS[i] for i in (QUICK_FPS if args.quick else range(len(FPS_SETTINGS)))]
    scenes, baselines = {}, {}
    for stem, label, props in todo:
        path = os.path.join(SCENES_DIR, stem + ".xml")
        if not os.path.isfile(path):
            continue
        if stem not in scenes:
            scenes[stem] = load_scene(path, resx=W, resy=H, spp=1)
            hits, _, _ = count_hits(scenes[stem])
            aov = mi.load_dict({"type": "aov", "aovs": "nn:sh_normal"})
            time_render(aov, scenes[stem], 1, 0)
            baselines[stem] = (hits, min(time_render(aov, scenes[stem], 1, s)[0] for s in range(1, 4)))
        scene = scenes[stem]
        hits, base = baselines[stem]
        row = dict(scene=stem, setting=label, method=props.get("method", "sphgrid"), width=W, height=H,
                   spp=1, shading_points=W * H, hit_points=hits, baseline_s=base,
                   threads=args.threads_used)
        try:
            integ = mi.load_dict({"type": "shprt", "progress": False, "cache": True,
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
            row["shading_median_s"] = float(np.median(times))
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


# ----------------------------------------------------------------------------- report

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
    buf = io.StringIO()

    class Tee:
        def write(self, s):
            (file or sys.stdout).write(s)
            buf.write(s)

        def flush(self):
            (file or sys.stdout).flush()

    f = Tee()
    p = lambda *a: print(*a, file=f)  # noqa: E731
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
      "over the metric pixels (validate: pixels wholly inside one shape); front: * = on the Pareto front")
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


STYLE = {  # (family, method, exact?) -> colour, marker, label
    "auto": ("tab:red", "*", "auto (tolerance)"),
    "mixed": ("tab:purple", "P", "mixed orders"),
    "sphgrid": ("tab:blue", "o", "sphgrid exact"),
    "sphgrid_t": ("tab:cyan", "v", "sphgrid approx. t"),
    "gaunt": ("tab:orange", "s", "gaunt"),
    "recursive": ("tab:green", "D", "recursive"),
}


def _style_key(r):
    if r["family"] in ("auto", "mixed"):
        return r["family"]
    if r["method"] == "sphgrid":
        return "sphgrid" if str(r["grid_t"]) == "exact" else "sphgrid_t"
    return r["method"]


def plot_pareto(header, rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    stems = [s for s in header["scene_list"] if any(r["scene"] == s and r.get("status") == "ok" for r in rows)]
    if not stems:
        return
    nc = min(2, len(stems))
    nr = math.ceil(len(stems) / nc)
    fig, axes = plt.subplots(nr, nc, figsize=(6.4 * nc, 4.6 * nr), squeeze=False)
    for ax, stem in zip(axes.flat, stems):
        rr = [r for r in rows if r["scene"] == stem and r.get("status") == "ok"]
        seen = set()
        for r in rr:
            k = _style_key(r)
            col, mk, lab = STYLE[k]
            ax.scatter(r["shading_s"], r["rel_mse"], color=col, marker=mk, s=60 if k == "auto" else 34,
                       label=None if k in seen else lab, zorder=3, edgecolors="k", linewidths=0.3)
            seen.add(k)
            tag = (f"{r['order']}" if r["family"] == "uniform" else
                   f"{r['tolerance']:g}" if r["family"] == "auto" else "")
            if r["family"] == "uniform" and k == "sphgrid_t":
                tag += f",t{r['grid_t']}"
            if tag:
                ax.annotate(tag, (r["shading_s"], r["rel_mse"]), fontsize=6, xytext=(3, 2),
                            textcoords="offset points")
        fr = sorted((r for r in rr if r.get("pareto")), key=lambda r: r["shading_s"])
        if fr:
            xs, ys = [], []
            for r in fr:
                if xs:
                    xs.append(r["shading_s"])
                    ys.append(ys[-1])
                xs.append(r["shading_s"])
                ys.append(r["rel_mse"])
            ax.plot(xs, ys, "-", color="k", lw=1.0, alpha=0.7, label="Pareto front", zorder=2)
        noise = rr[0].get("ref_noise_rel_mse")
        if noise:
            ax.axhline(noise, ls="--", color="gray", lw=0.8, label="reference noise")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("steady shading time per frame [s]")
        ax.set_ylabel("relative MSE vs path (max_depth=2)")
        ax.set_title(f"{stem} ({rr[0]['width']}x{rr[0]['height']}, {rr[0]['spp']} spp)", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    for ax in list(axes.flat)[len(stems):]:
        ax.axis("off")
    fig.suptitle(f"shprt speed vs accuracy; labels: n (uniform), tol (auto); {header['cpu']}, "
                 f"{header['threads']} threads on {header['cores']} shared cores", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_times(header, rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    uni = [r for r in rows if r["family"] == "uniform" and r.get("status") == "ok"]
    if not uni:
        return
    stems = [s for s in header["scene_list"] if any(r["scene"] == s for r in uni)]
    lstyles = ["-", "--", ":", "-."]
    fig, (a1, a2, a3) = plt.subplots(1, 3, figsize=(16, 4.6))
    for si, stem in enumerate(stems):
        ls = lstyles[si % len(lstyles)]
        for k in ("sphgrid", "sphgrid_t", "gaunt", "recursive"):
            rr = sorted((r for r in uni if r["scene"] == stem and _style_key(r) == k), key=lambda r: r["order"])
            if k == "sphgrid_t":  # the smallest t of each order
                best = {}
                for r in rr:
                    if r["order"] not in best or int(r["grid_t"]) < int(best[r["order"]]["grid_t"]):
                        best[r["order"]] = r
                rr = [best[n] for n in sorted(best)]
            if not rr:
                continue
            col, mk, lab = STYLE[k]
            a1.plot([r["order"] for r in rr], [r["shading_s"] for r in rr], ls, marker=mk, color=col)
            a2.plot([r["order"] for r in rr], [r["first_render_s"] for r in rr], ls, marker=mk, color=col)
        rr = sorted((r for r in uni if r["scene"] == stem and _style_key(r) == "sphgrid"), key=lambda r: r["order"])
        a3.plot([r["order"] for r in rr], [r["precompute_cold_s"] for r in rr], ls, marker="o", color="k",
                label=stem)
    a1.set_title("steady shading time per frame", fontsize=10)
    a2.set_title("first shading pass (trace + compile)", fontsize=10)
    a3.set_title("precompute (cold: lighting, BRDF, visibility)", fontsize=10)
    for a in (a1, a2, a3):
        a.set_xlabel("uniform SH order n (n_L = n_V = n_rho)")
        a.set_ylabel("seconds")
        a.set_yscale("log")
        a.grid(True, which="both", alpha=0.3)
    from matplotlib.lines import Line2D
    meth = [Line2D([], [], color=STYLE[k][0], marker=STYLE[k][1], ls="-", label=STYLE[k][2])
            for k in ("sphgrid", "sphgrid_t", "gaunt", "recursive")]
    scn = [Line2D([], [], color="k", ls=lstyles[i % len(lstyles)], label=st) for i, st in enumerate(stems)]
    a1.legend(handles=meth + scn, fontsize=7)
    a3.legend(fontsize=7)
    fig.suptitle(f"colour/marker = method, line style = scene; sphgrid approx. t: the smallest t of the "
                 f"sweep; {header['res']} px, {header['spp']} spp; "
                 f"{header['cores']} shared cores", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ----------------------------------------------------------------------------- CLI

def build_parser(prog="python -m mi_shprod.bench render"):
    ap = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--scenes", nargs="*", help="scene stems (e.g. scene_a_diffuse or a_diffuse); "
                                                "default: every scenes/*.xml")
    ap.add_argument("--quick", action="store_true",
                    help=f"small run (~2 min): {', '.join(f'{k}={v}' for k, v in QUICK.items())}")
    ap.add_argument("--out", default=os.path.join("out", "bench"), help="output folder (default out/bench)")
    ap.add_argument("--docs", default=None,
                    help="copy CSV/PNG/TXT here (default docs/bench, with --quick: no copy; '' = no copy)")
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
    ap.add_argument("--threads", type=int, default=None, help="Dr.Jit threads (default: all cores)")
    ap.add_argument("--variant", default=None, help="Mitsuba variant (default llvm_ad_rgb, cuda_ad_rgb if present)")
    ap.add_argument("--ref-cache", default=None,
                    help="reference cache folder (default $MI_SHPROD_CACHE or .cache/mi_shprod, under references/)")
    ap.add_argument("--keep-vis-cache", action="store_true",
                    help="keep DIR/cache (visibility vectors) from an earlier run: precompute times then "
                         "show cache hits")
    ap.add_argument("--no-plot", action="store_true")
    return ap


def _fill_defaults(args):
    base = QUICK if args.quick else DEFAULTS
    if args.docs is None:   # a quick run must not replace the committed full-run tables
        args.docs = "" if args.quick else os.path.join(REPO, "docs", "bench")
    for k, v in base.items():
        if getattr(args, k, None) is None:
            setattr(args, k, v)
    return args


def run(args):
    import mi_shprod  # noqa: F401  (libLLVM selection, shprt registration)
    import mitsuba as mi
    import drjit as dr
    from ..prt.cache import cache_dir
    from ..render import pick_variant
    t_start = time.perf_counter()
    variant = pick_variant(args.variant)
    mi.set_variant(variant)
    threads, _ = common.set_threads(args.threads)
    args.threads_used = threads
    files = scene_files(args.scenes)
    res = _parse_res(args.res)
    bench_cache = os.path.abspath(os.path.join(args.out, "cache"))
    if not args.keep_vis_cache and os.path.isdir(bench_cache):
        shutil.rmtree(bench_cache, ignore_errors=True)
    ref_cache = args.ref_cache or os.path.join(cache_dir(None), "references")
    header = dict(cpu=common.cpu_model(), cores=os.cpu_count(), threads=threads, variant=variant,
                  drjit=dr.__version__, mitsuba=mi.__version__, load_start=common.loadavg(),
                  res=f"{res[0]}x{res[1]}", spp=args.spp, ref_spp=args.ref_spp, repeat=args.repeat,
                  fps_repeat=args.fps_repeat,
                  scene_list=[os.path.splitext(os.path.basename(f))[0] for f in files])
    header["scenes"] = ", ".join(header["scene_list"])
    rows, sources = [], set()
    if not args.no_sweep:
        for f in files:
            rr, rinfo = run_scene(f, args, res, bench_cache, ref_cache, common.progress)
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
