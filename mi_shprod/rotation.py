r"""Rotation of SH coefficient vectors: the block-diagonal matrices of real SH.

Convention
----------
For a 3×3 rotation ``R`` the *rotated function* is ``g(ω) = f(Rᵀ ω)`` (f carried
along by R: a lobe of f around ``d`` becomes a lobe of g around ``R d``). Its
coefficients are ``g = M f`` with ``M = sh_rotation(R, n)``, block diagonal: band
``l`` maps to band ``l`` through an orthogonal ``(2l+1)×(2l+1)`` block ``D_l``
(rows ``m``, columns ``m'``, both ``-l..l`` in flat-index order ``l² + l + m``).
The basis is the package's (:mod:`mi_shprod.sh`): real, orthonormal, no
Condon–Shortley phase, ``y_1^{-1}, y_1^0, y_1^1 ∝ (+y, +z, +x)``. Hence the band-1
block is R with rows and columns permuted to (y, z, x) order,
``D_1[i, j] = R[c(i), c(j)]`` with ``c = (1, 2, 0)`` for ``i, j = -1, 0, 1``. The map
``R ↦ M`` is a group homomorphism: ``M(R1 R2) = M(R1) M(R2)``, ``M(Rᵀ) = M(R)ᵀ``;
a rotation by ``a`` about +z turns each pair ``(y_l^m, y_l^{-m})`` by ``m·a``.

Method: Ivanic–Ruedenberg coupling, applied on both sides
---------------------------------------------------------
Ivanic & Ruedenberg (J. Phys. Chem. 100, 6342 (1996); corrections J. Phys. Chem. A
102, 9099 (1998)) build ``D_l`` from ``D_{l-1}`` and ``D_1``: the products
``y_{l-1}^a y_1^i`` of real SH couple to ``y_l^m`` through a real, sparse isometry
``C_l: (l-1) ⊗ 1 → l`` (row ``m`` has at most five pairs ``(a, i)``: ``(m, 0)`` —
their ``u``/U term — and ``(±(m∓1), ±1)``, ``(±(m±1), ±1)`` — their ``v``/V and
``w``/W terms; :func:`_band_table`), and ``D_l C_l = C_l (D_{l-1} ⊗ D_1)``. Their
recursion reads one column ``(b, j)`` of this identity per output column ``m'`` and
divides by its coupling coefficient (the ``1/sqrt((l+m')(l-m'))`` of ``u, v, w``).
That division amplifies rounding errors: implemented as published (in this basis
it needs no sign change), ``max |D_lᵀD_l - I|`` grows ~1.2× per band beyond
l ≈ 30: 3.5e-14 at l = 31, 8e-13 at l = 47, 2e-11 at l = 63. This module uses the
same coefficients (their ``u, v, w`` numerators with the 1998 corrections, divided
by the common row norm ``sqrt(l(2l-1))``, are the rows of ``C_l``) on *both* sides::

    D_l = C_l (D_{l-1} ⊗ D_1) C_lᵀ          (C_l C_lᵀ = I, so D_l = D_l C_l C_lᵀ)

which is exact and a contraction (``‖D_l‖ ≤ ‖D_{l-1}‖ ‖D_1‖``): errors grow
linearly; at l = 63, ``|D_lᵀD_l - I| ≤ 2e-14`` and the error against an independent
reference ≤ 2e-14 (tests/core/test_rotation.py). Each entry is a short sum of
products of ``D_1`` and ``D_{l-1}`` entries with constant coefficients: no
trigonometric call, no Euler angles, no special case at any orientation. It is
evaluated in two sparse stages, ``T = (D_{l-1} ⊗ D_1) C_lᵀ`` (≤ 5 terms per entry of
a ``3(2l-1) × (2l+1)`` array) then ``D_l = C_l T`` (≤ 5 terms per entry), vectorized
per band over all entries and over a batch of rotations (numpy, float64), so
even an order-64 matrix (64 bands, the dense ``[4096, 4096]`` result) is cheap to
build (timings: ``docs/bench/compile_times.md``). The ``C_l`` tables depend on l only and are cached (``lru_cache``); nothing that
depends on R is.

Per-lane rotations in Dr.Jit
----------------------------
The recursion written with Dr.Jit arithmetic costs ~20 operations per entry of
every block: 16k operations for order 10 and ~110k for order 16, and LLVM's
compile time grows faster than linearly with the kernel size. Per-lane
rotations (:func:`sh_rotate` with Dr.Jit or ``[N, 3, 3]`` rotations) therefore
use the factorization of Pinchon & Hoggan (J. Phys. A 40, 1597 (2007))::

    D_l(R) = Z_l(α) J_lᵀ Z_l(β) J_l Z_l(γ),     R = Rz(α) Ry(β) Rz(γ),

``Z_l(a)`` the closed-form rotation about z (the pairs ``(m, -m)`` turned by
``m·a``) and ``J_l = D_l(Rx(90°))`` (``Ry(β) = Rx(90°)ᵀ Rz(β) Rx(90°)``), a constant
table built once by the recursion above, about a quarter of it non-zero (entries
below 1e-15 dropped); band 1 is the permuted R itself. Each band is applied to the
lane's coefficients as it comes, no block is formed: ~(2l+1)² literal
multiply-adds per band, 2k operations for order 10 and 6.4k for order 16. The
Euler angles come without any trigonometric call and backward stably at every
orientation, gimbal lock included (:func:`_euler_zyz`): ``cos m·a, sin m·a`` are
powers of the unit complex numbers ``e^{ia}``. Derivatives with respect to R do not
go through the angles (singular at gimbal lock): the angles use ``detach(R)`` and
R's derivative enters to first order through the band generators ``L_k``
(:func:`_generator_rows`), ``D(R) f ≈ D(R0) (f + Σ_k ω_k L_k f)`` with
``[ω]× = skew(R0ᵀ (R - R0))`` — the exact derivative of ``D(polar(R))``, smooth
everywhere. The compile and run times of these kernels are in
``docs/bench/compile_times.md``. Agreement with the numpy matrices: ~3e-6
(order 10) and ~7e-6 (order 16) in float32, ≤ 2e-14 in float64.

A single numpy rotation up to ``FACTORED_MAX_ORDER`` (:func:`sh_rotation`, e.g. the
lighting of a relit frame) is built by the same factorization with the dense
``J_l`` and numpy Euler angles (:func:`_bands_factored`): a few small matrix
products per band instead of the recursion's gathers (faster at these orders),
equal to the recursion within 1e-14; above that order the recursion is faster.

Validation
----------
A numpy ``R`` (3×3, or ``[..., 3, 3]`` for :func:`sh_rotate`) must be finite, have
``max |RᵀR − I| ≤ 1e-6`` and ``det R = +1`` (reflections are refused); it is then
replaced by its nearest rotation (the polar factor ``U Vᵀ`` of its SVD), so that
``M`` is orthogonal to rounding even for a rotation given in float32 precision.
Dr.Jit per-lane rotations stay lazy and are not checked (as NaNs in Dr.Jit inputs
are not, :mod:`mi_shprod.forms`): the angles of a lane off orthogonality by ε
describe a rotation within ~ε of it.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from .sh import check_order

ORTHO_TOL = 1e-6          # max |RᵀR - I| accepted for a rotation
_YZX = (1, 2, 0)          # component of band-1 index m = -1, 0, 1: y, z, x
_CHUNK = 1 << 21          # numpy batched evaluation: ~ entries × rotations per step


# ----------------------------------------------------------------------------- tables
@lru_cache(maxsize=None)
def _band_table(l: int):
    """The coupling isometry ``C_l: (l-1) ⊗ 1 → l`` of real SH, ``l >= 2``, sparse by
    rows: ``(C [2l+1, 5], i [2l+1, 5], a [2l+1, 5])``: row ``m`` (index ``m + l``) is
    ``Σ_r C[m, r] e_(a[m, r], i[m, r])`` with ``a`` in ``-(l-1)..l-1`` (band l-1) and
    ``i`` in ``-1..1`` (band 1). Slot 0 is Ivanic–Ruedenberg's U term, slots 1-2 their
    V and 3-4 their W terms (1998 corrections); ``C = 0`` marks an absent slot (its
    ``a, i`` are then valid dummies). Rows have unit norm. Read-only arrays."""
    L = 2 * l + 1
    C = np.zeros((L, 5))
    I = np.zeros((L, 5), np.int64)
    Ia = np.zeros((L, 5), np.int64)
    for m in range(-l, l + 1):
        k, am, d = m + l, abs(m), float(m == 0)
        u = math.sqrt((l + m) * (l - m))
        v = 0.5 * math.sqrt((1 + d) * (l + am - 1) * (l + am)) * (1 - 2 * d)
        w = -0.5 * math.sqrt(max(0, (l - am - 1) * (l - am))) * (1 - d)
        parts = [(u, 0, m)]
        if m == 0:
            parts += [(v, 1, 1), (v, -1, -1)]
        elif m > 0:
            d1 = float(m == 1)
            parts += [(v * math.sqrt(1 + d1), 1, m - 1), (-v * (1 - d1), -1, 1 - m)]
        else:
            d1 = float(m == -1)
            parts += [(v * (1 - d1), 1, m + 1), (v * math.sqrt(1 + d1), -1, -m - 1)]
        if w != 0.0:
            if m > 0:
                parts += [(w, 1, m + 1), (w, -1, -m - 1)]
            else:
                parts += [(w, 1, m - 1), (-w, -1, 1 - m)]
        for r, (c, i, a) in enumerate(parts):
            if c != 0.0:
                C[k, r], I[k, r], Ia[k, r] = c, i, a
    C /= math.sqrt(l * (2 * l - 1))            # the common row norm: C C^T = I
    for arr in (C, I, Ia):
        arr.setflags(write=False)
    return C, I, Ia


# ----------------------------------------------------------------------------- numpy
def _check_rotation(R, name: str = "R", batch: bool = False) -> np.ndarray:
    """``R`` as a float64 ``[3, 3]`` (``[..., 3, 3]`` if ``batch``) rotation, snapped
    to the nearest rotation; a ValueError/TypeError naming ``name`` otherwise."""
    try:
        a = np.asarray(R)
    except (TypeError, ValueError) as e:
        raise TypeError(f"{name}: expected a 3×3 rotation matrix, got {type(R).__name__}") from e
    if a.dtype == object or not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise TypeError(f"{name}: expected a real 3×3 rotation matrix, got dtype {a.dtype}")
    if (a.shape[-2:] != (3, 3)) or (not batch and a.ndim != 2):
        want = "[..., 3, 3]" if batch else "[3, 3]"
        raise ValueError(f"{name}: expected a rotation matrix shaped {want}, got shape {a.shape}")
    a = a.astype(np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains NaN or Inf; a rotation matrix must be finite")
    if a.size == 0:
        return a

    def where(x, pick):
        if x.ndim == 0:
            return ""
        return f" (item {tuple(int(v) for v in np.unravel_index(int(pick(x)), x.shape))})"

    err = np.abs(np.swapaxes(a, -1, -2) @ a - np.eye(3)).max(axis=(-2, -1))
    if np.any(err > ORTHO_TOL):
        raise ValueError(f"{name}: not a rotation{where(err, np.argmax)}: max |RᵀR - I| = {float(err.max()):.3g} "
                         f"> {ORTHO_TOL:g} (a scaled, sheared or otherwise non-orthonormal matrix)")
    det = np.linalg.det(a)
    if np.any(det < 0):
        raise ValueError(f"{name}: det R = {float(det.min()):.6g}{where(det, np.argmin)}: an improper rotation "
                         "(a reflection), not a rotation; only det R = +1 is accepted")
    U, _, Vt = np.linalg.svd(a)
    return U @ Vt                              # the polar factor: the nearest rotation


def _band1(R):
    """Band-1 block from rotations ``[..., 3, 3]``: ``R[c(i), c(j)]``, (y, z, x) order."""
    p = list(_YZX)
    return R[..., p, :][..., :, p]


def _next_band(C, I, Ia, D1, prev):
    """``D_l = C (D_{l-1} ⊗ D_1) Cᵀ`` for a batch: ``D1 [B, 3, 3]``, ``prev [B, P, P]``."""
    l = (C.shape[0] - 1) // 2
    o = l - 1
    # T[B, a, i, n] = Σ_r' C[n, r'] D_{l-1}[a, b_r'(n)] D_1[i, j_r'(n)]
    T = None
    for r in range(5):
        c = C[:, r]
        if not c.any():
            continue
        t = (prev[:, :, Ia[:, r] + o][:, :, None, :] * D1[:, :, I[:, r] + 1][:, None, :, :]) * c
        T = t if T is None else T + t
    # D_l[B, m, n] = Σ_r C[m, r] T[B, a_r(m), i_r(m), n]
    out = None
    for r in range(5):
        c = C[:, r]
        if not c.any():
            continue
        t = T[:, Ia[:, r] + o, I[:, r] + 1, :] * c[:, None]
        out = t if out is None else out + t
    return out


def _bands_numpy(R, n):
    """Yield the float64 blocks ``D_l [..., 2l+1, 2l+1]`` for ``l = 0 .. n-1`` of
    (validated) rotations ``R [..., 3, 3]``."""
    batch = R.shape[:-2]
    yield np.ones(batch + (1, 1))
    if n < 2:
        return
    yield _band1(R)
    B = int(np.prod(batch)) if batch else 1
    D1 = _band1(R).reshape(B, 3, 3)
    prev = D1
    for l in range(2, n):
        C, I, Ia = _band_table(l)
        L = 2 * l + 1
        step = max(1, _CHUNK // (3 * L * L))   # bound the temporaries for large batches
        cur = np.empty((B, L, L))
        for s in range(0, B, step):
            cur[s:s + step] = _next_band(C, I, Ia, D1[s:s + step], prev[s:s + step])
        prev = cur
        yield cur.reshape(batch + (L, L))


@lru_cache(maxsize=8)
def _j_dense(n: int):
    """Dense ``J_l = D_l(Rx(90°))`` for ``l < n`` (float64, read-only), by the recursion."""
    out = []
    for J in _bands_numpy(_QX, n):
        J = np.array(J)
        J.flags.writeable = False
        out.append(J)
    return tuple(out)


def _euler_numpy(R):
    """:func:`_euler_zyz` for one numpy rotation (float64): ``(e^{iα}, (cos β, sin β),
    e^{iγ})`` as (cos, sin) pairs, by the same backward-stable construction."""
    def unit(x, y):
        h = math.hypot(x, y)
        return (x / h, y / h) if h > 0 else (1.0, 0.0)

    def cmul(a, b):
        return (a[0] * b[0] - a[1] * b[1], a[0] * b[1] + a[1] * b[0])
    r = [float(v) for v in np.asarray(R, dtype=np.float64).reshape(9)]
    cb, sb = r[8], math.hypot(r[2], r[5])
    A0, G0 = unit(r[2], r[5]), unit(-r[6], r[7])
    upper = cb >= 0
    cur = cmul(A0, G0) if upper else cmul(A0, (G0[0], -G0[1]))
    tgt = unit(r[0] + r[4], r[3] - r[1]) if upper else unit(r[4] - r[0], -(r[1] + r[3]))
    z = cmul(tgt, (cur[0], -cur[1]))
    pos = z[0] >= 0
    v = unit(1.0 + (z[0] if pos else -z[0]), z[1] if pos else -z[1])
    w = (v[0], v[1]) if pos else (-v[1], v[0])
    A = cmul(A0, w)
    G = cmul(G0, w) if upper else cmul(G0, (w[0], -w[1]))
    return A, (cb, sb), G


def _zmat(l: int, e):
    """``Z_l(a)`` as a dense block from ``e = (cos a, sin a)``: the pair ``(m, -m)``
    turned by ``m·a``."""
    Z = np.zeros((2 * l + 1, 2 * l + 1))
    Z[l, l] = 1.0
    p = np.cumprod(np.full(l, complex(e[0], e[1])))     # e^{i m a}, m = 1..l
    up, dn = np.arange(l + 1, 2 * l + 1), np.arange(l - 1, -1, -1)
    Z[up, up] = Z[dn, dn] = p.real
    Z[up, dn], Z[dn, up] = -p.imag, p.imag
    return Z


def _bands_factored(R, n):
    """The blocks ``D_l`` of one (validated) rotation as ``Z(α) J_lᵀ Z(β) J_l Z(γ)``
    (module docstring, Pinchon & Hoggan) with the dense ``J_l`` tables: a few small
    matrix products per band instead of the recursion's gathers, for the
    per-frame rotation of a lighting vector (``l ≥ 2``; bands 0 and 1 as the
    recursion gives them)."""
    yield np.ones((1, 1))
    if n < 2:
        return
    yield _band1(R)
    A, B, G = _euler_numpy(R)
    J = _j_dense(n)
    for l in range(2, n):
        yield _zmat(l, A) @ (J[l].T @ (_zmat(l, B) @ (J[l] @ _zmat(l, G))))


FACTORED_MAX_ORDER = 16   # single rotations up to this order: the factored blocks (faster there)


def sh_rotation(R, n) -> np.ndarray:
    """The SH rotation matrix of order ``n``: float64 ``[n², n²]``, block diagonal.

    ``g = sh_rotation(R, n) @ f`` are the coefficients of ``g(ω) = f(Rᵀ ω)``, f rotated
    by the 3×3 rotation ``R`` (module docstring: convention and method). ``R`` must be
    a finite proper rotation (``RᵀR = I`` to 1e-6, ``det R = +1``; it is snapped to
    the nearest rotation); ``n`` an integer in ``[1, MAX_ORDER]``. Accurate and
    orthogonal to ~1e-13 up to ``n = 64``.
    """
    n = check_order(n, "n")
    R = _check_rotation(R, "R")
    M = np.zeros((n * n, n * n))
    bands = _bands_factored(R, n) if n <= FACTORED_MAX_ORDER else _bands_numpy(R, n)
    for l, D in enumerate(bands):
        s = l * l
        M[s:s + 2 * l + 1, s:s + 2 * l + 1] = D
    return M


def _rotate_numpy(coeffs, R):
    from .forms import numpy_inputs
    (f,), (n,), _ = numpy_inputs([coeffs], ["coeffs"])
    Rb = _check_rotation(R, "R", batch=True)
    try:
        bshape = np.broadcast_shapes(f.shape[:-1], Rb.shape[:-2])
    except ValueError:
        raise ValueError(f"coeffs, R: batch shapes {f.shape[:-1]} (coeffs [..., n²]) and {Rb.shape[:-2]} "
                         "(R [..., 3, 3]) do not broadcast") from None
    out_dt = np.float32 if f.dtype in (np.float32, np.float16) else np.float64
    f = f.astype(np.float64)
    g = np.empty(bshape + (n * n,))
    if Rb.ndim > 2:                            # per-item rotations: blocks [..., L, L]
        f = np.broadcast_to(f, bshape + (n * n,))
        Rb = np.broadcast_to(Rb, bshape + (3, 3))
    for l, D in enumerate(_bands_numpy(Rb, n)):
        s, e = l * l, (l + 1) * (l + 1)
        g[..., s:e] = np.einsum("...ij,...j->...i", D, f[..., s:e]) if D.ndim > 2 else f[..., s:e] @ D.T
    return g.astype(out_dt, copy=False)


# ----------------------------------------------------------------------------- Dr.Jit
_QX = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])   # Rx(90°): y -> z, so Ry(β) = Qᵀ Rz(β) Q
_J_DROP = 1e-15                                          # |J| below this: rounding noise (or < 2^-50)


@lru_cache(maxsize=None)
def _j_rows(n: int):
    """Sparse rows of ``J_l = D_l(Rx(90°))`` and of ``J_lᵀ`` for ``l = 2 .. n-1``: per
    band a pair of tuples of rows, each row a tuple of ``(column, value)`` (Python
    floats, for literals). Depends on l only; built by the numpy recursion."""
    out = {}
    for l, J in enumerate(_bands_numpy(_QX, n)):
        if l < 2:
            continue
        J = np.where(np.abs(J) < _J_DROP, 0.0, J)
        rows = tuple(tuple((int(k), float(J[i, k])) for k in np.flatnonzero(J[i])) for i in range(2 * l + 1))
        cols = tuple(tuple((int(k), float(J[k, i])) for k in np.flatnonzero(J[:, i])) for i in range(2 * l + 1))
        out[l] = (rows, cols)
    return out


def _unit(x, y):
    """``(x, y) / |(x, y)|``, and ``(1, 0)`` where it is zero (finite values and
    gradients there: the square root never sees a zero)."""
    import drjit as dr
    s2 = dr.fma(x, x, y * y)
    ok = s2 > 0
    inv = dr.rsqrt(dr.select(ok, s2, 1.0))
    return dr.select(ok, x * inv, 1.0), dr.select(ok, y * inv, 0.0)


def _cmul(a, b):
    import drjit as dr
    return dr.fma(a[0], b[0], -(a[1] * b[1])), dr.fma(a[0], b[1], a[1] * b[0])


def _euler_zyz(r):
    """``(e^{iα}, (cos β, sin β), e^{iγ})`` as (cos, sin) pairs with
    ``R = Rz(α) Ry(β) Rz(γ)``, from the row-major entries ``r`` of R; no trigonometric
    call, backward stable at every orientation, gimbal lock included.

    ``cos β = r22``, ``sin β = |(r02, r12)|``; first ``α₀, γ₀`` from the columns
    ``(r02, r12) ∝ e^{iα}``, ``(-r20, r21) ∝ e^{iγ}`` (inaccurate, ~ε/sin β, near the
    poles), then corrected by a common half-angle so that ``α + γ`` matches
    ``(r00 + r11, r10 - r01) ∝ e^{i(α+γ)}`` (for cos β ≥ 0, where it is well
    conditioned) or ``α - γ`` matches ``(r11 - r00, -(r01 + r10)) ∝ e^{i(α-γ)}``
    (cos β < 0). The leftover error of ``α ∓ γ`` enters R multiplied by ``sin β``."""
    import drjit as dr
    cb = r[8]
    sb2 = dr.fma(r[2], r[2], r[5] * r[5])
    ok = sb2 > 0
    sb = dr.select(ok, dr.sqrt(dr.select(ok, sb2, 1.0)), 0.0)
    A0 = _unit(r[2], r[5])
    G0 = _unit(-r[6], r[7])
    upper = cb >= 0
    S = _unit(r[0] + r[4], r[3] - r[1])                   # e^{i(α+γ)}
    Dd = _unit(r[4] - r[0], -(r[1] + r[3]))                # e^{i(α-γ)}
    G0c = (G0[0], -G0[1])
    cur = tuple(dr.select(upper, u, v) for u, v in zip(_cmul(A0, G0), _cmul(A0, G0c)))
    tgt = tuple(dr.select(upper, u, v) for u, v in zip(S, Dd))
    z = _cmul(tgt, (cur[0], -cur[1]))                      # e^{iδ}: the correction of α ± γ
    pos = z[0] >= 0                                        # w = e^{iδ/2} (up to a sign that
    v = _unit(1.0 + dr.select(pos, z[0], -z[0]), dr.select(pos, z[1], -z[1]))   # matters only
    w = (dr.select(pos, v[0], -v[1]), dr.select(pos, v[1], v[0]))               # when sin β ~ ε)
    A = _cmul(A0, w)
    G = tuple(dr.select(upper, u, t) for u, t in zip(_cmul(G0, w), _cmul(G0, (w[0], -w[1]))))
    return A, (cb, sb), G


def _zrot(v, l, powers):
    """Rotation about z of band-l values ``v`` (list of 2l+1): the pair ``(m, -m)``
    turned by ``m·a``, with ``powers[m] = (cos ma, sin ma)``."""
    import drjit as dr
    out = list(v)
    for m in range(1, l + 1):
        c, s = powers[m]
        p, q = v[l + m], v[l - m]
        out[l + m] = dr.fma(c, p, -(s * q))
        out[l - m] = dr.fma(s, p, c * q)
    return out


def _sparse_apply(rows, v):
    return [_fma_sum((c, v[k]) for k, c in row) for row in rows]


def _fma_sum(pairs):
    """``Σ x·y`` over ``(x, y)`` pairs as a chain of fused multiply-adds (x may be a
    Python float: it stays a literal)."""
    import drjit as dr
    acc = None
    for x, y in pairs:
        acc = x * y if acc is None else dr.fma(x, y, acc)
    return acc


@lru_cache(maxsize=None)
def _generator_rows(n: int):
    """Sparse rows of the band-l generators ``L_k = d/dt D_l(exp(t [e_k]×))`` at
    ``t = 0`` (k = x, y, z), ``l = 1 .. n-1``: by linearity of the recursion,
    ``L_k^l = C_l (L_k^{l-1} ⊗ I + I ⊗ L_k^1) C_lᵀ``, with ``L_k^1`` the permuted
    ``[e_k]×``. Depends on l only."""
    out = {l: [] for l in range(1, n)}
    for k in range(3):
        K = np.zeros((3, 3))
        K[(k + 2) % 3, (k + 1) % 3], K[(k + 1) % 3, (k + 2) % 3] = 1.0, -1.0     # [e_k]×
        dprev = _band1(K)[None]
        for l in range(1, n):
            if l >= 2:
                C, I, Ia = _band_table(l)
                dprev = (_next_band(C, I, Ia, np.eye(3)[None], dprev)
                         + _next_band(C, I, Ia, _band1(K)[None], np.eye(2 * l - 1)[None]))
            G = np.where(np.abs(dprev[0]) < _J_DROP, 0.0, dprev[0])
            out[l].append(tuple(tuple((int(c), float(G[i, c])) for c in np.flatnonzero(G[i]))
                                for i in range(2 * l + 1)))
    return out


def _tangent(r, r0):
    """``ω`` with ``skew(R0ᵀ (R - R0)) = [ω]×``: zero-valued, it carries the derivative
    of R projected on the rotations at ``R0 = detach(R)``."""
    E = [x - y for x, y in zip(r, r0)]
    Om = lambda i, j: 0.5 * _fma_sum(  # noqa: E731
        [(r0[3 * k + i], E[3 * k + j]) for k in range(3)] + [(-r0[3 * k + j], E[3 * k + i]) for k in range(3)])
    return Om(2, 1), Om(0, 2), Om(1, 0)


def _rotate_lanes_drjit(r, cols, n):
    """The rotated coefficients (list of n² Floats) for per-lane rotations ``r`` (9
    Floats, row-major) of coefficients ``cols``: band 1 through ``D_1`` (the permuted
    R), bands ``l >= 2`` through ``Z(α) J_lᵀ Z(β) J_l Z(γ)`` (module docstring).
    Generic over the Float type; only ``*``, ``fma``, ``rsqrt``/``sqrt`` and ``select``.

    The angles come from ``R0 = detach(R)``. Where R carries derivatives they enter
    to first order through the generators: ``D(R) f ≈ D(R0) (f + Σ_k ω_k L_k f)``
    (:func:`_tangent`, :func:`_generator_rows`): the exact derivative of
    ``D(polar(R))``, smooth at every orientation (Euler angles are not)."""
    import drjit as dr
    out = [cols[0]]
    if n < 2:
        return out
    r0 = [dr.detach(v) for v in r]
    if any(dr.grad_enabled(v) for v in r):
        om = _tangent(r, r0)
        gens = _generator_rows(n)
        h = [cols[0]]
        for l in range(1, n):
            f = cols[l * l:(l + 1) * (l + 1)]
            Lf = [_sparse_apply(rows, f) for rows in gens[l]]
            for i, x in enumerate(f):
                for w, lf in zip(om, Lf):
                    if lf[i] is not None:
                        x = dr.fma(w, lf[i], x)
                h.append(x)
        cols = h
    return _apply_bands(r0, cols, n, out)


def _apply_bands(r, cols, n, out):
    """Append bands 1..n-1 of ``cols`` rotated by ``r`` (9 Floats, row-major) to ``out``:
    band 1 through ``D_1`` (the permuted R), bands ``l >= 2`` through
    ``Z(α) J_lᵀ Z(β) J_l Z(γ)`` with the ZYZ Euler angles of ``r``."""
    D1 = [[r[3 * _YZX[i] + _YZX[j]] for j in range(3)] for i in range(3)]
    out += [_fma_sum(zip(row, cols[1:4])) for row in D1]
    if n < 3:
        return out
    A, B, G = _euler_zyz(r)
    pw = {}
    for key, e in (("a", A), ("b", B), ("g", G)):
        p = [None, e]
        for _ in range(2, n):
            p.append(_cmul(p[-1], e))
        pw[key] = p
    J = _j_rows(n)
    for l in range(2, n):
        rows, cols_t = J[l]
        v = _zrot(cols[l * l:(l + 1) * (l + 1)], l, pw["g"])
        v = _zrot(_sparse_apply(rows, v), l, pw["b"])
        out += _zrot(_sparse_apply(cols_t, v), l, pw["a"])
    return out


def _rotation_lanes(R, Float):
    """Per-lane rotation entries ``R[r][c]`` (row-major list of 9) from a Dr.Jit 3×3
    matrix or 9 Floats (or 3 rows of 3), or None when R holds no Dr.Jit array."""
    import drjit as dr
    if dr.is_array_v(R) and dr.is_matrix_v(R):
        if tuple(dr.shape(R)[:2]) != (3, 3):
            raise ValueError(f"R: expected a Dr.Jit 3×3 matrix (Matrix3f), got shape {dr.shape(R)}")
        ents = [R[i, j] for i in range(3) for j in range(3)]
    elif dr.is_array_v(R):
        raise TypeError(f"R: expected a Dr.Jit Matrix3f or 9 Floats (row-major), got {type(R).__name__}")
    elif isinstance(R, (list, tuple)) and _is_drjit_rotation(R):
        rows = len(R) == 3 and all(isinstance(r, (list, tuple)) or (dr.is_array_v(r) and dr.depth_v(r) == 2)
                                   for r in R)
        ents = [v for row in R for v in row] if rows else list(R)
        if len(ents) != 9:
            raise ValueError(f"R: expected 9 Dr.Jit Floats (row-major 3×3), got {len(ents)} entries")
    else:
        return None
    for v in ents:
        if dr.is_array_v(v):
            if dr.depth_v(v) != 1:
                raise TypeError(f"R: each entry must be a 1-D Dr.Jit Float, got {type(v).__name__}")
            if dr.backend_v(v) != dr.backend_v(Float) or dr.type_v(v) != dr.type_v(Float):
                raise TypeError(f"R: backend/precision {dr.backend_v(v)}/{dr.type_v(v)} differs from the "
                                f"coefficients' {dr.backend_v(Float)}/{dr.type_v(Float)}; use one throughout")
        elif not isinstance(v, (int, float)):
            raise TypeError(f"R: entries must be Dr.Jit Floats or numbers, got {type(v).__name__}")
    return ents


def _is_drjit_rotation(R):
    import drjit as dr
    return dr.is_array_v(R) or (isinstance(R, (list, tuple)) and any(
        dr.is_array_v(v) or (isinstance(v, (list, tuple)) and any(dr.is_array_v(x) for x in v)) for v in R))


def _rotate_drjit(coeffs, R):
    import drjit as dr
    from .forms import aligned, finish, float_type, prepare
    P = prepare([coeffs], ["coeffs"])
    n = P.orders[0]
    cols = P.lane[0][1]
    ents = _rotation_lanes(R, P.Float)
    if ents is None:                           # numpy rotation(s): validated
        Rn = _check_rotation(R, "R", batch=True)
        if Rn.ndim == 2:                       # one rotation: its float64 blocks enter as literals
            out = []
            for l, D in enumerate(_bands_numpy(Rn, n)):
                f = cols[l * l:(l + 1) * (l + 1)]
                for row in D.tolist():
                    acc = _fma_sum((c, x) for c, x in zip(row, f) if c != 0.0)
                    out.append(acc if acc is not None else 0.0 * f[0])
            return _finish(P, out, n, finish)
        if Rn.ndim != 3:
            raise ValueError(f"R: numpy rotations with Dr.Jit coefficients must be [3, 3] or [N, 3, 3], "
                             f"got shape {Rn.shape}")
        dt = np.float64 if dr.type_v(P.Float) == dr.VarType.Float64 else np.float32
        ents = [P.Float(aligned(Rn[:, i, j], dt)) for i in range(3) for j in range(3)]
    if any(dr.is_diff_v(v) for v in ents if dr.is_array_v(v)) and not dr.is_diff_v(P.Float):
        P.Float = float_type(dr.backend_v(P.Float), dr.type_v(P.Float) == dr.VarType.Float64, ad=True)
        cols = [P.Float(v) for v in cols]
        if P.Tensor is not None:
            P.Tensor = dr.tensor_t(P.Float)
    ents = [v if type(v) is P.Float else P.Float(v) for v in ents]
    widths = {dr.width(v) for v in ents} - {1}
    if len(widths) > 1 or (widths and P.width != 1 and widths != {P.width}):
        raise ValueError(f"R: per-lane rotations of width {sorted(widths)} do not match the coefficients' "
                         f"width {P.width} (each must be N or 1)")
    return _finish(P, _rotate_lanes_drjit(ents, cols, n), n, finish)


def _finish(P, out, n, finish):
    import drjit as dr
    if P.kind == "soa":
        return out
    P.width = max([P.width] + [dr.width(v) for v in out if dr.is_array_v(v)])
    return finish(P, out, n * n)


# ----------------------------------------------------------------------------- public
def sh_rotate(coeffs, R):
    """Rotate SH coefficient vectors: the coefficients of ``g(ω) = f(Rᵀ ω)``.

    Forms (``n`` = the coefficients' order, ``1 ≤ n ≤ MAX_ORDER``):

    * numpy ``coeffs [..., n²]`` with a numpy ``R [3, 3]`` or per-item ``R [..., 3, 3]``
      (batch shapes broadcast): numpy result (float32 for float32/16 input, else
      float64), equal to ``sh_rotation(R, n) @ f`` per item;
    * Dr.Jit ``coeffs`` as a list of ``n²`` Floats of width N or 1 (structure of arrays)
      or a ``TensorXf``/``TensorXf64 [N, n²]``, with ``R`` one of: a Dr.Jit ``Matrix3f``
      / ``Matrix3f64`` of width N or 1; a list of 9 Floats (row-major) or of 3 rows of 3;
      a numpy ``[3, 3]`` (one rotation: its float64 blocks enter the kernel as
      constants); a numpy ``[N, 3, 3]`` (per lane). Per-lane rotations are applied lane
      by lane with Dr.Jit arithmetic (Euler angles and constant tables, module
      docstring); derivatives reach the coefficients and R. The result has the
      coefficients' form, backend and precision (the AD type if R or the
      coefficients are AD) and stays lazy.

    numpy rotations are validated (finite, orthogonal to 1e-6, ``det R = +1``; then
    snapped to the nearest rotation); Dr.Jit rotations are not (module docstring).

    Per-lane kernels: ~(2l+1)² operations per band (module docstring; compile times
    in ``docs/bench/compile_times.md``).
    """
    import drjit as dr
    from .forms import check_form
    check_form(coeffs, "coeffs")
    jit = dr.is_array_v(coeffs) or (isinstance(coeffs, (list, tuple)) and any(dr.is_array_v(v) for v in coeffs))
    if not jit:
        if _is_drjit_rotation(R):
            raise TypeError("R: a Dr.Jit rotation with numpy coefficients; pass the coefficients as Dr.Jit "
                            "Floats / a tensor, or R as a numpy [3, 3] / [..., 3, 3] array")
        return _rotate_numpy(coeffs, R)
    return _rotate_drjit(coeffs, R)
