"""SH rotation (mi_shprod/rotation.py) against independent references.

The reference rotates the *function*: ``g(ω) = f(Rᵀω)`` is evaluated with
``eval_sh`` at ``Rᵀω`` and projected back onto the basis at ``ω``, by a
Gauss–Legendre (numpy's ``leggauss``) × uniform-φ quadrature that is exact for
these band limits (orders up to 32), or for order 64 by a per-band least-squares
fit on 600 random directions (condition number ≤ 3). Neither uses the recursion.
Further checks are exact identities: orthogonality, composition, inverse,
identity, the closed form of rotations about z, band 1 = permuted R. The Dr.Jit
per-lane path (Euler angles and the cached J tables) is checked lane by lane
against the numpy matrices, including gimbal-lock orientations.
"""
import math

import numpy as np
import pytest

import drjit as dr
import mi_shprod as ms
from mi_shprod.forms import aligned
from mi_shprod.rotation import sh_rotate, sh_rotation
from mi_shprod.sh import MAX_ORDER, eval_sh

RNG = np.random.default_rng(20240611)


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    """The references multiply many small matrices: threaded BLAS only adds overhead
    there (and stalls badly on busy shared cores)."""
    from threadpoolctl import threadpool_limits
    with threadpool_limits(1, user_api="blas"):
        yield


def rand_rot(rng, k=None):
    """Uniform random rotations from unit quaternions ([3, 3] or [k, 3, 3])."""
    q = rng.normal(size=(1 if k is None else k, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    R = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                  2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                  2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1).reshape(-1, 3, 3)
    return R[0] if k is None else R


def rot_axis(axis, a):
    c, s = math.cos(a), math.sin(a)
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def blocks(M, n):
    return [M[l * l:(l + 1) ** 2, l * l:(l + 1) ** 2] for l in range(n)]


def reference_quadrature(R, n):
    """Blocks of the rotation by projection: ``∫ y_m(ω) y_j(Rᵀω) dω`` with a rule
    exact for degree 2n - 2 (N_θ = n Gauss–Legendre nodes, N_φ = 2n)."""
    x, w = np.polynomial.legendre.leggauss(n)
    nphi = 2 * n
    phi = 2 * np.pi * np.arange(nphi) / nphi
    s = np.sqrt(1 - x * x)
    d = np.stack([np.outer(s, np.cos(phi)), np.outer(s, np.sin(phi)), np.outer(x, np.ones(nphi))], -1).reshape(-1, 3)
    W = np.repeat(w * (2 * np.pi / nphi), nphi)
    Y, Yr = eval_sh(n, d), eval_sh(n, d @ R)       # rows (Rᵀ d_k)ᵀ = d_kᵀ R
    return [Y[:, l * l:(l + 1) ** 2].T @ (W[:, None] * Yr[:, l * l:(l + 1) ** 2]) for l in range(n)]


def reference_lstsq(R, n, k=600, seed=7):
    """Blocks by least squares per band on k random directions:
    ``y_j(Rᵀω) = Σ_m y_m(ω) M[m, j]``."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(k, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    Y, Yr = eval_sh(n, d), eval_sh(n, d @ R)
    out = []
    for l in range(n):
        sl = slice(l * l, (l + 1) ** 2)
        A = Y[:, sl]                                # condition number ~3: normal equations suffice
        out.append(np.linalg.solve(A.T @ A, A.T @ Yr[:, sl]))
    return out


ROTS = {"random": rand_rot(np.random.default_rng(1)),
        "near_gimbal": rot_axis("z", 0.7) @ rot_axis("y", 1e-9) @ rot_axis("z", -2.1),
        "flip": rot_axis("z", 0.3) @ rot_axis("y", math.pi) @ rot_axis("z", 1.1)}


# --------------------------------------------------------------------------- accuracy
@pytest.mark.parametrize("rot", list(ROTS))
@pytest.mark.parametrize("n", [1, 2, 3, 5, 16, 17, 32])
def test_matches_quadrature_reference(n, rot):
    """Both constructions (the factored blocks for a single rotation up to
    FACTORED_MAX_ORDER = 16, the recursion above) against the quadrature."""
    R = ROTS[rot]
    M = sh_rotation(R, n)
    assert M.shape == (n * n, n * n) and M.dtype == np.float64
    err = max(np.abs(B - Bref).max() for B, Bref in zip(blocks(M, n), reference_quadrature(R, n)))
    assert err < 1e-12, err
    off = M.copy()
    for l in range(n):
        off[l * l:(l + 1) ** 2, l * l:(l + 1) ** 2] = 0
    assert not off.any()                            # block diagonal


@pytest.fixture(scope="module")
def m64():
    """Order-64 matrices of R1, R2, R1 R2 and R1ᵀ (built once for the module)."""
    R1, R2 = ROTS["random"], rand_rot(np.random.default_rng(2))
    Rs = {"R1": R1, "R2": R2, "R1R2": R1 @ R2, "R1T": R1.T}
    return Rs, {k: sh_rotation(R, MAX_ORDER) for k, R in Rs.items()}


def test_order_64_matches_reference(m64):
    Rs, Ms = m64
    err = max(np.abs(B - Bref).max() for B, Bref in zip(blocks(Ms["R1"], 64), reference_lstsq(Rs["R1"], 64)))
    assert err < 1e-12, err


def test_orthogonal_at_64(m64):
    for M in m64[1].values():
        for l, B in enumerate(blocks(M, 64)):
            assert np.abs(B.T @ B - np.eye(2 * l + 1)).max() < 1e-12
            assert np.abs(B @ B.T - np.eye(2 * l + 1)).max() < 1e-12


# --------------------------------------------------------------------------- identities
def test_composition_and_inverse(m64):
    n = 8
    R1, R2 = rand_rot(RNG), rand_rot(RNG)
    M1, M2 = sh_rotation(R1, n), sh_rotation(R2, n)
    assert np.abs(sh_rotation(R1 @ R2, n) - M1 @ M2).max() < 1e-13
    assert np.abs(sh_rotation(R1.T, n) - M1.T).max() < 1e-14
    _, Ms = m64                                      # order 64, block by block
    for B12, B1, B2, B1t in zip(*(blocks(Ms[k], 64) for k in ("R1R2", "R1", "R2", "R1T"))):
        assert np.abs(B12 - B1 @ B2).max() < 1e-12
        assert np.abs(B1t - B1.T).max() < 1e-12


def test_identity():
    assert np.array_equal(sh_rotation(np.eye(3), 2), np.eye(4))
    M = sh_rotation(np.eye(3), 64)
    assert max(np.abs(B - np.eye(len(B))).max() for B in blocks(M, 64)) < 1e-14
    assert np.count_nonzero(M) == np.count_nonzero(np.concatenate([B.ravel() for B in blocks(M, 64)]))


@pytest.mark.parametrize("a", [0.37, -2.5, math.pi])
def test_rotation_about_z_closed_form(a):
    """Rz(a) turns each pair (y_l^m, y_l^{-m}) by m·a: g_m = cos(ma) f_m - sin(ma) f_-m,
    g_-m = sin(ma) f_m + cos(ma) f_-m."""
    n = 24
    M = sh_rotation(rot_axis("z", a), n)
    ref = np.zeros_like(M)
    for l in range(n):
        o = l * l + l
        ref[o, o] = 1.0
        for m in range(1, l + 1):
            c, s = math.cos(m * a), math.sin(m * a)
            ref[o + m, o + m], ref[o + m, o - m] = c, -s
            ref[o - m, o + m], ref[o - m, o - m] = s, c
    assert np.abs(M - ref).max() < 1e-13


def test_band_one_is_permuted_R():
    R = rand_rot(RNG)
    M = sh_rotation(R, 2)
    p = [1, 2, 0]                                   # m = -1, 0, 1  ->  y, z, x
    assert M[0, 0] == 1.0
    np.testing.assert_allclose(M[1:, 1:], R[np.ix_(p, p)], atol=1e-15)


def test_rotates_a_lobe_to_R_d():
    """The convention: a lobe around d moves to R d (g(ω) = f(Rᵀω))."""
    n, d = 6, np.array([0.0, 0.0, 1.0])
    R = rand_rot(RNG)
    f = eval_sh(n, d)                              # a band-limited delta at d
    g = sh_rotation(R, n) @ f
    np.testing.assert_allclose(g, eval_sh(n, R @ d), atol=1e-13)


def test_near_rotation_is_snapped():
    """Orthogonal to ~1e-7 (a float32 rotation) is accepted; M is orthogonal to rounding."""
    R = rand_rot(RNG).astype(np.float32)
    for l, B in enumerate(blocks(sh_rotation(R, 40), 40)):
        assert np.abs(B.T @ B - np.eye(2 * l + 1)).max() < 1e-12


# --------------------------------------------------------------------------- validation
@pytest.mark.parametrize("bad, msg", [
    (2.0 * np.eye(3), "not a rotation"),
    (np.diag([1.0, 1.0, -1.0]), "reflection"),
    (-rot_axis("x", 0.4), "reflection"),
    (np.array([[1.0, 0.1, 0], [0, 1, 0], [0, 0, 1]]), "not a rotation"),
    (np.full((3, 3), np.nan), "NaN or Inf"),
    (np.eye(3) + np.array([[np.inf, 0, 0], [0, 0, 0], [0, 0, 0]]), "NaN or Inf"),
    (np.eye(4), "shaped"),
    (np.eye(3)[:2], "shaped"),
    (np.ones(9), "shaped"),
    (np.stack([np.eye(3)] * 2), "shaped"),
])
def test_bad_rotation_raises(bad, msg):
    with pytest.raises(ValueError, match=msg) as e:
        sh_rotation(bad, 4)
    assert str(e.value).startswith("R:")


def test_bad_rotation_raises_in_sh_rotate():
    R = np.stack([np.eye(3), 1.5 * np.eye(3)])
    with pytest.raises(ValueError, match=r"R: not a rotation \(item \(1,\)\)"):
        sh_rotate(np.zeros((2, 4)), R)
    with pytest.raises(TypeError, match="^R:"):
        sh_rotation("not a matrix", 3)


@pytest.mark.parametrize("n, exc", [(0, ValueError), (MAX_ORDER + 1, ValueError), (2.0, TypeError), (True, TypeError)])
def test_bad_order_raises(n, exc):
    with pytest.raises(exc, match="^n:"):
        sh_rotation(np.eye(3), n)


# --------------------------------------------------------------------------- sh_rotate, numpy
def test_sh_rotate_numpy_single_and_batched():
    n = 7
    f = RNG.normal(size=(4, 5, n * n))
    R = rand_rot(RNG)
    np.testing.assert_allclose(sh_rotate(f, R), f @ sh_rotation(R, n).T, atol=1e-13)
    Rs = rand_rot(RNG, 5)                           # per item, broadcast against [4, 5]
    g = sh_rotate(f, Rs)
    assert g.shape == (4, 5, n * n) and g.dtype == np.float64
    for j in range(5):
        np.testing.assert_allclose(g[:, j], f[:, j] @ sh_rotation(Rs[j], n).T, atol=1e-13)
    g1 = sh_rotate(f[0, 0], Rs)                     # one vector, many rotations
    assert g1.shape == (5, n * n)
    for j in range(5):
        np.testing.assert_allclose(g1[j], sh_rotation(Rs[j], n) @ f[0, 0], atol=1e-13)
    assert sh_rotate(f.astype(np.float32), R).dtype == np.float32
    assert sh_rotate(np.zeros((0, 9)), R).shape == (0, 9)
    with pytest.raises(ValueError, match="do not broadcast"):
        sh_rotate(f, rand_rot(RNG, 3))
    with pytest.raises(ValueError, match="^coeffs:"):
        sh_rotate(np.zeros(5), R)


# --------------------------------------------------------------------------- sh_rotate, Dr.Jit
def lane_rotations(N, rng):
    """Random rotations plus the orientations where Euler angles degenerate."""
    special = [np.eye(3), rot_axis("z", 1.2), rot_axis("y", math.pi), rot_axis("x", math.pi),
               rot_axis("z", 0.4) @ rot_axis("y", 1e-9) @ rot_axis("z", 2.9),
               rot_axis("z", -1.0) @ rot_axis("y", math.pi - 1e-9) @ rot_axis("z", 0.5),
               rot_axis("z", 2.0) @ rot_axis("y", 1e-4) @ rot_axis("z", -3.0),
               rot_axis("y", math.pi / 2), rot_axis("x", -math.pi / 2), rot_axis("x", 1e-12)]
    return np.concatenate([np.stack(special), rand_rot(rng, N - len(special))])


def fl(Float, a):
    """A Dr.Jit Float from a numpy array (an aligned copy: a stable kernel hash, so the
    kernel cache on disk is hit on later runs)."""
    return Float(aligned(a, np.float64 if dr.type_v(Float) == dr.VarType.Float64 else np.float32))


def to_np(cols, N):
    dr.eval(cols)                                   # one kernel for all outputs
    return np.stack([np.broadcast_to(np.asarray(v, np.float64).reshape(-1), (N,)) for v in cols], -1)


TOL = {True: 1e-12, False: 2e-5}


@pytest.mark.parametrize("n", [1, 2, 3, 10])
def test_drjit_per_lane_matches_numpy(backend, double, Float, n):
    N = 64
    Rs = lane_rotations(N, np.random.default_rng(n))
    f = RNG.uniform(-1, 1, (N, n * n))
    ref = sh_rotate(f, Rs)                          # float64, per lane
    cols = [fl(Float, f[:, k]) for k in range(n * n)]
    r9 = [fl(Float, Rs[:, i, j]) for i in range(3) for j in range(3)]
    g = sh_rotate(cols, r9)
    assert isinstance(g, list) and len(g) == n * n and all(type(v) is Float for v in g)
    assert np.abs(to_np(g, N) - ref).max() < TOL[double]
    # Matrix3f form
    mod = (dr.cuda if backend == "cuda" else dr.llvm).ad
    Mat = mod.Matrix3f64 if double else mod.Matrix3f
    g2 = sh_rotate(cols, Mat(*r9))
    assert np.abs(to_np(g2, N) - ref).max() < TOL[double]


def test_drjit_forms(float_t):
    n, N = 5, 16
    Float = float_t("llvm", True, ad=False)
    Tensor = dr.tensor_t(Float)
    Rs = lane_rotations(N, np.random.default_rng(3))
    f = RNG.uniform(-1, 1, (N, n * n))
    ref = sh_rotate(f, Rs)
    # tensor [N, n²] with numpy per-lane rotations [N, 3, 3]
    t = sh_rotate(Tensor(f), Rs)
    assert type(t) is Tensor and tuple(t.shape) == (N, n * n)
    assert np.abs(np.asarray(t) - ref).max() < 1e-12
    cols = [fl(Float, f[:, k]) for k in range(n * n)]
    # one numpy rotation: constants
    g = sh_rotate(cols, Rs[7])
    assert np.abs(to_np(g, N) - f @ sh_rotation(Rs[7], n).T).max() < 1e-12
    # a width-1 Dr.Jit rotation broadcast over the lanes, given as 3 rows of 3
    rows = [[Float(Rs[9, i, j]) for j in range(3)] for i in range(3)]
    g = sh_rotate(cols, rows)
    assert np.abs(to_np(g, N) - f @ sh_rotation(Rs[9], n).T).max() < 1e-12
    # one coefficient vector (width 1) and per-lane rotations -> N lanes
    one = [Float(float(x)) for x in f[0]]
    r9 = [fl(Float, Rs[:, i, j]) for i in range(3) for j in range(3)]
    g = sh_rotate(one, r9)
    assert np.abs(to_np(g, N) - sh_rotate(f[0], Rs)).max() < 1e-12
    t1 = sh_rotate(Tensor(f[0]), r9)
    assert tuple(t1.shape) == (N, n * n) and np.abs(np.asarray(t1) - sh_rotate(f[0], Rs)).max() < 1e-12
    # errors
    with pytest.raises(TypeError, match="^R:"):
        sh_rotate(cols, [float_t("llvm", False, ad=False)(1.0)] * 9)   # precision mismatch
    with pytest.raises(ValueError, match="^R:"):
        sh_rotate(cols, [Float(np.zeros(3))] * 9)                     # width mismatch
    with pytest.raises(ValueError, match="^R:"):
        sh_rotate(cols, 2 * np.eye(3))                                # numpy R is validated
    with pytest.raises(TypeError, match="^R:"):
        sh_rotate(f, r9)                                              # numpy coeffs, Dr.Jit R


def skew(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def expm_skew(w):
    """Rodrigues: exp([w]×)."""
    t = np.linalg.norm(w)
    K = skew(w / t) if t else np.zeros((3, 3))
    return np.eye(3) + math.sin(t) * K + (1 - math.cos(t)) * K @ K


def test_drjit_derivative_in_R(float_t):
    """Forward-mode derivative along a rotation R(t) = R0 exp(t [ξ]×) matches the central
    difference of the numpy matrices, at the identity and at β = π (where Euler
    angles degenerate) as elsewhere; a symmetric (non-rotation) direction has zero
    derivative (the derivative is that of M(polar(R))); gradients reach f."""
    Float = float_t("llvm", True, ad=True)
    n, h = 5, 1e-6
    Rs = np.stack([np.eye(3), rot_axis("y", math.pi), rot_axis("z", 0.3) @ rot_axis("y", 1e-10), rand_rot(RNG)])
    xi = RNG.normal(size=(len(Rs), 3))
    f = RNG.uniform(-1, 1, (len(Rs), n * n))
    cols = [fl(Float, f[:, k]) for k in range(n * n)]
    r9 = [fl(Float, Rs[:, i, j]) for i in range(3) for j in range(3)]
    dR = np.einsum("kij,kjl->kil", Rs, np.stack([skew(x) for x in xi]))
    dr.enable_grad(r9)
    for v, i, j in zip(r9, *np.divmod(np.arange(9), 3)):
        dr.set_grad(v, fl(Float, dR[:, i, j]))
    g = sh_rotate(cols, r9)
    dr.forward_to(*g)
    dg = to_np([dr.grad(v) for v in g], len(Rs))
    for k in range(len(Rs)):
        Mp = sh_rotation(Rs[k] @ expm_skew(h * xi[k]), n)
        Mm = sh_rotation(Rs[k] @ expm_skew(-h * xi[k]), n)
        np.testing.assert_allclose(dg[k], (Mp - Mm) @ f[k] / (2 * h), atol=1e-8)
    # a symmetric perturbation: no rotation, no derivative
    r9 = [fl(Float, Rs[:, i, j]) for i in range(3) for j in range(3)]
    dr.enable_grad(r9)
    S = RNG.normal(size=(3, 3))
    for v, i, j in zip(r9, *np.divmod(np.arange(9), 3)):
        dr.set_grad(v, float((Rs[3] @ (S + S.T))[i, j]) + 0 * Float(np.zeros(len(Rs))))
    g = sh_rotate(cols, r9)
    dr.forward_to(*g)
    assert np.abs(to_np([dr.grad(v) for v in g], len(Rs))[3]).max() < 1e-12
    # reverse mode to the coefficients: d/df Σ g² = 2 f (M orthogonal)
    Float32 = float_t("llvm", False, ad=True)
    cols = [fl(Float32, f[:, k]) for k in range(n * n)]
    r9 = [fl(Float32, Rs[:, i, j]) for i in range(3) for j in range(3)]
    dr.enable_grad(r9, cols)
    g = sh_rotate(cols, r9)
    dr.backward(dr.sum(sum(v * v for v in g)))
    for v in r9:
        assert np.all(np.isfinite(np.asarray(dr.grad(v))))
    np.testing.assert_allclose(to_np([dr.grad(v) for v in cols], len(Rs)), 2 * f, atol=2e-5)


def test_public_names():
    assert ms.sh_rotation is sh_rotation and ms.sh_rotate is sh_rotate
    assert "sh_rotation" in ms.__all__ and "sh_rotate" in ms.__all__
