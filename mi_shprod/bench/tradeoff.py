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
  :class:`mi_shprod.SphGrid` on the first sets, printed in the header).
  ``err64`` is the error of the same computation in float64 at the given t
  (the approximation error alone); ``err32`` that of the Dr.Jit float32
  kernel (what a float32 renderer gets: approximation + round-off).
* Runtime: Dr.Jit LLVM float32, structure-of-arrays inputs (one lane = one
  product), steady state: min of ``--repeat`` calls after a warm-up call
  (compilation excluded), including ``dr.eval`` + ``dr.sync_thread``, divided
  by the lanes: microseconds per product with all threads (``--threads``;
  on a shared machine expect noise: compare within a run).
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

Outputs (:mod:`mi_shprod.bench.tradeoff_report`): tables on stdout (also
``DIR/tradeoff.txt``), ``DIR/tradeoff.csv``,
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

from . import api, common
from .tradeoff_report import plot, report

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

def _sphgrid(ins, p, t):
    return common.jit_sync(api.product(*ins, p=p, t=t))


def _recursive(ins, p):
    return common.jit_sync(api.baselines.recursive_product(*ins, p=p))


def _rel(g, ref):
    """Per-set relative L2 error (:func:`mi_shprod.sh.relative_error`; NaN where the
    reference is exactly zero)."""
    return api.relative_error(g, ref, axis=1)


def _errs(r, prefix, g, ref):
    """Fill r[prefix_mean/_max] (per-set relative L2 error) and r[prefix_agg] =
    sqrt(Σ|g - ref|² / Σ|ref|²) over all sets (an image-like relative RMS error that
    near-zero outputs -- e.g. a fully shadowed integral -- cannot blow up)."""
    r[prefix + "_mean"], r[prefix + "_max"] = common.error_stats(_rel(g, ref))
    agg = api.relative_error(g, ref)
    r[prefix + "_agg"] = agg if np.isfinite(agg) else None


def _timed(fn, repeat, *fargs):
    """(min seconds of ``repeat`` calls ``fn(*fargs)``, result of the first call); the
    first call is a warm-up."""
    first = fn(*fargs)
    return common.best_time(lambda: fn(*fargs), repeat), first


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


def _family_label(f):
    return {"scene": "scene (HDR light x Phong x visibility)",
            "shadow_field": "shadow field (HDR light x visibilities)"}.get(f, f)


# ----------------------------------------------------------------------------- part 1: t sweep

def t_values(t_exact, frac, past):
    lo = max(2, int(math.ceil(t_exact * frac)))
    return list(range(lo, t_exact + past + 1))


def run_sweep(args, pools, families, log):
    import drjit as dr
    F32, F64 = dr.llvm.Float, dr.llvm.Float64
    rows = []
    for key in [k.strip() for k in args.tasks.split(",") if k.strip()]:
        task = TASKS[key]
        orders, p = task["orders"], task["p"]
        t_ex = api.exact_resolution(orders, p)
        ts = t_values(t_ex, args.t_min, args.t_past)
        rng = np.random.default_rng([args.seed, ord(key)])
        sets = {"uniform": [rng.uniform(-1, 1, (args.sets, n * n)) for n in orders]}
        for f in families:
            sets[f] = pools.draw(f, orders, np.random.default_rng([args.seed, ord(key), _stable(f)]))
        jit64 = {f: [common.soa(X, F64) for X in xs] for f, xs in sets.items()}
        jit32 = {f: [common.soa(X, F32) for X in xs] for f, xs in sets.items()}
        refs = {f: common.cols_to_numpy(_sphgrid(jit64[f], p, None)) for f in sets}
        common.progress(f"tradeoff {task['label']}: t = {ts[0]}..{ts[-1]} (exact from {t_ex}), "
                        f"{args.sets} uniform sets, families {', '.join(families) or '-'}")
        base = dict(task=key, label=task["label"], orders="x".join(map(str, orders)), k=len(orders), p=p,
                    t_exact=t_ex)
        if task["recursive"]:
            for f in sets:
                r = dict(base, method="recursive", family=f, sets=len(sets[f][0]), t=None)
                _errs(r, "err64", common.cols_to_numpy(_recursive(jit64[f], p)), refs[f])
                if f == "uniform":
                    sec, g32 = _timed(_recursive, args.repeat, jit32[f], p)
                    r["lanes"], r["us_per_product"] = args.sets, sec / args.sets * 1e6
                else:
                    g32 = _recursive(jit32[f], p)
                _errs(r, "err32", common.cols_to_numpy(g32), refs[f])
                rows.append(r)
        for t in ts:
            nt, nph = api.kernel_grid(orders, p, t)
            for f in sets:
                r = dict(base, method="sphgrid", family=f, sets=len(sets[f][0]), t=t, n_theta=nt, n_phi=nph,
                         exact=int(t >= t_ex))
                _errs(r, "err64", common.cols_to_numpy(_sphgrid(jit64[f], p, t)), refs[f])
                if f == "uniform":
                    sec, g32 = _timed(_sphgrid, args.repeat, jit32[f], p, t)
                    r["lanes"], r["us_per_product"] = args.sets, sec / args.sets * 1e6
                else:
                    g32 = _sphgrid(jit32[f], p, t)
                _errs(r, "err32", common.cols_to_numpy(g32), refs[f])
                rows.append(r)
            u = rows[-len(sets)]
            log(f"  {key} t={t:3d}: err64 mean {u['err64_mean']:.3g} max {u['err64_max']:.3g}, "
                f"{u['us_per_product']:.3g} us/product")
        jit32 = jit64 = None   # free the inputs before the next task allocates its own
    return rows


# ----------------------------------------------------------------------------- part 2: multiple products

def run_multi(args, pools, log):
    import drjit as dr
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
            j64 = [common.soa(X, F64) for X in xs]
            j32 = [common.soa(X, F32) for X in xs]
            lanes = max(N, args.time_lanes)
            need = any((k, p, m) not in timings for p in (1, n) for m in ("sphgrid exact", "sphgrid t=3n-2",
                                                                          "recursive"))
            jt = [common.soa(_tile(X, lanes), F32) for X in xs] if need else None
            for p in (1, n):
                t_ex = api.exact_resolution(orders, p)
                ref = common.cols_to_numpy(_sphgrid(j64, p, None))
                base = dict(family=label, k=k, n=n, p=p, t_exact=t_ex, sets=N, lanes=lanes)
                methods = [("sphgrid exact", t_ex), ("sphgrid t=3n-2", 3 * n - 2), ("recursive", None)]
                for name, t in methods:
                    r = dict(base, method=name, t=t)
                    tkey = (k, p, name)             # the kernels (and times) do not depend on the values
                    if t is not None:
                        r["n_theta"], r["n_phi"] = api.kernel_grid(orders, p, t)
                        g64 = _sphgrid(j64, p, t)
                        g32 = _sphgrid(j32, p, t)
                        if tkey not in timings:
                            timings[tkey] = (_timed(_sphgrid, args.repeat, jt, p, t)[0], label)
                        if name.endswith("3n-2") and t >= t_ex:
                            r["note"] = "3n-2 >= bound: exact"
                    else:
                        g64 = _recursive(j64, p)
                        g32 = _recursive(j32, p)
                        if tkey not in timings:
                            timings[tkey] = (_timed(_recursive, args.repeat, jt, p)[0], label)
                        if k == 2:
                            r["note"] = "k=2: recursive = Gaunt product (exact)"
                    sec, r["timed_with"] = timings[tkey]
                    _errs(r, "err64", common.cols_to_numpy(g64), ref)
                    _errs(r, "err32", common.cols_to_numpy(g32), ref)
                    r["us_per_product"] = sec / lanes * 1e6
                    rows.append(r)
                log(f"  multi {fam} k={k} p={p}: " + ", ".join(
                    f"{r['method']} {r['err64_mean']:.2g}/{r['us_per_product']:.3g}us" for r in rows[-3:]))
            j64 = j32 = jt = None   # free the inputs before the next k allocates its own
    return rows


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
    rng = np.random.default_rng(12345)
    worst = 0.0
    for key in tasks:
        orders, p = TASKS[key]["orders"], TASKS[key]["p"]
        xs = [rng.uniform(-1, 1, (16, n * n)) for n in orders]
        g = api.SphGrid(*api.grid_shape(api.exact_resolution(orders, p)))
        G = np.ones((16,) + g.shape)
        for x in xs:
            G = G * g.forward(x)
        ref = g.inverse(G, p)
        got = api.product(*xs, p=p)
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
    common.publish(written, None if args.no_docs else args.docs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
