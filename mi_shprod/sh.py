r"""Real spherical harmonics: conventions, basis evaluation and Legendre tables.

Conventions (every module of mi_shprod follows these)
----------------------------------------------------
* **Order** ``n`` means bands ``l = 0 .. n-1``: ``n**2`` coefficients.
* **Flat index** ``i = l*l + l + m`` for ``-l <= m <= l``.
* **Basis** exactly the paper's Eq. 1-3 (real, orthonormal on the sphere)::

      y_l^m = sqrt(2) K_l^|m| P_l^|m|(cos θ) cos(m φ)     m > 0
      y_l^0 =         K_l^0   P_l^0(cos θ)
      y_l^m = sqrt(2) K_l^|m| P_l^|m|(cos θ) sin(|m| φ)   m < 0

  with ``K_l^m = sqrt((2l+1)/(4π) (l-m)!/(l+m)!)`` and ``P_l^m`` *without*
  the Condon-Shortley phase (the paper's ``(-1)^m`` in ``N_l^m`` cancels the one
  in ``P_l^m``). Hence ``y_1^{-1} = +c·y``, ``y_1^0 = +c·z``, ``y_1^1 = +c·x``
  with ``c = sqrt(3/(4π))``.
* **Angles** θ is the polar angle from +z, φ the azimuth from +x toward +y.
* **Mitsuba directions** a world-space direction ``d = (x, y, z)`` is used as is:
  ``θ = acos(z)``, ``φ = atan2(y, x)``. SH coefficients of lighting, visibility
  and BRDFs are all expressed in *world* coordinates this way. (Mitsuba's
  ``envmap`` is Y-up in its own local frame: :mod:`mi_shprod.geometry` holds that
  frame and the map from its pixels through the emitter's ``to_world`` to world
  directions, which the lighting projection and the scene generator both use.)
* **Normalization** orthonormal: ``∫ y_i y_j dΩ = δ_ij``; so ``∫ F dΩ = 2 sqrt(π) f_0``
  and ``∫ F G dΩ = <f, g>`` (paper Eq. 7-8).

Evaluation uses the stable normalized recurrence of the
``Q_l^m = K_l^m P_l^m / sin^m θ`` polynomials together with
``sin^m θ (cos mφ, sin mφ) = (Re, Im)(x + i y)^m``, so there is no division,
no trigonometric call and no pole singularity; it is accurate in float64 to
beyond n = 64 (tested) and free of overflow/underflow there in float32.
:func:`legendre_q` (with :func:`legendre_column` and the constants of
:func:`recurrence_coeffs`) is the package's only Legendre recurrence: the basis,
the ``C_l^m`` tables (:func:`legendre_table`), the Dr.Jit product kernel's rows and
the Gauss–Legendre nodes of :mod:`mi_shprod.quadrature` all use it.

Largest order
-------------
``MAX_ORDER = 64`` is the largest SH order accepted for an input or a basis
(:func:`check_order`; products, :func:`eval_sh`, the Gaunt tensor and the
integrator's order properties all use it). It is set by what the Dr.Jit
product kernel compiles in bounded time: the first-call compile time of a
k = 3 ``product_integral`` grows steeply with the order, and beyond 64 it is no
longer bounded in practice (the measured times are in
``docs/bench/compile_times.md``). Internal full-order products and grid
analyses (order up to ``n_G = Σn_i - k + 1``) are not limited by it.

Coefficient errors
------------------
:func:`relative_error` is the package's one relative L2 error of coefficient
arrays (the benchmarks, the validation and the tests all report it).
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

SQRT2 = math.sqrt(2.0)
SQRT4PI = 2.0 * math.sqrt(math.pi)   # 2√π = 1 / y_0^0: the DC coefficient of the constant 1
Y00 = 0.5 / math.sqrt(math.pi)       # y_0^0 = Q_0^0 = 1 / (2√π)
MAX_ORDER = 64   # largest accepted SH order (see the module docstring)


def sh_index(l: int, m: int) -> int:
    """Flat index of (l, m): ``l*l + l + m``."""
    return l * l + l + m


def sh_lm(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Arrays (l, m) of length n**2 in flat-index order."""
    ls = np.concatenate([np.full(2 * l + 1, l) for l in range(n)]) if n else np.zeros(0, int)
    ms = np.concatenate([np.arange(-l, l + 1) for l in range(n)]) if n else np.zeros(0, int)
    return ls.astype(np.int64), ms.astype(np.int64)


def order_of(ncoeffs: int, name: str = "coeffs") -> int:
    """SH order n such that n**2 == ncoeffs, else a ValueError naming ``name``."""
    n = int(round(math.sqrt(ncoeffs)))
    if ncoeffs < 1 or n * n != ncoeffs:
        raise ValueError(f"{name}: the coefficient count must be a perfect square n**2 "
                         f"(n >= 1, bands l = 0..n-1); got {ncoeffs}")
    return n


def check_order(n, name: str = "n") -> int:
    """``n`` as an int in ``[1, MAX_ORDER]``, else an error naming ``name``."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise TypeError(f"{name}: SH order must be an integer in [1, MAX_ORDER={MAX_ORDER}], got {n!r}")
    n = int(n)
    if n < 1 or n > MAX_ORDER:
        raise ValueError(f"{name}: SH order must be in [1, MAX_ORDER={MAX_ORDER}], got {n}"
                         + (" (higher orders do not compile in bounded time)" if n > MAX_ORDER else ""))
    return n


@lru_cache(maxsize=None)
def recurrence_coeffs(n: int, m: int) -> tuple:
    """The three-term recurrence constants of column m (float64, as Python floats):
    ``((a_l, b_l) for l = m+2 .. n-1)`` with
    ``a_l = sqrt((4l² - 1)/(l² - m²))``, ``b_l = sqrt(((l-1)² - m²)/(4(l-1)² - 1))``."""
    l = np.arange(m + 2, n, dtype=np.float64)
    a = np.sqrt((4 * l * l - 1) / (l * l - m * m))
    b = np.sqrt(((l - 1) ** 2 - m * m) / (4 * (l - 1) ** 2 - 1))
    return tuple(zip(a.tolist(), b.tolist()))


def legendre_column(n: int, m: int, z, qmm):
    """Yield ``Q_l^m(z)`` for ``l = m .. n-1`` from the diagonal value ``qmm = Q_m^m``:
    ``Q_{m+1}^m = sqrt(2m+3) z Q_m^m``, ``Q_l^m = a_l (z Q_{l-1}^m - b_l Q_{l-2}^m)``
    (:func:`recurrence_coeffs`). Generic over the array type (numpy, Dr.Jit, floats);
    the sin θ factor of :func:`legendre_q` is in ``qmm`` and carries through."""
    yield qmm
    if m + 1 < n:
        q0, q1 = qmm, (math.sqrt(2 * m + 3) * z) * qmm
        yield q1
        for a, b in recurrence_coeffs(n, m):
            q0, q1 = q1, a * (z * q1 - b * q0)
            yield q1


def legendre_q(n: int, z, s=None, q00=None) -> dict:
    """The normalized associated Legendre functions for ``m <= l < n``, as a dict
    ``{(l, m): value}``:

    * ``s=None``: ``Q_l^m(z)`` with ``K_l^m P_l^m(z) = Q_l^m(z) sin^m θ`` (polynomials,
      no pole singularity; :func:`eval_sh` supplies ``sin^m θ`` through ``(x + iy)^m``);
    * ``s = sin θ``: ``C_l^m = K_l^m P_l^m(cos θ) = Q_l^m s^m``, the factor ``s`` folded
      into each diagonal step (``C_m^m = (sqrt((2m+1)/(2m)) s) C_{m-1}^{m-1}``).

    The one normalized recurrence of the package: it works on numpy arrays, Dr.Jit
    arrays and Python floats alike (``*`` and ``-`` only). ``q00`` is ``Q_0^0`` in the
    caller's type: the Python float ``1/sqrt(4π)`` by default (constants stay
    literals for Dr.Jit kernels), e.g. ``Y00 + 0 * z`` for an array of z's shape.
    """
    out = {}
    mm = Y00 if q00 is None else q00
    for m in range(n):
        if m > 0:
            d = math.sqrt((2 * m + 1) / (2 * m))
            mm = mm * d if s is None else (d * s) * mm
        for l, q in enumerate(legendre_column(n, m, z, mm), start=m):
            out[(l, m)] = q
    return out


def _eval_generic(n: int, x, y, z):
    """Basis list (flat order) from Cartesian components; generic over array type."""
    Q = legendre_q(n, z, q00=Y00 + 0 * z)   # Q_0^0 broadcast to z's shape/type
    # (c_m, s_m) = Re/Im (x + i y)^m
    cs = [(1.0 + 0 * x, 0 * x)]
    for m in range(1, n):
        c, s = cs[-1]
        cs.append((c * x - s * y, c * y + s * x))
    out = [None] * (n * n)
    for l in range(n):
        out[sh_index(l, 0)] = Q[(l, 0)]
        for m in range(1, l + 1):
            q = SQRT2 * Q[(l, m)]
            out[sh_index(l, m)] = q * cs[m][0]
            out[sh_index(l, -m)] = q * cs[m][1]
    return out


def eval_sh(n: int, d):
    """Real SH basis of order ``n`` (``n**2`` functions) at unit directions ``d``.

    ``d`` may be
      * a numpy array shaped ``[..., 3]`` -> numpy array ``[..., n**2]``
        (float64 unless ``d`` is float32);
      * a Dr.Jit 3D array (``mi.Vector3f``, ``dr.llvm.Array3f64``, ...) -> a list of
        ``n**2`` Dr.Jit Float arrays of the same backend and precision (lazy).

    Directions are not renormalized. See the module docstring for conventions.
    """
    n = check_order(n, "n")
    if isinstance(d, np.ndarray) or isinstance(d, (list, tuple)):
        d = np.asarray(d)
        if d.shape[-1:] != (3,):
            raise ValueError(f"d: expected an array shaped [..., 3], got shape {d.shape}")
        if not np.issubdtype(d.dtype, np.floating):
            d = d.astype(np.float64)
        vals = _eval_generic(n, d[..., 0], d[..., 1], d[..., 2])
        return np.stack([np.broadcast_to(v, d.shape[:-1]) for v in vals], axis=-1)
    import drjit as dr
    if not (dr.is_array_v(d) and dr.size_v(d) == 3):
        raise TypeError(f"d: expected a numpy [..., 3] array or a Dr.Jit 3D vector, got {type(d)}")
    out = _eval_generic(n, d.x, d.y, d.z)
    N = dr.width(d)
    Float = type(d.x)
    # constant terms (l = 0, literal folding) come back width-1: give every entry N lanes
    return [v if dr.width(v) == N else dr.full(Float, v, N) if isinstance(v, float) else v + dr.zeros(Float, N)
            for v in out]


@lru_cache(maxsize=None)
def legendre_table(n: int, x_bytes: bytes) -> np.ndarray:
    """C[i, l, m] = K_l^m P_l^m(x_i) (m >= 0; zero for m > l), float64.

    This is the paper's C_l^m(θ_i) of Eq. 21 at nodes ``x_i = cos θ_i``.
    (``x_bytes`` is ``x.tobytes()`` of a float64 array, for caching.)
    """
    x = np.frombuffer(x_bytes, dtype=np.float64)
    s = np.sqrt(np.maximum(0.0, 1.0 - x * x))
    Q = legendre_q(n, x, q00=Y00 + 0 * x)
    C = np.zeros((x.size, n, n))
    for l in range(n):
        for m in range(l + 1):
            C[:, l, m] = Q[(l, m)] * s ** m
    C.setflags(write=False)
    return C



def relative_error(x, ref, axis=None, scale=None):
    """The relative L2 error ``‖x − ref‖ / ‖ref‖`` of coefficient arrays, in float64.

    ``axis=None``: one figure over all entries (a float). ``axis=k``: the norms are
    taken along axis ``k``, one figure per remaining index (an array; e.g.
    ``axis=1`` on ``[N, n²]`` sets gives one error per set). Where ``‖ref‖`` is zero
    the relative error is undefined and the result is NaN, so that callers can
    drop such sets rather than divide by zero. ``scale``: divide by it instead of
    ``‖ref‖`` (a positive float, or one per remaining index), e.g. the size of a
    whole product when the reference output itself may cancel to zero.
    """
    x = np.asarray(x, dtype=np.float64)
    ref = np.asarray(ref, dtype=np.float64)
    if x.shape != ref.shape:
        raise ValueError(f"x: shape {x.shape} differs from the reference's {ref.shape}")
    num = np.linalg.norm(x - ref, axis=axis)
    if scale is not None:
        out = num / np.asarray(scale, dtype=np.float64)
    else:
        den = np.linalg.norm(ref, axis=axis)
        with np.errstate(divide="ignore", invalid="ignore"):
            out = np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)
    return float(out) if axis is None else out
