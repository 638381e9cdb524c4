r"""Batches of SH coefficient inputs that look like rendering, for the benchmarks.

Every generator returns a float64 numpy array ``[N, n²]`` (one row = one input
set member, flat index ``l*l + l + m``, the conventions of :func:`mi_shprod.eval_sh`)
and takes a ``numpy.random.Generator`` first, so batches are reproducible.

Families
--------
* :func:`uniform`: coefficients uniform in [-1, 1] (the paper's Fig. 5 inputs).
* :func:`caps`: binary spherical caps ``[ω·d >= cos α]`` in random directions.
* :func:`half_spaces`: caps with α = 90° (``[ω·d >= 0]``: a horizon).
* :func:`blockers`: visibility at a shading point: the product of the
  complements of 1..4 random caps (blockers) in the hemisphere of a random
  normal, optionally times that normal's horizon half-space.
* :func:`clamped_cosine`: ``max(0, d·ω)``.
* :func:`phong`: Phong lobes ``max(0, r·ω)^s`` (integer s drawn log-uniformly).
* :func:`hdr_lighting`: an environment with a bright lobe (a spherical
  Gaussian ``A·exp(λ(d·ω - 1))``) over a constant ambient, the radiance
  spanning ``dynamic_range`` (10^4 by default: ambient 1, peak 10^4).
* :func:`scene_inputs`: one rendering-like input per slot for a k-product:
  lighting × BRDF lobe × visibilities (the shadow-field case).

Projection (how accurate the coefficients are)
---------------------------------------------
* Functions that are *zonal* about a direction ``d`` (caps, half-spaces,
  clamped cosines, Phong lobes, the lighting lobe) use the exact rotation of
  zonal harmonics, ``f_lm = g_l y_lm(d)`` with ``g_l = 2π ∫_{-1}^{1} g(x) P_l(x) dx``
  (addition theorem), and compute ``g_l`` by Gauss–Legendre quadrature on the
  interval where ``g`` is smooth (``[cos α, 1]`` for a cap, ``[0, 1]`` for a
  clamped lobe): exact to float64 round-off for the polynomial integrands, and
  to < 1e-13 for the exponential lobe (tested against closed forms).
* The blockers' visibility (a product of caps, not zonal) is projected by
  quadrature on a fine :class:`mi_shprod.SphGrid` (``t = max(128, 8n)`` by
  default) with :meth:`SphGrid.inverse`; the cap edges are anti-aliased by a
  linear ramp one grid spacing wide (second-order accurate in the spacing
  instead of first order for a hard step). ``tests/test_bench_inputs.py``
  bounds its error against the exact zonal projection of single caps.

Whatever their projection error, the coefficients *are* the band-limited
inputs the benchmarks multiply: the product error is measured against the
exact product of these very coefficients.
"""
from __future__ import annotations

import math

import numpy as np

from .api import Y00, SphGrid, check_order, eval_sh, gauss_legendre, legendre_column, sh_lm

FAMILIES = ("uniform", "caps", "half_spaces", "blockers", "clamped_cosine", "phong", "hdr_lighting", "scene")
GRID_CHUNK_BYTES = 1 << 21   # grid projection: ~2 MiB of grid values at a time (cache friendly)


# ----------------------------------------------------------------------------- helpers

def random_directions(rng, N: int) -> np.ndarray:
    """N uniformly distributed unit vectors ``[N, 3]``."""
    v = rng.standard_normal((int(N), 3))
    nrm = np.linalg.norm(v, axis=1, keepdims=True)
    bad = nrm[:, 0] < 1e-12
    if np.any(bad):  # pragma: no cover - probability ~0
        v[bad] = (0.0, 0.0, 1.0)
        nrm[bad] = 1.0
    return v / nrm


def hemisphere_directions(rng, normals: np.ndarray, min_cos: float = 0.0) -> np.ndarray:
    """Uniform directions ``[N, 3]`` with ``d·normal >= min_cos`` (one per normal)."""
    normals = np.asarray(normals, dtype=np.float64)
    N = normals.shape[0]
    z = rng.uniform(min_cos, 1.0, N)                  # uniform in area on the cap
    phi = rng.uniform(0.0, 2 * math.pi, N)
    r = np.sqrt(np.maximum(0.0, 1 - z * z))
    t1, t2 = _frame(normals)
    return (r * np.cos(phi))[:, None] * t1 + (r * np.sin(phi))[:, None] * t2 + z[:, None] * normals


def _frame(nrm):
    """Two unit tangents ``[N, 3]`` orthogonal to the unit vectors ``nrm`` (Duff et al. 2017)."""
    x, y, z = nrm[:, 0], nrm[:, 1], nrm[:, 2]
    s = np.where(z >= 0, 1.0, -1.0)
    a = -1.0 / (s + z)
    b = x * y * a
    t1 = np.stack([1 + s * x * x * a, s * b, -s * x], axis=1)
    t2 = np.stack([b, s + y * y * a, -y], axis=1)
    return t1, t2


def legendre_p(n: int, x) -> np.ndarray:
    """Legendre polynomials ``P_l(x)`` for ``l < n`` (unnormalized): ``[..., n]``.

    From the package's one normalized recurrence (:func:`mi_shprod.sh.legendre_column`,
    column m = 0: ``Q_l^0 = sqrt((2l+1)/(4π)) P_l``), unscaled."""
    x = np.asarray(x, dtype=np.float64)
    out = np.empty(x.shape + (n,))
    for l, q in enumerate(legendre_column(n, 0, x, Y00 + 0 * x)):
        out[..., l] = q * math.sqrt(4 * math.pi / (2 * l + 1))
    return out


def zonal_integrals(n: int, g, a, b, nodes: int) -> np.ndarray:
    """``g_l = 2π ∫_a^b g(x) P_l(x) dx`` for ``l < n`` by Gauss–Legendre quadrature.

    ``a``, ``b``: arrays ``[N]`` (or scalars) of interval ends; ``g(x)`` is called
    with ``x`` of shape ``[N, nodes]`` and must return the integrand values of
    that shape (per-row parameters broadcast over the nodes). Returns ``[N, n]``.
    Exact when ``g·P_l`` is a polynomial of degree < 2·nodes.
    """
    a = np.atleast_1d(np.asarray(a, dtype=np.float64))
    b = np.atleast_1d(np.asarray(b, dtype=np.float64))
    a, b = np.broadcast_arrays(a, b)
    u, w = gauss_legendre(int(nodes))
    half = 0.5 * (b - a)
    x = (a + b)[:, None] * 0.5 + half[:, None] * u[None, :]        # [N, M]
    wx = half[:, None] * w[None, :]
    vals = np.asarray(g(x), dtype=np.float64) * wx                  # [N, M]
    P = legendre_p(n, x)                                            # [N, M, n]
    return 2 * math.pi * np.einsum("nm,nml->nl", vals, P)


def rotate_zonal(gl: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """SH coefficients ``[N, n²]`` of ``g(d·ω)`` from its zonal integrals ``gl [N, n]``
    (``g_l = 2π ∫ g P_l``) and axes ``dirs [N, 3]``: ``f_lm = g_l y_lm(d)``."""
    gl = np.asarray(gl, dtype=np.float64)
    n = gl.shape[-1]
    ls, _ = sh_lm(n)
    Y = eval_sh(n, np.asarray(dirs, dtype=np.float64))              # [N, n²]
    return Y * gl[:, ls]


def project_on_grid(values_fn, N: int, n: int, t: int | None = None) -> np.ndarray:
    """SH projection ``[N, n²]`` of N functions by quadrature on a fine SphGrid.

    ``values_fn(rows, D, h)`` gets a slice of row indices, the grid directions
    ``D [N_theta, N_phi, 3]`` and the grid spacing ``h = π/N_theta`` (radians, for
    anti-aliasing edges) and returns the function values ``[len(rows), N_theta,
    N_phi]``. ``t``: grid parameter (default ``max(128, 8n)``, made even).
    """
    n = check_order(n, "n")
    if t is None:
        t = max(128, 8 * n)
    t += t % 2
    g = SphGrid(t)
    D = g.directions()
    h = math.pi / g.n_theta
    per = g.n_theta * g.n_phi * 8
    chunk = max(1, int(GRID_CHUNK_BYTES // per))
    out = np.empty((int(N), n * n))
    for s0 in range(0, int(N), chunk):
        rows = slice(s0, min(int(N), s0 + chunk))
        vals = values_fn(rows, D, h)
        out[rows] = g.inverse(vals, n)
    return out


def soft_step(u: np.ndarray, width) -> np.ndarray:
    """Anti-aliased step ``[u >= 0]``: a linear ramp over ``|u| < width/2``."""
    return np.clip(0.5 + u / width, 0.0, 1.0)


def _dots(c, D2):
    """``c @ D2.T`` for ``c [r, 3]``, ``D2 [P, 3]`` as three broadcast FMAs (a K = 3
    matmul is slow in BLAS)."""
    u = np.multiply.outer(c[:, 0], D2[:, 0])
    u += np.multiply.outer(c[:, 1], D2[:, 1])
    u += np.multiply.outer(c[:, 2], D2[:, 2])
    return u


def _cap_values(D2, centre, cos_a, sin_a, h):
    """Anti-aliased cap indicators ``[c, P]`` at directions ``D2 [P, 3]`` for caps
    ``[c]`` (centres ``[c, 3]``): a ramp in ``ω·d`` of width ``sin α · h``, i.e. one
    grid spacing ``h`` in angle, symmetric in area (``dA = d(cos θ) dφ``)."""
    w = np.maximum(sin_a * h, 0.5 * h * h)[:, None]
    u = _dots(centre, D2)
    u -= cos_a[:, None]
    u /= w
    u += 0.5
    return np.clip(u, 0.0, 1.0, out=u)


# ----------------------------------------------------------------------------- families

def uniform(rng, N: int, n: int, low: float = -1.0, high: float = 1.0) -> np.ndarray:
    """Coefficients uniform in ``[low, high]`` (paper Section 7.2.1)."""
    n = check_order(n, "n")
    return rng.uniform(low, high, (int(N), n * n))


def cap_coeffs(n: int, dirs, half_angle) -> np.ndarray:
    """Exact SH coefficients ``[N, n²]`` of the binary caps ``[ω·d >= cos α]``."""
    n = check_order(n, "n")
    dirs = np.atleast_2d(np.asarray(dirs, dtype=np.float64))
    ca = np.cos(np.broadcast_to(np.asarray(half_angle, dtype=np.float64), (dirs.shape[0],)))
    gl = zonal_integrals(n, lambda x: np.ones_like(x), ca, 1.0, nodes=n // 2 + 2)
    return rotate_zonal(gl, dirs)


def caps(rng, N: int, n: int, angle_range=(math.radians(10), math.radians(90))) -> np.ndarray:
    """Binary spherical caps (value 1 inside) of half-angle uniform in ``angle_range``
    (radians) about uniformly random directions."""
    d = random_directions(rng, N)
    alpha = rng.uniform(angle_range[0], angle_range[1], int(N))
    return cap_coeffs(n, d, alpha)


def half_spaces(rng, N: int, n: int) -> np.ndarray:
    """Half-spaces ``[ω·d >= 0]`` (a horizon) about random directions."""
    return cap_coeffs(n, random_directions(rng, N), math.pi / 2)


def lobe_coeffs(n: int, dirs, exponent) -> np.ndarray:
    """Exact SH coefficients of ``max(0, d·ω)^s`` (``s = exponent``, per row, integer
    for exactness; s = 1 is the clamped cosine)."""
    n = check_order(n, "n")
    dirs = np.atleast_2d(np.asarray(dirs, dtype=np.float64))
    s = np.broadcast_to(np.asarray(exponent, dtype=np.float64), (dirs.shape[0],))
    nodes = int(math.ceil((float(np.max(s)) + n) / 2)) + 2
    gl = zonal_integrals(n, lambda x: x ** s[:, None], 0.0, 1.0, nodes=nodes)
    return rotate_zonal(gl, dirs)


def clamped_cosine(rng, N: int, n: int) -> np.ndarray:
    """Clamped cosines ``max(0, d·ω)`` (diffuse BRDF × cosine) about random normals."""
    return lobe_coeffs(n, random_directions(rng, N), 1.0)


def phong(rng, N: int, n: int, exponent_range=(1, 64)) -> np.ndarray:
    """Phong lobes ``max(0, r·ω)^s``, integer s log-uniform in ``exponent_range``."""
    lo, hi = exponent_range
    s = np.round(np.exp(rng.uniform(math.log(lo), math.log(hi), int(N))))
    return lobe_coeffs(n, random_directions(rng, N), s)


def gaussian_lobe_coeffs(n: int, dirs, sharpness, amplitude=1.0, ambient=0.0) -> np.ndarray:
    """SH coefficients of ``ambient + amplitude·exp(λ(d·ω - 1))`` (λ = sharpness, per row)."""
    n = check_order(n, "n")
    dirs = np.atleast_2d(np.asarray(dirs, dtype=np.float64))
    N = dirs.shape[0]
    lam = np.broadcast_to(np.asarray(sharpness, dtype=np.float64), (N,))
    amp = np.broadcast_to(np.asarray(amplitude, dtype=np.float64), (N,))
    amb = np.broadcast_to(np.asarray(ambient, dtype=np.float64), (N,))
    # e^{λ(x-1)} is entire; Gauss–Legendre with M > λ/2 + n + 16 nodes is at round-off
    nodes = int(math.ceil(float(np.max(lam)) / 2 + n + 24))
    gl = zonal_integrals(n, lambda x: np.exp(lam[:, None] * (x - 1.0)), -1.0, 1.0, nodes=nodes)
    gl = gl * amp[:, None]
    gl[:, 0] += 4 * math.pi * amb
    return rotate_zonal(gl, dirs)


def hdr_lighting(rng, N: int, n: int, dynamic_range: float = 1e4, sharpness=None) -> np.ndarray:
    """HDR environment lighting: ambient 1 plus a spherical-Gaussian "sun" lobe of peak
    ``dynamic_range - 1`` in a random direction (radiance from 1 to ``dynamic_range``).

    ``sharpness`` λ (lobe width about 1/sqrt(λ) rad): default log-uniform in
    ``[max(1, n/2), max(2, n²/4)]`` per row, i.e. lobes from broad to about as
    narrow as order n resolves.
    """
    n = check_order(n, "n")
    N = int(N)
    if sharpness is None:
        lo, hi = max(1.0, n / 2), max(2.0, n * n / 4)
        sharpness = np.exp(rng.uniform(math.log(lo), math.log(hi), N))
    return gaussian_lobe_coeffs(n, random_directions(rng, N), sharpness,
                                amplitude=float(dynamic_range) - 1.0, ambient=1.0)


def blockers(rng, N: int, n: int, count=(1, 4), angle_range=(math.radians(5), math.radians(45)),
             horizon: bool = True, t: int | None = None) -> np.ndarray:
    """Visibility at shading points: ``Π_j (1 - cap_j)`` (× the horizon half-space).

    Per row: a random normal, ``count[0]..count[1]`` blockers (caps of half-angle
    uniform in ``angle_range``) centred at uniform directions of its upper
    hemisphere; ``horizon=True`` also blocks everything below the normal's
    horizon. Projected on a fine SphGrid (see the module docstring; ``t`` is its
    grid parameter).
    """
    n = check_order(n, "n")
    N = int(N)
    lo, hi = count
    kmax = int(hi)
    normals = random_directions(rng, N)
    nb = rng.integers(int(lo), kmax + 1, N)
    centres = np.stack([hemisphere_directions(rng, normals) for _ in range(kmax)], axis=1) \
        if kmax else np.zeros((N, 0, 3))                                          # [N, K, 3]
    alpha = rng.uniform(angle_range[0], angle_range[1], (N, kmax))
    active = np.arange(kmax)[None, :] < nb[:, None]
    cos_a = np.where(active, np.cos(alpha), 3.0)      # an inactive blocker: an empty cap
    sin_a = np.sin(alpha)

    def values(rows, D, h):
        D2 = D.reshape(-1, 3)
        V = soft_step(_dots(normals[rows], D2), h) if horizon else np.ones((rows.stop - rows.start, D2.shape[0]))
        for j in range(kmax):
            V *= 1.0 - _cap_values(D2, centres[rows, j], cos_a[rows, j], sin_a[rows, j], h)
        return V.reshape((-1,) + D.shape[:2])

    return project_on_grid(values, N, n, t)


def cap_on_grid(n: int, dirs, half_angle, t: int | None = None) -> np.ndarray:
    """The caps of :func:`cap_coeffs`, projected instead by the fine-grid quadrature
    that :func:`blockers` uses (for testing that quadrature)."""
    dirs = np.atleast_2d(np.asarray(dirs, dtype=np.float64))
    N = dirs.shape[0]
    alpha = np.broadcast_to(np.asarray(half_angle, dtype=np.float64), (N,))

    def values(rows, D, h):
        D2 = D.reshape(-1, 3)
        v = _cap_values(D2, dirs[rows], np.cos(alpha[rows]), np.sin(alpha[rows]), h)
        return v.reshape((-1,) + D.shape[:2])

    return project_on_grid(values, N, n, t)


def scene_inputs(rng, N: int, orders) -> list[np.ndarray]:
    """One rendering-like input per slot of a k-product of the given orders:
    slot 0 HDR lighting, slot 1 (when k >= 3) a Phong BRDF lobe (s in 1..64,
    s = 1 the clamped cosine), every other slot a blockers visibility."""
    orders = list(orders)
    out = []
    for i, n in enumerate(orders):
        if i == 0:
            out.append(hdr_lighting(rng, N, n))
        elif i == 1 and len(orders) >= 3:
            out.append(phong(rng, N, n))
        else:
            out.append(blockers(rng, N, n))
    return out


_SIMPLE = {
    "uniform": uniform,
    "caps": caps,
    "half_spaces": half_spaces,
    "blockers": blockers,
    "clamped_cosine": clamped_cosine,
    "phong": phong,
    "hdr_lighting": hdr_lighting,
}


def family(name: str, rng, N: int, orders) -> list[np.ndarray]:
    """Inputs ``[N, n_i²]`` for every order in ``orders`` from family ``name``
    (one of :data:`FAMILIES`; ``"scene"`` mixes them, see :func:`scene_inputs`)."""
    if name == "scene":
        return scene_inputs(rng, N, orders)
    if name not in _SIMPLE:
        raise ValueError(f"family: must be one of {FAMILIES}, got {name!r}")
    fn = _SIMPLE[name]
    return [fn(rng, N, int(n)) for n in orders]
