r"""Geometry that the Mitsuba layer and the tooling share, in numpy: Mitsuba's
``envmap`` frame and bitmap layout, and mesh vertex normals.

Mitsuba's envmap
----------------
Mitsuba 3.9's ``envmap`` emitter is Y-up in its own local frame. A bitmap of
``H`` rows and ``W`` columns (``img[j, i]``, row 0 = top of the file) has its
pixel ``(j, i)`` at the local direction

    θ_j = j π / (H - 1)                    (rows 0 and H-1 lie on the poles)
    φ_i = (i + 1/2) 2π / W
    d_local = (sin φ sin θ, cos θ, -cos φ sin θ)

(:func:`envmap_angles`, :func:`envmap_directions`), i.e. ``d_local = A s`` for the
coordinates ``s = (sin θ cos φ, sin θ sin φ, cos θ)`` of the SH conventions of
:mod:`mi_shprod.sh`, with ``A`` = :func:`envmap_frame`. The world direction is
``d_world = to_world · d_local`` (renormalized where ``to_world`` scales).
Conversely a lookup at ``d_local`` reads the fractional pixel
(:func:`envmap_pixel_coords`)::

    row = acos(d_local.y) / π · (H - 1)
    col = (atan2(d_local.x, -d_local.z) / 2π) · W - 1/2      (mod W)

and interpolates the 4 neighbouring pixels bilinearly (columns periodic, rows
clamped to ``[0, H-2]`` for the lower neighbour). ``mi.traverse(emitter)['data']``
holds the bitmap with one wrap-around column on each side (shape ``(H, W + 2, C)``:
column 0 holds bitmap column ``W-1``, column ``W+1`` bitmap column 0).
``tests/tooling/test_scenegen.py`` checks this layout against Mitsuba.

Vertex normals
--------------
:func:`vertex_normals` averages the incident faces' normals in one of two ways,
chosen by the caller because both are in use and give different normals on
irregular meshes: ``"angle"`` (each face's unit normal weighted by its corner
angle at the vertex: independent of how the surrounding surface is split into
triangles; the normals the scene generator writes into its meshes) and
``"area"`` (the faces' cross products summed, i.e. weighted by twice their area;
the normals per-vertex visibility uses for a Mitsuba mesh that has none).
"""
from __future__ import annotations

import math

import numpy as np

from .quadrature import product_directions

NORMAL_WEIGHTINGS = ("angle", "area")


# ----------------------------------------------------------------------------- envmap frame

def envmap_frame() -> np.ndarray:
    """The 3×3 map ``A`` from SH-frame coordinates ``s = (sinθ cosφ, sinθ sinφ, cosθ)``
    to the envmap's local (Y-up) direction: ``d_local = A s = (s_y, s_z, -s_x)``."""
    return np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])


def envmap_angles(row, col, H: int, W: int):
    """``(θ, φ)`` of fractional bitmap coordinates of an ``H × W`` envmap:
    ``θ = row · π/(H-1)``, ``φ = (col + 1/2) · 2π/W`` (pixel ``(j, i)`` at
    ``row = j``, ``col = i``; module docstring)."""
    if H < 2 or W < 1:
        raise ValueError(f"H, W: an envmap needs H >= 2 rows and W >= 1 columns, got {H} x {W}")
    theta = np.asarray(row, dtype=np.float64) * (math.pi / (H - 1))
    phi = (np.asarray(col, dtype=np.float64) + 0.5) * (2.0 * math.pi / W)
    return theta, phi


def envmap_directions(theta, phi, to_world=None) -> np.ndarray:
    """Directions ``[N_θ, N_φ, 3]`` of the envmap angles ``theta × phi``: the local
    (Y-up) ``d = (sinφ sinθ, cosθ, -cosφ sinθ)``, or with ``to_world`` (a 3×3
    linear part) ``to_world · d``, not renormalized (callers whose ``to_world``
    may scale renormalize, or weight by the Jacobian)."""
    theta = np.asarray(theta, dtype=np.float64)
    d = product_directions(np.cos(theta), np.sin(theta), phi, frame=envmap_frame())
    if to_world is None:
        return d
    return d @ np.asarray(to_world, dtype=np.float64).T


def envmap_pixel_coords(d_local, H: int, W: int):
    """Fractional ``(row, col)`` of the bitmap that a lookup at the local
    directions ``d_local [..., 3]`` (any length) reads; ``col`` in ``[-1/2, W - 1/2)``
    (periodic)."""
    d = np.asarray(d_local, dtype=np.float64)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    row = np.arccos(np.clip(d[..., 1], -1.0, 1.0)) / math.pi * (H - 1)
    u = np.arctan2(d[..., 0], -d[..., 2]) / (2.0 * math.pi)
    u = u - np.floor(u)
    col = u * W - 0.5
    return row, col


# ----------------------------------------------------------------------------- meshes

def face_normals(v: np.ndarray, f: np.ndarray, normalize: bool = True) -> np.ndarray:
    """Face normals ``(v1-v0) x (v2-v0)`` of faces ``f [F, 3]`` (unit if ``normalize``;
    else of length twice the face's area)."""
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    if normalize:
        n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    return n


def vertex_normals(v: np.ndarray, f: np.ndarray, weighting: str = "angle") -> np.ndarray:
    """Unit vertex normals ``[V, 3]`` (float64) of the mesh ``(v, f)``: the average of
    the incident faces' normals, weighted by the corner angle (``"angle"``) or by
    the face area (``"area"``); module docstring. A vertex no face uses gets 0."""
    if weighting not in NORMAL_WEIGHTINGS:
        raise ValueError(f"weighting: must be one of {', '.join(NORMAL_WEIGHTINGS)}, got {weighting!r}")
    v, f = np.asarray(v), np.asarray(f)
    acc = np.zeros(v.shape, dtype=np.float64)
    if weighting == "area":
        fn = face_normals(v, f, normalize=False)
        for k in range(3):
            np.add.at(acc, f[:, k], fn)
    else:
        fn = face_normals(v, f)
        for k in range(3):
            a = v[f[:, (k + 1) % 3]] - v[f[:, k]]
            b = v[f[:, (k + 2) % 3]] - v[f[:, k]]
            na = np.linalg.norm(a, axis=1)
            nb = np.linalg.norm(b, axis=1)
            cosang = np.einsum("ij,ij->i", a, b) / np.maximum(na * nb, 1e-300)
            ang = np.arccos(np.clip(cosang, -1.0, 1.0))
            np.add.at(acc, f[:, k], fn * ang[:, None])
    return acc / np.maximum(np.linalg.norm(acc, axis=1, keepdims=True), 1e-300)
