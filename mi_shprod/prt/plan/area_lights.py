r"""Area lights through SH: the polygon's analytic projection in the triple product
(which lights may take that path, and their polygons; the shading is
:mod:`mi_shprod.prt.shading.area_sh`).

At a shading point x a polygonal area light of constant radiance E_c covers the
spherical polygon P(x) of its corners seen from x; its incident radiance is
``E_c · 1_P(ω)``, whose SH coefficients :func:`mi_shprod.polygon_sh.polygon_sh` gives
in closed form (Wang & Ramamoorthi 2018). ``shprt`` shades it as the paper's
Fig. 8(b) does, beside the environment's product:

    L_o += E_c ∫ 1_P V ρ dω          (per lane; n_A = n_V + n_ρ − 1)

with V the shape's precomputed visibility and ρ its lobe. Bands of 1_P above
``n_V + n_ρ − 1`` integrate to zero against V ρ, so that order is exact for the
truncated V and ρ. The corners are kernel variables: moving, turning or resizing
the light (its shape's ``to_world`` or vertices) or recolouring it re-evaluates
1_P at every point and compiles nothing.

When it is right (the rule of :func:`decide`, the ``area_lights`` property)
--------------------------------------------------------------------------
V is the visibility of the *distant* environment. Toward the light it is the
visibility of the light only if (1) the light's own shape is not among V's
occluders: it must be a ``dynamic`` shape (whose occlusion is a shadow field, not
in the static V), and the only dynamic one (the product then has no other field
that could occlude it); and (2) nothing static lies *behind* the light as seen
from the receivers (a ceiling over a lamp would make V = 0 toward it): checked
each time the light moves, by rays from points on the light onward, away from
sample receiver points (:func:`behind_fraction`); over ``tolerance`` of the clear
light paths blocked behind the light means SH cannot carry it. The light must be
a ``rectangle``, a ``disk`` (a :data:`DISK_SIDES`-gon inscribed) or a mesh of at
most :data:`MAX_TRIANGLES` triangles, of constant radiance (no texture). Every
other area light is shaded exactly by emitter sampling (:mod:`mi_shprod.prt.lighting.local`),
and the summary says which path each light took and why. ``area_lights`` may also
name lights by id (their shape's or their emitter's): those must pass the rule (as
with ``sh``, an error says which light fails and why), every other area light is
shaded exactly.
"""
from __future__ import annotations

import math

import numpy as np

DISK_SIDES = 24
MAX_TRIANGLES = 16
CHECK_RECEIVERS = 256
CHECK_LIGHT_POINTS = 16


def polygons(shape) -> list:
    """The light's polygons (world corners, numpy [K, 3] each) from its current
    geometry; None when the shape is not polygonal enough (module docstring)."""
    import mitsuba as mi
    import drjit as dr
    cls = shape.class_name()
    if cls in ("Rectangle", "Disk"):
        M = np.asarray(mi.traverse(shape)["to_world"].matrix, dtype=np.float64).reshape(4, 4)
        if cls == "Rectangle":
            loc = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=np.float64)
        else:
            a = 2 * math.pi * np.arange(DISK_SIDES) / DISK_SIDES
            loc = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], -1)
        return [loc @ M[:3, :3].T + M[:3, 3]]
    if shape.is_mesh() and 0 < shape.face_count() <= MAX_TRIANGLES:
        V = np.asarray(dr.detach(shape.vertex_positions_buffer()), dtype=np.float64).reshape(-1, 3)
        F = np.asarray(dr.detach(shape.faces_buffer()), dtype=np.int64).reshape(-1, 3)
        return [V[f] for f in F]
    return None


def emitting_normal(shape, poly):
    """The unit normal of a polygon on the side the light emits toward (Mitsuba's
    area lights emit on the side of the shape's normal)."""
    n = np.cross(poly[1] - poly[0], poly[2] - poly[0])
    n /= max(np.linalg.norm(n), 1e-30)
    return -n if shape.has_flipped_normals() else n


def radiance(ll, channels):
    """The light's constant radiance (numpy [C]) or None when it varies (textured)."""
    import mitsuba as mi
    if mi.has_flag(ll.emitter.flags(), mi.EmitterFlags.SpatiallyVarying):
        return None
    p = mi.traverse(ll.emitter)
    if "radiance.value" not in p:
        return None
    v = np.asarray(p["radiance.value"], dtype=np.float64).reshape(-1)
    return np.resize(v, channels) if v.size != channels else v


def all_in_front(static_scene, shape, polys) -> bool:
    """Whether all static geometry lies strictly on the emitting side of every
    polygon's plane (its bounding box's eight corners do). Then every receiver is
    in front of the light and every path continued beyond a point of the light
    leaves into the half-space behind that polygon, where nothing static is: the
    fraction of :func:`behind_fraction` is 0 without casting a ray."""
    bb = static_scene.bbox()
    lo, hi = np.asarray(bb.min, dtype=np.float64), np.asarray(bb.max, dtype=np.float64)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo <= hi)):
        return False                    # no static geometry: nothing to test against, cast
    corners = np.array([[(lo, hi)[(k >> j) & 1][j] for j in range(3)] for k in range(8)])
    for poly in polys:
        n = emitting_normal(shape, poly)
        c = poly.mean(0)
        margin = 1e-4 * (1.0 + np.abs(corners).max() + np.abs(c).max())     # beyond the rays' offsets
        if np.min((corners - c) @ n) <= margin:
            return False
    return True


def behind_fraction(static_scene, receivers, polys, seed: int = 0, shape=None) -> float:
    """Of the clear paths from sample points on the receivers to sample points on the
    light, the fraction whose continuation beyond the light hits static geometry
    (where the distant V is 0 although the light is visible). With the light's
    ``shape`` given, 0 without rays where :func:`all_in_front` shows it must be (the
    rule is re-checked at every move of the light; that case is the common one: a
    lamp above or beside the scene)."""
    import mitsuba as mi
    import drjit as dr
    from ..transfer import visibility as _vis
    if shape is not None and all_in_front(static_scene, shape, polys):
        return 0.0
    rng = np.random.default_rng(seed)
    P = []
    for s in receivers:
        p, _ = _vis.sample_shape_points(s, CHECK_RECEIVERS, seed=seed)
        P.append(p)
    if not P:
        return 0.0
    X = np.concatenate(P)
    Q = []
    for poly in polys:          # points on each polygon: fans of barycentric samples
        k = max(1, CHECK_LIGHT_POINTS // len(polys))
        for _ in range(k):
            i = rng.integers(1, len(poly) - 1)
            u, v = rng.random(2)
            if u + v > 1:
                u, v = 1 - u, 1 - v
            Q.append(poly[0] + u * (poly[i] - poly[0]) + v * (poly[i + 1] - poly[0]))
    Q = np.asarray(Q)
    x = np.repeat(X, len(Q), axis=0)
    q = np.tile(Q, (len(X), 1))
    d = q - x
    dist = np.linalg.norm(d, axis=1)
    d /= np.maximum(dist, 1e-30)[:, None]

    def pt(a):
        return mi.Point3f(*(np.ascontiguousarray(a[:, j], dtype=np.float32) for j in range(3)))
    eps = _vis.ray_offsets(x, _vis.default_eps())          # the casts' own offset rule
    seg = mi.Ray3f(pt(x + d * eps[:, None]), mi.Vector3f(*(np.ascontiguousarray(d[:, j], np.float32) for j in range(3))))
    seg.maxt = mi.Float(np.ascontiguousarray(dist - 2 * eps, dtype=np.float32))
    clear = ~np.asarray(static_scene.ray_test(seg), dtype=bool)
    beyond = mi.Ray3f(pt(q + d * _vis.ray_offsets(q, _vis.default_eps())[:, None]), seg.d)
    blocked = np.asarray(static_scene.ray_test(beyond), dtype=bool)
    dr.eval()
    n = int(clear.sum())
    return float((clear & blocked).sum()) / n if n else 0.0


def literal_pose_notes(local, moved_shapes) -> list:
    """``(cause, text)`` notes for the area lights on ``moved_shapes`` whose shape's
    ``to_world`` is held as kernel literals (a ``ScalarTransform4f`` written through ``mi.traverse``): Mitsuba
    then compiles the pose into its own kernels (emitter sampling, the shape's data),
    so every new pose compiles them again; an opaque ``Transform4f`` avoids that."""
    import mitsuba as mi
    import drjit as dr
    names = []
    for ll in local:
        if ll.kind != "area" or ll.shape is None or not any(ll.shape is s for s in moved_shapes):
            continue
        p = mi.traverse(ll.shape)
        if "to_world" not in p:
            continue
        M = p["to_world"].matrix
        if any(getattr(M[i, j], "state", None) == dr.VarState.Literal for i in range(3) for j in range(4)):
            names.append(ll.name)
    if not names:
        return []
    return [(("literal-pose", tuple(names)),
             f"{', '.join(names)} moved with its to_world written as a ScalarTransform4f: Mitsuba compiles "
             "the pose into its kernels, so every new pose compiles them again; write an opaque transform "
             "instead (t = mi.Transform4f(T); dr.make_opaque(t); params[key] = t)")]


def light_ids(ll) -> tuple:
    """The ids that name an area light in ``area_lights``: its shape's and its emitter's."""
    ids = [ll.shape.id() if ll.shape is not None else "", ll.emitter.id()]
    return tuple(dict.fromkeys(i for i in ids if i))


def _listing(local) -> str:
    """The area lights' ids for an error message: ``'lamp' (emitter 'key')`` each."""
    out = []
    for ll in local:
        if ll.kind != "area":
            continue
        sid = ll.shape.id() if ll.shape is not None else ""
        eid = ll.emitter.id()
        if sid and eid and eid != sid:
            out.append(f"'{sid}' (emitter '{eid}')")
        elif sid or eid:
            out.append(f"'{sid or eid}'")
        else:
            out.append(f"{ll.name} (no id)")
    return ", ".join(out) or "none"


def check_named(mode, local):
    """With ``area_lights`` a set of ids: each must name an area light of ``local``
    (else an error naming the property and listing the area lights' ids)."""
    if not isinstance(mode, frozenset):
        return
    known = {i for ll in local if ll.kind == "area" for i in light_ids(ll)}
    unknown = sorted(mode - known)
    if unknown:
        from .orders import PropertyError
        raise PropertyError(
            f"shprt: property 'area_lights' names {', '.join(repr(u) for u in unknown)}, which "
            f"{'is' if len(unknown) == 1 else 'are'} no area light of the scene (area lights, by shape id "
            f"or emitter id: {_listing(local)}; or one of exact, auto, sh)")


def decide(cfg, local, static_scene, receivers, channels) -> tuple:
    """The local lights with each area light's path set (``mode`` 'sh' or 'exact',
    ``why``), by the ``area_lights`` property (module docstring): ``exact``, ``auto``,
    ``sh``, or a set of ids (those lights as ``sh`` would take them, every other area
    light exact)."""
    from dataclasses import replace
    mode = cfg.area_lights
    check_named(mode, local)
    out = []
    dyn_names = set(cfg.dynamic)
    for ll in local:
        if ll.kind != "area" or mode == "exact":
            out.append(ll)
            continue
        named = isinstance(mode, frozenset)
        if named and not set(light_ids(ll)) & mode:
            out.append(replace(ll, mode="exact", why="area_lights names other lights (" +
                               ", ".join(sorted(mode)) + ")", terms=()))
            continue
        why = ""
        polys = polygons(ll.shape)
        sid = ll.shape.id()
        if polys is None:
            why = (f"its shape ({ll.shape.class_name()}) is not a rectangle, disk or a mesh of at most "
                   f"{MAX_TRIANGLES} triangles")
        elif radiance(ll, channels) is None:
            why = "its radiance is textured"
        elif sid not in dyn_names:
            why = "its shape is not 'dynamic' (the static visibility would count it as an occluder of itself)"
        elif len(dyn_names) > 1:
            why = "other shapes are 'dynamic' too (their fields would not occlude it in the product)"
        else:
            f = behind_fraction(static_scene, receivers, polys, shape=ll.shape)
            if f > cfg.tolerance:
                why = (f"static geometry behind the light blocks {100 * f:.1f}% of the clear paths to it "
                       f"(> tolerance): the distant visibility cannot stand for the light's")
        if why and mode == "sh":
            raise ValueError(f"shprt: area_lights = 'sh' but {ll.name} cannot go through SH: {why}")
        if why and named:
            raise ValueError(f"shprt: area_lights names {ll.name}, which cannot go through SH: {why}")
        terms = () if why else tuple(np.concatenate([p.reshape(-1), emitting_normal(ll.shape, p),
                                                      radiance(ll, channels)]) for p in polys)
        out.append(replace(ll, mode="exact" if why else "sh", why=why, terms=terms))
    return tuple(out)


def extra_orders(cfg, local, bases, extra) -> list:
    """The orders' ``extra`` per shape (:func:`mi_shprod.prt.plan.orders.orders_for`)
    with SH area lights: their polygons have bands at every order, so no cap from
    the environment's n_L may lower a static receiver's n_V or n_ρ (``max_order − 1``
    more; the term's own order n_A = n_V + n_ρ − 1 is then exact)."""
    if not any(ll.mode == "sh" for ll in local):
        return extra
    return [x + (0 if b.dynamic else cfg.max_order - 1) for x, b in zip(extra, bases)]
