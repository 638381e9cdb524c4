r"""cuda-check: the core exactness cases and a small product benchmark on the CUDA backend.

``python -m mi_shprod.bench cuda-check [--out FILE]``

Where ``dr.has_backend(dr.JitBackend.CUDA)`` is False (no GPU or no driver) it
prints a clear message and exits 0: nothing is written.

On a GPU it runs, and writes as JSON to ``--out`` (default
``out/bench/cuda_check.json``) and prints:

1. **exactness**: the core tests' exact cases on CUDA Float32 and Float64 against
   the float64 numpy :class:`mi_shprod.SphGrid` reference (L2 error, max
   over the lanes, relative to the RMS norm of the reference over the lanes;
   pass: < 1e-5 in float32, < 1e-11 in float64):
   round trip, truncated triple product, triple product integral, full-order
   product, the generalized products (4, 6, 8) -> 4 and (3, 5, 9) -> 9, a
   5-fold product, a broadcast (numpy vector) input, an explicit (N_theta,
   N_phi) grid, TensorXf inputs, the Gaunt baselines
   (:func:`~mi_shprod.baselines.gaunt_product`,
   :func:`~mi_shprod.baselines.gaunt_triple_integral`) beside them, the bilinear
   form of a broadcast input (:mod:`mi_shprod.bilinear`) and a reverse-mode gradient
   through the custom op (:mod:`mi_shprod.kernel_ad`).
2. **benchmark**: n = 5, 10, 15, 20; the truncated triple product (k = 2,
   p = n) and the triple product integral (k = 3, p = 1) at the exact grid
   t = 3n - 2, ``--lanes`` (2^20) float32 lanes (SoA): first call (trace +
   compile) and steady state (min of ``--repeat`` calls, each with
   ``dr.eval`` + ``dr.sync_thread``): µs per call, ns per product, products/s.
3. **render**: :func:`render_check` -- a hook for one render on CUDA (to be
   filled in by the integrator's author; returns None for now).

``--llvm`` runs the same script on the LLVM backend (for testing the script
on a machine without a GPU; fewer lanes recommended, e.g. ``--lanes 65536``).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time

import numpy as np

from . import api, common

TOL32 = 1e-5
TOL64 = 1e-11
CHECK_LANES = 64


def build_parser(prog="python -m mi_shprod.bench cuda-check"):
    ap = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=os.path.join("out", "bench", "cuda_check.json"), help="JSON results file")
    ap.add_argument("--lanes", type=int, default=1 << 20, help="lanes of the benchmark (default 2^20)")
    ap.add_argument("--orders", default="5,10,15,20", help="benchmark orders")
    ap.add_argument("--repeat", type=int, default=5, help="steady-state repeats (min is reported)")
    ap.add_argument("--llvm", action="store_true", help="run on the LLVM backend instead (script testing)")
    ap.add_argument("--skip-bench", action="store_true", help="exactness checks only")
    return ap


# ----------------------------------------------------------------------------- hook

def render_check(out):
    """HOOK (to be implemented by the integrator's author): one render on the CUDA
    backend. ``out`` is the results dict being assembled (read-only use
    suggested). Return a JSON-serializable dict (e.g. scene, spp, seconds,
    image error vs the LLVM render) or None when there is nothing to report.
    """
    return None


# ----------------------------------------------------------------------------- helpers

def _gpu_name():
    try:
        r = subprocess.run(["nvidia-smi", "--query-gpu=name,driver_version,memory.total",
                            "--format=csv,noheader"], capture_output=True, text=True, timeout=20)
        if r.returncode == 0 and r.stdout.strip():
            return r.stdout.strip().splitlines()[0]
    except (OSError, subprocess.SubprocessError):
        pass
    return "unknown (nvidia-smi not available)"


def _reference(xs, p, t=None):
    """float64 numpy SphGrid product of numpy inputs [N, n_i²] (or [n²] vectors)."""
    orders = [int(round(math.sqrt(np.asarray(x).shape[-1]))) for x in xs]
    nt, nph = api.kernel_grid(orders, p, t)
    g = api.SphGrid(nt, nph)
    N = max(np.atleast_2d(x).shape[0] for x in xs)
    G = np.ones((N, nt, nph))
    for x in xs:
        G = G * g.forward(np.atleast_2d(np.asarray(x, np.float64)))
    return g.inverse(G, p)


def _rel_max(g, ref):
    """max over lanes of |g - ref| / RMS over lanes of |ref| (a lane whose integral
    cancels to ~0 would make a per-lane relative error meaningless in float32)."""
    g = np.asarray(g, np.float64).reshape(ref.shape[0], -1)
    ref = np.asarray(ref, np.float64).reshape(ref.shape[0], -1)
    den = max(float(np.sqrt(np.mean(np.sum(ref * ref, axis=1)))), 1e-300)
    return float(np.max(api.relative_error(g, ref, axis=1, scale=den)))


# ----------------------------------------------------------------------------- exactness

def exactness(mod, log):
    """List of result dicts for every case x precision."""
    import drjit as dr
    product, product_integral = api.product, api.product_integral
    gaunt_product, gaunt_triple_integral = api.baselines.gaunt_product, api.baselines.gaunt_triple_integral
    rng = np.random.default_rng(2024)
    N = CHECK_LANES
    SQ = 2.0 * math.sqrt(math.pi)
    U = lambda n: rng.uniform(-1, 1, (N, n * n))  # noqa: E731
    cases = []

    def add(name, xs, p, t=None, kind="product"):
        cases.append((name, xs, p, t, kind))

    add("roundtrip n=8 (k=1, p=8)", [U(8)], 8)
    add("TP n=5 (k=2, p=5, t=13)", [U(5), U(5)], 5)
    add("TP n=10 (k=2, p=10, t=28)", [U(10), U(10)], 10)
    add("TPI n=5 (k=3, p=1)", [U(5), U(5), U(5)], 1, kind="integral")
    add("TPI n=10 (k=3, p=1)", [U(10), U(10), U(10)], 1, kind="integral")
    add("full order n=6 (k=2, p=11)", [U(6), U(6)], 11)
    add("generalized (4,6,8) -> p=4", [U(4), U(6), U(8)], 4)
    add("generalized (3,5,9) -> p=9", [U(3), U(5), U(9)], 9)
    add("5-fold n=4 (p=4)", [U(4) for _ in range(5)], 4)
    add("broadcast vector x lanes (n=6, p=6)", [rng.uniform(-1, 1, 36), U(6)], 6)
    add("explicit grid (n_theta, n_phi) = (12, 26), n=6, p=6", [U(6), U(6)], 6, (12, 26))
    add("TensorXf inputs n=5 (p=5)", [U(5), U(5)], 5, None, "tensor")
    add("gaunt_product n=5 (p=5) vs SphGrid ref", [U(5), U(5)], 5, None, "gaunt")
    add("gaunt_triple_integral n=5 vs SphGrid ref", [U(5), U(5), U(5)], 1, None, "gaunt_tpi")
    add("bilinear form: broadcast light x 2 lanes, n=5 (method='gaunt')",
        [rng.uniform(-1, 1, 25), U(5), U(4)], 1, None, "bilinear")
    add("reverse AD: d/df1 of TPI (6,5,4) = A_6[F2 F3] (custom op)", [U(6), U(5), U(4)], 1, None, "ad")

    out = []
    for double in (False, True):
        Float = mod.Float64 if double else mod.Float
        tol = TOL64 if double else TOL32
        prec = "float64" if double else "float32"
        for name, xs, p, t, kind in cases:
            # the AD case's reference: the gradient, the others' product at input 0's order
            ref = _reference(xs[1:], 6) if kind == "ad" else _reference(xs, p, t)
            t0 = time.perf_counter()
            try:
                lane_in = [x if x.ndim == 1 else common.soa(x, Float) for x in xs]
                if kind == "product":
                    got = common.cols_to_numpy(product(*lane_in, p=p, t=t))
                    if got.shape[0] == 1 and ref.shape[0] > 1:
                        got = np.broadcast_to(got, ref.shape)
                elif kind == "integral":
                    got = np.asarray(product_integral(*lane_in, t=t), np.float64).reshape(-1, 1) / SQ
                elif kind == "tensor":
                    T = dr.tensor_t(Float)
                    dt = np.float64 if double else np.float32
                    ts_ = [T(np.ascontiguousarray(x, dtype=dt)) for x in xs]
                    got = np.asarray(product(*ts_, p=p, t=t), np.float64)
                elif kind == "gaunt":
                    got = common.cols_to_numpy(gaunt_product(*lane_in, p))
                elif kind == "bilinear":
                    v = product_integral(*lane_in, method="gaunt")
                    got = np.asarray(v, np.float64).reshape(-1, 1) / SQ
                elif kind == "ad":
                    Fad = (mod.ad.Float64 if double else mod.ad.Float)
                    cols = [common.soa(x, Fad) for x in xs]
                    dr.enable_grad(cols[0])
                    dr.backward(dr.sum(product_integral(*cols)))
                    got = common.cols_to_numpy([dr.grad(v) for v in cols[0]])
                elif kind == "gaunt_tpi":
                    v = gaunt_triple_integral(*lane_in)
                    dr.eval(v)
                    got = np.asarray(v, np.float64).reshape(-1, 1) / SQ
                else:  # pragma: no cover
                    raise ValueError(kind)
                err = _rel_max(got, ref)
                ok = bool(err < tol)
                msg = None
            except Exception as e:  # report, do not abort the whole check
                err, ok, msg = None, False, f"{type(e).__name__}: {e}"
            r = dict(case=name, precision=prec, lanes=N, max_rel_err=err, tol=tol, passed=ok,
                     seconds=round(time.perf_counter() - t0, 3))
            if msg:
                r["error"] = msg
            out.append(r)
            log(f"  exactness {prec} {name}: " + (f"max rel err {err:.2e} " if err is not None else "")
                + ("PASS" if ok else "FAIL") + (f" ({msg})" if msg else ""))
    return out


# ----------------------------------------------------------------------------- benchmark

def _call(task, ins, p, t):
    """One evaluated product call (the timed unit)."""
    import drjit as dr
    return common.jit_sync(api.product(*ins, p=p, t=t) if task == "TP" else [api.product_integral(*ins, t=t)])


def benchmark(mod, lanes, orders, repeat, log):
    import drjit as dr
    Float = mod.Float
    rows = []
    rng = np.random.default_rng(7)
    for n in orders:
        for task, k, p in (("TP", 2, n), ("TPI", 3, 1)):
            t = 3 * n - 2
            # inputs: random on the device (uniform in [-1, 1]); the values do not affect the time
            ins = []
            for _ in range(k):
                seed = int(rng.integers(1 << 30))
                cols = [dr.rng(seed=seed + 7919 * c).random(Float, lanes) * 2.0 - 1.0 for c in range(n * n)]
                dr.eval(cols)
                ins.append(cols)
            dr.sync_thread()
            first, _ = common.timed(lambda: _call(task, ins, p, t))
            best = common.best_time(lambda: _call(task, ins, p, t), repeat)
            r = dict(task=task, k=k, n=n, p=p, t=t, lanes=lanes, first_call_s=round(first, 4),
                     steady_s=best, us_per_call=best * 1e6, ns_per_product=best / lanes * 1e9,
                     products_per_s=lanes / best)
            rows.append(r)
            log(f"  bench {task} n={n}: first call {first:.2f} s, steady {best * 1e3:.3f} ms/call = "
                f"{r['ns_per_product']:.2f} ns/product, {r['products_per_s']:.3g} products/s")
            ins = None   # free the inputs before the next case allocates its own
    return rows


# ----------------------------------------------------------------------------- main

def _print_tables(res):
    print(f"# cuda-check on {res['device']} (backend {res['backend']}); Dr.Jit {res['drjit']}")
    print("\n## exactness (max over %d lanes of the L2 error / RMS reference norm, vs the float64 numpy SphGrid)"
          % CHECK_LANES)
    w = max(len(r["case"]) for r in res["exactness"])
    print(f"{'case'.ljust(w)}  precision  max rel err  tol      result")
    for r in res["exactness"]:
        e = f"{r['max_rel_err']:.2e}" if r["max_rel_err"] is not None else "-"
        print(f"{r['case'].ljust(w)}  {r['precision']:9s}  {e:11s}  {r['tol']:.0e}  "
              f"{'PASS' if r['passed'] else 'FAIL ' + r.get('error', '')}")
    if res.get("benchmark"):
        print(f"\n## product benchmark (float32 SoA, exact grid t = 3n-2, {res['benchmark'][0]['lanes']} lanes; "
              "steady = min of repeats incl. eval + sync)")
        print("task  n   p   t   first call s  steady ms/call  ns/product  products/s")
        for r in res["benchmark"]:
            print(f"{r['task']:4s}  {r['n']:2d}  {r['p']:2d}  {r['t']:2d}  {r['first_call_s']:12.3f}  "
                  f"{r['steady_s'] * 1e3:14.3f}  {r['ns_per_product']:10.3f}  {r['products_per_s']:10.3g}")
    print(f"\n## render: {json.dumps(res.get('render'))}")
    print(f"# all exactness checks passed: {res['all_passed']}")


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    import drjit as dr
    if args.llvm:
        backend = dr.JitBackend.LLVM
        mod = dr.llvm
    else:
        try:
            has = bool(dr.has_backend(dr.JitBackend.CUDA))
        except Exception:  # pragma: no cover
            has = False
        if not has:
            print("cuda-check: no CUDA backend on this machine (dr.has_backend(dr.JitBackend.CUDA) is False: "
                  "no NVIDIA GPU or driver found). Nothing was run and nothing was written; run this on a GPU "
                  "machine. (--llvm runs the same checks on the CPU, for testing the script.)")
            return 0
        backend = dr.JitBackend.CUDA
        mod = dr.cuda
    log = common.progress
    res = dict(backend=str(backend).split(".")[-1], drjit=dr.__version__,
               device=_gpu_name() if backend == dr.JitBackend.CUDA else f"CPU {common.cpu_model()} "
               f"({os.cpu_count()} cores, shared with other jobs)",
               host=platform.node(), python=platform.python_version(), time=time.strftime("%Y-%m-%d %H:%M:%S"),
               tolerances=dict(float32=TOL32, float64=TOL64))
    t0 = time.perf_counter()
    res["exactness"] = exactness(mod, log)
    res["all_passed"] = all(r["passed"] for r in res["exactness"])
    if not args.skip_bench:
        res["benchmark"] = benchmark(mod, args.lanes, [int(x) for x in args.orders.split(",") if x.strip()],
                                     args.repeat, log)
    try:
        res["render"] = render_check(res)
    except Exception as e:  # the hook must not lose the other results
        res["render"] = dict(error=f"{type(e).__name__}: {e}")
    res["elapsed_s"] = round(time.perf_counter() - t0, 1)
    _print_tables(res)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(res, f, indent=2)
    print(f"# wrote {args.out}")
    return 0 if res["all_passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
