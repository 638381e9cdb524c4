r"""Relit frames as dot products: the per-vertex transfer of a group kept while only
the lighting changes (``relit_transfer``).

For a static vertex-shaded group the colours are (:meth:`~.pixel.Shader._product`)

    L_o,c(v) = a_c(v) · ∫ L_c V_v ρ_v dω  [+ the bounced light's term]

and everything but L is fixed while the environment turns or is rescaled and the
camera, the geometry and the BSDFs stay: a rotation of the lighting changes L
only. The integral is linear in L, and ``⟨L, V·ρ⟩`` sees only the bands of the
product ``V·ρ`` below n_L, so with the transfer

    T_v = (V_v ⊗ ρ_v) truncated to q = min(n_L, n_V + n_ρ − 1)    (q² coefficients)

(:func:`mi_shprod.product` at p = q on its exact grid, or the Gaunt product
V ⊗ ρ of the ``gaunt`` path, which is the same vector) the frame is the dot
``Σ_i L_c,i T_v,i`` per vertex: exact (the same value as the product integral up
to float rounding), q² multiply-adds per vertex and channel instead of a product.

What is kept per vertex (:class:`Transfer`): T (one vector for a lobe shared by
the channels, one per channel for per-channel lobes), the albedo and side mask of
diffuse groups, and, where the group has interreflection nodes, the lobe's
first ``min(n_I, n_ρ)²`` coefficients (glossy) or the front-side albedo (diffuse)
that the bounced light's term needs (the bounced light itself changes with L and
is read from the frame).

When (:func:`eligible`): vertex-shaded, no dynamic shapes (their fields move), no
area lights through SH, an exact grid (an approximate ``grid_t`` would change the
result) or the Gaunt path, no gradients on the group's BSDFs. The transfer is built
on the second frame in a row with the same non-lighting inputs (:func:`key`: a
single render pays nothing for it), and dropped when any of them changes (camera,
geometry, BSDF, orders, visibility), or when it would exceed :data:`MAX_BYTES`.
"""
from __future__ import annotations

import math

MAX_BYTES = 1 << 29       # largest transfer kept per group (bytes of float32 lanes)


class Transfer:
    """A group's kept transfer: ``T`` (lists of q² Floats: one list, or one per
    channel when ``per_channel``), ``albedo`` / ``front_albedo`` (diffuse: C Floats,
    0 where the side is not lit), ``lobe_ind`` (glossy with nodes: the lobe's first
    coefficients, one list or one per channel), ``q`` and the lane count."""

    def __init__(self, T, per_channel, q, lanes, albedo=None, front_albedo=None, lobe_ind=None):
        self.T, self.per_channel, self.q, self.lanes = T, per_channel, q, lanes
        self.albedo, self.front_albedo, self.lobe_ind = albedo, front_albedo, lobe_ind

    def nbytes(self) -> int:
        n = sum(len(x) for x in self.T) if self.per_channel else len(self.T)
        return 4 * self.lanes * n


def eligible(shader, g, grads: bool) -> bool:
    """Whether group ``g``'s colours may come from a kept transfer (module docstring)."""
    if not shader.config.relit_transfer or grads or g.site != "vertex" or g.sampled:
        return False
    if shader.fields is not None or shader.sh_area:
        return False
    method = g.method or shader.config.method
    if method == "gaunt":
        return True
    return method in ("sphgrid", "auto") and g.t >= g.t_exact


def key(shader, g, geometry_key, camera):
    """What a kept transfer of ``g`` depends on besides the lighting: the group, its
    members' geometry, BSDFs and visibility, the orders, the lighting's order, the
    camera and whether the bounced light needs the lobe."""
    plan = shader.plan
    n_L = int(round(math.sqrt(plan.light.shape[1])))
    n_I = 0 if shader.indirect is None else int(shader.indirect.transfer.n_I or 0)
    return (g.key, geometry_key, tuple(plan.fps.bsdfs[e.index] for e in g.members),
            tuple(e.vis_raw for e in g.members), g.n_V, g.n_rho, n_L, g.method, n_I,
            shader.indirect is not None, camera.matrix, camera.sensor)


def order(shader, g, has_V: bool) -> int:
    """q: the bands of V·ρ the lighting's dot sees (ρ alone for V ≡ 1)."""
    n_L = int(round(math.sqrt(shader.plan.light.shape[1])))
    return min(n_L, (g.n_V + g.n_rho - 1) if has_V else g.n_rho)


def points(shader, g, si, V):
    """The transfer of the points ``si`` (one chunk of the group's vertices):
    ``(T, albedo, front_albedo, lobe_ind)`` as :class:`Transfer` holds them."""
    import mitsuba as mi
    import drjit as dr
    from ...product import product
    from ..transfer import brdf as _brdf
    from .pixel import diffuse_side, gaunt_truncation
    C = shader.channels
    q = order(shader, g, V is not None)
    method = g.method or shader.config.method
    n_I = 0 if shader.indirect is None else int(shader.indirect.transfer.n_I or 0)

    def times_V(lobe):
        if V is None:
            return [lobe[i] for i in range(q * q)]
        if method == "gaunt":
            from ... import baselines as _bl
            n_L = int(round(math.sqrt(shader.plan.light.shape[1])))
            return list(_bl.gaunt_product(V, lobe, gaunt_truncation(n_L, g.n_V, g.n_rho)))
        return list(product(V, lobe, p=q))

    cos_i = mi.Frame3f.cos_theta(si.wi)
    if g.kind == "diffuse":
        nrm, front, lit = diffuse_side(g, si, cos_i)
        lobe = _brdf.diffuse_lobe(g.n_rho, nrm)
        a = si.bsdf().eval_diffuse_reflectance(si, lit)
        albedo = [dr.select(lit, a[c], 0.0) for c in range(C)]
        front_albedo = ([dr.select(lit & front, a[c], 0.0) for c in range(C)]
                        if shader.indirect is not None else None)
        T = times_V(lobe)
        dr.eval(T, albedo, front_albedo or [])
        return T, albedo, front_albedo, None
    rho = shader.glossy_lobe(g, si)
    lobes = [rho[0]] if g.gray else list(rho[:C])
    T = [times_V(lobe) for lobe in lobes]
    qi = min(n_I, g.n_rho) ** 2
    lobe_ind = [[lobe[i] for i in range(qi)] for lobe in lobes] if n_I else None
    dr.eval(T, lobe_ind or [])
    return (T[0] if g.gray else T), None, None, (None if lobe_ind is None else
                                                   (lobe_ind[0] if g.gray else lobe_ind))


def shade(tr: Transfer, shader, g, ind=None):
    """The group's colours (Spectrum over its vertices) under this frame's lighting:
    the dot of module docstring, plus the bounced light ``ind`` (the frame's values
    at the vertices, as :func:`~.vertex._group_indirect` gives them), clamped at zero
    like the product's colours."""
    import mitsuba as mi
    import drjit as dr
    from ..common.device import kernel_scalars
    C = shader.channels
    L = shader.plan.light
    q2 = tr.q * tr.q
    Ls = kernel_scalars(L[:, :q2])          # kernel variables: a new lighting compiles nothing

    def dot(T, c):
        acc = T[0] * Ls[c * q2]
        for i in range(1, q2):
            acc = dr.fma(T[i], Ls[c * q2 + i], acc)
        return acc
    cols = [dot(tr.T[c] if tr.per_channel else tr.T, c) for c in range(C)]
    if tr.albedo is not None:
        cols = [tr.albedo[c] * cols[c] for c in range(C)]
        if ind is not None:
            cols = [dr.fma(tr.front_albedo[c], ind[c], cols[c]) for c in range(C)]
    elif ind is not None:
        n_I = shader.indirect.transfer.n_I
        for c in range(C):
            lobe = tr.lobe_ind[c] if tr.per_channel else tr.lobe_ind
            Lc = ind[c * n_I * n_I:(c + 1) * n_I * n_I]
            for i in range(len(lobe)):
                cols[c] = dr.fma(Lc[i], lobe[i], cols[c])
    out = mi.Spectrum(*cols) if C > 1 else mi.Spectrum(cols[0])
    if shader.config.clamp_negative:
        out = dr.maximum(out, 0.0)
    dr.eval(out)
    return out
