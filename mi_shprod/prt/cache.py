"""On-disk cache of precomputed PRT vectors (``.npz`` files).

Location: the integrator's ``cache_dir`` property, else ``$MI_SHPROD_CACHE``,
else ``.cache/mi_shprod`` under the current directory. Keys are SHA-256 hashes of
everything a precomputed vector depends on: the geometry of *every* shape in the
scene (visibility at one shape depends on all occluders), the shape itself and
the side(s) it is shaded from, the SH order, what the entry holds (e.g. probe
coefficients for ``auto`` orders or not), the quadrature (sample counts), the
ray offset and :data:`VERSION`.

Entries are self-describing and checked on load: every entry stores a ``meta``
record (format version, what it is, the shape, order, rule, dtype, row count)
and the caller passes what it expects (:meth:`Cache.load` ``expect=`` and
``check=``). A missing, truncated, corrupt or mismatched entry (wrong meta,
wrong array shape or dtype, NaN/Inf) is a miss: it is logged, recomputed by the
caller and overwritten. Writes are atomic (temporary file in the same
directory + ``os.replace``), so two processes writing one entry never leave a
half-written file. A cache directory that cannot be created or written turns the
cache off for that run, with a warning, instead of aborting the render.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
import zipfile

import numpy as np

VERSION = 2
ENV_VAR = "MI_SHPROD_CACHE"
DEFAULT_DIR = os.path.join(".cache", "mi_shprod")
log = logging.getLogger("mi_shprod")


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


def shape_geometry_hash(shape) -> str:
    """Hash of one shape's geometry: its plugin class, id, orientation flag and its
    own traversed parameters (mesh buffers, ``to_world`` of analytic shapes; not
    those of its BSDF or emitter)."""
    import mitsuba as mi
    import drjit as dr
    from .changes import NESTED
    h = Hasher("shape-geometry")
    flipped = bool(shape.has_flipped_normals()) if shape.is_mesh() else False
    h.update((shape.id(), shape.class_name(), flipped))
    params = mi.traverse(shape)
    for k in sorted(params.keys()):
        if k.startswith(NESTED):
            continue
        v = params[k]
        if hasattr(v, "matrix"):
            v = v.matrix
        if dr.is_array_v(v):
            v = np.asarray(dr.detach(v))
        h.update((k, v))
    return h.hexdigest()


def geometry_hashes(scene):
    """``(scene hash, [per-shape hashes])``. The scene hash covers every shape's
    geometry and does not depend on the order of ``scene.shapes()`` (which
    ``mi.load_dict`` does not keep from one load to the next). O(scene size):
    computed only when :mod:`mi_shprod.prt.changes` saw the geometry change."""
    shapes = [shape_geometry_hash(s) for s in scene.shapes()]
    return Hasher("scene-geometry", sorted(shapes)).hexdigest(), shapes


class Cache:
    """A directory of ``<key>.npz`` entries; ``enabled=False`` makes every call a no-op."""

    def __init__(self, directory: str | None = None, enabled: bool = True):
        self.dir = cache_dir(directory)
        self.enabled = bool(enabled)
        self.hits = 0
        self.misses = 0
        self.rejected = 0
        if self.enabled:
            try:
                os.makedirs(self.dir, exist_ok=True)
                if not os.access(self.dir, os.W_OK | os.X_OK):
                    raise PermissionError(f"no write permission for {self.dir!r}")
            except OSError as ex:
                self._disable(f"cannot use the cache directory {self.dir!r} ({ex})")

    def _disable(self, why: str):
        self.enabled = False
        from .logs import warn
        warn(f"shprt: {why}; rendering without the disk cache (set the 'cache_dir' property "
             f"or ${ENV_VAR} to a writable directory, or cache=false)")

    def path(self, k: str) -> str:
        return os.path.join(self.dir, k[:2], k + ".npz")

    def load(self, k: str, expect: dict | None = None, check=None):
        """``(arrays dict, meta dict)`` or None.

        ``expect``: meta entries the stored record must equal; ``check(arrays, meta)``
        returns None when the content is valid, else the reason. Entries failing
        either are logged and treated as misses (the caller recomputes and
        overwrites them).
        """
        if not self.enabled:
            return None
        p = self.path(k)
        if not os.path.isfile(p):
            self.misses += 1
            return None
        try:
            with np.load(p, allow_pickle=False) as z:
                arrays = {name: z[name] for name in z.files if name != "__meta__"}
                meta = json.loads(str(z["__meta__"]))
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as ex:
            return self._reject(p, f"unreadable ({type(ex).__name__}: {ex})")
        if not isinstance(meta, dict) or meta.get("version") != VERSION:
            return self._reject(p, f"format version {meta.get('version') if isinstance(meta, dict) else '?'}"
                                   f" (expected {VERSION})")
        for name, want in (expect or {}).items():
            got = meta.get(name)
            if _norm(got) != _norm(want):
                return self._reject(p, f"'{name}' is {got!r}, expected {want!r}")
        if check is not None:
            why = check(arrays, meta)
            if why:
                return self._reject(p, why)
        self.hits += 1
        return arrays, meta

    def _reject(self, p, why):
        self.misses += 1
        self.rejected += 1
        log.warning("shprt: cache entry %s is invalid (%s): recomputing it", p, why)
        return None

    def save(self, k: str, arrays: dict, meta: dict | None = None):
        """Write an entry atomically; returns its path (None when disabled or on error)."""
        if not self.enabled:
            return None
        p = self.path(k)
        record = dict(meta or {}, version=VERSION)
        try:
            os.makedirs(os.path.dirname(p), exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".npz", dir=os.path.dirname(p))
        except OSError as ex:
            self._disable(f"cannot write to the cache directory {self.dir!r} ({ex})")
            return None
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, __meta__=np.array(json.dumps(record)), **arrays)
            os.replace(tmp, p)
        except OSError as ex:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            self._disable(f"cannot write cache entry {p!r} ({ex})")
            return None
        return p


def _norm(v):
    """JSON round trip (tuples -> lists, numpy scalars -> Python) for comparing meta."""
    return json.loads(json.dumps(v, default=lambda o: o.item() if hasattr(o, "item") else str(o)))
