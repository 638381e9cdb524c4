r"""Spherical grids (SphGrid): Gauss–Legendre in θ × uniform φ, and their tables.

A grid of resolution ``N_theta × N_phi`` (paper Section 5.1) has nodes

* ``cos θ_i = x_i``: the roots of the Legendre polynomial ``P_{N_theta}``, sorted
  descending (θ ascending from the north pole), with Gauss–Legendre weights
  ``ω_i = 2 / ((1 - x_i²) P'_{N_theta}(x_i)²)`` (Eq. 31);
* ``φ_j = 2π j / N_phi``, ``j = 0..N_phi-1``.

Tables (computed once in float64, cached per resolution; the Dr.Jit kernels
convert them to the working precision once per backend/dtype):

* ``C[i, l, m] = K_l^m P_l^m(x_i)`` for ``m >= 0`` (Eq. 21, see :mod:`mi_shprod.sh`);
* ``R[j, m + n - 1] = R_m(φ_j)`` (1, √2 cos mφ, √2 sin |m|φ);
* ``weights[i] = ω_i``.

``forward`` is the separable SH → grid synthesis (Eq. 25), ``inverse`` the
grid → order-p SH analysis (Eq. 37). They are exact under the conditions of
:mod:`mi_shprod.resolution`. A round trip of an order-p function is exact up
to ``SphGrid.max_exact_order = min(N_theta, ⌊(N_phi + 1)/2⌋)``
(:func:`mi_shprod.resolution.round_trip_order`); ``inverse(values, p)`` with a
larger p returns aliased coefficients of the grid's quadrature sums (the
approximate analysis): ``exact=True`` raises a ``ValueError`` naming the
grid's largest exact order instead, ``exact=False`` asks for the approximate
analysis silently, and the default (``exact=None``) computes it with a
``RuntimeWarning`` (the default warns rather than raises because approximate
grid references, e.g. in the tests, use it on purpose). The tables and
conversions take any order up to the grid limit
(:data:`mi_shprod.resolution.MAX_T`), not only input orders up to
``sh.MAX_ORDER``: full-order products go beyond it. The numpy methods here are
the float64 reference implementation; :mod:`mi_shprod.kernel` is the vectorized
Dr.Jit one.

Nodes come from Newton's method on the three-term recurrence started from
Tricomi's asymptotic estimate, polished to float64 round-off; checked against
``numpy.polynomial.legendre.leggauss`` and ``scipy.special.roots_legendre`` in the
tests for N up to 512.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from .resolution import grid_shape, round_trip_order, MAX_T
from .sh import legendre_table, order_of


def _table_order(n, name: str = "n") -> int:
    """An order for grid tables: an int in [1, MAX_T] (full-order products exceed
    ``sh.MAX_ORDER``)."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise TypeError(f"{name}: SH order must be an integer >= 1, got {n!r}")
    n = int(n)
    if n < 1 or n > MAX_T:
        raise ValueError(f"{name}: SH order must be in [1, {MAX_T}] for grid tables, got {n}")
    return n


def _legendre_and_derivative(n: int, x: np.ndarray):
    """(P_n(x), P_n'(x)) by the three-term recurrence."""
    p0, p1 = np.ones_like(x), x.copy()
    for j in range(2, n + 1):
        p0, p1 = p1, ((2 * j - 1) * x * p1 - (j - 1) * p0) / j
    return p1, n * (x * p1 - p0) / (x * x - 1.0)


@lru_cache(maxsize=None)
def gauss_legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(x, w): the n Gauss–Legendre nodes (descending) and weights, float64."""
    if n < 1:
        raise ValueError(f"n_theta: Gauss–Legendre needs at least 1 node, got {n}")
    k = np.arange(1, n + 1, dtype=np.float64)
    # Tricomi's initial guess, descending in x
    x = np.cos(math.pi * (k - 0.25) / (n + 0.5)) * (1 - (n - 1) / (8.0 * n ** 3))
    for _ in range(100):
        p1, dp = _legendre_and_derivative(n, x)
        dx = p1 / dp
        x = x - dx
        if np.max(np.abs(dx)) < 1e-16:
            break
    _, dp = _legendre_and_derivative(n, x)  # at the converged nodes
    w = 2.0 / ((1.0 - x * x) * dp * dp)
    # enforce exact symmetry x_{n-1-i} = -x_i
    x = 0.5 * (x - x[::-1])
    w = 0.5 * (w + w[::-1])
    if n % 2 == 1:
        x[n // 2] = 0.0
    x.setflags(write=False)
    w.setflags(write=False)
    return x, w


@lru_cache(maxsize=None)
def azimuth_table(n_phi: int, n: int) -> np.ndarray:
    """R[j, m + n - 1] = R_m(φ_j) for |m| < n, float64 (paper Eq. 21)."""
    phi = 2.0 * math.pi * np.arange(n_phi) / n_phi
    R = np.empty((n_phi, 2 * n - 1))
    for m in range(-(n - 1), n):
        if m == 0:
            R[:, n - 1] = 1.0
        elif m > 0:
            R[:, m + n - 1] = math.sqrt(2.0) * np.cos(m * phi)
        else:
            R[:, m + n - 1] = math.sqrt(2.0) * np.sin(-m * phi)
    R.setflags(write=False)
    return R


class SphGrid:
    """A spherical grid ``SphGrid(t)`` (N_theta = ceil(t/2), N_phi = t) or
    ``SphGrid(n_theta, n_phi)``.

    Attributes ``n_theta``, ``n_phi``, ``x`` (cos θ_i), ``theta``, ``phi``,
    ``weights`` (ω_i) are float64 numpy arrays; :meth:`legendre` and
    :meth:`azimuth` give the C and R tables, :meth:`directions` the grid points.
    """

    def __init__(self, t, n_phi=None):
        if n_phi is None:
            self.n_theta, self.n_phi = grid_shape(t)
        else:
            self.n_theta, self.n_phi = grid_shape((t, n_phi))
        self.x, self.weights = gauss_legendre(self.n_theta)
        self.theta = np.arccos(np.clip(self.x, -1, 1))
        self.phi = 2.0 * math.pi * np.arange(self.n_phi) / self.n_phi

    def __repr__(self):
        return f"SphGrid(n_theta={self.n_theta}, n_phi={self.n_phi})"

    @property
    def shape(self):
        return (self.n_theta, self.n_phi)

    @property
    def max_exact_order(self) -> int:
        """Largest order p whose round trip SH → grid → SH is exact on this grid:
        ``min(N_theta, ⌊(N_phi + 1)/2⌋)`` (:func:`mi_shprod.resolution.round_trip_order`)."""
        return round_trip_order(self.n_theta, self.n_phi)

    def legendre(self, n: int) -> np.ndarray:
        """C[i, l, m] = C_l^m(θ_i), m >= 0, shape [N_theta, n, n] (float64)."""
        return legendre_table(_table_order(n), np.ascontiguousarray(self.x).tobytes())

    def azimuth(self, n: int) -> np.ndarray:
        """R[j, m + n - 1] = R_m(φ_j), shape [N_phi, 2n - 1] (float64)."""
        return azimuth_table(self.n_phi, _table_order(n))

    def directions(self) -> np.ndarray:
        """Unit directions of the grid points, shape [N_theta, N_phi, 3]."""
        st = np.sqrt(np.maximum(0.0, 1 - self.x ** 2))[:, None]
        return np.stack([st * np.cos(self.phi)[None], st * np.sin(self.phi)[None],
                         np.broadcast_to(self.x[:, None], (self.n_theta, self.n_phi))], -1)

    def quadrature_weights(self) -> np.ndarray:
        """Per-point weights ω_i · 2π/N_phi, shape [N_theta, N_phi]: ∫F dΩ ≈ Σ w F."""
        return np.repeat(self.weights[:, None] * (2 * math.pi / self.n_phi), self.n_phi, 1)

    # -- reference (float64 numpy) conversions ------------------------------
    def _cr(self, n):
        """Dense separable factors: Cm[i, l, k] = C_l^{|m_k|}(θ_i) masked to |m_k| <= l."""
        C = self.legendre(n)
        ms = np.arange(-(n - 1), n)
        Cm = C[:, :, np.abs(ms)]                       # [Nθ, n(l), 2n-1(m)]
        Cm = Cm * (np.arange(n)[:, None] >= np.abs(ms)[None, :])
        return Cm, self.azimuth(n)

    def _s_index(self, n):
        from .sh import sh_lm
        ls, ms = sh_lm(n)
        return ls, ms + n - 1

    def forward(self, coeffs):
        """SH → grid values (Eq. 25). ``coeffs`` numpy [..., n²] → [..., N_theta, N_phi].

        Dr.Jit inputs: use :func:`mi_shprod.product` / :mod:`mi_shprod.kernel`.
        """
        coeffs = np.asarray(coeffs)
        n = order_of(coeffs.shape[-1], "coeffs")
        Cm, R = self._cr(n)
        ls, mk = self._s_index(n)
        F = np.zeros(coeffs.shape[:-1] + (n, 2 * n - 1), dtype=np.result_type(coeffs, np.float64))
        F[..., ls, mk] = coeffs
        s = np.einsum("...lk,ilk->...ik", F, Cm)      # s_m(θ_i)
        return np.einsum("...ik,jk->...ij", s, R)

    def inverse(self, values, p: int, exact=None):
        """Grid values [..., N_theta, N_phi] → order-p SH coefficients [..., p²] (Eq. 37).

        ``exact``: for ``p > max_exact_order`` (the round trip of an order-p
        function would alias) ``True`` raises a ``ValueError``, ``False``
        returns the approximate analysis (the grid's quadrature sums, as the
        approximate product variant uses them), ``None`` (default) returns it
        with a ``RuntimeWarning``.
        """
        values = np.asarray(values)
        if values.ndim < 2 or values.shape[-2:] != self.shape:
            raise ValueError(f"values: expected trailing shape {self.shape}, got {values.shape}")
        p = _table_order(p, "p")
        q = self.max_exact_order
        if p > q and exact is not False:
            msg = (f"p: order {p} is beyond what {self!r} analyses exactly; its largest exact "
                   f"order is {q} (exact needs N_theta >= p and N_phi >= 2p - 1)")
            if exact:
                raise ValueError(msg + "; use a finer grid, or exact=False for the approximate "
                                 "(aliased) analysis")
            import warnings
            warnings.warn(msg + ": the result is the approximate (aliased) analysis; pass "
                          "exact=False to ask for it or exact=True to refuse it", RuntimeWarning,
                          stacklevel=2)
        Cm, R = self._cr(p)
        s = np.einsum("...ij,jk->...ik", values, R) * (2 * math.pi / self.n_phi)
        g = np.einsum("...ik,ilk,i->...lk", s, Cm, self.weights)
        ls, mk = self._s_index(p)
        return g[..., ls, mk]
