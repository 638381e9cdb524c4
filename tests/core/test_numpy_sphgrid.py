"""The numpy/BLAS SphGrid implementation against the float64 SphGrid reference
(:class:`mi_shprod.quadrature.SphGrid`) and the Dr.Jit kernel (:func:`mi_shprod.product`)."""
import math

import numpy as np
import pytest

import mi_shprod
from mi_shprod.quadrature import SphGrid
from mi_shprod.baselines.numpy_sphgrid import np_product, np_product_integral, np_flops, default_chunk
from mi_shprod.resolution import exact_resolution, full_order, grid_shape
from mi_shprod.sh import relative_error as _rel

ORDERS = (3, 5, 9)
N = 37


def _inputs(orders, n=N, seed=0, dtype=np.float64):
    rng = np.random.default_rng(seed)
    return [rng.uniform(-1, 1, (n, k * k)).astype(dtype) for k in orders]


def _reference(fs, p, t):
    g = SphGrid(*grid_shape(t)) if not isinstance(t, tuple) else SphGrid(*t)
    G = np.ones((fs[0].shape[0],) + g.shape)
    for f in fs:
        G = G * g.forward(np.asarray(f, np.float64))
    return g.inverse(G, p, exact=False)   # the approximate-grid reference


P_VALUES = (1, max(ORDERS), full_order(ORDERS))


@pytest.mark.parametrize("p", P_VALUES)
def test_reference_float64(p):
    fs = _inputs(ORDERS)
    t = exact_resolution(ORDERS, p)
    out = np_product(*fs, p=p)
    assert out.dtype == np.float64 and out.shape == (N, p * p)
    assert _rel(out, _reference(fs, p, t)) <= 1e-12


@pytest.mark.parametrize("p", P_VALUES)
def test_reference_float32(p):
    fs = _inputs(ORDERS, dtype=np.float32)
    out = np_product(*fs, p=p)
    assert out.dtype == np.float32
    assert _rel(out, _reference(fs, p, exact_resolution(ORDERS, p))) <= 1e-5


@pytest.mark.parametrize("t", [12, (5, 11)])
def test_approximate_t(t):
    """An approximate grid: same discrete sums as the reference on that grid."""
    fs = _inputs(ORDERS, seed=1)
    p = 9
    ref = _reference(fs, p, t)
    assert _rel(np_product(*fs, p=p, t=t), ref) <= 1e-12
    exact = _reference(fs, p, exact_resolution(ORDERS, p))
    assert _rel(ref, exact) > 1e-3   # really approximate


def test_chunks_threads_broadcast():
    fs = _inputs((4, 6), n=101, seed=2)
    ref = np_product(*fs, p=6)
    assert np.array_equal(np_product(*fs, p=6, chunk=101), ref)
    for kw in (dict(chunk=7), dict(chunk=10, threads=2), dict(max_bytes=1)):
        assert _rel(np_product(*fs, p=6, **kw), ref) <= 1e-14
    # a single vector broadcasts to every lane
    v = fs[1][3]
    out = np_product(fs[0], v, p=6)
    assert _rel(out, np_product(fs[0], np.broadcast_to(v, fs[1].shape), p=6)) <= 1e-14
    assert default_chunk((20, 20), 20, 29, 58, 4) >= 64


def test_integral():
    fs = _inputs(ORDERS, seed=3)
    t = exact_resolution(ORDERS, 1)
    ref = _reference(fs, 1, t)[:, 0] * 2 * math.sqrt(math.pi)
    out = np_product_integral(*fs)
    assert out.shape == (N,)
    assert _rel(out, ref) <= 1e-12
    # ∫ F dΩ = 2√π f_0 for one input
    f = fs[2]
    assert np.allclose(np_product_integral(f), 2 * math.sqrt(math.pi) * f[:, 0], rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("p", P_VALUES)
def test_against_drjit_product(p):
    fs = _inputs(ORDERS, seed=4)
    ref = mi_shprod.product(*fs, p=p)
    assert _rel(np_product(*fs, p=p), ref) <= 1e-12
    fs32 = [f.astype(np.float32) for f in fs]
    ref32 = mi_shprod.product(*fs32, p=p)
    assert ref32.dtype == np.float32
    assert _rel(np_product(*fs32, p=p), np.asarray(ref, np.float64)) <= 1e-5
    assert _rel(ref32, np.asarray(ref, np.float64)) <= 1e-5


def test_against_drjit_integral_approx():
    fs = _inputs(ORDERS, seed=5)
    t = 11
    ref = mi_shprod.product_integral(*fs, t=t)
    assert _rel(np_product_integral(*fs, t=t), ref) <= 1e-12


def test_errors_and_flops():
    fs = _inputs((3, 4))
    with pytest.raises(ValueError):
        np_product(fs[0], fs[1][:5], p=3)
    with pytest.raises(ValueError):
        np_product(*fs, p=7)           # p > n_G = 6
    with pytest.raises(ValueError):
        np_product(np.zeros((3, 5)), p=1)
    nt, nph = grid_shape(exact_resolution((3, 4), 4))
    f = np_flops((3, 4), 4)
    assert f == (2 * nt * (9 + 16) + 2 * nph * nt * (5 + 7) + nt * nph
                 + 2 * 7 * nt * nph + 2 * nt * 16)


# ----------------------------------------------------------------------------- benchmark helpers

def test_sphgrid_flops_matches_kernel_ir():
    """The analytic flop count replays the kernel's loop body exactly (LLVM IR count)."""
    import drjit as dr
    from mi_shprod.bench.flops import ir_flops, sphgrid_flops
    from mi_shprod.product import kernel_grid
    rng = np.random.default_rng(6)
    for orders, p in (((3, 5, 9), 9), ((4, 4, 4), 1)):
        ins = [[dr.llvm.Float(rng.uniform(-1, 1, 32).astype(np.float32)) for _ in range(n * n)]
               for n in orders]
        dr.eval(ins)
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
            out = mi_shprod.product(*ins, p=p) if p > 1 else mi_shprod.product_integral(*ins)
            dr.eval(out)
            hist = dr.kernel_history([dr.KernelType.JIT])
        irs = [h["ir"] if isinstance(h["ir"], str) else h["ir"].read() for h in hist]
        body = max(ir_flops(ir)[0] for ir in irs)
        nt, _ = kernel_grid(orders, p, None)
        assert body * ((nt + 1) // 2) == sphgrid_flops(orders, p)


def test_bench_products_smoke(tmp_path):
    import csv
    import drjit as dr
    from mi_shprod.bench import products
    from mi_shprod.bench.__main__ import main as dispatch
    assert dispatch([]) == 2 and dispatch(["--help"]) == 0 and dispatch(["nope"]) == 2
    threads = dr.thread_count()
    try:
        rc = products.main(["--lanes", "300", "--orders", "3", "--repeat", "1", "--threads", "1",
                            "--pilot-lanes", "128", "--sgemm-size", "256", "--out", str(tmp_path), "--no-targets"])
    finally:
        dr.set_thread_count(threads)
    assert rc == 0
    rows = list(csv.DictReader(open(tmp_path / "products.csv")))
    assert {(r["task"], r["method"]) for r in rows} == {
        ("TP", "sphgrid"), ("TP", "gaunt"), ("TP", "numpy"),
        ("TPI", "sphgrid"), ("TPI", "gaunt"), ("TPI", "recursive"), ("TPI", "numpy")}
    assert all(float(r["rel_err"]) < 1e-5 for r in rows)
    sph = [r for r in rows if r["method"] == "sphgrid"]
    # the IR count adds the few ops outside the row loop
    assert all(0 <= int(r["flops_ir"]) - int(r["flops_per_product"]) <= 4 for r in sph)
    assert (tmp_path / "products.png").stat().st_size > 0


def test_bench_products_targets_smoke(tmp_path):
    """--targets-only: one row per target, and 'met' agrees with the measured figure."""
    import csv
    import re
    import drjit as dr
    from mi_shprod.bench import products
    threads = dr.thread_count()
    try:
        rc = products.main(["--targets-only", "--threads", "1", "--target-lanes", "2048", "--target-small",
                            "--target-first-orders", "4", "--target-ad", "2,4,16", "--sgemm-size", "256",
                            "--out", str(tmp_path)])
    finally:
        dr.set_thread_count(threads)
    assert rc == 0
    rows = list(csv.DictReader(open(tmp_path / "targets.csv")))
    by = {r["target"]: r for r in rows}
    assert len(rows) == len(by) >= 10
    assert all(r["met"] in ("met", "not met", "-") for r in rows)
    for r in rows:
        m = re.fullmatch(r"([0-9.]+) M/s", r["measured"])
        if m:   # the throughput rows: met iff measured >= goal
            goal = float(re.search(r"[0-9.]+", r["goal"]).group())
            assert (r["met"] == "met") == (float(m.group(1)) >= goal), r
    ad = next(r for r in rows if r["target"].startswith("reverse AD"))
    a, b = map(float, re.findall(r"([0-9.]+(?:e[-+]?[0-9]+)?) s", ad["measured"]))
    assert (ad["met"] == "met") == (a <= 5 * b)
