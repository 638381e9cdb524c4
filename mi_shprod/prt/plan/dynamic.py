r"""Moving rigid shapes through shadow fields (Zhou et al. 2005; the paper's §7.3.2).

Model
-----
Shapes named by the ``dynamic`` property may move rigidly between frames. With
J of them in the scene, the visibility at a shading point x is a product

    V(x, ω) = V_self(x, ω) · V_static(x, ω) · Π_{j in range} V_j(x, ω)

and the exitant radiance ``∫ L ρ V_self [V_static] Π_j V_j dω`` is one generalized
product integral of 3 + J (+1) inputs, each at its own order, on the exact
spherical grid of those orders (``grid_t`` an approximate one):

* a **static** shape's V_self is its visibility against the static shapes only
  (precomputed once, per vertex or at render time as without dynamic shapes);
* a **dynamic** shape's V_self is its visibility against itself alone, computed
  in its rest pose and carried along by its motion (per-vertex coefficients
  rotated by the pose's R at render time); V_static is the static shapes'
  occlusion of it (the ``static_shadows`` property: a 27-point lattice around its
  moved bounding cube, recast when it moves, or none);
* ``V_j`` is the object occlusion field (:mod:`.oof`) of dynamic shape j (never
  its own), looked up at x in j's rest frame and rotated to world by j's pose.
  Shading points beyond j's field (``oof_extent`` bounding radii) skip it: lanes
  are split by the set of fields they are in range of, and each set is integrated
  with only its inputs (:func:`shade`), so a lane far from every dynamic shape
  pays what static PRT pays.

Frames
------
A change of a dynamic shape's geometry is recognised by its fingerprint
(:mod:`.changes`, O(1)); its pose is recovered from the new geometry
(:mod:`.rigid`): least squares over the vertex positions for meshes, the ratio of
``to_world`` matrices for analytic shapes. Nothing else is recomputed: no ray is
re-cast for the receivers (the lattice of ``static_shadows`` casts 27 points per
moved shape), the per-vertex colours are re-shaded. A non-rigid change is an
error or (``nonrigid = recompute``) recomputes that shape from its new geometry,
with a warning. A shape *not* named ``dynamic`` that moves makes every static
visibility be recomputed (correct, slow), as without dynamic shapes.

(``state`` is the frame's :class:`~mi_shprod.prt.plan.frame.PRTScene` throughout.)
"""
from __future__ import annotations

import time

import numpy as np

from ..transfer import oof as _oof
from ..transfer import rigid as _rigid
from ..transfer import visibility as _vis
from ..common.device import aligned, kernel_scalars
from ..transfer.visibility import sub_scene  # noqa: F401  (re-exported)
from ..common.logs import warn


class DynamicShape:
    """One dynamic shape: its rest geometry, this frame's pose, its occlusion field,
    its self-only scene (render-time self-visibility) and its static-shadow lattice."""

    def __init__(self, entry, kind, rest, rest_hash):
        self.entry = entry
        self.name = entry.name
        self.kind, self.rest, self.rest_hash = kind, rest, rest_hash
        self.pose = _rigid.Pose()
        self.field = None
        self.oof_auto = False
        self.moved = False
        self.static_term = None     # (order, node buffers, lattice centre, half size) or None
        self.static_order = 1

    def frame_copy(self, entry):
        d = DynamicShape.__new__(DynamicShape)
        d.__dict__.update(self.__dict__)
        d.entry = entry
        return d


class DynamicState:
    """The dynamic part of a frame: :class:`DynamicShape` per dynamic entry (by
    entry index), the static-only scene, and the per-frame lane statistics."""

    def __init__(self):
        self.shapes = {}
        self.static_scene = None
        self.lanes_by_k = {}
        self.time = 0.0

    def others(self, entry):
        """The dynamic shapes whose fields can shade ``entry`` (all but itself)."""
        return [d for i, d in self.shapes.items() if i != entry.index and d.field is not None]


# ---------------------------------------------------------------------------- precompute

def setup(state, scene, prev, same_shapes):
    """Build or carry over ``state.dynamic`` (called by PRTScene before visibility).

    Returns ``(static_same, recompute)``: whether the static shapes' geometry is
    unchanged since ``prev`` (their visibility can be reused) and the set of
    dynamic entry indices whose visibility and field must be (re)computed."""
    cfg = state.config
    dyn = DynamicState()
    state.dynamic = dyn
    pd = prev.dynamic if prev is not None and getattr(prev, "dynamic", None) is not None else None
    statics = [e for e in state.entries if not e.dynamic]
    static_same = (same_shapes and pd is not None
                   and all(prev.fps.geometry[e.index] == state.fps.geometry[e.index] for e in statics))
    dyn.static_scene = pd.static_scene if static_same else sub_scene([e.shape for e in statics])
    recompute = set()
    for e in state.entries:
        if not e.dynamic:
            continue
        old = pd.shapes.get(e.index) if (pd is not None and same_shapes) else None
        if old is not None:
            d = old.frame_copy(e)
            if prev.fps.geometry[e.index] == state.fps.geometry[e.index]:
                d.moved = False
                dyn.shapes[e.index] = d
                continue
            try:
                d.pose = _rigid.current_pose(e.shape, d.kind, d.rest, e.name)
                d.moved = True
                dyn.shapes[e.index] = d
                continue
            except _rigid.NonRigidError as ex:
                if cfg.nonrigid == "error":
                    raise
                warn(f"{ex}; recomputing its occlusion field and visibility from its new geometry "
                     "(nonrigid='recompute')")
                state.warnings_extra.append(f"dynamic shape '{e.name}' changed non-rigidly: recomputed")
        kind, rest = _rigid.rest_geometry(e.shape)
        d = DynamicShape(e, kind, rest, None)
        d.moved = True
        dyn.shapes[e.index] = d
        recompute.add(e.index)
    return static_same, recompute


def field_order(state, e):
    cfg = state.config
    sid = e.shape.id()
    if sid in cfg.oof_orders:
        return cfg.oof_orders[sid]
    return cfg.visibility_order


def build_field(state, d, progress=None):
    """Compute (or load) dynamic shape ``d``'s occlusion field in its rest pose."""
    from ..common import spectra as _spectra
    cfg = state.config
    e = d.entry
    order = field_order(state, e)
    d.oof_auto = order is None
    n_pre = cfg.max_order if order is None else order
    c, r = _oof.bounding_sphere(d.rest) if d.kind == "mesh" else _oof.shape_bounds(e.shape)
    grid = _oof.FieldGrid(c, r, cfg.oof_shells, cfg.oof_directions, cfg.oof_inner, cfg.oof_extent)
    rule = _vis.SphereRule(n_pre, cfg.visibility_samples)
    d.field = _oof.build(e.shape, e.name, n_pre, grid, rule, state.eps, state.cache,
                         (d.rest_hash or "", e.cls), progress=progress)
    if order is None:
        t = d.field.table
        occl = t[t[:, 0] < 0.999 * t[:, 0].max()] if t.size else t
        n, _, _ = _spectra.visibility_order(occl if len(occl) else t[:1], cfg.tolerance, cfg.max_order)
        d.field = _oof.OcclusionField(e.name, n, grid, np.ascontiguousarray(t[:, :n * n]), d.field.time,
                                      d.field.cached)


def static_lattice(state, d):
    """This frame's static-shadow term of ``d`` (``static_shadows = lattice``): the
    static scene's visibility at the 3×3×3 cell centres of its moved bounding cube."""
    from ..common import spectra as _spectra
    cfg = state.config
    if cfg.static_shadows != "lattice" or d.field is None:
        d.static_term = None
        return
    c = d.pose.apply(d.field.grid.center)
    half = d.field.grid.radius
    k = np.array([-2.0 / 3.0, 0.0, 2.0 / 3.0]) * half
    nodes = np.stack(np.meshgrid(k, k, k, indexing="ij"), -1).reshape(-1, 3) + c
    sid = d.entry.shape.id()
    explicit = cfg.visibility_orders.get(sid, cfg.visibility_order) if sid in cfg.visibility_orders \
        else cfg.visibility_order
    n_pre = cfg.max_order if explicit is None else explicit
    rule = _vis.SphereRule(n_pre, cfg.visibility_samples)
    Nn = np.zeros_like(nodes)
    Nn[:, 2] = 1.0
    coeffs, hits = _vis.project_points(state.dynamic.static_scene, nodes, Nn, n_pre, rule, state.eps,
                                       two_sided=True)
    if hits == 0:
        d.static_term = None
        d.static_order = 1
        return
    n = explicit if explicit is not None else _spectra.visibility_order(coeffs, cfg.tolerance, cfg.max_order)[0]
    d.static_order = n
    step = 2.0 / 3.0 * half
    d.static_term = (n, _vis.to_buffers(coeffs[:, :n * n]), c, step,
                     kernel_scalars(np.concatenate([c, [1.0 / step]])))


def frame_fields(state, static_same):
    """Per-frame work: the static-shadow lattices of the shapes that moved (all of
    them when the static shapes changed)."""
    t0 = time.perf_counter()
    for d in state.dynamic.shapes.values():
        if d.moved or not static_same:
            static_lattice(state, d)
    state.dynamic.time = time.perf_counter() - t0


def extra_orders(state, e) -> int:
    """Σ (n_j − 1) of the inputs that may multiply ``e``'s product besides L, ρ, V_self:
    what the exact caps of :meth:`PRTScene._apply_caps` must add."""
    dyn = getattr(state, "dynamic", None)
    if dyn is None:
        return 0
    extra = sum(d.field.order - 1 for d in dyn.others(e))
    if e.dynamic and state.config.static_shadows == "lattice":
        extra += state.config.max_order - 1
    return extra


# ---------------------------------------------------------------------------- render time

def _lattice_lanes(term, p):
    """Trilinear interpolation of the 27 lattice nodes at world points ``p``."""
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


def shade(state, g, si, V, shade_lanes):
    """Exitant radiance of group ``g`` at the points ``si`` with the dynamic inputs:
    ``shade_lanes(state, g, si, V, extra)`` per set of fields in range."""
    import mitsuba as mi
    import drjit as dr
    dyn = state.dynamic
    own = dyn.shapes.get(g.members[0].index) if g.dynamic else None
    base = []
    if own is not None:
        if V is not None and g.vmode in ("vertex", "uvgrid"):
            V = _oof.rotate_lanes(V, own.pose)
        if own.static_term is not None:
            base.append(_lattice_lanes(own.static_term, si.p))
    others = dyn.others(g.members[0]) if g.dynamic else [d for d in dyn.shapes.values() if d.field is not None]
    M = dr.width(si)
    if not others:
        _count(dyn, 2 + (V is not None) + len(base), M)
        return shade_lanes(state, g, si, V, base)
    code = mi.UInt32(0)
    for j, d in enumerate(others):
        code |= dr.select(_oof.in_range(d.field, d.pose, si.p), mi.UInt32(1 << j), mi.UInt32(0))
    codes = np.asarray(code, dtype=np.uint32)
    if codes.shape[0] != M:
        codes = np.broadcast_to(codes, (M,))
    present = np.unique(codes)
    if len(present) == 1:
        c = int(present[0])
        extra = [_oof.lookup(d.field, d.pose, si.p) for j, d in enumerate(others) if c >> j & 1]
        _count(dyn, 2 + (V is not None) + len(base) + len(extra), M)
        return shade_lanes(state, g, si, V, base + extra)
    out = dr.zeros(mi.Spectrum, M)
    for c in present.tolist():
        sel = np.flatnonzero(codes == c).astype(np.uint32)
        idx = mi.UInt32(aligned(sel, np.uint32))
        sig = dr.gather(type(si), si, idx)
        Vg = None if V is None else [dr.gather(mi.Float, v, idx) for v in V]
        bg = [[dr.gather(mi.Float, v, idx) for v in b] for b in base]
        extra = [_oof.lookup(d.field, d.pose, sig.p) for j, d in enumerate(others) if c >> j & 1]
        _count(dyn, 2 + (Vg is not None) + len(bg) + len(extra), len(sel))
        col = shade_lanes(state, g, sig, Vg, bg + extra)
        dr.scatter(out, col, idx)
        dr.eval(out)
    return out


def _count(dyn, k, lanes):
    dyn.lanes_by_k[k] = dyn.lanes_by_k.get(k, 0) + int(lanes)
