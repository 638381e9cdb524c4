r"""SH order selection for the ``shprt`` integrator ("model only what a scene requires").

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

This module also parses the integrator's order properties.
"""
from __future__ import annotations

import math
import re

import numpy as np

from ..quadrature import gauss_legendre_01
from ..sh import MAX_ORDER, SQRT4PI, legendre_table


class PropertyError(ValueError):
    """A bad value of an XML property of the ``shprt`` integrator."""


# Largest SH order the integrator accepts for any component. Measured on the
# 2-core development machine: a first render with light, visibility and BRDF all
# at order 16 takes 3.3 s, 24: 7.8 s, 32: 20 s (mostly kernel compilation, 0.4 GB);
# beyond that compile time and per-vertex memory (n² floats per vertex) grow
# steeply, so larger orders are refused rather than left to run for minutes.
PRT_MAX_ORDER = 32


AUTO = "auto"


def parse_order(value, name: str, allow_auto: bool = True):
    """An SH order property: an int >= 1 (or its string) or ``'auto'`` (-> None)."""
    if isinstance(value, str):
        v = value.strip().lower()
        if allow_auto and v == AUTO:
            return None
        if re.fullmatch(r"[+]?\d+", v):
            value = int(v)
        else:
            raise PropertyError(
                f"shprt: property '{name}' must be an integer SH order >= 1"
                + (" or 'auto'" if allow_auto else "") + f", got {value!r}")
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise PropertyError(
                f"shprt: property '{name}' must be an integer SH order >= 1"
                + (" or 'auto'" if allow_auto else "") + f", got {value!r}")
    value = int(value)
    limit = min(MAX_ORDER, PRT_MAX_ORDER)
    if value < 1 or value > limit:
        raise PropertyError(f"shprt: property '{name}' must be an SH order in [1, {limit}] "
                            f"(order n = bands l = 0..n-1; orders above {limit} are refused: "
                            f"their kernels take minutes to compile), got {value}")
    return value


def parse_overrides(value, name: str) -> dict:
    """``"teapot:11, dragon:5"`` -> ``{'teapot': 11, 'dragon': 5}`` (``auto`` -> None)."""
    if value is None:
        return {}
    if not isinstance(value, str):
        raise PropertyError(f"shprt: property '{name}' must be a string 'shape_id:order, ...', "
                            f"got {value!r}")
    out = {}
    for item in value.replace(";", ",").split(","):
        item = item.strip()
        if not item:
            continue
        if ":" not in item:
            raise PropertyError(f"shprt: property '{name}': entry {item!r} is not of the form "
                                "'shape_id:order' (e.g. 'teapot:11, dragon:5')")
        sid, order = item.rsplit(":", 1)
        sid = sid.strip()
        if not sid:
            raise PropertyError(f"shprt: property '{name}': entry {item!r} has an empty shape id")
        if sid in out:
            raise PropertyError(f"shprt: property '{name}': shape id {sid!r} is given twice")
        out[sid] = parse_order(order, f"{name}[{sid}]")
    return out


def parse_tolerance(value, name: str = "tolerance") -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise PropertyError(f"shprt: property '{name}' must be a number in (0, 1), got {value!r}")
    if not (0.0 < v < 1.0):
        raise PropertyError(f"shprt: property '{name}' must be in (0, 1) (the energy fraction "
                            f"an 'auto' order may miss), got {v}")
    return v


def parse_grid_t(value, name: str = "grid_t"):
    """``'exact'`` -> None, else an int grid parameter >= 1 (approximate variant)."""
    if isinstance(value, str):
        v = value.strip().lower()
        if v == "exact":
            return None
        if re.fullmatch(r"[+]?\d+", v):
            value = int(v)
        else:
            raise PropertyError(f"shprt: property '{name}' must be 'exact' or an integer grid "
                                f"parameter t >= 1, got {value!r}")
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise PropertyError(f"shprt: property '{name}' must be 'exact' or an integer grid "
                            f"parameter t >= 1, got {value!r}")
    if not (1 <= int(value) <= 4096):
        raise PropertyError(f"shprt: property '{name}' must be in [1, 4096], got {value}")
    return int(value)


def parse_choice(value, name: str, choices):
    v = str(value).strip().lower()
    if v not in choices:
        raise PropertyError(f"shprt: property '{name}' must be one of {', '.join(choices)}; "
                            f"got {value!r}")
    return v


def parse_positive_int(value, name: str, lo: int = 1, hi: int = 1 << 30) -> int:
    if isinstance(value, str) and re.fullmatch(r"\s*[+]?\d+\s*", value):
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= int(value) <= hi:
        raise PropertyError(f"shprt: property '{name}' must be an integer in [{lo}, {hi}], "
                            f"got {value!r}")
    return int(value)


def parse_id_list(value, name: str):
    """``"all"`` -> True, ``""`` -> empty set, else the set of shape ids."""
    if value is None:
        return set()
    if not isinstance(value, str):
        raise PropertyError(f"shprt: property '{name}' must be a string of shape ids or 'all', "
                            f"got {value!r}")
    v = value.strip()
    if v.lower() == "all":
        return True
    return {s.strip() for s in v.replace(";", ",").split(",") if s.strip()}


# ---------------------------------------------------------------------------
# spectra and the energy rule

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
