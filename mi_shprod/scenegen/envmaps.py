r"""Equirectangular environment maps for Mitsuba's ``envmap`` emitter.

Pixel <-> direction mapping
---------------------------
A bitmap written with :func:`write_exr` and loaded by ``envmap`` is laid out in
the emitter's local (Y-up) frame as :mod:`mi_shprod.geometry` states it (pixel
rows on θ from pole to pole, columns on φ, then ``to_world``; the one statement
of that layout, which the ``shprt`` lighting projection uses too). The
functions here apply it to whole bitmaps
(:func:`envmap_local_dirs`, :func:`envmap_world_dirs`) and invert it
(:func:`envmap_pixel_coords`); :func:`envmap_lookup` replicates Mitsuba's
bilinear ``eval`` in numpy, and ``tests/tooling/test_scenegen.py`` checks it
against Mitsuba to float precision.

World SH convention
-------------------
All scenes use the emitter with the **identity** ``to_world`` (no transform in
the XML): emitter-local = world. The SH conventions of :mod:`mi_shprod.sh` are
z-up (θ from +z, φ from +x toward +y) and apply to the *world* direction
unchanged, so :func:`bandlimited_envmap` evaluates ``Σ c_k y_k(d_world)`` at
the world direction of every pixel (:func:`envmap_world_dirs`). There is no
frame change to remember: ``emitter.eval(d) ≈ Σ c_k y_k(d)`` for world ``d``,
up to the bilinear interpolation error of the map (the pixel values
themselves are exact reconstructions).
"""
from __future__ import annotations

import math

import numpy as np

from .. import geometry
from ..quadrature import project_on_sphere, sphere_rule
from ..sh import eval_sh, order_of

__all__ = [
    "envmap_local_dirs", "envmap_world_dirs", "envmap_pixel_coords", "envmap_lookup",
    "bandlimited_envmap", "project_sh", "reconstruct_sh", "make_nonnegative",
    "zonal_lobe", "sky_function", "sky_envmap", "write_exr", "read_exr",
    "design_bandlimited", "BANDLIMITED_PRESETS", "elev_azim_direction",
]

SQRT_4PI = math.sqrt(4.0 * math.pi)


# --------------------------------------------------------------------------- #
# Pixel <-> direction
# --------------------------------------------------------------------------- #
def _linear_part(to_world):
    """3x3 numpy matrix from None / numpy [3,3] or [4,4] / Mitsuba transform."""
    if to_world is None:
        return None
    if hasattr(to_world, "matrix"):
        m = np.array(to_world.matrix, dtype=np.float64)
    else:
        m = np.asarray(to_world, dtype=np.float64)
    m = m.reshape(m.shape[-2], m.shape[-1]) if m.ndim > 2 else m
    return m[:3, :3]


def envmap_local_dirs(H: int, W: int) -> np.ndarray:
    """[H, W, 3] emitter-local (Y-up) direction of every bitmap pixel."""
    return geometry.envmap_directions(*geometry.envmap_angles(np.arange(H), np.arange(W), H, W))


def envmap_world_dirs(H: int, W: int, to_world=None) -> np.ndarray:
    """[H, W, 3] *world* direction of every bitmap pixel as Mitsuba interprets it.

    ``to_world``: the emitter's ``to_world`` (None = identity, as in all our
    scenes; else a numpy 3x3/4x4 matrix or a Mitsuba (Scalar)Transform4f).
    Evaluate :func:`mi_shprod.sh.eval_sh` directly on the result for SH work.
    """
    m = _linear_part(to_world)
    d = geometry.envmap_directions(*geometry.envmap_angles(np.arange(H), np.arange(W), H, W), m)
    if m is not None:
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return d


def envmap_pixel_coords(d_world, H: int, W: int, to_world=None):
    """Fractional (row, col) in the bitmap that Mitsuba reads for world dirs
    ``d_world`` [..., 3]; ``col`` in [-1/2, W - 1/2) (periodic)."""
    d = np.asarray(d_world, dtype=np.float64)
    m = _linear_part(to_world)
    if m is not None:
        d = d @ np.linalg.inv(m).T
    return geometry.envmap_pixel_coords(d, H, W)


def envmap_lookup(img: np.ndarray, d_world, to_world=None) -> np.ndarray:
    """Numpy replica of ``envmap``'s bilinear ``eval`` (RGB variants, scale 1)."""
    img = np.asarray(img, dtype=np.float64)
    H, W = img.shape[:2]
    row, col = envmap_pixel_coords(d_world, H, W, to_world)
    r0 = np.minimum(np.floor(row).astype(np.int64), H - 2)
    wr = (row - r0)[..., None]
    c0f = np.floor(col)
    wc = (col - c0f)[..., None]
    c0 = c0f.astype(np.int64) % W
    c1 = (c0 + 1) % W
    v00, v01 = img[r0, c0], img[r0, c1]
    v10, v11 = img[r0 + 1, c0], img[r0 + 1, c1]
    top = (1 - wc) * v00 + wc * v01
    bot = (1 - wc) * v10 + wc * v11
    return (1 - wr) * top + wr * bot


# --------------------------------------------------------------------------- #
# SH <-> functions on the sphere
# --------------------------------------------------------------------------- #
def project_sh(func, n: int, n_theta: int = 128, n_phi: int = 256) -> np.ndarray:
    """Project ``func(d [N,3]) -> [N, C]`` (or ``[N]``; world dirs) onto SH of order ``n``.

    The core's projection (:func:`mi_shprod.quadrature.project_on_sphere`, which
    ``shprt`` projects a sky with): Gauss–Legendre in cos θ × ``n_phi`` uniform
    azimuths offset by half a step; returns ``[C, n**2]``.
    """
    def channels(d):
        f = np.asarray(func(d), dtype=np.float64)
        return (f[:, None] if f.ndim == 1 else f).T
    return project_on_sphere(channels, n, n_theta, n_phi, phi_offset=0.5)[0]


def reconstruct_sh(coeffs, d) -> np.ndarray:
    """``Σ_k c[C, k] y_k(d)`` for numpy directions [..., 3] -> [..., C]."""
    c = np.atleast_2d(np.asarray(coeffs, dtype=np.float64))
    n = order_of(c.shape[-1], "coeffs")
    return eval_sh(n, np.asarray(d, dtype=np.float64)) @ c.T


def make_nonnegative(coeffs, floor: float = 0.02, n_theta: int = 256, n_phi: int = 512):
    """Raise each channel by a constant so its minimum over the sphere is
    ``>= floor``. Only ``c_0`` changes (by ``Δ·sqrt(4π)``), so the result is
    still exactly band-limited (same order, all other coefficients untouched).
    The minimum is taken on a dense Gauss-Legendre grid and the raise padded by
    5 % against minima between grid nodes. Returns (coeffs, shifts)."""
    c = np.array(coeffs, dtype=np.float64, copy=True)
    d, _ = sphere_rule(n_theta, n_phi, phi_offset=0.5)
    vals = reconstruct_sh(c, d)
    shifts = np.zeros(c.shape[0])
    for ch in range(c.shape[0]):
        mn = vals[:, ch].min()
        if mn < floor:
            shifts[ch] = (floor - mn) * 1.05
            c[ch, 0] += shifts[ch] * SQRT_4PI
    return c, shifts


def zonal_lobe(direction, kappa: float):
    """``f(d) = exp(κ (d·a - 1))`` (peak 1 at unit axis ``a``) as a numpy function."""
    a = np.asarray(direction, dtype=np.float64)
    a = a / np.linalg.norm(a)

    def f(d):
        return np.exp(kappa * (np.asarray(d) @ a - 1.0))
    return f


def elev_azim_direction(elev_deg: float, azim_deg: float) -> np.ndarray:
    """The unit world (z-up) direction at elevation ``elev_deg`` above the xy plane and
    azimuth ``azim_deg`` from +x toward +y (degrees): where the scenes place lights."""
    e, a = math.radians(elev_deg), math.radians(azim_deg)
    return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])


def _smoothstep(e0, e1, x):
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def design_bandlimited(order: int, lobes, sky=(0.0, 0.0, 0.0), ground=(0.0, 0.0, 0.0),
                       floor: float = 0.02, window: bool = False):
    """SH coefficients [3, order²] of a non-negative band-limited environment.

    ``lobes``: iterable of (direction [3], kappa, rgb peak radiance); ``sky``:
    RGB radiance of a smooth sky term ``sky·(1+z)²/4``; ``ground``: RGB
    radiance of a soft ground (``z < 0``). The sum is projected to ``order``
    (optionally Hann-windowed, ``w_l = cos²(π l / (2 order))``, to damp
    truncation ringing), then shifted up so its minimum is ``>= floor``.
    """
    lobes = [(np.asarray(a, float), float(k), np.asarray(c, float)) for a, k, c in lobes]
    sky = np.asarray(sky, float)
    ground = np.asarray(ground, float)

    def f(d):
        z = d[:, 2:3]
        out = sky[None] * (1 + z) ** 2 / 4 + ground[None] * (1 - _smoothstep(-0.15, 0.05, z))
        for a, k, c in lobes:
            out = out + c[None] * zonal_lobe(a, k)(d)[:, None]
        return out

    c = project_sh(f, order, n_theta=max(96, 4 * order), n_phi=max(192, 8 * order))
    if window:
        ls = np.floor(np.sqrt(np.arange(order * order))).astype(int)
        c = c * np.cos(np.pi * ls / (2 * order))[None] ** 2
    c, _ = make_nonnegative(c, floor)
    return c


#: name -> (order, kwargs of design_bandlimited); world z-up directions.
#: SUN: elevation 40°, azimuth -135° (light from the camera's front-left).
SUN_ELEV, SUN_AZIM = 40.0, -135.0
BANDLIMITED_PRESETS = {
    # scene (a): a broad warm key from the sun's direction, bluish sky, dark ground
    "env_bl5": (5, dict(lobes=[(elev_azim_direction(SUN_ELEV, SUN_AZIM), 6.0, (2.4, 2.1, 1.7))],
                        sky=(0.35, 0.45, 0.65), ground=(0.10, 0.09, 0.08), floor=0.02)),
    # scene (b): sharper key + a cool fill from the other side, for glossy highlights
    "env_bl7": (7, dict(lobes=[(elev_azim_direction(35.0, -120.0), 14.0, (4.0, 3.6, 3.0)),
                               (elev_azim_direction(20.0, 60.0), 10.0, (0.6, 0.8, 1.2))],
                        sky=(0.25, 0.3, 0.4), ground=(0.08, 0.07, 0.06), floor=0.02)),
    # scene (c): a bright light from above (20° off zenith), order 9, faint ambient
    "env_bl9_top": (9, dict(lobes=[(elev_azim_direction(70.0, SUN_AZIM), 16.0, (9.0, 8.6, 8.0))],
                            sky=(0.12, 0.13, 0.15), ground=(0.03, 0.03, 0.03),
                            floor=0.01, window=True)),
}


def bandlimited_envmap(coeffs_rgb, H: int = 128, W: int = 256, to_world=None) -> np.ndarray:
    """float32 [H, W, 3] map whose every pixel is exactly ``Σ_k c[:, k] y_k``
    at the pixel's world direction (for an emitter with ``to_world``; None =
    identity, as the scenes use)."""
    c = np.asarray(coeffs_rgb, dtype=np.float64)
    if c.ndim != 2 or c.shape[0] != 3:
        raise ValueError(f"coeffs_rgb must be [3, n²], got shape {c.shape}")
    d = envmap_world_dirs(H, W, to_world)
    img = reconstruct_sh(c, d.reshape(-1, 3)).reshape(H, W, 3)
    return img.astype(np.float32)


# --------------------------------------------------------------------------- #
# Sky
# --------------------------------------------------------------------------- #
def sky_function(d, sun_dir=None, sun_radius_deg: float = 2.0, sun_radiance: float = 400.0,
                 pixel_deg: float = 0.0, glow: float = 1.0):
    """HDR sky radiance [N, 3] at world directions ``d`` [N, 3] (z-up).

    Horizon-to-zenith gradient, a warm glow around the sun (scaled by ``glow``; 0: a
    bare disk on the gradient), a sun disk of ``sun_radius_deg`` (edge antialiased
    over ``pixel_deg``) and a darker, slightly brighter-near-the-horizon ground below
    z = 0.
    """
    d = np.asarray(d, dtype=np.float64)
    s = elev_azim_direction(SUN_ELEV, SUN_AZIM) if sun_dir is None else np.asarray(sun_dir, float)
    s = s / np.linalg.norm(s)
    z = d[:, 2]
    zenith = np.array([0.10, 0.22, 0.60])
    horizon = np.array([0.75, 0.80, 0.90])
    t = np.clip(z, 0.0, 1.0) ** 0.45
    sky = horizon[None] * (1 - t)[:, None] + zenith[None] * t[:, None]
    cosg = np.clip(d @ s, -1.0, 1.0)
    gamma = np.arccos(cosg)
    halo = glow * (1.8 * np.exp(-gamma / 0.12) + 0.25 * np.exp(-gamma / 0.6))
    sky = sky + halo[:, None] * np.array([1.0, 0.85, 0.6])[None]
    gnd = np.array([0.09, 0.08, 0.07])[None] * (1 + 0.8 * np.exp(z / 0.1)[:, None])
    w = _smoothstep(-0.02, 0.02, z)[:, None]          # soft horizon (~1 degree)
    out = w * sky + (1 - w) * gnd
    r = math.radians(sun_radius_deg)
    edge = max(math.radians(pixel_deg), 1e-4)
    cover = np.clip((r - gamma) / edge + 0.5, 0.0, 1.0)
    out = out + cover[:, None] * sun_radiance * np.array([1.0, 0.93, 0.82])[None]
    return out


def sky_envmap(H: int = 256, W: int = 512, to_world=None, **kw) -> np.ndarray:
    """float32 [H, W, 3] HDR sky (see :func:`sky_function`), world z-up."""
    d = envmap_world_dirs(H, W, to_world).reshape(-1, 3)
    kw.setdefault("pixel_deg", 180.0 / (H - 1))
    return sky_function(d, **kw).reshape(H, W, 3).astype(np.float32)


# --------------------------------------------------------------------------- #
# EXR I/O (through Mitsuba's Bitmap)
# --------------------------------------------------------------------------- #
def write_exr(path, img) -> None:
    """Write a float32 [H, W, 3] RGB array as OpenEXR (full float precision)."""
    import mitsuba as mi
    a = np.ascontiguousarray(np.asarray(img, dtype=np.float32))
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"expected [H, W, 3], got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("non-finite values in the environment map")
    mi.Bitmap(a, mi.Bitmap.PixelFormat.RGB).write(str(path))


def read_exr(path) -> np.ndarray:
    """Read an EXR back as float32 [H, W, C]."""
    import mitsuba as mi
    return np.array(mi.Bitmap(str(path)), dtype=np.float32)
