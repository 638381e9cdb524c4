r"""Distant lighting of a Mitsuba scene projected onto real SH (per RGB channel).

Supported emitters
------------------
* ``envmap``: projected onto SH of order ``n`` by a quadrature *aligned with the
  emitter's pixels* in its local frame, evaluated through ``emitter.eval`` (so
  the emitter's ``to_world``, ``scale`` and Mitsuba's own bilinear lookup are
  respected exactly). Mitsuba 3.9.1's envmap is linear in θ between pixel rows
  (row ``j`` at ``θ = jπ/(H-1)``, poles included) and linear in φ between column
  centres (``φ_i = (i+½)2π/W``), in the local Y-up frame
  ``d = (sinφ sinθ, cosθ, -cosφ sinθ)`` (:mod:`mi_shprod.geometry`). On each of
  the ``(H-1) × W`` cells between rows and column centres the integrand
  ``L(θ, φ) y_lm(θ, φ) sin θ`` is smooth, and a ``q × q`` Gauss–Legendre rule
  (``q = 3`` by default, 2 for very large maps) integrates it to high accuracy
  (error ``O(h^{2q})`` on a cell of size h; no interpolation kinks fall inside a
  cell). Directions are mapped to
  world space with ``to_world``, and the SH basis is evaluated in world space.
* ``constant``: order 1, ``L_00 = 2√π · radiance``.
* ``shenv`` (:mod:`.shenv`, SH coefficients as an emitter): its coefficients,
  rotated by its ``to_world`` and times its ``scale``, exactly (:func:`project_shenv`);
  a change of any of its parameters re-reads them (no quadrature, so no relighting
  shortcut is needed).

* ``sunsky``: its sky projected from ``eval`` (:func:`project_sky`), its sun split
  off and shaded exactly (:mod:`.direct`); ``directional`` lights are shaded exactly
  too, and an envmap's compact sun where SH cannot carry it (``sun_threshold``,
  ``auto`` by default; :attr:`Lighting.direct`).

Anything else (``point``, ``spot``, area lights on shapes, ...) is not distant
lighting: a :class:`LightingError` names it (:mod:`.emitters`). A scene without an
emitter is an error too.
"""
from __future__ import annotations

import math
import time

import numpy as np

# emitter access lives in .emitters; these names stay importable from here
from .emitters import (LightingError, emitter_class, emitter_kind, emitter_label,  # noqa: F401
                       emitter_scale, environment_emitter, eval_radiance, scene_emitters, to_world_matrix,
                       check_rotation, local_emitters)
from ..common.spectra import order_from_spectrum, band_energy
from ...geometry import envmap_angles, envmap_directions, envmap_frame
from ...quadrature import gauss_legendre_01, project_on_sphere, sphere_rule
from ...sh import SQRT4PI, eval_sh


def envmap_quadrature(H: int, W: int, q: int = 3):
    """Pixel-aligned quadrature of an H×W Mitsuba envmap in its *local* frame.

    Returns ``(theta [Nt], wtheta [Nt], phi [Np], wphi [Np])`` with
    ``∫ F dΩ ≈ Σ_ij wtheta_i wphi_j F(θ_i, φ_j)`` (the ``sin θ`` is in ``wtheta``).

    A composite rule (``q`` Gauss nodes per pixel cell in θ and in φ), not the
    Gauss–Legendre(cos θ) × uniform-φ :func:`mi_shprod.quadrature.sphere_rule`: its
    cells follow Mitsuba's envmap bitmap layout (module docstring), where the
    bilinear lookup has its kinks, so it stays with the emitter code.
    """
    u, wu = gauss_legendre_01(q)
    th, ph = envmap_angles((np.arange(H - 1)[:, None] + u[None, :]).ravel(),
                           (np.arange(W)[:, None] + u[None, :]).ravel(), H, W)
    ph = ph % (2 * math.pi)
    dth, dph = math.pi / (H - 1), 2.0 * math.pi / W      # cell sizes in θ and φ
    wth = np.tile(wu, H - 1) * dth * np.sin(th)
    wph = np.tile(wu, W) * dph
    return th, wth, ph, wph


class Lighting:
    """SH lighting of a scene: ``coeffs`` float64 [C, n_pre²] plus the chosen order.

    Attributes: ``kind`` ('envmap' | 'constant'), ``emitter``, ``order`` (used by the
    integrator), ``coeffs`` (projection at order ``n_pre >= order``), ``energy``
    (∫ L² dΩ summed over channels), ``captured`` (energy fraction of the order-
    ``order`` truncation), ``reached`` (False when ``auto`` hit ``max_order``),
    ``quadrature`` (text), ``time`` (seconds).
    """

    def __init__(self, kind, emitter, coeffs, energy, order, captured, reached, quadrature, seconds):
        self.kind = kind
        self.emitter = emitter
        self.coeffs = coeffs
        self.energy = energy
        self.order = order
        self.captured = captured
        self.reached = reached
        self.quadrature = quadrature
        self.time = seconds
        self.capped = False
        self.direct = []        # DirectLight list (mi_shprod.prt.lighting.direct): shaded exactly
        self.split_note = ""    # how an envmap's sun was (or was not) split off
        self.sun_auto = None    # sun_threshold = auto: what was tried and why (project_lighting's _auto_sun)
        self.residual = None    # the emitter whose radiance the SH coefficients project (None: ``emitter``)

    @property
    def channels(self) -> int:
        return self.coeffs.shape[0]

    def truncated(self, n: int | None = None, window: str = "none") -> np.ndarray:
        """Coefficients [C, n²] (float64) at order n (default: the chosen order),
        tapered by :func:`band_window` ``window``."""
        n = self.order if n is None else n
        out = np.zeros((self.channels, n * n))
        m = min(n * n, self.coeffs.shape[1])
        out[:, :m] = self.coeffs[:, :m]
        if window != "none":
            sig = band_window(window, n)
            out *= np.repeat(sig, 2 * np.arange(n) + 1)[None, :]
        return out

    def __repr__(self):
        return (f"Lighting({self.kind}, order={self.order}, captured={self.captured:.4f}, "
                f"quadrature={self.quadrature})")


def project_envmap(emitter, n: int, q: int | None = None, chunk: int = 1 << 15):
    """Project an ``envmap`` emitter onto order-n SH per channel.

    Returns ``(coeffs float64 [C, n²], energy float [C] = ∫L_c² dΩ, description)``.
    """
    import mitsuba as mi
    params = mi.traverse(emitter)
    data = params["data"]
    H, W2 = int(data.shape[0]), int(data.shape[1])
    W = W2 - 2  # one wrap column each side (Mitsuba 3.9.1)
    if H < 2 or W < 1:
        raise LightingError(f"shprt: {emitter_label(emitter)} has a bitmap of unexpected shape "
                            f"{tuple(data.shape)}")
    _check_finite_data(emitter, np.asarray(data), params)
    q = envmap_nodes_per_cell(H, W, n) if q is None else q
    th, wth, ph, wph = envmap_quadrature(H, W, q)
    R = to_world_matrix(emitter)
    return _project_any(emitter, n, th, wth, ph, wph, R, chunk) + (
        f"pixel-aligned {q}x{q} Gauss per cell of a {H}x{W} envmap "
        f"({th.size}x{ph.size} nodes)",)


def envmap_nodes_per_cell(H: int, W: int, n: int) -> int:
    """Gauss nodes per pixel cell (each way) of the order-n projection of an H×W
    map: 3, or 2 / 1 for very large maps; more where cells are large compared with
    the basis wavelength (tiny maps)."""
    q = 3 if (H - 1) * W <= 512 * 1024 else (2 if (H - 1) * W <= 2048 * 4096 else 1)
    return min(16, max(q, math.ceil(1.5 * n / (H - 1)) + 1, math.ceil(3.0 * n / W) + 1))


def envmap_nodes(emitter, n: int):
    """``(θ, w_θ, φ, w_φ, R)``: the quadrature :func:`project_envmap` uses at order n
    for ``emitter`` and the rotation part ``R`` of its ``to_world`` (the nodes'
    world directions are ``R · d_local``), for the differentiable twin of the
    projection (:mod:`.lighting_ad`)."""
    import mitsuba as mi
    data = mi.traverse(emitter)["data"]
    H, W = int(data.shape[0]), int(data.shape[1]) - 2
    th, wth, ph, wph = envmap_quadrature(H, W, envmap_nodes_per_cell(H, W, n))
    U, _, Vt = np.linalg.svd(to_world_matrix(emitter))
    return th, wth, ph, wph, U @ Vt


def _check_finite_data(emitter, data: np.ndarray, params):
    """NaN/Inf pixels (or scale) would make every shading point NaN: name them."""
    bad = ~np.isfinite(data)
    if bad.any():
        idx = np.argwhere(bad)
        r, c = int(idx[0][0]), int(idx[0][1]) - 1      # column 0 is Mitsuba's wrap column
        n_bad = int(np.any(bad.reshape(data.shape[0], data.shape[1], -1), axis=-1)[:, 1:-1].sum())
        raise LightingError(
            f"shprt: {emitter_label(emitter)}: {max(n_bad, 1)} pixel(s) are NaN or Inf (first at row {r}, "
            f"column {max(c, 0)}); fix or clamp the bitmap (e.g. np.nan_to_num) before rendering")
    if "scale" in params:
        sc = np.asarray(params["scale"], dtype=np.float64)
        if not np.all(np.isfinite(sc)):
            raise LightingError(f"shprt: {emitter_label(emitter)}: 'scale' is {sc.reshape(-1)[0]}, "
                                "must be finite")


WINDOWS = ("none", "hann", "lanczos")


def band_window(kind: str, n: int) -> np.ndarray:
    r"""Per-band factors σ_l (l < n) that taper truncated lighting against ringing.

    ``none``: σ_l = 1 (the exact truncation; default). ``hann``: σ_l = ½(1 + cos(π l / n)).
    ``lanczos``: σ_l = sinc(l / n) = sin(π l / n) / (π l / n). Both keep σ_0 = 1 (the
    lighting's mean, so a constant environment is unchanged) and fall to 0 toward band
    n, trading sharpness for less Gibbs overshoot (negative lobes) around compact bright
    sources such as a sun (Sloan 2008, "Stupid SH tricks").
    """
    l = np.arange(n, dtype=np.float64)
    if kind == "none":
        return np.ones(n)
    if kind == "hann":
        return 0.5 * (1.0 + np.cos(math.pi * l / n))
    if kind == "lanczos":
        return np.sinc(l / n)
    raise ValueError(f"light_window: must be one of {', '.join(WINDOWS)}, got {kind!r}")


def _project_any(emitter, n, th, wth, ph, wph, R, chunk):
    """Separable path when ``to_world`` is a similarity (rotation × uniform scale,
    which the normalization of directions removes), else the direct one."""
    U, S, Vt = np.linalg.svd(R)
    if S.min() > 0 and S.max() / S.min() < 1 + 1e-5:
        return _project(emitter, n, th, wth, ph, wph, U @ Vt, chunk)
    return _project_general(emitter, n, th, wth, ph, wph, R, chunk)


def band_rotations(G: np.ndarray, n: int):
    """Per-band matrices D_l with y_l(G s) = D_l y_l(s) for an orthogonal G (float64).

    ``D_l = ∫ y_l(G s) y_l(s)ᵀ ds`` by a Gauss–Legendre × uniform rule exact for
    the degree-2(n-1) integrand (every band of real SH is invariant under O(3),
    reflections included, and the basis is orthonormal), so D_l is exact to
    round-off. (einsum, not LAPACK: tiny problems, no BLAS thread contention.)
    """
    s, wt = sphere_rule(n + 1, 2 * n + 1)   # exact to degree min(2n + 1, 2n) >= 2(n - 1)
    Ys = eval_sh(n, s)
    Yg = eval_sh(n, s @ G.T)
    D = []
    for l in range(n):
        sl = slice(l * l, (l + 1) * (l + 1))
        D.append(np.einsum("k,ki,kj->ij", wt, Yg[:, sl], Ys[:, sl]))
    return D


def _project(emitter, n, th, wth, ph, wph, R, chunk):
    """Separable projection on the (θ, φ) product rule of the local frame, then a rotation.

    In local angles the basis separates, y_lm = C_l^|m|(cos θ) Φ_m(φ), so the
    coefficients in the local SH frame cost O(N_θ N_φ n) (φ sums, then θ sums).
    World coefficients follow exactly by the per-band rotation D_l of
    G = to_world · A (A: SH-frame coordinates -> envmap local frame).
    """
    from ...sh import legendre_table
    rows = max(1, chunk // ph.size)
    ms = np.arange(n)
    cos_t = np.cos(np.outer(ph, ms)) * wph[:, None]       # [Nφ, n]
    sin_t = np.sin(np.outer(ph, ms)) * wph[:, None]
    Ct = legendre_table(n, np.ascontiguousarray(np.cos(th), dtype=np.float64).tobytes())  # [Nθ, l, m]
    C = None
    for r0 in range(0, th.size, rows):
        sl = slice(r0, r0 + rows)
        d = envmap_directions(th[sl], ph, R)         # world directions
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        Lr = eval_radiance(emitter, d.reshape(-1, 3))    # [C, rows·Nφ]
        if C is None:
            C = Lr.shape[0]
            Fc = np.zeros((C, th.size, n))
            Fs = np.zeros((C, th.size, n))
            energy = np.zeros(C)
        Lr = Lr.reshape(C, -1, ph.size)
        Fc[:, sl] = np.einsum("crj,jm->crm", Lr, cos_t)
        Fs[:, sl] = np.einsum("crj,jm->crm", Lr, sin_t)
        energy += np.einsum("cij,i,j->c", Lr * Lr, wth[sl], wph)
    # local-frame coefficients
    loc = np.zeros((C, n * n))
    W = Ct * wth[:, None, None]                          # [Nθ, l, m]
    for l in range(n):
        loc[:, l * l + l] = np.einsum("ci,i->c", Fc[:, :, 0], W[:, l, 0])
        for m in range(1, l + 1):
            loc[:, l * l + l + m] = math.sqrt(2) * np.einsum("ci,i->c", Fc[:, :, m], W[:, l, m])
            loc[:, l * l + l - m] = math.sqrt(2) * np.einsum("ci,i->c", Fs[:, :, m], W[:, l, m])
    D = band_rotations(R @ envmap_frame(), n)
    out = np.zeros_like(loc)
    for l in range(n):
        sl = slice(l * l, (l + 1) * (l + 1))
        out[:, sl] = _rotate_band(loc[:, sl], D[l])
    return out, energy


def _project_general(emitter, n, th, wth, ph, wph, R, chunk):
    """Direct projection for a ``to_world`` that is not a similarity (shear or
    non-uniform scale): nodes d_w = R d / |R d| with the solid-angle Jacobian
    |det R| / |R d|³, and the basis evaluated at every node."""
    rows = max(1, chunk // ph.size)
    detR = abs(float(np.linalg.det(R)))
    C = None
    for r0 in range(0, th.size, rows):
        sl = slice(r0, r0 + rows)
        d = envmap_directions(th[sl], ph, R).reshape(-1, 3)
        nr = np.linalg.norm(d, axis=-1)
        d /= nr[:, None]
        w = (wth[sl][:, None] * wph[None, :]).ravel() * detR / nr ** 3
        L = eval_radiance(emitter, d)
        if C is None:
            C = L.shape[0]
            coeffs = np.zeros((C, n * n))
            energy = np.zeros(C)
        coeffs += np.einsum("cn,n,ni->ci", L, w, eval_sh(n, d))
        energy += np.einsum("cn,n->c", L * L, w)
    return coeffs, energy


def _rotate_band(c_loc, D):
    """World coefficients of one band from local-frame ones.

    F(d_w) = Σ c_loc · y(s) with d_w = G s; y_world(G s) = D y(s) ⇒ y(s) = Dᵀ y_world(G s)
    (D is orthogonal), so F = Σ (D c_loc) · y_world: c_world = D c_loc.
    """
    return c_loc @ D.T


def project_lighting(scene, order=None, tolerance: float = 0.01, max_order: int = 12,
                     sun_threshold="auto") -> Lighting:
    """Lighting of ``scene``: the SH projection of its environment and its order
    (``order=None``: auto), and in ``.direct`` the lights shaded exactly: its
    ``directional`` emitters, the sun of a ``sunsky``, and the brightest compact lobe
    of an ``envmap`` (:mod:`.direct`), each removed from what SH projects. The
    envmap's lobe: with ``sun_threshold = s > 0`` the lobe above s × the median
    luminance; with ``'auto'`` (the default) only where SH at the order (``auto``:
    ``max_order``) cannot capture ``1 − tolerance`` of the map's energy and the split
    improves what the image gets right (:func:`_auto_sun`; the rule in
    :mod:`.direct`'s docstring); ``0`` never."""
    import mitsuba as mi
    import drjit as dr
    from . import direct as _direct
    t0 = time.perf_counter()
    em, dirs = scene_emitters(scene)
    C = max(1, dr.size_v(mi.Spectrum))
    lights = [_direct.directional_light(e, C) for e in dirs]
    if em is None:
        L = Lighting("none", None, np.zeros((C, 1)), 0.0, 1, 1.0, True,
                     "no environment", time.perf_counter() - t0)
        L.direct = lights
        return L
    kind = emitter_kind(em)
    if kind == "shenv":
        out = project_shenv(em, order, max_order, t0)
        out.direct = lights
        return out
    if kind != "constant":
        check_rotation(em)
    if kind == "constant":
        L = eval_radiance(em, np.array([[0.0, 0.0, 1.0]]))[:, 0]
        coeffs = (SQRT4PI * L)[:, None]
        energy = float(np.sum(4 * math.pi * L * L))
        out = Lighting(kind, em, coeffs, energy, 1, 1.0, True, "constant (exact)",
                       time.perf_counter() - t0)
        out.direct = lights
        return out
    n_pre = order if order is not None else max_order
    note, auto = "", None
    if kind == "sunsky":
        sky, sun = _direct.sunsky_split(em, C)
        lights += [sun] if sun is not None else []
        coeffs, energy, desc = project_sky(sky, n_pre)
        proj = sky
    elif isinstance(sun_threshold, str):
        if sun_threshold != "auto":
            raise ValueError(f"sun_threshold: 'auto', 0 or a number > 0, got {sun_threshold!r}")
        proj, coeffs, energy, desc, lights, note, auto = _auto_sun(em, order, n_pre, tolerance, max_order,
                                                                   lights, C)
    else:
        proj = em
        if sun_threshold > 0:
            sub, sun, note = _direct.envmap_sun(em, sun_threshold, C)
            if sub is not None:
                proj = sub
                lights.append(sun)
        coeffs, energy, desc = project_envmap(proj, n_pre)
    total, n, captured, reached = _pick_order(coeffs, energy, order, tolerance, max_order)
    L = Lighting(kind, em, coeffs, total, n, captured, reached, desc, time.perf_counter() - t0)
    L.to_world, L.scale = to_world_matrix(em), emitter_scale(em)
    L.direct, L.split_note = lights, note
    L.sun_auto = auto if kind == "envmap" and isinstance(sun_threshold, str) else None
    L.residual = proj       # the emitter SH projects (sun filled in / removed): shading.sampled reads it
    return L


def project_shenv(em, order=None, max_order: int = 12, t0=None) -> Lighting:
    """The lighting of a ``shenv`` emitter, read from its coefficients (no quadrature):
    its world coefficients (rotated by ``to_world`` band by band, times ``scale``:
    :func:`.shenv.world_coefficients`), energy ``Σ c²`` (exact: the basis is
    orthonormal and the function is band-limited), order the emitter's ``n``, capped
    by ``order`` (``light_order``) when given, else by ``max_order``."""
    t0 = time.perf_counter() if t0 is None else t0
    coeffs = shenv_coefficients(em)
    n_em = int(round(math.sqrt(coeffs.shape[1])))
    energy = float(np.sum(coeffs * coeffs))
    n = min(order, n_em) if order is not None else min(n_em, max_order)
    bands = band_energy(coeffs)
    captured = float(np.sum(bands[:n]) / energy) if energy > 0 else 1.0
    reached = order is not None or n_em <= max_order
    L = Lighting("shenv", em, coeffs, energy, n, captured, reached,
                 f"shenv coefficients of order {n_em} (exact, no projection)", time.perf_counter() - t0)
    L.to_world, L.scale = to_world_matrix(em), emitter_scale(em)
    L.residual = em
    return L


def shenv_coefficients(em) -> np.ndarray:
    """A ``shenv`` emitter's world coefficients ``[C, n²]`` (float64) read from its
    parameters: ``coeffs`` (``[n², C]``) rotated by ``to_world`` band by band
    (:func:`band_rotations`, :func:`_rotate_band`) and times ``scale``, so that
    ``F(d) = Σ c_world · y(d)`` exactly."""
    import mitsuba as mi
    import drjit as dr
    params = mi.traverse(em)
    t = params["coeffs"]
    c = np.asarray(dr.detach(t.array), dtype=np.float64).reshape(int(t.shape[0]), int(t.shape[1])).T
    n = int(round(math.sqrt(c.shape[1])))
    R = to_world_matrix(em)
    out = c.copy()
    if not np.allclose(R, np.eye(3), atol=1e-12):
        for l, D in enumerate(band_rotations(R, n)):
            sl = slice(l * l, (l + 1) * (l + 1))
            out[:, sl] = _rotate_band(c[:, sl], D)
    return out * emitter_scale(em)


def _pick_order(coeffs, energy, order, tolerance, max_order):
    """(total energy, order, captured fraction, reached) of a projection: ``auto``
    (``order=None``) by :func:`order_from_spectrum`, else the given order."""
    total = float(np.sum(energy))
    bands = band_energy(coeffs)
    if order is None:
        n, captured, reached = order_from_spectrum(bands, total, tolerance, max_order)
    else:
        n = order
        captured = float(np.sum(bands) / total) if total > 0 else 1.0
        reached = True
    return total, n, captured, reached


def _auto_sun(em, order, n_pre, tolerance, max_order, lights, C):
    """``sun_threshold = 'auto'`` on an envmap (the rule: :mod:`.direct`'s docstring).

    Returns ``(projected emitter, coeffs, energy, description, lights, note, record)``;
    ``record`` is None where SH captures the map (nothing tried), else a dict: ``split``
    (bool), ``threshold`` (× median, or None), ``before`` / ``after`` (the fractions of
    :func:`.direct.captured_with_lights` without / with the split; ``after`` None when
    no lobe was found) and ``why`` (the reason when not split)."""
    from . import direct as _direct
    coeffs, energy, desc = project_envmap(em, n_pre)
    total, n, cap, _ = _pick_order(coeffs, energy, order, tolerance, max_order)
    if not _direct.split_wanted(cap, tolerance):
        return em, coeffs, energy, desc, lights, "", None
    before = _direct.captured_with_lights(cap, total, lights, n)
    head = (f"auto: SH at n_L={n} captures {100 * cap:.2f}% of the envmap's energy, less than "
            f"{100 * (1 - tolerance):g}%")
    rec = dict(split=False, threshold=None, before=before, after=None, why="")
    s, ratio = _direct.auto_threshold(em)
    if s is None:
        rec["why"] = (f"no compact bright lobe: the brightest pixel is {ratio:.3g} x the median luminance "
                      f"(a sun needs > {_direct.AUTO_THRESHOLDS[-1]:g} x)")
    else:
        rec["threshold"] = s
        sub, sun, why = _direct.envmap_sun(em, s, C)
        if sub is None:
            rec["why"] = f"{why} (threshold {s:g} x median)"
        else:
            c2, e2, d2 = project_envmap(sub, n_pre)
            t2, n2, cap2, _ = _pick_order(c2, e2, order, tolerance, max_order)
            rec["after"] = after = _direct.captured_with_lights(cap2, t2, lights + [sun], n2)
            if _direct.split_improves(before, after):
                rec["split"] = True
                how = "sampled its pixels" if isinstance(sun, _direct.LobeLight) else "shaded it exactly"
                note = (f"{head}: split off the brightest compact lobe (pixels above {s:g} x the median "
                        f"luminance, {sun.radius_deg:.1f} deg) and {how}; the image gets {100 * after:.2f}% of the lighting's "
                        f"energy right with the split (SH at n_L={n2} captures {100 * cap2:.2f}% of the rest, "
                        f"the exact lights counted as captured), {100 * before:.2f}% without")
                return sub, c2, e2, d2, lights + [sun], note, rec
            rec["why"] = (f"splitting the lobe above {s:g} x median would not improve what the image gets right "
                          f"({100 * after:.2f}% with it, {100 * before:.2f}% without)")
    return em, coeffs, energy, desc, lights, f"{head}; no split: {rec['why']}", rec


def project_sky(emitter, n: int, n_theta: int = 256):
    """Order-n projection of any environment emitter by its ``eval`` (e.g. the sky of
    a ``sunsky``): Gauss–Legendre in cos θ × uniform φ over the world sphere,
    ``n_theta`` × 2·``n_theta`` nodes (the sky's horizon is a kink, so many nodes)."""
    nt = max(int(n_theta), 2 * n)
    coeffs, energy = project_on_sphere(lambda d: eval_radiance(emitter, d), n, nt, 2 * nt, phi_offset=0.5)
    return coeffs, energy, f"GL {nt}x{2 * nt} nodes over the sphere (emitter eval)"


def _rotation_part(M):
    """M itself when it is a rotation (within 1e-5), else None (an environment's
    scale or shear is refused by :func:`~.emitters.check_rotation`)."""
    U, S, Vt = np.linalg.svd(M)
    R = U @ Vt
    if np.abs(S - 1.0).max() > 1e-5 or np.linalg.det(R) < 0:
        return None
    return R


def relight(prev: Lighting, emitter, changed) -> Lighting | None:
    """The lighting after a change of only the envmap's ``to_world`` and/or ``scale``,
    from the previous frame's projection without re-projecting the bitmap; None when
    that is not possible (other parameters changed, a non-similarity transform).

    With the emitter's world direction d_w = T d_local, the radiance after the change
    is L_new(ω) = L_old(R_relᵀ ω) with R_rel = R_new R_oldᵀ (the rotation parts), so
    its coefficients are ``sh_rotation(R_rel) @ l_old`` (exact: rotations map each
    band onto itself, so order, captured energy and spectrum are unchanged); a new
    ``scale`` s multiplies the coefficients by s / s_old.
    """
    from ...rotation import sh_rotation
    if prev.kind != "envmap" or not set(changed) <= {"to_world", "scale"} or prev.emitter is not emitter:
        return None
    old_T, old_s = getattr(prev, "to_world", None), getattr(prev, "scale", None)
    if old_T is None or not old_s:
        return None
    t0 = time.perf_counter()
    new_T, new_s = to_world_matrix(emitter), emitter_scale(emitter)
    R_old, R_new = _rotation_part(old_T), _rotation_part(new_T)
    if R_old is None or R_new is None:
        return None
    coeffs = prev.coeffs * (new_s / old_s)
    n = int(round(math.sqrt(coeffs.shape[1])))
    R_rel = R_new @ R_old.T
    if not np.allclose(R_rel, np.eye(3), atol=1e-12):
        coeffs = coeffs @ sh_rotation(R_rel, n).T
    L = Lighting(prev.kind, emitter, coeffs, prev.energy * (new_s / old_s) ** 2, prev.order, prev.captured,
                 prev.reached, prev.quadrature.split(" (relit")[0] + " (relit: rotated/scaled, not re-projected)",
                 time.perf_counter() - t0)
    L.to_world, L.scale = new_T, new_s
    # the sun split off the map turns and scales with it
    L.direct = [dl.transformed(R_rel, new_s / old_s) for dl in getattr(prev, "direct", [])]
    L.split_note = getattr(prev, "split_note", "")
    L.sun_auto = getattr(prev, "sun_auto", None)     # fractions of energy: unchanged by a rotation / scale
    L.residual = _follow(getattr(prev, "residual", None), emitter)
    return L


def _follow(residual, emitter):
    """The filled map of a split-off sun turned and scaled like ``emitter`` (its own
    ``to_world`` and ``scale`` set to the emitter's; the same object otherwise)."""
    import mitsuba as mi
    if residual is None or residual is emitter:
        return residual
    src, dst = mi.traverse(emitter), mi.traverse(residual)
    for k in ("to_world", "scale"):
        if k in src and k in dst:
            dst[k] = src[k]
    dst.update()
    return residual


def monte_carlo_projection(emitter, n: int, samples: int = 1 << 18, seed: int = 0):
    """Monte-Carlo estimate of the order-n projection (uniform directions), for tests.

    Returns ``(mean [C, n²], standard error [C, n²])``.
    """
    rng = np.random.default_rng(seed)
    z = rng.uniform(-1, 1, samples)
    phi = rng.uniform(0, 2 * math.pi, samples)
    s = np.sqrt(1 - z * z)
    d = np.stack([s * np.cos(phi), s * np.sin(phi), z], -1)
    L = eval_radiance(emitter, d)
    Y = eval_sh(n, d)
    est = 4 * math.pi * L[:, :, None] * Y[None, :, :]
    return est.mean(1), est.std(1) / math.sqrt(samples)
