r"""Exact direct terms beside the SH product: what is not low-frequency.

A real sky is a soft dome plus a sun a fraction of a degree wide; projected to SH
the sun needs orders far beyond any ``max_order`` (it rings instead). As in PRT
practice the two are split (:func:`mi_shprod.prt.lighting.projection.project_lighting`):

* ``directional`` emitters: a direct light each (direction and irradiance from
  ``emitter.sample_direction``).
* Mitsuba's ``sunsky``: its sky goes through SH (projected from a copy of the
  emitter with ``sun_scale = 0``), its sun is a direct light: the direction of the
  disk's centre (``sun_direction``) and the irradiance ``∫_disk (L_sunsky − L_sky) dω``
  (the disk's edge found by bisection along the radius, then Gauss–Legendre in the
  radius × uniform azimuth over the disk: :func:`mi_shprod.quadrature.sphere_rule`
  with those polar nodes, in the frame whose pole is the sun).
* ``envmap`` with ``sun_threshold = s > 0``: the **brightest compact lobe** is pulled
  out. Detection: pixel luminance Y (Rec. 709 weights); if ``max Y > s · median Y``,
  the lobe is the set of pixels with ``Y > s · median Y`` connected (8-neighbours,
  periodic in azimuth) to the brightest one, provided it covers at most the solid
  angle of a cap of ``LOBE_MAX_RADIUS`` degrees and spans at most that around its
  centroid (else it is not compact and stays in SH, with a note). Its pixels are
  replaced by the median of the pixels bordering it (the sky behind the sun) in the
  map that SH projects; what is taken out is the excess ``(L_p − L_fill) w_p`` of
  each pixel (``w_p``: the pixel's solid-angle weight under Mitsuba's bilinear
  lookup, rows at θ = jπ/(H−1)). How the lobe is shaded depends on its size:

  - within ``SUN_MAX_RADIUS`` of its centroid: one :class:`DirectLight` toward the
    luminance-weighted centroid with the irradiance ``Σ (L_p − L_fill) w_p`` (a sun:
    hard shadows, noise-free);
  - wider, up to ``LOBE_MAX_RADIUS`` (a window, a bright patch of overcast sky): a
    :class:`LobeLight`, the excess pixels themselves as a light shaded by sampling:
    ``emitter_samples`` directions per camera sample, each a pixel drawn with
    probability ∝ its excess luminance power, a shadow ray and ``bsdf.eval`` toward
    it, weighted by its power / probability (unbiased for the lobe: its penumbrae
    are the reference's, where one direction would give a hard shadow, and SH at
    ``max_order`` would blur them away).
* ``envmap`` with ``sun_threshold = auto`` (the default), the rule in one place
  (applied by :func:`~mi_shprod.prt.lighting.projection.project_lighting`):

  1. the whole map is projected at the lighting's order (``auto``: ``max_order``; an
     explicit ``light_order`` n: n); if SH captures ``1 − tolerance`` of its energy
     there (:func:`split_wanted`, the comparison of ``auto`` orders), nothing is split;
  2. else the threshold is the first of :data:`AUTO_THRESHOLDS` (50, 20, 10 ×
     the median luminance) that the brightest pixel exceeds (50: the value
     validated on scene (a, sky); 20 and 10 catch a hazy or low sun that SH still
     cannot carry; a lower threshold only grows the lobe, so the ladder stops at the
     first one the peak passes), and the lobe is detected as above (compact: within
     ``LOBE_MAX_RADIUS``; a wider bright region stays in SH with the reason);
  3. the filled map is projected, and the split is kept only if it improves the
     fraction of the lighting's energy the image gets right
     (:func:`captured_with_lights`: the SH part's captured energy with the lights
     shaded exactly counted as captured; :func:`split_improves`). The summary
     gives both fractions.

  ``sun_threshold = 0`` never splits; a number > 0 always tries that threshold.

At render time (:mod:`mi_shprod.prt.shading.direct`, at every camera hit of both
shading sites) a direct light adds ``V(x, ω_s) · f(x, ω_o, ω_s) cos θ_s · E``
with a shadow ray toward ω_s and ``bsdf.eval`` (which includes the cosine), as
Mitsuba's own direct-lighting integrators do: hard shadows of a point-like sun (a real 0.5° sun gives a
penumbra ~1 % of the occluder distance wide); a :class:`LobeLight` adds the mean
of that over its sampled directions. The bounced light of both enters through the
interreflection nodes (:meth:`DirectLight.node_samples`: the one direction, or a
stratified set of :data:`NODE_SAMPLES` pixels of a lobe).

Dirac lobes: a BSDF with a smooth (Dirac) reflection beside its other lobes, e.g.
``plastic``'s coating, adds the mirror term ``w · L_env(ω_r) · V(x, ω_r)`` at
every hit (``bsdf.sample`` restricted to ``DeltaReflection``: ω_r and the weight w,
the coating's Fresnel reflectance times its specular reflectance), with
``L_env`` the original environment emitter (sun included) and light arriving
through other surfaces not included, like the rest of ``shprt``.
"""
from __future__ import annotations

import math

import numpy as np

from .emitters import emitter_scale, eval_radiance, to_world_matrix
from ...geometry import envmap_angles, envmap_directions
from ...quadrature import gauss_legendre_01, sphere_rule

SUN_MAX_RADIUS = 10.0      # degrees: up to this a lobe is shaded as one direction (a 'sun')
LOBE_MAX_RADIUS = 30.0     # degrees: up to this a wider lobe is split off and sampled (LobeLight)
NODE_SAMPLES = 64          # a LobeLight's directions per interreflection node (stratified)
AUTO_THRESHOLDS = (50.0, 20.0, 10.0)   # sun_threshold = auto: × the median luminance, tried in turn
_LUMA = np.array([0.2126, 0.7152, 0.0722])


class DirectLight:
    """A light shaded exactly: unit world ``direction`` toward it, ``irradiance``
    (numpy [C]), where it came from (``source``) and its angular radius."""

    def __init__(self, direction, irradiance, source, radius_deg=0.0, detail=""):
        d = np.asarray(direction, dtype=np.float64).reshape(3)
        self.direction = d / np.linalg.norm(d)
        self.irradiance = np.asarray(irradiance, dtype=np.float64).reshape(-1)
        self.source, self.radius_deg, self.detail = source, float(radius_deg), detail

    def transformed(self, R, scale=1.0):
        """The light after the environment it came from was rotated by R and rescaled."""
        return DirectLight(np.asarray(R) @ self.direction, self.irradiance * scale, self.source,
                           self.radius_deg, self.detail)

    def describe(self) -> str:
        e = ", ".join(f"{x:.4g}" for x in self.irradiance)
        d = ", ".join(f"{x:+.3f}" for x in self.direction)
        r = f", radius {self.radius_deg:.2f} deg" if self.radius_deg > 0 else ""
        return f"{self.source}: direction ({d}), irradiance ({e}){r}{self.detail}"

    def node_samples(self):
        """``(directions [K, 3], irradiances [K, C])`` whose sum stands for the light at
        an interreflection node: the one direction."""
        return self.direction[None, :], self.irradiance[None, :]

    def sh_energy(self, n: int) -> float:
        """Energy of the light's order-n SH projection, summed over channels: a
        direction d of irradiance E has coefficients E·y_lm(d), whose order-n
        truncation has energy E² Σ_{l<n} Σ_m y_lm(d)² = E² n² / (4π)."""
        return float((self.irradiance ** 2).sum()) * n * n / (4.0 * math.pi)


class LobeLight(DirectLight):
    """A bright lobe too wide for one direction, shaded by sampling its pixels
    (module docstring): unit ``directions`` [P, 3] (world), per-pixel ``power``
    [P, C] (excess radiance × solid-angle weight × the emitter's scale) and the
    sampling probabilities ``pmf`` [P] (∝ the pixel's power summed over channels,
    sum 1; a pixel of probability 0 has no power).
    ``direction`` / ``irradiance``: the centroid and the total power (what the
    summary and the change detection read)."""

    def __init__(self, directions, power, pmf, source, radius_deg, detail=""):
        self.directions = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        self.power = np.asarray(power, dtype=np.float64).reshape(self.directions.shape[0], -1)
        pmf = np.asarray(pmf, dtype=np.float64).reshape(-1)
        self.pmf = pmf / pmf.sum()
        ex = self.power.sum(1)
        cen = (self.directions * ex[:, None]).sum(0)
        super().__init__(cen, self.power.sum(0), source, radius_deg, detail)
        self._buffers = None

    def transformed(self, R, scale=1.0):
        R = np.asarray(R, dtype=np.float64)
        return LobeLight(self.directions @ R.T, self.power * scale, self.pmf, self.source, self.radius_deg,
                         self.detail)

    def describe(self) -> str:
        return super().describe() + f"; sampled over its {self.directions.shape[0]} pixels"

    def node_samples(self, k: int = NODE_SAMPLES):
        """A stratified set of ``k`` pixels (the pmf's quantiles at (i + ½)/k), each
        weighted by power / (k · pmf): an unbiased, deterministic k-point estimate."""
        cdf = np.cumsum(self.pmf)
        idx = np.minimum(np.searchsorted(cdf, (np.arange(k) + 0.5) / k), self.pmf.size - 1)
        return self.directions[idx], self.power[idx] / (k * self.pmf[idx, None])

    def sh_energy(self, n: int) -> float:
        """Energy of the lobe's own order-n SH projection ``Σ_p power_p y_lm(d_p)``."""
        from ...sh import eval_sh
        c = eval_sh(n, self.directions).T @ self.power          # [n², C]
        return float((c ** 2).sum())

    def buffers(self, channels: int):
        """The pixels as Dr.Jit arrays, uploaded once per light: (the directions as
        a Vector3f source, the weights power/pmf per channel, a
        ``mi.DiscreteDistribution`` over the pmf)."""
        if self._buffers is None:
            import mitsuba as mi
            p = self.pmf[:, None]
            w = np.divide(self.power[:, :channels], p, out=np.zeros_like(self.power[:, :channels]), where=p > 0)
            self._buffers = ([mi.Float(np.ascontiguousarray(self.directions[:, j], dtype=np.float32))
                              for j in range(3)],
                             [mi.Float(np.ascontiguousarray(w[:, min(c, w.shape[1] - 1)], dtype=np.float32))
                              for c in range(channels)],
                             mi.DiscreteDistribution(mi.Float(np.ascontiguousarray(self.pmf, dtype=np.float32))))
        return self._buffers


# ---------------------------------------------------------------------------- sources

def directional_light(emitter, channels: int) -> DirectLight:
    import mitsuba as mi
    import drjit as dr
    it = dr.zeros(mi.Interaction3f, 1)
    ds, w = emitter.sample_direction(it, mi.Point2f(0.5, 0.5))
    d = np.array([float(np.asarray(ds.d[j]).ravel()[0]) for j in range(3)])
    E = _spectrum(w, channels)
    name = f"directional '{emitter.id()}'" if emitter.id() else "directional"
    dl = DirectLight(d, E, name)
    dl.emitter = emitter        # read live where its parameters carry gradients (shading.direct)
    return dl


def _spectrum(v, channels):
    import drjit as dr
    a = np.asarray(dr.detach(v), dtype=np.float64).reshape(-1)
    return np.resize(a, channels) if a.size != channels else a


def _frame(d):
    a = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(d, a)
    u /= np.linalg.norm(u)
    return u, np.cross(d, u)


def sunsky_split(emitter, channels: int):
    """(sky-only copy of a ``sunsky`` emitter, the sun as a DirectLight)."""
    import mitsuba as mi
    p = mi.traverse(emitter)

    def f(k):
        return float(np.asarray(p[k]).ravel()[0])
    M = np.asarray(p["to_world"].matrix, dtype=np.float64).reshape(4, 4)
    sd = np.asarray(p["sun_direction"], dtype=np.float64).reshape(-1)[:3]
    props = {"type": "sunsky", "sun_direction": [float(x) for x in sd], "turbidity": f("turbidity"),
             "sun_scale": 0.0, "sky_scale": f("sky_scale"), "to_world": _transform(M)}
    if "albedo.value" in p:
        props["albedo"] = f("albedo.value")
    sky = mi.load_dict(props)
    d = M[:3, :3] @ sd
    d /= np.linalg.norm(d)
    u, v = _frame(d)

    def sun_only(a):          # radial profile (all channels) at angle a [rad] along u
        dirs = np.cos(a)[:, None] * d + np.sin(a)[:, None] * u
        return (eval_radiance(emitter, dirs) - eval_radiance(sky, dirs)).sum(0)
    lo, hi = 0.0, math.radians(SUN_MAX_RADIUS)
    peak = sun_only(np.array([0.0]))[0]
    if peak <= 0:
        return sky, None
    for _ in range(60):          # the disk's edge: where the sun's radiance falls below 1e-4 of its peak
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if sun_only(np.array([mid]))[0] > 1e-4 * peak else (lo, mid)
    radius = hi
    x01, w01 = gauss_legendre_01(48)          # Gauss–Legendre in the angle from the centre
    r = radius * x01
    dirs, wts = sphere_rule((r, radius * w01 * np.sin(r)), 96, phi_offset=0.5,
                            frame=np.stack([u, v, d], axis=1))
    L = eval_radiance(emitter, dirs) - eval_radiance(sky, dirs)
    E = _spectrum(L @ wts, channels)
    name = f"sun of sunsky '{emitter.id()}'" if emitter.id() else "sun of sunsky"
    return sky, DirectLight(d, E, name, math.degrees(radius))


def _pixel_weights(H, W):
    """Solid-angle weights [H] of an envmap row under Mitsuba's bilinear lookup
    (row j at θ_j = jπ/(H−1), hat functions in θ), per pixel (× 2π/W)."""
    th, _ = envmap_angles(np.arange(H), 0, H, W)
    x01, w01 = gauss_legendre_01(8)
    out = np.zeros(H)
    for j in range(H):
        for a, b in ((j - 1, j), (j, j + 1)):
            if a < 0 or b > H - 1:
                continue
            t = th[a] + (th[b] - th[a]) * x01
            hat = (t - th[a]) / (th[b] - th[a]) if b == j else (th[b] - t) / (th[b] - th[a])
            out[j] += np.sum((th[b] - th[a]) * w01 * hat * np.sin(t))
    return out * (2 * math.pi / W), th


def _region(Y, seed, thresh, wrow, max_area):
    """Pixels with Y > thresh connected (8-neighbours, periodic in φ) to ``seed``, or
    None once their solid angle (``wrow``: per row) passes ``max_area``."""
    H, W = Y.shape
    mask = np.zeros_like(Y, dtype=bool)
    stack = [seed]
    mask[seed] = True
    area = float(wrow[seed[0]])
    while stack:
        i, j = stack.pop()
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                a, b = i + di, (j + dj) % W
                if 0 <= a < H and not mask[a, b] and Y[a, b] > thresh:
                    mask[a, b] = True
                    stack.append((a, b))
                    area += float(wrow[a])
                    if area > max_area:       # not compact: give up early
                        return None
    return mask


def cap_solid_angle(radius_deg: float) -> float:
    """Solid angle [sr] of a spherical cap of angular radius ``radius_deg``."""
    return 2.0 * math.pi * (1.0 - math.cos(math.radians(radius_deg)))


# ---------------------------------------------------------------- sun_threshold = auto

def split_wanted(captured: float, tolerance: float) -> bool:
    """``auto``: try to split a sun off only where the SH lighting at its order
    captures less than ``1 − tolerance`` of its energy (the comparison of
    :func:`~mi_shprod.prt.common.spectra.order_from_spectrum`, so an ``auto`` order
    that reached the tolerance never splits)."""
    return not float(captured) >= (1.0 - float(tolerance)) * (1 - 1e-12)


def split_improves(before: float, after: float) -> bool:
    """``auto`` keeps a split only if the image gets more of the lighting right with it
    (both from :func:`captured_with_lights`)."""
    return float(after) > float(before)


def captured_with_lights(captured: float, energy: float, lights, n: int) -> float:
    r"""The fraction of the lighting's energy at order n that the image gets right:
    the SH part's captured fraction ``captured`` of its energy ``energy``, with the
    lights shaded exactly counted as captured at the energy they would have had in SH.

    Each light's energy is that of its own order-n projection
    (:meth:`DirectLight.sh_energy`)."""
    E = float(energy)
    direct = sum(dl.sh_energy(n) for dl in lights)
    total = E + direct
    if not total > 0:
        return 1.0
    return (float(captured) * E + direct) / total


def auto_threshold(emitter):
    """The first of :data:`AUTO_THRESHOLDS` that the map's brightest pixel exceeds
    (× its median luminance), or None; and the peak / median ratio."""
    _, _, Y, med = _luminance(emitter)
    ratio = float(Y.max()) / max(med, 1e-30)
    for s in AUTO_THRESHOLDS:
        if ratio > s:
            return s, ratio
    return None, ratio


def _luminance(emitter):
    """(traversed parameters, the bitmap [H, W, C] without Mitsuba's wrap columns,
    its luminance Y [H, W], median Y)."""
    import mitsuba as mi
    p = mi.traverse(emitter)
    data = np.array(p["data"], dtype=np.float64)
    img = data[:, 1:-1, :]                               # Mitsuba 3.9 adds a wrap column each side
    Y = img[..., :3] @ _LUMA if img.shape[2] >= 3 else img[..., 0]
    return p, img, Y, float(np.median(Y))


def envmap_sun(emitter, threshold: float, channels: int):
    """(envmap with its sun filled in, the sun as a DirectLight, note) or
    (None, None, note) when no compact lobe brighter than ``threshold`` × median."""
    import mitsuba as mi
    p, img, Y, med = _luminance(emitter)
    H, W = img.shape[:2]
    C = min(3, img.shape[2])
    seed = np.unravel_index(int(np.argmax(Y)), Y.shape)
    if not (Y[seed] > threshold * max(med, 1e-30)):
        return None, None, f"no pixel brighter than sun_threshold × median ({threshold:g} × {med:.3g})"
    wrow, th = _pixel_weights(H, W)
    reg = _region(Y, seed, threshold * med, wrow, cap_solid_angle(LOBE_MAX_RADIUS))
    if reg is None:
        return None, None, (f"the pixels brighter than sun_threshold × median cover more than a "
                            f"{LOBE_MAX_RADIUS:g} deg cap: not compact, left in SH")
    _, ph = envmap_angles(0, np.arange(W), H, W)
    dirs = envmap_directions(th, ph, _rotation(to_world_matrix(emitter)))
    ring = np.zeros_like(reg)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            ring |= np.roll(np.roll(reg, di, 0), dj, 1)
    ring &= ~reg
    fill = np.median(img[ring], axis=0) if ring.any() else np.zeros(img.shape[2])
    excess = np.maximum(img[reg] - fill, 0.0)
    wp = wrow[np.nonzero(reg)[0]]
    ex_y = excess[:, :3] @ _LUMA if C == 3 else excess[:, 0]
    cen = (dirs[reg] * (ex_y * wp)[:, None]).sum(0)
    if np.linalg.norm(cen) <= 0:
        return None, None, "the brightest lobe has no excess over its surroundings"
    cen /= np.linalg.norm(cen)
    radius = math.degrees(float(np.max(np.arccos(np.clip(dirs[reg] @ cen, -1, 1)))))
    if radius > LOBE_MAX_RADIUS:
        return None, None, (f"the brightest lobe spans {radius:.1f} deg (> {LOBE_MAX_RADIUS:g}): not compact, "
                            "left in SH")
    scale = emitter_scale(emitter)
    E = scale * (excess * wp[:, None]).sum(0)
    total = scale * (img * wrow[:, None, None]).sum((0, 1))
    filled = img.copy()
    filled[reg] = fill
    sub = mi.load_dict({"type": "envmap", "bitmap": mi.Bitmap(np.ascontiguousarray(filled, dtype=np.float32)),
                        "to_world": _transform(np.asarray(p["to_world"].matrix, dtype=np.float64)),
                        "scale": float(scale)})
    frac = float(np.sum(E[:C]) / max(np.sum(total[:C]), 1e-30))
    detail = f", {int(reg.sum())} pixels, {100 * frac:.1f}% of the map's power"
    if radius <= SUN_MAX_RADIUS:
        name = f"sun of envmap '{emitter.id()}'" if emitter.id() else "sun of envmap"
        light = DirectLight(cen, _spectrum(E[:channels] if E.size >= channels else E, channels), name, radius,
                            detail)
    else:
        name = f"bright lobe of envmap '{emitter.id()}'" if emitter.id() else "bright lobe of envmap"
        power = scale * excess * wp[:, None]
        power = power[:, np.minimum(np.arange(channels), power.shape[1] - 1)]
        light = LobeLight(dirs[reg], power, power.sum(1), name, radius, detail)
    return sub, light, ""


def _transform(M):
    import mitsuba as mi
    return mi.ScalarTransform4f(np.ascontiguousarray(np.asarray(M).reshape(4, 4), dtype=np.float32))


def _rotation(M):
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=np.float64)[:3, :3])
    return U @ Vt
