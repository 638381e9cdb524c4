"""SH rotation (mi_shprod/rotation.py) against scipy: rotations from
``scipy.spatial.transform.Rotation``, the basis from ``scipy.special.sph_harm_y``
(``reference.real_sh_scipy``), no mi_shprod SH code in the reference.

The rotated function ``g(ω) = f(Rᵀω)`` has coefficients ``M f``; so, pointwise,
``Y(ω) M = Y(Rᵀω)`` for every direction ω. The reference matrix is the
least-squares solution of that identity on random directions (exact: the identity
holds exactly and ``Y(ω)`` has full column rank), and the package's matrices,
numpy batches and Dr.Jit per-lane kernels are checked against it, including
rotations whose Euler angles degenerate (β = 0, π) given with entries perturbed
at rounding level, where the per-lane kernel must still recover ``α ± γ``. The
argument checks assert the whole message: the argument named, what is accepted.
"""
import math
import re

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import drjit as dr
import mi_shprod as ms
from mi_shprod.rotation import sh_rotate, sh_rotation
from reference import real_sh_scipy

RNG = np.random.default_rng(20260312)


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    from threadpoolctl import threadpool_limits
    with threadpool_limits(1, user_api="blas"):
        yield


def dirs(k, seed):
    d = np.random.default_rng(seed).normal(size=(k, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def Y(n, d):
    """scipy's real SH (the package's basis and ordering) at unit directions d."""
    return real_sh_scipy(n, np.arccos(np.clip(d[:, 2], -1, 1)), np.arctan2(d[:, 1], d[:, 0]))


def reference_matrix(R, n):
    """M with ``Y(ω) M = Y(Rᵀω)``, by least squares on 3n² + 20 random directions."""
    d = dirs(3 * n * n + 20, 11)
    A, B = Y(n, d), Y(n, d @ R)                     # rows (Rᵀ d)ᵀ = dᵀ R
    return np.linalg.lstsq(A, B, rcond=None)[0]


def zyz(a, b, g):
    return Rotation.from_euler("ZYZ", [a, b, g]).as_matrix()


SPECIAL = {"identity": np.eye(3), "z": zyz(0.7, 0, 0), "beta0": zyz(0.4, 0.0, 2.9),
           "betapi": zyz(-1.0, math.pi, 0.5), "tiny_beta": zyz(2.0, 1e-9, -3.0),
           "near_pi": zyz(0.3, math.pi - 1e-9, 1.1), "x90": Rotation.from_rotvec([math.pi / 2, 0, 0]).as_matrix()}


# --------------------------------------------------------------------------- the matrices
@pytest.mark.parametrize("n", [1, 2, 3, 6, 9])
def test_matrix_reproduces_the_rotated_function(n):
    Rs = list(Rotation.random(4, random_state=n).as_matrix()) + list(SPECIAL.values())
    d = dirs(200, n)
    for R in Rs:
        M = sh_rotation(R, n)
        assert M.shape == (n * n, n * n) and M.dtype == np.float64
        # pointwise: the rotated coefficients evaluate to f(Rᵀ ω)
        assert np.abs(Y(n, d) @ M - Y(n, d @ R)).max() < 1e-11
        assert np.abs(M - reference_matrix(R, n)).max() < 1e-11


def test_integer_and_float32_rotations_are_accepted():
    Rz = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]])             # 90° about z, integer
    assert np.abs(sh_rotation(Rz, 4) - reference_matrix(Rz.astype(float), 4)).max() < 1e-11
    R32 = zyz(0.3, 1.2, -0.4).astype(np.float32)                  # snapped to the nearest rotation
    M = sh_rotation(R32, 5)
    assert np.abs(M @ M.T - np.eye(25)).max() < 1e-13
    assert np.abs(M - reference_matrix(zyz(0.3, 1.2, -0.4), 5)).max() < 1e-6


# --------------------------------------------------------------------------- numpy sh_rotate
def test_sh_rotate_numpy_batches_and_broadcasting():
    n = 4
    Rs = Rotation.random(3, random_state=5).as_matrix()
    Ms = [reference_matrix(R, n) for R in Rs]
    f = RNG.uniform(-1, 1, (3, n * n))
    # per-item rotations [3, 3, 3] with coefficients [3, n²]
    g = sh_rotate(f, Rs)
    assert g.shape == (3, n * n) and g.dtype == np.float64
    assert np.abs(g - np.stack([M @ x for M, x in zip(Ms, f)])).max() < 1e-11
    # one vector, per-item rotations
    g = sh_rotate(f[0], Rs)
    assert g.shape == (3, n * n) and np.abs(g - np.stack([M @ f[0] for M in Ms])).max() < 1e-11
    # a batch [2, 1, n²] against rotations [3, 3, 3]: [2, 3, n²]
    f2 = RNG.uniform(-1, 1, (2, 1, n * n))
    g = sh_rotate(f2, Rs)
    assert g.shape == (2, 3, n * n)
    assert np.abs(g - np.einsum("kij,bj->bki", np.stack(Ms), f2[:, 0])).max() < 1e-11
    # one rotation, a batch of vectors; given as nested lists
    g = sh_rotate(f, Rs[1].tolist())
    assert g.shape == (3, n * n) and np.abs(g - f @ Ms[1].T).max() < 1e-11
    # coefficients as a plain list of numbers
    g = sh_rotate([float(x) for x in f[2]], Rs[2])
    assert isinstance(g, np.ndarray) and np.abs(g - Ms[2] @ f[2]).max() < 1e-11
    # an empty batch
    assert sh_rotate(np.zeros((0, n * n)), np.zeros((0, 3, 3))).shape == (0, n * n)


@pytest.mark.parametrize("dt, out", [(np.float32, np.float32), (np.float16, np.float32),
                                     (np.float64, np.float64), (np.int64, np.float64)])
def test_sh_rotate_numpy_dtypes(dt, out):
    n = 3
    R = zyz(1.0, 2.0, 0.5)
    f = np.arange(n * n).astype(dt)
    g = sh_rotate(f, R)
    assert g.dtype == out
    tol = 1e-11 if out == np.float64 else 1e-4
    assert np.abs(g - reference_matrix(R, n) @ f.astype(np.float64)).max() < tol * 10


# --------------------------------------------------------------------------- numpy validation
BAD_R = [
    (2 * np.eye(3), ValueError, r"R: not a rotation: max \|RᵀR - I\| = 3 > 1e-06 "
                                r"\(a scaled, sheared or otherwise non-orthonormal matrix\)"),
    (np.diag([1.0, 1.0, -1.0]), ValueError, r"R: det R = -1: an improper rotation \(a reflection\), "
                                            r"not a rotation; only det R = \+1 is accepted"),
    (np.full((3, 3), np.nan), ValueError, r"R: contains NaN or Inf; a rotation matrix must be finite"),
    (np.eye(4), ValueError, r"R: expected a rotation matrix shaped \[3, 3\], got shape \(4, 4\)"),
    (np.stack([np.eye(3)] * 2), ValueError, r"R: expected a rotation matrix shaped \[3, 3\], got shape \(2, 3, 3\)"),
    (np.eye(3, dtype=bool), TypeError, r"R: expected a real 3×3 rotation matrix, got dtype bool"),
    (np.eye(3) * 1j, TypeError, r"R: expected a real 3×3 rotation matrix, got dtype complex128"),
    ([[1, 0, 0], [0, 1]], TypeError, r"R: expected a 3×3 rotation matrix, got list"),
]


@pytest.mark.parametrize("R, exc, msg", BAD_R)
def test_sh_rotation_refuses(R, exc, msg):
    with pytest.raises(exc, match="^" + msg + "$"):
        sh_rotation(R, 3)


def test_sh_rotation_accepts_the_tolerance():
    """``max |RᵀR - I|`` up to 1e-6 is accepted (and snapped), beyond it refused."""
    R = zyz(0.2, 0.9, -1.3)
    ok = R * (1 + 4e-7)                                  # |RᵀR - I| ≈ 8e-7
    assert np.abs(sh_rotation(ok, 4) - reference_matrix(R, 4)).max() < 1e-11
    with pytest.raises(ValueError, match=r"^R: not a rotation: max \|RᵀR - I\| = 1\.2e-06 > 1e-06"):
        sh_rotation(R * (1 + 6e-7), 4)


@pytest.mark.parametrize("n, exc, msg", [
    (0, ValueError, r"^n: "), (ms.sh.MAX_ORDER + 1, ValueError, r"^n: "), (2.0, TypeError, r"^n: "),
])
def test_sh_rotation_refuses_orders(n, exc, msg):
    with pytest.raises(exc, match=msg):
        sh_rotation(np.eye(3), n)


def test_sh_rotate_numpy_refuses():
    f = np.ones(4)
    batch = np.stack([np.eye(3), np.diag([1.0, 1.0, -1.0])])
    with pytest.raises(ValueError, match=r"^R: det R = -1 \(item \(1,\)\): an improper rotation \(a reflection\), "
                                         r"not a rotation; only det R = \+1 is accepted$"):
        sh_rotate(f, batch)
    with pytest.raises(ValueError, match=r"^R: not a rotation \(item \(1, 0\)\): max \|RᵀR - I\| = 3 > 1e-06"):
        sh_rotate(f, np.stack([np.eye(3), 2 * np.eye(3)])[:, None])
    with pytest.raises(ValueError, match=r"^R: expected a rotation matrix shaped \[\.\.\., 3, 3\], "
                                         r"got shape \(2, 3, 2\)$"):
        sh_rotate(f, np.zeros((2, 3, 2)))
    with pytest.raises(ValueError, match=r"^R: expected a rotation matrix shaped \[\.\.\., 3, 3\], got shape \(\)$"):
        sh_rotate(f, 3.0)
    with pytest.raises(ValueError, match=r"^coeffs, R: batch shapes \(2, 1\) \(coeffs \[\.\.\., n²\]\) and "
                                         r"\(3, 4, 5\) \(R \[\.\.\., 3, 3\]\) do not broadcast$"):
        sh_rotate(np.ones((2, 1, 4)), np.broadcast_to(np.eye(3), (3, 4, 5, 3, 3)))
    with pytest.raises(TypeError, match=r"^coeffs: numpy masked arrays are not supported"):
        sh_rotate(np.ma.masked_array(f), np.eye(3))
    with pytest.raises(TypeError, match=r"^R: a Dr\.Jit rotation with numpy coefficients; pass the coefficients "
                                        r"as Dr\.Jit Floats / a tensor, or R as a numpy \[3, 3\] / \[\.\.\., 3, 3\] "
                                        r"array$"):
        sh_rotate(f, dr.llvm.ad.Matrix3f(1.0))


# --------------------------------------------------------------------------- Dr.Jit per lane
F64 = dr.llvm.Float64
F64AD = dr.llvm.ad.Float64


def lanes(Float, a):
    return Float(np.ascontiguousarray(a, np.float64 if dr.type_v(Float) == dr.VarType.Float64 else np.float32))


def to_np(cols, N):
    dr.eval(cols)
    return np.stack([np.broadcast_to(np.asarray(v, np.float64).reshape(-1), (N,)) for v in cols], -1)


def perturbed_poles(k, rng, eps=1e-13):
    """Rotations at β = 0 and β = π, exactly, and the same with the four entries that
    carry ``sin β`` replaced by random values of size eps (a lane off a rotation by
    ~eps): there the directions of ``(r02, r12)`` and ``(-r20, r21)`` say nothing
    about α and γ, only ``α ± γ`` in the other entries does."""
    exact, given = [], []
    for i in range(k):
        a, g = rng.uniform(-math.pi, math.pi, 2)
        R = zyz(a, math.pi * (i % 2), g)
        R[[0, 1, 2, 2], [2, 2, 0, 1]] = 0.0               # sin β = 0 exactly
        P = R.copy()
        P[[0, 1, 2, 2], [2, 2, 0, 1]] = eps * rng.normal(size=4)
        exact.append(R)
        given.append(P)
    return np.stack(exact), np.stack(given)


@pytest.mark.parametrize("double", [True, False], ids=["f64", "f32"])
def test_per_lane_at_degenerate_euler_angles(double):
    n, k = 5, 24
    Float = dr.llvm.Float64 if double else dr.llvm.Float
    exact, given = perturbed_poles(k, np.random.default_rng(4))
    Rs = np.concatenate([exact, given, Rotation.random(8, random_state=2).as_matrix()])
    N = len(Rs)
    f = RNG.uniform(-1, 1, (N, n * n))
    # the perturbed lanes are expected to rotate like the exact rotations they approximate
    ref = np.stack([reference_matrix(R, n) @ x for R, x in zip(np.concatenate([exact, exact, Rs[2 * k:]]), f)])
    cols = [lanes(Float, f[:, j]) for j in range(n * n)]
    r9 = [lanes(Float, Rs[:, i, j]) for i in range(3) for j in range(3)]
    g = to_np(sh_rotate(cols, r9), N)
    tol = 1e-10 if double else 3e-5
    assert np.abs(g - ref).max() < tol


def test_per_lane_forms_and_mixed_entries():
    n, N = 4, 6
    Rs = Rotation.random(N, random_state=9).as_matrix()
    f = RNG.uniform(-1, 1, (N, n * n))
    ref = np.stack([reference_matrix(R, n) @ x for R, x in zip(Rs, f)])
    cols = [lanes(F64, f[:, j]) for j in range(n * n)]
    # 3 rows, each a Dr.Jit Array3f64
    rows = [dr.llvm.Array3f64(*[lanes(F64, Rs[:, i, j]) for j in range(3)]) for i in range(3)]
    assert np.abs(to_np(sh_rotate(cols, rows), N) - ref).max() < 1e-11
    # rotations about z: python numbers for the constant entries
    a = RNG.uniform(-3, 3, N)
    c, s = lanes(F64, np.cos(a)), lanes(F64, np.sin(a))
    g = sh_rotate(cols, [c, -s, 0.0, s, c, 0, 0.0, 0, 1.0])
    Rz = np.stack([zyz(x, 0, 0) for x in a])
    assert np.abs(to_np(g, N) - np.stack([reference_matrix(R, n) @ x for R, x in zip(Rz, f)])).max() < 1e-11
    # numpy per-lane rotations with float32 coefficients
    cols32 = [lanes(dr.llvm.Float, f[:, j]) for j in range(n * n)]
    g = sh_rotate(cols32, Rs)
    assert all(type(v) is dr.llvm.Float for v in g) and np.abs(to_np(g, N) - ref).max() < 3e-6
    # one numpy rotation with tensor coefficients
    T = dr.llvm.TensorXf64(f)
    t = sh_rotate(T, Rs[0])
    assert type(t) is dr.llvm.TensorXf64 and tuple(t.shape) == (N, n * n)
    assert np.abs(np.asarray(t) - f @ reference_matrix(Rs[0], n).T).max() < 1e-11


def test_ad_rotation_with_plain_coefficients():
    """Plain (non-AD) coefficients with an AD rotation: the result is of the AD type, its
    value that of the rotation, and derivatives reach R (forward mode along
    R(t) = R exp(t[ξ]×) against a central difference of the reference matrices)."""
    n, N, h = 3, 4, 1e-6
    Rs = Rotation.random(N, random_state=3).as_matrix()
    xi = RNG.normal(size=(N, 3))
    f = RNG.uniform(-1, 1, (N, n * n))
    cols = [lanes(F64, f[:, j]) for j in range(n * n)]
    r9 = [lanes(F64AD, Rs[:, i, j]) for i in range(3) for j in range(3)]
    dR = np.stack([R @ np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]) for R, w in zip(Rs, xi)])
    dr.enable_grad(r9)
    for v, (i, j) in zip(r9, [(i, j) for i in range(3) for j in range(3)]):
        dr.set_grad(v, lanes(F64AD, dR[:, i, j]))
    g = sh_rotate(cols, r9)
    assert all(type(v) is F64AD for v in g)
    ref = np.stack([reference_matrix(R, n) @ x for R, x in zip(Rs, f)])
    assert np.abs(to_np([dr.detach(v) for v in g], N) - ref).max() < 1e-11
    dr.forward_to(*g)
    dg = to_np([dr.grad(v) for v in g], N)
    for k in range(N):
        Mp = reference_matrix(Rs[k] @ Rotation.from_rotvec(h * xi[k]).as_matrix(), n)
        Mm = reference_matrix(Rs[k] @ Rotation.from_rotvec(-h * xi[k]).as_matrix(), n)
        np.testing.assert_allclose(dg[k], (Mp - Mm) @ f[k] / (2 * h), atol=1e-7)
    # the tensor form is promoted too
    r9 = [lanes(F64AD, Rs[:, i, j]) for i in range(3) for j in range(3)]
    dr.enable_grad(r9)
    t = sh_rotate(dr.llvm.TensorXf64(f), r9)
    assert type(t) is dr.llvm.ad.TensorXf64 and np.abs(np.asarray(dr.detach(t)) - ref).max() < 1e-11
    dr.backward(dr.sum(t.array))
    assert np.abs(np.asarray(dr.grad(r9[1]))).max() > 1e-3


def test_per_lane_refuses():
    n, N = 2, 3
    cols = [lanes(F64, RNG.uniform(-1, 1, N)) for _ in range(n * n)]
    one = lanes(F64, np.ones(N))
    M4 = dr.llvm.Matrix4f64(1.0)
    cases = [
        (M4, ValueError, rf"R: expected a Dr\.Jit 3×3 matrix \(Matrix3f\), got shape "
                         rf"{re.escape(str(dr.shape(M4)))}"),
        (dr.llvm.Array3f64(1, 2, 3), TypeError, r"R: expected a Dr\.Jit Matrix3f or 9 Floats \(row-major\), "
                                                r"got Array3f64"),
        ([one] * 8, ValueError, r"R: expected 9 Dr\.Jit Floats \(row-major 3×3\), got 8 entries"),
        ([lanes(F64, np.ones(4))] * 3, ValueError, r"R: expected 9 Dr\.Jit Floats \(row-major 3×3\), got 3 entries"),
        ([dr.llvm.Array3f64(1, 2, 3)] + [one] * 8, TypeError,
         r"R: each entry must be a 1-D Dr\.Jit Float, got Array3f64"),
        (["x"] + [one] * 8, TypeError, r"R: entries must be Dr\.Jit Floats or numbers, got str"),
        ([lanes(F64, np.ones(2))] + [lanes(F64, np.ones(3))] * 8, ValueError,
         r"R: per-lane rotations of width \[2, 3\] do not match the coefficients' width 3 \(each must be N or 1\)"),
        (np.broadcast_to(np.eye(3), (2, 2, 3, 3)), ValueError,
         r"R: numpy rotations with Dr\.Jit coefficients must be \[3, 3\] or \[N, 3, 3\], got shape \(2, 2, 3, 3\)"),
        ([[1.0, 0, 0], [0, 2.0, 0], [0, 0, 1.0]], ValueError, r"R: not a rotation: max \|RᵀR - I\| = 3 > 1e-06 "
                                                              r"\(a scaled, sheared or otherwise non-orthonormal matrix\)"),
    ]
    for R, exc, msg in cases:
        with pytest.raises(exc, match="^" + msg + "$"):
            sh_rotate(cols, R)
    ones = [dr.llvm.Float64(1.0)] * (n * n)                 # width-1 coefficients
    with pytest.raises(ValueError, match=r"^R: per-lane rotations of width \[2, 3\] do not match the coefficients' "
                                         r"width 1 \(each must be N or 1\)$"):
        sh_rotate(ones, [lanes(F64, np.ones(2))] + [lanes(F64, np.ones(3))] * 8)
    with pytest.raises(TypeError, match=r"^coeffs: a single Dr\.Jit Float is not an SH vector"):
        sh_rotate(one, np.eye(3))


