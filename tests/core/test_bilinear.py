"""One broadcast input (lighting): method='gaunt' / 'auto' compute ∫ B F G as the bilinear
form fᵀ M_b g (mi_shprod.bilinear), checked against the scipy quadrature reference in
every input form, under extreme ranges, with gradients, and for kernel reuse."""
import math

import numpy as np
import pytest

import drjit as dr
import mi_shprod as ms
from mi_shprod import bilinear as BL
from mi_shprod import crossover as CO
from mi_shprod.sh import relative_error as rel
from conftest import BACKENDS, _float_t
from reference import product_reference

RNG = np.random.default_rng(77)
N = 6
SQ4PI = 2.0 * math.sqrt(math.pi)


def soa(f, Float):
    return [Float(np.ascontiguousarray(f[:, k])) for k in range(f.shape[1])]


def _ref(b, f, g):
    return product_reference([np.broadcast_to(b, (f.shape[0], b.size)), f, g], 1)[0][:, 0] * SQ4PI


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("orders", [(3, 3, 3), (2, 4, 3), (5, 1, 4), (6, 6, 6), (4, 2, 2)])
def test_bilinear_matches_the_reference_in_every_form(backend, orders, monkeypatch):
    nb, nf, ng = orders
    b = RNG.uniform(-1, 1, nb * nb)
    f, g = RNG.uniform(-1, 1, (N, nf * nf)), RNG.uniform(-1, 1, (N, ng * ng))
    ref = _ref(b, f, g)
    calls = []
    orig = BL.bilinear_integral
    monkeypatch.setattr(BL, "bilinear_integral", lambda *a, **k: calls.append(1) or orig(*a, **k))
    Float = _float_t(backend, double=True)
    Tensor = dr.tensor_t(Float)
    out = ms.product_integral(b, soa(f, Float), soa(g, Float), method="gaunt")
    assert rel(out, ref) < 1e-12
    # the broadcast input in any position, as a width-1 SoA input too
    out = ms.product_integral(soa(f, Float), [Float(v) for v in b], soa(g, Float), method="gaunt")
    assert rel(out, ref) < 1e-12
    out = ms.product_integral(Tensor(f), Tensor(g), b, method="gaunt")
    assert type(out) is Tensor and rel(out, ref) < 1e-12
    if backend == "llvm":
        out = ms.product_integral(b.astype(np.float32), f.astype(np.float32), g.astype(np.float32), method="gaunt")
        assert out.dtype == np.float32 and rel(out, ref) < 1e-5
    assert len(calls) == 3 + (backend == "llvm")
    # auto: the bilinear form exactly where the broadcast table says so
    calls.clear()
    ms.product_integral(b, soa(f, Float), soa(g, Float), method="auto")
    assert bool(calls) == (max(orders) <= CO.GAUNT_BCAST_MAX_ORDER[backend])


def test_extreme_ranges_in_symbolic_scopes_scale_the_lanes(monkeypatch):
    """Where nothing may be evaluated (symbolic / frozen scopes) the bilinear form scales
    every lane by powers of two up front, as SphGrid does there (checked by pretending
    to be in such a scope)."""
    import sys
    monkeypatch.setattr(sys.modules["mi_shprod.product"], "can_synchronize", lambda: False)
    b = RNG.uniform(-1, 1, 9)
    f, g = RNG.uniform(-1, 1, (N, 9)), RNG.uniform(-1, 1, (N, 9))
    ref = _ref(b, f, g)
    Float = dr.llvm.Float
    for sf, sb in ((1e20, 1e-30), (1e-20, 1e30)):
        out = ms.product_integral((b * sb).astype(np.float32), soa((f * sf).astype(np.float32), Float),
                                  soa((g * sf).astype(np.float32), Float), method="gaunt")
        assert rel(np.asarray(out) / (sb * sf * sf), ref) < 1e-5, (sf, sb)


def test_extreme_ranges_fall_back_to_the_scaled_sphgrid_path():
    """float32 lanes of 1e20 with a 1e-30 light: the bilinear intermediate overflows, the
    call is recomputed by SphGrid (per-lane scaling); a 1e-40 light is normalized on the
    host, so M_b does not underflow."""
    b = RNG.uniform(-1, 1, 9)
    f, g = RNG.uniform(-1, 1, (N, 9)), RNG.uniform(-1, 1, (N, 9))
    ref = _ref(b, f, g)
    for sf, sb in ((1e20, 1e-30), (1.0, 1e-30), (1e-20, 1e30)):
        out = ms.product_integral((b * sb).astype(np.float32), (f * sf).astype(np.float32),
                                  (g * sf).astype(np.float32), method="gaunt")
        assert np.all(np.isfinite(out))
        assert rel(out / (sb * sf * sf), ref) < 1e-5, (sf, sb)
        T = dr.llvm.TensorXf      # tensors: checked and recomputed alike
        out = ms.product_integral((b * sb).astype(np.float32), T((f * sf).astype(np.float32)),
                                  T((g * sf).astype(np.float32)), method="gaunt")
        assert rel(np.asarray(out) / (sb * sf * sf), ref) < 1e-5, (sf, sb)


def test_gradients_through_the_bilinear_form():
    """d/df ∫ B F G = A_{n_f}[B G] (the reference), per lane."""
    Float = dr.llvm.ad.Float64
    b = RNG.uniform(-1, 1, 16)
    f, g = RNG.uniform(-1, 1, (N, 9)), RNG.uniform(-1, 1, (N, 4))
    F_, G_ = soa(f, Float), soa(g, Float)
    dr.enable_grad(F_, G_)
    I = ms.product_integral(b, F_, G_, method="gaunt")
    dr.backward(dr.sum(I))
    gf = np.stack([np.asarray(dr.grad(v)) for v in F_], axis=-1)
    assert rel(gf, product_reference([np.broadcast_to(b, (N, 16)), g], 3)[0]) < 1e-12


def test_new_lighting_reuses_the_compiled_kernel():
    Float = dr.llvm.Float
    f, g = RNG.uniform(-1, 1, (N, 16)), RNG.uniform(-1, 1, (N, 16))
    F_, G_ = soa(f, Float), soa(g, Float)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        hashes = []
        for _ in range(2):
            b = RNG.uniform(-1, 1, 16)
            dr.kernel_history()
            out = ms.product_integral(b, F_, G_, method="gaunt")
            assert rel(out, _ref(b, f, g)) < 1e-5
            h = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
            hashes.append({k["hash"] for k in h})
        assert hashes[0] == hashes[1]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)


def test_the_broadcast_table():
    nb, nl = CO.GAUNT_BCAST_MAX_ORDER["llvm"], CO.GAUNT_MAX_ORDER["llvm"]
    assert CO.auto_method([nb, nb, 2], broadcast=True) == "gaunt"
    assert CO.auto_method([nb + 1, 2, 2], broadcast=True) == "sphgrid"
    assert CO.auto_method([nl + 1] * 3) == "sphgrid"          # three lane inputs: the other table
    assert CO.auto_method([3, 3, 3], broadcast=True, t=5) == "sphgrid"


def test_large_contractions_use_the_lane_wise_gaunt_kernel(monkeypatch):
    """Above MAX_TERMS non-zeros of M_b one straight-line kernel would compile for long:
    method='gaunt' then runs the lane-wise Gaunt baseline (same exact result)."""
    calls = []
    orig = BL.bilinear_integral
    monkeypatch.setattr(BL, "bilinear_integral", lambda *a, **k: calls.append(1) or orig(*a, **k))
    monkeypatch.setattr(BL, "MAX_TERMS", 50)
    b = RNG.uniform(-1, 1, 9)
    f, g = RNG.uniform(-1, 1, (N, 16)), RNG.uniform(-1, 1, (N, 9))
    assert int(np.count_nonzero(BL.contracted_gaunt(b, 4, 3))) > 50
    out = ms.product_integral(b, f, g, method="gaunt")
    assert not calls and rel(out, _ref(b, f, g)) < 1e-12
    small = ms.product_integral(b[:1], f[:, :1], g[:, :4], method="gaunt")   # 2 non-zeros: bilinear
    assert calls and rel(small, _ref(b[:1], f[:, :1], g[:, :4])) < 1e-12
