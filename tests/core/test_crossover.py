"""method='auto': the measured crossover table picks Gaunt for small-order triple
integrals and SphGrid elsewhere; both paths give the same (exact) result."""
import numpy as np
import pytest

import mi_shprod  # noqa: F401
from mi_shprod import crossover as CO
from mi_shprod import product_integral
from mi_shprod.baselines import recursive as RC


def test_auto_follows_the_table_and_matches_sphgrid(monkeypatch):
    rng = np.random.default_rng(0)
    calls = []
    orig = RC.gaunt_triple_integral
    monkeypatch.setattr(RC, "gaunt_triple_integral", lambda *a, **k: calls.append(1) or orig(*a, **k))
    for n in (2, CO.GAUNT_MAX_ORDER["llvm"], CO.GAUNT_MAX_ORDER["llvm"] + 1, 8):
        a, b, c = (rng.standard_normal((64, n * n)) for _ in range(3))
        calls.clear()
        auto = product_integral(a, b, c, method="auto")
        assert bool(calls) == (n <= CO.GAUNT_MAX_ORDER["llvm"]), n
        # independent reference: the dense Gaunt tensor contracted in float64
        from mi_shprod.baselines.gaunt import gaunt_tensor
        G = gaunt_tensor(n, n, n).dense()
        ref = np.einsum("ijk,ni,nj,nk->n", G, a, b, c)
        np.testing.assert_allclose(auto, ref, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(product_integral(a, b, c), ref, rtol=1e-10, atol=1e-10)
    # float32 in, float32 out on both paths
    a32 = rng.standard_normal((8, 9)).astype(np.float32)
    assert product_integral(a32, a32, a32, method="auto").dtype == np.float32
    # four inputs or an approximate grid: SphGrid
    assert CO.auto_method([3, 3, 3, 3]) == "sphgrid" and CO.auto_method([3, 3, 3], t=5) == "sphgrid"
    assert CO.auto_method([3, 3, 3], backend="cuda") == "sphgrid"


def test_bad_method_names_the_argument():
    a = np.ones(4)
    with pytest.raises(ValueError, match="method: must be one of sphgrid, gaunt, auto"):
        product_integral(a, a, a, method="fast")
    with pytest.raises(ValueError, match="'gaunt' is the triple product integral"):
        product_integral(a, a, a, a, method="gaunt")


def test_the_benchmark_reads_the_crossover_from_its_rows():
    from mi_shprod.bench.products_report import measured_crossover
    rows = [dict(task="TPI", n=n, method=m, us_per_product_core=us)
            for n, m, us in [(3, "sphgrid", 0.03), (3, "gaunt", 0.01), (5, "sphgrid", 0.14), (5, "gaunt", 0.09),
                             (6, "sphgrid", 0.17), (6, "gaunt", 0.24), (8, "sphgrid", 0.45), (8, "gaunt", 0.2)]]
    assert measured_crossover(rows) == 5        # stops at the first order SphGrid wins
    assert measured_crossover([r for r in rows if r["method"] == "sphgrid"]) is None


def test_per_channel_inputs_share_one_kernel_and_match_an_independent_reference():
    """product_integral_channels(L, V, per_channel=[ρ_c]) = ∫ L_c V ρ_c per channel:
    checked against the dense Gaunt tensor (float64), with channel inputs of
    different orders, and its numpy fallback."""
    import drjit as dr
    import drjit.llvm as J
    from mi_shprod import product_integral_channels
    from mi_shprod.baselines.gaunt import gaunt_tensor
    rng = np.random.default_rng(3)
    N, nV, nL = 256, 4, 3
    V = rng.standard_normal((N, nV * nV))
    rho = [rng.standard_normal((N, n * n)) for n in (4, 3, 2)]
    Lc = rng.standard_normal((3, nL * nL))
    out = product_integral_channels(Lc, [J.Float64(np.ascontiguousarray(V[:, i])) for i in range(nV * nV)],
                                    per_channel=[[J.Float64(np.ascontiguousarray(r[:, i])) for i in range(r.shape[1])]
                                                 for r in rho])
    dr.eval(out)
    for c, r in enumerate(rho):
        n = int(round(np.sqrt(r.shape[1])))
        G = gaunt_tensor(nL, nV, n).dense()
        ref = np.einsum("ijk,i,nj,nk->n", G, Lc[c], V, r)
        np.testing.assert_allclose(np.asarray(out[c]), ref, rtol=1e-10, atol=1e-10)
    host = product_integral_channels(Lc, V, per_channel=rho)       # numpy: per channel
    for c in range(3):
        np.testing.assert_allclose(host[c], np.asarray(out[c]), rtol=1e-10, atol=1e-10)
    with pytest.raises(ValueError, match="per_channel: needs one input per row of channels"):
        product_integral_channels(Lc, V, per_channel=rho[:2])
