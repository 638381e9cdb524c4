"""products: timings of the specialized SH products on the CPU (LLVM backend).

For every order n (``--orders``), on the same ``--lanes`` float32 inputs drawn
uniformly from [-1, 1] (one lane = one product):

* ``TP``  the truncated triple product (k = 2 inputs of order n, p = n),
* ``TPI`` the triple product integral (k = 3 inputs of order n, p = 1),

by these methods:

* ``sphgrid``   :func:`mi_shprod.product` / :func:`mi_shprod.product_integral`,
  Dr.Jit, SoA Float32 inputs, exact grid t = n_G + p - 1 = 3n - 2 (the
  library's default exact grid: N_theta = ceil(t/2), N_phi = t rounded up to
  even for the kernel's 4-fold φ symmetry; ``n_theta``/``n_phi`` columns);
* ``gaunt``     :func:`mi_shprod.baselines.gaunt_product` /
  :func:`~mi_shprod.baselines.gaunt_triple_integral` (Dr.Jit) with the kernel
  ``kernel="auto"`` picks for ``--lanes`` lanes on LLVM (the unrolled FMA kernel
  for every n at 2^18 lanes), used for all calls of the row; above
  ``--gaunt-unrolled-max-n`` (15) the gather-loop kernel instead, because the
  unrolled kernel's cold compile at n = 20 takes minutes (``kernel`` column);
* ``recursive`` :func:`mi_shprod.baselines.recursive_product` (same kernel
  choice as ``gaunt``; TPI only: the
  fold ``(f1 ⊗_n f2) ⊗_1 f3``, i.e. truncate the intermediate to order n, then
  ``2√π g_0``; for k = 2 it *is* the Gaunt product, so no TP row);
* ``gaunt_unrolled`` (opt-in via ``--methods``): the Gaunt baseline forced to
  ``kernel="unrolled"`` (straight-line FMAs, chunked into many kernels) where
  ``auto`` picks the gather loop (n >= 12): slow to compile, faster to run;
* ``numpy``     the numpy SphGrid product ``np_product`` (BLAS, the minimal
  exact grid N_theta = ceil(t/2), N_phi = t; ``--threads`` worker threads over
  lane chunks, 1 BLAS thread each).

Measured per (task, n, method):

* ``first_call_s``: the first call, on a *fresh* kernel (Dr.Jit's on-disk cache
  is pointed at a temporary folder unless ``--keep-cache``, and both it and the
  in-memory cache are emptied before every first call, so e.g. the TPI Gaunt
  does not reuse the TP Gaunt's kernels), at
  ``first_lanes`` = min(lanes, ``--pilot-lanes``) lanes: trace + compile + a
  small run; ``compile_s`` = first call minus a second call at the same lanes
  (trace + compile only). ``first_lanes`` is ``--pilot-lanes`` (4096) unless the
  previous order's timing of the same method predicts a pilot call longer than
  ``--pilot-s`` (5 s): then fewer (power of two, >= 256). Host-side tables (Gaunt tensors, grid nodes) are built
  before timing, as an application would precompute them.
* ``steady_s``: min of ``--repeat`` calls at ``lanes`` lanes, each including
  ``dr.eval`` + ``dr.sync_thread()``. Where the pilot predicts a call longer
  than ``--max-call-s`` (the Gaunt loop kernel at large n) the method runs on
  fewer lanes (power of two), shown in the ``lanes`` column.
* ``cpu_util``: process CPU time / (wall time × threads) of the best steady
  call: well below 1 means the threads did not get their cores (other jobs on
  the machine, or too few lanes to split).
* ``us_per_product`` = steady_s / lanes; ``us_per_product_core`` = that times
  the thread count (comparable with single-core numbers when the threads had
  their cores); ``cpu_us_per_product`` = process CPU time (all threads) of the
  best call / lanes: the per-core cost that stays meaningful when other jobs
  share the cores (it includes any spinning of idle worker threads).
* ``gflops``: flops per product (``sphgrid``: counted in the traced kernel's
  LLVM IR by :func:`mi_shprod.bench.flops.sphgrid_flops`, row-loop body × trip
  count; ``flops_ir`` adds the few ops outside the loop; ``gaunt``/``recursive``:
  2 per Gaunt nonzero (+ the final dot); ``numpy``: the dense GEMM flops of
  ``np_flops``) times lanes divided by steady_s, and
  ``pct_sgemm`` = that as a percentage of numpy's float32 2048³ matmul rate with
  the same thread count, measured in the same run (the practical ceiling).
  Contention-robust per-core variants: ``gflops_per_cpu_s`` = flops per CPU-second
  of the process, ``sgemm1_gflops_per_cpu_s`` = single-thread sgemm flops per
  CPU-second (measured at start and end of the run, max), ``pct_sgemm_core`` =
  their ratio in percent.
* ``rel_err``: relative L2 error of the first 256 lanes against the float64
  numpy SphGrid result (exact products; a sanity check of every method).

Reference anchors (the peers' single-core C++ numbers for the truncated triple
product, paper Fig. 3 CPU): ``shfft_cpp_us`` and ``gaunt_cpp_us``.

Outputs (:mod:`mi_shprod.bench.products_report`): a table on stdout,
``DIR/products.csv``, ``DIR/products.png``.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np

from . import api, common, flops as F, kernel_targets
from .products_report import ANCHOR_GAUNT_CPP_US, ANCHOR_SHFFT_US, report

METHODS = ("sphgrid", "gaunt", "recursive", "numpy")
EXTRA_METHODS = ("gaunt_unrolled",)   # opt-in (--methods): Gaunt forced to the unrolled kernel
CHECK_LANES = 256


def build_parser(prog="python -m mi_shprod.bench products"):
    ap = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="See the module docstring of mi_shprod.bench.products for the columns.")
    ap.add_argument("--lanes", type=int, default=1 << 18, help="products per call (default 2^18)")
    ap.add_argument("--threads", type=int, default=None,
                    help="Dr.Jit thread pool and BLAS/numpy threads (default: all cores)")
    ap.add_argument("--orders", default="3,4,5,6,8,10,12,15,20", help="comma-separated SH orders n")
    ap.add_argument("--out", default=os.path.join("out", "bench"), help="output folder (default out/bench)")
    ap.add_argument("--repeat", type=int, default=3, help="steady-state repeats (min is reported)")
    ap.add_argument("--methods", default=",".join(METHODS),
                    help=f"subset of {','.join(METHODS + EXTRA_METHODS)} (default: {','.join(METHODS)})")
    ap.add_argument("--tasks", default="TP,TPI", help="subset of TP,TPI")
    ap.add_argument("--max-call-s", type=float, default=30.0,
                    help="reduce a method's lanes where one call would take longer (default 30)")
    ap.add_argument("--pilot-lanes", type=int, default=4096,
                    help="lanes of the first (compile) call and of the pilot call (default 4096)")
    ap.add_argument("--pilot-s", type=float, default=5.0,
                    help="use fewer pilot lanes where a pilot call is predicted longer (default 5)")
    ap.add_argument("--keep-cache", action="store_true",
                    help="use Dr.Jit's normal on-disk kernel cache (first calls may then be cache hits)")
    ap.add_argument("--gaunt-unrolled-max-n", type=int, default=15,
                    help="largest n for which the Gaunt baselines use the unrolled kernel where "
                         "'auto' would (its cold compile at n=20 takes many minutes; default 15)")
    ap.add_argument("--sgemm-size", type=int, default=2048,
                    help="matrix size of the sgemm ceiling measurement (default 2048)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-plot", action="store_true")
    kernel_targets.add_arguments(ap)
    return ap


# ----------------------------------------------------------------------------- methods

def _methods_for(task, wanted):
    return [m for m in wanted if not (task == "TP" and m == "recursive")]


def gaunt_kernel(method, n, lanes, args=None):
    """The Gaunt kernel of a (method, n) row: what ``kernel="auto"`` picks for the
    run's full ``lanes`` (LLVM, float32), fixed for every call of the row (pilot
    and steady calls alike, whatever their lane count); "unrolled" is replaced by
    "loop" above ``--gaunt-unrolled-max-n``. Returns (kernel, note)."""
    if method == "gaunt_unrolled":
        return "unrolled", ""
    nnz = api.gaunt_nnz(n, n, n)
    k = api.gaunt_auto_kernel(nnz, lanes, llvm=True)
    limit = getattr(args, "gaunt_unrolled_max_n", None)
    if k == "unrolled" and nnz > api.baselines.UNROLL_MAX_NNZ and limit is not None and n > limit:
        return "loop", (f"gaunt kernel: loop instead of auto's unrolled (n > --gaunt-unrolled-max-n={limit}: "
                        "the unrolled cold compile would take minutes)")
    return k, ""


def _call(method, task, n, jit_in, np_in, threads, gkernel="auto"):
    """A zero-argument callable running one (task, method) on the given inputs and
    returning its (evaluated) result."""
    product, product_integral = api.product, api.product_integral
    gaunt_product, gaunt_triple_integral = api.baselines.gaunt_product, api.baselines.gaunt_triple_integral
    recursive_product = api.baselines.recursive_product
    if method == "numpy":
        if task == "TP":
            return lambda: api.np_product(np_in[0], np_in[1], p=n, threads=threads)
        return lambda: api.np_product_integral(*np_in[:3], threads=threads)

    run = common.synced
    a, b, c = jit_in[0], jit_in[1], jit_in[2] if len(jit_in) > 2 else None
    if method == "sphgrid":
        return run(lambda: product(a, b, p=n)) if task == "TP" else run(lambda: product_integral(a, b, c))
    if method in ("gaunt", "gaunt_unrolled"):
        kw = dict(kernel=gkernel)
        return (run(lambda: gaunt_product(a, b, n, **kw)) if task == "TP"
                else run(lambda: gaunt_triple_integral(a, b, c, **kw)))
    if method == "recursive":
        return run(lambda: recursive_product(a, b, c, p=1, kernel=gkernel)[0] * api.SQRT4PI)
    raise ValueError(method)


def _to_numpy(out, lanes):
    """First ``lanes`` rows of a result as float64 numpy [lanes, m] (or [lanes])."""
    if isinstance(out, np.ndarray):
        return np.asarray(out[:lanes], np.float64)
    if isinstance(out, (list, tuple)):
        cols = []
        for v in out:
            a = np.asarray(v, np.float64).reshape(-1)
            cols.append(np.full(lanes, a[0]) if a.size == 1 else a[:lanes])
        return np.stack(cols, axis=-1)
    a = np.asarray(out, np.float64).reshape(-1)
    return a[:lanes] if a.size > 1 else np.full(lanes, a[0])


def _kernel_name(method, gkernel):
    if method == "sphgrid":
        return "while_loop(rows)"
    if method == "numpy":
        return "BLAS"
    return gkernel


def _task(task, n):
    """(orders, p) of a task at order n."""
    return ((n, n), n) if task == "TP" else ((n, n, n), 1)


def _flops(method, task, n):
    orders, p = _task(task, n)
    if method == "sphgrid":
        return F.sphgrid_flops(orders, p)
    if method == "numpy":
        return api.np_flops(orders, p)
    if method in ("gaunt", "gaunt_unrolled"):
        return F.gaunt_flops(n, n, n, None if task == "TP" else n)
    if method == "recursive":  # (f1 ⊗_n f2): Gaunt (n,n,n); ⊗_1 f3: Gaunt (n,n,1) = n² terms; scale
        return F.gaunt_flops(n, n, n) + 2 * api.gaunt_nnz(n, n, 1) + 1
    raise ValueError(method)


# ----------------------------------------------------------------------------- main loop

def _cost(method, task, n):
    """Relative per-product cost model used only to size pilot calls (no kernel
    is traced for it: the SphGrid kernel uses the numpy path's dense flop count)."""
    if method in ("gaunt", "recursive", "gaunt_unrolled"):
        return api.gaunt_nnz(n, n, n)
    return api.np_flops(*_task(task, n))


def _pilot_lanes(rows, task, method, n, lanes, args):
    W0 = max(1, min(lanes, int(args.pilot_lanes)))
    prev = [r for r in rows if r["task"] == task and r["method"] == method and r["n"] < n]
    if method in ("gaunt", "gaunt_unrolled", "recursive"):
        gk = gaunt_kernel(method, n, lanes, args)[0]
        prev = [r for r in prev if r["kernel"] == gk]
    if not prev:
        return W0
    r = max(prev, key=lambda r: r["n"])
    us = r["us_per_product"] * _cost(method, task, n) / _cost(method, task, r["n"])
    if us * 1e-6 * W0 > args.pilot_s:
        W = 256
        while W * 2 <= W0 and us * 1e-6 * W * 2 <= args.pilot_s:
            W *= 2
        W0 = min(W0, W)
    return W0


def _dist_version(name):
    try:
        from importlib.metadata import version
        return version(name)
    except Exception:  # pragma: no cover
        return "?"


def run(args) -> tuple[dict, list[dict]]:
    cache_dir = common.fresh_kernel_cache(args.keep_cache)
    import drjit as dr
    threads, tnote = common.set_threads(args.threads)
    orders = [int(x) for x in args.orders.split(",") if x.strip()]
    wanted = [m.strip() for m in args.methods.split(",") if m.strip()]
    tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
    for m in wanted:
        if m not in METHODS + EXTRA_METHODS:
            raise SystemExit(f"--methods: unknown method {m!r} (choose from "
                             f"{', '.join(METHODS + EXTRA_METHODS)})")
    lanes = int(args.lanes)
    t_start = time.perf_counter()

    common.progress(f"measuring the float32 matmul ceiling (numpy sgemm {args.sgemm_size}^3, {threads} threads)")
    sgemm0 = common.sgemm_gflops(threads, size=args.sgemm_size)
    sgemm_core0 = common.sgemm_gflops(1, size=args.sgemm_size, cpu=True)[1]
    header = dict(cpu=common.cpu_model(), cores=os.cpu_count(), threads=threads, lanes=lanes,
                  drjit=dr.__version__, mitsuba=_dist_version("mitsuba"),
                  numpy=np.__version__, blas=common.blas_info(), thread_note=tnote,
                  kernel_cache=cache_dir or "default (~/.drjit, may hit)", load_start=common.loadavg(),
                  sgemm_start=sgemm0, sgemm_core_start=sgemm_core0, sgemm_size=args.sgemm_size)
    common.progress(f"sgemm {sgemm0:.1f} GFLOP/s ({threads} thr, wall), {sgemm_core0:.1f} GFLOP/s per "
                    f"CPU-second (1 thr); load average {header['load_start']}")

    rows = []
    rng = np.random.default_rng(args.seed)
    for n in orders:
        kmax = 3 if "TPI" in tasks else 2
        np_in = [rng.uniform(-1.0, 1.0, (lanes, n * n)).astype(np.float32) for _ in range(kmax)]
        jit_cache = {}

        def jit_inputs(L, _np_in=np_in):
            if L not in jit_cache:
                cols = [[dr.llvm.Float(np.ascontiguousarray(X[:L, c])) for c in range(X.shape[1])]
                        for X in _np_in]
                dr.eval(cols)
                jit_cache[L] = cols
            return jit_cache[L]

        # host-side precomputation, outside every timing
        common.progress(f"n={n}: host tables (Gaunt tensor, grids)")
        api.gaunt_tensor(n, n, n)
        api.gaunt_tensor(n, n, 1)
        ref64 = {}
        for task in tasks:
            k, p = (2, n) if task == "TP" else (3, 1)
            chk = [X[:CHECK_LANES].astype(np.float64) for X in np_in[:k]]
            ref64[task] = api.np_product(*chk, p=p) if task == "TP" else api.np_product_integral(*chk)

        for task in tasks:
            k, p = (2, n) if task == "TP" else (3, 1)
            t_grid = api.exact_resolution([n] * k, p)
            for method in _methods_for(task, wanted):
                if method == "sphgrid":     # the kernel's grid (N_phi rounded up to even)
                    nt, nph = api.kernel_grid([n] * k, p)
                elif method == "numpy":     # the minimal exact grid
                    nt, nph = api.grid_shape(t_grid)
                else:
                    nt = nph = None
                label = f"n={n} {task} {method}"
                W0 = _pilot_lanes(rows, task, method, n, lanes, args)
                small_np = [X[:W0] for X in np_in]
                gk, gnote = (gaunt_kernel(method, n, lanes, args)
                             if method in ("gaunt", "gaunt_unrolled", "recursive") else ("", ""))
                fn0 = _call(method, task, n, jit_inputs(W0) if method != "numpy" else None,
                            small_np, threads, gk)
                common.progress(f"{label}: first call ({W0} lanes, fresh kernel)")
                common.clear_kernel_caches(cache_dir)
                t_first, _ = common.timed(fn0)
                t_pilot, out_pilot = common.timed(fn0)
                err = api.relative_error(_to_numpy(out_pilot, min(W0, CHECK_LANES)),
                                         ref64[task][:min(W0, CHECK_LANES)])
                del out_pilot
                L, note = lanes, ""
                pred = t_pilot * lanes / W0
                if pred > args.max_call_s and lanes > W0:
                    L = W0
                    while L * 2 <= lanes and t_pilot * (L * 2) / W0 <= args.max_call_s:
                        L *= 2
                    note = (f"lanes reduced to {L}: one call at {lanes} lanes predicted "
                            f"{pred:.0f} s > {args.max_call_s:g} s")
                if L != W0:
                    fn = _call(method, task, n, jit_inputs(L) if method != "numpy" else None,
                               [X[:L] for X in np_in], threads, gk)
                else:
                    fn = fn0
                common.progress(f"{label}: {args.repeat} steady calls at {L} lanes "
                                f"(~{t_pilot * L / W0:.2f} s each; pilot err {err:.1e})")
                best, best_cpu = math.inf, 0.0
                for _ in range(max(1, args.repeat)):
                    dt, dc, out = common.timed_cpu(fn)
                    del out
                    if dt < best:
                        best, best_cpu = dt, dc
                flops = _flops(method, task, n)
                row = dict(task=task, k=k, n=n, p=p, t=t_grid if nt else None, n_theta=nt, n_phi=nph,
                           method=method,
                           kernel=_kernel_name(method, gk), lanes=L, threads=threads,
                           first_lanes=W0, first_call_s=t_first, compile_s=max(0.0, t_first - t_pilot),
                           steady_s=best, repeats=max(1, args.repeat), products_per_s=L / best,
                           cpu_util=best_cpu / (best * threads),
                           us_per_product=best / L * 1e6, us_per_product_core=best * threads / L * 1e6,
                           cpu_us_per_product=best_cpu / L * 1e6,
                           flops_per_product=flops, gflops=flops * L / best / 1e9, rel_err=err,
                           shfft_cpp_us=ANCHOR_SHFFT_US.get(n) if task == "TP" else None,
                           gaunt_cpp_us=ANCHOR_GAUNT_CPP_US.get(n) if task == "TP" else None,
                           note="; ".join(x for x in (gnote, note) if x))
                if method == "sphgrid":
                    row["flops_ir"] = F.sphgrid_flops(*_task(task, n), detail=True)["with_outside"]
                if method == "recursive":
                    row["note"] = (row["note"] + "; " if row["note"] else "") + \
                        "fold (f1 x_n f2) x_1 f3: exact for the integral; same Gaunt terms as gaunt"
                rows.append(row)
                common.progress(f"{label}: {row['us_per_product']:.4g} us/product "
                                f"({row['gflops']:.3g} GFLOP/s), first call {t_first:.2f} s "
                                f"[elapsed {time.perf_counter() - t_start:.0f} s]")
        jit_cache.clear()
        del np_in
        dr.flush_malloc_cache()

    sgemm1 = common.sgemm_gflops(threads, size=args.sgemm_size)
    sgemm_core1 = common.sgemm_gflops(1, size=args.sgemm_size, cpu=True)[1]
    header.update(sgemm_end=sgemm1, sgemm_core_end=sgemm_core1, load_end=common.loadavg(),
                  elapsed_s=time.perf_counter() - t_start)
    _derive(rows, max(sgemm0, sgemm1), max(sgemm_core0, sgemm_core1))
    return header, rows


def _derive(rows, ceiling, ceiling_core):
    by = {(r["task"], r["n"], r["method"]): r for r in rows}
    for r in rows:
        r["sgemm_gflops"] = ceiling
        r["pct_sgemm"] = 100.0 * r["gflops"] / ceiling
        if r.get("cpu_us_per_product"):
            r["gflops_per_cpu_s"] = r["flops_per_product"] / r["cpu_us_per_product"] / 1e3
            r["sgemm1_gflops_per_cpu_s"] = ceiling_core
            r["pct_sgemm_core"] = 100.0 * r["gflops_per_cpu_s"] / ceiling_core
        for other, key in (("gaunt", "speedup_vs_gaunt"), ("numpy", "speedup_vs_numpy"),
                           ("recursive", "speedup_vs_recursive")):
            o = by.get((r["task"], r["n"], other))
            if r["method"] == "sphgrid" and o is not None:
                r[key] = o["us_per_product"] / r["us_per_product"]
        o = by.get((r["task"], r["n"], "gaunt_unrolled"))
        if r["method"] == "sphgrid" and o is not None:
            r["speedup_vs_gaunt_unrolled"] = o["us_per_product"] / r["us_per_product"]


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.targets_only:
        args.orders = ""
    header, rows = run(args)
    if rows:
        report(header, rows, args.out, plot=not args.no_plot)
    if not args.no_targets:
        trows = kernel_targets.targets(rows, header, args, common.fresh_kernel_cache(args.keep_cache))
        kernel_targets.report(trows, args.out)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
