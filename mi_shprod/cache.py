"""On-disk cache of precomputed PRT vectors (``.npz`` files).

Location: the integrator's ``cache_dir`` property, else ``$MI_SHPROD_CACHE``,
else ``.cache/mi_shprod`` under the current directory. Keys are SHA-256 hashes of
everything a precomputed vector depends on: the geometry of *every* shape in the
scene (visibility at one shape depends on all occluders), the shape itself, the
SH order, the quadrature (sample counts), the ray offset and :data:`VERSION`.
Writes are atomic (temporary file + rename), so concurrent renders never read a
half-written entry; an unreadable entry is treated as a miss and overwritten.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile

import numpy as np

VERSION = 1
ENV_VAR = "MI_SHPROD_CACHE"
DEFAULT_DIR = os.path.join(".cache", "mi_shprod")


def cache_dir(user: str | None = None) -> str:
    if user:
        return os.path.expanduser(user)
    return os.path.expanduser(os.environ.get(ENV_VAR) or DEFAULT_DIR)


class Hasher:
    """Incremental SHA-256 over strings, numbers and arrays (dtype and shape included)."""

    def __init__(self, *parts):
        self.h = hashlib.sha256()
        self.update(f"mi_shprod-cache-v{VERSION}")
        for p in parts:
            self.update(p)

    def update(self, x):
        if isinstance(x, np.ndarray):
            a = np.ascontiguousarray(x)
            self.h.update(f"nd{a.dtype.str}{a.shape}".encode())
            self.h.update(a.tobytes())
        elif isinstance(x, (list, tuple)):
            self.h.update(f"seq{len(x)}".encode())
            for v in x:
                self.update(v)
        elif isinstance(x, dict):
            self.update(sorted(x.items()))
        elif isinstance(x, bytes):
            self.h.update(b"b" + x)
        else:
            self.h.update(("s" + repr(x)).encode())
        return self

    def hexdigest(self) -> str:
        return self.h.hexdigest()


def key(*parts) -> str:
    return Hasher(*parts).hexdigest()


def scene_geometry_hash(scene) -> str:
    """Hash of every shape's geometry (mesh buffers, or the analytic shape's description)."""
    import drjit as dr
    h = Hasher("scene-geometry")
    for i, s in enumerate(scene.shapes()):
        h.update((i, s.id(), type(s).__name__))
        if s.is_mesh():
            h.update(np.asarray(dr.detach(s.vertex_positions_buffer()), dtype=np.float32))
            h.update(np.asarray(dr.detach(s.faces_buffer()), dtype=np.uint32))
            if s.has_vertex_normals():
                h.update(np.asarray(dr.detach(s.vertex_normals_buffer()), dtype=np.float32))
        else:
            h.update(_analytic_description(s))
    return h.hexdigest()


def _analytic_description(shape) -> str:
    """String form of an analytic shape without its BSDF/emitter sub-objects."""
    txt = str(shape)
    cut = txt.find("bsdf =")
    return txt if cut < 0 else txt[:cut]


class Cache:
    """A directory of ``<key>.npz`` entries; ``enabled=False`` makes every call a no-op."""

    def __init__(self, directory: str | None = None, enabled: bool = True):
        self.dir = cache_dir(directory)
        self.enabled = bool(enabled)
        self.hits = 0
        self.misses = 0

    def path(self, k: str) -> str:
        return os.path.join(self.dir, k[:2], k + ".npz")

    def load(self, k: str):
        """``(arrays dict, meta dict)`` or None."""
        if not self.enabled:
            return None
        p = self.path(k)
        if not os.path.isfile(p):
            self.misses += 1
            return None
        try:
            with np.load(p, allow_pickle=False) as z:
                arrays = {name: z[name] for name in z.files if name != "__meta__"}
                meta = json.loads(str(z["__meta__"])) if "__meta__" in z.files else {}
        except Exception:
            self.misses += 1
            return None
        self.hits += 1
        return arrays, meta

    def save(self, k: str, arrays: dict, meta: dict | None = None):
        if not self.enabled:
            return None
        p = self.path(k)
        os.makedirs(os.path.dirname(p), exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".npz", dir=os.path.dirname(p))
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, __meta__=np.array(json.dumps(meta or {})), **arrays)
            os.replace(tmp, p)
        except Exception:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            raise
        return p
