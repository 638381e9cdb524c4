"""Derivatives of the products (mi_shprod.kernel_ad's custom op), forward and reverse,
against independent references: the scipy quadrature of tests/core/reference.py
(dI/df_j = A_{n_j}[Π_{i≠j} F_i], the product is multilinear) and central finite
differences of the non-AD numpy path on the same (approximate) grid."""
import math

import numpy as np
import pytest

import drjit as dr
import mi_shprod as ms
from conftest import BACKENDS, _float_t
from reference import product_reference

from mi_shprod.sh import relative_error as rel

RNG = np.random.default_rng(2024)
N = 5


def soa(f, Float):
    return [Float(np.ascontiguousarray(f[:, k])) for k in range(f.shape[1])]


def to_np(cols):
    return np.stack([np.asarray(c) for c in cols], axis=-1)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("orders, p", [((3, 2, 4), 1), ((3, 4), 3), ((2, 3, 2), 5), ((4,), 2), ((3, 3), 1)])
def test_reverse_gradients_are_products_of_the_others(backend, orders, p):
    """loss = Σ_lanes Σ_lm c_lm ⊗^p(f)_lm: df_j = A_{n_j}[C Π_{i≠j} F_i] (C = Σ c_lm y_lm)."""
    Float = _float_t(backend, double=True)
    fs = [RNG.uniform(-1, 1, (N, n * n)) for n in orders]
    c = RNG.uniform(-1, 1, (N, p * p))
    lanes = [soa(f, Float) for f in fs]
    dr.enable_grad(lanes)
    if p == 1:
        out = [ms.product_integral(*lanes)]
        cw = c * (2 * math.sqrt(math.pi))   # the integral is 2√π g_0
    else:
        out = ms.product(*lanes, p=p)
        cw = c
    loss = dr.sum(sum(o * Float(c[:, i]) for i, o in enumerate(out)))
    dr.backward(loss)
    for j, n_j in enumerate(orders):
        others = [cw] + fs[:j] + fs[j + 1:]
        ref = product_reference(others, n_j)[0]
        assert rel(to_np(dr.grad(lanes[j])), ref) < 1e-12, j


@pytest.mark.parametrize("p", [1, 3])
def test_broadcast_inputs_with_gradients_get_the_lanes_sum(p):
    """A width-1 AD input (lighting with gradients) gets Σ over lanes of its gradient;
    a numpy broadcast input is a constant."""
    Float = dr.llvm.ad.Float64
    light = RNG.uniform(-1, 1, 9)
    fs = [RNG.uniform(-1, 1, (N, 4)), RNG.uniform(-1, 1, (N, 9))]
    L = [Float(v) for v in light]
    lanes = [soa(f, Float) for f in fs]
    dr.enable_grad(L, lanes)
    out = [ms.product_integral(L, *lanes)] if p == 1 else ms.product(L, *lanes, p=p)
    dr.backward(dr.sum(sum(out)))
    cw = np.zeros((N, p * p)); cw[:, [0]] = 1.0
    if p > 1:
        cw[:, :] = 1.0
    else:
        cw *= 2 * math.sqrt(math.pi)
    gL = np.array([float(np.asarray(dr.grad(v))[0]) for v in L])
    assert rel(gL, product_reference([cw] + fs, 3)[0].sum(axis=0)) < 1e-12
    g0 = to_np(dr.grad(lanes[0]))
    assert rel(g0, product_reference([cw, np.broadcast_to(light, (N, 9)), fs[1]], 2)[0]) < 1e-12
    # the same with the lighting as a numpy constant: lanes' gradients unchanged
    lanes2 = [soa(f, Float) for f in fs]
    dr.enable_grad(lanes2)
    out2 = [ms.product_integral(light, *lanes2)] if p == 1 else ms.product(light, *lanes2, p=p)
    dr.backward(dr.sum(sum(out2)))
    assert rel(to_np(dr.grad(lanes2[0])), g0) < 1e-12


def test_forward_mode_is_the_directional_derivative():
    """dr.forward: ẏ = Σ_j ⊗(f_1..ḟ_j..f_k) (multilinear), against the reference."""
    Float = dr.llvm.ad.Float64
    orders, p = (3, 2, 3), 4
    fs = [RNG.uniform(-1, 1, (N, n * n)) for n in orders]
    ts = [RNG.uniform(-1, 1, (N, n * n)) for n in orders]
    lanes = [soa(f, Float) for f in fs]
    dr.enable_grad(lanes)
    for cols, t in zip(lanes, ts):
        for k, v in enumerate(cols):
            dr.set_grad(v, Float(t[:, k]))
    out = ms.product(*lanes, p=p)
    dr.forward_to(out)
    got = to_np([dr.grad(o) for o in out])
    ref = sum(product_reference(fs[:j] + [ts[j]] + fs[j + 1:], p)[0] for j in range(len(fs)))
    assert rel(got, ref) < 1e-12


@pytest.mark.parametrize("t", [4, 7])
def test_approximate_grids_have_the_exact_derivative_of_their_sums(t):
    """Below the exactness bound the result is an approximation; its gradient is still the
    exact derivative of that approximation: central differences of the numpy path at t."""
    Float = dr.llvm.ad.Float64
    fs = [RNG.uniform(-1, 1, (N, 16)), RNG.uniform(-1, 1, (N, 9)), RNG.uniform(-1, 1, (N, 9))]
    lanes = [soa(f, Float) for f in fs]
    dr.enable_grad(lanes[0])
    I = ms.product_integral(*lanes, t=t)
    dr.backward(dr.sum(I * I))
    g = to_np(dr.grad(lanes[0]))
    h = 1e-6
    for lane, k in ((0, 0), (2, 5), (4, 15)):
        e = np.zeros_like(fs[0]); e[lane, k] = h
        lp = np.sum(ms.product_integral(fs[0] + e, fs[1], fs[2], t=t) ** 2)
        lm = np.sum(ms.product_integral(fs[0] - e, fs[1], fs[2], t=t) ** 2)
        fd = (lp - lm) / (2 * h)
        assert abs(fd - g[lane, k]) < 1e-7 * max(1.0, abs(fd))


def test_per_channel_inputs_with_gradients():
    """product_integral_channels(L, V, per_channel=ρ_c): d/dV = Σ_c A[L_c ρ_c], d/dρ_c = A[L_c V]."""
    Float = dr.llvm.ad.Float64
    Lc = RNG.uniform(-1, 1, (3, 9))
    V = RNG.uniform(-1, 1, (N, 16))
    rho = [RNG.uniform(-1, 1, (N, 4)) for _ in range(3)]
    v = soa(V, Float)
    r = [soa(x, Float) for x in rho]
    dr.enable_grad(v, r)
    out = ms.product_integral_channels(Lc, v, per_channel=r)
    dr.backward(dr.sum(out[0] + 2.0 * out[1] + 3.0 * out[2]))
    w = [1.0, 2.0, 3.0]
    ref_v = sum(w[c] * product_reference([np.broadcast_to(Lc[c], (N, 9)), rho[c]], 4)[0] for c in range(3))
    assert rel(to_np(dr.grad(v)), ref_v) < 1e-12
    for c in range(3):
        ref = w[c] * product_reference([np.broadcast_to(Lc[c], (N, 9)), V], 2)[0]
        assert rel(to_np(dr.grad(r[c])), ref) < 1e-12


def test_float32_tensor_gradients_at_a_high_order():
    """A float32 tensor input at n = 16 (an unrolled AD kernel took minutes here)."""
    T = dr.llvm.ad.TensorXf
    n = 16
    fs = [RNG.uniform(-1, 1, (4, n * n)), RNG.uniform(-1, 1, (4, 4))]
    a = T(fs[0].astype(np.float32))
    dr.enable_grad(a)
    I = ms.product_integral(a, T(fs[1].astype(np.float32)))
    dr.backward(dr.sum(I.array))
    g = np.asarray(dr.grad(a)).reshape(4, n * n)
    ref = np.pad(fs[1], ((0, 0), (0, n * n - 4)))     # ∫ y_j F_b: F_b's coefficients
    assert rel(g, ref) < 1e-5


def _jit_kernels_reading_one_at_a_time(n, mode):
    """JIT kernels launched from the product through reading every input gradient
    (reverse) or output tangent (forward) of an order-n product with
    ``dr.grad(v)[0]``, one coefficient at a time; also the values read."""
    Float = dr.llvm.ad.Float
    rng = np.random.default_rng(n)
    a = soa(rng.uniform(-1, 1, (3, n * n)), Float)
    b = soa(rng.uniform(-1, 1, (3, n * n)), Float)
    dr.enable_grad(a, b)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history_clear()
        if mode == "reverse":
            dr.backward(dr.sum(ms.product_integral(a, b)))
            read = [dr.grad(v)[0] for v in a]
        else:
            for v in a:
                dr.set_grad(v, 1.0)
            out = ms.product(a, b, p=n)
            dr.forward_to(out)
            read = [dr.grad(v)[0] for v in out]
        h = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    return len(h), np.array(read), a, b


@pytest.mark.parametrize("mode", ["reverse", "forward"])
def test_reading_gradients_one_coefficient_at_a_time_launches_a_bounded_number_of_kernels(mode):
    """The custom op evaluates all of its derivatives together: reading them one
    coefficient at a time must not compile and run one copy of the derivative
    kernel per coefficient (n² kernels), so the count is the same at n = 3 and
    n = 8; the values read are those of the reference."""
    counts = {}
    for n in (3, 8):
        count, read, a, b = _jit_kernels_reading_one_at_a_time(n, mode)
        counts[n] = count
        fa, fb = to_np(a), to_np(b)
        if mode == "reverse":   # dI/da = A_n[F_b] = b (an orthonormal basis), lane 0
            np.testing.assert_allclose(read, fb[0], rtol=1e-4, atol=1e-5)
        else:                   # the tangent of a ⊗ b with ȧ = 1: 1 ⊗ b, lane 0
            ref = product_reference([np.ones_like(fa), fb], n)[0]
            np.testing.assert_allclose(read, ref[0], rtol=1e-3, atol=1e-4)
    assert counts[8] == counts[3] <= 4, counts


def test_per_channel_gradients_read_one_at_a_time_compile_a_bounded_number_of_kernels():
    """product_integral_channels with gradients runs one custom op per channel; a
    shared input's gradient is the sum of their (evaluated) parts, so reading it one
    coefficient at a time launches one small addition per coefficient, but compiles
    no derivative kernel per coefficient: the compiles (kernel-cache misses) stay
    the same few at n = 8 (4·64 coefficients read). Values: dI/dV = Σ_c A[L_c ρ_c]."""
    Float = dr.llvm.ad.Float
    n = 8
    rng = np.random.default_rng(5)
    L = rng.uniform(-1, 1, (3, n * n))
    Vn = rng.uniform(-1, 1, (3, n * n))
    rn = [rng.uniform(-1, 1, (3, 4)) for _ in range(3)]
    V, r = soa(Vn, Float), [soa(x, Float) for x in rn]
    dr.enable_grad(V, r)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history_clear()
        out = ms.product_integral_channels(L, V, per_channel=r)
        dr.backward(dr.sum(out[0] + out[1] + out[2]))
        read = [dr.grad(v)[0] for v in V] + [dr.grad(v)[0] for c in r for v in c]
        h = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    compiles = sum(1 for k in h if not k["cache_hit"])
    assert compiles <= 8, compiles
    ref = sum(product_reference([np.broadcast_to(L[c], (3, n * n)), rn[c]], n)[0] for c in range(3))
    np.testing.assert_allclose(read[:n * n], ref[0], rtol=1e-3, atol=1e-4)


@pytest.mark.parametrize("same", [False, True])
def test_tensor_gradients_with_a_tensor_given_once_or_twice(same):
    """A tensor's columns are gathers whose reverse derivative is a plain scatter
    (ReduceMode.Permute) when the tensor is one input only; given twice (the same
    array as two inputs) its gradient must be the sum of both uses, as for two
    distinct tensors holding the same values (against the quadrature reference)."""
    Float = _float_t("llvm", double=True)
    T = dr.tensor_t(Float)
    a, b = RNG.uniform(-1, 1, (N, 9)), RNG.uniform(-1, 1, (N, 16))
    A, B = T(a), T(b)
    C = A if same else T(a.copy())
    dr.enable_grad(A, B, C)
    dr.backward(dr.sum(ms.product_integral(A, B, C).array))
    gA = dr.grad(A).numpy() + (0.0 if same else dr.grad(C).numpy())
    y0 = np.zeros((N, 1))
    y0[:, 0] = 2 * math.sqrt(math.pi)
    ref = 2 * product_reference([y0, a, b], 3)[0]          # d/dA ∫ A B A = 2 A_3[A B]
    refB = product_reference([y0, a, a], 4)[0]
    assert rel(gA, ref) < 1e-12
    assert rel(dr.grad(B).numpy(), refB) < 1e-12
