"""Tests for mi_shprod.baselines (gaunt, recursive) against independent references:

* sympy.physics.wigner.real_gaunt (exact, computer algebra) for the Gaunt tensor;
* brute-force Gauss-Legendre x uniform-phi quadrature with mi_shprod.sh.eval_sh
  (evaluate the inputs on a fine grid, multiply point-wise, project) for products
  and integrals.
"""
import itertools

import mi_shprod  # noqa: F401  (selects a working libLLVM before drjit loads)
import drjit as dr
import numpy as np
import pytest
from sympy.physics.wigner import real_gaunt

from mi_shprod.baselines import gaunt_product, gaunt_triple_integral, recursive_product
from mi_shprod.baselines.gaunt import ZERO_TOL, gaunt_tensor
from mi_shprod.sh import eval_sh, relative_error as rel, sh_lm

RNG = np.random.default_rng(12345)


# ----------------------------------------------------------------------------- references

def _quad_grid(n_theta=40, n_phi=80):
    """Nodes/weights exact for polynomial degree < min(2 n_theta, n_phi) on the sphere."""
    x, w = np.polynomial.legendre.leggauss(n_theta)
    phi = 2 * np.pi * np.arange(n_phi) / n_phi
    st = np.sqrt(1 - x * x)
    d = np.stack(np.broadcast_arrays(st[:, None] * np.cos(phi), st[:, None] * np.sin(phi),
                                     x[:, None] + 0 * phi), axis=-1).reshape(-1, 3)
    W = (w[:, None] * np.full(n_phi, 2 * np.pi / n_phi)).reshape(-1)
    return d, W


D_QUAD, W_QUAD = _quad_grid()
Y_QUAD = eval_sh(25, D_QUAD)  # [P, 625], plenty for every order used below


def quad_product(p, *coeffs):
    """Order-p coefficients of the point-wise product of the inputs [..., n_i²]."""
    vals = 1.0
    for c in coeffs:
        n2 = c.shape[-1]
        vals = vals * np.einsum("...i,pi->...p", c, Y_QUAD[:, :n2])
    return np.einsum("...p,p,pk->...k", vals, W_QUAD, Y_QUAD[:, :p * p])


def quad_integral(*coeffs):
    return quad_product(1, *coeffs)[..., 0] * 2 * np.sqrt(np.pi)


def rand(n, *batch):
    return RNG.standard_normal(batch + (n * n,))


# ----------------------------------------------------------------------------- Gaunt tensor

# Convention mapping to sympy. sympy's real SH are Z_l^mu = sum_m U^mu_m Y_l^m with the
# complex Y_l^m *including* the Condon-Shortley phase and (docstring of real_gaunt)
#   mu > 0: Z = (Y^mu + (-1)^mu Y^-mu)/sqrt2       = sqrt2 Re Y^mu    = (-1)^mu   y_l^mu
#   mu < 0: Z = i((-1)^mu Y^mu - Y^-mu)/sqrt2      = sqrt2 Im Y^|mu|  = (-1)^|mu| y_l^mu
# (cos for mu > 0, sin for mu < 0, like ours; only the CS sign (-1)^mu differs). Hence
#   real_gaunt(l1,l2,l3,m1,m2,m3) = (-1)^(|m1|+|m2|+|m3|) G[i,j,k],
# and the sign is always +1 where G != 0 (|m3| = |m1| +- |m2| makes the sum even):
# the two tensors coincide entry by entry, which the test checks with no sign table.
# test_gaunt_vs_quadrature checks our tensor independently of sympy.
@pytest.mark.parametrize("orders", [(3, 3, 3), (2, 4, 3), (4, 4, 4)])
def test_gaunt_vs_sympy(orders):
    G = gaunt_tensor(*orders).dense()
    lms = [sh_lm(n) for n in orders]
    nz = 0
    for i, j, k in itertools.product(*(range(n * n) for n in orders)):
        (l1, m1), (l2, m2), (l3, m3) = [(int(l[q]), int(m[q])) for (l, m), q in zip(lms, (i, j, k))]
        ref = float(real_gaunt(l1, l2, l3, m1, m2, m3))
        assert abs(G[i, j, k] - ref) <= 1e-14, (i, j, k, G[i, j, k], ref)
        nz += ref != 0
    assert nz == gaunt_tensor(*orders).nnz


def test_gaunt_vs_sympy_random_high_orders():
    G = gaunt_tensor(8, 7, 9)
    dense = G.dense()
    l1, m1 = sh_lm(8)
    l2, m2 = sh_lm(7)
    l3, m3 = sh_lm(9)
    rng = np.random.default_rng(7)
    picks = [tuple(int(a) for a in rng.integers(0, hi, 150)) for hi in (64, 49, 81)]
    picks += [tuple(int(a) for a in x[:150]) for x in (G.i, G.j, G.k)]  # some surely nonzero
    for trip in list(zip(*picks[:3])) + list(zip(*picks[3:])):
        i, j, k = trip
        ref = float(real_gaunt(int(l1[i]), int(l2[j]), int(l3[k]), int(m1[i]), int(m2[j]), int(m3[k]),
                               prec=30))
        assert abs(dense[i, j, k] - ref) <= 1e-14


@pytest.mark.parametrize("orders", [(4, 3, 5), (5, 5, 6), (1, 6, 6)])
def test_gaunt_vs_quadrature(orders):
    n1, n2, n3 = orders
    Y = Y_QUAD
    ref = np.einsum("p,pi,pj,pk->ijk", W_QUAD, Y[:, :n1 * n1], Y[:, :n2 * n2], Y[:, :n3 * n3])
    assert np.abs(gaunt_tensor(*orders).dense() - ref).max() <= 1e-13


def test_gaunt_storage():
    G = gaunt_tensor(6, 4, 7)
    assert gaunt_tensor(6, 4, 7) is G  # lru_cache
    assert G.shape == (36, 16, 49) and G.orders == (6, 4, 7)
    assert np.all(np.abs(G.val) > ZERO_TOL)
    key = (G.k * 36 + G.i) * 16 + G.j
    assert np.all(np.diff(key) > 0)  # sorted by (k, i, j), no duplicates
    with pytest.raises(ValueError):
        G.val[0] = 1.0
    # symmetry G(n1, n2, n3)[i, j, k] = G(n2, n1, n3)[j, i, k]
    assert np.abs(G.dense() - gaunt_tensor(4, 6, 7).dense().transpose(1, 0, 2)).max() < 1e-15
    # constant term: y_0 = 1/sqrt(4 pi) => G[0, j, k] = delta_jk / sqrt(4 pi)
    assert np.allclose(G.dense()[0, :16, :16], np.eye(16) / np.sqrt(4 * np.pi), atol=1e-15)


# ----------------------------------------------------------------------------- numpy paths

@pytest.mark.parametrize("n1,n2", [(3, 5), (4, 2), (1, 3)])
def test_gaunt_product_vs_quadrature(n1, n2):
    a, b = rand(n1, 7), rand(n2, 7)
    for p in sorted({1, max(n1, n2), n1 + n2 - 1}):
        out = gaunt_product(a, b, p)
        assert out.shape == (7, p * p) and out.dtype == np.float64
        assert rel(out, quad_product(p, a, b)) <= 1e-12


def test_gaunt_product_broadcasting():
    a = rand(3, 2, 1)      # batch (2, 1)
    b = rand(4, 3)         # batch (3,)
    out = gaunt_product(a, b, 5)
    assert out.shape == (2, 3, 25)
    assert rel(out, quad_product(5, a, b)) <= 1e-12
    v = rand(4)            # one vector against a batch (dense-matrix path), both sides
    assert rel(gaunt_product(a[:, 0], v, 6), quad_product(6, a[:, 0], v)) <= 1e-12
    assert rel(gaunt_product(v, a[:, 0], 6), quad_product(6, v, a[:, 0])) <= 1e-12
    assert gaunt_product(v, v, 2).shape == (4,)


@pytest.mark.parametrize("orders", [(3, 5, 4), (4, 2, 6), (2, 2, 2), (1, 4, 4)])
def test_triple_integral_vs_quadrature(orders):
    cs = [rand(n, 5) for n in orders]
    out = gaunt_triple_integral(*cs)
    assert out.shape == (5,)
    assert rel(out, quad_integral(*cs)) <= 1e-12
    assert np.ndim(gaunt_triple_integral(*[c[0] for c in cs])) == 0


def test_recursive_two_inputs_equals_gaunt():
    a, b = rand(4, 6), rand(3, 6)
    for p in (1, 3, 6):
        assert np.abs(recursive_product(a, b, p=p) - gaunt_product(a, b, p)).max() < 1e-15
        assert rel(recursive_product(a, b, p=p), quad_product(p, a, b)) <= 1e-12


def test_recursive_three_inputs_truncates():
    n = 4
    a, b, c = rand(n, 8), rand(n, 8), rand(n, 8)
    exact = quad_product(n, a, b, c)
    approx = recursive_product(a, b, c, p=n)
    # the classical scheme: truncate to n after each step (f1 (x) f2 -> order n)
    manual = gaunt_product(gaunt_product(a, b, n), c, n)
    assert np.abs(approx - manual).max() < 1e-14
    assert rel(approx, exact) > 1e-6  # the truncated intermediate changes the result
    # p = n_G keeps everything: exact
    nG = 3 * n - 2
    assert rel(recursive_product(a, b, c, p=nG), quad_product(nG, a, b, c)) <= 1e-12


def test_recursive_mixed_orders_rule():
    a, b, c, d = rand(2, 3), rand(5, 3), rand(3, 3), rand(2, 3)
    # Q = max(p, n_i) = 5: intermediates truncated to min(5, full order), last to p = 2
    manual = gaunt_product(gaunt_product(gaunt_product(a, b, 5), c, 5), d, 2)
    assert np.abs(recursive_product(a, b, c, d, p=2) - manual).max() < 1e-14
    assert recursive_product(a, b, c, d).shape == (3, 25)       # default p = max n_i
    assert np.abs(recursive_product(b, p=3) - b[..., :9]).max() == 0


# ----------------------------------------------------------------------------- Dr.Jit paths

def _backend_params():
    out = []
    for name in ("llvm", "cuda"):
        has = dr.has_backend(dr.JitBackend.LLVM if name == "llvm" else dr.JitBackend.CUDA)
        out.append(pytest.param(name, marks=pytest.mark.skipif(not has, reason=f"no {name} backend")))
    return out


@pytest.fixture(params=_backend_params())
def mod(request):
    return getattr(dr, request.param).ad


PRECISIONS = [("Float", "TensorXf", 1e-5), ("Float64", "TensorXf64", 1e-12)]


def _soa(mod, fname, a):
    F = getattr(mod, fname)
    return [F(np.ascontiguousarray(a[:, q])) for q in range(a.shape[1])]


def _soa_np(cols):
    return np.stack([np.asarray(c.numpy(), np.float64) for c in cols], axis=-1)


@pytest.mark.parametrize("fname,tname,tol", PRECISIONS)
@pytest.mark.parametrize("kernel", ["unrolled", "loop", "auto"])
def test_drjit_tensor_and_soa(mod, fname, tname, tol, kernel):
    N = 33
    a, b = rand(3, N), rand(5, N)
    dt = np.float32 if fname == "Float" else np.float64
    a, b = a.astype(dt).astype(np.float64), b.astype(dt).astype(np.float64)  # same inputs for numpy
    T = getattr(mod, tname)
    for p in (1, 5, 7):
        ref = gaunt_product(a, b, p)
        out = gaunt_product(T(a.astype(dt)), T(b.astype(dt)), p, kernel=kernel)
        assert type(out) is T and tuple(out.shape) == (N, p * p)
        assert rel(out.numpy(), ref) <= tol
        outs = gaunt_product(_soa(mod, fname, a.astype(dt)), _soa(mod, fname, b.astype(dt)), p, kernel=kernel)
        assert isinstance(outs, list) and len(outs) == p * p
        assert all(type(v) is getattr(mod, fname) for v in outs)
        assert rel(_soa_np(outs), ref) <= tol


@pytest.mark.parametrize("fname,tname,tol", PRECISIONS)
@pytest.mark.parametrize("kernel", ["unrolled", "loop"])
def test_drjit_broadcast_numpy_vector(mod, fname, tname, tol, kernel):
    N = 17
    dt = np.float32 if fname == "Float" else np.float64
    a = rand(4, N).astype(dt)
    light = rand(6)  # float64 numpy vector, shared by all lanes
    ref = gaunt_product(a.astype(np.float64), light, 4)
    out = gaunt_product(_soa(mod, fname, a), light, 4, kernel=kernel)
    assert rel(_soa_np(out), ref) <= tol
    out = gaunt_product(light, getattr(mod, tname)(a), 4, kernel=kernel)
    assert rel(out.numpy(), gaunt_product(light, a.astype(np.float64), 4)) <= tol
    # triple integral with the vector in the middle; SoA -> one Float, tensor -> [N]
    c = rand(3, N).astype(dt)
    ref = gaunt_triple_integral(a.astype(np.float64), light, c.astype(np.float64))
    s = gaunt_triple_integral(_soa(mod, fname, a), light, _soa(mod, fname, c), kernel=kernel)
    assert type(s) is getattr(mod, fname) and dr.width(s) == N
    assert rel(s.numpy(), ref) <= tol
    T = getattr(mod, tname)
    s = gaunt_triple_integral(T(a), light, T(c), kernel=kernel)
    assert type(s) is T and tuple(s.shape) == (N,)
    assert rel(s.numpy(), ref) <= tol


@pytest.mark.parametrize("kernel", ["unrolled", "loop"])
def test_drjit_recursive(mod, kernel):
    N = 9
    cs = [rand(n, N) for n in (3, 4, 2)]
    T = mod.TensorXf64
    for p in (1, 4, 7):
        ref = recursive_product(*cs, p=p)
        out = recursive_product(*[T(c) for c in cs], p=p, kernel=kernel)
        assert tuple(out.shape) == (N, p * p)
        assert rel(out.numpy(), ref) <= 1e-12
    out = recursive_product(*[_soa(mod, "Float", c.astype(np.float32)) for c in cs], p=4, kernel=kernel)
    assert rel(_soa_np(out), recursive_product(*[c.astype(np.float32) for c in cs], p=4)) <= 1e-5


def test_drjit_width_one_soa_and_lazy():
    F = dr.llvm.ad.Float
    a, b = rand(3, 12), rand(2)
    cols = [F(np.float32(v)) for v in b]  # width-1 Floats broadcast
    out = gaunt_product(_soa(dr.llvm.ad, "Float", a.astype(np.float32)), cols, 3, kernel="unrolled")
    # the small unrolled product stays a lazy expression (fuses into the caller's kernel)
    assert not any(v.state == dr.VarState.Evaluated for v in out)
    assert all(dr.width(v) == 12 for v in out)
    assert rel(_soa_np(out), gaunt_product(a.astype(np.float32), b.astype(np.float32), 3)) <= 1e-5


def test_drjit_non_ad_types():
    a, b = rand(2, 5), rand(3, 5)
    out = gaunt_product(dr.llvm.TensorXf64(a), dr.llvm.TensorXf64(b), 3)
    assert type(out) is dr.llvm.TensorXf64
    assert rel(out.numpy(), gaunt_product(a, b, 3)) <= 1e-12


# ----------------------------------------------------------------------------- bad input

def test_bad_inputs_numpy():
    a, b = rand(3, 4), rand(2, 4)
    with pytest.raises(ValueError, match="f1.*perfect square"):
        gaunt_product(np.zeros((4, 8)), b, 2)
    with pytest.raises(ValueError, match="f2.*perfect square"):
        gaunt_product(a, np.zeros(5), 2)
    with pytest.raises(ValueError, match=r"p: .*\[1, n_G=4\]"):
        gaunt_product(a, b, 0)
    with pytest.raises(ValueError, match=r"p: .*\[1, n_G=4\]"):
        gaunt_product(a, b, 5)
    with pytest.raises(TypeError, match="p: "):
        gaunt_product(a, b, 2.5)
    with pytest.raises(ValueError, match="batch shapes f1: .*f2: .*neither match nor broadcast"):
        gaunt_product(rand(3, 4), rand(2, 3), 2)
    bad = b.copy()
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match="f2: contains NaN or Inf"):
        gaunt_product(a, bad, 2)
    bad[1, 2] = np.inf
    with pytest.raises(ValueError, match="f3: contains NaN or Inf"):
        gaunt_triple_integral(a, b, bad)
    with pytest.raises(TypeError, match="f1: expected real"):
        gaunt_product(a.astype(complex), b, 2)
    with pytest.raises(ValueError, match="kernel: must be one of"):
        gaunt_product(a, b, 2, kernel="fast")
    with pytest.raises(ValueError, match="coeffs: .*at least one"):
        recursive_product(p=1)
    with pytest.raises(ValueError, match=r"p: .*\[1, n_G=5\]"):
        recursive_product(a, b, b, p=6)
    with pytest.raises(ValueError, match=r"coeffs\[2\].*perfect square"):
        recursive_product(a, b, np.ones(3), p=1)


def test_bad_inputs_drjit():
    F = dr.llvm.ad.Float
    a = [F(np.ones(4, np.float32)) for _ in range(9)]
    b = [F(np.ones(5, np.float32)) for _ in range(4)]
    with pytest.raises(ValueError, match="neither match nor broadcast"):
        gaunt_product(a, b, 2)
    with pytest.raises(ValueError, match="f2.*perfect square"):
        gaunt_product(a, b[:3], 2)
    with pytest.raises(ValueError, match=r"p: .*\[1, n_G=4\]"):
        gaunt_product(a, [F(np.ones(4, np.float32))] * 4, 9)
    with pytest.raises(ValueError, match="f2: contains NaN or Inf"):
        gaunt_product(a, np.array([1.0, np.nan, 0, 0]), 2)
    with pytest.raises(TypeError, match="f2: mixed precisions"):
        gaunt_product(a, [dr.llvm.ad.Float64(1.0)] * 4, 2)


def test_chunked_paths(monkeypatch):
    """Chunked evaluation (unrolled kernels, numpy batch chunks) and auto -> loop."""
    import mi_shprod.baselines.recursive as B
    a, b = rand(4, 21), rand(3, 21)
    ref = quad_product(5, a, b)
    monkeypatch.setattr(B, "NUMPY_CHUNK", 1000)  # several batch chunks
    assert rel(gaunt_product(a, b, 5), ref) <= 1e-12
    monkeypatch.setattr(B, "CHUNK_TERMS", 40)    # several evaluated output groups
    T = dr.llvm.ad.TensorXf64
    out = gaunt_product(T(a), T(b), 5, kernel="unrolled")
    assert rel(out.numpy(), ref) <= 1e-12
    monkeypatch.setattr(B, "UNROLL_MAX_NNZ", 10)  # auto picks the loop kernel
    cols = gaunt_product([dr.llvm.ad.Float64(c) for c in a.T], [dr.llvm.ad.Float64(c) for c in b.T], 5)
    assert rel(_soa_np(cols), ref) <= 1e-12


def test_drjit_unrolled_reverse_ad():
    """d/df1 ∫F1F2F3 = coefficients of F2·F3 truncated to n1 (quadrature reference)."""
    F = dr.llvm.ad.Float64
    a, b, c = rand(3, 4), rand(2, 4), rand(3, 4)
    fa = _soa(dr.llvm.ad, "Float64", a)
    for v in fa:
        dr.enable_grad(v)
    s = gaunt_triple_integral(fa, _soa(dr.llvm.ad, "Float64", b), _soa(dr.llvm.ad, "Float64", c),
                              kernel="unrolled")
    assert type(s) is F
    dr.backward(dr.sum(s))
    grad = np.stack([dr.grad(v).numpy() for v in fa], axis=-1)
    assert rel(grad, quad_product(3, b, c)) <= 1e-12
