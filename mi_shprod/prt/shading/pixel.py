r"""Shading camera rays with a precomputed :class:`~mi_shprod.prt.plan.frame.PRTScene`:
gather each group's shading points, their visibility (interpolated per vertex or
cast at render time), BRDF lobe and the lighting, and integrate the product
``∫ L V ρ dω`` per channel with the group's method and grid.

With ``shading = 'vertex'`` the groups whose site is 'vertex' were shaded at their
mesh vertices before the frame (:mod:`.vertex_shading`); camera hits on them only
interpolate those colours (``vertex``: the frame's
:class:`~mi_shprod.prt.shading.vertex.VertexFrame`). :func:`_shade_lanes` is the one
BRDF-and-product step both sites use.

(``self`` is the PRTScene throughout.)
"""
from __future__ import annotations

import math

import numpy as np

from ..transfer import brdf as _brdf
from ..transfer import visibility as _vis
from ...sh import SQRT4PI


def shade(self, scene, ray, active=True, vertex=None, aovs=None):
    """Radiance of camera rays (Spectrum) and the hit mask.

    ``vertex``: the frame's per-vertex colours (a ``VertexFrame``), or None: every
    group is then shaded at the hits (also the vertex-site groups, e.g. when
    ``sample()`` is called outside ``render()``).

    ``aovs``: None, or an :class:`~mi_shprod.prt.shading.aovs.AOVSink` that receives every
    group's shading points and their visibility lanes (also those of the
    vertex-site groups, whose colours are interpolated: their V is interpolated
    at the hits for it); see :func:`shade_with_aovs`. The radiance is the same."""
    import mitsuba as mi
    import drjit as dr
    active = mi.Bool(active)
    pi = scene.ray_intersect_preliminary(ray, coherent=True, active=active)
    si = pi.compute_surface_interaction(ray, mi.RayFlags.All, active)
    valid = active & si.is_valid()
    result = dr.zeros(mi.Spectrum, dr.width(valid))
    if not self.config.hide_emitters and self.env is not None:
        miss = active & ~valid
        result = dr.select(miss, self.env.eval(si, miss), result)
    prim_uv = mi.Point2f(pi.prim_uv)
    dr.eval(si, prim_uv, result, valid)
    if vertex is not None:
        result = vertex.interpolate(si, prim_uv, valid, result)
        dr.eval(result)
    for g in self.groups.values():
        interpolated = vertex is not None and g.site == "vertex"   # colours done above
        if interpolated and aovs is None:
            continue
        mask = mi.Bool(False)
        for e in g.members:
            mask |= valid & (si.shape == e.ptr)
        idx = dr.compress(mask)
        M = dr.width(idx)
        if M == 0:
            continue
        chunk = g.chunk_lanes(self.channels)
        for s0 in range(0, M, chunk):
            sub = idx if M <= chunk else dr.gather(mi.UInt32, idx, dr.opaque(mi.UInt32, s0) + dr.arange(mi.UInt32, min(M, s0 + chunk) - s0))
            sig = dr.gather(mi.SurfaceInteraction3f, si, sub)
            uvg = dr.gather(mi.Point2f, prim_uv, sub)
            if aovs is None:
                col = _shade_group(self, g, scene, sig, uvg)
            else:   # the same visibility lanes feed the AOVs and the shading
                V = _visibility_lanes(self, g, scene, sig, uvg)
                aovs.add(self, g, sig, V, sub)
                if interpolated:
                    continue
                col = shade_points(self, g, sig, V)
            if self.config.clamp_negative:
                col = dr.maximum(col, 0.0)
            dr.scatter(result, col, sub)
            dr.eval(result)
    if self.lighting.direct or any(e.brdf.dirac for e in self.entries):
        # what SH does not carry (a sun, directional lights, Dirac coatings): exact, per hit
        from ..lighting import direct as _direct
        result = result + _direct.shade(self, scene, si, valid)
        dr.eval(result)
    return result, valid

def _visibility_lanes(self, g, scene, si, uv):
    import drjit as dr
    if g.vmode == "none":
        return None
    if g.vmode == "pixel":
        cast_in = g.cast_scene if g.cast_scene is not None else scene
        return _vis.shading_point_visibility(cast_in, si, g.n_V, g.rule, two_sided=g.two_sided)
    V = None
    for e in g.members:
        bufs = e.vis.buffers_for_render()
        if len(g.members) == 1:
            if g.vmode == "uvgrid":
                return _vis.interpolate_uv(bufs, e.vis.grid, si.uv)
            return _vis.interpolate(bufs, e.vis.faces, si.prim_index, uv)
        m = si.shape == e.ptr
        vals = _vis.interpolate_uv(bufs, e.vis.grid, si.uv, m) if g.vmode == "uvgrid" else \
            _vis.interpolate(bufs, e.vis.faces, si.prim_index, uv, m)
        V = vals if V is None else [dr.select(m, a, b) for a, b in zip(vals, V)]
    return V

def _shade_group(self, g, scene, si, uv):
    return shade_points(self, g, si, _visibility_lanes(self, g, scene, si, uv))


def shade_points(self, g, si, V):
    """Exitant radiance of group ``g`` at ``si`` with its visibility ``V``, the one
    entry point of both sites: with dynamic shapes in the scene, their fields join
    the product (:func:`mi_shprod.prt.plan.dynamic.shade`)."""
    if self.dynamic is not None:
        from ..plan import dynamic as _dynamic
        return _dynamic.shade(self, g, si, V, _shade_lanes)
    return _shade_lanes(self, g, si, V)


def _shade_lanes(self, g, si, V, extra=()):
    """Exitant radiance (Spectrum, not clamped) of group ``g`` at the points ``si``
    (``si.wi`` toward the viewer, in the shading frame; ``si.shape`` set) with
    visibility ``V`` (n_V² Floats, or None for V ≡ 1) and further visibility factors
    ``extra`` (lists of SH Floats, any orders): ∫ L V Π extra ρ dΩ per channel."""
    import mitsuba as mi
    import drjit as dr
    C = self.channels
    cos_i = mi.Frame3f.cos_theta(si.wi)
    if g.kind == "diffuse":
        two = [e for e in g.members if e.brdf.two_sided]
        nrm = si.sh_frame.n
        front = cos_i > 0
        if two:
            flip = ~front
            if len(two) != len(g.members):
                is_two = mi.Bool(False)
                for e in two:
                    is_two |= si.shape == e.ptr
                flip &= is_two
            nrm = dr.select(flip, -nrm, nrm)
            lit = front | flip
        else:
            lit = front
        lobe = _brdf.diffuse_lobe(g.n_rho, nrm)
        albedo = si.bsdf().eval_diffuse_reflectance(si, lit)
        I = _integrals(self, g, V, [lobe], shared=True, extra=extra)
        out = mi.Spectrum(*[albedo[c] * I[c] for c in range(C)])
        return dr.select(lit, out, 0.0)
    rho = _brdf.project_lobe(si, g.n_rho, samples=self.config.brdf_samples, kappa=g.kappa)
    if g.gray:
        I = _integrals(self, g, V, [rho[0]], shared=True, extra=extra)
    else:
        I = _integrals(self, g, V, rho, shared=False, extra=extra)
    return mi.Spectrum(*I)

def _integrals(self, g, V, lobes, shared, extra=()):
    """∫ L_c V Π extra ρ dΩ per channel c. ``lobes``: [ρ] (shared by channels) or [ρ_c].

    ``sphgrid``: one generalized product integral of all inputs on the exact grid of
    their orders (or ``grid_t``); ``gaunt``: the Gaunt triple product for three
    inputs, and for more the traditional pairwise Gaunt products truncated to the
    largest input order (as ``recursive``)."""
    import drjit as dr
    from ...product import product_integral, product_integral_channels
    method = g.method or self.config.method
    if extra and self.config.method == "auto":
        method = "sphgrid"                 # more than three inputs: no Gaunt counterpart
    L = self.light
    C = L.shape[0]
    lane = ([V] if V is not None else []) + list(extra)
    if method == "sphgrid":
        # the group's grid is that of (n_L, n_V, n_rho); with more inputs the core
        # picks the exact grid of all their orders (or the approximate grid_t)
        t = g.t_arg if not extra else self.config.grid_t
        if shared:
            res = product_integral_channels(L, *lane, lobes[0], t=t)
        else:   # per-channel lobes: the visibility's grid work once for all channels
            res = product_integral_channels(L, *lane, t=t, per_channel=lobes[:C])
        dr.eval(res)
        return res
    from ... import baselines as _bl
    Vin = lane if lane else [np.array([SQRT4PI])]
    if method == "gaunt" and len(Vin) == 1 and shared:
        # one Gaunt product V ⊗ ρ to the lighting's order, shared by the channels, then
        # one dot per channel (the lighting as kernel variables: relit frames compile nothing)
        from ..common.device import kernel_scalars
        n_L = int(round(math.sqrt(L.shape[1])))
        nV = int(round(math.sqrt(len(Vin[0]))))
        q = min(n_L, nV + g.n_rho - 1)
        w = _bl.gaunt_product(Vin[0], lobes[0], q)
        Ls = kernel_scalars(L[:, :q * q])
        res = []
        for c in range(C):
            Lc = Ls[c * q * q:(c + 1) * q * q]
            acc = w[0] * Lc[0]
            for k in range(1, q * q):
                acc = dr.fma(w[k], Lc[k], acc)
            res.append(acc)
        dr.eval(res)
        return res
    res = []
    for c in range(C):
        rho = lobes[0] if shared else lobes[c]
        if method == "gaunt" and len(Vin) == 1:   # per-channel lobes: the bilinear form
            res.append(product_integral(L[c], Vin[0], rho, method="gaunt"))
        else:
            r = _bl.recursive_product(L[c], *Vin, rho, p=1)
            res.append(r[0] * SQRT4PI)
    dr.eval(res)
    return res


def shade_with_aovs(self, scene, ray, active=True, vertex=None, names=()):
    """:func:`shade` plus the AOVs ``names`` (see :mod:`mi_shprod.prt.shading.aovs`):
    ``(radiance, hit mask, [Float per channel])``, the channels in the order of
    :func:`mi_shprod.prt.shading.aovs.channel_names`. The AOVs reuse each group's
    visibility lanes of the shading (no extra ray); with no names, the result is
    :func:`shade`'s and an empty list."""
    import drjit as dr
    from . import aovs as _aovs
    if not names:
        L, valid = shade(self, scene, ray, active, vertex=vertex)
        return L, valid, []
    sink = _aovs.AOVSink(names, dr.width(ray))
    L, valid = shade(self, scene, ray, active, vertex=vertex, aovs=sink)
    return L, valid, sink.outputs()
