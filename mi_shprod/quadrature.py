r"""Quadrature on the sphere: Gauss–Legendre nodes, spherical grids (SphGrid) and
every Gauss–Legendre(cos θ) × uniform-φ direction set of the package.

Gauss–Legendre
--------------
:func:`gauss_legendre` gives the ``n`` nodes ``x_i`` (the roots of ``P_n``, sorted
descending: θ ascending from the north pole) and weights
``ω_i = 2 / ((1 - x_i²) P'_n(x_i)²)`` (paper Eq. 31), by Newton's method on the
normalized Legendre recurrence of :mod:`mi_shprod.sh` started from Tricomi's
asymptotic estimate, polished to float64 round-off (checked against
``numpy.polynomial.legendre.leggauss`` and ``scipy.special.roots_legendre`` in the
tests for N up to 512). :func:`gauss_legendre_01` is the same rule on ``[0, 1]``.

Direction sets
--------------
:func:`sphere_rule` is the one product rule on the sphere: ``N_θ`` Gauss–Legendre
nodes in ``cos θ`` × ``N_φ`` uniform azimuths ``φ_j = 2π (j + o) / N_φ`` (offset
``o`` in steps), weights ``ω_i · 2π/N_φ``. It integrates spherical polynomials of
degree ``<= min(2 N_θ - 1, N_φ - 1)`` exactly (any offset; any rotation ``frame``
of the rule). Its users: :meth:`SphGrid.directions` (the product grid), the
per-band rotation matrices of the lighting, the visibility rule (half-step
offset), :func:`project_on_sphere` (the SH projection of a function of
directions: an environment's sky, the scene generator's band-limited maps),
and, with caller-supplied θ nodes and weights and a frame, the BRDF lobe rules
(graded toward the lobe's pole) and the sun disk of a ``sunsky``.
:func:`product_directions` turns any (θ nodes × φ nodes) product into unit
directions, optionally in a rotated frame (the envmap's local frame of
:mod:`mi_shprod.geometry` is one).

Spherical grids
---------------
A grid of resolution ``N_theta × N_phi`` (paper Section 5.1) has nodes
``cos θ_i = x_i`` (Gauss–Legendre) and ``φ_j = 2π j / N_phi``. Tables (computed
once in float64, cached per resolution; the Dr.Jit kernels convert them to the
working precision once per backend/dtype):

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
"""
from __future__ import annotations

import math
import warnings
from functools import lru_cache

import numpy as np

from .resolution import grid_shape, round_trip_order, MAX_T
from .sh import Y00, eval_sh, legendre_column, legendre_table, order_of, sh_lm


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
    """(P_n(x), P_n'(x)) from the normalized recurrence (``Q_l^0 = K_l P_l``, sh)."""
    q0 = q1 = None
    for q in legendre_column(n + 1, 0, x, Y00 + 0 * x):
        q0, q1 = q1, q
    p1 = q1 / math.sqrt((2 * n + 1) / (4 * math.pi))
    p0 = q0 / math.sqrt((2 * n - 1) / (4 * math.pi))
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


def gauss_legendre_01(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(v, w): the n-node Gauss–Legendre rule on [0, 1] (descending), float64."""
    x, w = gauss_legendre(n)
    return 0.5 * (x + 1.0), 0.5 * w


def product_directions(z, s, phi, frame=None) -> np.ndarray:
    """Unit directions ``[N_θ, N_φ, 3]`` of the nodes (θ_i, φ_j), from
    ``z = cos θ_i``, ``s = sin θ_i`` and ``phi``: ``(s cos φ, s sin φ, z)`` in the
    conventions of :mod:`mi_shprod.sh`; with ``frame`` (3×3) the rule is rotated,
    ``d = frame @ d`` (its columns are the images of x, y and the pole z)."""
    z, s, phi = (np.asarray(a, dtype=np.float64) for a in (z, s, phi))
    d = np.stack([s[:, None] * np.cos(phi)[None], s[:, None] * np.sin(phi)[None],
                  np.broadcast_to(z[:, None], (z.size, phi.size))], -1)
    if frame is None:
        return d
    F = np.asarray(frame, dtype=np.float64)
    return d[..., :1] * F[:, 0] + d[..., 1:2] * F[:, 1] + d[..., 2:] * F[:, 2]


def sphere_rule(theta, n_phi: int, phi_offset: float = 0.0, frame=None):
    """The product rule θ nodes × ``n_phi`` uniform azimuths on the whole sphere.

    ``theta``: an int ``N_θ`` (Gauss–Legendre in ``cos θ``: :func:`gauss_legendre`),
    or a pair ``(θ_i, w_i)`` of caller-chosen polar nodes and weights (the
    ``sin θ`` included, e.g. a rule graded toward the pole). Azimuths
    ``φ_j = 2π (j + phi_offset) / n_phi``; ``frame`` rotates the rule
    (:func:`product_directions`). Returns ``(dirs [N_θ·n_phi, 3], weights
    [N_θ·n_phi])``, θ-major, with ``∫ F dΩ ≈ Σ_k weights_k F(dirs_k)``; for int
    ``theta`` exact for spherical polynomials of degree ``<= min(2 N_θ - 1, n_phi - 1)``.
    """
    if isinstance(theta, (int, np.integer)):
        z, w = gauss_legendre(int(theta))
        s = np.sqrt(np.maximum(0.0, 1 - z * z))
    else:
        th, w = (np.asarray(a, dtype=np.float64) for a in theta)
        z, s = np.cos(th), np.sin(th)
    phi = 2 * math.pi * (np.arange(n_phi) + phi_offset) / n_phi
    d = product_directions(z, s, phi, frame).reshape(-1, 3)
    return d, np.repeat(w * (2 * math.pi / n_phi), n_phi)


def project_on_sphere(func, n: int, n_theta: int, n_phi: int, phi_offset: float = 0.5,
                      chunk: int = 1 << 15):
    """Order-``n`` SH projection of a function of directions by :func:`sphere_rule`
    (``n_theta`` Gauss–Legendre nodes in cos θ × ``n_phi`` azimuths offset by
    ``phi_offset`` steps).

    ``func(d [K, 3]) -> [C, K]``: the function's ``C`` channels at unit directions
    (conventions of :mod:`mi_shprod.sh`), called on ``chunk`` directions at a time.
    Returns ``(coeffs [C, n²], energy [C])`` in float64, ``energy = ∫ f_c² dΩ`` by
    the same rule. Exact for a band-limited ``f`` of order ``p`` when the rule is
    exact for degree ``p + n - 2`` (``2 n_theta - 1`` and ``n_phi - 1`` at least that).
    """
    dirs, w = sphere_rule(n_theta, n_phi, phi_offset=phi_offset)
    coeffs, energy = None, None
    for s0 in range(0, dirs.shape[0], chunk):
        d = dirs[s0:s0 + chunk]
        Lv = np.asarray(func(d), dtype=np.float64)
        ww = w[s0:s0 + chunk]
        c = np.einsum("cn,n,ni->ci", Lv, ww, eval_sh(n, d))
        e = np.einsum("cn,n->c", Lv * Lv, ww)
        coeffs = c if coeffs is None else coeffs + c
        energy = e if energy is None else energy + e
    return coeffs, energy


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
        return sphere_rule(self.n_theta, self.n_phi)[0].reshape(self.n_theta, self.n_phi, 3)

    def quadrature_weights(self) -> np.ndarray:
        """Per-point weights ω_i · 2π/N_phi, shape [N_theta, N_phi]: ∫F dΩ ≈ Σ w F."""
        return sphere_rule(self.n_theta, self.n_phi)[1].reshape(self.n_theta, self.n_phi)

    # -- reference (float64 numpy) conversions ------------------------------
    def _cr(self, n):
        """Dense separable factors: Cm[i, l, k] = C_l^{|m_k|}(θ_i) masked to |m_k| <= l."""
        C = self.legendre(n)
        ms = np.arange(-(n - 1), n)
        Cm = C[:, :, np.abs(ms)]                       # [Nθ, n(l), 2n-1(m)]
        Cm = Cm * (np.arange(n)[:, None] >= np.abs(ms)[None, :])
        return Cm, self.azimuth(n)

    def _s_index(self, n):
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
            warnings.warn(msg + ": the result is the approximate (aliased) analysis; pass "
                          "exact=False to ask for it or exact=True to refuse it", RuntimeWarning,
                          stacklevel=2)
        Cm, R = self._cr(p)
        s = np.einsum("...ij,jk->...ik", values, R) * (2 * math.pi / self.n_phi)
        g = np.einsum("...ik,ilk,i->...lk", s, Cm, self.weights)
        ls, mk = self._s_index(p)
        return g[..., ls, mk]
