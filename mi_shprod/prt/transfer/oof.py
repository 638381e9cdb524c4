r"""Object occlusion fields (OOFs, Zhou et al. 2005): the SH visibility that one
rigid shape casts, tabulated around it, looked up anywhere at render time.

Sampling rule (stated; :class:`FieldGrid`)
------------------------------------------
In the shape's rest pose, with ``c`` the centre and ``r`` the radius of its
bounding sphere (centre of the bounding box, largest distance of a vertex or box
corner from it):

* ``S = oof_shells`` concentric spheres of radii ``r_s = r·a·(b/a)^(s/(S-1))``,
  geometric between ``a = oof_inner`` and ``b = oof_extent`` bounding radii
  (defaults 0.2 and 8: occlusion falls off like ``(r/d)²``, so equal *ratios*
  between shells give equal relative change). Beyond ``b·r`` the shape casts no
  shadow: the solid angle it can block there is at most
  ``2π(1 − √(1 − 1/b²))`` (0.4 % of the sphere at b = 8). The outermost shell is
  *set* to V ≡ 1, so the field falls continuously to "no occlusion" at ``b·r``
  instead of stepping there.
* on each sphere, directions at the centres of an ``N_θ × N_φ`` latitude-longitude
  grid (``N_θ = oof_directions``, ``N_φ = 2 N_θ``) in the rest frame's axes.
* at every sample point, the shape's own order-n visibility (only this shape in
  the scene; full sphere, :func:`~mi_shprod.prt.transfer.visibility.project_points` with
  the integrator's ``visibility_samples`` rule). Points inside the shape see it in
  every direction (V = 0): interpolation toward them darkens points within a
  shell spacing of the surface, like the field of any tabulated occluder.

Lookup (:func:`lookup`)
-----------------------
A world point ``p`` and the shape's pose ``x ↦ R x + t`` give the rest-frame
offset ``q = Rᵀ(p − t) − c``; ``|q|`` picks the shells (linear in ``log |q|``,
clamped to the innermost one), ``q/|q|`` the cell (bilinear in (θ, φ), θ clamped
at the poles, φ periodic): 8 table rows, weighted trilinearly. The result holds
the rest-frame SH coefficients; rotated by R (:func:`mi_shprod.rotation.sh_rotate`,
lane by lane with R as kernel *variables*, so a new pose compiles nothing) it is
the world-space occlusion of the moved shape at ``p``. Points with
``|q| ≥ b·r`` are out of range: V ≡ 1 there, and they do not pay for the lookup
(:func:`in_range`).

Memory: ``S · N_θ · N_φ · n²`` float32 (16 · 32 · 64 · 100 · 4 B = 13 MB at n = 10).
"""
from __future__ import annotations

import math
import time

import numpy as np

from ...sh import SQRT4PI
from ..common.device import aligned, kernel_scalars

# defaults of the sampling rule (the integrator's properties override them)
SHELLS = 16
DIRECTIONS = 32
INNER = 0.2
EXTENT = 8.0


class FieldGrid:
    """The sample points of an OOF (module docstring, "Sampling rule")."""

    def __init__(self, center, radius, shells=SHELLS, directions=DIRECTIONS, inner=INNER, extent=EXTENT):
        self.center = np.asarray(center, dtype=np.float64).reshape(3)
        self.radius = float(max(radius, 1e-12))
        self.shells, self.n_theta, self.n_phi = int(shells), int(directions), 2 * int(directions)
        self.inner, self.extent = float(inner), float(extent)
        if self.shells < 2 or self.n_theta < 2 or not (0 < self.inner < self.extent):
            raise ValueError("FieldGrid: needs shells >= 2, directions >= 2, 0 < inner < extent")
        s = np.arange(self.shells) / (self.shells - 1)
        self.radii = self.radius * self.inner * (self.extent / self.inner) ** s

    @property
    def size(self) -> int:
        return self.shells * self.n_theta * self.n_phi

    @property
    def outer(self) -> float:
        return float(self.radii[-1])

    def directions(self):
        th = (np.arange(self.n_theta) + 0.5) * math.pi / self.n_theta
        ph = (np.arange(self.n_phi) + 0.5) * 2 * math.pi / self.n_phi
        T, PH = np.meshgrid(th, ph, indexing="ij")
        return np.stack([np.sin(T) * np.cos(PH), np.sin(T) * np.sin(PH), np.cos(T)], -1).reshape(-1, 3)

    def points(self):
        """Sample points [S·N_θ·N_φ, 3] (rest-pose world coordinates), shell-major."""
        d = self.directions()
        return (self.center + self.radii[:, None, None] * d[None]).reshape(-1, 3)

    def describe(self) -> str:
        return (f"{self.shells} shells {self.inner:g}..{self.extent:g} r × {self.n_theta}x{self.n_phi} "
                f"(r = {self.radius:.3g})")


def bounding_sphere(P):
    """(centre, radius) of points [V, 3]: the box centre and the farthest point."""
    P = np.asarray(P, dtype=np.float64).reshape(-1, 3)
    c = 0.5 * (P.min(0) + P.max(0))
    return c, float(np.max(np.linalg.norm(P - c, axis=1)))


def shape_bounds(shape):
    """(centre, radius) of a shape's bounding sphere from its bounding box."""
    bb = shape.bbox()
    lo = np.asarray(bb.min, dtype=np.float64).reshape(3)
    hi = np.asarray(bb.max, dtype=np.float64).reshape(3)
    c = 0.5 * (lo + hi)
    return c, float(0.5 * np.linalg.norm(hi - lo))


class OcclusionField:
    """One shape's OOF: its grid, order n and table (float32 [S·N_θ·N_φ, n²])."""

    def __init__(self, name, order, grid: FieldGrid, table, seconds=0.0, cached=False):
        self.name, self.order, self.grid = name, int(order), grid
        self.table = table
        self.time, self.cached = seconds, cached
        self._buffers = {}

    @property
    def memory_bytes(self) -> int:
        return int(self.grid.size * self.order * self.order * 4)

    def buffer(self, order=None):
        """The table as one flat Dr.Jit Float, row-major ``[row, n²]`` (uploaded once
        per order): a lookup's 8 rows are 8 contiguous runs of n² floats, not 8·n²
        scattered reads of a buffer per coefficient."""
        import mitsuba as mi
        import drjit as dr
        n = self.order if order is None else order
        b = self._buffers.get(n)
        if b is None:
            self._buffers.clear()
            b = self._buffers[n] = mi.Float(aligned(self.table[:, :n * n]))
            dr.eval(b)
        return b


def compute_table(shape, grid: FieldGrid, order: int, rule, eps: float, progress=None, name="shape"):
    """The OOF table of ``shape`` alone (float32 [grid.size, n²]); its last shell V ≡ 1."""
    from . import visibility as _vis
    alone = _vis.sub_scene([shape])
    P = grid.points()
    Nn = np.zeros_like(P)
    Nn[:, 2] = 1.0
    inner = P[: (grid.shells - 1) * grid.n_theta * grid.n_phi]
    table = np.zeros((P.shape[0], order * order), np.float32)
    table[:, 0] = SQRT4PI
    coeffs, _ = _vis.project_points(alone, inner, Nn[: inner.shape[0]], order, rule, eps, progress=progress,
                                    desc=f"occlusion field {name}", two_sided=True)
    table[: inner.shape[0]] = coeffs
    return table


def build(shape, name, order, grid: FieldGrid, rule, eps, cache, key_parts, progress=None):
    """The shape's OcclusionField, from the disk cache when an identical one is there."""
    from ...diskcache import Hasher
    from ..common.errors import PropertyError
    if grid.size * order * order >= 1 << 31:
        raise PropertyError(
            f"shprt: the occlusion field of '{name}' would hold {grid.size} points × {order * order} "
            f"coefficients ({grid.size * order * order * 4 / 2 ** 30:.1f} GiB), more than a lookup can "
            "index: lower 'oof_shells' or 'oof_directions' (or its order)")
    t0 = time.perf_counter()
    key = Hasher("oof", *key_parts, order, grid.shells, grid.n_theta, grid.inner, grid.extent,
                 rule.n_theta, rule.n_phi, float(eps), *grid.center.tolist(), grid.radius).hexdigest()
    expect = {"kind": "oof", "shape": name, "order": int(order),
              "grid": [grid.shells, grid.n_theta, grid.n_phi], "rows": grid.size, "dtype": "float32"}

    def check(arrays, meta):
        t = arrays.get("table")
        if t is None or t.dtype != np.float32 or t.shape != (grid.size, order * order):
            return f"table {None if t is None else (t.dtype, t.shape)}, expected float32 {(grid.size, order * order)}"
        if not np.all(np.isfinite(t)):
            return "table contains NaN or Inf"
        if not (t[:, 0].min() >= -1e-3 and t[:, 0].max() <= SQRT4PI * (1 + 1e-3)):
            return "table is not that of a binary visibility (v_00 outside [0, 2√π])"
        return None

    hit = cache.load(key, expect, check)
    if hit is not None:
        return OcclusionField(name, order, grid, hit[0]["table"], time.perf_counter() - t0, cached=True)
    table = compute_table(shape, grid, order, rule, eps, progress=progress, name=name)
    cache.save(key, {"table": table}, expect)
    return OcclusionField(name, order, grid, table, time.perf_counter() - t0)


# ---------------------------------------------------------------------------- render time

def _pose_vars(pose):
    """R, Rᵀ (Matrix3f) and t (Vector3f) of a pose as kernel variables (cached on it)."""
    import mitsuba as mi
    cached = pose.cache.get("vars")
    if cached is None:
        g = kernel_scalars(np.concatenate([pose.R.reshape(-1), pose.R.T.reshape(-1), pose.t]))
        R = mi.Matrix3f([[g[3 * i + j] for j in range(3)] for i in range(3)])
        Rt = mi.Matrix3f([[g[9 + 3 * i + j] for j in range(3)] for i in range(3)])
        cached = pose.cache["vars"] = (R, Rt, mi.Vector3f(*g[18:21]))
    return cached


def local_offset(field: OcclusionField, pose, p):
    """``q = Rᵀ(p − t) − c`` (Vector3f) for world points ``p`` (Point3f)."""
    import mitsuba as mi
    _, Rt, t = _pose_vars(pose)
    c = field.__dict__.get("_center_var")
    if c is None:
        c = field._center_var = mi.Vector3f(*kernel_scalars(field.grid.center))
    return Rt @ mi.Vector3f(p - t) - c


def in_range(field: OcclusionField, pose, p):
    """Mask of the points ``p`` (world) within the field's outer radius."""
    import drjit as dr
    q = local_offset(field, pose, p)
    return dr.squared_norm(q) < field.grid.outer ** 2


def lookup(field: OcclusionField, pose, p, order=None, rotate=True):
    """World-space order-n SH occlusion of the (moved) shape at world points ``p``
    (list of n² Floats): trilinear lookup in the rest frame, rotated by the pose."""
    import mitsuba as mi
    import drjit as dr
    g = field.grid
    n = field.order if order is None else order
    buf = field.buffer(n)
    n2 = n * n
    q = local_offset(field, pose, p)
    d = dr.maximum(dr.norm(q), 1e-20)
    # shells: linear in log-radius, clamped
    sx = dr.log(d / (g.radius * g.inner)) * ((g.shells - 1) / math.log(g.extent / g.inner))
    sx = dr.clip(sx, 0.0, g.shells - 1.0)
    s0 = dr.minimum(mi.UInt32(dr.floor(sx)), g.shells - 2)
    ws = sx - mi.Float(s0)
    u = q / d
    theta = dr.safe_acos(u.z)
    phi = dr.atan2(u.y, u.x)
    phi = dr.select(phi < 0, phi + 2 * math.pi, phi)
    tx = dr.clip(theta * (g.n_theta / math.pi) - 0.5, 0.0, g.n_theta - 1.0)
    t0 = dr.minimum(mi.UInt32(dr.floor(tx)), g.n_theta - 2)
    wt = tx - mi.Float(t0)
    px = phi * (g.n_phi / (2 * math.pi)) - 0.5
    pf = dr.floor(px)
    wp = px - pf
    p0 = mi.UInt32(dr.select(pf < 0, pf + g.n_phi, pf)) % g.n_phi
    p1 = (p0 + 1) % g.n_phi
    rows, weights = [], []
    for ds, w_s in ((0, 1.0 - ws), (1, ws)):
        base_s = (s0 + ds) * (g.n_theta * g.n_phi)
        for dt, w_t in ((0, 1.0 - wt), (1, wt)):
            base = base_s + (t0 + dt) * g.n_phi
            for pp, w_p in ((p0, 1.0 - wp), (p1, wp)):
                rows.append(base + pp)
                weights.append(w_s * w_t * w_p)
    base = [r * n2 for r in rows]
    out = []
    for i in range(n2):
        acc = weights[0] * dr.gather(mi.Float, buf, base[0] + i)
        for r, w in zip(base[1:], weights[1:]):
            acc = dr.fma(w, dr.gather(mi.Float, buf, r + i), acc)
        out.append(acc)
    if rotate and not np.allclose(pose.R, np.eye(3), atol=1e-12):
        out = rotate_lanes(out, pose)
    return out


def rotate_lanes(coeffs, pose):
    """Coefficients (list of n² Floats, rest axes) rotated into world axes by the pose's R."""
    from ...rotation import sh_rotate
    if len(coeffs) == 1:
        return coeffs
    R, _, _ = _pose_vars(pose)
    return sh_rotate(list(coeffs), R)
