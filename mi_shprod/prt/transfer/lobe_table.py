r"""Glossy lobes from elevation tables: the cosine-weighted BSDF slice of an isotropic,
spatially uniform BSDF, tabulated once over the view elevation and rotated per lane.

Why it is exact up to the table
-------------------------------
For an isotropic BSDF the lobe ``ρ(ω) = f(ω_o, ω) max(0, n·ω)`` in the shading frame
depends on the view direction ω_o = (sin θ cos φ, sin θ sin φ, cos θ) only through
θ: the lobe at azimuth φ is the φ = 0 lobe turned by R_z(φ). So its local SH
coefficients are ``ρ_loc(θ)`` (a table over θ, one projection per row with
:func:`~mi_shprod.prt.transfer.brdf.project_lobe` in the canonical frame), and in
world SH

    ρ_world = D(F · R_z(φ)) ρ_loc(θ),      F = [s t n] (the shading frame),

with D the SH rotation (:func:`mi_shprod.sh_rotate`, per lane). A lane then costs
a linear interpolation of two table rows and one per-lane rotation, against
(n+6)(2n+8) BSDF evaluations and n² accumulations each for the projection.

The table (error bound)
-----------------------
Rows at θ_j = j·θ_max/(M−1), θ_max = 89.5°, linear interpolation in θ. M doubles
from :data:`START_ROWS` until, at every midpoint of the table, the interpolated
lobe differs from the lobe projected there by at most ``tolerance`` of the largest
lobe norm ‖ρ_loc(θ)‖₂ (per channel, all coefficients): the bound the test
checks at random points. Views beyond θ_max take the last row (those lanes see
the lobe at 89.5°); below the horizon (cos θ ≤ 0) the lobe is 0, as a one-sided
BSDF evaluates.

Which BSDFs
-----------
Isotropic (no ``Anisotropic`` flag), one-sided (no ``BackSide``), and the same at
every surface point: the lobe at 16 probe (u, v) is compared (a texture on
any parameter, roughness or albedo, makes it vary). The others keep the
per-point projection; the summary says which path a shape takes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

START_ROWS = 9
MAX_ROWS = 257
THETA_MAX = math.radians(89.5)


@dataclass(frozen=True, eq=False)
class LobeTable:
    """Local lobe SH per view elevation: ``theta`` [M] rows, ``coeffs`` float32
    [C, n², M] (channel, coefficient, row), the order ``n``, the measured midpoint
    error (relative to the largest lobe norm) and the ``bound`` it was held to.
    ``buffers``: the rows as Dr.Jit Floats (C·n² of width M), uploaded once."""
    theta: np.ndarray
    coeffs: np.ndarray
    n: int
    error: float
    bound: float
    buffers: tuple

    @property
    def rows(self) -> int:
        return int(self.theta.size)


def eligible(bsdf, info) -> tuple:
    """``(True, '')`` when the BSDF's lobe can come from a table, else ``(False, why)``."""
    import mitsuba as mi
    flags = bsdf.flags()
    if info.kind != "projected":
        return False, "not a projected lobe"
    if mi.has_flag(flags, mi.BSDFFlags.Anisotropic):
        return False, "anisotropic"
    if info.two_sided or mi.has_flag(flags, mi.BSDFFlags.BackSide):
        return False, "two-sided"
    if _varies(bsdf):
        return False, "spatially varying (a texture)"
    return True, ""


def _varies(bsdf, probes: int = 16, seed: int = 11) -> bool:
    """Whether bsdf.eval differs between surface points (u, v) for equal directions."""
    import mitsuba as mi
    from .brdf import _canonical_si, _spec_np
    rng = np.random.default_rng(seed)
    z = rng.uniform(0.1, 1, 4)
    wi = np.stack([np.sqrt(1 - z * z), np.zeros(4), z], -1)
    wo = np.stack([-wi[:, 0] * 0.8, 0.3 * np.ones(4), wi[:, 2]], -1)
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    ref = None
    for uv in rng.uniform(0, 1, (probes, 2)):
        si = _canonical_si(wi, np.repeat(uv[None], 4, 0))
        f = _spec_np(bsdf.eval(mi.BSDFContext(), si, mi.Vector3f(wo[:, 0], wo[:, 1], wo[:, 2])))
        if ref is None:
            ref = f
        elif np.any(np.abs(f - ref) > 1e-6 * max(float(np.abs(ref).max()), 1e-30)):
            return True
    return False


def _rows(bsdf, theta, n, samples, kappa):
    """Local lobe SH at view elevations ``theta``: float64 [C, n², len(theta)]."""
    from .brdf import _canonical_si, project_lobe
    wi = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], -1)
    si = _canonical_si(wi)
    co = project_lobe(si, n, samples=samples, kappa=kappa, bsdf=bsdf)
    return np.array([[np.asarray(v, dtype=np.float64).reshape(-1) * np.ones(theta.size) for v in ch]
                     for ch in co])


def build(bsdf, n: int, samples: float, kappa: float, tolerance: float) -> LobeTable:
    """The table of ``bsdf``'s lobe at order ``n`` (module docstring: rows doubled
    until the midpoint error is within ``tolerance`` of the largest lobe norm)."""
    import mitsuba as mi
    from ..common.device import aligned
    M = START_ROWS
    theta = np.linspace(0.0, THETA_MAX, M)
    rows = _rows(bsdf, theta, n, samples, kappa)
    while True:
        mid = 0.5 * (theta[1:] + theta[:-1])
        at_mid = _rows(bsdf, mid, n, samples, kappa)
        lerp = 0.5 * (rows[..., 1:] + rows[..., :-1])
        scale = max(float(np.sqrt((rows ** 2).sum(1)).max()), 1e-30)
        err = float(np.sqrt(((lerp - at_mid) ** 2).sum(1)).max()) / scale
        if err <= tolerance or 2 * M - 1 > MAX_ROWS:
            break
        # interleave: the midpoints become rows of the doubled table
        theta2 = np.empty(2 * M - 1)
        theta2[0::2], theta2[1::2] = theta, mid
        rows2 = np.empty(rows.shape[:2] + (2 * M - 1,))
        rows2[..., 0::2], rows2[..., 1::2] = rows, at_mid
        theta, rows, M = theta2, rows2, 2 * M - 1
    C = rows.shape[0]
    bufs = tuple(mi.Float(aligned(rows[c, i])) for c in range(C) for i in range(n * n))
    import drjit as dr
    dr.eval(bufs)
    return LobeTable(theta, rows.astype(np.float32), int(n), err, float(tolerance), bufs)


def differentiable_rows(table: LobeTable, bsdf, samples: float, kappa: float, params) -> tuple:
    """The table's rows recomputed as Dr.Jit arrays whose derivatives reach the BSDF
    parameters ``params`` (those with gradients enabled): the same projections at
    the same elevations (:func:`~.lobe_ad.project_lobe_ad`, whose primal is the
    one :func:`build` tabulated), laid out as :attr:`LobeTable.buffers`. The host
    table is a constant; with these rows :func:`lobe` interpolates and rotates
    differentiable coefficients, so a render with gradients shades the very image
    a render without them does, and its gradient is that image's."""
    from .brdf import _canonical_si
    from .lobe_ad import project_lobe_ad
    theta = table.theta
    wi = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], -1)
    co = project_lobe_ad(_canonical_si(wi), table.n, samples, kappa, params, bsdf=bsdf)
    return tuple(v for ch in co for v in ch)


def lobe(table: LobeTable, si, n: int | None = None, gray: bool = False, rows=None):
    """World-SH lobes at the points ``si`` (per channel, lists of n² Floats; the first
    channel only when ``gray``): the table's first n² coefficients (n <= its order)
    interpolated at the lanes' view elevation and rotated by F · R_z(φ).
    ``rows``: the rows to read instead of ``table.buffers`` (same layout; e.g.
    :func:`differentiable_rows`)."""
    import mitsuba as mi
    import drjit as dr
    from ...rotation import sh_rotate
    n = table.n if n is None else int(n)
    N = table.n
    M = table.rows
    wi = si.wi
    cos_t = mi.Frame3f.cos_theta(wi)
    th = dr.acos(dr.clip(cos_t, -1.0, 1.0))
    x = dr.clip(th * ((M - 1) / THETA_MAX), 0.0, M - 1.0)
    j0 = dr.minimum(mi.UInt32(dr.floor(x)), M - 2)
    w1 = x - mi.Float(j0)
    w0 = 1.0 - w1
    up = cos_t > 0
    phi = dr.atan2(wi.y, wi.x)
    c, s = dr.cos(phi), dr.sin(phi)
    F = si.sh_frame
    # R = F · R_z(φ): columns c s_f + s t_f, -s s_f + c t_f, n_f (world = F · local)
    a = F.s * c + F.t * s
    b = F.t * c - F.s * s
    nn = F.n
    R = mi.Matrix3f(a.x, b.x, nn.x,
                    a.y, b.y, nn.y,
                    a.z, b.z, nn.z)
    bufs = table.buffers if rows is None else rows
    C = 1 if gray else len(bufs) // (N * N)
    out = []
    for ch in range(C):
        loc = []
        for i in range(n * n):
            buf = bufs[ch * N * N + i]
            v = dr.fma(w0, dr.gather(mi.Float, buf, j0), w1 * dr.gather(mi.Float, buf, j0 + 1))
            loc.append(dr.select(up, v, 0.0))
        out.append(list(sh_rotate(loc, R)))
    dr.eval(out)
    return out
