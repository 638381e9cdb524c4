r"""Scene files: where they are, how they load, their ``shprt`` properties, cache keys.

Where the scenes are
--------------------
:func:`scenes_dir` is ``$MI_SHPROD_SCENES`` when that variable is set, else the
repository's ``scenes/`` folder next to the package (``<ROOT>/scenes``; it exists
in a source checkout and an editable install). A non-editable install
(``pip install .``) carries the package only, so there, point the variable at a
checkout's ``scenes/`` folder: ``MI_SHPROD_SCENES=/path/to/repo/scenes``.
:data:`SCENES` maps the short names ``a``, ``a_sky``, ``b``, ``c`` to the files
in that folder, resolved when they are looked up; :func:`scene_file` resolves a
short name or a path and, when the file is missing, raises
:class:`ScenesNotFound`, whose message says where the scenes were expected and
how to point at them.

Per-scene ``shprt`` properties
------------------------------
The scene files keep ``<integrator type="$integrator"/>`` (so they also load
with ``integrator="path"``); properties meant only for ``shprt`` are stored as
``<default name="shprt_<property>" value="..."/>`` entries, which Mitsuba
ignores. :func:`prt_properties` reads them and :func:`prt_integrator` builds the
integrator with ``mi.load_dict({'type': 'shprt', ...})``; render with
``mi.render(scene, integrator=integ)``.

Loading and cache keys
----------------------
:func:`load_scene` is the one scene loader of the tooling: a file path
(``optimize=False``, so shape ids survive), a dict or a loaded scene.
:func:`scene_key` hashes a scene file's contents, every file it references
(meshes, envmaps; after substituting ``<default>`` values and load parameters)
and the load parameters; a ``dict`` scene is hashed through its values (bitmaps
and transforms by value, ``filename`` entries by file contents).
"""
from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
from collections.abc import Mapping

import numpy as np

from ..diskcache import Hasher

FORMAT_VERSION = 1
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SCENES_ENV = "MI_SHPROD_SCENES"
SCENE_FILES = {
    "a": "scene_a_diffuse.xml",
    "a_sky": "scene_a_sky.xml",
    "b": "scene_b_glossy.xml",
    "c": "scene_c_spheres.xml",
}
DEFAULT_SCENE = "a"
PROP_PREFIX = "shprt_"


class ScenesNotFound(FileNotFoundError):
    """A scene of :data:`SCENES` (or the scenes folder) is missing; the message says
    where it was expected and how to point at the scenes."""


def scenes_dir() -> str:
    """The scenes folder: ``$MI_SHPROD_SCENES`` if set, else ``<ROOT>/scenes`` (the
    repository's folder next to the package). The folder may not exist (a
    non-editable install); :func:`scene_file` says so clearly."""
    env = os.environ.get(SCENES_ENV, "").strip()
    return os.path.abspath(os.path.expanduser(env)) if env else os.path.join(ROOT, "scenes")


def _where() -> str:
    env = os.environ.get(SCENES_ENV, "").strip()
    if env:
        return (f"in {scenes_dir()} (from ${SCENES_ENV}; point it at the folder holding "
                f"{SCENE_FILES[DEFAULT_SCENE]}, the repository's scenes/)")
    return (f"in {scenes_dir()} (the repository's scenes/ folder next to the package; a "
            f"non-editable install does not carry it: set {SCENES_ENV}=/path/to/mi_shprod/scenes)")


def scene_file(scene: str | os.PathLike | None = None) -> str:
    """Path of a scene: a short name of :data:`SCENES` (``None``: the default scene,
    ``a``) or a file path. Raises :class:`ScenesNotFound` (a ``FileNotFoundError``)
    when the file does not exist."""
    scene = DEFAULT_SCENE if scene is None else os.fspath(scene)
    if scene in SCENE_FILES:
        path = os.path.join(scenes_dir(), SCENE_FILES[scene])
        if not os.path.isfile(path):
            raise ScenesNotFound(f"scene '{scene}' ({SCENE_FILES[scene]}) not found: the scenes are "
                                 f"expected {_where()}")
        return path
    if not os.path.isfile(scene):
        raise FileNotFoundError(f"scene file not found: {scene}")
    return scene


class _SceneFiles(Mapping):
    """``{short name: path}`` of the scene files, resolved against :func:`scenes_dir`
    at lookup (so ``$MI_SHPROD_SCENES`` set after import counts)."""

    def __getitem__(self, name):
        return os.path.join(scenes_dir(), SCENE_FILES[name])

    def __iter__(self):
        return iter(SCENE_FILES)

    def __len__(self):
        return len(SCENE_FILES)

    def __repr__(self):
        return repr(dict(self))


SCENES = _SceneFiles()


# ---------------------------------------------------------------------------
# scene files, their <default>s and per-scene shprt properties

def xml_defaults(path: str) -> dict:
    """``{name: value}`` of the top-level ``<default>`` entries of a scene file."""
    root = ET.parse(path).getroot()
    return {d.get("name"): d.get("value") for d in root.findall("default")}


def prt_properties(path: str) -> dict:
    """The scene file's ``shprt`` properties (``<default name="shprt_NAME" value=...>``),
    as a dict ``{NAME: value}`` typed by the property table (:func:`mi_shprod.prt.plan.properties.convert`)."""
    from ..prt.plan.properties import DEFAULTS, convert
    out = {}
    for name, value in xml_defaults(path).items():
        if not name.startswith(PROP_PREFIX):
            continue
        prop = name[len(PROP_PREFIX):]
        if prop not in DEFAULTS:
            raise ValueError(f"{path}: <default name=\"{name}\"> names no shprt property "
                             f"('{prop}'; known: {', '.join(sorted(DEFAULTS))})")
        out[prop] = convert(prop, value)
    return out


def prt_integrator(scene_path: str | None = None, **props):
    """A ``shprt`` integrator with the scene file's properties (:func:`prt_properties`),
    updated by ``props``."""
    import mitsuba as mi
    p = dict(prt_properties(scene_path)) if scene_path else {}
    p.update(props)
    return mi.load_dict({"type": "shprt", **p})


def load_scene(scene, **params):
    """A Mitsuba scene from a file path (``optimize=False``: shape ids survive; ``params``
    are the file's load parameters, e.g. ``resx=128``), a dict (``mi.load_dict``) or a
    loaded ``mi.Scene`` (returned as is). A missing file raises ``FileNotFoundError``."""
    import mitsuba as mi
    if isinstance(scene, (str, os.PathLike)):
        path = os.fspath(scene)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"scene file not found: {path}")
        return mi.load_file(path, optimize=False, **params)
    if isinstance(scene, dict):
        if params:
            raise TypeError("load parameters apply to scene files only")
        return mi.load_dict(dict(scene), optimize=False)
    return scene


# ---------------------------------------------------------------------------
# cache keys

def _referenced_files(path: str, params: dict) -> list:
    """Files named by ``filename`` properties of a scene file (defaults and params substituted)."""
    subst = dict(xml_defaults(path))
    subst.update({k: str(v) for k, v in params.items()})
    base = os.path.dirname(os.path.abspath(path))
    out = []
    for el in ET.parse(path).getroot().iter():
        if el.get("name") == "filename" and el.get("value") is not None:
            v = re.sub(r"\$(\w+)", lambda m: subst.get(m.group(1), m.group(0)), el.get("value"))
            out.append(v if os.path.isabs(v) else os.path.join(base, v))
    return out


def _hash_file(h: Hasher, f: str):
    h.update(os.path.basename(f))
    if os.path.isfile(f):
        with open(f, "rb") as fh:
            h.update(fh.read())
    else:
        h.update(("missing", f))


def _hash_value(h: Hasher, v, key=None):
    import mitsuba as mi
    if isinstance(v, dict):
        h.update(("dict", len(v)))
        for k in sorted(v):
            h.update(k)
            _hash_value(h, v[k], k)
    elif isinstance(v, (list, tuple)):
        h.update(("seq", len(v)))
        for x in v:
            _hash_value(h, x)
    elif isinstance(v, (str, int, float, bool, type(None))):
        h.update(v)
        if key == "filename" and isinstance(v, str):
            _hash_file(h, v)
    elif isinstance(v, np.ndarray):
        h.update(v)
    elif isinstance(v, mi.Bitmap):
        h.update(("bitmap", np.array(v)))
    elif hasattr(v, "matrix"):
        h.update(("matrix", np.array(v.matrix, dtype=np.float64)))
    else:
        try:
            h.update(("array", np.array(v, dtype=np.float64)))
        except Exception:
            h.update(("repr", repr(v)))


def scene_key(scene, params: dict | None = None) -> str | None:
    """Hash of a scene file (+ referenced files + params) or a scene dict; None for
    a loaded ``mi.Scene`` (not cacheable)."""
    params = dict(params or {})
    h = Hasher("validate-scene", FORMAT_VERSION)     # label kept: existing cached references stay valid
    if isinstance(scene, (str, os.PathLike)):
        path = os.fspath(scene)
        with open(path, "rb") as f:
            h.update(f.read())
        h.update(sorted((k, str(v)) for k, v in params.items()))
        for fn in _referenced_files(path, params):
            _hash_file(h, fn)
        return h.hexdigest()
    if isinstance(scene, dict):
        _hash_value(h, scene)
        return h.hexdigest()
    return None
