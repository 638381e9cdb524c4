"""The kernel-speed targets of ``bench products``: each measured in this run, with its
goal, whether it is met, and the figure this codebase had before the kernel-speed work.

Printed after the main table (``--no-targets`` skips it, ``--targets-only`` runs only
it) and written to ``DIR/targets.csv``. Measured here (float32, LLVM, the run's
thread count):

* ``forms``: the triple product integral at n = 10 on ``--target-lanes`` (2^20) lanes
  from SoA Floats, a ``TensorXf [N, 100]`` and a numpy ``[N, 100]`` float32 array
  (min of 3 calls, conversions included), and where the memory-input case's time
  goes: a kernel that only reads the 300 input columns, and the same product with
  its inputs computed inside the kernel from the lane index (no input memory);
* ``channels``: RGB lighting × per-channel BRDF lobes × one visibility as one kernel
  (:func:`mi_shprod.product_integral_channels` with ``per_channel``) against three calls;
* ``k inputs``: k = 2..8 integrals at n = 10, cost per input relative to k = 3
  (the exact grid grows with k: t = k(n - 1) + 1);
* ``first call`` at n = 32, 48, 64 on a fresh kernel cache (256 lanes);
* ``AD``: reverse mode on a fresh kernel cache (forward + backward + gradients), the
  two target cases, against the same call without AD;
* ``broadcast crossover``: ∫ L V ρ with L shared by every lane, the bilinear form
  (``method='gaunt'``, :mod:`mi_shprod.bilinear`) against SphGrid, n = 3..8, against
  the stored broadcast table;
* from the main table: % of sgemm (n >= 8), the first call at n <= 20, the measured
  Gaunt/SphGrid crossover against the stored table (:mod:`mi_shprod.crossover`).
"""
from __future__ import annotations

import numpy as np

from . import api, common, flops as F
from .products_report import measured_crossover

# the figures before the kernel-speed work (this machine kind): the "before" column
BEFORE = {
    "soa": "2.64 M/s (bench), 3.36 M/s (2^20)", "tensor": "~3.4 M/s (4.0 s / 2^22)",
    "numpy": "0.25 M/s", "sgemm": "15-19 %", "channels": "3 kernels (one per channel)",
    "crossover": "none (SphGrid only)", "first20": "1.5-2.2 s", "first64": "~56 s",
    "kin": "not measured", "ad_2_32": "447 s, 2.4 GB", "ad_3_10": "19.6 s",
}
FIRST_ORDERS = (32, 48, 64)
KS = (2, 3, 4, 5, 6, 7, 8)


def add_arguments(ap):
    ap.add_argument("--no-targets", action="store_true", help="skip the kernel-speed targets")
    ap.add_argument("--targets-only", action="store_true", help="only the kernel-speed targets")
    ap.add_argument("--target-lanes", type=int, default=1 << 20,
                    help="lanes of the input-form measurement (default 2^20)")
    ap.add_argument("--target-ad", default="2,32,64;3,10,1024",
                    help="reverse-AD cases k,n,lanes;... (default: 2,32,64;3,10,1024)")
    ap.add_argument("--target-small", action="store_true",
                    help="small sizes for the channel and k-input measurements (smoke tests)")
    ap.add_argument("--target-first-orders", default=",".join(map(str, FIRST_ORDERS)),
                    help="orders of the large-order first-call measurement (default 32,48,64)")


def measure_forms(lanes, n=10, seed=0):
    import drjit as dr
    rng = np.random.default_rng(seed)
    X = [rng.uniform(-1, 1, (lanes, n * n)).astype(np.float32) for _ in range(3)]
    soa = [common.soa(x, dr.llvm.Float) for x in X]
    ten = [dr.llvm.TensorXf(x) for x in X]
    out = {}
    calls = {"soa": common.synced(lambda: api.product_integral(*soa)),
             "tensor": common.synced(lambda: api.product_integral(*ten)),
             "numpy": lambda: api.product_integral(*X)}
    for name, fn in calls.items():
        common.progress(f"targets: n={n} integral from {name} inputs, {lanes} lanes")
        fn()                       # compile (and the first-touch of outputs)
        out[name] = lanes / common.best_time(fn) / 1e6
    cols = [c for s in soa for c in s]
    out["read_ms"] = 1e3 * common.best_time(common.synced(lambda: sum(cols[1:], cols[0])))
    out["read_gbs"] = lanes * len(cols) * 4 / out["read_ms"] * 1e-6
    U = dr.llvm.UInt32

    def computed():
        i = dr.llvm.Float(dr.arange(U, lanes))
        L = [[dr.fma(i, 1e-7 * (k + 1), -0.5 + 1e-3 * j) for k in range(n * n)] for j in range(3)]
        return api.product_integral(*L)
    fn = common.synced(computed)
    fn()
    out["computed"] = lanes / common.best_time(fn) / 1e6
    out["soa_ms"] = 1e3 * lanes / (out["soa"] * 1e6)
    out["computed_ms"] = 1e3 * lanes / (out["computed"] * 1e6)
    return out


def measure_channels(lanes=1 << 18, configs=((10, 10, 10), (12, 6, 6)), seed=1):
    """(n_V, n_rho, n_L) -> (one kernel s, three calls s)."""
    import drjit as dr
    rng = np.random.default_rng(seed)
    res = {}
    for nV, nr, nL in configs:
        V = common.soa(rng.uniform(-1, 1, (lanes, nV * nV)), dr.llvm.Float)
        rho = [common.soa(rng.uniform(0, 1, (lanes, nr * nr)), dr.llvm.Float) for _ in range(3)]
        L = rng.uniform(-1, 1, (3, nL * nL))
        one = common.synced(lambda: api.product_integral_channels(L, V, per_channel=rho))
        three = common.synced(lambda: [api.product_integral_channels(L[c:c + 1], V, rho[c])[0] for c in range(3)])
        one(), three()
        res[(nV, nr, nL)] = (common.best_time(one), common.best_time(three))
    return res


def measure_k(lanes=1 << 16, n=10, seed=2):
    """k -> (seconds per call, grid points)."""
    import drjit as dr
    rng = np.random.default_rng(seed)
    cols = [common.soa(rng.uniform(-1, 1, (lanes, n * n)), dr.llvm.Float) for _ in range(max(KS))]
    res = {}
    for k in KS:
        common.progress(f"targets: k={k} inputs of order {n}")
        fn = common.synced(lambda: api.product_integral(*cols[:k]))
        fn()
        nt, nph = api.kernel_grid([n] * k, 1)
        res[k] = (common.best_time(fn), nt * nph)
    return res


def measure_broadcast_crossover(lanes=1 << 18, orders=(3, 4, 5, 6, 7, 8), seed=5):
    """n -> (bilinear s, SphGrid s): ∫ L V ρ with L broadcast (the rendering case)."""
    import drjit as dr
    rng = np.random.default_rng(seed)
    res = {}
    for n in orders:
        common.progress(f"targets: broadcast crossover n={n}")
        V, R = (common.soa(rng.uniform(-1, 1, (lanes, n * n)), dr.llvm.Float) for _ in range(2))
        L = rng.uniform(-1, 1, n * n).astype(np.float32)
        fns = [common.synced(lambda m=m: api.product_integral(L, V, R, method=m)) for m in ("gaunt", "sphgrid")]
        for fn in fns:
            fn()
        res[n] = tuple(common.best_time(fn) for fn in fns)
    return res


def _cold(fn, cache_dir):
    common.clear_kernel_caches(cache_dir)
    t, _ = common.timed(fn)
    return t


def measure_first_calls(cache_dir, orders=FIRST_ORDERS, lanes=256, seed=3):
    import drjit as dr
    rng = np.random.default_rng(seed)
    res = {}
    for n in orders:
        X = [common.soa(rng.uniform(-1, 1, (lanes, n * n)), dr.llvm.Float) for _ in range(3)]
        for task, fn in (("TPI", lambda: api.product_integral(*X)), ("TP", lambda: api.product(X[0], X[1], p=n))):
            common.progress(f"targets: first call {task} n={n} (fresh kernel cache)")
            res[(task, n)] = _cold(common.synced(fn), cache_dir)
    return res


def measure_ad(cache_dir, cases=((2, 32, 64), (3, 10, 1024)), seed=4):
    """(k, n, lanes) -> (cold reverse-mode s, cold forward-only s)."""
    import drjit as dr
    rng = np.random.default_rng(seed)
    Fad = dr.llvm.ad.Float
    res = {}
    for k, n, lanes in cases:
        X = [rng.uniform(-1, 1, (lanes, n * n)).astype(np.float32) for _ in range(k)]

        def rev():
            cols = [[Fad(np.ascontiguousarray(x[:, c])) for c in range(n * n)] for x in X]
            dr.enable_grad(cols)
            I = api.product_integral(*cols)
            dr.backward(dr.sum(I))
            g = [dr.grad(v) for c in cols for v in c]
            common.jit_sync(g)
            return g

        def fwd():
            cols = [[dr.llvm.Float(np.ascontiguousarray(x[:, c])) for c in range(n * n)] for x in X]
            return common.jit_sync(api.product_integral(*cols))
        common.progress(f"targets: reverse-mode AD k={k} n={n} {lanes} lanes (fresh kernel cache)")
        res[(k, n, lanes)] = (_cold(rev, cache_dir), _cold(fwd, cache_dir))
    return res


def _row(target, measured, goal, met, before, note=""):
    return dict(target=target, measured=measured, goal=goal,
                met="met" if met is True else ("not met" if met is False else str(met)), before=before, note=note)


def targets(rows, header, args, cache_dir):
    """Measure and return the target rows (see the module docstring)."""
    import drjit as dr
    out = []
    f = measure_forms(int(args.target_lanes))
    L = int(args.target_lanes)
    out.append(_row(f"TPI n=10 SoA, {L} lanes", f"{f['soa']:.2f} M/s", ">= 4 M/s", f["soa"] >= 4, BEFORE["soa"]))
    out.append(_row(f"TPI n=10 TensorXf [N,100], {L} lanes", f"{f['tensor']:.2f} M/s", ">= 4 M/s",
                    f["tensor"] >= 4, BEFORE["tensor"]))
    out.append(_row(f"TPI n=10 numpy float32 [N,100], {L} lanes", f"{f['numpy']:.2f} M/s", ">= 2 M/s",
                    f["numpy"] >= 2, BEFORE["numpy"]))
    out.append(_row("where the SoA time goes", f"{f['soa_ms']:.0f} ms: reading the 300 columns alone "
                    f"{f['read_ms']:.0f} ms ({f['read_gbs']:.1f} GB/s); inputs computed in the kernel "
                    f"{f['computed_ms']:.0f} ms ({f['computed']:.2f} M/s)", "(analysis)", "-", "18 M/s (lazy)"))
    tpi = [r for r in rows if r["method"] == "sphgrid" and r["n"] >= 8]
    if tpi:
        lo, hi = min(r["pct_sgemm"] for r in tpi), max(r["pct_sgemm"] for r in tpi)
        out.append(_row("SphGrid % of sgemm, n >= 8 (TP and TPI)", f"{lo:.1f}-{hi:.1f} %", ">= 30 %",
                        lo >= 30, BEFORE["sgemm"]))
    else:
        flops = F.sphgrid_flops([10] * 3, 1)
        pct = 100 * flops * f["soa"] * 1e6 / 1e9 / common.sgemm_gflops(header["threads"])
        out.append(_row("SphGrid % of sgemm, TPI n=10 SoA", f"{pct:.1f} %", ">= 30 %", pct >= 30, BEFORE["sgemm"]))
    small = bool(getattr(args, "target_small", False))
    ch = measure_channels(lanes=1024 if small else 1 << 18)
    out.append(_row("RGB x per-channel lobes x one visibility", "; ".join(
        f"n={k[0]}/{k[1]}/{k[2]}: one kernel {a * 1e3:.0f} ms vs 3 calls {b * 1e3:.0f} ms ({b / a:.2f}x)"
        for k, (a, b) in ch.items()), "one visibility analysis", all(b > a for a, b in ch.values()),
        BEFORE["channels"]))
    cx = measured_crossover(rows) if rows else None
    from ..crossover import GAUNT_MAX_ORDER
    out.append(_row("method='auto' crossover (Gaunt up to n)",
                    f"measured {cx}, stored {GAUNT_MAX_ORDER['llvm']}" if cx is not None else
                    f"stored {GAUNT_MAX_ORDER['llvm']} (run the main table to measure)",
                    "stored table = measured", (cx == GAUNT_MAX_ORDER["llvm"]) if cx is not None else "-",
                    BEFORE["crossover"]))
    from ..crossover import GAUNT_BCAST_MAX_ORDER
    bx = measure_broadcast_crossover(lanes=4096, orders=(3, 4)) if small else measure_broadcast_crossover()
    cross = 0
    for n in sorted(bx):
        if bx[n][0] >= bx[n][1]:
            break
        cross = n
    out.append(_row("method='auto' with broadcast lighting (bilinear up to n)",
                    f"measured {cross}, stored {GAUNT_BCAST_MAX_ORDER['llvm']}", "stored table = measured",
                    cross == GAUNT_BCAST_MAX_ORDER["llvm"], "lane-wise Gaunt up to 5",
                    "us/product*core bilinear / SphGrid: " + ", ".join(
                        f"n={n}: {a / L_ * 1e6 * header['threads']:.3g} / {b / L_ * 1e6 * header['threads']:.3g}"
                        for n, (a, b) in bx.items() for L_ in [4096 if small else 1 << 18])))
    first = [r for r in rows if r["method"] == "sphgrid" and r["n"] <= 20]
    if first:
        worst = max(first, key=lambda r: r["first_call_s"])
        out.append(_row("first call, n <= 20", f"max {worst['first_call_s']:.2f} s ({worst['task']} n={worst['n']})",
                        "< 2 s", worst["first_call_s"] < 2, BEFORE["first20"]))
    orders = [int(x) for x in str(args.target_first_orders).split(",") if x.strip()]
    fc = measure_first_calls(cache_dir, orders)
    for n in orders:
        a, b = fc[("TPI", n)], fc[("TP", n)]
        goal = "< 10 s" if n == 64 else "(info)"
        out.append(_row(f"first call, n = {n}", f"TPI {a:.1f} s, TP {b:.1f} s", goal,
                        (max(a, b) < 10) if n == 64 else "-", BEFORE["first64"] if n == 64 else "-"))
    ks = measure_k(lanes=256 if small else 1 << 16)
    t3, g3 = ks[3]
    worst = max(ks[k][0] / k / (t3 / 3) for k in KS)
    out.append(_row("k = 2..8 inputs at n = 10: cost per input vs k = 3", ", ".join(
        f"k={k}: {ks[k][0] / k / (t3 / 3):.2f}x" for k in KS), "<= 2x", worst <= 2, BEFORE["kin"],
        "per input and grid point: " + ", ".join(f"k={k}: {ks[k][0] / k / ks[k][1] / (t3 / 3 / g3):.2f}x"
                                                 for k in KS)))
    cases = [tuple(int(v) for v in c.split(",")) for c in str(args.target_ad).split(";") if c.strip()]
    ad = measure_ad(cache_dir, cases)
    for (k, n, lanes), (a, b) in ad.items():
        key = {(2, 32): "ad_2_32", (3, 10): "ad_3_10"}.get((k, n))
        out.append(_row(f"reverse AD cold, k={k} n={n} float32 {lanes} lanes",
                        f"{a:.3g} s (without AD {b:.3g} s)", "seconds (<= 5x without AD)", a <= 5 * b,
                        BEFORE.get(key, "-")))
    cuda = bool(dr.has_backend(dr.JitBackend.CUDA))
    out.append(_row("CUDA backend", "run `python -m mi_shprod.bench cuda-check`" if cuda else "no GPU here",
                    "same kernels trace on cuda_*", "-" if not cuda else "see cuda-check", "-"))
    return out


COLS = [("target", "target", None), ("measured", "measured", None), ("goal", "goal", None),
        ("met", "met", None), ("before", "before", None)]


def report(trows, out_dir, file=None):
    import os
    print("\n# kernel-speed targets, measured in this run", file=file)
    common.print_table(trows, COLS, file=file)
    for r in trows:
        if r["note"]:
            print(f"  {r['target']}: {r['note']}", file=file)
    path = os.path.join(out_dir, "targets.csv")
    common.write_csv(path, trows, ["target", "measured", "goal", "met", "before", "note"])
    print(f"# wrote {path}", file=file)
    return path
