r"""Scenes of the shadow-field benchmark: the paper's Table 2(b)(c) configurations.

An et al. 2026, Table 2(b) measures shadow fields (rigid objects moving over a
receiver, each carrying an object occlusion field, OOF) in three scenes, and
Table 2(c) / Fig. 11 in a fourth (three balls whose OOFs have orders 3, 5 and 9).
At a shading point the integrand is ``L · ρ · V_self · Π_j OOF_j`` over the J
dynamic objects in range, a product of ``k = 3 + J`` functions. :data:`CONFIGS`
rebuilds the vertex budgets with this package's procedural meshes
(:mod:`.meshes`): a graded ground plane (``ground``), a static Utah teapot or
torus knot (the paper's bunny / spider / DNA), and moving torus knots, tori
(rings) and icospheres (balls):

================= ===== ==================================== ======== ======= =================
config            k, n  meshes (vertices)                    vertices paper   paper scene
================= ===== ==================================== ======== ======= =================
``k4_n10_36k``    4, 10 ground 101² (10,201) + static knot   36,121   36,125  DNA & Ring
                        600×24 (14,400) + **ring** 192×60
                        (11,520)
``k6_n12_100k``   6, 12 ground 141² (19,881) + static teapot 101,622  101,687 Bunny & Scorpions
                        res 30 (28,923) + **knot** 768×32
                        (24,576) + **ring** 240×75 (18,000)
                        + **ball** ico 5 (10,242)
``k6_n15_78k``    6, 15 ground 121² (14,641) + static teapot 78,236   78,223  Spider & Scorpion
                        res 24 (18,531) + **knot** 512×32
                        (16,384) + **knot5** (2,5) 640×24
                        (15,360) + **ring** 180×74 (13,320)
``balls3_n9_37k`` 6, 9  ground 79² (6,241) + **ball3**,      36,967   36,945  Three balls
                        **ball5**, **ball9** ico 5                            (Fig. 11)
                        (3 × 10,242)
``tiny``          5, 4  ground 21² (441) + static teapot     2,646    -       (smoke tests)
                        res 6 (1,179) + **ball** ico 3 (642)
                        + **ring** 32×12 (384)
================= ===== ==================================== ======== ======= =================

(**bold**: dynamic; knots are (2, 3) trefoils unless marked (2, 5); rings are
tori with tube radius 0.3 of the major radius.) Every order (lighting,
visibility, BRDF, OOF) is the configuration's ``n``, except ``balls3_n9_37k``:
lighting, visibility and BRDF 9, OOFs 3 / 5 / 9 for the pink / green / blue
ball (:func:`integrator_props`).

World frame z-up (as :mod:`.relight`): the ground is the plane z = 0, a square of
half-size ``Config.plane_half`` (vertices packed towards the centre), so that
nearly all ground vertices (> 95 %) lie within 8 bounding radii (the range of an
OOF) of a dynamic object at rest, and about half or more within 4. The dynamic
objects share one circular orbit around the world z axis (radius
``Config.orbit``; the static object sits at its centre): the animation
(:func:`pose`, ``n_frames`` per loop, :data:`DEFAULT_FRAMES`) turns them all
along it by one loop with a small vertical bob, while each spins about an axis
through its own centre, so their mutual distances in the ground plane stay
constant and they stay clear of each other, of the static object and of the
ground. Frame 0 is the rest pose (the loaded scene).

The lighting is :mod:`.relight`'s band-limited envmap at the lighting order
(:func:`~.relight.relight_envmap_coeffs`, the same cached EXR file), emitter id
``env``. Assets go to ``<cache>/scenegen/`` (or ``asset_dir``) as in :mod:`.relight`.

* :func:`dynamic_scene` -- the scene dict for ``mi.load_dict(d, optimize=False)``;
* :func:`integrator_props` -- the ``shprt`` integrator dict of a configuration;
* :func:`pose`, :class:`Animator`, :func:`apply_pose` -- the rigid animation and
  writing it into ``mi.traverse(scene)`` (from the rest positions, no drift);
* :func:`vertex_counts`, :func:`dynamic_ids`, :func:`bounds`, :func:`paper_row`.
"""
from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass

import numpy as np

from . import envmaps, meshes
from . import relight
from .relight import ENV_ID, relight_envmap_coeffs, teapot_vertex_count
from ..diskcache import write_atomically

__all__ = ["CONFIGS", "DEFAULT_FRAMES", "ENV_ID", "GEN_VERSION", "GROUND_ID", "PAPER_FPS", "Config", "Shape", "Animator",
           "config_names", "get_config", "dynamic_ids", "vertex_counts", "paper_row", "asset_paths",
           "dynamic_scene", "integrator_props", "rest_geometry", "bounds", "pose", "apply_pose"]

GEN_VERSION = 1          # bump when a generator or layout below changes its output
DEFAULT_FRAMES = 48      # frames of one loop of the default animation
GROUND_ID = "ground"


@dataclass(frozen=True)
class Shape:
    """One mesh of a configuration. ``mesh`` names the generator (``plane``,
    ``teapot``, ``knot``, ``torus``, ``icosphere``), ``params`` its keyword
    arguments; the mesh's own origin goes to ``at`` (a dynamic object's centre),
    after a uniform ``scale`` and a rest rotation ``tilt`` = (axis, degrees).
    ``oof_order`` is None for static shapes; a dynamic one spins ``spin`` =
    (axis, turns per loop) about its centre and bobs ``bob_waves`` times per loop."""
    mesh: str
    params: tuple
    colour: tuple
    scale: float = 1.0
    at: tuple = (0.0, 0.0, 0.0)
    tilt: tuple = ((0.0, 0.0, 1.0), 0.0)
    oof_order: int | None = None
    spin: tuple = ((0.0, 0.0, 1.0), 1)
    bob_waves: int = 2

    @property
    def dynamic(self) -> bool:
        return self.oof_order is not None

    @property
    def stem(self) -> str:
        return self.mesh + "".join(f"_{k}{v}" for k, v in self.params)


@dataclass(frozen=True)
class Config:
    """A configuration: its shapes (:class:`Shape`) and the animation's orbit and bob."""
    name: str
    order: int                 # lighting order (and visibility / BRDF order)
    shapes: tuple              # ((id, Shape), ...), the ground first
    bob: float                 # amplitude of their vertical bob
    paper_vertices: int | None
    paper_scene: str

    @property
    def shape_map(self) -> dict:
        return dict(self.shapes)

    @property
    def dynamic_ids(self) -> list:
        return [sid for sid, s in self.shapes if s.dynamic]

    @property
    def orbit(self) -> float:
        """Radius of the dynamic objects' orbit about the z axis (the largest of their centres')."""
        return max(math.hypot(s.at[0], s.at[1]) for _, s in self.shapes if s.dynamic)

    @property
    def plane_half(self) -> float:
        """Half-size of the ground square."""
        return self.shape_map[GROUND_ID].scale

    @property
    def k(self) -> int:
        return 3 + len(self.dynamic_ids)

    @property
    def vertices(self) -> int:
        return sum(vertex_counts(self).values())


def _orbit(rho, phi_deg, z):
    a = math.radians(phi_deg)
    return (round(rho * math.cos(a), 9), round(rho * math.sin(a), 9), z)


def _ground(n, half):
    return (GROUND_ID, Shape("plane", (("n", n),), (0.6, 0.6, 0.6), scale=half))


def _teapot(res, scale, colour=(0.75, 0.55, 0.35)):
    return ("teapot", Shape("teapot", (("res", res),), colour, scale=scale, tilt=((0.0, 0.0, 1.0), -20.0)))


def _knot(seg, ring, q=3):
    return "knot", (("p", 2), ("q", q), ("n_seg", seg), ("n_ring", ring))


def _torus(n_major, n_minor):
    return "torus", (("minor", 0.3), ("n_major", n_major), ("n_minor", n_minor))


def _ico(level):
    return "icosphere", (("level", level),)


def _dyn(sid, mesh, colour, scale, at, order, spin, tilt=((1.0, 0.0, 0.0), 0.0), waves=2):
    return (sid, Shape(mesh[0], mesh[1], colour, scale=scale, at=at, tilt=tilt, oof_order=order,
                       spin=spin, bob_waves=waves))


GREEN, GOLD, BLUE, PURPLE, PINK = ((0.25, 0.55, 0.35), (0.8, 0.62, 0.25), (0.3, 0.45, 0.85),
                                   (0.55, 0.3, 0.65), (0.9, 0.45, 0.65))
RING_TILT = ((1.0, 0.0, 0.0), 60.0)
SPINS = (((0.3, 0.2, 1.0), 1), ((1.0, 0.0, 0.3), -1), ((0.0, 0.0, 1.0), 2), ((0.2, 1.0, 0.4), 1))


def _three(rho, order, objs, heights=(0.62, 0.7, 0.58)):
    """Three dynamic objects ``(id, mesh, colour, scale)`` 120° apart on the orbit."""
    return tuple(_dyn(sid, mesh, col, sc, _orbit(rho, -90.0 + 120.0 * j, heights[j]), order, SPINS[j],
                      tilt=RING_TILT if mesh[0] == "torus" else ((1.0, 0.0, 0.0), 0.0), waves=2 + j)
                 for j, (sid, mesh, col, sc) in enumerate(objs))


#: the configurations of the benchmark (see the module docstring for the counts)
CONFIGS = {
    "k4_n10_36k": Config(
        "k4_n10_36k", 10,
        (_ground(101, 2.4),
         ("knot", Shape(*_knot(600, 24), BLUE, scale=0.42, at=(0.0, 0.0, 0.42))),
         _dyn("ring", _torus(192, 60), GOLD, 0.38, _orbit(1.45, -90.0, 0.7), 10, SPINS[0], RING_TILT)),
        bob=0.12, paper_vertices=36125, paper_scene="DNA & Ring"),
    "k6_n12_100k": Config(
        "k6_n12_100k", 12,
        (_ground(141, 3.0), _teapot(30, 0.26))
        + _three(1.75, 12, [("knot", _knot(768, 32), GREEN, 0.28), ("ring", _torus(240, 75), GOLD, 0.34),
                            ("ball", _ico(5), BLUE, 0.4)]),
        bob=0.1, paper_vertices=101687, paper_scene="Bunny & Scorpions"),
    "k6_n15_78k": Config(
        "k6_n15_78k", 15,
        (_ground(121, 3.0), _teapot(24, 0.26))
        + _three(1.75, 15, [("knot", _knot(512, 32), GREEN, 0.28), ("knot5", _knot(640, 24, q=5), PURPLE, 0.28),
                            ("ring", _torus(180, 74), GOLD, 0.34)]),
        bob=0.1, paper_vertices=78223, paper_scene="Spider & Scorpion"),
    "balls3_n9_37k": Config(
        "balls3_n9_37k", 9,
        (_ground(79, 2.4),)
        + tuple(_dyn(sid, _ico(5), col, 0.45, _orbit(1.2, phi, z), o, SPINS[j], waves=2 + j)
                for j, (sid, col, phi, z, o) in enumerate([("ball3", PINK, -90.0, 0.62, 3),
                                                           ("ball5", GREEN, 30.0, 0.7, 5),
                                                           ("ball9", BLUE, 150.0, 0.66, 9)])),
        bob=0.1, paper_vertices=36945, paper_scene="Fig. 11 Three balls"),
    "tiny": Config(
        "tiny", 4,
        (_ground(21, 2.2), _teapot(6, 0.22),
         _dyn("ball", _ico(3), BLUE, 0.3, _orbit(1.45, -90.0, 0.5), 4, SPINS[2]),
         _dyn("ring", _torus(32, 12), GOLD, 0.28, _orbit(1.45, 90.0, 0.55), 4, SPINS[1], RING_TILT, 3)),
        bob=0.1, paper_vertices=None, paper_scene="smoke tests"),
}

#: the paper's Table 2(b)(c) frame rates (FPS, RTX 4090)
PAPER_FPS = {
    "k4_n10_36k": dict(accurate_shfft=25.35, accurate_ours=101.68, approx_trad=13.54, approx_shfft=43.77,
                       approx_ours=119.15),
    "k6_n12_100k": dict(accurate_shfft=3.17, accurate_ours=12.02, approx_trad=1.66, approx_shfft=8.03,
                        approx_ours=44.75),
    "k6_n15_78k": dict(accurate_shfft=1.56, accurate_ours=9.29, approx_trad=0.59, approx_shfft=6.24,
                       approx_ours=39.16),
    "balls3_n9_37k": dict(accurate_ours=145.56),
}


def config_names(include_tiny: bool = False) -> list:
    """The configuration names (``tiny`` only if asked)."""
    return [c for c in CONFIGS if include_tiny or c != "tiny"]


def get_config(config) -> Config:
    """A :class:`Config` from its name (or itself); a ValueError names the choices."""
    if isinstance(config, Config):
        return config
    if config not in CONFIGS:
        raise ValueError(f"unknown shadow-field configuration {config!r} (have: {', '.join(CONFIGS)})")
    return CONFIGS[config]


def dynamic_ids(config) -> list:
    """The ids of the moving shapes, in scene order."""
    return get_config(config).dynamic_ids


def vertex_counts(config) -> dict:
    """``{shape id: vertices}`` of a configuration (generator formulas, no meshing
    except the teapot's, which is counted once)."""
    return {sid: _COUNTS[s.mesh](dict(s.params)) for sid, s in get_config(config).shapes}


_COUNTS = {"plane": lambda p: p["n"] ** 2, "teapot": lambda p: teapot_vertex_count(p["res"]),
           "knot": lambda p: p["n_seg"] * p["n_ring"], "torus": lambda p: p["n_major"] * p["n_minor"],
           "icosphere": lambda p: 10 * 4 ** p["level"] + 2}


def paper_row(config) -> dict:
    """The paper's numbers for a configuration (``paper_vertices``, ``paper_k``,
    ``paper_order`` and ``paper_fps_<mode>_<method>``), or {} for ``tiny``."""
    cfg = get_config(config)
    if cfg.name not in PAPER_FPS:
        return {}
    return dict(paper_scene=cfg.paper_scene, paper_vertices=cfg.paper_vertices, paper_k=cfg.k,
                paper_order=cfg.order, **{f"paper_fps_{k}": v for k, v in PAPER_FPS[cfg.name].items()})


# ----------------------------------------------------------------------------- meshes and assets

@functools.lru_cache(maxsize=None)
def _mesh(mesh: str, params: tuple):
    """Local (untransformed) mesh of a shape, as its PLY stores it (float32 values)."""
    kw = dict(params)
    gen = {"plane": lambda: meshes.ground_plane(size=2.0, grading=0.4, **kw),
           "teapot": lambda: meshes.teapot(**kw), "knot": lambda: meshes.torus_knot(**kw),
           "torus": lambda: meshes.torus(**kw), "icosphere": lambda: meshes.icosphere(**kw)}[mesh]
    v, f, n = gen()
    return v.astype(np.float32).astype(np.float64), f, n.astype(np.float32).astype(np.float64)


def _rotation(axis, deg) -> np.ndarray:
    """3×3 rotation by ``deg`` degrees about ``axis`` (Rodrigues; exactly I at 0)."""
    a = np.asarray(axis, np.float64)
    a = a / np.linalg.norm(a)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    th = math.radians(deg)
    return np.eye(3) + math.sin(th) * K + (1.0 - math.cos(th)) * (K @ K)


def _to_world(s: Shape) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3] = _rotation(*s.tilt) * s.scale
    M[:3, 3] = s.at
    return M


def rest_geometry(config, sid: str):
    """World-space rest ``(positions [V,3], faces [F,3], normals [V,3])`` of a shape,
    computed in numpy (float64 from the float32 asset values; Mitsuba's loaded
    positions agree to float32 rounding)."""
    s = get_config(config).shape_map[sid]
    v, f, n = _mesh(s.mesh, s.params)
    M = _to_world(s)
    nw = n @ np.linalg.inv(M[:3, :3])
    return v @ M[:3, :3].T + M[:3, 3], f, nw / np.linalg.norm(nw, axis=1, keepdims=True)


def bounds(config) -> dict:
    """``{id: (centre [3], radius)}``: bounding spheres of every non-ground shape at
    rest. A dynamic shape's centre is its rotation centre (``Shape.at``), so the
    sphere moves rigidly with the pose; a static one's is its box centre."""
    cfg = get_config(config)
    out = {}
    for sid, s in cfg.shapes:
        if sid == GROUND_ID:
            continue
        p = rest_geometry(cfg, sid)[0]
        c = np.asarray(s.at, np.float64) if s.dynamic else 0.5 * (p.min(0) + p.max(0))
        out[sid] = (c, float(np.linalg.norm(p - c, axis=1).max()))
    return out


def _asset_root(asset_dir):
    if asset_dir is None:
        from ..diskcache import cache_dir
        return os.path.join(cache_dir(), "scenegen")
    return os.path.abspath(os.path.expanduser(asset_dir))


def asset_paths(config, asset_dir: str | None = None) -> dict:
    """Write (once) and return a configuration's asset files: ``{shape id: PLY path,
    'env': EXR path}``; the EXR (and its ``_sh.npy``) is :mod:`.relight`'s file of
    the same order."""
    cfg = get_config(config)
    root = _asset_root(asset_dir)
    os.makedirs(root, exist_ok=True)
    files = {}
    for sid, s in cfg.shapes:
        files[sid] = os.path.join(root, f"dyn_{s.stem}_v{GEN_VERSION}.ply")
        if not os.path.isfile(files[sid]):
            v, f, n = _mesh(s.mesh, s.params)
            write_atomically(files[sid], lambda p: meshes.write_ply(p, v, f, n))
    H, W = relight.ENV_SHAPE
    files[ENV_ID] = exr = os.path.join(root, f"env_relight_o{cfg.order}_{H}x{W}_v{relight.GEN_VERSION}.exr")
    if not os.path.isfile(exr):
        coeffs = relight_envmap_coeffs(cfg.order)
        write_atomically(exr[:-4] + "_sh.npy", lambda p: np.save(p, coeffs))
        write_atomically(exr, lambda p: envmaps.write_exr(p, envmaps.bandlimited_envmap(coeffs, H, W)))
    return files


# ----------------------------------------------------------------------------- scene and integrator

def _camera(cfg: Config, W: int, H: int, spp: int) -> dict:
    import mitsuba as mi
    target = np.array([0.0, 0.0, 0.35])
    spread = cfg.orbit + max(r for _, r in bounds(cfg).values())
    d = np.array([0.18, -0.85, 0.5])
    origin = target + d / np.linalg.norm(d) * (1.3 * spread / math.tan(math.radians(20.0)))
    return {"type": "perspective", "fov": 40.0, "fov_axis": "x",
            "to_world": mi.ScalarTransform4f().look_at(origin=origin.tolist(), target=target.tolist(),
                                                       up=[0.0, 0.0, 1.0]),
            "sampler": {"type": "independent", "sample_count": int(spp)},
            "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}}}


def dynamic_scene(config, res=(128, 96), spp: int = 1, asset_dir: str | None = None) -> dict:
    """The scene dict of a configuration at ``res`` = (width, height) pixels and
    ``spp`` samples per pixel, for ``mi.load_dict(d, optimize=False)`` (no
    integrator: add ``d['integrator'] = integrator_props(config)``). Shape ids are
    the keys of ``Config.shapes``; diffuse BSDFs; the envmap is ``env``."""
    import mitsuba as mi
    cfg = get_config(config)
    files = asset_paths(cfg, asset_dir)
    W, H = (int(x) for x in res)
    scene = {"type": "scene", "camera": _camera(cfg, W, H, spp),
             ENV_ID: {"type": "envmap", "filename": files[ENV_ID]}}
    for sid, s in cfg.shapes:
        scene[sid] = {"type": "ply", "filename": files[sid], "to_world": mi.ScalarTransform4f(_to_world(s)),
                      "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": list(s.colour)}}}
    return scene


def integrator_props(config, method: str = "sphgrid", grid_t: str = "exact", **extra) -> dict:
    """The ``shprt`` integrator dict of a configuration: vertex shading, its dynamic
    ids and their OOF orders, lighting / visibility / BRDF order = the
    configuration's order, direct light (``max_depth = 2``: the paper's Table 2
    setting; ``extra`` added or overriding)."""
    cfg = get_config(config)
    n, sm = cfg.order, cfg.shape_map
    return {"type": "shprt", "max_depth": 2, "shading": "vertex", "dynamic": ", ".join(cfg.dynamic_ids),
            "oof_orders": ", ".join(f"{sid}:{sm[sid].oof_order}" for sid in cfg.dynamic_ids),
            "light_order": n, "visibility_order": n, "brdf_order": n, "method": method, "grid_t": grid_t,
            **extra}


# ----------------------------------------------------------------------------- animation

def pose(config, frame: int, n_frames: int = DEFAULT_FRAMES) -> dict:
    """``{dynamic id: (R [3,3], t [3])}`` of ``frame`` (of ``n_frames`` per loop),
    relative to the rest pose (frame 0: identity): a point p moves to
    ``R (p - c) + c + t``, c the object's centre (``Shape.at``). The centres turn
    together by ``2π frame / n_frames`` about the z axis and bob vertically
    (``bob · sin(w α)``, ``w = Shape.bob_waves``); each object
    spins its ``spin`` turns per loop about its axis through c. Periodic in
    ``frame`` and deterministic."""
    cfg = get_config(config)
    frame, n_frames = int(frame), int(n_frames)
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    frac = (frame % n_frames) / n_frames
    Rz = _rotation((0.0, 0.0, 1.0), 360.0 * frac)
    out = {}
    for sid in cfg.dynamic_ids:
        s = cfg.shape_map[sid]
        c = np.asarray(s.at, np.float64)
        t = Rz @ np.array([c[0], c[1], 0.0]) - np.array([c[0], c[1], 0.0])
        t[2] = cfg.bob * math.sin(2.0 * math.pi * s.bob_waves * frac)
        axis, turns = s.spin
        out[sid] = (_rotation(axis, 360.0 * turns * frac), t)
    return out


class Animator:
    """Rigid animation of a loaded configuration: ``Animator(scene, config)`` reads
    the dynamic shapes' rest positions (and normals) once from
    ``mi.traverse(scene)`` (or the ``SceneParameters`` given), and
    :meth:`apply` writes a frame's pose computed from them (no drift)."""

    def __init__(self, scene, config, n_frames: int = DEFAULT_FRAMES):
        import mitsuba as mi
        self.config = get_config(config)
        self.n_frames = int(n_frames)
        self.params = scene if isinstance(scene, mi.SceneParameters) else mi.traverse(scene)
        self.centres = {sid: np.asarray(self.config.shape_map[sid].at, np.float64)
                        for sid in self.config.dynamic_ids}
        self.rest = {}
        for sid in self.config.dynamic_ids:
            p = self._read(f"{sid}.vertex_positions")
            if p is None:
                raise KeyError(f"shape {sid!r} of {self.config.name} is not in the scene's parameters")
            n = self._read(f"{sid}.vertex_normals")
            self.rest[sid] = (p, n if n is not None and n.shape == p.shape else None)

    def _read(self, key):
        if key not in self.params:
            return None
        return np.array(self.params[key], dtype=np.float64).reshape(-1, 3)

    def poses(self, frame: int, n_frames: int | None = None) -> dict:
        return pose(self.config, frame, self.n_frames if n_frames is None else n_frames)

    def apply(self, frame: int, n_frames: int | None = None) -> dict:
        """Move the dynamic shapes to ``frame``'s pose; returns the poses."""
        poses = self.poses(frame, n_frames)
        apply_pose(self.params, self, poses)
        return poses

    def positions(self, sid: str):
        """The shape's current positions [V, 3] (read from the parameters)."""
        return self._read(f"{sid}.vertex_positions")


def _rest_from_config(config):
    cfg = get_config(config)
    rest = {}
    for sid in cfg.dynamic_ids:
        p, _, n = rest_geometry(cfg, sid)
        rest[sid] = (p, n)
    return rest, {sid: np.asarray(cfg.shape_map[sid].at, np.float64) for sid in cfg.dynamic_ids}


def apply_pose(params, rest, poses: dict) -> None:
    """Write ``poses`` (``{id: (R, t)}``, :func:`pose`) into ``params``
    (``mi.traverse(scene)``): ``<id>.vertex_positions = R (p - c) + c + t`` of the
    rest positions p, ``<id>.vertex_normals = R n`` where the key exists, then
    ``params.update()``. ``rest``: an :class:`Animator` (rest positions as first
    read from the scene: frame 0 restores them bit for bit), or a configuration
    (rest positions recomputed from the generators: equal to float32 rounding)."""
    if isinstance(rest, Animator):
        rest_pos, centres = rest.rest, rest.centres
    else:
        rest_pos, centres = _rest_from_config(rest)
    for sid, (R, t) in poses.items():
        R, t = np.asarray(R, np.float64), np.asarray(t, np.float64)
        p, n = rest_pos[sid]
        ident = np.array_equal(R, np.eye(3)) and not np.any(t)
        c = centres[sid]
        new_p = p if ident else (p - c) @ R.T + (c + t)
        key = f"{sid}.vertex_positions"
        params[key] = type(params[key])(np.ascontiguousarray(new_p, dtype=np.float32).ravel())
        nkey = f"{sid}.vertex_normals"
        if n is not None and nkey in params:
            new_n = n if ident else n @ R.T
            params[nkey] = type(params[nkey])(np.ascontiguousarray(new_n, dtype=np.float32).ravel())
    params.update()
