r"""Refined nodes of a coarse mesh: a regular lattice in every triangle.

A mesh whose visibility is cast at render time (too coarse for per-vertex
visibility, or named in ``pixel_visibility``) has no per-vertex data to carry its
bounced light at: its four corners are not where a room's floor is lit. Its
interreflection nodes are instead the points of a regular barycentric lattice of
level ``s_f`` in each triangle ``f = (a, b, c)``:

    p_ij = a + (i/s)(b − a) + (j/s)(c − a),   i, j ≥ 0, i + j ≤ s,

``Q_f = (s+1)(s+2)/2`` nodes per triangle, numbered triangle by triangle (row i
holds j = 0..s−i; row i starts at ``i(s+1) − i(i−1)/2``; triangle f starts at
``offset_f``). Nodes on a shared edge are duplicated per triangle; where two
triangles share an edge at one level they sit at the same points with the same
normal, so their values agree up to the quadrature's structure. Normals: the
mesh's interpolated vertex normals when it has them (as Mitsuba shades), else
the triangle's own normal.

The level: ``s_f = ⌈longest edge / h⌉`` (1 .. :data:`MAX_LEVEL`) with
``h = diag / DENSITY``, ``diag`` the mesh's own bounding-box diagonal (not the
scene's: no other object changes it), so that a merged mesh's big walls and small
boxes get nodes at one spacing; ``h`` grows until the mesh has at most
:data:`MAX_NODES` nodes. A mesh with more than :data:`MAX_TRIANGLES` triangles gets
no lattice (its visibility is at render time by choice, and three nodes per
triangle would cost more than its vertices).

A point with barycentrics ``(b1, b2)`` (Mitsuba's ``prim_uv``: ``p = (1−b1−b2) a +
b1 b + b2 c``) falls in lattice cell ``(i0, j0) = ⌊(b1 s, b2 s)⌋``; its lower
sub-triangle ``(i0, j0), (i0+1, j0), (i0, j0+1)`` takes weights
``(1 − fx − fy, fx, fy)``, the upper one ``(i0+1, j0+1), (i0, j0+1), (i0+1, j0)``
takes ``(fx + fy − 1, 1 − fx, 1 − fy)``: linear interpolation on the refined
triangles, exact at the nodes (:func:`weights`, :func:`interpolate`).
"""
from __future__ import annotations

import numpy as np

DENSITY = 64           # lattice spacing h = mesh diagonal / DENSITY
MAX_LEVEL = 64           # = DENSITY: a triangle spanning its mesh keeps the spacing
MAX_NODES = 1 << 16
MAX_TRIANGLES = 20000


class Lattice:
    """The refined nodes of one mesh: per triangle its level ``s`` and first node
    ``offset`` (int64 [F]), ``nodes`` in all; ``buffers()``: the two as Dr.Jit UInt32
    arrays for :func:`interpolate`."""

    def __init__(self, levels):
        self.s = np.asarray(levels, dtype=np.int64)
        q = (self.s + 1) * (self.s + 2) // 2
        self.offset = np.concatenate([[0], np.cumsum(q)[:-1]]).astype(np.int64)
        self.nodes = int(q.sum())
        self._bufs = None

    def buffers(self):
        if self._bufs is None:
            import mitsuba as mi
            self._bufs = (mi.UInt32(self.s.astype(np.uint32)), mi.UInt32(self.offset.astype(np.uint32)))
        return self._bufs


def _mesh(mesh):
    import drjit as dr
    V = np.asarray(dr.detach(mesh.vertex_positions_buffer()), dtype=np.float64).reshape(-1, 3)
    F = np.asarray(dr.detach(mesh.faces_buffer()), dtype=np.int64).reshape(-1, 3)
    return V, F


def lattice_of(mesh):
    """The :class:`Lattice` of a mesh (module docstring), or None past
    :data:`MAX_TRIANGLES` triangles or without any."""
    V, F = _mesh(mesh)
    if F.shape[0] < 1 or F.shape[0] > MAX_TRIANGLES:
        return None
    e = np.stack([np.linalg.norm(V[F[:, (k + 1) % 3]] - V[F[:, k]], axis=1) for k in range(3)], -1).max(1)
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    if not diag > 0:
        return None
    h = diag / DENSITY
    while True:
        s = np.clip(np.ceil(e / h - 1e-9), 1, MAX_LEVEL).astype(np.int64)
        if int(((s + 1) * (s + 2) // 2).sum()) <= MAX_NODES or s.max() == 1:
            return Lattice(s)
        h *= 1.25


def points(mesh, lat: Lattice):
    """Node positions and unit normals ``(P [nodes, 3], N [nodes, 3])`` (float64)."""
    import drjit as dr
    V, F = _mesh(mesh)
    Nv = None
    if mesh.has_vertex_normals():
        Nv = np.asarray(dr.detach(mesh.vertex_normals_buffer()), dtype=np.float64).reshape(-1, 3)
    P = np.zeros((lat.nodes, 3))
    N = np.zeros((lat.nodes, 3))
    for s in np.unique(lat.s):
        tris = np.nonzero(lat.s == s)[0]
        ij = np.array([(i, j) for i in range(s + 1) for j in range(s + 1 - i)], dtype=np.float64) / s
        w = np.stack([1.0 - ij[:, 0] - ij[:, 1], ij[:, 0], ij[:, 1]], -1)     # [Q, 3]
        rows = (lat.offset[tris][:, None] + np.arange(w.shape[0])[None, :]).reshape(-1)
        P[rows] = np.einsum("qk,fkd->fqd", w, V[F[tris]]).reshape(-1, 3)
        if Nv is not None:
            N[rows] = np.einsum("qk,fkd->fqd", w, Nv[F[tris]]).reshape(-1, 3)
        else:
            n = np.cross(V[F[tris, 1]] - V[F[tris, 0]], V[F[tris, 2]] - V[F[tris, 0]])
            N[rows] = np.repeat(n, w.shape[0], axis=0)
    N = N / np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-30)
    if mesh.has_flipped_normals():
        N = -N
    return P, N


def weights(prim, b1, b2, lat: Lattice):
    """``(nodes [h, 4], weights [h, 4])`` (numpy; local to the mesh) of points with
    triangle ``prim`` and barycentrics ``(b1, b2)``; the 4th column repeats the
    first with weight 0 (the 4-node layout of the (u, v)-grid blend)."""
    prim = np.asarray(prim, dtype=np.int64)
    s = lat.s[prim]
    b1 = np.clip(np.asarray(b1, dtype=np.float64), 0.0, 1.0)
    b2 = np.clip(np.asarray(b2, dtype=np.float64), 0.0, 1.0)
    x, y = b1 * s, b2 * s
    i0 = np.clip(np.floor(x), 0, s - 1)
    j0 = np.clip(np.floor(y), 0, s - 1)
    j0 = np.where(i0 + j0 > s - 1, s - 1 - i0, j0)
    fx, fy = x - i0, y - j0
    i0, j0 = i0.astype(np.int64), j0.astype(np.int64)
    upper = fx + fy > 1.0
    base = lat.offset[prim]

    def node(i, j):
        return base + i * (s + 1) - (i * (i - 1)) // 2 + j
    A = np.where(upper, node(i0 + 1, j0 + 1), node(i0, j0))
    B = np.where(upper, node(i0, j0 + 1), node(i0 + 1, j0))
    C = np.where(upper, node(i0 + 1, j0), node(i0, j0 + 1))
    wA = np.where(upper, fx + fy - 1.0, 1.0 - fx - fy)
    wB = np.where(upper, 1.0 - fx, fx)
    wC = np.where(upper, 1.0 - fy, fy)
    nbr = np.stack([A, B, C, A], -1)
    wts = np.clip(np.stack([wA, wB, wC, np.zeros_like(wA)], -1), 0.0, 1.0)
    return nbr, wts


def interpolate(buffers, lat: Lattice, prim_index, prim_uv, active=True):
    """The lattice's node buffers (list of Floats) blended at hits (Dr.Jit; the same
    rule as :func:`weights`)."""
    import mitsuba as mi
    import drjit as dr
    from .visibility import blend
    lv, off = lat.buffers()
    su = dr.gather(mi.UInt32, lv, prim_index, active)
    base = dr.gather(mi.UInt32, off, prim_index, active)
    s = mi.Float(su)
    b1 = dr.clip(mi.Float(prim_uv.x), 0.0, 1.0)
    b2 = dr.clip(mi.Float(prim_uv.y), 0.0, 1.0)
    x, y = b1 * s, b2 * s
    i0 = dr.clip(dr.floor(x), 0, s - 1)
    j0 = dr.clip(dr.floor(y), 0, s - 1)
    j0 = dr.select(i0 + j0 > s - 1, s - 1 - i0, j0)
    fx, fy = x - i0, y - j0
    upper = fx + fy > 1.0
    ii, jj = mi.UInt32(i0), mi.UInt32(j0)

    def node(i, j):               # row start i(s+1) − i(i−1)/2, written for unsigned i ≥ 0
        return base + i * (su + 1) - (i * (i + 1)) // 2 + i + j
    A = dr.select(upper, node(ii + 1, jj + 1), node(ii, jj))
    B = dr.select(upper, node(ii, jj + 1), node(ii + 1, jj))
    C = dr.select(upper, node(ii + 1, jj), node(ii, jj + 1))
    wA = dr.select(upper, fx + fy - 1.0, 1.0 - fx - fy)
    wB = dr.select(upper, 1.0 - fx, fx)
    wC = dr.select(upper, 1.0 - fy, fy)
    return blend(buffers, (A, B, C), (dr.maximum(wA, 0.0), dr.maximum(wB, 0.0), dr.maximum(wC, 0.0)), active)
