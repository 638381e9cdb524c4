r"""stability: float32 vs float64 error of SH -> grid -> SH round trips and products
as the order rises to n = 64.

``python -m mi_shprod.bench stability [--out DIR]``

Cases (every order n of ``--orders``; inputs of order n):

==============  ==========================================  ======  ===========
case            what                                        k       p
==============  ==========================================  ======  ===========
``roundtrip``   SH -> grid -> SH (the product of one input)  1       n
``TP``          truncated triple product                     2       n
``full``        full-order product (p = n_G = 2n - 1)        2       2n - 1
``TPI``         triple product integral                      3       1
``k8_int``      8-fold product integral                      8       1
``k8_trunc``    8-fold truncated product                     8       n
``hdr_rt``      round trip of HDR lighting (1 .. 10^4)       1       n
``hdr_TP``      HDR lighting x visibility                    2       n
``hdr_TPI``     HDR lighting x Phong lobe x visibility       3       1
==============  ==========================================  ======  ===========

Inputs are uniform in [-1, 1] except for the ``hdr_*`` cases
(:mod:`mi_shprod.bench.inputs`: radiance from 1 to 10^4 in a spherical-Gaussian
lobe over ambient 1; blockers visibility; Phong lobes). Each case runs at the
exact grid ``t* = n_G + p - 1`` and below it (``t = ceil(--below * t*)``).

Implementations, each in float32 and float64 with identical code:

* ``jit``: the Dr.Jit kernel (:func:`mi_shprod.product`, LLVM backend,
  SoA inputs), run in float32 only: ``prec32`` compares it with the numpy
  float64 result (the same maths in float64). Its Legendre recurrence runs
  *in the kernel* in the working precision. Its compile time grows with the kernel size (the loop body is
  ``O(Σ n_i² + N_phi Σ n_i + p²)`` operations and the loop carries p²
  accumulators: 4096 at p = 64); the first call (trace + LLVM compile, fresh
  on-disk cache) is measured, and an order is skipped for this implementation
  when the previous order's compile time, scaled by the kernel-size ratio to
  the power 1.5, predicts more than ``--jit-max-compile-s`` (the table says so).
* ``numpy``: the numpy SphGrid product ``np_product`` (BLAS; tables computed in
  float64 and rounded once to float32; all arithmetic in the working
  precision), run at every order.

Errors per input set (relative L2 of the order-p output coefficients; for
p = 1 the relative error of the integral), mean and max over the sets:

* ``prec32``: ``|g32 - g64| / |g64|``, float32 vs float64 *at the same t* with
  the same implementation: the round-off of float32 alone;
* ``err32`` / ``err64``: against the exact product (numpy float64 at t*): at
  t < t* these include the approximation error.

Sets per row: as many as fit ``--flops`` floating-point operations of the numpy
path (between ``--min-sets`` and ``--max-sets``), shown in the table.

float32 is called "not good enough" where ``prec32`` exceeds ``--threshold``
(1e-4); the summary lists, per case and implementation, the first order where
the max (and the mean) over the sets exceed it.

Outputs: a table on stdout (also ``DIR/stability.txt``), ``DIR/stability.csv``,
``DIR/stability.png``; copied to ``docs/bench/`` unless ``--no-docs``.
"""
from __future__ import annotations

import argparse
import io
import math
import os
import sys
import time

import numpy as np

from . import api, common

CASES = {
    "roundtrip": dict(k=1, p="n", inputs="uniform", desc="SH->grid->SH round trip"),
    "TP": dict(k=2, p="n", inputs="uniform", desc="truncated triple product"),
    "full": dict(k=2, p="nG", inputs="uniform", desc="full-order product p=n_G"),
    "TPI": dict(k=3, p=1, inputs="uniform", desc="triple product integral"),
    "k8_int": dict(k=8, p=1, inputs="uniform", desc="8-fold product integral"),
    "k8_trunc": dict(k=8, p="n", inputs="uniform", desc="8-fold truncated product"),
    "hdr_rt": dict(k=1, p="n", inputs="hdr", desc="HDR lighting round trip"),
    "hdr_TP": dict(k=2, p="n", inputs="hdr", desc="HDR lighting x visibility"),
    "hdr_TPI": dict(k=3, p=1, inputs="hdr", desc="HDR lighting x Phong x visibility"),
}

FIELDS = ["case", "desc", "impl", "k", "n", "p", "t", "t_exact", "exact", "n_theta", "n_phi", "sets",
          "prec32_mean", "prec32_max", "prec32n_mean", "prec32n_max", "inp32_mean", "inp32_max", "inp32n_mean",
          "inp32n_max", "dr", "err32_mean", "err32_max", "err64_mean", "err64_max",
          "compile_s", "kernel_ops", "note"]


def build_parser(prog="python -m mi_shprod.bench stability"):
    ap = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--orders", default="2,4,8,12,16,24,32,48,64", help="SH orders n")
    ap.add_argument("--cases", default=",".join(CASES), help=f"subset of {','.join(CASES)}")
    ap.add_argument("--below", type=float, default=0.75,
                    help="the below-the-bound grid: t = ceil(below * t*) (default 0.75; 0 to skip)")
    ap.add_argument("--dr", default="1e2,1e3,1e4,1e5",
                    help="dynamic ranges of the HDR lighting for the dynamic-range sweep ('' to skip)")
    ap.add_argument("--dr-orders", default="8,16,32", help="orders of the dynamic-range sweep")
    ap.add_argument("--flops", type=float, default=1e9,
                    help="numpy flops per row (sets = flops / flops-per-set, clamped)")
    ap.add_argument("--min-sets", type=int, default=4)
    ap.add_argument("--max-sets", type=int, default=1024)
    ap.add_argument("--jit-max-compile-s", type=float, default=45.0,
                    help="skip the Dr.Jit kernel at an order whose predicted compile time exceeds this")
    ap.add_argument("--jit-max-order", type=int, default=64, help="never run the Dr.Jit kernel above this order")
    ap.add_argument("--jit-budget-s", type=float, default=150.0,
                    help="stop running the Dr.Jit kernel once its first calls took this long in all")
    ap.add_argument("--jit-below-max-n", type=int, default=16,
                    help="run the Dr.Jit kernel below the bound only up to this order (default 16)")
    ap.add_argument("--probe", type=int, default=64,
                    help="always run the Dr.Jit round trip at this order (p = n: n² loop variables), to measure "
                         "its first call (0: no probe)")
    ap.add_argument("--threshold", type=float, default=1e-4, help="float32 'not good enough' above this prec32")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--keep-cache", action="store_true",
                    help="use Dr.Jit's on-disk kernel cache (compile times then may be cache hits)")
    ap.add_argument("--out", default=os.path.join("out", "bench"))
    ap.add_argument("--docs", default=os.path.join("docs", "bench"))
    ap.add_argument("--no-docs", action="store_true")
    ap.add_argument("--no-plot", action="store_true")
    return ap


# ----------------------------------------------------------------------------- pieces

def case_orders(case, n):
    c = CASES[case]
    orders = (n,) * c["k"]
    p = {"n": n, "nG": api.full_order(orders)}.get(c["p"], c["p"])
    return orders, int(p)


def kernel_ops(orders, p, n_theta, n_phi):
    """Rough size (ops) of the Dr.Jit kernel's loop body, for compile-time prediction."""
    nc = max(list(orders) + [p])
    orbits = n_phi / 4 + 1
    k = len(orders)
    return int(1.5 * nc * nc + sum(n * n for n in orders)
               + orbits * 2 * (sum(n + 16 for n in orders) + 4 * k + 16 + 2 * p) + 2 * p * p)


def make_inputs(case, orders, sets, rng, dynamic_range=1e4):
    from . import inputs as I
    if CASES[case]["inputs"] == "uniform":
        return [rng.uniform(-1, 1, (sets, n * n)) for n in orders]
    out = []
    for i, n in enumerate(orders):
        if i == 0:
            out.append(I.hdr_lighting(rng, sets, n, dynamic_range=dynamic_range))
        elif i == 1 and len(orders) == 3:
            out.append(I.phong(rng, sets, n))
        else:
            out.append(I.blockers(rng, sets, n))
    return out


def _rel(g, ref, scale=None):
    """(mean, max) over the sets of the relative L2 error of ``g`` against ``ref``
    (:func:`mi_shprod.sh.relative_error` per set; with ``scale [N] > 0``:
    |g - ref| / scale instead)."""
    g = np.asarray(g, dtype=np.float64).reshape(ref.shape[0], -1)
    ref = np.asarray(ref, dtype=np.float64).reshape(ref.shape[0], -1)
    return common.error_stats(api.relative_error(g, ref, axis=1, scale=scale))


def _rel_to(g, ref, scale):
    """(mean, max) of |g - ref| / scale per set (scale [N] > 0)."""
    return _rel(g, ref, scale)


def product_norm(xs, t):
    """||F_1 ... F_k||_L2 per set (≈, Gauss–Legendre × uniform quadrature on the grid t):
    the size of the whole product, against which round-off is measured without
    the blow-up of a relative error where the output itself cancels."""
    g = api.SphGrid(*api.grid_shape(t))
    G = None
    for x in xs:
        v = g.forward(np.asarray(x, np.float64))
        G = v if G is None else G * v
    w = g.quadrature_weights()
    return np.sqrt(np.einsum("nij,ij->n", G * G, w))


def _np_run(xs, p, t, dtype):
    return api.np_product(*[x.astype(dtype) for x in xs], p=p, t=t, dtype=dtype)


def _jit_run(xs, p, t):
    """The Dr.Jit float32 kernel on numpy inputs: (float64 result [N, p²], seconds of the call)."""
    import drjit as dr
    ins = [common.soa(x, dr.llvm.Float) for x in xs]
    sec, out = common.timed(common.synced(lambda: api.product(*ins, p=p, t=t)))
    return common.cols_to_numpy(out), sec


# ----------------------------------------------------------------------------- run

def _fill_jit(r, xs, p, t, g64, ref, scale):
    """Run the Dr.Jit float32 kernel and fill row r; returns its first-call seconds."""
    j32, c32 = _jit_run(xs, p, t)
    r["compile_s"] = c32
    r["prec32_mean"], r["prec32_max"] = _rel(j32, g64)
    r["prec32n_mean"], r["prec32n_max"] = _rel_to(j32, g64, scale)
    r["err32_mean"], r["err32_max"] = _rel(j32, ref)
    return c32


def run(args, log):
    orders_list = [int(x) for x in args.orders.split(",") if x.strip()]
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    for c in cases:
        if c not in CASES:
            raise SystemExit(f"unknown case {c!r}; choose from {','.join(CASES)}")
    rows = []
    compiled = set()    # (k, n, p, t) of the Dr.Jit kernels compiled in this run
    jit_hist = {}       # case -> (ops, compile_s) of the last compiled kernel
    jit_spent = 0.0
    for n in orders_list:                      # order-major: a budget cut hits the highest orders of all cases
        for case in cases:
            orders, p = case_orders(case, n)
            t_ex = api.exact_resolution(orders, p)
            ts = [t_ex]
            if args.below > 0:
                tb = int(math.ceil(args.below * t_ex))
                if tb < t_ex:
                    ts.append(tb)
            fl = max(api.np_flops(orders, p, t) for t in ts)
            sets = int(min(args.max_sets, max(args.min_sets, args.flops // fl)))
            rng = np.random.default_rng([args.seed, n, sum(map(ord, case))])
            t0 = time.perf_counter()
            xs = make_inputs(case, orders, sets, rng)
            gen_s = time.perf_counter() - t0
            ref = _np_run(xs, p, t_ex, np.float64)
            scale = np.maximum(product_norm(xs, t_ex), 1e-300)
            if p == 1:
                scale = scale / (2 * math.sqrt(math.pi))   # g_0 = ∫G / (2√π): the same units
            for t in ts:
                nt, nph = api.grid_shape(t)
                base = dict(case=case, desc=CASES[case]["desc"], k=len(orders), n=n, p=p, t=t, t_exact=t_ex,
                            exact=int(t >= t_ex), n_theta=nt, n_phi=nph, sets=sets)
                # numpy, float32 and float64
                g64 = ref if t == t_ex else _np_run(xs, p, t, np.float64)
                g32 = _np_run(xs, p, t, np.float32)
                r = dict(base, impl="numpy")
                r["prec32_mean"], r["prec32_max"] = _rel(g32, g64)
                r["prec32n_mean"], r["prec32n_max"] = _rel_to(g32, g64, scale)
                r["err32_mean"], r["err32_max"] = _rel(g32, ref)
                r["err64_mean"], r["err64_max"] = _rel(g64, ref)
                if t == t_ex:
                    _input_rounding(r, xs, p, t, ref, scale)
                rows.append(r)
                # Dr.Jit float32, compared with the numpy float64 result
                ops = kernel_ops(orders, p, nt, nph)
                r = dict(base, impl="jit", kernel_ops=ops)
                pred = None
                if case in jit_hist:
                    o0, c0 = jit_hist[case]
                    pred = c0 * max(ops / o0, 1.0) ** 1.5
                if n > args.jit_max_order:
                    r["note"] = f"skipped: n > --jit-max-order {args.jit_max_order}"
                elif pred is not None and pred > args.jit_max_compile_s:
                    r["note"] = (f"jit skipped: predicted compile {pred:.0f} s > {args.jit_max_compile_s:g} s "
                                 f"(kernel ~{ops} ops/row)")
                elif jit_spent > args.jit_budget_s:
                    r["note"] = f"jit skipped: compile budget {args.jit_budget_s:g} s spent"
                elif t < t_ex and n > args.jit_below_max_n:
                    r["note"] = f"jit below the bound only up to n = {args.jit_below_max_n}"
                else:
                    jit_spent += _fill_jit(r, xs, p, t, g64, ref, scale)
                    compiled.add((len(orders), n, p, t))
                    if t == t_ex:
                        jit_hist[case] = (ops, max(r["compile_s"], 1e-3))
                if args.probe and n == args.probe and case == "roundtrip" and t == t_ex and "note" in r:
                    del r["note"]
                    _fill_jit(r, xs, p, t, g64, ref, scale)
                    r["note"] = "probe: run regardless of the compile limits, to measure the first call"
                rows.append(r)
                nr = rows[-2]
                log(f"  n={n} {case} t={t} sets={sets} (inputs {gen_s:.1f}s): numpy prec32 max "
                    f"{common.fmt(nr['prec32_max'])}; jit prec32 max {common.fmt(r.get('prec32_max'))}"
                    + (f", first call {r['compile_s']:.1f}s" if r.get("compile_s") else f" ({r.get('note', '')})"))
    return rows, compiled


def run_dr(args, compiled, log):
    """float32 error of the HDR cases vs the lighting's dynamic range, at a few orders
    (Dr.Jit rows only where this run compiled that kernel already)."""
    rows = []
    drs = [float(x) for x in args.dr.split(",") if x.strip()]
    for case in ("hdr_TP", "hdr_TPI"):
        for n in [int(x) for x in args.dr_orders.split(",") if x.strip()]:
            orders, p = case_orders(case, n)
            t = api.exact_resolution(orders, p)
            sets = int(min(args.max_sets // 2, max(args.min_sets, args.flops // api.np_flops(orders, p, t) // 2)))
            for dr_ in drs:
                rng = np.random.default_rng([args.seed, n, int(math.log10(dr_) * 10), sum(map(ord, case))])
                xs = make_inputs(case, orders, sets, rng, dynamic_range=dr_)
                ref = _np_run(xs, p, t, np.float64)
                scale = np.maximum(product_norm(xs, t), 1e-300)
                if p == 1:
                    scale = scale / (2 * math.sqrt(math.pi))
                g32 = _np_run(xs, p, t, np.float32)
                base = dict(case=case, desc=CASES[case]["desc"], k=len(orders), n=n, p=p, t=t, t_exact=t,
                            exact=1, sets=sets, dr=dr_)
                r = dict(base, impl="numpy")
                r["prec32_mean"], r["prec32_max"] = _rel(g32, ref)
                r["prec32n_mean"], r["prec32n_max"] = _rel_to(g32, ref, scale)
                _input_rounding(r, xs, p, t, ref, scale)
                rows.append(r)
                if (len(orders), n, p, t) in compiled:
                    r = dict(base, impl="jit")
                    _fill_jit(r, xs, p, t, ref, ref, scale)
                    r.pop("compile_s", None)
                    rows.append(r)
                log(f"  dynamic range {dr_:g} {case} n={n}: numpy prec32 mean {common.fmt(rows[-1]['prec32_mean'])}")
    return rows


def _input_rounding(r, xs, p, t, ref, scale):
    """The part of the float32 error due to rounding the *inputs* to float32 alone
    (float64 arithmetic on float32-rounded coefficients): no float32 algorithm avoids it."""
    gi = _np_run([x.astype(np.float32).astype(np.float64) for x in xs], p, t, np.float64)
    r["inp32_mean"], r["inp32_max"] = _rel(gi, ref)
    r["inp32n_mean"], r["inp32n_max"] = _rel_to(gi, ref, scale)


def breakdown(rows, threshold):
    """Per (case, impl): first order (exact t) where the float32 round-off exceeds the
    threshold -- relative to the output (prec32) and to the product's size (prec32n)."""
    out = []
    keys = list(dict.fromkeys((r["case"], r["impl"]) for r in rows))
    for case, impl in keys:
        rs = sorted([r for r in rows if r["case"] == case and r["impl"] == impl and r["exact"]
                     and r.get("prec32_max") is not None], key=lambda r: r["n"])
        if not rs:
            continue
        top = rs[-1]

        def first(key):
            v = next((r["n"] for r in rs if r[key] is not None and r[key] > threshold), None)
            return v if v is not None else f"> {top['n']}"

        out.append(dict(case=case, impl=impl, desc=CASES[case]["desc"], n_max=top["n"],
                        first_max=first("prec32_max"), first_mean=first("prec32_mean"),
                        first_nmax=first("prec32n_max"),
                        prec_top_mean=top["prec32_mean"], prec_top_max=top["prec32_max"],
                        precn_top_max=top["prec32n_max"]))
    return out


COLS = [("case", "case", None), ("impl", "impl", None), ("n", "n", None), ("p", "p", None), ("t", "t", None),
        ("ex", "exact", None), ("sets", "sets", None),
        ("prec32_mean", "prec32 mean", "{:.2e}"), ("prec32_max", "prec32 max", "{:.2e}"),
        ("prec32n_max", "prec32/|G| max", "{:.2e}"), ("inp32n_max", "inputs32/|G| max", "{:.2e}"),
        ("err32_max", "err32 max", "{:.2e}"), ("err64_max", "err64 max", "{:.2e}"),
        ("compile_s", "jit 1st call s", "{:.2f}"), ("note", "note", None)]
SUM_COLS = [("case", "case", None), ("desc", "what", None), ("impl", "impl", None),
            ("first_nmax", "1st n: max/|G|>thr", None), ("first_mean", "1st n: mean>thr", None),
            ("first_max", "1st n: max>thr", None), ("n_max", "top n", None),
            ("prec_top_mean", "prec32 mean@top", "{:.2e}"), ("prec_top_max", "prec32 max@top", "{:.2e}"),
            ("precn_top_max", "prec32/|G| max@top", "{:.2e}")]


DR_COLS = [("case", "case", None), ("n", "n", None), ("p", "p", None), ("dr", "dynamic range", "{:.0e}"),
           ("impl", "impl", None), ("sets", "sets", None), ("prec32_mean", "prec32 mean", "{:.2e}"),
           ("prec32_max", "prec32 max", "{:.2e}"), ("prec32n_mean", "prec32/|G| mean", "{:.2e}"),
           ("prec32n_max", "prec32/|G| max", "{:.2e}"), ("inp32n_max", "inputs32/|G| max", "{:.2e}")]


def report(header, rows, drrows, threshold, file):
    p = lambda *a: print(*a, file=file)  # noqa: E731
    for h in header:
        p(h)
    p("# prec32 = |g32 - g64| / |g64| at the same t and implementation (float32 round-off alone; p = 1: the "
      "integral's relative error); prec32/|G| = |g32 - g64| / ||F_1...F_k||_L2 (round-off relative to the size "
      "of the whole product: no blow-up where the output cancels to ~0); err32/err64 vs the exact float64 "
      "product (numpy at t*), so below the bound they include the approximation error; inputs32/|G|: the part "
      "due to rounding the input coefficients to float32 alone (float64 arithmetic on them)")
    for case in dict.fromkeys(r["case"] for r in rows):
        rs = [dict(r, ex="yes" if r["exact"] else "no") for r in rows if r["case"] == case]
        p(f"\n## {case}: {CASES[case]['desc']} (k = {rs[0]['k']}, p = {CASES[case]['p']})")
        common.print_table(rs, COLS[1:], file=file)
    if drrows:
        p("\n# dynamic-range sweep (exact t): HDR lighting with radiance from 1 to DR (lobe + ambient 1), float32 vs "
          "float64 (numpy rows: BLAS path; jit rows where this run compiled that kernel)")
        common.print_table(drrows, DR_COLS, file=file)
    p(f"\n# where float32 stops being good enough: first order n (exact t) where the float32 round-off "
      f"exceeds {threshold:g} (max over the sets of prec32/|G|; mean / max of prec32 = relative to the output)")
    common.print_table(breakdown(rows, threshold), SUM_COLS, file=file)


def plot(rows, drrows, threshold, title, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    cases = list(dict.fromkeys(r["case"] for r in rows))
    npanel = len(cases) + (2 if drrows else 0)
    ncol = min(3, npanel)
    nrow = int(math.ceil(npanel / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(5 * ncol, 3.6 * nrow), squeeze=False)
    for i, case in enumerate(cases):
        ax = axes[i // ncol, i % ncol]
        for impl, c in (("numpy", "C0"), ("jit", "C3")):
            rs = sorted([r for r in rows if r["case"] == case and r["impl"] == impl and r["exact"]
                         and r.get("prec32_max") is not None], key=lambda r: r["n"])
            rb = sorted([r for r in rows if r["case"] == case and r["impl"] == impl and not r["exact"]
                         and r.get("prec32_max") is not None], key=lambda r: r["n"])
            if rs:
                ns = [r["n"] for r in rs]
                ax.semilogy(ns, [max(r["prec32_max"], 1e-9) for r in rs], "-", marker="o", ms=3, color=c,
                            label=f"{impl} max |g32-g64|/|g64|")
                ax.semilogy(ns, [max(r["prec32_mean"], 1e-9) for r in rs], "-", lw=0.8, color=c, alpha=0.5,
                            label=f"{impl} mean")
                ax.semilogy(ns, [max(r["prec32n_max"] or 1e-9, 1e-9) for r in rs], "--", marker="s", ms=2.5,
                            color=c, label=f"{impl} max |g32-g64|/||G||")
            if rb:
                ax.semilogy([r["n"] for r in rb], [max(r["prec32_max"], 1e-9) for r in rb], ":", color=c,
                            label=f"{impl} max, t < t*")
        ax.axhline(threshold, color="k", ls="--", lw=1, label=f"threshold {threshold:g}")
        ax.set_title(f"{case}: {CASES[case]['desc']}", fontsize=9)
        ax.set_xlabel("SH order n")
        ax.set_ylabel("float32 vs float64 rel. error")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    for j, case in enumerate(dict.fromkeys(r["case"] for r in drrows)):
        ax = axes[(len(cases) + j) // ncol, (len(cases) + j) % ncol]
        for i, n in enumerate(dict.fromkeys(r["n"] for r in drrows if r["case"] == case)):
            for impl, ls in (("numpy", "-"), ("jit", "--")):
                rs = [r for r in drrows if r["case"] == case and r["n"] == n and r["impl"] == impl]
                if not rs:
                    continue
                d = [r["dr"] for r in rs]
                ax.loglog(d, [max(r["prec32n_max"], 1e-9) for r in rs], ls, marker="o", ms=3, color=f"C{i}",
                          label=f"n={n} {impl} max/||G||")
                if impl == "numpy":
                    ax.loglog(d, [max(r["prec32_mean"], 1e-9) for r in rs], ":", marker="x", ms=3, color=f"C{i}",
                              label=f"n={n} numpy mean rel.")
        ax.axhline(threshold, color="k", ls="--", lw=1)
        ax.set_title(f"{case} vs lighting dynamic range (exact t)", fontsize=9)
        ax.set_xlabel("radiance dynamic range (peak / ambient)")
        ax.set_ylabel("float32 vs float64 error")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    for j in range(npanel, nrow * ncol):
        axes[j // ncol, j % ncol].axis("off")
    fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    cache = None if args.keep_cache else common.fresh_kernel_cache()
    threads, note = common.set_threads(args.threads)
    import drjit as dr
    t_start = time.perf_counter()
    load0 = common.loadavg()
    rows, compiled = run(args, common.progress)
    drrows = run_dr(args, compiled, common.progress) if args.dr.strip() else []
    header = [f"# mi_shprod stability benchmark: CPU {common.cpu_model()}, {os.cpu_count()} cores SHARED with "
              f"other jobs (load average {load0} at start, {common.loadavg()} at end); Dr.Jit {dr.__version__} "
              f"LLVM, {threads} threads; {note}",
              f"# Dr.Jit kernel cache: {'fresh (first calls compile)' if cache else 'default (may hit)'}; "
              f"'jit 1st call s' = trace + LLVM compile + run of the float32 kernel; orders above what compiles "
              f"in ~{args.jit_max_compile_s:g} s use the numpy float32 path only (rows marked skipped)",
              f"# sets per row: flops budget {args.flops:.2g} of the numpy path, clamped to "
              f"[{args.min_sets}, {args.max_sets}]; below-the-bound t = ceil({args.below:g} t*); elapsed "
              f"{time.perf_counter() - t_start:.0f} s"]
    buf = io.StringIO()
    report(header, rows, drrows, args.threshold, buf)
    text = buf.getvalue()
    sys.stdout.write(text)
    os.makedirs(args.out, exist_ok=True)
    paths = [os.path.join(args.out, "stability.txt"), os.path.join(args.out, "stability.csv")]
    with open(paths[0], "w") as f:
        f.write(text)
    common.write_csv(paths[1], rows + drrows, FIELDS)
    if not args.no_plot:
        png = os.path.join(args.out, "stability.png")
        plot(rows, drrows, args.threshold, f"mi_shprod stability: float32 vs float64 ({common.cpu_model()}, "
             f"Dr.Jit {dr.__version__} LLVM / numpy BLAS)", png)
        paths.append(png)
    common.publish(paths, None if args.no_docs else args.docs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
