r"""Gradients to the lighting: this frame's SH lighting as Dr.Jit values that carry
derivatives to the environment's parameters.

The host projection (:mod:`.projection`) computes the coefficients ``l = scale ·
D(R) P(data)`` in float64; it is linear in the bitmap, so its derivative is the
same linear map. In a pass where an environment parameter has gradients enabled
(:func:`coefficients`), the coefficients the products use become

    l_used = l_host + (l_ad − detach(l_ad))

per coefficient: the value is the host's exactly (no float32 re-projection enters
the image), the derivative that of ``l_ad``, a Dr.Jit twin of the projection:

* ``envmap``: ``emitter.eval`` at the *same* pixel-aligned quadrature nodes as the
  host projection (:func:`.projection.envmap_nodes`; Mitsuba's own bilinear lookup,
  so ``data`` and ``scale`` receive their derivatives through Mitsuba), φ sums per
  row by ``dr.block_sum`` and θ sums against the associated Legendre table, then
  the fixed rotation to world coordinates (:func:`mi_shprod.rotation.sh_rotate`
  with a numpy rotation). ``to_world``'s derivative does not go through the
  lookup (it is suspended there) but through the rotation of the SH
  coefficients, ``l(R) = D(R R₀ᵀ) l(R₀)`` with ``R₀ = detach(R)``: the exact
  derivative of a rigid turn of the map (``sh_rotate``'s generators, smooth at
  every orientation);
* ``constant``: ``l_00 = 2√π · radiance`` from ``emitter.eval``;
* ``shenv``: its coefficients as :func:`.shenv.coefficients_ad` derives them.

``directional`` lights are read live by the direct terms
(:func:`mi_shprod.prt.shading.direct.shade`), so their ``irradiance`` and
``to_world`` need nothing here. Which parameters may carry gradients, and the
renders that refuse them, are decided in :mod:`mi_shprod.prt.plan.frame`
(``SceneFingerprints.check_gradients`` / ``check_light_gradients``).

Cost: one ``eval`` per quadrature node (as the host projection) and O(n) block
sums, every render pass with gradients; nothing in a pass without them.
"""
from __future__ import annotations

import numpy as np

from ..common.fingerprints import grad_enabled

# parameters of each environment kind that receive gradients through this module
ENV_GRAD_PARAMS = {"envmap": ("data", "scale", "to_world"),
                   "constant": ("radiance.value",),
                   "shenv": ("coeffs", "scale", "to_world")}
# directional lights: read live by the direct terms
DIRECT_GRAD_PARAMS = {"directional": ("irradiance.value", "to_world")}


def differentiable_params(emitter) -> tuple:
    """The parameters of a distant emitter that receive gradients through ``shprt``."""
    from .emitters import emitter_kind
    kind = emitter_kind(emitter)
    return ENV_GRAD_PARAMS.get(kind) or DIRECT_GRAD_PARAMS.get(kind) or ()


def active_params(emitter) -> list:
    """The emitter's parameters with gradients enabled *in this pass* (none under
    ``mi.render``'s primal pass, which suspends gradients)."""
    import mitsuba as mi
    import drjit as dr
    if emitter is None:
        return []
    params = mi.traverse(emitter)
    out = []
    for k in params.keys():
        v = params[k]
        if not grad_enabled(v):
            continue
        m = getattr(v, "matrix", v)
        try:
            if dr.grad_enabled(m):      # not resumed: False while gradients are suspended
                out.append(k)
        except TypeError:
            pass
    return out


def coefficients(lighting, light: np.ndarray, window: str):
    """This pass's lighting as C lists of ``n_L²`` width-1 Floats carrying
    derivatives to the environment's parameters (module docstring), or None when
    none has gradients enabled in this pass. ``light``: the host coefficients
    the products use, ``[C, n_L²]`` (the frame plan's ``light``); ``window``: the
    ``light_window`` they were tapered with (the same taper is applied to the
    derivative)."""
    import mitsuba as mi
    import drjit as dr
    from .projection import band_window
    em = lighting.emitter
    keys = active_params(em)
    if not keys:
        return None
    C, n2 = light.shape
    n = int(round(n2 ** 0.5))
    kind = lighting.kind
    if kind == "envmap":      # the nodes of the host projection, made at order n_pre
        ad = _envmap(em, n, int(round(lighting.coeffs.shape[1] ** 0.5)), "to_world" in keys)
    elif kind == "constant":
        ad = _constant(em, C, n)
    elif kind == "shenv":
        from .shenv import coefficients_ad
        ad = [list(c[:n2]) + [mi.Float(0.0)] * max(0, n2 - len(c)) for c in coefficients_ad(em)]
    else:                                   # refused before the render (plan.frame)
        raise RuntimeError(f"lighting_ad: no derivative for the lighting kind {kind!r}")
    if len(ad) == 1 and C > 1:
        ad = ad * C
    sig = np.repeat(band_window(window, n), 2 * np.arange(n) + 1) if window != "none" else None
    out = []
    for c in range(C):
        row = []
        for k in range(n2):
            a = ad[c][k] if sig is None else ad[c][k] * float(sig[k])
            row.append(dr.opaque(mi.Float, float(light[c, k])) + (a - dr.detach(a)))
        out.append(row)
    return out


def _envmap(em, n: int, n_pre: int, rotate: bool):
    """Order-n world coefficients of an envmap (C lists of n² Floats) with the
    derivatives of the host projection at order ``n_pre`` (its nodes depend on the
    order it was made at; module docstring)."""
    import mitsuba as mi
    import drjit as dr
    from .projection import envmap_nodes
    from ...geometry import envmap_directions, envmap_frame
    from .projection import band_rotations
    from ...sh import legendre_table
    params = mi.traverse(em)
    th, wth, ph, wph, R = envmap_nodes(em, n_pre)
    d = envmap_directions(th, ph, R).reshape(-1, 3)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    si = dr.zeros(mi.SurfaceInteraction3f, d.shape[0])
    si.wi = mi.Vector3f(*(mi.Float(np.ascontiguousarray(-d[:, j], dtype=np.float32)) for j in range(3)))
    tw = params["to_world"]
    with dr.suspend_grad(tw.matrix, tw.inverse_transpose):   # its derivative: the rotation below
        Lv = em.eval(si)
    dr.eval(Lv)            # once: every φ sum below reads it (else each re-evaluates the lookup)
    C = dr.size_v(mi.Spectrum) if dr.size_v(mi.Spectrum) > 0 else 1
    L = [Lv[c] for c in range(C)] if C > 1 else [Lv]
    Nt, Np = th.size, ph.size
    Ct = legendre_table(n, np.ascontiguousarray(np.cos(th), dtype=np.float64).tobytes())   # [Nθ, l, m]
    Wt = Ct * wth[:, None, None]
    D = band_rotations(R @ envmap_frame(), n)      # local SH frame -> world (a reflection in it)
    out = []
    for c in range(C):
        loc = [None] * (n * n)
        for m in range(n):
            cm = mi.Float(np.tile(np.cos(m * ph) * wph, Nt).astype(np.float32))
            Fc = dr.block_sum(L[c] * cm, Np)                 # [Nθ]: Σ_φ L cos(mφ) w_φ
            Fs = None
            if m > 0:
                sm = mi.Float(np.tile(np.sin(m * ph) * wph, Nt).astype(np.float32))
                Fs = dr.block_sum(L[c] * sm, Np)
            f = 1.0 if m == 0 else float(np.sqrt(2.0))
            for l in range(m, n):
                w = mi.Float((f * Wt[:, l, m]).astype(np.float32))
                loc[l * l + l + m] = dr.sum(Fc * w)
                if m > 0:
                    loc[l * l + l - m] = dr.sum(Fs * w)
        out.append(_apply_bands(D, loc))
    if rotate:
        out = _turned(out, tw, R)
    return out


def _apply_bands(D, cols):
    """``D_l · c_l`` per band (the numpy blocks of :func:`.projection.band_rotations`,
    as literals): the host projection's ``_rotate_band`` on Dr.Jit values."""
    out = []
    for l, Dl in enumerate(D):
        f = cols[l * l:(l + 1) * (l + 1)]
        for row in Dl.tolist():
            acc = None
            for a, x in zip(row, f):
                if a != 0.0:
                    acc = a * x if acc is None else acc + a * x
            out.append(acc if acc is not None else 0.0 * f[0])
    return out


def _turned(coeffs, tw, R0):
    """``D(R R₀ᵀ) l`` per channel: the value unchanged (``R = R₀``), the derivative
    of a rigid turn of the map with the rotation part of ``to_world``."""
    from ...rotation import sh_rotate
    M = tw.matrix
    rel = [sum(M[i, k] * float(R0[j, k]) for k in range(3)) for i in range(3) for j in range(3)]
    return [sh_rotate(c, rel) for c in coeffs]


def _constant(em, C: int, n: int):
    """A constant environment: ``l_00 = 2√π · radiance`` (``eval`` at any direction)."""
    import mitsuba as mi
    import drjit as dr
    from ...sh import SQRT4PI
    si = dr.zeros(mi.SurfaceInteraction3f, 1)
    si.wi = mi.Vector3f(0.0, 0.0, -1.0)
    v = em.eval(si)
    vals = [v[c] for c in range(C)] if dr.size_v(mi.Spectrum) > 1 else [v]
    return [[SQRT4PI * x] + [mi.Float(0.0)] * (n * n - 1) for x in vals]
