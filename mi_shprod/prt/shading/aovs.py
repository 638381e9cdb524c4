r"""Optional per-pixel outputs (AOVs) of the ``shprt`` integrator: where are the orders too low?

The ``aovs`` property names a comma-separated list of

* ``visibility`` (channel ``visibility``): V's DC term as the unoccluded fraction of
  the sphere, ``v_00 / (2√π)`` (``∫ V dΩ = 2√π v_00``), in [0, 1]; 1 where V ≡ 1.
  V is the one-sided visibility of :mod:`mi_shprod.prt.transfer.visibility`: directions
  below the shading normal's horizon count as unoccluded, so a one-sided surface
  reads at least 0.5 (its upper hemisphere's unoccluded fraction is
  ``2·visibility − 1``); two-sided shapes carry both hemispheres.
* ``transfer`` (channel ``transfer``): the diffuse transfer at the hit,
  ``T = ∫ V(ω) max(0, n·ω) dω / π`` (1 for an unoccluded point, the ambient
  occlusion a diffuse surface sees), from V's coefficients v (order n_V) and the
  clamped-cosine lobe ρ = max(0, n·ω)/π in world SH
  (:func:`mi_shprod.prt.transfer.brdf.diffuse_lobe`, already divided by π):
  ``T = Σ_{i < n_V²} v_i ρ_i``, the inner product truncated to the common order
  n_V (ρ is taken at order n_V: exactly ⟨P_{n_V} V, ρ⟩; with the group's n_ρ ≥ n_V
  this is what the shading product sees of V against a diffuse lobe). The normal
  is the shading normal, negated for two-sided BSDFs seen from their back, as the
  diffuse shading does. Not clamped: a T outside [0, 1] is truncation ringing of
  a too-low n_V.
* ``orders`` (channels ``orders.nL``, ``orders.nV``, ``orders.nrho``): the orders
  (n_L, n_V, n_ρ) of the group of shading points the hit belongs to (n_V = 1 for
  unoccluded shapes), as the summary table reports them.
* ``indirect`` (channels ``indirect.R``, ``indirect.G``, ``indirect.B``): the
  radiance the interreflected light adds at the hit (a part of the image's
  radiance, before ``clamp_negative``; :mod:`mi_shprod.prt.transfer.indirect`),
  0 where ``max_depth <= 2`` or the shape receives none. For ``shading = 'vertex'``
  it is shaded at the hit (the image interpolates the vertices' colours). A
  monochrome variant writes its one channel to all three.

Every channel is 0 where the camera ray misses. Channel names follow Mitsuba's
AOV naming (``name`` for one channel, ``name.X`` for the channels of a vector:
``aov`` integrator), so ``mi.render`` with an ``hdrfilm`` returns R, G, B (A with
``pixel_format = rgba``) followed by these channels and EXR files hold them as
layers. Like Mitsuba's AOVs they are filtered by the film: pixels that straddle
two shapes average their values.

Values come from the visibility the shading already gathered (no extra ray):
per-vertex V interpolated at the hit (also for ``shading = 'vertex'``, whose
colours are interpolated instead of shaded at the hit), an analytic shape's
(u, v)-grid V interpolated at ``si.uv``, render-time V cast at the hit, V ≡ 1 for
unoccluded shapes. With ``dynamic`` shapes V is the shape's own
V_self (a static shape's visibility against the static shapes; a dynamic shape's
against itself, rotated by its pose): the occlusion fields of the other dynamic
shapes and the ``static_shadows`` lattice are not included.

This module holds the logic (names, parsing, the values at a group's shading
points); :func:`mi_shprod.prt.shading.pixel.shade_with_aovs` calls it per group.
"""
from __future__ import annotations

import math

from ...sh import SQRT4PI
from ..common.device import place

from ..plan.properties import CHANNELS, NAMES, channel_names  # noqa: F401  (the AOV names)


class AOVSink:
    """Per-lane AOV buffers of one ``shade()`` call: zeros (misses) until
    :meth:`add` writes a group's shading points into them."""

    def __init__(self, aovs, width: int):
        import mitsuba as mi
        import drjit as dr
        self.aovs = tuple(aovs)
        self.channels = channel_names(self.aovs)
        self.buffers = {c: dr.zeros(mi.Float, width) for c in self.channels}
        self.wants_indirect = "indirect" in self.aovs

    def add(self, state, g, si, V, idx, bounced=None):
        """Write the AOVs of group ``g`` at the points ``si`` (gathered from the
        camera lanes ``idx``) with their visibility lanes ``V`` (None: V ≡ 1) and
        the radiance the bounced light adds (``bounced``: Spectrum or None: 0)."""
        import drjit as dr
        vals = values(state, g, si, V, self.aovs, bounced)
        for c in self.channels:
            self.buffers[c] = place(self.buffers[c], vals[c], idx)
        dr.eval(*self.buffers.values())

    def outputs(self) -> list:
        """The buffers as Mitsuba's ``sample()`` returns AOVs (a list of Floats)."""
        return [self.buffers[c] for c in self.channels]


def values(state, g, si, V, aovs, bounced=None) -> dict:
    """channel -> Float (one lane per point of ``si``) of the AOVs ``aovs`` of group
    ``g`` (module docstring)."""
    import mitsuba as mi
    import drjit as dr
    M = dr.width(si)
    out = {}
    for a in aovs:
        if a == "visibility":
            out["visibility"] = dr.full(mi.Float, 1.0, M) if V is None else mi.Float(V[0]) * (1.0 / SQRT4PI)
        elif a == "transfer":
            out["transfer"] = dr.full(mi.Float, 1.0, M) if V is None else transfer(state, g, si, V)
        elif a == "orders":
            for c, n in zip(CHANNELS["orders"], (g.n_L, g.n_V, g.n_rho)):
                out[c] = dr.full(mi.Float, float(n), M)
        elif a == "indirect":
            for j, c in enumerate(CHANNELS["indirect"]):
                if bounced is None:
                    out[c] = dr.zeros(mi.Float, M)
                else:
                    k = min(j, dr.size_v(mi.Spectrum) - 1)
                    out[c] = mi.Float(bounced[k]) if dr.size_v(mi.Spectrum) > 1 else mi.Float(bounced[0])
    return out


def transfer(state, g, si, V):
    """``Σ_{i<n_V²} v_i ρ_i`` with ρ the clamped-cosine lobe max(0, n·ω)/π at the
    shading normal (negated for two-sided members seen from the back)."""
    import drjit as dr
    from ..transfer.brdf import diffuse_lobe
    V = world_visibility(state, g, V)
    n = int(round(math.sqrt(len(V))))
    lobe = diffuse_lobe(n, normal(g, si))
    acc = V[0] * lobe[0]
    for v, r in zip(V[1:], lobe[1:]):
        acc = dr.fma(v, r, acc)
    return acc


def normal(g, si):
    """The normal the diffuse shading of ``g`` uses at ``si``: the shading normal,
    negated where a two-sided member is seen from its back."""
    import mitsuba as mi
    import drjit as dr
    nrm = si.sh_frame.n
    two = [e for e in g.members if e.brdf.two_sided]
    if not two:
        return nrm
    flip = mi.Frame3f.cos_theta(si.wi) <= 0
    if len(two) != len(g.members):
        is_two = mi.Bool(False)
        for e in two:
            is_two |= si.shape == e.ptr
        flip &= is_two
    return dr.select(flip, -nrm, nrm)


def world_visibility(state, g, V):
    """V in world axes: a dynamic shape's precomputed V_self (per vertex, or on its
    (u, v) grid) lives in its rest axes and is rotated by its pose (as
    :func:`mi_shprod.prt.plan.dynamic.shade` does); render-time V is cast in world axes."""
    dyn = getattr(state, "dynamic", None)
    if dyn is None or not g.dynamic or g.vmode not in ("vertex", "uvgrid"):
        return V
    own = dyn.shapes.get(g.members[0].index)
    if own is None:
        return V
    from ..transfer import oof as _oof
    return _oof.rotate_lanes(V, own.pose)
