r"""tradeoff: the paper's Fig. 5 on this code -- error and runtime vs the grid parameter t.

``python -m mi_shprod.bench tradeoff [--sets N] [--out DIR]``

Part 1, t sweep (paper Fig. 5). Tasks:

* (a) generalized product, input orders (4, 6, 8) -> p = 4 (exact from t = 19);
* (b) generalized product, (3, 5, 9) -> p = 9 (exact from t = 23);
* (c) specialized truncated multiple product, k = 3 inputs of order 8, p = 8
  (exact from t = 29);
* (d) the same with k = 5 (exact from t = 43);

for every t from about a third of the exactness bound ``t* = n_G + p - 1`` to
``t* + 3``. For (c) and (d) the recursive approximation
(:func:`mi_shprod.baselines.recursive_product`, truncate to p after every
pairwise Gaunt product) is measured beside it, and ``t = 3n - 2`` (the paper's
approximate setting, Table 1 (i)) is marked.

Part 2, multiple products (the shadow-field case): lighting × (k - 1)
visibilities of order ``--multi-n`` (8) for k = 2..``--multi-k`` (8), p = 1
(the integral, returned as g_0) and p = n, by the exact SphGrid product
(t = t*), the approximate one (t = 3n - 2) and the recursive approximation.

What is measured
----------------
* Error: relative L2 error of the order-p output coefficients,
  ``|g - g_ref| / |g_ref|`` per input set, mean and max over the sets.
  ``g_ref`` is the exact product in float64 (:func:`mi_shprod.product` at the
  exact grid, Dr.Jit LLVM Float64; cross-checked against the float64 numpy
  :class:`~mi_shprod.grid.SphGrid` on the first sets, printed in the header).
  ``err64`` is the error of the same computation in float64 at the given t
  (the approximation error alone); ``err32`` that of the Dr.Jit float32
  kernel (what a float32 renderer gets: approximation + round-off).
* Runtime: Dr.Jit LLVM float32, structure-of-arrays inputs (one lane = one
  product), steady state: min of ``--repeat`` calls after a warm-up call
  (compilation excluded), including ``dr.eval`` + ``dr.sync_thread``, divided
  by the lanes: microseconds per product with all threads (2 on the
  development machine, which other jobs share: expect noise, compare within a
  run).
* Inputs: ``uniform`` coefficients in [-1, 1] (the paper's, ``--sets`` sets;
  the paper uses 10^6), and rendering-like families from
  :mod:`mi_shprod.bench.inputs` (``--family-sets`` sets each): ``caps``,
  ``blockers`` (visibility), ``phong`` (Phong lobes, s = 1 is the clamped
  cosine), ``hdr_lighting`` (radiance from 1 to 10^4), ``scene`` (slot 0 HDR
  lighting, slot 1 a Phong lobe, the others visibilities). A family's functions
  are projected once per family at the highest order needed (the lower orders
  are their first n² coefficients) into a pool of ``--family-sets`` functions;
  input slot j of a product takes an independent random permutation of that
  pool.

Outputs: tables on stdout (also ``DIR/tradeoff.txt``), ``DIR/tradeoff.csv``,
``DIR/tradeoff_multi.csv``, ``DIR/tradeoff.png`` (log error vs t and runtime
vs t per task, the bound a dotted line) and ``DIR/tradeoff_multi.png``; the
final files are copied to ``docs/bench/`` unless ``--no-docs``.
"""
from __future__ import annotations

import argparse
import io
import math
import os
import sys
import time
import zlib

import numpy as np

from . import common

TASKS = {
    "a": dict(label="(a) orders (4,6,8) -> p=4", orders=(4, 6, 8), p=4, recursive=False),
    "b": dict(label="(b) orders (3,5,9) -> p=9", orders=(3, 5, 9), p=9, recursive=False),
    "c": dict(label="(c) k=3, n=8, p=8", orders=(8, 8, 8), p=8, recursive=True),
    "d": dict(label="(d) k=5, n=8, p=8", orders=(8,) * 5, p=8, recursive=True),
}
DEFAULT_FAMILIES = ("caps", "blockers", "phong", "hdr_lighting", "scene")

FIELDS = ["task", "label", "orders", "k", "p", "t", "n_theta", "n_phi", "t_exact", "exact", "method", "family",
          "sets", "err64_mean", "err64_max", "err64_agg", "err32_mean", "err32_max", "err32_agg", "lanes",
          "us_per_product", "note"]
MULTI_FIELDS = ["family", "k", "n", "p", "method", "t", "n_theta", "n_phi", "t_exact", "sets", "err64_mean",
                "err64_max", "err64_agg", "err32_mean", "err32_max", "err32_agg", "lanes", "us_per_product",
                "timed_with", "note"]


def build_parser(prog="python -m mi_shprod.bench tradeoff"):
    ap = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sets", type=int, default=100_000,
                    help="uniform random input sets per task (default 10^5; the paper uses 10^6)")
    ap.add_argument("--family-sets", type=int, default=10_000,
                    help="input sets per rendering-like family (default 10^4)")
    ap.add_argument("--families", default=",".join(DEFAULT_FAMILIES),
                    help="rendering-like families (from mi_shprod.bench.inputs.FAMILIES; '' for none)")
    ap.add_argument("--tasks", default="a,b,c,d", help="subset of a,b,c,d")
    ap.add_argument("--t-min", type=float, default=1 / 3,
                    help="smallest t as a fraction of the exactness bound (default 1/3)")
    ap.add_argument("--t-past", type=int, default=3, help="t runs to bound + this (default 3)")
    ap.add_argument("--multi-k", type=int, default=8, help="multiple products for k = 2..this (0: skip)")
    ap.add_argument("--multi-n", type=int, default=8, help="order of the multiple products' inputs")
    ap.add_argument("--multi-families", default="shadow_field,uniform",
                    help="families of part 2: 'shadow_field' (HDR lighting x k-1 blockers visibilities) and/or "
                         "any of mi_shprod.bench.inputs.FAMILIES")
    ap.add_argument("--time-lanes", type=int, default=1 << 16,
                    help="lanes per timed call where the set count is smaller (default 2^16)")
    ap.add_argument("--repeat", type=int, default=3, help="timed repeats after the warm-up (min is reported)")
    ap.add_argument("--threads", type=int, default=None, help="Dr.Jit/BLAS threads (default: all cores)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=os.path.join("out", "bench"), help="output folder (default out/bench)")
    ap.add_argument("--docs", default=os.path.join("docs", "bench"),
                    help="folder the final CSV/PNG/TXT are copied to (default docs/bench)")
    ap.add_argument("--no-docs", action="store_true", help="do not copy the results to --docs")
    ap.add_argument("--no-plot", action="store_true")
    return ap


# ----------------------------------------------------------------------------- Dr.Jit helpers

def _soa(X, Float, dtype):
    """numpy [N, m] -> m evaluated Dr.Jit Floats of width N, in Dr.Jit-owned memory.

    (``Float(numpy_array)`` maps the numpy memory; the kernel's IR then records
    each input's alignment (64 or 1 bytes), so inputs of varying alignment give
    different kernels and recompile on every call. One mapped buffer gathered
    into m aligned Floats avoids that.)
    """
    import drjit as dr
    X = np.asarray(X)
    N, m = X.shape
    flat = Float(np.ascontiguousarray(X.T, dtype=dtype).ravel())
    idx = dr.arange(dr.uint32_array_t(Float), N)
    cols = [dr.gather(Float, flat, idx + k * N) for k in range(m)]
    dr.eval(cols)
    return cols


def _to_np(outs):
    import drjit as dr
    dr.eval(outs)
    return np.stack([np.asarray(v, dtype=np.float64).reshape(-1) for v in outs], axis=1)


def _sync(outs):
    import drjit as dr
    dr.eval(outs)
    dr.sync_thread()
    return outs


def _sphgrid(ins, p, t):
    from .. import product
    out = product(*ins, p=p, t=t)
    return _sync(out)


def _recursive(ins, p):
    from ..baselines import recursive_product
    return _sync(recursive_product(*ins, p=p))


def _rel(g, ref):
    """Per-set relative L2 error (NaN where the reference is exactly zero)."""
    num = np.linalg.norm(g - ref, axis=1)
    den = np.linalg.norm(ref, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)


def _stats(e):
    e = e[np.isfinite(e)]
    if e.size == 0:
        return None, None
    return float(np.mean(e)), float(np.max(e))


def _errs(r, prefix, g, ref):
    """Fill r[prefix_mean/_max] (per-set relative L2 error) and r[prefix_agg] =
    sqrt(Σ|g - ref|² / Σ|ref|²) over all sets (an image-like relative RMS error that
    near-zero outputs -- e.g. a fully shadowed integral -- cannot blow up)."""
    r[prefix + "_mean"], r[prefix + "_max"] = _stats(_rel(g, ref))
    den = float(np.sum(ref * ref))
    r[prefix + "_agg"] = math.sqrt(float(np.sum((g - ref) ** 2)) / den) if den > 0 else None


def _timed(fn, repeat):
    """(min seconds of ``repeat`` calls, result of the first call); the first call is a warm-up."""
    first = fn()
    best = math.inf
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best, first


def _tile(X, lanes):
    reps = int(math.ceil(lanes / X.shape[0]))
    return np.tile(X, (reps, 1))[:lanes] if reps > 1 else X[:lanes]


# ----------------------------------------------------------------------------- inputs

class Pools:
    """Rendering-like input pools: family -> projected functions at the highest
    order needed; a slot takes an independent permutation of the pool."""

    def __init__(self, sets, seed, nmax):
        self.sets, self.seed, self.nmax = int(sets), int(seed), int(nmax)
        self._pool = {}
        self.seconds = {}

    def pool(self, kind):
        from . import inputs as I
        if kind not in self._pool:
            t0 = time.perf_counter()
            rng = np.random.default_rng([self.seed, 7919, _stable(kind)])
            fn = {"caps": I.caps, "half_spaces": I.half_spaces, "blockers": I.blockers,
                  "clamped_cosine": I.clamped_cosine, "phong": I.phong, "hdr_lighting": I.hdr_lighting}[kind]
            self._pool[kind] = fn(rng, self.sets, self.nmax)
            self.seconds[kind] = time.perf_counter() - t0
        return self._pool[kind]

    def draw(self, family, orders, rng):
        """Inputs [sets, n_i²] for a product of the given orders."""
        out = []
        for i, n in enumerate(orders):
            if family == "scene":
                kind = "hdr_lighting" if i == 0 else ("phong" if i == 1 and len(orders) >= 3 else "blockers")
            elif family == "shadow_field":
                kind = "hdr_lighting" if i == 0 else "blockers"
            else:
                kind = family
            P = self.pool(kind)
            if n > self.nmax:
                raise ValueError(f"order {n} > pool order {self.nmax}")
            out.append(np.ascontiguousarray(P[rng.permutation(self.sets), :n * n]))
        return out


def _stable(s):
    """A process-independent seed from a name (``hash`` of a str is salted per process)."""
    return zlib.crc32(s.encode())


def _t3n2(key):
    return 3 * max(TASKS[key]["orders"]) - 2


def _family_label(f):
    return {"scene": "scene (HDR light x Phong x visibility)",
            "shadow_field": "shadow field (HDR light x visibilities)"}.get(f, f)


# ----------------------------------------------------------------------------- part 1: t sweep

def t_values(t_exact, frac, past):
    lo = max(2, int(math.ceil(t_exact * frac)))
    return list(range(lo, t_exact + past + 1))


def run_sweep(args, pools, families, log):
    import drjit as dr
    from ..product import resolve_grid
    from ..resolution import exact_resolution
    F32, F64 = dr.llvm.Float, dr.llvm.Float64
    rows = []
    for key in [k.strip() for k in args.tasks.split(",") if k.strip()]:
        task = TASKS[key]
        orders, p = task["orders"], task["p"]
        t_ex = exact_resolution(orders, p)
        ts = t_values(t_ex, args.t_min, args.t_past)
        rng = np.random.default_rng([args.seed, ord(key)])
        sets = {"uniform": [rng.uniform(-1, 1, (args.sets, n * n)) for n in orders]}
        for f in families:
            sets[f] = pools.draw(f, orders, np.random.default_rng([args.seed, ord(key), _stable(f)]))
        jit64 = {f: [_soa(X, F64, np.float64) for X in xs] for f, xs in sets.items()}
        jit32 = {f: [_soa(X, F32, np.float32) for X in xs] for f, xs in sets.items()}
        refs = {f: _to_np(_sphgrid(jit64[f], p, None)) for f in sets}
        common.progress(f"tradeoff {task['label']}: t = {ts[0]}..{ts[-1]} (exact from {t_ex}), "
                        f"{args.sets} uniform sets, families {', '.join(families) or '-'}")
        base = dict(task=key, label=task["label"], orders="x".join(map(str, orders)), k=len(orders), p=p,
                    t_exact=t_ex)
        if task["recursive"]:
            for f in sets:
                r = dict(base, method="recursive", family=f, sets=len(sets[f][0]), t=None)
                _errs(r, "err64", _to_np(_recursive(jit64[f], p)), refs[f])
                if f == "uniform":
                    sec, g32 = _timed(lambda: _recursive(jit32[f], p), args.repeat)
                    r["lanes"], r["us_per_product"] = args.sets, sec / args.sets * 1e6
                else:
                    g32 = _recursive(jit32[f], p)
                _errs(r, "err32", _to_np(g32), refs[f])
                rows.append(r)
        for t in ts:
            nt, nph = resolve_grid(orders, p, t)
            for f in sets:
                r = dict(base, method="sphgrid", family=f, sets=len(sets[f][0]), t=t, n_theta=nt, n_phi=nph,
                         exact=int(t >= t_ex))
                _errs(r, "err64", _to_np(_sphgrid(jit64[f], p, t)), refs[f])
                if f == "uniform":
                    sec, g32 = _timed(lambda: _sphgrid(jit32[f], p, t), args.repeat)
                    r["lanes"], r["us_per_product"] = args.sets, sec / args.sets * 1e6
                else:
                    g32 = _sphgrid(jit32[f], p, t)
                _errs(r, "err32", _to_np(g32), refs[f])
                rows.append(r)
            u = rows[-len(sets)]
            log(f"  {key} t={t:3d}: err64 mean {u['err64_mean']:.3g} max {u['err64_max']:.3g}, "
                f"{u['us_per_product']:.3g} us/product")
        del jit32, jit64
    return rows


# ----------------------------------------------------------------------------- part 2: multiple products

def run_multi(args, pools, log):
    import drjit as dr
    from ..product import resolve_grid
    from ..resolution import exact_resolution
    F32, F64 = dr.llvm.Float, dr.llvm.Float64
    n = args.multi_n
    rows = []
    timings = {}
    fams = [f.strip() for f in args.multi_families.split(",") if f.strip()]
    for fam in fams:
        kind = "shadow_field" if fam in ("scene", "shadow_field") else fam
        label = _family_label(kind)
        for k in range(2, args.multi_k + 1):
            orders = (n,) * k
            rng = np.random.default_rng([args.seed, 101, k, _stable(fam)])
            if kind == "uniform":
                xs = [rng.uniform(-1, 1, (args.family_sets, n * n)) for _ in orders]
            else:
                xs = pools.draw(kind, orders, rng)
            N = xs[0].shape[0]
            j64 = [_soa(X, F64, np.float64) for X in xs]
            j32 = [_soa(X, F32, np.float32) for X in xs]
            lanes = max(N, args.time_lanes)
            need = any((k, p, m) not in timings for p in (1, n) for m in ("sphgrid exact", "sphgrid t=3n-2",
                                                                          "recursive"))
            jt = [_soa(_tile(X, lanes), F32, np.float32) for X in xs] if need else None
            for p in (1, n):
                t_ex = exact_resolution(orders, p)
                ref = _to_np(_sphgrid(j64, p, None))
                base = dict(family=label, k=k, n=n, p=p, t_exact=t_ex, sets=N, lanes=lanes)
                methods = [("sphgrid exact", t_ex), ("sphgrid t=3n-2", 3 * n - 2), ("recursive", None)]
                for name, t in methods:
                    r = dict(base, method=name, t=t)
                    tkey = (k, p, name)             # the kernels (and times) do not depend on the values
                    if t is not None:
                        r["n_theta"], r["n_phi"] = resolve_grid(orders, p, t)
                        g64 = _sphgrid(j64, p, t)
                        g32 = _sphgrid(j32, p, t)
                        if tkey not in timings:
                            timings[tkey] = (_timed(lambda: _sphgrid(jt, p, t), args.repeat)[0], label)
                        if name.endswith("3n-2") and t >= t_ex:
                            r["note"] = "3n-2 >= bound: exact"
                    else:
                        g64 = _recursive(j64, p)
                        g32 = _recursive(j32, p)
                        if tkey not in timings:
                            timings[tkey] = (_timed(lambda: _recursive(jt, p), args.repeat)[0], label)
                        if k == 2:
                            r["note"] = "k=2: recursive = Gaunt product (exact)"
                    sec, r["timed_with"] = timings[tkey]
                    _errs(r, "err64", _to_np(g64), ref)
                    _errs(r, "err32", _to_np(g32), ref)
                    r["us_per_product"] = sec / lanes * 1e6
                    rows.append(r)
                log(f"  multi {fam} k={k} p={p}: " + ", ".join(
                    f"{r['method']} {r['err64_mean']:.2g}/{r['us_per_product']:.3g}us" for r in rows[-3:]))
            del j64, j32, jt
    return rows


# ----------------------------------------------------------------------------- report

SWEEP_COLS = [("task", "task", None), ("family", "inputs", None), ("t", "t", None), ("grid", "grid", None),
              ("ex", "exact", None), ("err64_mean", "err64 mean", "{:.2e}"), ("err64_max", "err64 max", "{:.2e}"),
              ("err64_agg", "err64 agg", "{:.2e}"), ("err32_mean", "err32 mean", "{:.2e}"),
              ("err32_max", "err32 max", "{:.2e}"), ("us_per_product", "us/product", "{:.3g}")]
FAM_COLS = [("task", "task", None), ("t", "t", None), ("ex", "exact", None)]
MULTI_COLS = [("family", "inputs", None), ("k", "k", None), ("p", "p", None), ("method", "method", None),
              ("t", "t", None), ("err64_mean", "err64 mean", "{:.2e}"), ("err64_max", "err64 max", "{:.2e}"),
              ("err64_agg", "err64 agg", "{:.2e}"), ("err32_mean", "err32 mean", "{:.2e}"),
              ("err32_agg", "err32 agg", "{:.2e}"), ("us_per_product", "us/product", "{:.3g}"),
              ("note", "note", None)]


def _disp(r):
    d = dict(r)
    d["grid"] = f"{r['n_theta']}x{r['n_phi']}" if r.get("n_theta") else "-"
    d["ex"] = ("yes" if r.get("exact") else "no") if r.get("t") is not None else "-"
    if r.get("method") == "recursive":
        d["t"] = "recursive"
    return d


def report(header, rows, mrows, families, file):
    p = lambda *a: print(*a, file=file)  # noqa: E731
    for line in header:
        p(line)
    p("")
    p("# Part 1 (paper Fig. 5): uniform inputs in [-1,1]; err = relative L2 error of the output coefficients "
      "vs the exact float64 product (err64: float64 at this t = approximation error alone; err32: Dr.Jit "
      "float32 kernel); us/product: Dr.Jit LLVM float32, steady state, all threads")
    for key in dict.fromkeys(r["task"] for r in rows):
        rs = [r for r in rows if r["task"] == key and r["family"] == "uniform"]
        rs = sorted(rs, key=lambda r: (r["method"] != "recursive", r.get("t") or 0))
        t0 = rs[0]
        p(f"\n## {t0['label']}: exact from t = {t0['t_exact']}"
          + (f"; t = 3n-2 = {_t3n2(key)}" if TASKS[key]["recursive"] else "")
          + f"; {t0['sets']} sets")
        common.print_table([_disp(r) for r in rs], SWEEP_COLS[1:], file=file)
    if families:
        p("\n# Part 1, rendering-like inputs: float64 error at t (the approximation error) as mean / max / agg, "
          "agg = sqrt(sum|g-ref|^2 / sum|ref|^2) over the sets; timings as above")
        for key in dict.fromkeys(r["task"] for r in rows):
            rs = [r for r in rows if r["task"] == key]
            t_ex = rs[0]["t_exact"]
            cols = list(FAM_COLS)
            table = {}
            for r in rs:
                tk = "recursive" if r["method"] == "recursive" else r["t"]
                d = table.setdefault(tk, dict(task=key, t=tk, ex=_disp(r)["ex"]))
                d[r["family"]] = "/".join(common.fmt(r[f"err64_{s}"], "{:.1e}") for s in ("mean", "max", "agg"))
            for f in ["uniform"] + list(families):
                cols.append((f, f, None))
            p(f"\n## {rs[0]['label']} (exact from t = {t_ex}; {rs[-1]['sets']} sets per family)")
            order = sorted(table, key=lambda t: -1 if t == "recursive" else t)
            common.print_table([table[t] for t in order], cols, file=file)
        p("\n# float32 kernel error at the exact t* (round-off only), per family: mean / max / agg")
        trs = []
        for key in dict.fromkeys(r["task"] for r in rows):
            rs = [r for r in rows if r["task"] == key and r["method"] == "sphgrid" and r["t"] == r["t_exact"]]
            d = dict(task=key, t=rs[0]["t"] if rs else None)
            for r in rs:
                d[r["family"]] = "/".join(common.fmt(r[f"err32_{s}"], "{:.1e}") for s in ("mean", "max", "agg"))
            trs.append(d)
        common.print_table(trs, [("task", "task", None), ("t", "t*", None)]
                           + [(f, f, None) for f in ["uniform"] + list(families)], file=file)
    if mrows:
        p("\n# Part 2: multiple products, n = %d, k inputs (lighting x (k-1) visibilities / uniform), p = 1 "
          "(the integral, compared as g_0) and p = n; exact SphGrid (t = bound), approximate (t = 3n-2), "
          "recursive (truncate to n after every Gaunt product)" % mrows[0]["n"])
        for fam in dict.fromkeys(r["family"] for r in mrows):
            rs = [r for r in mrows if r["family"] == fam]
            p(f"\n## {fam}: {rs[0]['sets']} sets, timings at {rs[0]['lanes']} lanes"
              + (f" (the kernels of '{rs[0]['timed_with']}', timed once: the values do not change them)"
                 if rs[0].get("timed_with") and rs[0]["timed_with"] != fam else ""))
            common.print_table(rs, MULTI_COLS[1:], file=file)


ERR_FLOOR = 1e-16


def _floor(e):
    """Errors for a log axis: exact zeros (and None) drawn at ERR_FLOOR."""
    return max(e or 0.0, ERR_FLOOR)


def plot(rows, mrows, families, header_line, png, png_multi):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    keys = list(dict.fromkeys(r["task"] for r in rows))
    if keys:
        fig, axes = plt.subplots(2, len(keys), figsize=(4.2 * len(keys), 7.0), squeeze=False)
        colors = dict(zip(["uniform"] + list(families), plt.rcParams["axes.prop_cycle"].by_key()["color"]))
        for j, key in enumerate(keys):
            ax, axt = axes[0, j], axes[1, j]
            rs = [r for r in rows if r["task"] == key]
            t_ex = rs[0]["t_exact"]
            for f in ["uniform"] + list(families):
                fr = sorted([r for r in rs if r["family"] == f and r["method"] == "sphgrid"], key=lambda r: r["t"])
                if not fr:
                    continue
                t = [r["t"] for r in fr]
                lw = 2.0 if f == "uniform" else 1.2
                ax.semilogy(t, [_floor(r["err64_mean"]) for r in fr], "-o", ms=2.5, lw=lw,
                            color=colors[f], label=f"{f} mean")
                if f == "uniform":
                    ax.semilogy(t, [_floor(r["err64_max"]) for r in fr], "--", lw=1.0,
                                color=colors[f], label="uniform max")
                    ax.semilogy(t, [_floor(r["err32_mean"]) for r in fr], ":", lw=1.2,
                                color="gray", label="uniform mean, float32")
                    axt.plot(t, [r["us_per_product"] for r in fr], "-o", ms=2.5, color="C3", label="SphGrid (float32)")
                rec = [r for r in rs if r["family"] == f and r["method"] == "recursive"]
                if rec and f == "uniform":
                    ax.axhline(rec[0]["err64_mean"], color="C0", ls=":", lw=1.5, label="recursive (uniform mean)")
                    axt.axhline(rec[0]["us_per_product"], color="C0", ls=":", lw=1.5, label="recursive")
            for a in (ax, axt):
                a.axvline(t_ex, color="k", ls=":", lw=1.2, label=f"exact bound t={t_ex}")
                if TASKS[key]["recursive"]:
                    a.axvline(_t3n2(key), color="C2", ls="-.", lw=1.0, label="t = 3n-2")
                a.grid(alpha=0.3)
                a.set_xlabel("t")
            ax.set_title(rs[0]["label"], fontsize=10)
            ax.set_ylabel(f"relative L2 error (float64; 0 drawn at {ERR_FLOOR:g})")
            axt.set_ylabel("µs / product (LLVM float32)")
            axt.set_ylim(bottom=0)
            ax.legend(fontsize=6, loc="lower left")
            axt.legend(fontsize=6, loc="upper left")
        fig.suptitle(header_line, fontsize=8)
        fig.tight_layout()
        fig.savefig(png, dpi=130)
        plt.close(fig)
    if mrows:
        fams = list(dict.fromkeys(r["family"] for r in mrows))
        fig, axes = plt.subplots(len(fams), 4, figsize=(16, 3.6 * len(fams)), squeeze=False)
        for i, fam in enumerate(fams):
            for j, (pp, what) in enumerate([(1, "err"), (1, "time"), ("n", "err"), ("n", "time")]):
                ax = axes[i, j]
                for m, c, ls in (("sphgrid exact", "C3", "-"), ("sphgrid t=3n-2", "C3", "--"), ("recursive", "C0", ":")):
                    rs = sorted([r for r in mrows if r["family"] == fam and r["method"] == m and
                                 (r["p"] == 1) == (pp == 1)], key=lambda r: r["k"])
                    if not rs:
                        continue
                    ks = [r["k"] for r in rs]
                    if what == "err":
                        ax.semilogy(ks, [_floor(r["err64_agg"]) for r in rs], ls, marker="o", ms=3,
                                    color=c, label=f"{m} agg")
                        ax.semilogy(ks, [_floor(r["err64_mean"]) for r in rs], ls, lw=0.7, alpha=0.5,
                                    color=c, label=f"{m} mean of per-set")
                        ax.semilogy(ks, [_floor(r["err32_agg"]) for r in rs], ls, lw=0.8,
                                    color="gray" if c == "C3" else "C9", label=f"{m} float32 agg")
                        ax.set_ylabel("rel. error (agg = sqrt(Σ|Δg|²/Σ|g|²))")
                    else:
                        ax.semilogy(ks, [r["us_per_product"] for r in rs], ls, marker="o", ms=3, color=c, label=m)
                        ax.set_ylabel("µs / product (LLVM float32)")
                ax.set_xlabel("k (inputs)")
                ax.set_title(f"{fam}: p = {'1' if pp == 1 else 'n'}", fontsize=9)
                ax.grid(alpha=0.3)
                ax.legend(fontsize=6)
        fig.suptitle(header_line, fontsize=8)
        fig.tight_layout()
        fig.savefig(png_multi, dpi=120)
        plt.close(fig)


def _header(args, families, threads, note, t_elapsed=None, load0=None, pools=None, refcheck=None):
    import drjit as dr
    h = [f"# mi_shprod tradeoff benchmark (paper Fig. 5): CPU {common.cpu_model()}, {os.cpu_count()} cores "
         f"SHARED with other jobs (load average {load0} at start, {common.loadavg()} at end); Dr.Jit "
         f"{dr.__version__} LLVM, {threads} threads; {note}",
         f"# sets: {args.sets} uniform input sets per task (the paper uses 10^6), {args.family_sets} per "
         f"rendering-like family ({', '.join(families) or 'none'}); part 2: {args.family_sets} sets, timings at "
         f"max(sets, {args.time_lanes}) lanes (one timing per kernel, shared by the families); steady state = min "
         f"of {args.repeat} calls after a warm-up"]
    if pools is not None and pools.seconds:
        h.append("# family pools (projected once at order %d, %d functions): " % (pools.nmax, pools.sets)
                 + ", ".join(f"{k} {v:.1f}s" for k, v in pools.seconds.items()))
    if refcheck is not None:
        h.append(f"# reference check: Dr.Jit float64 exact product vs numpy float64 SphGrid, first sets of "
                 f"every task: max rel. difference {refcheck:.2e}")
    if t_elapsed is not None:
        h.append(f"# elapsed {t_elapsed:.0f} s")
    return h


def _refcheck(tasks):
    """max relative difference of the Dr.Jit float64 exact product vs the numpy SphGrid reference."""
    from .. import product
    from ..grid import SphGrid
    from ..resolution import exact_resolution, grid_shape
    rng = np.random.default_rng(12345)
    worst = 0.0
    for key in tasks:
        orders, p = TASKS[key]["orders"], TASKS[key]["p"]
        xs = [rng.uniform(-1, 1, (16, n * n)) for n in orders]
        g = SphGrid(*grid_shape(exact_resolution(orders, p)))
        G = np.ones((16,) + g.shape)
        for x in xs:
            G = G * g.forward(x)
        ref = g.inverse(G, p)
        got = product(*xs, p=p)
        worst = max(worst, float(np.max(_rel(got, ref))))
    return worst


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    threads, note = common.set_threads(args.threads)
    from . import inputs as I
    families = [f.strip() for f in args.families.split(",") if f.strip()]
    for f in families + [f.strip() for f in args.multi_families.split(",") if f.strip()]:
        if f not in I.FAMILIES + ("shadow_field",):
            raise SystemExit(f"unknown family {f!r}; choose from {I.FAMILIES}")
    tasks = [k.strip() for k in args.tasks.split(",") if k.strip()]
    for k in tasks:
        if k not in TASKS:
            raise SystemExit(f"unknown task {k!r}; choose from {','.join(TASKS)}")
    t_start = time.perf_counter()
    load0 = common.loadavg()
    nmax = max([max(TASKS[k]["orders"]) for k in tasks] + ([args.multi_n] if args.multi_k >= 2 else []))
    pools = Pools(args.family_sets, args.seed, nmax)
    refcheck = _refcheck(tasks)
    log = common.progress
    rows = run_sweep(args, pools, families, log)
    mrows = run_multi(args, pools, log) if args.multi_k >= 2 else []
    header = _header(args, families, threads, note, time.perf_counter() - t_start, load0, pools, refcheck)
    buf = io.StringIO()
    report(header, rows, mrows, families, buf)
    text = buf.getvalue()
    sys.stdout.write(text)
    os.makedirs(args.out, exist_ok=True)
    written = []
    paths = dict(txt=os.path.join(args.out, "tradeoff.txt"), csv=os.path.join(args.out, "tradeoff.csv"),
                 mcsv=os.path.join(args.out, "tradeoff_multi.csv"), png=os.path.join(args.out, "tradeoff.png"),
                 mpng=os.path.join(args.out, "tradeoff_multi.png"))
    with open(paths["txt"], "w") as f:
        f.write(text)
    written.append(paths["txt"])
    common.write_csv(paths["csv"], rows, FIELDS)
    written.append(paths["csv"])
    if mrows:
        common.write_csv(paths["mcsv"], mrows, MULTI_FIELDS)
        written.append(paths["mcsv"])
    if not args.no_plot:
        import drjit as dr
        title = (f"mi_shprod tradeoff: {common.cpu_model()}, {os.cpu_count()} cores shared with other "
                 f"jobs, Dr.Jit {dr.__version__} LLVM ({threads} threads); {args.sets} uniform sets/task, "
                 f"{args.family_sets} per family")
        plot(rows, mrows, families, title, paths["png"], paths["mpng"])
        written += [paths["png"]] if rows else []
        written += [paths["mpng"]] if mrows else []
    from .common import publish
    publish(written, None if args.no_docs else args.docs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
