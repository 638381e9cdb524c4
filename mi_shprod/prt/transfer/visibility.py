r"""Binary visibility of the environment in world SH: per mesh vertex, or per shading point.

Definition
----------
``V(x, ω) = 1`` where a ray from ``x`` toward ``ω`` escapes the scene, ``0`` where it
hits any shape (the shape itself included). ``n`` is the normal Mitsuba *shades*
with: the vertex normal (per vertex), the shading normal ``si.sh_frame.n`` (at
shading points), both with ``flip_normals`` applied; never the face winding's
geometric normal, which may point the other way.

* one-sided (default): directions *below* the horizon of ``n`` (``n·ω <= 0``)
  are set to ``1``. Every use of V multiplies it with ``ρ ∝ max(0, n·ω)``,
  which vanishes there, so this choice does not change the integrand; it makes
  V of an unoccluded convex shape exactly 1 (``v = (2√π, 0, 0, ...)``, order 1)
  instead of a hemisphere step.
* ``two_sided=True`` (two-sided BSDFs, shaded on both sides): V is cast over
  the whole sphere, each direction from the side it leaves (origin
  ``p + n·e`` for ``n·ω > 0``, ``p − n·e`` for ``n·ω < 0``, ``e`` the offset of
  :func:`ray_offsets`). One vector serves both sides: the front side's ρ
  vanishes below the horizon, the back side's (normal ``−n``) above it.

Quadrature (stated, since V is not band-limited)
------------------------------------------------
Gauss–Legendre in ``cos θ`` (``N_θ`` nodes) × uniform φ (``N_φ = 2 N_θ`` nodes,
offset by half a step) over the full sphere in world space, with
``N_θ = max(n, ⌈√(S/2)⌉)`` for ``S = visibility_samples``. The rule integrates
spherical polynomials of degree ``<= 2N_θ - 1`` exactly, so the discrete
projection of any band-limited V of order ``<= N_θ`` is exact and the order-n
basis is exactly orthonormal on it (``N_θ >= n``). Binary V is not band-limited:
its projection error is that of the rule on a step function (``O(1/N_θ)``).
Coefficients are ``v = 2√π e_0 − Σ_k w_k O_k y(ω_k)`` with ``O = 1 - V`` the
occluded indicator, so points whose rays all escape get exactly ``2√π e_0``.

Ray casting: a batch of vertices × all directions is cast as *one* wavefront
(``scene.ray_test`` on ``B·S`` lanes, one kernel, evaluated once), the hit mask is
read back and projected with one float32 matrix product on the host (no
per-coefficient re-tracing). Origins are offset along the normal by a distance
set by ``eps`` (:func:`ray_offsets`): by default (``eps <= 0``) *relative* to the
origin's own magnitude, ``EPS_REL · (1 + max_i |p_i|)`` with ``EPS_REL = 1e-4``,
the form of Mitsuba's ``spawn_ray`` bound (``math::RayEpsilon · (1 + max_i |p_i|)``,
RayEpsilon = 1500 float32 epsilons ≈ 8.9e-5): it covers float32 rounding of the
origin and does not depend on the scene's extent (a tiny shape added far away
changes no offset); ``eps > 0`` is an absolute distance (the ``ray_offset``
property). At render time (``shading_point_visibility``) rays start at
``si.spawn_ray(ω)`` instead, as Mitsuba's own shadow rays do (offset along the
geometric normal, to ω's side).

Where V lives
-------------
* meshes: per vertex (``precompute_vertices``), stored as one Dr.Jit Float per
  coefficient (length = vertex count), interpolated at hits with the face's
  vertex indices (``si.prim_index``) and the hit's barycentrics
  (``PreliminaryIntersection.prim_uv``; ``si.uv`` holds texture coordinates),
  not ``Mesh.eval_attribute_x`` (which returns 0 for sizes other than 1 and 3 in
  Mitsuba 3.9.1);
* shapes without useful vertices (Mitsuba's analytic ``sphere``, ``cylinder``,
  ``disk``, curves, SDF grids and ellipsoids, and the 4- and 24-vertex built-in
  ``rectangle`` and ``cube`` meshes: ``PIXEL_CLASSES``, by ``shape.class_name()``;
  plus any shape the ``pixel_visibility`` property names): at the shading
  points at render time (``shading_point_visibility``), one symbolic loop over
  the directions. Slower; the summary says so.
"""
from __future__ import annotations

import math

import numpy as np

from ...geometry import vertex_normals
from ...quadrature import sphere_rule
from ..common.device import aligned, one_blas_thread
from ...sh import SQRT4PI, eval_sh

# Mitsuba shapes (``shape.class_name()``) whose visibility is computed at the shading
# points: analytic shapes and the few-vertex built-in meshes (rectangle: 4, cube: 24).
PIXEL_CLASSES = {"Sphere", "Cylinder", "Disk", "Rectangle", "Cube", "BSplineCurve",
                 "LinearCurve", "SDFGrid", "Ellipsoids", "EllipsoidsMesh"}


def shape_class(shape) -> str:
    """Mitsuba's class name of a shape (``shape.class_name()``: 'Sphere', 'PLYMesh',
    'OBJMesh', 'SerializedMesh', 'Mesh', 'Rectangle', 'Cube', 'Disk', 'Cylinder',
    'BSplineCurve', ...), not a parse of ``str(shape)`` (which says 'BSpline' for
    the B-spline curve and is free text)."""
    return str(shape.class_name())


def uses_vertices(shape) -> bool:
    """True for meshes whose visibility is precomputed per vertex."""
    return bool(shape.is_mesh()) and shape_class(shape) not in PIXEL_CLASSES


class SphereRule:
    """The visibility rule for order n and ``samples`` directions (module docstring,
    "Quadrature"): :func:`mi_shprod.quadrature.sphere_rule` with ``N_θ`` nodes in
    cos θ × ``N_φ = 2 N_θ`` azimuths offset by half a step, as ``dirs`` [S, 3] and
    ``weights`` [S]."""

    def __init__(self, n: int, samples: int):
        self.n = int(n)
        self.n_theta = max(self.n, int(math.ceil(math.sqrt(max(1, samples) / 2.0))))
        self.n_phi = 2 * self.n_theta
        self.dirs, self.weights = sphere_rule(self.n_theta, self.n_phi, phi_offset=0.5)

    @property
    def size(self) -> int:
        return self.dirs.shape[0]

    def weighted_basis(self, n: int | None = None) -> np.ndarray:
        """w_k y_i(ω_k): float32 [S, n²] (read-only; kept per rule and order up to
        :data:`BASIS_CACHE_BYTES`, so that a per-frame projection, e.g. a moved
        shape's static-shadow lattice, does not evaluate it again)."""
        n = self.n if n is None else n
        key = (self.n_theta, self.n_phi, n)
        hit = _BASIS.get(key)
        if hit is not None:
            return hit
        Yw = (eval_sh(n, self.dirs) * self.weights[:, None]).astype(np.float32)
        if Yw.nbytes <= BASIS_CACHE_BYTES:
            Yw.setflags(write=False)
            if len(_BASIS) >= 8:
                _BASIS.pop(next(iter(_BASIS)))
            _BASIS[key] = Yw
        return Yw


BASIS_CACHE_BYTES = 16 << 20     # the largest weighted basis kept (8 at most)
_BASIS = {}
SMALL_PRODUCT = 1 << 27          # multiply-adds below which a projection's product runs on one BLAS thread


def sub_scene(shapes):
    """A Mitsuba scene holding only ``shapes`` (the same objects), for casting rays."""
    import mitsuba as mi
    d = {"type": "scene"}
    ids = [s.id() for s in shapes]
    for i, s in enumerate(shapes):
        d[f"mi_shprod_occluder_{i}"] = s
    scene = mi.load_dict(d, optimize=False)
    for s, sid in zip(shapes, ids):     # load_dict names objects after their keys: undo it
        s.set_id(sid)
    return scene


# analytic shapes whose render-time visibility can be tabulated on their own (u, v)
# parametrization (``analytic_grid``): Mitsuba's si.uv of a hit is that parametrization
UV_GRID_CLASSES = {"Rectangle", "Sphere", "Disk", "Cylinder"}


def uv_grid_points(shape, N: int):
    """Positions and shading normals [(N+1)², 3] of an analytic shape at the nodes
    ``(i/N, j/N)`` of its (u, v) parametrization (``shape.eval_parameterization``), row
    ``i·(N+1) + j``. The normals are those camera hits shade with: checked against a
    ray hit at the centre node (``eval_parameterization`` ignores ``flip_normals``).
    ``(None, None)`` where the parametrization cannot be evaluated at every node (the
    shape then casts at render time)."""
    import mitsuba as mi
    import drjit as dr
    # nodes evaluated a hair inside the domain: Mitsuba 3.9's cylinder fails on its rim
    t = np.clip(np.arange(N + 1, dtype=np.float64) / N, 1e-4, 1 - 1e-4)
    U, Vv = np.meshgrid(t, t, indexing="ij")
    uv = mi.Point2f(aligned(U.ravel()), aligned(Vv.ravel()))
    si = shape.eval_parameterization(uv, mi.RayFlags.All)
    M = (N + 1) ** 2

    def col(x):              # literal (width-1) components broadcast to the node count
        return np.broadcast_to(np.asarray(x, dtype=np.float64).reshape(-1), (M,))
    P = np.stack([col(si.p[j]) for j in range(3)], -1)
    Nn = np.stack([col(si.sh_frame.n[j]) for j in range(3)], -1)
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(Nn))):
        return None, None                  # the shape's parametrization fails somewhere
    Nn = Nn / np.maximum(np.linalg.norm(Nn, axis=1, keepdims=True), 1e-30)
    c = ((N // 2) * (N + 1) + N // 2)
    probe = sub_scene([shape])
    ext = float(np.linalg.norm(np.ptp(P, axis=0))) or 1.0
    o = P[c] + Nn[c] * 1e-2 * ext
    hit = probe.ray_intersect(mi.Ray3f(mi.Point3f(*(float(x) for x in o)),
                                       mi.Vector3f(*(float(-x) for x in Nn[c]))))
    if bool(np.asarray(hit.is_valid())[0]):
        n_hit = np.array([float(np.asarray(hit.sh_frame.n[j])[0]) for j in range(3)])
        if float(n_hit @ Nn[c]) < 0:
            Nn = -Nn
    dr.eval()
    return P, Nn


def interpolate_uv(buffers, N: int, uv, active=True):
    """Bilinear interpolation of (u, v)-grid coefficient buffers at hits' ``si.uv``."""
    import mitsuba as mi
    import drjit as dr
    x = dr.clip(mi.Float(uv.x), 0.0, 1.0) * N
    y = dr.clip(mi.Float(uv.y), 0.0, 1.0) * N
    i0 = dr.minimum(mi.UInt32(dr.floor(x)), N - 1)
    j0 = dr.minimum(mi.UInt32(dr.floor(y)), N - 1)
    wx, wy = x - mi.Float(i0), y - mi.Float(j0)
    r00 = i0 * (N + 1) + j0
    idx = (r00, r00 + 1, r00 + (N + 1), r00 + (N + 2))
    w = ((1 - wx) * (1 - wy), (1 - wx) * wy, wx * (1 - wy), wx * wy)
    return blend(buffers, idx, w, active)


def blend(buffers, rows, weights, active=True):
    """``Σ_k weights[k] · buf[rows[k]]`` for every buffer (list of Floats): the one
    weighted gather of the (u, v)-grid, lattice and field interpolations."""
    import mitsuba as mi
    import drjit as dr
    out = []
    for buf in buffers:
        acc = weights[0] * dr.gather(mi.Float, buf, rows[0], active)
        for r, w in zip(rows[1:], weights[1:]):
            acc = dr.fma(w, dr.gather(mi.Float, buf, r, active), acc)
        out.append(acc)
    return out


# the default ray-origin offset, relative to the origin's magnitude (``ray_offsets``)
EPS_REL = 1e-4


def default_eps(scene=None) -> float:
    """The default ``eps`` of the casts: ``-EPS_REL``, i.e. the relative offset
    ``EPS_REL · (1 + max_i |p_i|)`` at each origin (:func:`ray_offsets`). ``scene`` is
    not used: the offset must not depend on the scene's extent (it was 1e-4 of the
    bounding-box diagonal once, which a tiny shape far away made arbitrarily large).
    The value is a plain float, so it keys the disk caches as before."""
    return -EPS_REL


def ray_offsets(P, eps) -> np.ndarray:
    """The ray-origin offsets (float64 [B]) along the normal at the points ``P`` [B, 3].

    ``eps > 0``: that absolute distance at every point (the ``ray_offset``
    property); ``eps < 0``: relative, ``|eps| · (1 + max_i |p_i|)`` (as Mitsuba's
    ``spawn_ray``); ``eps == 0``: relative with ``EPS_REL``. The relative offset of a
    point depends on its own coordinates only, never on the rest of the scene."""
    P = np.asarray(P, dtype=np.float64).reshape(-1, 3)
    eps = float(eps)
    if eps > 0:
        return np.full(P.shape[0], eps)
    rel = -eps if eps < 0 else EPS_REL
    return rel * (1.0 + np.max(np.abs(P), axis=1))


def mesh_vertex_data(mesh):
    """(positions [V,3], unit normals [V,3], faces [F,3]) as numpy arrays (world space).

    The normals are the ones Mitsuba shades with: the mesh's vertex normals (or,
    without them, area-weighted face normals of its winding:
    :func:`mi_shprod.geometry.vertex_normals` with ``weighting="area"``), negated when the
    shape was loaded with ``flip_normals`` (Mitsuba flips ``si.n``, ``si.sh_frame``
    and ``sample_position().n`` then, but not ``vertex_normals_buffer()``).
    """
    import drjit as dr
    P = np.asarray(dr.detach(mesh.vertex_positions_buffer()), dtype=np.float64).reshape(-1, 3)
    F = np.asarray(dr.detach(mesh.faces_buffer()), dtype=np.int64).reshape(-1, 3)
    if mesh.has_vertex_normals():
        Nn = np.asarray(dr.detach(mesh.vertex_normals_buffer()), dtype=np.float64).reshape(-1, 3)
        Nn = Nn / np.maximum(np.linalg.norm(Nn, axis=1, keepdims=True), 1e-30)
    else:
        Nn = vertex_normals(P, F, weighting="area")
    if mesh.has_flipped_normals():
        Nn = -Nn
    return P, Nn, F


def cast(scene, P, Nn, dirs, eps, two_sided=False):
    """Occluded indicator O [B, S] (bool) for points × directions.

    One wavefront of B·S rays, evaluated once. One-sided (default): only directions
    above the horizon of ``n`` are cast, from ``p + n·e``; O = 0 below it.
    ``two_sided``: every direction is cast from the side it leaves, ``p + n·e``
    where ``n·ω > 0`` and ``p - n·e`` where ``n·ω < 0`` (full-sphere visibility
    of both sides of a surface in one vector). ``e``: the point's offset for
    ``eps`` (:func:`ray_offsets`: relative to ``p`` by default).
    """
    import mitsuba as mi
    import drjit as dr
    B, S = P.shape[0], dirs.shape[0]
    Pf = mi.Point3f(*(aligned(P[:, j]) for j in range(3)))
    Nf = mi.Vector3f(*(aligned(Nn[:, j]) for j in range(3)))
    Df = mi.Vector3f(*(aligned(dirs[:, j]) for j in range(3)))
    Ef = mi.Float(aligned(ray_offsets(P, eps)))
    idx = dr.arange(mi.UInt32, B * S)
    vi = idx // S
    di = idx - vi * S
    p = dr.gather(mi.Point3f, Pf, vi)
    nrm = dr.gather(mi.Vector3f, Nf, vi)
    e = dr.gather(mi.Float, Ef, vi)
    d = dr.gather(mi.Vector3f, Df, di)
    cosd = dr.dot(nrm, d)
    if two_sided:
        ray = mi.Ray3f(p + nrm * dr.select(cosd < 0, -e, e), d)
        hit = scene.ray_test(ray)
    else:
        ray = mi.Ray3f(p + nrm * e, d)
        hit = scene.ray_test(ray, cosd > 0)
    dr.eval(hit)
    return np.asarray(hit, dtype=bool).reshape(B, S)


def project_points(scene, P, Nn, n, rule: SphereRule, eps, batch_rays: int = 1 << 23,
                   progress=None, desc="visibility", two_sided=False):
    """Order-n visibility coefficients (float32 [B, n²]) and the number of points with a hit."""
    Yw = rule.weighted_basis(n)
    B = P.shape[0]
    out = np.zeros((B, n * n), dtype=np.float32)
    out[:, 0] = SQRT4PI
    S = rule.size
    step = max(1, batch_rays // S)
    occluded_points = 0
    bar = None
    if progress is not None and B > step:
        bar = progress(total=B, desc=desc, unit="vtx", leave=False)
    for s0 in range(0, B, step):
        sl = slice(s0, min(B, s0 + step))
        O = cast(scene, P[sl], Nn[sl], rule.dirs, eps, two_sided=two_sided)
        rows = O.any(1)
        if rows.any():
            M = O[rows].astype(np.float32)
            if M.shape[0] * M.shape[1] * Yw.shape[1] < SMALL_PRODUCT:    # e.g. a 27-node lattice
                with one_blas_thread():
                    out[sl][rows] -= M @ Yw
            else:
                out[sl][rows] -= M @ Yw
            occluded_points += int(rows.sum())
        if bar is not None:
            bar.update(sl.stop - sl.start)
    if bar is not None:
        bar.close()
    return out, occluded_points


def probe_occluded(scene, P, Nn, eps, max_points: int = 16384, n_theta: int = 12, seed: int = 0,
                   two_sided=False) -> bool:
    """Cheap test: does any of up to ``max_points`` points see an occluder along a
    coarse 12 × 24 direction set? (False => treated as unoccluded, V ≡ 1.)"""
    if P.shape[0] > max_points:
        sel = np.random.default_rng(seed).choice(P.shape[0], max_points, replace=False)
        P, Nn = P[sel], Nn[sel]
    rule = SphereRule(1, 2 * n_theta * n_theta)
    step = max(1, (1 << 22) // rule.size)
    for s0 in range(0, P.shape[0], step):
        if cast(scene, P[s0:s0 + step], Nn[s0:s0 + step], rule.dirs, eps, two_sided=two_sided).any():
            return True
    return False


def sample_shape_points(shape, count: int, seed: int = 0):
    """Area-uniform stratified points and normals on a shape (numpy).

    The normals are ``shape.sample_position().n``: the shading normal (vertex
    normals interpolated on meshes), already negated by Mitsuba for shapes loaded
    with ``flip_normals`` (checked for sphere, rectangle, cube and PLY meshes).
    """
    import mitsuba as mi
    k = int(math.ceil(math.sqrt(count)))
    rng = np.random.default_rng(seed)
    u = (np.arange(k)[:, None] + rng.uniform(0, 1, (k, k))) / k
    v = (np.arange(k)[None, :] + rng.uniform(0, 1, (k, k))) / k
    ps = shape.sample_position(0.0, mi.Point2f(u.ravel().astype(np.float32), v.ravel().astype(np.float32)))
    P = np.stack([np.asarray(ps.p[j]) for j in range(3)], -1).astype(np.float64)
    Nn = np.stack([np.asarray(ps.n[j]) for j in range(3)], -1).astype(np.float64)
    Nn /= np.maximum(np.linalg.norm(Nn, axis=1, keepdims=True), 1e-30)
    return P, Nn


def to_buffers(coeffs: np.ndarray):
    """numpy [V, n²] -> list of n² Dr.Jit Floats of length V (evaluated)."""
    import mitsuba as mi
    import drjit as dr
    bufs = [mi.Float(aligned(coeffs[:, i])) for i in range(coeffs.shape[1])]
    dr.eval(bufs)
    return bufs


def interpolate(buffers, faces, prim_index, prim_uv, active=True):
    """Barycentric interpolation of per-vertex coefficient buffers at hits (SoA list)."""
    import mitsuba as mi
    import drjit as dr
    f = dr.gather(mi.Vector3u, faces, prim_index, active)
    b1, b2 = prim_uv.x, prim_uv.y
    b0 = 1.0 - b1 - b2
    out = []
    for buf in buffers:
        g0 = dr.gather(mi.Float, buf, f.x, active)
        g1 = dr.gather(mi.Float, buf, f.y, active)
        g2 = dr.gather(mi.Float, buf, f.z, active)
        out.append(dr.fma(b0, g0, dr.fma(b1, g1, b2 * g2)))
    return out


def shading_point_visibility(scene, si, n: int, rule: SphereRule, active=True, two_sided=False):
    """Order-n visibility at shading points, cast at render time (SoA list, evaluated).

    One symbolic loop over the rule's directions. Rays start at ``si.spawn_ray``:
    Mitsuba's own self-intersection offset, along the geometric normal ``si.n`` to
    the side the direction leaves from (as the path tracer's shadow rays do).

    The horizon is that of the *shading* normal ``si.sh_frame.n``, the normal that
    ρ = f·max(0, n_s·ω) and the per-vertex precomputation (vertex normals) use:
    one-sided, directions with ``n_s·ω <= 0`` get V = 1 and only the others are
    cast. Not the geometric normal: that one follows the face winding, and on a
    mesh whose faces wind against its vertex normals it would cast the inner
    hemisphere and call every outward direction unoccluded; and where the two
    normals merely differ (smooth normals on a coarse mesh), directions between
    the two horizons would get V = 1 while ρ > 0 and the ray actually enters the
    surface. ``two_sided``: every direction is cast (full sphere; spawn_ray puts
    each ray on the side it leaves from).
    """
    import mitsuba as mi
    import drjit as dr
    Float, UInt32 = mi.Float, mi.UInt32
    n2 = n * n
    K = rule.size
    tx, ty, tz, tw = (Float(aligned(a))
                      for a in (rule.dirs[:, 0], rule.dirs[:, 1], rule.dirs[:, 2], rule.weights))
    N = dr.width(si)
    nrm = mi.Vector3f(si.sh_frame.n)
    act = mi.Bool(active)

    def body(k, *acc):
        d = mi.Vector3f(dr.gather(Float, tx, k), dr.gather(Float, ty, k), dr.gather(Float, tz, k))
        w = dr.gather(Float, tw, k)
        up = act if two_sided else act & (dr.dot(nrm, d) > 0)
        hit = scene.ray_test(si.spawn_ray(d), up)
        wo = dr.select(hit, w, 0.0)
        Y = eval_sh(n, d)
        return (k + 1, *[dr.fma(wo, Y[i], acc[i]) for i in range(n2)])

    acc0 = [dr.zeros(Float, N) for _ in range(n2)]
    res = dr.while_loop(state=(UInt32(0), *acc0), cond=lambda k, *a: k < K, body=body,
                        label="mi_shprod_visibility")
    out = [(SQRT4PI - res[1]) if i == 0 else -res[1 + i] for i in range(n2)]
    dr.eval(out)
    return out


class ShapeVisibility:
    """Visibility data of one shape.

    ``mode``: 'none' (unoccluded: V ≡ 1, nothing stored), 'vertex' (per-vertex
    buffers), 'uvgrid' (buffers at the nodes of an analytic shape's (u, v) grid,
    interpolated at ``si.uv``), 'pixel' (render-time). ``order``: SH order as
    chosen (a frame's plan views it at its capped order and holds the uploaded
    buffers: :class:`mi_shprod.prt.plan.records.VisibilityView`).
    """

    def __init__(self, mode, order, coeffs=None, faces=None, rule=None, seconds=0.0,
                 cached=False, captured=1.0, reached=True, occluded_fraction=0.0, grid=0):
        self.mode = mode
        self.grid = grid                # 'uvgrid': N (the (N+1)² nodes of the (u, v) grid)
        self.order = order
        self.coeffs = coeffs            # numpy [V, n_pre²] (vertex mode) or None
        self.faces = faces              # Dr.Jit UInt32 faces buffer (vertex mode)
        self.rule = rule                # SphereRule (pixel mode at render time / precompute)
        self.time = seconds
        self.cached = cached
        self.captured = captured
        self.reached = reached
        self.occluded_fraction = occluded_fraction

    def memory_bytes(self, order: int | None = None) -> int:
        """Bytes of the render-time buffers at ``order`` (default: the chosen order):
        n² float32 coefficients per vertex or grid node; 0 for other modes."""
        if self.mode not in ("vertex", "uvgrid") or self.coeffs is None:
            return 0
        n = self.order if order is None else int(order)
        return int(self.coeffs.shape[0] * n * n * 4)

    def __repr__(self):
        return f"ShapeVisibility({self.mode}, order={self.order})"


def occluded_fraction(coeffs) -> float:
    """Mean occluded fraction of the sphere over points (1 - v_00 / 2√π)."""
    c = np.asarray(coeffs, dtype=np.float64)
    return float(1.0 - np.mean(c[:, 0]) / SQRT4PI) if c.size else 0.0
