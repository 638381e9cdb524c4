r"""Interreflected transfer: the light that reaches a surface after one or more bounces,
precomputed as a function *linear in the SH lighting* (Sloan et al. 2002), so that a
relit frame still costs one product per shading point.

Nodes
-----
The bounced light is tabulated at *nodes*: the vertices of the meshes whose
visibility is per vertex and the (u, v)-grid nodes of the analytic receivers (the
same points, normals and interpolation as their visibility:
:mod:`mi_shprod.prt.transfer.visibility`). A hit between nodes takes the barycentric
blend of its triangle's three vertices, or the bilinear blend of its four grid nodes.

Bounces (diffuse transfer, one vector per node and colour channel)
------------------------------------------------------------------
With ``y`` the SH basis at the lighting's order n_L and ``n`` the node's normal:

    T_0(x)      = ∫ V(x, ω) max(0, n·ω)/π y(ω) dω                  (direct; channel-free)
    T_{b+1,c}(x) = ∫ (1 − V(x, ω)) max(0, n·ω)/π a_c(h) T_{b,c}(h) dω   (h: the hit toward ω)

so a diffuse receiver of albedo ``a_c(x)`` reflects ``a_c(x) (T_0 + Σ_{b=1}^{B} T_{b,c}) · L_c``
after ``B`` bounces (``max_depth = B + 2`` in ``path``'s counting). The integrals are
one quadrature per node (the :class:`~.visibility.SphereRule` of ``samples``
directions, upper hemisphere cast, one ray each); the hits become a sparse
operator ``W_c`` (``T_{b+1,c} = W_c T_{b,c}``), applied once per bounce.

Glossy receivers (incident radiance, a matrix per node and channel)
-------------------------------------------------------------------
A glossy receiver needs the *incident* bounced radiance, not an irradiance:

    L_ind,c(x, ω) ≈ Σ_{i < n_I²} y_i(ω) (M_c(x) L_c)_i,
    M_c(x)[i, :] = ∫ (1 − V(x, ω)) y_i(ω) a_c(h) Σ_{b=0}^{B−1} T_{b,c}(h) dω

an SH function of its own low order ``n_I`` (indirect light is smooth), shaded beside
the direct product with the generalized product ∫ L_ind ρ at differing orders.

What is approximated (stated, not hidden)
-----------------------------------------
* every sender reflects as a diffuse surface of its *directional albedo*
  ``a_c(h) = ∫ f(ω_h, ω) cos dω`` toward the receiver (:data:`ALBEDO_SAMPLES`
  stratified ``bsdf.sample`` weights at the hit, textures included; exact for
  ``diffuse``); a glossy sender's view-dependent highlight is not carried;
* senders reflect from their front side (the side their normal faces): a hit on
  a surface's back reflects nothing (Mitsuba's one-sided BSDFs do the same);
* a hit on a shape without nodes (render-time visibility, or one that nothing
  occludes) reflects its *unshadowed* direct light ``a_c max(0, n·ω)/π`` once,
  and no higher bounce (exact for a shape that sees nothing else);
* the quadrature of ``samples`` directions per node: structured, not noisy, error
  O(1/√samples) on the step edges of V; the blend between nodes: O(h²).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..common.device import aligned, one_blas_thread
from ..common import spectra as _spectra
from ...sh import eval_sh
from . import brdf as _brdf
from . import instances as _instances
from . import lattice as _lattice
from . import visibility as _vis

MAX_BOUNCES = 32        # all bounces (max_depth = -1): the most added before giving up on the tolerance
ALBEDO_SAMPLES = 16     # stratified BSDF samples per hit estimating a glossy sender's albedo
MAX_INDIRECT_ORDER = 4  # auto n_I looks no further (memory: n_I² x n_L² floats per glossy node and channel)
AUTO_SUBSET = 4096      # glossy nodes that choose an auto n_I


@dataclass(frozen=True)
class NodeShape:
    """A shape whose bounced light is tabulated: its index in the scene's shape list,
    the shape, 'vertex' (mesh vertices), 'uvgrid' (``grid``: N, the (N+1)² nodes of
    its (u, v) grid) or 'lattice' (the nodes of a mesh's refined triangle
    lattice, :mod:`.lattice`) and whether it is a glossy receiver (it needs ``M``)."""
    index: int
    shape: object
    mode: str
    grid: int
    glossy: bool
    lattice: object = None      # mode 'lattice': its :class:`.lattice.Lattice` (``grid``: its node count)
    instanced: object = None    # a shapegroup's mesh: its instances (:class:`.instances.Instanced`)


@dataclass(frozen=True, eq=False)
class IndirectTransfer:
    """The interreflected transfer of a scene (module docstring), lighting independent.

    ``shapes``: the :class:`NodeShape` s; ``offsets``: first node of each;
    ``T``: float32 [C, nodes, n_L²] (Σ_{b>=1} T_b, per channel); ``M``: float32
    [C, glossy nodes, n_I², n_L²] (or None); ``glossy_rows``: per glossy shape index,
    its first row in ``M``; ``bounces``: bounces summed; ``added``: per bounce, the
    largest over channels of ||T_b|| / ||T_0|| (norms area-weighted over the nodes); ``converged``: False when
    all bounces were asked for and :data:`MAX_BOUNCES` ended the sum first."""
    shapes: tuple
    offsets: tuple
    counts: tuple
    n_L: int
    n_I: int
    T: np.ndarray
    M: object
    glossy_rows: dict
    bounces: int
    added: tuple
    converged: bool
    n_I_captured: float = 1.0
    rays: int = 0
    hits: int = 0
    seconds: float = 0.0
    cached: bool = False
    extra: dict = field(default_factory=dict)
    operator: object = None

    @property
    def nodes(self) -> int:
        return int(sum(self.counts))

    def memory_bytes(self) -> int:
        return int(self.T.nbytes + (self.M.nbytes if self.M is not None else 0)
                   + (self.operator.nbytes if self.operator is not None else 0))

    def exact_light(self, scene, lights, eps: float, local=None) -> dict:
        """The bounced light of the lights shaded exactly (a sun, directional lights:
        :class:`~mi_shprod.prt.lighting.direct.DirectLight` s, each as its
        ``node_samples()`` directions; ``local``: the
        irradiance of the point, spot and area lights, a function
        ``(P, N, channels, shadowed) -> [C, len(P)]`` such as
        :func:`mi_shprod.prt.lighting.local.node_irradiance` bound to the lights), per node
        shape index as :meth:`apply` returns it. Their first bounce is exact: at every
        node a shadow ray toward the light (a stratified set of them on an area
        light), ``a_c(h) E_c V max(0, n·d)/π`` at the senders (unshadowed on shapes
        without nodes); the further bounces and the gather go through the kept
        :class:`Operator` (smooth after one bounce). Requires ``keep_operator``."""
        if self.operator is None:
            raise ValueError("exact_light: the transfer was computed without keep_operator")
        with one_blas_thread():
            return self._exact_light(scene, lights, eps, local)

    def _exact_light(self, scene, lights, eps: float, local=None) -> dict:
        op = self.operator
        C = self.T.shape[0]
        Nn = self.nodes
        s0 = np.zeros((C, Nn))
        free_src = np.zeros((C, op.free_recv.size))
        if local is not None:
            s0 += local(op.P, op.N, C, True) / math.pi
            if op.free_recv.size:
                free_src += local(op.free_point, op.free_normal, C, False) / math.pi
        for dl in lights:                       # each light's directions (one, or a lobe's set)
            for d, E in zip(*dl.node_samples()):
                d = np.asarray(d, dtype=np.float64)
                E = np.broadcast_to(np.asarray(E, dtype=np.float64), (C,))
                cos = op.N.astype(np.float64) @ d
                lit = cos > 0
                if lit.any():
                    lit[lit] = ~_shadowed(scene, op.P[lit], op.N[lit], d, eps)
                s0 += E[:, None] * (np.where(lit, cos, 0.0) / math.pi)[None, :]
                fc = np.maximum(op.free_normal.astype(np.float64) @ d, 0.0) / math.pi
                free_src += E[:, None] * fc[None, :]
        out_nodes = np.zeros((C, Nn))
        senders = np.zeros((C, Nn))
        for c in range(C):
            x = s0[c]
            snd = x.copy()
            acc = np.zeros(Nn)
            for b in range(1, self.bounces + 1):
                x = op.bounce(c, x, free_src[c] if b == 1 else None)
                acc += x
                if b < self.bounces:
                    snd += x
            out_nodes[c], senders[c] = acc, snd
        out = {}
        G = None
        if self.M is not None:
            G = op.gather(senders[:, :, None], lambda c, i: free_src[c][i][:, None], self.n_I)[..., 0]
        for s, o, n in zip(self.shapes, self.offsets, self.counts):
            if s.glossy and G is not None:
                r = self.glossy_rows[s.index]
                out[s.index] = G[:, r:r + n].astype(np.float32)
            else:
                out[s.index] = out_nodes[:, o:o + n].astype(np.float32)
        return out

    def of_shape(self, index):
        """The diffuse interreflected transfer of the node shape with scene index
        ``index``: float32 [C, nodes, n_L²], or None when it has no nodes."""
        for s, o, n in zip(self.shapes, self.offsets, self.counts):
            if s.index == index:
                return self.T[:, o:o + n]
        return None

    def apply(self, light) -> dict:
        """Per node shape index: its bounced light under ``light`` [C, n_L²]: for a
        diffuse receiver ``E`` float32 [C, nodes] (``T_c · L_c``, the reflected
        radiance is ``a_c · E_c``); for a glossy one ``L_ind`` float32
        [C, nodes, n_I²] (``M_c L_c``)."""
        with one_blas_thread():
            return self._apply(light)

    def _apply(self, light) -> dict:
        L = np.asarray(light, dtype=np.float32)
        C = self.T.shape[0]
        k = self.n_L * self.n_L
        Lk = np.zeros((L.shape[0], k), np.float32)
        m = min(k, L.shape[1])
        Lk[:, :m] = L[:, :m]
        out = {}
        for s, o, n in zip(self.shapes, self.offsets, self.counts):
            if s.glossy and self.M is not None:
                r = self.glossy_rows[s.index]
                out[s.index] = np.stack([self.M[c, r:r + n] @ Lk[min(c, Lk.shape[0] - 1)] for c in range(C)])
            else:
                out[s.index] = np.stack([self.T[c, o:o + n] @ Lk[min(c, Lk.shape[0] - 1)] for c in range(C)])
        return out


@dataclass(frozen=True, eq=False)
class Operator:
    """The gathered hits as operators, the one implementation of a bounce and of the
    glossy gather, for the transfer's matrices (precompute) and for the exact lights'
    vectors (every frame whose lights changed):

    * ``W[c]`` (CSR [nodes, nodes], :func:`_operators`): a bounce off the senders with
      nodes, ``W_c[r, s] = Σ_h a_h a_c(h) wts_hs`` (a = w cos/π);
    * the hits on shapes without nodes (``free_*``: receiving node, a, albedo [H, C],
      shading normal and point), which reflect their source once;
    * the hits of glossy receivers (``g_*``: glossy row, sorted; direction index into
      ``dirs`` and rule weight w; sender nodes and weights; albedo; index into the
      free hits or −1), which the gather sums per receiver;
    * the nodes' points ``P`` and normals ``N`` (the exact lights' shadow rays)."""
    P: np.ndarray
    N: np.ndarray
    dirs: np.ndarray
    nodes: int
    glossy_rows: int
    W_indptr: np.ndarray
    W_indices: np.ndarray
    W_data: np.ndarray          # [C, nnz]
    free_recv: np.ndarray
    free_a: np.ndarray
    free_albedo: np.ndarray
    free_normal: np.ndarray
    free_point: np.ndarray
    g_row: np.ndarray
    g_dir: np.ndarray
    g_w: np.ndarray
    g_nbr: np.ndarray
    g_wts: np.ndarray
    g_albedo: np.ndarray
    g_free: np.ndarray

    ARRAYS = ("P", "N", "dirs", "W_indptr", "W_indices", "W_data", "free_recv", "free_a", "free_albedo",
              "free_normal", "free_point", "g_row", "g_dir", "g_w", "g_nbr", "g_wts", "g_albedo", "g_free")

    @property
    def nbytes(self) -> int:
        return int(sum(getattr(self, k).nbytes for k in self.ARRAYS))

    def to_arrays(self) -> dict:
        """Its arrays (for the disk cache), :meth:`from_arrays` reads them back."""
        return {**{k: getattr(self, k) for k in self.ARRAYS},
                "sizes": np.array([self.nodes, self.glossy_rows], np.int64)}

    @classmethod
    def from_arrays(cls, arrays: dict):
        nodes, rows = (int(x) for x in arrays["sizes"])
        return cls(nodes=nodes, glossy_rows=rows, **{k: arrays[k] for k in cls.ARRAYS})

    def bounce(self, c, x, free_src=None):
        """One bounce for channel c of the senders' radiance-per-albedo ``x`` ([nodes]
        or [nodes, k]); ``free_src`` ([free hits] or [free hits, k]): the hits without
        nodes reflect it too (a first bounce)."""
        import scipy.sparse as sp
        W = sp.csr_matrix((self.W_data[c], self.W_indices, self.W_indptr), shape=(self.nodes, self.nodes))
        out = W @ x
        if free_src is not None and self.free_recv.size:
            R = sp.csr_matrix((self.free_a * self.free_albedo[:, c], (self.free_recv, np.arange(self.free_recv.size))),
                              shape=(self.nodes, self.free_recv.size))
            out = out + R @ free_src
        return out

    def gather(self, senders, free_value, order, rows_of=None):
        """The glossy receivers' incident SH: float32 [C, len(rows_of), order², k] of the
        senders' radiance-per-albedo ``senders`` [C, nodes, k] (``free_value(c, i)``:
        the source [len(i), k] of the hits without nodes ``i``); ``rows_of``: sorted
        glossy rows (default all). The outer products w_h y(ω_h) ⊗ a_c(h) T(h) of the
        hits, summed per receiver, in pieces of hits (bounded memory)."""
        import scipy.sparse as sp
        C, k = senders.shape[0], senders.shape[2]
        rows_of = np.arange(self.glossy_rows) if rows_of is None else np.asarray(rows_of)
        o2 = order * order
        out = np.zeros((C, rows_of.size, o2, k), np.float32)
        remap = np.full(self.glossy_rows, -1, np.int64)
        remap[rows_of] = np.arange(rows_of.size)
        s = np.nonzero(remap[self.g_row] >= 0)[0] if self.g_row.size else np.zeros(0, np.int64)
        if not s.size:
            return out
        rr_all = remap[self.g_row[s]]                       # sorted: hits come by receiver
        Yw = eval_sh(order, self.dirs)                       # [S, order²]
        piece = 1 << 18
        for h0 in range(0, s.size, piece):
            sp_ = s[h0:h0 + piece]
            rr = rr_all[h0:h0 + piece]
            r0, r1 = int(rr[0]), int(rr[-1]) + 1
            y = Yw[self.g_dir[sp_]] * self.g_w[sp_][:, None]               # [h, order²]
            # Q[(r, i), h] = w_h y_i(ω_h): M_c[r, i, :] = Σ_h Q[(r, i), h] a_c(h) T(h)
            Q = sp.csr_matrix((y.ravel(), (np.repeat(rr - r0, o2) * o2 + np.tile(np.arange(o2), sp_.size),
                                           np.repeat(np.arange(sp_.size), o2))), shape=((r1 - r0) * o2, sp_.size))
            # the blend of each hit's sender nodes (0 on hits without nodes: weights 0)
            blend = sp.csr_matrix((self.g_wts[sp_].ravel(), (np.repeat(np.arange(sp_.size), 4),
                                                             self.g_nbr[sp_].ravel())), shape=(sp_.size, self.nodes))
            fr = self.g_free[sp_]
            for c in range(C):
                Bh = blend @ senders[c]                                     # [h, k]
                if (fr >= 0).any():
                    Bh[fr >= 0] = free_value(c, fr[fr >= 0])
                Bh *= self.g_albedo[sp_, c][:, None]
                out[c, r0:r1] += (Q @ Bh).reshape(r1 - r0, o2, k)
        return out


def _node_areas(node_shapes, pts):
    """The surface area each node stands for: a third of its adjacent triangles'
    areas (mesh vertices), the shape's area over its (N+1)² nodes (grid nodes)."""
    out = []
    for ns, (P, _, F) in zip(node_shapes, pts):
        if F is not None and F.size:
            A = 0.5 * np.linalg.norm(np.cross(P[F[:, 1]] - P[F[:, 0]], P[F[:, 2]] - P[F[:, 0]]), axis=1)
            a = np.zeros(P.shape[0])
            for j in range(3):
                np.add.at(a, F[:, j], A / 3.0)
            out.append(a)
        else:
            total = float(np.asarray(ns.shape.surface_area()).reshape(-1)[0])
            out.append(np.full(P.shape[0], total / max(P.shape[0], 1)))
    return np.concatenate(out) if out else np.zeros(0)


def _operator(cat, P, Nn, dirs, gmask, C) -> Operator:
    """The :class:`Operator` of the gathered hits ``cat`` (sorted by receiver)."""
    noded = cat["shape"] >= 0
    free = ~noded
    W = _operators(cat, noded, P.shape[0], C)
    gsel = np.nonzero(gmask[cat["recv"]])[0]
    free_index = np.cumsum(free) - 1                          # hit -> its index among the free hits
    gnode = np.cumsum(gmask) - 1                              # node -> its glossy row
    return Operator(
        P=P.astype(np.float32), N=Nn.astype(np.float32), dirs=dirs, nodes=int(P.shape[0]),
        glossy_rows=int(gmask.sum()), W_indptr=W[0].indptr, W_indices=W[0].indices,
        W_data=np.stack([w.data for w in W]) if W else np.zeros((C, 0)),
        free_recv=cat["recv"][free], free_a=cat["a"][free], free_albedo=cat["albedo"][free],
        free_normal=cat["normal"], free_point=cat["point"], g_row=gnode[cat["recv"][gsel]].astype(np.int32), g_dir=cat["dir"][gsel],
        g_w=cat["w"][gsel], g_nbr=cat["nbr"][gsel], g_wts=cat["wts"][gsel], g_albedo=cat["albedo"][gsel],
        g_free=np.where(free[gsel], free_index[gsel], -1).astype(np.int64))


def _operators(cat, noded, nodes, C, block: int = 1 << 21):
    """The bounce operators W_c (CSR, [nodes, nodes]): W_c[r, s] = Σ_h a_h a_c(h) wts_hs
    over the hits h of receiver r on sender node s. One sparsity pattern for every
    channel (hits sharing (r, s) merged once), a data array per channel; built in
    blocks of ``block`` hits (hits come sorted by receiver), so the temporaries stay
    bounded whatever the scene's size."""
    import scipy.sparse as sp
    hits = np.nonzero(noded)[0]
    counts = np.zeros(nodes, np.int64)
    indices, data = [], [[] for _ in range(C)]
    for h0 in range(0, hits.size, block):
        h = hits[h0:h0 + block]
        w = cat["wts"][h]
        keep = (w > 0).ravel()
        recv = cat["recv"][h].astype(np.int64)
        r0 = int(recv[0])
        rows = np.repeat(recv - r0, 4)[keep]
        cols = cat["nbr"][h].astype(np.int64).ravel()[keep]
        key, inv = np.unique(rows * nodes + cols, return_inverse=True)
        indices.append((key % nodes).astype(np.int32))
        np.add.at(counts, key // nodes + r0, 1)
        base = (cat["a"][h][:, None] * w).ravel()[keep].astype(np.float64)
        for c in range(C):
            alb = np.repeat(cat["albedo"][h][:, c].astype(np.float64), 4)[keep]
            data[c].append(np.bincount(inv, weights=base * alb, minlength=key.size))
    # a receiver whose hits straddle two blocks appears in both, in order: the rows stay
    # sorted and its column indices may repeat, which CSR products add up
    indptr = np.concatenate([[0], np.cumsum(counts)])
    idx = np.concatenate(indices) if indices else np.zeros(0, np.int32)
    return [sp.csr_matrix((np.concatenate(d) if d else np.zeros(0), idx, indptr), shape=(nodes, nodes))
            for d in data]


def _shadowed(scene, P, Nn, d, eps):
    """Whether rays from the points ``P`` (offset along ``Nn`` by
    :func:`~mi_shprod.prt.transfer.visibility.ray_offsets`) toward ``d`` hit anything."""
    import mitsuba as mi
    import drjit as dr
    o = P.astype(np.float64) + Nn.astype(np.float64) * _vis.ray_offsets(P, eps)[:, None]
    ray = mi.Ray3f(mi.Point3f(*(aligned(o[:, j]) for j in range(3))),
                   dr.zeros(mi.Vector3f, o.shape[0]) + mi.Vector3f(*(float(x) for x in d)))
    hit = scene.ray_test(ray)
    dr.eval(hit)
    return np.asarray(hit, dtype=bool).reshape(-1)


def node_points(ns: NodeShape):
    """Positions, unit normals [N, 3] and faces ([F, 3] or None) of a node shape, as
    its visibility uses them (a lattice: its own nodes, :func:`.lattice.points`)."""
    if ns.mode == "vertex":
        return _instances.vertices_of(ns.shape, ns.instanced)
    if ns.mode == "lattice":
        P, Nn = _lattice.points(ns.shape, ns.lattice)
        return P, Nn, None
    P, Nn = _vis.uv_grid_points(ns.shape, ns.grid)
    return P, Nn, None


def _hits(scene, node_shapes, faces, offsets, P, Nn, dirs, eps, channels, albedo_samples):
    """Cast the rays (node, direction) with n·ω > 0 and read back, per ray: node,
    direction index, whether it escaped, and for hits: the node-shape index (−1: a
    shape without nodes), up to 4 sender nodes and weights, the hit's shading normal
    and the sender's albedo per channel (0 from a surface's back)."""
    import mitsuba as mi
    import drjit as dr
    cos = Nn @ dirs.T                              # [B, S]
    b_idx, k_idx = np.nonzero(cos > 0)
    R = b_idx.size
    if R == 0:
        return None
    o = P[b_idx] + Nn[b_idx] * _vis.ray_offsets(P, eps)[b_idx, None]
    d = dirs[k_idx]
    ray = mi.Ray3f(mi.Point3f(*(aligned(o[:, j]) for j in range(3))),
                   mi.Vector3f(*(aligned(d[:, j]) for j in range(3))))
    pi = scene.ray_intersect_preliminary(ray, coherent=False)
    si = pi.compute_surface_interaction(ray, mi.RayFlags.All)
    valid = si.is_valid()
    sid = dr.full(mi.Int32, -1, R)
    for i, ns in enumerate(node_shapes):
        sid = dr.select(valid & (si.shape == mi.ShapePtr(ns.shape)), i, sid)
    front = valid & (mi.Frame3f.cos_theta(si.wi) > 0)
    bsdf = si.bsdf(ray)
    ctx = mi.BSDFContext()
    K = max(1, int(albedo_samples))
    g = int(math.ceil(math.sqrt(K)))
    acc = dr.zeros(mi.Spectrum, R)
    for k in range(K):
        s2 = mi.Point2f(((k % g) + 0.5) / g, ((k // g) % g + 0.5) / g)
        _, w = bsdf.sample(ctx, si, mi.Float((k + 0.5) / K), s2, front)
        acc += dr.select(front, w, 0.0)
    albedo = acc / K
    n = si.sh_frame.n
    prim_j = _instances.hit_prims(node_shapes, si, pi.prim_index, valid)     # instanced: its instance's rows
    dr.eval(valid, sid, albedo, n, si.p, pi.prim_uv, prim_j, si.uv)
    hit = np.asarray(valid, dtype=bool)
    out = {"node": b_idx, "dir": k_idx, "cos": cos[b_idx, k_idx], "hit": hit}
    h = np.nonzero(hit)[0]
    A = np.asarray(albedo, dtype=np.float32)
    A = A.reshape(1, -1) if A.ndim == 1 else A
    A = np.broadcast_to(A, (max(channels, A.shape[0]), R))[:channels] if A.shape[0] == 1 else A[:channels]
    out["albedo"] = np.ascontiguousarray(A[:, h].T)          # [H, C]
    sh = np.asarray(sid, dtype=np.int64)[h]
    out["shape"] = sh
    free = h[sh < 0]                                      # hits on shapes without nodes: their normal
    out["normal"] = np.stack([np.asarray(n[j])[free] for j in range(3)], -1).astype(np.float32)
    out["point"] = np.stack([np.asarray(si.p[j])[free] for j in range(3)], -1).astype(np.float32)
    prim = np.asarray(prim_j, dtype=np.int64)[h]
    b1 = np.asarray(pi.prim_uv.x, dtype=np.float64)[h]
    b2 = np.asarray(pi.prim_uv.y, dtype=np.float64)[h]
    uu = np.asarray(si.uv.x, dtype=np.float64)[h]
    vv = np.asarray(si.uv.y, dtype=np.float64)[h]
    nbr = np.zeros((h.size, 4), np.int64)
    wts = np.zeros((h.size, 4), np.float64)
    for i, ns in enumerate(node_shapes):
        m = sh == i
        if not m.any():
            continue
        off = offsets[i]
        if ns.mode == "lattice":
            nb, ww = _lattice.weights(prim[m], b1[m], b2[m], ns.lattice)
            nbr[m], wts[m] = nb + off, ww
        elif ns.mode == "vertex":
            f = faces[i][prim[m]]
            nbr[m, :3] = f + off
            wts[m, 0], wts[m, 1], wts[m, 2] = 1.0 - b1[m] - b2[m], b1[m], b2[m]
            nbr[m, 3] = nbr[m, 0]
        else:
            N = ns.grid
            x = np.clip(uu[m], 0, 1) * N
            y = np.clip(vv[m], 0, 1) * N
            i0 = np.minimum(np.floor(x).astype(np.int64), N - 1)
            j0 = np.minimum(np.floor(y).astype(np.int64), N - 1)
            wx, wy = x - i0, y - j0
            r00 = i0 * (N + 1) + j0 + off
            nbr[m] = np.stack([r00, r00 + 1, r00 + N + 1, r00 + N + 2], -1)
            wts[m] = np.stack([(1 - wx) * (1 - wy), (1 - wx) * wy, wx * (1 - wy), wx * wy], -1)
    out["nbr"], out["wts"] = nbr.astype(np.int32), np.clip(wts, 0.0, 1.0).astype(np.float32)
    return out


def precompute(scene, node_shapes, n_L: int, channels: int, samples: int, eps: float,
               bounces: int | None, tolerance: float, n_I=None, n_I_cap: int = MAX_INDIRECT_ORDER,
               albedo_samples: int = ALBEDO_SAMPLES, batch_rays: int = 1 << 21, progress=None,
               keep_operator: bool = False, keep_direct: bool = False):
    """The :class:`IndirectTransfer` of ``node_shapes`` (:class:`NodeShape`) in ``scene``.

    ``bounces``: the number of bounces B (>= 1), or None for all: bounces are added
    until two in a row together add less than ``tolerance`` (``added``: per bounce
    ||T_b|| / ||T_0||, the norms area-weighted over the nodes, the largest over
    channels; those bounces included) or :data:`MAX_BOUNCES`. ``n_I``: the glossy receivers' order (None: auto, the
    smallest capturing ``1 − tolerance`` of the energy of M over a subset of glossy
    nodes, at most ``n_I_cap``). ``samples``: directions of the full-sphere rule
    (half of them cast per node, those above its horizon). ``keep_operator``: keep
    the :class:`Operator` (the exact lights' bounces, :meth:`IndirectTransfer.exact_light`);
    ``keep_direct``: keep T_0 in ``extra`` (for tests)."""
    t0 = time.perf_counter()
    rule = _vis.SphereRule(1, samples)
    dirs, wdir = rule.dirs, rule.weights
    k = n_L * n_L
    Y = eval_sh(n_L, dirs)                                          # [S, n_L²]
    pts = [node_points(ns) for ns in node_shapes]
    P = np.concatenate([p[0] for p in pts]) if pts else np.zeros((0, 3))
    Nn = np.concatenate([p[1] for p in pts]) if pts else np.zeros((0, 3))
    faces = [p[2] for p in pts]
    counts = tuple(int(p[0].shape[0]) for p in pts)
    offsets = tuple(int(x) for x in np.concatenate([[0], np.cumsum(counts)])[:-1]) if pts else ()
    Nnodes = P.shape[0]
    glossy_idx = [i for i, ns in enumerate(node_shapes) if ns.glossy]
    gmask = np.zeros(Nnodes, bool)
    for i in glossy_idx:
        gmask[offsets[i]:offsets[i] + counts[i]] = True
    T0 = np.zeros((Nnodes, k), np.float64)
    chunks = []
    step = max(1, batch_rays // max(1, rule.size // 2))
    bar = progress(total=Nnodes, desc="interreflection", unit="node", leave=False) \
        if progress is not None and Nnodes > step else None
    rays = 0
    for s0 in range(0, Nnodes, step):
        sl = slice(s0, min(Nnodes, s0 + step))
        h = _hits(scene, node_shapes, faces, offsets, P[sl], Nn[sl], dirs, eps, channels, albedo_samples)
        if bar is not None:
            bar.update(sl.stop - sl.start)
        if h is None:
            continue
        rays += h["node"].size
        a = wdir[h["dir"]] * h["cos"] / math.pi                     # w_k cos/π per ray
        esc = ~h["hit"]
        E = np.zeros((sl.stop - sl.start, rule.size))
        E[h["node"][esc], h["dir"][esc]] = a[esc]
        T0[sl] = E @ Y
        hm = h["hit"]
        chunks.append({"recv": (h["node"][hm] + s0).astype(np.int32), "dir": h["dir"][hm].astype(np.int32),
                       "a": a[hm].astype(np.float32), "w": wdir[h["dir"][hm]].astype(np.float32),
                       "shape": h["shape"].astype(np.int16), "nbr": h["nbr"], "wts": h["wts"],
                       "albedo": h["albedo"], "normal": h["normal"], "point": h["point"]})
    if bar is not None:
        bar.close()
    cat = {key: np.concatenate([c[key] for c in chunks]) if chunks else None for key in
           ("recv", "dir", "a", "w", "shape", "nbr", "wts", "albedo", "normal", "point")}
    del chunks                                   # the hits live once from here on
    H = 0 if cat["recv"] is None else int(cat["recv"].size)
    C = channels
    area = _node_areas(node_shapes, pts)
    T_ind = np.zeros((C, Nnodes, k), np.float32)
    senders = np.zeros((C, Nnodes, k), np.float32) if glossy_idx else None   # Σ_{b<B} T_b (glossy input)
    Tu = None
    op = _operator(cat, P, Nn, dirs, gmask, C) if H else None
    if op is not None and op.free_recv.size:                  # unshadowed senders without nodes
        Tu = _brdf.diffuse_lobe(n_L, op.free_normal.astype(np.float64))
    del cat                                                   # the operator holds what is needed

    def size(T):                                                    # area-weighted norm
        return float(np.sqrt(np.sum(area[:, None] * T * T)))
    norm0 = max(size(T0), 1e-30)
    added, converged = [], True
    Tb = [T0] * C
    acc = np.zeros((C, Nnodes, k))
    snd = np.repeat(T0[None], C, 0) if glossy_idx else None
    b = 0
    while H:
        b += 1
        Tb = [op.bounce(c, Tb[c], Tu if b == 1 else None) for c in range(C)]
        for c in range(C):
            acc[c] += Tb[c]
        added.append(max(size(t) for t in Tb) / norm0)
        if bounces is not None and b >= bounces:
            break
        # all bounces: stop once two bounces in a row together add less than tolerance
        # (light handed back and forth between two surfaces alternates in size)
        if bounces is None and (added[-1] + (added[-2] if b > 1 else 0.0) < tolerance or b >= MAX_BOUNCES):
            converged = added[-1] + (added[-2] if b > 1 else 0.0) < tolerance
            break
        if snd is not None:
            for c in range(C):
                snd[c] += Tb[c]
    T_ind[:] = acc
    if senders is not None:
        senders[:] = snd
    del acc, snd, Tb
    added = tuple(added)
    B = bounces if bounces is not None else b
    # glossy receivers: their incident bounced radiance, M_c at order n_I
    M, grows, captured, nI = None, {}, 1.0, int(n_I or 1)
    if glossy_idx:
        row = 0
        for i in glossy_idx:
            grows[node_shapes[i].index] = row
            row += counts[i]
        nG = int(gmask.sum())

        def incident(order, rows_of):
            """M [C, len(rows_of), order², k] of the glossy rows ``rows_of``."""
            if op is None:
                return np.zeros((C, len(rows_of), order * order, k), np.float32)
            return op.gather(senders, lambda c, i: Tu[i], order, rows_of)
        if n_I is None:
            sub = np.unique(np.linspace(0, nG - 1, min(nG, AUTO_SUBSET)).astype(np.int64))
            Ms = incident(n_I_cap, sub)
            bands = np.zeros(n_I_cap)
            for l in range(n_I_cap):
                bands[l] = float((Ms[:, :, l * l:(l + 1) * (l + 1), :].astype(np.float64) ** 2).sum())
            nI, captured, _ = _spectra.order_from_spectrum(bands, bands.sum(), tolerance, n_I_cap)
        nI = max(1, min(int(nI), int(n_I_cap)))
        M = incident(nI, np.arange(nG))
    if not keep_operator:
        op = None
    return IndirectTransfer(
        operator=op,
        shapes=tuple(node_shapes), offsets=offsets, counts=counts, n_L=n_L, n_I=nI if glossy_idx else 0,
        T=T_ind, M=M, glossy_rows=grows, bounces=int(B), added=added, converged=converged,
        n_I_captured=float(captured), rays=int(rays), hits=H, seconds=time.perf_counter() - t0,
        extra={"T0": T0.astype(np.float32)} if keep_direct else {})
