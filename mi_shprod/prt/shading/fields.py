r"""The dynamic shapes' inputs of a frame's products (shadow fields; the model is in
:mod:`mi_shprod.prt.plan.dynamic`).

At a shading point of group ``g`` the product's visibility inputs are V_self
(rotated by the shape's own pose when it is a dynamic shape's precomputed V),
its static-shadow lattice (dynamic shapes, ``static_shadows = lattice``) and the
occlusion field of every *other* dynamic shape whose field reaches the point.
:meth:`FieldInputs.batches` splits a group's lanes by the set of fields in
range and returns each batch's inputs; the shader integrates each batch with
only its inputs, so a lane far from every dynamic shape pays what static PRT pays.
"""
from __future__ import annotations

import numpy as np

from ..common.device import lane_index
from ..transfer import oof as _oof
from ..transfer import visibility as _vis


class FieldInputs:
    """The dynamic inputs of one frame (``dyn``: the plan's
    :class:`~mi_shprod.prt.plan.dynamic.DynamicState`). ``lanes_by_k``: shading
    lanes per number of product inputs k, counted over this object's calls."""

    def __init__(self, dyn):
        self.dyn = dyn
        self.lanes_by_k = {}

    def batches(self, g, si, V, carry=None):
        """``[(idx, si, V, extra, carry)]``: the lanes of ``si`` split by the set of
        fields in range. ``idx``: the batch's lanes (UInt32), or None when one batch
        holds all lanes (then ``si``, ``V`` and ``carry`` are the caller's); ``V``:
        V_self (rotated to world for a dynamic shape's precomputed V); ``extra``: the
        further visibility inputs (lists of SH Floats, each at its own order);
        ``carry``: per-lane Floats that go along (the bounced light), or None."""
        import mitsuba as mi
        import drjit as dr
        dyn = self.dyn
        own = dyn.shapes.get(g.members[0].index) if g.dynamic else None
        base = []
        if own is not None:
            if V is not None and g.vmode in ("vertex", "uvgrid"):
                V = _oof.rotate_lanes(V, own.pose)
            if own.static_term is not None:
                base.append(lattice_lanes(own.static_term, si.p))
        others = dyn.others(g.members[0]) if g.dynamic else [d for d in dyn.shapes.values()
                                                             if d.field is not None]
        M = dr.width(si)
        if not others:
            self._count(2 + (V is not None) + len(base), M)
            return [(None, si, V, base, carry)]
        near = mi.Bool(False)
        for d in others:
            near |= _oof.in_range(d.field, d.pose, si.p)
        flags = np.asarray(near, dtype=bool)
        if flags.shape[0] != M:
            flags = np.broadcast_to(flags, (M,))
        k_far = 2 + (V is not None) + len(base)
        out = []
        for in_range in (False, True):
            # every batch is gathered, also when it holds all lanes, and none is one
            # lane wide (lane_index): the same kernels for every mix
            sel = np.flatnonzero(flags == in_range)
            if sel.size == 0:
                continue
            idx = lane_index(sel)
            sig = dr.gather(type(si), si, idx)
            Vg = None if V is None else [dr.gather(mi.Float, v, idx) for v in V]
            bg = [[dr.gather(mi.Float, v, idx) for v in b] for b in base]
            cg = None if carry is None else [dr.gather(mi.Float, v, idx) for v in carry]
            extra = [_oof.lookup(d.field, d.pose, sig.p) for d in others] if in_range else []
            # materialized here, so that the product kernel sees plain arrays whatever
            # else is pending: its code is the same in every frame
            dr.eval(sig, Vg, bg, extra, cg)
            self._count(k_far + len(extra), int(np.count_nonzero(flags == in_range)))
            out.append((idx, sig, Vg, bg + extra, cg))
        return out

    def _count(self, k, lanes):
        self.lanes_by_k[k] = self.lanes_by_k.get(k, 0) + int(lanes)


def lattice_lanes(term, p):
    """Trilinear interpolation of the 27 static-shadow lattice nodes at world points
    ``p`` (``term``: :func:`mi_shprod.prt.plan.dynamic.static_lattice`'s)."""
    import mitsuba as mi
    import drjit as dr
    n, bufs, c, step = term[:4]
    # the lattice's place and size as kernel variables: a new pose compiles nothing
    g = term[4]
    x = (mi.Vector3f(p) - mi.Vector3f(*g[:3])) * g[3] + 1.0
    x = dr.clip(x, 0.0, 2.0)
    i0 = [dr.minimum(mi.UInt32(dr.floor(x[j])), 1) for j in range(3)]
    w = [x[j] - mi.Float(i0[j]) for j in range(3)]
    idx, wts = [], []
    for a in (0, 1):
        wa = w[0] if a else 1.0 - w[0]
        for b in (0, 1):
            wb = w[1] if b else 1.0 - w[1]
            for cc in (0, 1):
                wc = w[2] if cc else 1.0 - w[2]
                idx.append(((i0[0] + a) * 3 + (i0[1] + b)) * 3 + (i0[2] + cc))
                wts.append(wa * wb * wc)
    return _vis.blend(bufs, idx, wts)
