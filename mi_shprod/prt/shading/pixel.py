r"""Shading with a frame's plan: the :class:`Shader` that ``shprt``'s ``sample()`` calls.

For camera rays (:meth:`Shader.radiance`): intersect, then per group of the plan
gather its shading points, their visibility (interpolated per vertex or on a
(u, v) grid, or cast at render time), the BRDF lobe and the lighting, and
integrate ``∫ L V ρ dω`` per channel with the group's method and grid
(:meth:`Shader.shade_points`, the one BRDF-and-product step that the per-vertex
colours of :mod:`.vertex` use too). Its inputs come from providers built from the
plan, each only when the plan needs it:

* visibility lanes (:meth:`Shader.visibility_lanes`), always;
* the dynamic shapes' inputs (:class:`~.fields.FieldInputs`), only with dynamic shapes;
* the exact direct terms at the hits (:func:`.direct.shade`), only with direct
  lights or Dirac coatings;
* per-vertex colours (``vertex``: a :class:`~.vertex.VertexFrame`) and AOVs
  (``aovs``: an :class:`~.aovs.AOVSink`), only when the caller passes them.
"""
from __future__ import annotations

import math

import numpy as np

from ..common.device import lane_index, place
from ..common.fingerprints import grad_enabled
from ..transfer import brdf as _brdf
from ..transfer import lattice as _lattice
from . import area_sh as _area_sh
from . import sampled as _sampled
from ..transfer import lobe_ad as _lobe_ad
from ..transfer import lobe_table as _lobe_table
from ..transfer import visibility as _vis
from ...sh import SQRT4PI


class Shader:
    """Radiance for one frame's plan (``plan``: a
    :class:`~mi_shprod.prt.plan.frame.FramePlan`). ``fields``: the dynamic inputs
    (None without dynamic shapes); ``has_direct``: whether exact direct terms are
    added at the hits."""

    def __init__(self, plan):
        self.plan = plan
        self.config = plan.config
        self.channels = plan.channels
        self.fields = None
        if plan.dynamic is not None:
            from .fields import FieldInputs
            self.fields = FieldInputs(plan.dynamic)
        self.has_direct = bool(plan.lighting.direct) or bool(plan.local) or any(e.brdf.dirac for e in plan.shapes)
        self.has_area = any(ll.kind == "area" for ll in plan.local)   # emitting shapes the camera can see
        self.sh_area = any(ll.mode == "sh" for ll in plan.local)      # area lights in the products
        self.indirect = plan.indirect      # an IndirectView, or None (max_depth <= 2)
        self._tables = {}                  # group key -> its shared lobe table (or None)
        self.light_ad = None               # this pass's lighting with derivatives (begin_pass)
        self.live_lights = frozenset()     # directional emitters read live in this pass (begin_pass)

    def begin_pass(self, fps):
        """Read this render pass's lighting derivatives: C lists of n_L² Floats that
        carry gradients to the environment's parameters where a pass differentiates
        them (:func:`mi_shprod.prt.lighting.lighting_ad.coefficients`), else None
        (every pass without gradients: the host coefficients as kernel constants).
        ``fps``: this frame's :class:`~mi_shprod.prt.plan.frame.SceneFingerprints`
        (which parameters have gradients enabled; the plan's may be an earlier frame's)."""
        from ..lighting import lighting_ad as _lad
        plan = self.plan
        grads = bool(fps.light_grad_params())        # recorded by the fingerprints: no traversal
        on = plan.lighting.emitter is not None and grads
        self.light_ad = _lad.coefficients(plan.lighting, plan.light, self.config.light_window) if on else None
        # directional lights with gradients in this pass: shaded from Mitsuba's values
        self.live_lights = frozenset(id(dl.emitter) for dl in plan.lighting.direct
                                     if getattr(dl, "emitter", None) is not None
                                     and _lad.active_params(dl.emitter)) if grads else frozenset()

    # ------------------------------------------------------------------ camera rays
    def radiance(self, scene, ray, active=True, vertex=None, aovs=None, sampler=None):
        """Radiance of camera rays (Spectrum) and the hit mask.

        ``vertex``: the frame's per-vertex colours (a ``VertexFrame``), or None: every
        group is then shaded at the hits (also the vertex-site groups, e.g. when
        ``sample()`` is called outside ``render()``). ``aovs``: None, or an
        ``AOVSink`` that receives every group's shading points and their visibility
        lanes (also those of vertex-site groups, whose V is then interpolated at the
        hits for it); the radiance is the same. ``sampler``: the camera sample's
        sampler (the area lights' emitter samples; None: their centres)."""
        import mitsuba as mi
        import drjit as dr
        plan = self.plan
        active = mi.Bool(active)
        if self.config.max_depth == 0:        # path's max_depth = 0: no light at all
            return dr.zeros(mi.Spectrum, dr.width(active)), active & False
        pi = scene.ray_intersect_preliminary(ray, coherent=True, active=active)
        si = pi.compute_surface_interaction(ray, mi.RayFlags.All, active)
        valid = active & si.is_valid()
        result = dr.zeros(mi.Spectrum, dr.width(valid))
        if not self.config.hide_emitters and plan.env is not None:
            miss = active & ~valid
            result = dr.select(miss, plan.env.eval(si, miss), result)
        emitted = None
        if self.has_area and not self.config.hide_emitters:     # hits on an area light's shape
            em = si.emitter(scene, valid)                            # null where none: eval gives 0
            emitted = em.eval(si, valid)
        prim_uv = mi.Point2f(pi.prim_uv)
        dr.eval(si, prim_uv, result, valid, emitted)
        if self.config.max_depth == 1:        # emitters only: surfaces reflect nothing
            return (result if emitted is None else result + emitted), valid
        if vertex is not None:
            result = vertex.interpolate(si, prim_uv, valid, result)
            dr.eval(result)
        for g in plan.groups.values():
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
            if M == 1:      # one hit: two lanes (lane_index: a width-1 array traces as a scalar)
                idx, M = lane_index(np.asarray(idx)), 2
            chunk = g.chunk
            for s0 in range(0, M, chunk):
                sub = idx if M <= chunk else dr.gather(
                    mi.UInt32, idx, dr.opaque(mi.UInt32, s0) + dr.arange(mi.UInt32, min(M, s0 + chunk) - s0))
                sig = dr.gather(mi.SurfaceInteraction3f, si, sub)
                uvg = dr.gather(mi.Point2f, prim_uv, sub)
                if g.sampled and aovs is None:     # a lobe SH cannot carry: BSDF sampling
                    col = _sampled.shade(self, g, scene, sig, uvg, sampler, sub)
                    result = place(result, col, sub)
                    dr.eval(result)
                    continue
                V = self.visibility_lanes(g, scene, sig, uvg)
                ind = self.indirect_lanes(g, sig, uvg)
                if aovs is not None:   # the same visibility lanes feed the AOVs and the shading
                    bounced = None
                    if g.sampled:      # its radiance and bounced part from the samples
                        col, bounced = _sampled.shade(self, g, scene, sig, uvg, sampler, sub, split=True)
                    elif aovs.wants_indirect:
                        col, bounced = self.shade_points(g, sig, V, ind, split=True)
                    aovs.add(plan, g, sig, V, sub, bounced if aovs.wants_indirect else None)
                    if interpolated:
                        continue
                    if not aovs.wants_indirect and not g.sampled:
                        col = self.shade_points(g, sig, V, ind)
                else:
                    col = self.shade_points(g, sig, V, ind)
                if self.config.clamp_negative:
                    col = dr.maximum(col, 0.0)
                result = place(result, col, sub)
                dr.eval(result)
        if self.has_direct:
            # what SH does not carry (a sun, directional and local lights, Dirac coatings):
            # exact, per hit
            from . import direct as _direct
            result = result + _direct.shade(plan, scene, si, valid, sampler, self.live_lights)
            dr.eval(result)
        if emitted is not None:
            result = result + emitted
        return result, valid

    def visibility_lanes(self, g, scene, si, uv):
        """V at the points ``si`` of group ``g`` (n_V² Floats; None for V ≡ 1):
        interpolated per vertex (barycentrics ``uv``; an instanced mesh's rows are
        those of the hit's instance) or on the (u, v) grid, or cast at render time in
        the group's scene."""
        import drjit as dr
        if g.vmode == "none":
            return None
        if g.vmode == "pixel":
            cast_in = g.cast_scene if g.cast_scene is not None else scene
            return _vis.shading_point_visibility(cast_in, si, g.n_V, g.rule, two_sided=g.two_sided)
        V = None
        for e in g.members:
            bufs = e.vis.buffers
            if len(g.members) == 1:
                if g.vmode == "uvgrid":
                    return _vis.interpolate_uv(bufs, e.vis.grid, si.uv)
                return _vis.interpolate(bufs, e.vis.faces, _prim(e, si), uv)
            m = si.shape == e.ptr
            vals = _vis.interpolate_uv(bufs, e.vis.grid, si.uv, m) if g.vmode == "uvgrid" else \
                _vis.interpolate(bufs, e.vis.faces, _prim(e, si, m), uv, m)
            V = vals if V is None else [dr.select(m, a, b) for a, b in zip(vals, V)]
        return V

    def indirect_lanes(self, g, si, uv):
        """This frame's bounced light at the points ``si`` of group ``g`` (None when
        no member receives any): per lane, C Floats ``E_c`` (diffuse: the reflected
        radiance is ``a_c E_c``) or C·n_I² Floats (glossy: the incident radiance's SH,
        channel-major), blended from the members' nodes like their visibility
        (barycentrics ``uv``, or the (u, v) grid); 0 on members without nodes."""
        import drjit as dr
        view = self.indirect
        if view is None:
            return None
        members = [e for e in g.members if e.index in view.buffers]
        if not members:
            return None
        layout = {ns.index: ns for ns in view.transfer.shapes}
        out = None
        for e in members:
            bufs = view.buffers[e.index]
            m = True if len(g.members) == 1 else si.shape == e.ptr
            ns = layout[e.index]
            if ns.mode == "lattice":          # a coarse mesh's refined nodes (transfer.lattice)
                vals = _lattice.interpolate(bufs, ns.lattice, si.prim_index, uv, m)
            elif ns.mode == "uvgrid":
                vals = _vis.interpolate_uv(bufs, ns.grid, si.uv, m)
            else:
                vals = _vis.interpolate(bufs, e.vis.faces, _prim(e, si, m), uv, m)
            out = vals if out is None else [dr.select(m, a, b) for a, b in zip(vals, out)]
        return out

    # ------------------------------------------------------------------ products
    def shade_points(self, g, si, V, ind=None, split=False):
        """Exitant radiance (Spectrum, not clamped) of group ``g`` at the points ``si``
        (``si.wi`` toward the viewer, in the shading frame; ``si.shape`` set) with
        visibility ``V`` and bounced light ``ind`` (:meth:`indirect_lanes`, or None);
        with dynamic shapes, their fields join the product per batch of lanes that
        share the fields in range. ``split``: return ``(radiance, its bounced part)``."""
        import mitsuba as mi
        import drjit as dr
        if self.fields is None:
            res = self._product(g, si, V, (), ind)
            return res if split else res[0]
        batches = self.fields.batches(g, si, V, ind)
        if len(batches) == 1 and batches[0][0] is None:
            _, s, v, extra, bi = batches[0]
            res = self._product(g, s, v, extra, bi)
            return res if split else res[0]
        out = dr.zeros(mi.Spectrum, dr.width(si))
        bounced = dr.zeros(mi.Spectrum, dr.width(si)) if split else None
        for idx, s, v, extra, bi in batches:
            col, part = self._product(g, s, v, extra, bi)
            out = place(out, col, idx)
            if split:
                bounced = place(bounced, part, idx)
            dr.eval(out) if bounced is None else dr.eval(out, bounced)
        return (out, bounced) if split else out

    def _product(self, g, si, V, extra, ind=None):
        """``(radiance, bounced part)`` at the points ``si``: ∫ L V Π extra ρ dΩ per
        channel (``V``: n_V² Floats or None for V ≡ 1; ``extra``: further visibility
        factors, lists of SH Floats at any orders) plus the bounced light ``ind``
        (diffuse: ``E_c``; glossy: ∫ L_ind,c ρ_c dΩ, the inner product over the bands
        both have, min(n_I, n_ρ): the generalized product of two inputs at p = 1),
        times the albedo for diffuse groups. The bounced part is zero (Spectrum) or
        None without ``ind``."""
        import mitsuba as mi
        import drjit as dr
        C = self.channels
        cos_i = mi.Frame3f.cos_theta(si.wi)
        if g.kind == "diffuse":
            nrm, front, lit = diffuse_side(g, si, cos_i)
            lobe = _brdf.diffuse_lobe(g.n_rho, nrm)
            albedo = si.bsdf().eval_diffuse_reflectance(si, lit)
            I = self._integrals(g, V, [lobe], shared=True, extra=extra)
            if self.sh_area:
                I = [a + b for a, b in zip(I, _area_sh.shade(self, g, si, V, [lobe], True))]
            out = mi.Spectrum(*[albedo[c] * I[c] for c in range(C)])
            part = None
            if ind is not None:      # the nodes hold the front side's bounced light only
                part = dr.select(front, mi.Spectrum(*[albedo[c] * ind[c] for c in range(C)]), 0.0)
                out = out + part
            return dr.select(lit, out, 0.0), (None if part is None else dr.select(lit, part, 0.0))
        rho = self.glossy_lobe(g, si)
        if g.gray:
            I = self._integrals(g, V, [rho[0]], shared=True, extra=extra)
        else:
            I = self._integrals(g, V, rho, shared=False, extra=extra)
        if self.sh_area:
            I = [a + b for a, b in zip(I, _area_sh.shade(self, g, si, V, [rho[0]] if g.gray else rho, g.gray))]
        if ind is None:
            return mi.Spectrum(*I), None
        n_I = self.indirect.transfer.n_I
        q = min(n_I, g.n_rho) ** 2
        part = []
        for c in range(C):
            lobe = rho[0] if g.gray else rho[c]
            Lc = ind[c * n_I * n_I:(c + 1) * n_I * n_I]
            acc = Lc[0] * lobe[0]
            for i in range(1, q):
                acc = dr.fma(Lc[i], lobe[i], acc)
            part.append(acc)
        part = mi.Spectrum(*part)
        return mi.Spectrum(*I) + part, part

    def glossy_lobe(self, g, si):
        """The SH lobe ρ of a glossy group at the points ``si`` (one list of n_ρ²
        Floats per channel): from the group's elevation table where its BSDF has
        one, else projected from ``bsdf.eval``; in the AD pass (gradients on the
        BSDFs) through the differentiable rows / projection."""
        import drjit as dr
        params, bsdfs = bsdf_grad_params(g)
        ad = bool(params) and dr.grad_enabled(params)   # the AD pass, derivatives to the BSDFs
        table = self._table(g)
        if table is not None and ad and len(bsdfs) > 1:
            table = None            # members' own BSDFs: each lane's projected with AD
        if table is not None:       # an isotropic uniform BSDF: its elevation table, rotated
            rows = _lobe_table.differentiable_rows(table, bsdfs[0], self.config.brdf_samples, g.kappa,
                                                   params) if ad else None
            return _lobe_table.lobe(table, si, g.n_rho, gray=g.gray, rows=rows)
        if ad:
            return _lobe_ad.project_lobe_ad(si, g.n_rho, self.config.brdf_samples, g.kappa, params)
        return _brdf.project_lobe(si, g.n_rho, samples=self.config.brdf_samples, kappa=g.kappa)

    def _table(self, g):
        """The lobe table the group's points share (every member's BSDF tabulated with
        the same rows, at an order >= the group's n_ρ), else None (per-point projection);
        decided once per group and plan."""
        if g.key not in self._tables:
            self._tables[g.key] = self._shared_table(g)
        return self._tables[g.key]

    @staticmethod
    def _shared_table(g):
        tabs = [e.brdf_record.table for e in g.members]
        t = tabs[0]
        if t is None or t.n < g.n_rho:
            return None
        for u in tabs[1:]:
            if u is None or u is not t and not (u.coeffs.shape == t.coeffs.shape
                                                and np.array_equal(u.coeffs, t.coeffs)):
                return None
        return t

    def _integrals(self, g, V, lobes, shared, extra=()):
        """∫ L_c V Π extra ρ dΩ per channel c. ``lobes``: [ρ] (shared by channels) or [ρ_c].

        ``sphgrid``: one generalized product integral of all inputs on the exact grid of
        their orders (or ``grid_t``); ``gaunt``: the Gaunt triple product for three
        inputs, and for more the traditional pairwise Gaunt products truncated to the
        largest input order (as ``recursive``)."""
        import drjit as dr
        from ...product import product_integral, product_integral_channels
        cfg = self.config
        method = g.method or cfg.method
        if extra and cfg.method == "auto":
            method = "sphgrid"                 # more than three inputs: no Gaunt counterpart
        L = self.plan.light
        C = L.shape[0]
        lane = ([V] if V is not None else []) + list(extra)
        if self.light_ad is not None:
            return self._integrals_ad(lane, lobes, shared)
        if method == "sphgrid":
            # the group's grid is that of (n_L, n_V, n_rho); with more inputs the core
            # picks the exact grid of all their orders (or the approximate grid_t)
            t = g.t_arg if not extra else cfg.grid_t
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
            q = gaunt_truncation(n_L, nV, g.n_rho)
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


    def _integrals_ad(self, lane, lobes, shared):
        """:meth:`_integrals` in a pass with lighting derivatives: per lane the transfer
        ``T = V Π extra ρ`` projected to order ``q = min(n_L, n_G)`` (exact: ⟨L, F⟩
        sees only the bands of F below n_L, and F has order n_G) by the generalized
        product, then ``Σ_k L_c,k T_k`` with the lighting as Dr.Jit values, so the
        derivatives reach ``L`` (and through the product's custom op every input);
        the dot is :func:`.light_dot.light_dot`, whose reverse pass reduces all the
        lighting's gradients together."""
        import drjit as dr
        from ...product import product
        from .light_dot import light_dot
        Lad = self.light_ad
        n_L = int(round(math.sqrt(len(Lad[0]))))
        def transfer(rho):
            ins = lane + [rho]
            orders = [int(round(math.sqrt(len(x)))) for x in ins]
            q = min(n_L, sum(orders) - len(orders) + 1)
            T = list(ins[0][:q * q]) if len(ins) == 1 else product(*ins, p=q)
            dr.eval(T)
            return T
        if shared:          # one transfer, every channel's dot in one op
            T = transfer(lobes[0])
            return light_dot(T, [row[:len(T)] for row in Lad])
        res = []
        for c in range(len(Lad)):
            T = transfer(lobes[c])
            res.append(light_dot(T, [Lad[c][:len(T)]])[0])
        return res


def diffuse_side(g, si, cos_i):
    """The side a diffuse group shades at the points ``si``: ``(normal, front, lit)``.
    ``front``: the viewer is on the normal's side; a two-sided member seen from
    behind shades its back (the normal flipped); ``lit``: where a side is shaded
    (a one-sided BSDF seen from behind is black, as Mitsuba's BSDFs evaluate)."""
    import mitsuba as mi
    import drjit as dr
    two = [e for e in g.members if e.brdf.two_sided]
    nrm = si.sh_frame.n
    front = cos_i > 0
    if not two:
        return nrm, front, front
    flip = ~front
    if len(two) != len(g.members):
        is_two = mi.Bool(False)
        for e in two:
            is_two |= si.shape == e.ptr
        flip &= is_two
    return dr.select(flip, -nrm, nrm), front, front | flip


def _prim(e, si, active=True):
    """The hits' rows in a member's per-vertex faces: ``si.prim_index``, or for a
    shapegroup's mesh the row of the hit's instance
    (:meth:`~mi_shprod.prt.transfer.instances.Instanced.prim_index`)."""
    rec = e.base.instanced
    return si.prim_index if rec is None else rec.prim_index(si, active)


def gaunt_truncation(n_L: int, n_V: int, n_rho: int) -> int:
    """The order q of the Gaunt product V ⊗ ρ that the lighting's dot needs:
    ⟨L, V·ρ⟩ sees only the bands of V·ρ below n_L, and V·ρ has order n_V + n_ρ − 1,
    so q = min(n_L, n_V + n_ρ − 1) is exact."""
    return min(int(n_L), int(n_V) + int(n_rho) - 1)


def shade_with_aovs(shader, scene, ray, active=True, vertex=None, names=(), sampler=None):
    """:meth:`Shader.radiance` plus the AOVs ``names`` (see :mod:`.aovs`):
    ``(radiance, hit mask, [Float per channel])``, the channels in the order of
    :func:`mi_shprod.prt.plan.properties.channel_names`. The AOVs reuse each group's
    visibility lanes of the shading (no extra ray); with no names, the result is
    :meth:`Shader.radiance`'s and an empty list."""
    import drjit as dr
    from . import aovs as _aovs
    if not names:
        L, valid = shader.radiance(scene, ray, active, vertex=vertex, sampler=sampler)
        return L, valid, []
    sink = _aovs.AOVSink(names, dr.width(ray))
    L, valid = shader.radiance(scene, ray, active, vertex=vertex, aovs=sink, sampler=sampler)
    return L, valid, sink.outputs()


def bsdf_grad_params(g) -> tuple:
    """``(values, bsdfs)``: the parameter values of the group's BSDFs that have
    gradients enabled, and the distinct BSDF objects of its members (looked up
    live: enabling a gradient changes no fingerprint)."""
    import mitsuba as mi
    out, bsdfs = [], []
    for e in g.members:
        bsdf = e.shape.bsdf()
        if any(b is bsdf for b in bsdfs):       # a BSDF shared by several members
            continue
        bsdfs.append(bsdf)
        params = mi.traverse(bsdf)
        out += [params[k] for k in sorted(params.keys()) if grad_enabled(params[k])]
    return out, bsdfs
