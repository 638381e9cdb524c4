r"""The exact direct terms at camera hits: what SH does not carry, shaded with a
shadow ray and ``bsdf.eval`` per shading point (the lights themselves are found
and split off by :mod:`mi_shprod.prt.lighting.direct`).

* each :class:`~mi_shprod.prt.lighting.direct.DirectLight` (``directional``
  emitters, a ``sunsky``'s sun, an envmap's sun split off with ``sun_threshold``):
  ``f(ω_i, d) E`` where the shadow ray toward ``d`` escapes; a wide lobe of the
  envmap (:class:`~mi_shprod.prt.lighting.direct.LobeLight`): the mean of
  ``f(ω_i, d_k) P_k / p_k`` over ``emitter_samples`` of its pixels d_k drawn with
  probability p_k, each with its shadow ray;
* the local lights (point, spot, area: :mod:`mi_shprod.prt.lighting.local`):
  emitter sampling with a shadow ray to each sampled point;
* the mirror term of BSDFs with a Dirac reflection lobe (e.g. ``plastic``'s
  coating): the sampled mirror direction's weight times the environment's
  radiance where the mirror ray escapes.
"""
from __future__ import annotations

import numpy as np

from ..common.device import kernel_scalars
from ..lighting.direct import LobeLight


def shade(plan, scene, si, active, sampler=None, live=frozenset()):
    """The exact direct terms (Spectrum) at camera hits ``si``: the direct lights of
    the plan's lighting (``live``: ids of directional emitters whose parameters carry
    gradients in this pass, read from Mitsuba instead of the plan), its local lights (:func:`mi_shprod.prt.lighting.local.shade`,
    emitter samples from ``sampler``) and the mirror terms of BSDFs with a Dirac
    reflection."""
    import mitsuba as mi
    import drjit as dr
    lights = plan.lighting.direct
    mirror = [e for e in plan.entries if e.brdf.dirac and not e.brdf_record.sampled]   # sampled: in its samples
    out = dr.zeros(mi.Spectrum, dr.width(active))
    if not lights and not mirror and not plan.local:
        return out
    ctx = mi.BSDFContext()
    bsdf = si.bsdf()
    if plan.local:
        from ..lighting.local import shade as local_shade
        out += local_shade(plan.local, scene, si, bsdf, active, sampler, plan.config.emitter_samples)
    for dl in lights:
        if isinstance(dl, LobeLight):                # a wide lobe: sampled
            out += _lobe(dl, plan, scene, si, bsdf, active, sampler)
            continue
        em = getattr(dl, "emitter", None)
        if em is not None and id(em) in live:
            # gradients on a directional light: its direction and irradiance read live
            # (Mitsuba's own sample_direction, differentiable), not the plan's copy
            ds, E = em.sample_direction(si, mi.Point2f(0.5, 0.5), active)
            d = ds.d
        else:
            g = kernel_scalars(np.concatenate([dl.direction, dl.irradiance[:plan.channels]]))
            d = mi.Vector3f(*g[:3])
            E = mi.Spectrum(*g[3:])
        wo = si.to_local(d)
        lit = active & ~scene.ray_test(si.spawn_ray(d), active)
        f = bsdf.eval(ctx, si, wo, lit)
        out += dr.select(lit, f * E, 0.0)
    if mirror and plan.env is not None:
        on = mi.Bool(False)
        for e in mirror:
            on |= si.shape == e.ptr
        on &= active
        dctx = mi.BSDFContext()
        dctx.type_mask = mi.BSDFFlags.DeltaReflection
        bs, w = bsdf.sample(dctx, si, 0.5, mi.Point2f(0.5, 0.5), on)
        on &= bs.pdf > 0
        d = si.to_world(bs.wo)
        on &= ~scene.ray_test(si.spawn_ray(d), on)
        env_si = dr.zeros(mi.SurfaceInteraction3f, dr.width(on))
        env_si.wi = -d
        Le = plan.env.eval(env_si, on)
        out += dr.select(on, w * Le, 0.0)
    return out


def _lobe(dl, plan, scene, si, bsdf, active, sampler):
    """A LobeLight at the hits: ``emitter_samples`` pixels drawn from its pmf (the
    sampler's 1D samples; outside ``render()`` a stratified set), a shadow ray and
    ``bsdf.eval`` each, weighted by power / probability."""
    import mitsuba as mi
    import drjit as dr
    C = plan.channels
    dirs, wts, distr = dl.buffers(C)
    K = max(1, int(plan.config.emitter_samples))
    ctx = mi.BSDFContext()
    acc = dr.zeros(mi.Spectrum, dr.width(active))
    for k in range(K):
        u = sampler.next_1d(active) if sampler is not None else mi.Float((k + 0.5) / K)
        idx = distr.sample(u, active)
        d = mi.Vector3f(*(dr.gather(mi.Float, b, idx, active) for b in dirs))
        w = [dr.gather(mi.Float, b, idx, active) for b in wts]
        lit = active & ~scene.ray_test(si.spawn_ray(d), active)
        f = bsdf.eval(ctx, si, si.to_local(d), lit)
        acc += dr.select(lit, f * (mi.Spectrum(*w) if C > 1 else mi.Spectrum(w[0])), 0.0)
    return acc * (1.0 / K)
