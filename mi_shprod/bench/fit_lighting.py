r"""fit-lighting: time to a given lighting error, ``shprt`` + ``fit_lighting`` (SH
coefficients) against Mitsuba's ``prb`` optimising an envmap bitmap.

The problem: a scanned-like mesh (:func:`mi_shprod.scenegen.meshes.scanned_like`,
diffuse, no floor) under ``scenes/assets/env_sky.exr`` (an HDR sky with a 2° sun),
seen by ``--views`` cameras around it; the target images are rendered by Mitsuba's
``path`` (``max_depth = 2``, ``--target-spp``). Both methods start from the same
grey constant environment (:func:`mi_shprod.prt.fit.grey_init`'s brightness) and
use ``mi.ad.Adam`` on the L2 loss over all views:

* ``shprt``: :func:`mi_shprod.prt.fit.fit_lighting` at order ``--order``
  (``--shprt-iterations``, 2 spp; per-vertex visibility, ``coarse_check = False``:
  :data:`SHPRT_PROPS`);
* ``shprt-lstsq``: ``fit_lighting(solve='lstsq', iterations=0)``, the closed-form
  least-squares lighting (``n²`` renders per view and a linear solve);
* ``prb``: an ``envmap`` of ``--prb-res`` (H×W) pixels, ``prb`` with ``max_depth =
  2``, ``--prb-spp`` per view and iteration, ``--prb-iterations``, the bitmap
  clamped at 0 after each step.

Errors, measured at checkpoints (their cost is not counted in the time):
``light_err`` = relative L2 error of the recovered lighting's order-n SH projection
against the reference's (``project_envmap`` of the sky at order n; for ``prb``,
``project_envmap`` of an envmap of its bitmap) -- the part of the lighting both
methods can be compared on; ``light_err_low``: the same over bands 0..2, the part
a diffuse surface's shading determines (its cosine lobe passes little above band 2;
the higher bands of a sky with a sun are seen only in the background pixels, over
the part of the sphere the cameras see); ``view_err`` = relative L2 error over the object's
pixels of a novel view (a camera not used in the fit) rendered by ``path`` with the
recovered lighting (``shenv`` / the bitmap) against ``path`` under the true sky,
both at ``--view-spp`` (their own noise is part of it: ``view_noise``, the error
of a second reference render with another seed, is the floor).

Time to error: the first time (wall clock, seconds since the start of the fit,
initialisation included) each method's ``light_err`` is at or below a level; the
levels are fractions of the range between the start and the best error both
reach. Outputs: the table on stdout (also ``DIR/fit_lighting.txt``),
``DIR/fit_lighting.csv`` (one row per checkpoint), ``DIR/fit_lighting.png``
(error vs seconds); copied to ``docs/bench/`` unless ``--docs ''``.
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SKY = os.path.join(ROOT, "scenes", "assets", "env_sky.exr")


# per-vertex visibility on the noisy mesh (shprt would otherwise cast it per shading point at
# render time: its coarse-mesh check sees the vertex-scale noise), interpolated between vertices
SHPRT_PROPS = {"coarse_check": False}


def config(fast: bool = False, **kw) -> dict:
    c = dict(order=6, views=6, res=(96, 72), target_spp=256, view_spp=128, shprt_iterations=40,
             prb_iterations=150, prb_spp=4, prb_res=(32, 64), prb_lr=None, checkpoints=12, level=4, seed=0)
    if fast:
        c.update(order=4, views=4, res=(32, 24), target_spp=16, view_spp=16, shprt_iterations=10,
                 prb_iterations=12, prb_spp=2, checkpoints=3, level=3)
    c.update({k: v for k, v in kw.items() if v is not None})
    return c


def _camera(o, w, h):
    import mitsuba as mi
    T = mi.ScalarTransform4f
    return {"type": "perspective", "fov": 35,
            "to_world": T().look_at(origin=list(o), target=[0, 0, 0], up=[0, 0, 1]),
            "film": {"type": "hdrfilm", "width": w, "height": h, "rfilter": {"type": "box"}}}


def view_origins(k: int, radius: float = 4.0):
    """``k`` cameras around the object at alternating elevations, and a novel one
    between them (azimuth offset, another elevation)."""
    out = []
    for i in range(k):
        a = 2 * np.pi * i / k
        z = (2.5 if i % 2 == 0 else -1.2)
        out.append((radius * np.cos(a), radius * np.sin(a), z))
    a = np.pi / k + 0.3
    return out, (radius * np.cos(a), radius * np.sin(a), 2.2)


def setup(cfg: dict, tmp: str) -> dict:
    """The scenes, target images, reference coefficients and the novel view."""
    import mitsuba as mi
    from ..prt.lighting.projection import project_envmap
    from ..scenegen.meshes import scanned_like, write_ply
    v, f, n = scanned_like(cfg["level"], cfg["seed"])
    ply = os.path.join(tmp, "scanned.ply")
    write_ply(ply, v, f, n)
    w, h = cfg["res"]
    origins, novel = view_origins(cfg["views"])
    obj = {"type": "ply", "filename": ply,
           "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.55, 0.5]}}}
    base = {"type": "scene", "object": obj}
    for i, o in enumerate(origins):
        base[f"view{i}"] = _camera(o, w, h)
    sky = {"type": "envmap", "filename": SKY}
    truth = mi.load_dict({**base, "env": sky})
    path = mi.load_dict({"type": "path", "max_depth": 2})
    images = [np.array(mi.render(truth, sensor=s, integrator=path, spp=cfg["target_spp"], seed=i))
              for i, s in enumerate(truth.sensors())]
    ref, _, _ = project_envmap(truth.emitters()[0], cfg["order"])
    novel_s = mi.load_dict(_camera(novel, w, h))
    ref_novel = np.array(mi.render(truth, sensor=novel_s, integrator=path, spp=cfg["view_spp"], seed=101))
    ref_novel2 = np.array(mi.render(truth, sensor=novel_s, integrator=path, spp=cfg["view_spp"], seed=202))
    depth = mi.load_dict({"type": "aov", "aovs": "dd:depth"})
    mask = np.array(mi.render(truth, sensor=novel_s, integrator=depth, spp=1))[..., 0] > 0
    return dict(cfg=cfg, base=base, obj=obj, images=images, ref=ref, novel=novel_s, ref_novel=ref_novel,
                mask=mask, view_noise=_view_err(ref_novel2, ref_novel, mask), truth=truth)


def _rel(a, b):
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(b))


LOW = 3      # bands 0 .. LOW-1: what a diffuse surface's shading determines (the cosine lobe's bands)


def _errs(c, ref) -> dict:
    """``light_err`` (all n² coefficients) and ``light_err_low`` (bands < LOW)."""
    c = np.asarray(c)
    return dict(light_err=_rel(c, ref), light_err_low=_rel(c[:, :LOW * LOW], ref[:, :LOW * LOW]))


def _view_err(img, ref, mask):
    return _rel(img[mask], ref[mask])


def novel_view(ctx, env) -> np.ndarray:
    """``path`` (max_depth 2) of the novel view under the emitter dict ``env``."""
    import mitsuba as mi
    scene = mi.load_dict({"type": "scene", "object": ctx["obj"], "env": env})
    return np.array(mi.render(scene, sensor=ctx["novel"], integrator=mi.load_dict({"type": "path", "max_depth": 2}),
                              spp=ctx["cfg"]["view_spp"], seed=7))


def checkpoints(iterations: int, k: int) -> set:
    return set(np.unique(np.round(np.geomspace(1, iterations, k)).astype(int) - 1).tolist())


def run_shprt(ctx) -> list:
    """Rows (method, iteration, seconds, light_err, view_err) of the shprt fit."""
    import mitsuba as mi
    from ..prt.fit import fit_lighting
    from ..prt.lighting.shenv import shenv_dict
    cfg = ctx["cfg"]
    scene = mi.load_dict({**ctx["base"], "env": {"type": "constant"}})
    r = fit_lighting(scene, ctx["images"], cfg["order"], iterations=cfg["shprt_iterations"], progress=False,
                     seed=cfg["seed"], **SHPRT_PROPS)
    rows = [dict(method="shprt", iteration=0, seconds=r.init_seconds, **_errs(r.init, ctx["ref"]),
                 view_err=float("nan"))]
    keep = checkpoints(len(r.history), cfg["checkpoints"])
    for i, (c, t) in enumerate(zip(r.history, r.times)):
        row = dict(method="shprt", iteration=i + 1, seconds=t, **_errs(c, ctx["ref"]), view_err=float("nan"))
        if i in keep:
            row["view_err"] = _view_err(novel_view(ctx, shenv_dict(c)), ctx["ref_novel"], ctx["mask"])
        rows.append(row)
    ctx["shprt_result"] = r
    return rows


def run_shprt_lstsq(ctx) -> list:
    """Rows of ``fit_lighting(solve='lstsq', iterations=0)``: the closed-form
    least-squares lighting (one row: its time and errors)."""
    import mitsuba as mi
    from ..prt.fit import fit_lighting
    from ..prt.lighting.shenv import shenv_dict
    cfg = ctx["cfg"]
    scene = mi.load_dict({**ctx["base"], "env": {"type": "constant"}})
    r = fit_lighting(scene, ctx["images"], cfg["order"], iterations=0, solve="lstsq", progress=False,
                     seed=cfg["seed"], **SHPRT_PROPS)
    ctx["lstsq_result"] = r
    return [dict(method="shprt-lstsq", iteration=1, seconds=r.seconds, **_errs(r.coeffs, ctx["ref"]),
                        view_err=_view_err(novel_view(ctx, shenv_dict(r.coeffs)), ctx["ref_novel"], ctx["mask"]))]





def run_prb(ctx) -> list:
    """Rows of ``prb`` optimising an envmap bitmap (module docstring)."""
    import mitsuba as mi
    import drjit as dr
    from ..prt.fit import grey_init, make_integrator
    from ..prt.lighting.projection import project_envmap
    cfg = ctx["cfg"]
    H, W = cfg["prb_res"]
    t0 = time.perf_counter()
    # the same start as shprt's: its grey brightness (band 0 -> radiance c00 / (2 sqrt(pi)))
    from ..prt.fit import fit_scene
    s_grey, env_id = fit_scene(mi.load_dict({**ctx["base"], "env": {"type": "constant"}}), 1)
    pg = mi.traverse(s_grey)
    pg.keep([f"{env_id}.coeffs"])
    c0 = grey_init(s_grey, pg, f"{env_id}.coeffs", list(s_grey.sensors()), ctx["images"], make_integrator(), 2, 1)
    grey = (c0[:, 0] / (2 * np.sqrt(np.pi))).astype(np.float32)
    bmp = np.ones((H, W, 3), np.float32) * grey[None, None, :]
    scene = mi.load_dict({**ctx["base"], "env": {"type": "envmap", "bitmap": mi.Bitmap(bmp)}})
    params = mi.traverse(scene)
    key = "env.data"
    params.keep([key])
    integ = mi.load_dict({"type": "prb", "max_depth": 2})
    lr = cfg["prb_lr"] or 0.1 * float(grey.mean())
    opt = mi.ad.Adam(lr=lr)
    opt[key] = params[key]
    params.update(opt)
    targets = [mi.TensorXf(y) for y in ctx["images"]]
    sensors = list(scene.sensors())
    keep = checkpoints(cfg["prb_iterations"], cfg["checkpoints"])
    paused = 0.0

    def errors(data, with_view):
        env = {"type": "envmap", "bitmap": mi.Bitmap(np.ascontiguousarray(data[:, 1:-1] if data.shape[1] == W + 2
                                                                           else data))}
        c, _, _ = project_envmap(mi.load_dict(env), cfg["order"])
        ve = _view_err(novel_view(ctx, env), ctx["ref_novel"], ctx["mask"]) if with_view else float("nan")
        return _errs(c, ctx["ref"]), ve
    t_a = time.perf_counter()
    le, _ = errors(np.array(params[key]), False)
    paused += time.perf_counter() - t_a
    rows = [dict(method="prb", iteration=0, seconds=time.perf_counter() - t0 - paused, **le,
                 view_err=float("nan"))]
    for it in range(cfg["prb_iterations"]):
        for v, (s, y) in enumerate(zip(sensors, targets)):
            seed = cfg["seed"] + 2 * (it * len(sensors) + v)
            img = mi.render(scene, params, sensor=s, integrator=integ, spp=cfg["prb_spp"], seed=seed,
                            seed_grad=seed + 1)
            dr.backward(dr.mean(dr.square(img - y), axis=None) / len(sensors))
        opt.step()
        opt[key] = dr.maximum(opt[key], 0.0)
        params.update(opt)
        dr.eval(opt[key])
        t = time.perf_counter() - t0 - paused
        if it in keep:
            t_a = time.perf_counter()
            le, ve = errors(np.array(params[key]), True)
            paused += time.perf_counter() - t_a
            rows.append(dict(method="prb", iteration=it + 1, seconds=t, **le, view_err=ve))
    ctx["prb_data"] = np.array(params[key])
    return rows


def time_to(rows, method, level, key="light_err"):
    for r in rows:
        if r["method"] == method and r[key] <= level:
            return r["seconds"]
    return float("nan")


def summary(rows, key="light_err") -> list:
    """Time-to-error rows (``key``: ``light_err`` or ``light_err_low``) at levels
    between the common start and the worse of the two best errors of shprt (Adam)
    and prb (and the same for the least-squares fit)."""
    best = {m: min(r[key] for r in rows if r["method"] == m) for m in ("shprt", "prb")}
    start = max(r[key] for r in rows if r["iteration"] == 0)
    floor = max(best.values())
    out = []
    for frac in (0.5, 0.25, 0.1, 0.0):
        level = floor + frac * (start - floor) if frac else floor * 1.0001
        a, b = time_to(rows, "shprt", level, key), time_to(rows, "prb", level, key)
        q = time_to(rows, "shprt-lstsq", level, key)
        out.append(dict(metric=key, light_err=level, shprt_s=a, prb_s=b, ratio=b / a if a and a > 0 else float("nan"),
                        lstsq_s=q, ratio_lstsq=b / q if q and q > 0 else float("nan")))
    return out


def plot(rows, path, title=""):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axs = plt.subplots(1, 3, figsize=(14, 3.8), dpi=100)
    for m, col in (("shprt", "tab:blue"), ("prb", "tab:red"), ("shprt-lstsq", "tab:green")):
        rs = [r for r in rows if r["method"] == m and r["seconds"] > 0]
        axs[0].loglog([r["seconds"] for r in rs], [r["light_err"] for r in rs], "o-" if len(rs) < 3 else "-",
                      color=col, label=f"{m}")
        axs[1].loglog([r["seconds"] for r in rs], [r["light_err_low"] for r in rs], "o-" if len(rs) < 3 else "-",
                      color=col, label=f"{m}")
        vs = [r for r in rs if np.isfinite(r["view_err"])]
        axs[2].loglog([max(r["seconds"], 1e-3) for r in vs], [r["view_err"] for r in vs], "o-", color=col, label=m)
    axs[0].set_ylabel("lighting error, all n² (rel. L2)")
    axs[1].set_ylabel(f"lighting error, bands < {LOW} (rel. L2)")
    axs[2].set_ylabel("novel-view error (rel. L2, object pixels)")
    for ax in axs:
        ax.set_xlabel("seconds (wall clock)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def run(cfg) -> dict:
    """The whole benchmark: ``{'rows', 'summary', 'ctx'}``."""
    import mitsuba as mi
    if mi.variant() is None:
        mi.set_variant("llvm_ad_rgb")
    with tempfile.TemporaryDirectory() as tmp:
        ctx = setup(cfg, tmp)
        rows = run_shprt(ctx)
        rows += run_shprt_lstsq(ctx) + run_prb(ctx)
    return dict(rows=rows, summary=summary(rows) + summary(rows, "light_err_low"), ctx=ctx)


def main(argv=None) -> int:
    from .common import cpu_model, loadavg, print_table, publish, write_csv
    ap = argparse.ArgumentParser(prog="python -m mi_shprod.bench fit-lighting", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (seconds)")
    ap.add_argument("--order", type=int)
    ap.add_argument("--views", type=int)
    ap.add_argument("--shprt-iterations", type=int)
    ap.add_argument("--prb-iterations", type=int)
    ap.add_argument("--prb-spp", type=int)
    ap.add_argument("--prb-lr", type=float)
    ap.add_argument("--out", default=os.path.join("out", "bench"))
    ap.add_argument("--docs", default=None, help="copy the outputs here (default docs/bench; '' for none)")
    a = ap.parse_args(argv)
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    cfg = config(a.quick, order=a.order, views=a.views, shprt_iterations=a.shprt_iterations,
                 prb_iterations=a.prb_iterations, prb_spp=a.prb_spp, prb_lr=a.prb_lr)
    res = run(cfg)
    os.makedirs(a.out, exist_ok=True)
    base = os.path.join(a.out, "fit_lighting")
    machine = f"{cpu_model()}, {os.cpu_count()} cores, load {loadavg()}"
    head = (f"fit-lighting: order {cfg['order']}, {cfg['views']} views of {cfg['res'][0]}x{cfg['res'][1]} px "
            f"(path max_depth 2, {cfg['target_spp']} spp); shprt {cfg['shprt_iterations']} its x 2 spp; prb "
            f"{cfg['prb_iterations']} its x {cfg['prb_spp']} spp on a {cfg['prb_res'][0]}x{cfg['prb_res'][1]} "
            f"bitmap | {machine}")
    with open(base + ".txt", "w") as f:
        for out in (None, f):
            print(head, file=out)
            print_table(res["summary"], [("metric", "metric", None), ("light_err", "error", "{:.4f}"), ("shprt_s", "shprt s", "{:.2f}"),
                                         ("prb_s", "prb s", "{:.2f}"), ("ratio", "prb/shprt", "{:.1f}"),
                                         ("lstsq_s", "shprt-lstsq s", "{:.2f}"),
                                         ("ratio_lstsq", "prb/lstsq", "{:.1f}")], file=out)
            fin = {m: [r for r in res["rows"] if r["method"] == m][-1] for m in ("shprt", "shprt-lstsq", "prb")}
            for m, r in fin.items():
                print(f"{m}: final light_err {r['light_err']:.4f} (bands < {LOW}: {r['light_err_low']:.4f}), "
                      f"novel-view err {r['view_err']:.4f} at {r['seconds']:.2f} s", file=out)
            print(f"novel-view noise floor (reference vs reference): {res['ctx']['view_noise']:.4f}", file=out)
            q = fin["shprt-lstsq"]
            t_prb = time_to(res["rows"], "prb", q["light_err_low"], "light_err_low")
            print(f"prb to the least-squares fit's bands < {LOW} error ({q['light_err_low']:.4f}): {t_prb:.2f} s vs "
                  f"{q['seconds']:.2f} s ({t_prb / q['seconds']:.1f}x; nan: prb did not reach it)", file=out)
    write_csv(base + ".csv", res["rows"], ["method", "iteration", "seconds", "light_err", "light_err_low", "view_err"])
    plot(res["rows"], base + ".png", head[:160])
    docs = os.path.join(ROOT, "docs", "bench") if a.docs is None and not a.quick else a.docs
    if docs:
        publish([base + ".txt", base + ".csv", base + ".png"], docs)
    return 0
