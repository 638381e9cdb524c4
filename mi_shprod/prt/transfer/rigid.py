r"""Rigid poses of moving shapes, recovered from their current geometry.

A dynamic shape (the ``dynamic`` property) is described by its *rest pose* (its
geometry when its occlusion field was built) and, per frame, the rigid motion
``x ↦ R x + t`` (R a rotation, det R = +1) that maps the rest geometry onto the
current one:

* meshes: from the vertex positions, by least squares (Kabsch / Umeyama without
  scale): R, t minimize ``Σ_v |R p_v + t − p'_v|²`` over rotations (the SVD of the
  centred cross-covariance, with the sign fix that excludes reflections);
* analytic shapes (``to_world``): ``A = M' M⁻¹`` of the current and rest
  transforms, whose 3×3 part must be a rotation.

A change is **rigid** when the fit reproduces the current geometry to
``RIGID_TOLERANCE`` of the shape's bounding radius (float32 vertex buffers round
at ~1e-7 relative; a rotated-and-rounded mesh fits to ~1e-6). Anything else
(scaling, shearing, deforming, a different vertex count) is a
:class:`NonRigidError`, which names the shape and the residual.
"""
from __future__ import annotations

import numpy as np

from ..common.errors import NonRigidError  # noqa: F401  (raised here)

RIGID_TOLERANCE = 1e-4




class Pose:
    """A rigid motion ``x ↦ R x + t`` (float64 numpy R [3, 3], t [3])."""

    __slots__ = ("R", "t", "cache")

    def __init__(self, R=None, t=None):
        self.R = np.eye(3) if R is None else np.asarray(R, dtype=np.float64).reshape(3, 3)
        self.t = np.zeros(3) if t is None else np.asarray(t, dtype=np.float64).reshape(3)
        self.cache = {}         # render-time forms of the pose (kernel variables)

    @property
    def is_identity(self) -> bool:
        return bool(np.allclose(self.R, np.eye(3), atol=1e-12) and np.allclose(self.t, 0.0, atol=1e-12))

    def apply(self, P):
        """The moved points ``R p + t`` of numpy points [..., 3]."""
        return np.asarray(P, dtype=np.float64) @ self.R.T + self.t

    def inverse_apply(self, P):
        """The rest-pose points ``Rᵀ (p − t)``."""
        return (np.asarray(P, dtype=np.float64) - self.t) @ self.R

    def key(self):
        return tuple(np.round(self.R, 12).reshape(-1)) + tuple(np.round(self.t, 12))

    def __repr__(self):
        return f"Pose(R={self.R.tolist()}, t={self.t.tolist()})"


def _closest_rotation(A):
    U, _, Vt = np.linalg.svd(A)
    d = np.sign(np.linalg.det(U @ Vt)) or 1.0
    return U @ np.diag([1.0, 1.0, d]) @ Vt


def fit_rigid(rest, current, name: str = "shape", scale: float | None = None) -> Pose:
    """The rigid motion mapping ``rest`` points [V, 3] onto ``current`` [V, 3].

    Raises :class:`NonRigidError` (naming ``name``) when the vertex counts differ or
    the best rigid fit misses a vertex by more than ``RIGID_TOLERANCE`` × ``scale``
    (default: the rest pose's bounding radius)."""
    P = np.asarray(rest, dtype=np.float64).reshape(-1, 3)
    Q = np.asarray(current, dtype=np.float64).reshape(-1, 3)
    if P.shape != Q.shape:
        raise NonRigidError(f"shprt: dynamic shape '{name}' changed its vertex count "
                            f"({P.shape[0]} -> {Q.shape[0]}): not a rigid motion")
    if not np.all(np.isfinite(Q)):
        raise NonRigidError(f"shprt: dynamic shape '{name}' has non-finite vertex positions")
    cp, cq = P.mean(0), Q.mean(0)
    if scale is None:
        scale = float(np.max(np.linalg.norm(P - cp, axis=1))) if len(P) else 1.0
    scale = max(scale, 1e-12)
    H = (P - cp).T @ (Q - cq)
    R = _closest_rotation(H.T) if len(P) > 1 else np.eye(3)
    t = cq - R @ cp
    pose = Pose(R, t)
    res = float(np.max(np.linalg.norm(pose.apply(P) - Q, axis=1))) if len(P) else 0.0
    if res > RIGID_TOLERANCE * scale:
        raise NonRigidError(
            f"shprt: dynamic shape '{name}' did not move rigidly: the best rotation + translation of "
            f"its rest pose misses a vertex by {res:.3g} ({res / scale:.2g} of its bounding radius, "
            f"tolerance {RIGID_TOLERANCE:g}). Move dynamic shapes by a rotation and a translation of "
            "their vertex positions (and normals), or remove the shape from 'dynamic'")
    return pose


def relative_transform(rest, current, name: str = "shape") -> Pose:
    """The rigid motion ``A = current · rest⁻¹`` of two 4×4 ``to_world`` matrices.

    Raises :class:`NonRigidError` when A's 3×3 part is not a rotation (scaled,
    sheared, reflected) to ``RIGID_TOLERANCE``."""
    M0 = np.asarray(rest, dtype=np.float64).reshape(4, 4)
    M1 = np.asarray(current, dtype=np.float64).reshape(4, 4)
    if not np.all(np.isfinite(M1)):
        raise NonRigidError(f"shprt: dynamic shape '{name}' has a non-finite to_world")
    A = M1 @ np.linalg.inv(M0)
    R = _closest_rotation(A[:3, :3])
    err = float(np.max(np.abs(A[:3, :3] - R)))
    if err > RIGID_TOLERANCE or abs(np.linalg.det(A[:3, :3]) - 1.0) > 10 * RIGID_TOLERANCE:
        raise NonRigidError(
            f"shprt: dynamic shape '{name}' did not move rigidly: its to_world changed by a transform "
            f"whose linear part is not a rotation (deviation {err:.3g}, det {np.linalg.det(A[:3, :3]):.4g}); "
            "a scaled or sheared shape needs a new occlusion field (remove it from 'dynamic' or keep "
            "its scale)")
    return Pose(R, A[:3, 3])


def rest_geometry(shape):
    """What a shape's pose is measured against: ('mesh', positions [V, 3]) or
    ('transform', 4×4 to_world)."""
    import mitsuba as mi
    import drjit as dr
    from .visibility import uses_vertices
    if shape.is_mesh() and uses_vertices(shape) or shape.is_mesh() and not _has_to_world(shape):
        P = np.asarray(dr.detach(shape.vertex_positions_buffer()), dtype=np.float64).reshape(-1, 3)
        return "mesh", P
    params = mi.traverse(shape)
    if "to_world" not in params:
        raise NonRigidError(f"shprt: dynamic shape '{shape.id()}' ({shape.class_name()}) has neither "
                            "vertex positions nor a to_world transform to follow")
    return "transform", np.asarray(params["to_world"].matrix, dtype=np.float64).reshape(4, 4)


def _has_to_world(shape) -> bool:
    import mitsuba as mi
    return "to_world" in mi.traverse(shape)


def current_pose(shape, kind, rest, name) -> Pose:
    """The shape's pose now, relative to ``rest`` (from :func:`rest_geometry`)."""
    k, now = rest_geometry(shape)
    if k != kind:
        raise NonRigidError(f"shprt: dynamic shape '{name}' changed kind")
    if kind == "mesh":
        return fit_rigid(rest, now, name)
    return relative_transform(rest, now, name)
