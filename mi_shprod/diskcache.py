"""On-disk cache of precomputed vectors (``.npz`` files): PRT visibility and fields,
the validation's references, the scene generator's keys (:class:`Hasher`).

Location (:func:`cache_dir`): the integrator's ``cache_dir`` property, else
``$MI_SHPROD_CACHE``, else ``$XDG_CACHE_HOME/mi_shprod`` where ``XDG_CACHE_HOME``
is set, else ``~/.cache/mi_shprod`` -- a user cache directory, never the
working directory. Visibility entries are ``<dir>/<key[:2]>/<key>.npz``, the
validation's path-traced references ``<dir>/refs/<key>.npz`` (``key``: 64 hex
digits); nothing else under the directory is a cache entry (e.g. the scene
generator's assets in ``<dir>/scenegen`` are not).

Size cap (:func:`max_bytes`): 2 GiB by default, ``$MI_SHPROD_CACHE_MAX_MB``
(megabytes, 2**20 bytes; 0 = no cap) overrides it. After every save
(:func:`enforce_cap`) the least recently *used* entries (file mtime: a
successful load touches its entry) are deleted until the entries' total size
is within the cap; the entry just written is never deleted, and an entry that
another process deleted first is simply skipped. Loads never walk the
directory; a save lists it (one level of sub-folders). ``python -m mi_shprod
cache --info`` / ``--clear`` show and empty it (:func:`info`, :func:`clear`).

Temporary files (:func:`temporaries`): a write that was killed (SIGKILL, power
loss) before its ``os.replace`` leaves its temporary file behind, ``.tmp-*.npz``
in an entry folder (:meth:`Cache.save`) or ``<key>.npz.tmp<pid>.npz`` in
``refs/`` (the validation's references). They are no entries, yet use disk:
:func:`enforce_cap` deletes those not written to for :data:`TMP_GRACE_S`
seconds and counts the younger ones (which may belong to a writer in another
process) against the cap; :func:`info` lists them; :func:`clear` deletes them
all (a writer whose temporary file vanished skips that one entry).

Keys are SHA-256 hashes of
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
import re
import tempfile
import time
import zipfile

import numpy as np

VERSION = 2
ENV_VAR = "MI_SHPROD_CACHE"
MAX_ENV_VAR = "MI_SHPROD_CACHE_MAX_MB"
DEFAULT_MAX_BYTES = 2 << 30          # 2 GiB
MB = 1 << 20
REFS = "refs"                        # sub-folder of the validation's references
TMP_GRACE_S = 3600                   # a temporary file younger than this may be a live write
_ENTRY = re.compile(r"^[0-9a-f]{64}\.npz$")
_PREFIX = re.compile(r"^[0-9a-f]{2}$")
# Cache.save's tempfile.mkstemp(prefix=".tmp-", suffix=".npz"); the references' <key>.npz.tmp<pid>.npz
_TMP = re.compile(r"^(\.tmp-[A-Za-z0-9_]+|[0-9a-f]{64}\.npz\.tmp\d+)\.npz$")
# "mi_shprod.cache": the Mitsuba layer forwards its warnings to Mitsuba's logger
# (mi_shprod.prt.common.logs); without it they reach Python's logging as usual
log = logging.getLogger("mi_shprod.cache")


def default_cache_dir() -> str:
    """``$MI_SHPROD_CACHE``, else ``$XDG_CACHE_HOME/mi_shprod``, else ``~/.cache/mi_shprod``."""
    env = os.environ.get(ENV_VAR)
    if env:
        return os.path.expanduser(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    if xdg:
        return os.path.join(os.path.expanduser(xdg), "mi_shprod")
    return os.path.join(os.path.expanduser("~"), ".cache", "mi_shprod")


def cache_dir(user: str | None = None) -> str:
    """``user`` (the ``cache_dir`` property / argument) if given, else :func:`default_cache_dir`."""
    if user:
        return os.path.expanduser(user)
    return default_cache_dir()


def max_bytes() -> int | None:
    """The size cap in bytes: ``$MI_SHPROD_CACHE_MAX_MB`` megabytes (0: None, no cap), else
    :data:`DEFAULT_MAX_BYTES`. A value that is not a number is ignored with a warning."""
    text = os.environ.get(MAX_ENV_VAR, "").strip()
    if not text:
        return DEFAULT_MAX_BYTES
    try:
        mb = float(text)
        if not mb >= 0 or mb == float("inf"):
            raise ValueError
    except ValueError:
        log.warning("shprt: $%s=%r is not a size in MB >= 0; using the default cap of %d MB",
                    MAX_ENV_VAR, text, DEFAULT_MAX_BYTES // MB)
        return DEFAULT_MAX_BYTES
    return None if mb == 0 else int(mb * MB)


def is_entry(directory: str, path: str) -> bool:
    """Whether ``path`` is named like one of the cache's own entries under ``directory``:
    ``<dir>/<key[:2]>/<key>.npz`` or ``<dir>/refs/<key>.npz``."""
    rel = os.path.relpath(os.path.abspath(path), os.path.abspath(directory))
    parts = rel.split(os.sep)
    if len(parts) != 2 or not _ENTRY.match(parts[1]):
        return False
    return parts[0] == REFS or (_PREFIX.match(parts[0]) is not None and parts[1].startswith(parts[0]))


def _scan(directory: str, pattern) -> list[tuple[str, int, int]]:
    """Files of the entry sub-folders of ``directory`` whose names match ``pattern``
    (and, outside ``refs``, start with the folder's name where ``pattern`` is
    :data:`_ENTRY`), as ``(path, bytes, mtime_ns)``, oldest first; files deleted
    meanwhile by another process are skipped."""
    out = []
    try:
        subs = [e for e in os.scandir(directory) if e.name == REFS or _PREFIX.match(e.name)]
    except (FileNotFoundError, NotADirectoryError):
        return out
    for sub in subs:
        try:
            if not sub.is_dir(follow_symlinks=False):
                continue
            files = list(os.scandir(sub.path))
        except (FileNotFoundError, NotADirectoryError):
            continue
        for f in files:
            if not pattern.match(f.name) or (pattern is _ENTRY and sub.name != REFS
                                             and not f.name.startswith(sub.name)):
                continue
            try:
                if not f.is_file(follow_symlinks=False):
                    continue
                st = f.stat(follow_symlinks=False)
            except FileNotFoundError:
                continue
            out.append((f.path, st.st_size, st.st_mtime_ns))
    out.sort(key=lambda e: (e[2], e[0]))
    return out


def entries(directory: str) -> list[tuple[str, int, int]]:
    """The cache entries under ``directory`` (see :func:`is_entry`) as ``(path, bytes,
    mtime_ns)``, least recently used first; one level of sub-folders is listed, files
    deleted meanwhile by another process are skipped."""
    return _scan(directory, _ENTRY)


def temporaries(directory: str) -> list[tuple[str, int, int]]:
    """The temporary files of writes under ``directory`` (module docstring: finished
    ones are renamed, so these are live writes or leftovers of killed ones) as
    ``(path, bytes, mtime_ns)``, oldest first."""
    return _scan(directory, _TMP)


def touch(path: str):
    """Mark an entry as used now (its mtime is the LRU clock); errors are ignored."""
    try:
        os.utime(path)
    except OSError:
        pass


def enforce_cap(directory: str, keep=(), cap: int | None | str = "env", grace_s: float = TMP_GRACE_S) -> list[str]:
    """Delete the temporary files of ``directory`` not written to for ``grace_s``
    seconds (leftovers of killed writes, :func:`temporaries`), then least recently
    used entries until the entries and the younger temporary files together take at
    most ``cap`` bytes (default :func:`max_bytes`; None: no cap), never those in
    ``keep``. Returns the deleted paths. Tolerates files deleted concurrently."""
    cap = max_bytes() if cap == "env" else cap
    removed = []
    total = 0
    old = time.time_ns() - int(grace_s * 1e9)
    for path, size, mtime in temporaries(directory):
        if mtime >= old:
            total += size                      # may be a live write in another process
        elif _unlink(path) == "deleted":
            removed.append(path)
    if cap is None:
        return removed
    ents = entries(directory)
    total += sum(e[1] for e in ents)
    keep = {os.path.abspath(k) for k in keep if k}
    n_tmp = len(removed)
    for path, size, _ in ents:
        if total <= cap:
            break
        if os.path.abspath(path) in keep:
            continue
        done = _unlink(path)
        if done == "deleted":
            removed.append(path)
        if done:                               # deleted, or another process evicted it first
            total -= size
    if len(removed) > n_tmp:
        log.info("shprt: cache %s over its cap of %.0f MB: evicted %d least recently used entries",
                 directory, cap / MB, len(removed) - n_tmp)
    return removed


def _unlink(path: str) -> str | None:
    """Delete ``path``: ``'deleted'``, ``'gone'`` (another process deleted it first) or
    None (it cannot be deleted; a warning)."""
    try:
        os.unlink(path)
        return "deleted"
    except FileNotFoundError:
        return "gone"
    except OSError as ex:
        log.warning("shprt: cannot delete cache file %s (%s)", path, ex)
        return None


def info(directory: str) -> dict:
    """``{dir, exists, entries, refs, bytes, cap, oldest, newest, temporaries, temp_bytes,
    grace_s}`` (times: mtime in s, or None; ``temporaries``: :func:`temporaries`)."""
    ents = entries(directory)
    tmps = temporaries(directory)
    return {"dir": os.path.abspath(directory), "exists": os.path.isdir(directory), "entries": len(ents),
            "refs": sum(os.path.basename(os.path.dirname(p)) == REFS for p, _, _ in ents),
            "bytes": sum(e[1] for e in ents), "cap": max_bytes(),
            "oldest": ents[0][2] / 1e9 if ents else None, "newest": ents[-1][2] / 1e9 if ents else None,
            "temporaries": tmps, "temp_bytes": sum(t[1] for t in tmps), "grace_s": TMP_GRACE_S}


def clear(directory: str) -> tuple[list[str], int, list[str]]:
    """Delete every cache entry of ``directory`` (only files named like entries, see
    :func:`is_entry`), every temporary file of a write (:func:`temporaries`, young ones
    included: clearing is the user's explicit request, and a writer whose temporary
    file vanished only skips that entry) and the entry sub-folders left empty.
    Returns ``(deleted files, their bytes, deleted folders)``."""
    removed, freed = [], 0
    for path, size, _ in entries(directory) + temporaries(directory):
        if _unlink(path) == "deleted":
            removed.append(path)
            freed += size
    folders = []
    try:
        subs = sorted(e.path for e in os.scandir(directory)
                      if (e.name == REFS or _PREFIX.match(e.name)) and e.is_dir(follow_symlinks=False))
    except OSError:
        subs = []
    for sub in subs:
        try:
            os.rmdir(sub)                      # only succeeds where empty
            folders.append(sub)
        except OSError:
            pass
    return removed, freed, folders


_clear = clear          # :func:`command`'s argument ``clear`` shadows the function


def command(clear: bool = False, directory: str | None = None) -> tuple[list[str], dict]:
    """``python -m mi_shprod cache [--clear] [--dir DIR]``: ``(lines to print, result)``.
    Without ``clear``: the directory, entry count, total size, cap and the oldest /
    newest entry's last use (:func:`info`); with it: :func:`clear` and what it deleted.
    A ``directory`` that is not one raises ValueError (the default one may not exist yet)."""
    d = cache_dir(directory)
    if os.path.exists(d) and not os.path.isdir(d):
        raise ValueError(f"cache directory {d} is not a directory")
    if directory and not os.path.isdir(d):
        raise ValueError(f"cache directory not found: {d}")
    mb = lambda n: f"{n / MB:.1f} MB"  # noqa: E731
    if clear:
        files, freed, folders = _clear(d)
        n_tmp = sum(bool(_TMP.match(os.path.basename(f))) for f in files)
        lines = [f"removed {f}" for f in files] + [f"removed empty folder {f}" for f in folders]
        lines.append(f"cleared {os.path.abspath(d)}: {len(files) - n_tmp} entries, {n_tmp} temporary "
                     f"files, {mb(freed)}")
        return lines, {"dir": os.path.abspath(d), "removed": files, "bytes": freed, "folders": folders}
    st = info(d)
    stamp = lambda t: time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(t)) if t else "-"  # noqa: E731
    src = f"${MAX_ENV_VAR}" if os.environ.get(MAX_ENV_VAR, "").strip() else "default"
    now = time.time()
    tmps = [f"  {p} ({mb(n)}, last written {stamp(t / 1e9)}"
            + (", a killed write: removed by the next save" if now - t / 1e9 > TMP_GRACE_S else
               f", younger than {TMP_GRACE_S} s: may be a write in progress") + ")"
            for p, n, t in st["temporaries"]]
    return [f"cache directory: {st['dir']}{'' if st['exists'] else ' (does not exist yet)'}",
            f"entries: {st['entries']} ({st['entries'] - st['refs']} visibility, {st['refs']} reference)",
            f"total size: {mb(st['bytes'])}",
            f"cap: {'none' if st['cap'] is None else mb(st['cap'])} ({src}); least recently used entries "
            "are evicted after each save",
            f"oldest entry (last used): {stamp(st['oldest'])}",
            f"newest entry (last used): {stamp(st['newest'])}",
            f"temporary files of interrupted writes: {len(tmps)}, {mb(st['temp_bytes'])}"
            + (" (counted against the cap; --clear removes them)" if tmps else "")] + tmps, st


def write_atomically(path, write):
    """``write(tmp)`` to a temporary file beside ``path`` (same folder, ``path`` +
    ``.tmp<pid>`` + the same extension, so format-by-extension writers pick the same
    format), then rename it to ``path``: a reader never sees a half-written file, and
    a failed write removes its temporary file. The one way the project writes files
    others may read concurrently (cache references, scene assets, images, exports)."""
    path = os.fspath(path)
    tmp = f"{path}.tmp{os.getpid()}{os.path.splitext(path)[1]}"
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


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
        log.warning("shprt: %s; rendering without the disk cache (set the 'cache_dir' property "
                    "or $%s to a writable directory, or cache=false)", why, ENV_VAR)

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
        touch(p)                               # LRU recency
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
            if isinstance(ex, FileNotFoundError) and not os.path.lexists(tmp):
                # another process removed the temporary file (``cache --clear``): skip this entry only
                log.info("shprt: the temporary file of cache entry %s was removed meanwhile; not stored", p)
                return None
            try:
                os.unlink(tmp)
            except OSError:
                pass
            self._disable(f"cannot write cache entry {p!r} ({ex})")
            return None
        try:
            enforce_cap(self.dir, keep=(p,))
        except OSError as ex:                  # never fail a render over eviction
            log.warning("shprt: cache size check of %s failed (%s)", self.dir, ex)
        return p


def _norm(v):
    """JSON round trip (tuples -> lists, numpy scalars -> Python) for comparing meta."""
    return json.loads(json.dumps(v, default=lambda o: o.item() if hasattr(o, "item") else str(o)))

