r"""Per-vertex shading (``shading = 'vertex'``), as in the paper's Table 2(a).

Once per frame (per ``render()`` call: every camera sample and every pass of that
call reuses it) the exitant radiance

    L_o(v) = ∫ L(ω) V_v(ω) ρ_v(ω_o, ω) dω

is computed at every vertex v of the meshes shaded per vertex (:func:`mi_shprod.prt.plan.frame.site`), and
every camera sample that hits such a mesh interpolates the three vertex colours of
its triangle with the hit's barycentrics (``PreliminaryIntersection.prim_uv``, the
same interpolation :func:`mi_shprod.prt.transfer.visibility.interpolate` does for
visibility). The frame's product count is the number of vertices, independent of
pixels × spp.

At a vertex
-----------
* V_v: the vertex's own visibility coefficients (the per-vertex buffers at the
  frame's order; no interpolation); V ≡ 1 for unoccluded meshes.
* ρ_v: the BRDF lobe at a ``SurfaceInteraction`` built at the vertex: ``p`` = the
  vertex position, ``n`` and the shading frame from the vertex normal (the normal
  Mitsuba shades with, negated for ``flip_normals``:
  :func:`mi_shprod.prt.transfer.visibility.mesh_vertex_data`; the frame's tangent from the
  mesh's uv parametrization when it has texture coordinates, else
  ``Frame3f(n)``), ``wi`` toward the camera (the sensor's position, the
  translation of its ``world_transform()``; for an orthographic sensor its
  backward view direction), ``uv`` the vertex texture coordinates (else 0) and
  ``si.shape`` the shape, so textured and spatially varying BSDFs evaluate.
  Diffuse lobes come in closed form from the normal, others are projected from
  ``bsdf.eval`` (:meth:`mi_shprod.prt.shading.pixel.Shader.shade_points`, the one step the pixel
  path uses too, with the group's method and grid; negatives clamped likewise).
  Two-sided BSDFs shade the side facing the camera; a vertex facing away from the
  camera has radiance 0 for one-sided BSDFs (as Mitsuba's BSDFs evaluate), so
  triangles on a silhouette that have such a vertex are darkened toward it.

Reuse between ``render()`` calls
--------------------------------
The colours are recomputed on every ``render()`` call unless *nothing* they depend
on changed: the same :class:`~mi_shprod.prt.plan.frame.FramePlan` object (the
plan is kept only while no shape, BSDF or emitter parameter changed), the
same sensor object with the same ``world_transform()``, and no gradients enabled
on a BSDF parameter of a vertex-shaded shape (their derivatives must flow through
the colours of the frame being differentiated). Then the previous frame's colours
are used as they are (O(1)).

Where the colours depend on the camera, per vertex: view-dependent BSDFs see the
vertex's own view direction, so highlights narrower than a triangle are blurred
(the interpolation error ~ h²·|∂²L_o|, for edge length h).
"""
from __future__ import annotations

import time

import numpy as np

from ..transfer import visibility as _vis
from ..common.device import aligned, place
from . import relit as _relit

SITES = ("pixel", "vertex")   # where a shape is shaded: mi_shprod.prt.plan.frame.site


class Camera:
    """The viewer of a frame: a position (perspective and other sensors) or, for an
    orthographic sensor, a direction. Equal cameras give equal vertex colours."""

    def __init__(self, sensor):
        M = np.asarray(sensor.world_transform().matrix, dtype=np.float64).reshape(4, 4)
        self.sensor = sensor                # kept alive: `is` comparison below
        self.matrix = tuple(M.reshape(-1).tolist())
        self.orthographic = sensor.class_name() == "OrthographicCamera"
        if self.orthographic:
            d = -M[:3, 2]
            self.direction = d / max(np.linalg.norm(d), 1e-30)
        else:
            self.direction = None
        self.position = M[:3, 3].copy()

    def __eq__(self, other):
        return isinstance(other, Camera) and self.sensor is other.sensor and self.matrix == other.matrix

    def toward(self, p):
        """Unit world directions from the points ``p`` (Point3f) toward the camera."""
        import mitsuba as mi
        import drjit as dr
        from ..common.device import kernel_scalars    # variables, not literals: a moved camera compiles nothing
        if self.orthographic:
            return dr.zeros(mi.Vector3f, dr.width(p)) + mi.Vector3f(*kernel_scalars(self.direction))
        return dr.normalize(mi.Point3f(*kernel_scalars(self.position)) - p)


def sensor_of(scene, sensor):
    return scene.sensors()[sensor] if isinstance(sensor, (int, np.integer)) else sensor


# ---------------------------------------------------------------------------
# static per-vertex data of a group's members (depends on the geometry only)

class _Geometry:
    """Concatenated vertex lanes of a group's members: positions, normals, tangents,
    uv, shape pointers; each member's offset and faces buffer."""

    def __init__(self, members):
        import mitsuba as mi
        import drjit as dr
        Ps, Ns, Ss, UVs, self.offsets, self.faces = [], [], [], [], {}, {}
        off = 0
        for e in members:
            P, Nn, F = _vis.mesh_vertex_data(e.shape)
            uv = None
            if e.shape.has_vertex_texcoords():
                uv = np.asarray(dr.detach(e.shape.vertex_texcoords_buffer()), dtype=np.float64).reshape(-1, 2)
            Ps.append(P)
            Ns.append(Nn)
            Ss.append(_tangents(P, F, uv, Nn))
            UVs.append(uv if uv is not None else np.zeros((P.shape[0], 2)))
            self.offsets[e.index] = off
            self.faces[e.index] = e.shape.faces_buffer()
            off += P.shape[0]
        self.count = off
        P, Nn, S, UV = (np.concatenate(a) for a in (Ps, Ns, Ss, UVs))

        def f32(a, j):
            return aligned(a[:, j])
        self.p = mi.Point3f(*(f32(P, j) for j in range(3)))
        self.n = mi.Vector3f(*(f32(Nn, j) for j in range(3)))
        self.s = mi.Vector3f(*(f32(S, j) for j in range(3)))
        self.uv = mi.Point2f(f32(UV, 0), f32(UV, 1))
        if len(members) == 1:
            ptr = _broadcast_ptr(members[0].ptr, off)
        else:
            ptr = dr.zeros(mi.ShapePtr, off)
            lane = dr.arange(mi.UInt32, off)
            for e in members:
                o = self.offsets[e.index]
                m = (lane >= o) & (lane < o + e.shape.vertex_count())
                ptr = dr.select(m, e.ptr, ptr)
        self.ptr = ptr
        dr.eval(self.p, self.n, self.s, self.uv, self.ptr)


def _broadcast_ptr(ptr, n):
    import mitsuba as mi
    import drjit as dr
    return dr.gather(mi.ShapePtr, ptr, dr.zeros(mi.UInt32, n))


def _tangents(P, F, uv, Nn):
    """Unit tangents ⟂ n per vertex: the area-weighted mean of the faces' ∂p/∂u (as
    Mitsuba's mesh computes it from the uv parametrization) where the mesh has
    texture coordinates, projected onto the tangent plane; else (or where that is
    degenerate) the tangent of ``Frame3f(n)`` (Mitsuba's ``coordinate_system``)."""
    sign = np.where(Nn[:, 2] >= 0, 1.0, -1.0)
    a = -1.0 / (sign + Nn[:, 2])
    b = Nn[:, 0] * Nn[:, 1] * a
    S = np.stack([1.0 + sign * Nn[:, 0] * Nn[:, 0] * a, sign * b, -sign * Nn[:, 0]], -1)
    if uv is None or F.size == 0:
        return S
    dp0 = P[F[:, 1]] - P[F[:, 0]]
    dp1 = P[F[:, 2]] - P[F[:, 0]]
    du0 = uv[F[:, 1]] - uv[F[:, 0]]
    du1 = uv[F[:, 2]] - uv[F[:, 0]]
    det = du0[:, 0] * du1[:, 1] - du0[:, 1] * du1[:, 0]
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    dpdu = (du1[:, 1:2] * dp0 - du0[:, 1:2] * dp1) * inv[:, None]
    area = 0.5 * np.linalg.norm(np.cross(dp0, dp1), axis=1)
    ln = np.linalg.norm(dpdu, axis=1)
    w = np.where(ln > 0, area / np.maximum(ln, 1e-30), 0.0)[:, None]
    T = np.zeros_like(P)
    for j in range(3):
        np.add.at(T, F[:, j], dpdu * w)
    T -= Nn * np.sum(T * Nn, axis=1, keepdims=True)
    ln = np.linalg.norm(T, axis=1, keepdims=True)
    good = ln[:, 0] > 1e-8
    S[good] = T[good] / ln[good]
    return S


# ---------------------------------------------------------------------------
# one frame's colours

class _Item:
    """One vertex-shaded shape of a frame: its colours live in ``colours`` (the
    group's lanes) from ``offset`` on."""
    __slots__ = ("entry", "ptr", "faces", "colours", "offset")

    def __init__(self, entry, faces, colours, offset):
        self.entry, self.ptr, self.faces = entry, entry.ptr, faces
        self.colours, self.offset = colours, offset


class VertexFrame:
    """The per-vertex colours of one frame and what they were computed for.

    ``items``: one per vertex-shaded shape; ``lanes``: product lanes evaluated
    (= vertices shaded); ``seconds``; ``reused``: taken over from the previous
    ``render()`` call (nothing changed)."""

    def __init__(self, state, camera, items, lanes, seconds, grads):
        self.state, self.camera, self.items = state, camera, items
        self.lanes, self.seconds, self.grads = lanes, seconds, grads
        self.reused = False

    @property
    def vertices(self) -> int:
        return sum(int(it.entry.shape.vertex_count()) for it in self.items)

    def colours_of(self, name):
        """numpy [vertices, C] colours of the shape named ``name`` (for tests, plots)."""
        import drjit as dr
        for it in self.items:
            if it.entry.name == name:
                n = int(it.entry.shape.vertex_count())
                a = np.asarray(dr.detach(it.colours), dtype=np.float64)   # [C, lanes]
                a = a.reshape(1, -1) if a.ndim == 1 else a
                return a.T[it.offset:it.offset + n]
        raise KeyError(name)

    def interpolate(self, si, prim_uv, valid, result):
        """``result`` with the hits on vertex-shaded shapes replaced by their
        barycentric interpolation of the vertex colours."""
        import mitsuba as mi
        import drjit as dr
        b1, b2 = prim_uv.x, prim_uv.y
        b0 = 1.0 - b1 - b2
        for it in self.items:
            m = valid & (si.shape == it.ptr)
            f = dr.gather(mi.Vector3u, it.faces, si.prim_index, m)
            o = mi.UInt32(it.offset)
            c0 = dr.gather(mi.Spectrum, it.colours, f.x + o, m)
            c1 = dr.gather(mi.Spectrum, it.colours, f.y + o, m)
            c2 = dr.gather(mi.Spectrum, it.colours, f.z + o, m)
            result = dr.select(m, dr.fma(b0, c0, dr.fma(b1, c1, b2 * c2)), result)
        return result


class VertexShader:
    """Per-vertex shading across frames (one per integrator): caches the static
    vertex data per geometry and the last frame's colours (module docstring)."""

    def __init__(self):
        self._geometry = {}
        self._visibility = {}
        self._transfers = {}      # relit.key -> relit.Transfer (or None: seen once, not built)
        self.frame = None

    def prepare(self, shader, scene, sensor, fps=None):
        """This frame's :class:`VertexFrame` (None when no shape is vertex-shaded);
        ``shader``: the frame's :class:`~.pixel.Shader` (its plan and products)."""
        state = shader.plan
        groups = [g for g in state.groups.values() if g.site == "vertex"]
        if not groups:
            self.frame = None
            return None
        cam = Camera(sensor_of(scene, sensor))
        fps = fps if fps is not None else state.fps
        grads = any(fps.bsdfs[e.index].grad_params for g in groups for e in g.members) \
            or shader.light_ad is not None
        prev = self.frame
        if prev is not None and prev.state is state and prev.camera == cam and not grads and not prev.grads:
            prev.reused = True
            prev.seconds = 0.0
            return prev
        t0 = time.perf_counter()
        geo_cache, vis_cache, tr_cache = {}, {}, {}
        items, lanes, dots = [], 0, 0
        for g in groups:
            gkey = tuple(state.fps.geometry[e.index] for e in g.members)
            geo = self._geometry.get(gkey) or _Geometry(g.members)
            geo_cache[gkey] = geo
            V = self._group_visibility(g, vis_cache)
            ind = _group_indirect(shader, g)
            tr = None
            if _relit.eligible(shader, g, grads):
                tkey = _relit.key(shader, g, gkey, cam)
                if tkey in self._transfers:          # the second frame with these inputs: keep T
                    tr = self._transfers[tkey] or _build_transfer(shader, g, geo, V, cam)
                tr_cache[tkey] = tr
            if tr is not None:
                colours = _relit.shade(tr, shader, g, ind)
                dots += geo.count
            else:
                colours = _shade_vertices(shader, g, geo, V, cam, ind)
            lanes += geo.count
            items += [_Item(e, geo.faces[e.index], colours, geo.offsets[e.index]) for e in g.members]
        self._geometry, self._visibility = geo_cache, vis_cache      # only what this frame used
        self._transfers = tr_cache
        self.frame = VertexFrame(state, cam, items, lanes, time.perf_counter() - t0, grads)
        self.frame.dots = dots
        return self.frame

    def _group_visibility(self, g, used):
        """The group's per-vertex visibility lanes (n_V² Floats, members concatenated;
        None for V ≡ 1)."""
        if g.vmode == "none":
            return None
        if len(g.members) == 1:
            return g.members[0].vis.buffers
        n2 = g.n_V * g.n_V
        key = (tuple(e.vis_raw for e in g.members), g.n_V)
        bufs = self._visibility.get(key)
        if bufs is None:
            bufs = _vis.to_buffers(np.concatenate([e.vis.coeffs[:, :n2] for e in g.members]))
        used[key] = bufs
        return bufs


def _group_indirect(shader, g):
    """The bounced light at the group's vertices (members concatenated, as
    :class:`_Geometry` orders them): the frame's per-node values
    (:class:`~mi_shprod.prt.plan.indirect.IndirectView`), 0 for members without
    nodes; None when no member has any."""
    import mitsuba as mi
    view = shader.indirect
    if view is None or not any(e.index in view.values for e in g.members):
        return None
    if len(g.members) == 1:
        return view.buffers[g.members[0].index]
    first = next(view.values[e.index] for e in g.members if e.index in view.values)
    width = first.shape[0] * (first.shape[2] if first.ndim == 3 else 1)
    parts = []
    for e in g.members:
        n = int(e.shape.vertex_count())
        v = view.values.get(e.index)
        if v is None:
            parts.append(np.zeros((width, n), np.float32))
        else:
            parts.append(v if v.ndim == 2 else v.transpose(0, 2, 1).reshape(-1, n))
    arr = np.concatenate(parts, axis=1)
    return [mi.Float(aligned(row)) for row in arr]


def _vertex_si(geo, idx, cam):
    """The ``SurfaceInteraction3f`` at the vertices ``idx`` of ``geo`` (module docstring)."""
    import mitsuba as mi
    import drjit as dr
    n = dr.gather(mi.Vector3f, geo.n, idx)
    s = dr.gather(mi.Vector3f, geo.s, idx)
    si = dr.zeros(mi.SurfaceInteraction3f, dr.width(idx))
    si.p = dr.gather(mi.Point3f, geo.p, idx)
    si.n = mi.Normal3f(n)
    si.sh_frame = mi.Frame3f(s, dr.cross(n, s), n)
    si.dp_du, si.dp_dv = mi.Vector3f(si.sh_frame.s), mi.Vector3f(si.sh_frame.t)
    si.uv = dr.gather(mi.Point2f, geo.uv, idx)
    si.shape = dr.gather(mi.ShapePtr, geo.ptr, idx)
    si.t = mi.Float(1.0)
    si.wi = si.sh_frame.to_local(cam.toward(si.p))
    return si


def _build_transfer(shader, g, geo, V, cam):
    """The group's :class:`~.relit.Transfer` (chunked like the colours), or None
    when it would exceed :data:`~.relit.MAX_BYTES`."""
    import mitsuba as mi
    import drjit as dr
    M = geo.count
    q = _relit.order(shader, g, V is not None)
    per_channel = g.kind != "diffuse" and not g.gray
    if 4 * M * q * q * (shader.channels if per_channel else 1) > _relit.MAX_BYTES:
        return None
    parts = []
    for s0 in range(0, M, g.chunk):
        m = min(M, s0 + g.chunk) - s0
        idx = dr.arange(mi.UInt32, m) + dr.opaque(mi.UInt32, s0)
        Vc = None if V is None else (V if m == M else [dr.gather(mi.Float, v, idx) for v in V])
        parts.append((idx, m, _relit.points(shader, g, _vertex_si(geo, idx, cam), Vc)))
    if len(parts) == 1:
        T, albedo, front, lobe_ind = parts[0][2]
    else:
        def join(k):
            first = parts[0][2][k]
            if first is None:
                return None
            nested = isinstance(first[0], list)

            def cat(get):
                out = dr.zeros(mi.Float, M)
                for idx, _, res in parts:
                    dr.scatter(out, get(res[k]), idx)
                return out
            if nested:
                return [[cat(lambda r, a=a, b=b: r[a][b]) for b in range(len(first[a]))] for a in range(len(first))]
            return [cat(lambda r, a=a: r[a]) for a in range(len(first))]
        T, albedo, front, lobe_ind = (join(k) for k in range(4))
        dr.eval(T, albedo or [], front or [], lobe_ind or [])
    return _relit.Transfer(T, per_channel, q, M, albedo, front, lobe_ind)


def _shade_vertices(shader, g, geo, V, cam, ind=None):
    """Exitant radiance (Spectrum, width = the group's vertex count) at the vertices
    (``ind``: their bounced light, :func:`_group_indirect`)."""
    import mitsuba as mi
    import drjit as dr
    M = geo.count
    chunk = g.chunk
    out = None
    for s0 in range(0, M, chunk):
        m = min(M, s0 + chunk) - s0
        idx = dr.arange(mi.UInt32, m) + dr.opaque(mi.UInt32, s0)
        si = _vertex_si(geo, idx, cam)
        Vc = None if V is None else (V if m == M else [dr.gather(mi.Float, v, idx) for v in V])
        Ic = None if ind is None else (ind if m == M else [dr.gather(mi.Float, v, idx) for v in ind])
        col = shader.shade_points(g, si, Vc, Ic)
        if shader.config.clamp_negative:
            col = dr.maximum(col, 0.0)
        if m == M:
            out = col
        else:
            if out is None:
                out = dr.zeros(mi.Spectrum, M)
            out = place(out, col, idx)
        dr.eval(out)
    return out
