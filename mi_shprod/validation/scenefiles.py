"""Scene files and output paths as the command line (:mod:`mi_shprod.cli`) and the
benchmarks (:mod:`mi_shprod.bench`) take them: the Mitsuba variant to run
(:func:`pick_variant`), a scene file checked and loaded with one-line errors
(:func:`check_scene_file`, :func:`load_scene_file`), an output path checked before
anything renders (:func:`check_output`), the scene's one ``envmap`` (the key of its
``to_world`` parameter, :func:`envmap_param`, and its up axis, :func:`envmap_up`)
and the built-in demo scene (:func:`demo_scene_dict`).

Every refusal here is a :class:`UsageError`: one line naming what is wrong and
what is accepted. :func:`mi_shprod.cli.main` prints every user error
(:func:`user_error`) as ``mi_shprod <command>: error: <message>`` and exits with
status 2; raised outside the command line a UsageError ends the program with its
message, like any ``SystemExit``.
"""
from __future__ import annotations

import codecs
import os
import re
import sys
import tempfile
import xml.etree.ElementTree as ET

import numpy as np

from .scenes import load_scene


class UsageError(SystemExit):
    """A user error: ``message`` is one line naming what is wrong and what is accepted;
    ``command`` is the command-line command it belongs to, where known."""

    def __init__(self, message: str, command: str | None = None):
        super().__init__(message)
        self.command = command


def user_error(ex: BaseException) -> str | None:
    """The message of ``ex`` where it is a user error, else None (a bug: its traceback
    stays). User errors: :class:`UsageError`, a missing file (``FileNotFoundError``,
    e.g. the scenes folder) and the errors ``shprt`` raises for what it was given
    (:mod:`mi_shprod.prt.common.errors`), also where ``mi.render`` wrapped one in
    ``drjit.custom(...)``'s RuntimeError (the original is its ``__cause__``)."""
    if isinstance(ex, UsageError):
        return str(ex.code)
    if isinstance(ex, FileNotFoundError):
        return f"{ex.filename}: {ex.strerror}" if ex.filename else str(ex.args[0] if ex.args else ex)
    errors = sys.modules.get("mi_shprod.prt.common.errors")
    kinds = tuple(v for v in vars(errors).values() if isinstance(v, type) and issubclass(v, Exception)
                  and v.__module__ == errors.__name__) if errors else ()
    seen = set()
    while ex is not None and id(ex) not in seen:
        seen.add(id(ex))
        if kinds and isinstance(ex, kinds):
            return str(ex)
        ex = ex.__cause__
    return None


# ---------------------------------------------------------------------------
# variants

def shprt_variants() -> list[str]:
    """The variants of this Mitsuba build that ``shprt`` runs on: JIT (``llvm_*`` /
    ``cuda_*``), RGB or monochrome (the integrator shades colour channels, so neither
    spectral nor polarized variants)."""
    import mitsuba as mi
    return [v for v in mi.variants() if v.split("_")[0] in ("llvm", "cuda")
            and "spectral" not in v and "polarized" not in v]


def pick_variant(variant: str | None = None) -> str:
    """``variant`` if this Mitsuba build has it, ``shprt`` runs on it
    (:func:`shprt_variants`) and, for cuda, a GPU exists; without one, ``cuda_ad_rgb``
    where a CUDA device exists, else ``llvm_ad_rgb``. Anything else is a :class:`UsageError`."""
    import mitsuba as mi
    import drjit as dr
    if variant:
        ok = shprt_variants()
        if variant not in mi.variants():
            raise UsageError(f"--variant {variant}: not a variant of this Mitsuba build; use one of "
                             f"{', '.join(ok)}")
        if variant not in ok:
            raise UsageError(f"--variant {variant}: the shprt integrator needs a JIT RGB or monochrome variant "
                             f"(llvm_* or cuda_*, not scalar, spectral or polarized); use one of {', '.join(ok)}")
        if variant.startswith("cuda") and not dr.has_backend(dr.JitBackend.CUDA):
            raise UsageError(f"--variant {variant}: needs a CUDA GPU, but no CUDA device (or driver) was found "
                             "on this machine; use an llvm_* variant such as 'llvm_ad_rgb'")
        return variant
    if dr.has_backend(dr.JitBackend.CUDA) and "cuda_ad_rgb" in mi.variants():
        return "cuda_ad_rgb"
    return "llvm_ad_rgb"


# ---------------------------------------------------------------------------
# scene files

_BOMS = (codecs.BOM_UTF8, codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE, codecs.BOM_UTF32_LE, codecs.BOM_UTF32_BE)
_CONTROL = bytes(c for c in range(32) if c not in (9, 10, 13)) + b"\x7f"


def _looks_binary(head: bytes) -> bool:
    """Whether the first bytes of a file are not text: a NUL byte or more than 5 %
    control characters, unless the file starts with a Unicode byte order mark (UTF-16
    and UTF-32 text has NULs; the XML parser decodes it)."""
    if head.startswith(_BOMS):
        return False
    return b"\0" in head or sum(head.count(bytes([c])) for c in _CONTROL) > 0.05 * len(head)


def check_scene_file(path) -> str:
    """``path`` (as a string) if it is a readable Mitsuba scene file: an existing file,
    not empty, text, well-formed XML with a ``<scene>`` root element. Otherwise a
    :class:`UsageError` naming the file and what is wrong (for XML, the parser's
    line, column and reason). Cheap: one parse, no Mitsuba."""
    p = os.fspath(path)
    if not os.path.exists(p):
        raise UsageError(f"scene file not found: {p}")
    if os.path.isdir(p):
        raise UsageError(f"{p}: is a folder; expected a Mitsuba scene file (XML)")
    try:
        with open(p, "rb") as f:
            head = f.read(8192)
    except OSError as ex:
        raise UsageError(f"{p}: cannot read the scene file ({ex.strerror or ex})") from None
    what = "not a Mitsuba scene file"
    if not head:
        raise UsageError(f"{p}: {what} (the file is empty; expected XML with a <scene version=\"3.0.0\"> root)")
    if _looks_binary(head):
        raise UsageError(f"{p}: {what} (a binary file; expected XML text with a <scene version=\"3.0.0\"> root)")
    try:
        root = ET.parse(p).getroot()
    except ET.ParseError as ex:
        line, col = getattr(ex, "position", (0, 0))
        reason = re.sub(r":\s*line \d+, column \d+\s*$", "", str(ex))
        raise UsageError(f"{p}: {what} (XML parse error at line {line}, column {col + 1}: {reason})") from None
    if root.tag != "scene":
        raise UsageError(f"{p}: {what} (its root element is <{root.tag}>; expected <scene version=\"3.0.0\">)")
    return p


def mitsuba_message(ex: BaseException) -> str:
    """One line of a Mitsuba exception's text: its lines joined, the ``[file.cpp:123]``
    source locations dropped."""
    lines = (re.sub(r"^\s*\[[\w./\\-]+:\d+\]\s*", "", ln).strip() for ln in str(ex).splitlines())
    return " ".join(ln for ln in lines if ln)


def load_scene_file(path, **params):
    """The scene of a file checked by :func:`check_scene_file`, loaded like
    :func:`mi_shprod.validation.load_scene` (``params``: the file's load parameters).
    Mitsuba's load errors (an unknown plugin, a missing referenced file, a bad value)
    become a :class:`UsageError` with Mitsuba's reason."""
    p = check_scene_file(path)
    try:
        return load_scene(p, **params)
    except RuntimeError as ex:
        raise UsageError(f"{p}: Mitsuba cannot load the scene ({mitsuba_message(ex)})") from None


# ---------------------------------------------------------------------------
# output files

def check_output(path: str, option: str = "-o", folder: bool = False, also=()) -> str:
    """Before any rendering: ``path`` (a file, or with ``folder`` a folder) can be
    written. Its folder must exist or be creatable (the nearest existing ancestor is a
    folder, not a file) and accept a new file (probed with a temporary file, so
    permissions, ACLs and read-only mounts all count); ``path`` and the files named
    in ``also`` (written next to it) must not be folders. Otherwise a :class:`UsageError`."""
    full = os.path.abspath(path)
    for f in ([] if folder else [full]) + [os.path.abspath(x) for x in also]:
        if os.path.isdir(f):
            raise UsageError(f"{option} {path}: {f} is a folder; give a file name")
    if folder and os.path.exists(full) and not os.path.isdir(full):
        raise UsageError(f"{option} {path}: is a file; a name without .gif is a folder of PNG frames")
    d = full if folder else os.path.dirname(full)
    while not os.path.lexists(d) and os.path.dirname(d) != d:
        d = os.path.dirname(d)
    if not os.path.isdir(d):
        raise UsageError(f"{option} {path}: {d} is a file, not a folder, so nothing can be written under it")
    try:
        fd, probe = tempfile.mkstemp(prefix=".mi_shprod-write-test-", dir=d)
        os.close(fd)
        os.unlink(probe)
    except OSError as ex:
        raise UsageError(f"{option} {path}: cannot write to the folder {d} ({ex.strerror or ex}); "
                         "choose an output path in a writable folder") from None
    return path


# ---------------------------------------------------------------------------
# the envmap

def envmap_param(scene) -> tuple:
    """``(emitter, key)``: the scene's one ``envmap`` emitter and the key of its
    ``to_world`` in ``mi.traverse(scene)`` (``'<id>.to_world'``; Mitsuba names an
    emitter without an id ``object_<address>``, so the key is found by the object).
    A scene with no envmap, or with several, is a :class:`UsageError`."""
    import mitsuba as mi
    ems = list(scene.emitters())
    envs = [e for e in ems if e.class_name() == "EnvironmentMapEmitter"]
    if len(envs) != 1:
        found = ", ".join(sorted({e.class_name() for e in ems})) or "no emitters"
        what = "has no envmap emitter" if not envs else f"has {len(envs)} envmap emitters"
        raise UsageError(f"the scene {what} (found: {found}); relighting rotates the scene's one "
                         "<emitter type=\"envmap\">")
    env = envs[0]
    params = mi.traverse(scene)
    key = f"{env.id()}.to_world" if env.id() else None
    if key not in params:
        props = getattr(params, "properties", {})
        keys = [k for k in params.keys() if k.endswith(".to_world") and k in props and props[k][2] is env]
        if len(keys) != 1:
            raise UsageError("cannot find the envmap's 'to_world' among the scene's parameters "
                             "(give the emitter an id)")
        key = keys[0]
    return env, key


def envmap_up(to_world) -> tuple[float, float, float]:
    """The world direction of an envmap's up axis: ``to_world`` (a transform) applied
    to the emitter's local +Y (Mitsuba's envmap puts the image's top row at local +Y),
    normalized. Rotating the envmap about this axis turns the sky about its zenith, in
    Y-up and Z-up scenes alike."""
    import mitsuba as mi
    v = np.array(mi.Transform4f(to_world) @ mi.Vector3f(0.0, 1.0, 0.0), dtype=np.float64).reshape(-1)[:3]
    norm = float(np.linalg.norm(v))
    if not norm > 0 or not np.isfinite(norm):
        raise UsageError("the envmap's to_world maps its up axis (+Y) to a zero or non-finite "
                         "vector; give --axis X,Y,Z")
    return tuple(float(x) for x in v / norm)


def default_relight_axis(scene_path, to_world):
    """``relight``'s axis when none is given, and where it comes from: the scene
    file's ``<default name="relight_axis" value="X,Y,Z"/>`` (for an envmap painted in
    world axes, as the project's z-up scenes are), else :func:`envmap_up`."""
    from .scenes import xml_defaults
    declared = xml_defaults(scene_path).get("relight_axis")
    if not declared:
        return list(envmap_up(to_world)), "the envmap up axis"
    try:
        ax = [float(x) for x in declared.split(",")]
    except ValueError:
        ax = []
    if len(ax) != 3 or not any(ax) or not all(np.isfinite(ax)):
        raise UsageError(f"{scene_path}: <default name=\"relight_axis\"> must be X,Y,Z (three finite "
                         f"numbers, not all 0), got {declared!r}")
    return ax, "the scene file's relight_axis"


def demo_scene_dict():
    """Built-in scene for the demo where the scene files are not found: a diffuse
    ball on a plane under a two-level environment map."""
    import mitsuba as mi
    T = mi.ScalarTransform4f
    env = np.ones((32, 64, 3), dtype=np.float32)
    env[:12] *= 3.0
    return {
        "type": "scene",
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0, -4, 2.5], target=[0, 0, 0.5], up=[0, 0, 1]),
                   "sampler": {"type": "independent", "sample_count": 16},
                   "film": {"type": "hdrfilm", "width": 192, "height": 144, "rfilter": {"type": "box"}}},
        "env": {"type": "envmap", "bitmap": mi.Bitmap(env)},
        "ball": {"type": "sphere", "to_world": T().translate([0, 0, 0.6]).scale(0.6),
                 "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.4, 0.3]}}},
        "ground": {"type": "rectangle", "to_world": T().scale(3.0),
                   "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.6, 0.6]}}},
    }
