"""Find a libLLVM that Dr.Jit 1.5's LLVM backend can use, before drjit is imported.

Dr.Jit 1.5 refuses libLLVM 14 and *aborts the whole process* with 15 and 16
(``LLVM ERROR: Cannot select ... fmaximum``) the first time a kernel uses
``dr.maximum``. libLLVM >= 17 works (tested: 19, Debian package ``libllvm19``).

:func:`configure` runs once, from ``mi_shprod/__init__.py``, before the first
``import drjit``:

* ``DRJIT_LIBLLVM_PATH`` set by the user: its version is checked; a broken one
  raises :class:`ImportError` (never a process abort later).
* unset: the newest libLLVM >= 17 found on the system is selected by setting
  ``DRJIT_LIBLLVM_PATH``; if only older ones exist, :class:`ImportError` says
  which was found and how to install a working one.
* drjit already imported by the caller: the libLLVM mapped into the process (if
  any) is checked the same way.

Set ``MI_SHPROD_SKIP_LLVM_CHECK=1`` to bypass all of this (e.g. CUDA-only use on a
machine without any libLLVM).
"""
from __future__ import annotations

import ctypes
import glob
import os
import re
import sys

MIN_VERSION = 17
TESTED_VERSION = 19

_SEARCH_GLOBS = (
    "/usr/lib/x86_64-linux-gnu/libLLVM*.so*",
    "/usr/lib/aarch64-linux-gnu/libLLVM*.so*",
    "/usr/lib/llvm-*/lib/libLLVM*.so*",
    "/usr/lib64/libLLVM*.so*",
    "/usr/lib/libLLVM*.so*",
    "/usr/local/lib/libLLVM*.so*",
    "/opt/homebrew/opt/llvm/lib/libLLVM*.dylib",
    "/usr/local/opt/llvm/lib/libLLVM*.dylib",
)

INSTALL_HINT = (
    "Install a working one, e.g. on Debian/Ubuntu: `apt-get install libllvm19` "
    "(or run `make setup`), or point DRJIT_LIBLLVM_PATH at a libLLVM >= "
    f"{MIN_VERSION} shared library."
)


def _version_from_name(path: str) -> int | None:
    name = os.path.basename(path)
    m = re.search(r"libLLVM[-.]?(\d+)", name)
    if m:
        return int(m.group(1))
    m = re.search(r"llvm-(\d+)", path)
    return int(m.group(1)) if m else None


def library_version(path: str) -> int | None:
    """Major version of the libLLVM at ``path`` (None if unknown).

    Uses ``LLVMGetVersion`` (exported since LLVM 16) when the library can be
    loaded; a library that loads but lacks it is older than 16. Falls back on
    the file name.
    """
    try:
        lib = ctypes.CDLL(path, mode=getattr(os, "RTLD_LOCAL", 0))
    except OSError:
        return _version_from_name(path)
    fn = getattr(lib, "LLVMGetVersion", None)
    if fn is None:
        v = _version_from_name(path)
        return v if v is not None and v < 16 else 15
    major, minor, patch = ctypes.c_uint(), ctypes.c_uint(), ctypes.c_uint()
    fn(ctypes.byref(major), ctypes.byref(minor), ctypes.byref(patch))
    return int(major.value)


def candidates() -> list[tuple[int, str]]:
    """(version, path) of libLLVM shared libraries on this system, newest first."""
    seen, out = set(), []
    for pattern in _SEARCH_GLOBS:
        for p in sorted(glob.glob(pattern)):
            real = os.path.realpath(p)
            if real in seen or not os.path.isfile(real):
                continue
            seen.add(real)
            v = _version_from_name(p) or _version_from_name(real)
            if v is not None:
                out.append((v, p))
    out.sort(key=lambda vp: -vp[0])
    return out


def _broken(path: str, version: int | None, where: str) -> ImportError:
    return ImportError(
        f"mi_shprod: the libLLVM {where} ({path}) is version {version}; Dr.Jit 1.5's "
        f"LLVM backend needs libLLVM >= {MIN_VERSION} (tested: {TESTED_VERSION}). "
        "Versions 15 and 16 abort the process ('LLVM ERROR: Cannot select ... fmaximum') "
        "and 14 is refused. " + INSTALL_HINT
    )


def _loaded_llvm() -> str | None:
    try:
        with open("/proc/self/maps") as f:
            for line in f:
                if "libLLVM" in line:
                    return line.split()[-1]
    except OSError:
        pass
    return None


def configure() -> str | None:
    """Select/validate libLLVM; returns the path in use (None if unknown)."""
    if os.environ.get("MI_SHPROD_SKIP_LLVM_CHECK"):
        return os.environ.get("DRJIT_LIBLLVM_PATH")
    if "drjit" in sys.modules:
        path = _loaded_llvm() or os.environ.get("DRJIT_LIBLLVM_PATH")
        if path:
            v = library_version(path)
            if v is not None and v < MIN_VERSION:
                raise _broken(path, v, "already loaded by drjit")
        return path
    user = os.environ.get("DRJIT_LIBLLVM_PATH")
    if user:
        v = library_version(user)
        if v is not None and v < MIN_VERSION:
            raise _broken(user, v, "named by DRJIT_LIBLLVM_PATH")
        return user
    found = candidates()
    for v, p in found:
        if v >= MIN_VERSION:
            os.environ["DRJIT_LIBLLVM_PATH"] = p
            return p
    if found:
        v, p = found[0]
        raise _broken(p, v, "found on this system")
    raise ImportError("mi_shprod: no libLLVM shared library found; Dr.Jit's LLVM (CPU) "
                      "backend needs libLLVM >= %d. %s Set MI_SHPROD_SKIP_LLVM_CHECK=1 for "
                      "CUDA-only use." % (MIN_VERSION, INSTALL_HINT))
