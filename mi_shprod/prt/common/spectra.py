r"""The energy rule of ``auto`` orders ("model only what a scene requires").

Every component of the PRT integrand ``L(ω) V(x, ω) ρ(x, ω_o, ω)`` gets its own
SH order: the lighting once per scene, visibility and BRDF per shape. An order
is either given (an integer ``>= 1``) or ``auto``: the smallest order ``n``
whose projection captures ``1 - tolerance`` of the component's energy,

    Σ_{l < n} Σ_m f_lm²  >=  (1 - tolerance) · ∫ F² dΩ,

where ``∫ F² dΩ`` is the component's *total* energy (not only of its
truncation at the largest order considered; when even ``max_order`` does not
capture enough, ``max_order`` is used and the summary says so):

* lighting: its SH power spectrum (summed over the RGB channels); the total
  energy is integrated with the same quadrature that projects it;
* BRDF: the projected lobe ``f · max(0, n·ω)``; for ``diffuse`` the closed-form
  clamped-cosine spectrum (tolerance 0.01 gives order 3), otherwise lobes of the
  shape's BSDF at a few viewing elevations;
* visibility: the transfer spectrum, i.e. the spectrum of the binary visibility
  function summed over the shape's vertices. Since ``V² = V``, its total energy is
  ``∫ V dΩ = 2√π v_00`` exactly, so the residual at order 1 is the mean occluded
  fraction. A shape nothing occludes gets order 1 and no precomputation.

"""
from __future__ import annotations

import math

import numpy as np

from ...quadrature import gauss_legendre_01
from ...sh import SQRT4PI, legendre_table



def band_energy(coeffs) -> np.ndarray:
    """Per-band energy Σ_m f_lm² summed over every leading axis: float64 [n]."""
    c = np.asarray(coeffs, dtype=np.float64)
    n = int(round(math.sqrt(c.shape[-1])))
    sq = (c.reshape(-1, c.shape[-1]) ** 2).sum(0)
    return np.array([sq[l * l:(l + 1) * (l + 1)].sum() for l in range(n)])


def order_from_spectrum(bands, total, tolerance: float, max_order: int):
    """Smallest n <= len(bands) with Σ_{l<n} bands >= (1 - tol)·total.

    Returns ``(n, captured_fraction, reached)``; when no n qualifies, ``n`` is
    ``min(max_order, len(bands))`` and ``reached`` is False.
    """
    bands = np.asarray(bands, dtype=np.float64)
    nmax = min(int(max_order), bands.size)
    total = float(total)
    if not total > 0:
        return 1, 1.0, True
    cum = np.cumsum(bands[:nmax])
    for n in range(1, nmax + 1):
        if cum[n - 1] >= (1.0 - tolerance) * total * (1 - 1e-12):
            return n, float(cum[n - 1] / total), True
    return nmax, float(cum[nmax - 1] / total), False


def clamped_cosine_zonal(n: int) -> np.ndarray:
    r"""Zonal SH coefficients c_l = ∫ max(0, cos θ) y_l^0 dΩ, l < n (float64).

    Computed by Gauss–Legendre on [0, 1] with n + 1 nodes: the integrand
    ``2π x K_l P_l(x)`` is a polynomial of degree ``l + 1 <= n``, so this is exact.
    ``c_0 = √π/2``, ``c_1 = √(π/3)``, ``c_2 = √(5π)/8``, ``c_l = 0`` for odd l > 1.
    """
    x01, w01 = gauss_legendre_01(n + 1)
    C = legendre_table(n, np.ascontiguousarray(x01, dtype=np.float64).tobytes())
    c = np.array([2 * math.pi * np.sum(w01 * x01 * C[:, l, 0]) for l in range(n)])
    c[3::2] = 0.0  # exact zeros (odd l > 1), not quadrature round-off
    return c


CLAMPED_COSINE_ENERGY = 2.0 * math.pi / 3.0   # ∫ max(0, cos θ)² dΩ


def diffuse_order(tolerance: float, max_order: int):
    """``auto`` BRDF order of a diffuse BSDF (clamped-cosine spectrum)."""
    c = clamped_cosine_zonal(max(int(max_order), 1))
    return order_from_spectrum(c ** 2, CLAMPED_COSINE_ENERGY, tolerance, max_order)


def visibility_order(coeffs, tolerance: float, max_order: int):
    """``auto`` visibility order from per-point coefficients [P, n²] of binary V.

    The total energy of each point's V is ``2√π v_00`` (since V² = V).
    """
    c = np.asarray(coeffs, dtype=np.float64)
    total = float(np.sum(SQRT4PI * c[:, 0]))
    return order_from_spectrum(band_energy(c), total, tolerance, max_order)
