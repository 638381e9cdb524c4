r"""Scenes of the relighting benchmark: the paper's Table 2(a) configurations.

An et al. 2026, Table 2(a) (glossy relighting with PRT, the specialized triple
product integral at one order for lighting, visibility and BRDF) uses two scenes:
Bunny & Teapot, 45,488 vertices, all orders n = 10 (Fig. 8(a)), and Dragon &
Lucy, 98,699 vertices, n = 15 (Fig. 8(b)). Their meshes are not ours to ship,
so :data:`GEOMETRIES` rebuilds the vertex budgets from this package's own
procedural meshes (:mod:`.meshes`): a Utah teapot, a (2, 3) torus knot floating
a little above the ground (self-occluding, and it casts a detached shadow) and a
graded ground plane that receives both objects' shadows:

========== ===== ================================== ======== ========= =============
geometry   order meshes (vertices)                   vertices paper     paper scene
========== ===== ================================== ======== ========= =============
``n10_45k`` 10   teapot res 24 (18,531) + knot       45,524   45,488    Bunny & Teapot
                 512×32 (16,384) + plane 103² (10,609)
``n15_99k`` 15   teapot res 36 (41,619) + knot       98,647   98,699    Dragon & Lucy
                 768×48 (36,864) + plane 142² (20,164)
``tiny``    4    teapot res 6 (1,179) + knot 96×8    2,388    -         (smoke tests)
                 (768) + plane 21² (441)
========== ===== ================================== ======== ========= =============

Every geometry comes in two materials (:data:`MATERIALS`): ``diffuse`` (all
three shapes ``diffuse``) and ``glossy`` (teapot and knot ``roughconductor``,
GGX, α = 0.2 and 0.3; the plane stays diffuse), so a configuration is named
``<geometry>_<material>``, e.g. ``n10_45k_glossy`` (:func:`config_names`).

The lighting is an ``envmap`` with a band-limited map of the configuration's
order (:func:`relight_envmap_coeffs`: a warm key lobe 40° above the horizon, a
cool fill, a sky gradient and a dark ground, Hann-windowed and made
non-negative, :func:`~.envmaps.design_bandlimited`), so PRT at that order
represents the lighting exactly and a path-traced reference sees the same
function. Its emitter id is ``env`` (:data:`ENV_ID`); the relighting benchmark
rotates it about the world z axis through ``mi.traverse(scene)['env.to_world']``.

Assets (PLY meshes, the EXR map and its coefficients) are written once into
``<cache>/scenegen/`` (``<cache>``: the disk cache directory, :func:`mi_shprod.diskcache.cache_dir`;
or ``asset_dir``), with file names that carry the generator parameters and
:data:`GEN_VERSION`, atomically (temporary file + ``os.replace``), so concurrent
runs and later runs share them. Nothing here touches ``scenes/assets/``.

* :func:`relight_scene` -- the scene dict for ``mi.load_dict`` (keep
  ``optimize=False`` out of it: ``mi.load_dict`` does not merge meshes);
* :func:`write_relight_xml` -- the same scene as an XML file (for
  ``python -m mi_shprod relight``);
* :func:`vertex_counts` -- the vertex count of every mesh of a geometry;
* :func:`integrator_props` -- the ``shprt`` properties of the paper's setting
  (all orders = the configuration's order);
* :func:`area_light_scene` -- the same scene lit by a rectangular area light that
  :func:`lamp_transform` moves (``bench relight --light area``).
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from . import envmaps, meshes
from ..diskcache import write_atomically

__all__ = ["GEOMETRIES", "MATERIALS", "ENV_ID", "GEN_VERSION", "Geometry", "config_names",
           "parse_config", "relight_scene", "write_relight_xml", "vertex_counts", "integrator_props",
           "relight_envmap_coeffs", "asset_paths", "area_light_scene", "lamp_transform", "LAMP_ID"]

GEN_VERSION = 1          # bump when a generator below changes its output
ENV_ID = "env"
ENV_SHAPE = (128, 256)   # H x W of the band-limited map (order <= 15: > 8 pixels per band)


@dataclass(frozen=True)
class Geometry:
    name: str
    order: int
    teapot_res: int
    knot: tuple          # (n_seg, n_ring)
    plane_n: int
    paper_vertices: int | None
    paper_scene: str

    @property
    def vertices(self) -> int:
        return sum(vertex_counts(self.name).values())


#: the geometries of the benchmark (see the module docstring for the counts)
GEOMETRIES = {
    "n10_45k": Geometry("n10_45k", 10, 24, (512, 32), 103, 45488, "Fig. 8(a) Bunny & Teapot"),
    "n15_99k": Geometry("n15_99k", 15, 36, (768, 48), 142, 98699, "Fig. 8(b) Dragon & Lucy"),
    "tiny": Geometry("tiny", 4, 6, (96, 8), 21, None, "smoke tests"),
}
MATERIALS = ("diffuse", "glossy")

# object placement (world z-up; the teapot's base is on z = 0)
TEAPOT_SCALE, TEAPOT_AT, TEAPOT_ROT = 0.3, (-0.5, 0.35, 0.0), -20.0
KNOT_SCALE, KNOT_AT = 0.36, (1.35, -0.25, 0.36)      # knot z extent ±0.65·0.36: floats 0.13 above
PLANE_SCALE = 4.0
CAMERA = dict(origin=(1.0, -4.8, 2.4), target=(0.45, 0.05, 0.3), up=(0.0, 0.0, 1.0), fov=36.0)

BSDFS = {
    "diffuse": {
        "teapot": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.75, 0.55, 0.35]}},
        "knot": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.25, 0.55, 0.35]}},
    },
    "glossy": {
        "teapot": {"type": "roughconductor", "material": "Au", "distribution": "ggx", "alpha": 0.2},
        "knot": {"type": "roughconductor", "material": "Cu", "distribution": "ggx", "alpha": 0.3},
    },
}
PLANE_BSDF = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.6, 0.6]}}


def config_names(geometries=None) -> list:
    """``<geometry>_<material>`` for every geometry (default: all but ``tiny``) and material."""
    geos = [g for g in GEOMETRIES if g != "tiny"] if geometries is None else list(geometries)
    return [f"{g}_{m}" for g in geos for m in MATERIALS]


def parse_config(name: str) -> tuple:
    """``'n10_45k_glossy'`` -> (:class:`Geometry`, ``'glossy'``); a ValueError names the choices."""
    geo, _, mat = str(name).rpartition("_")
    if geo not in GEOMETRIES or mat not in MATERIALS:
        raise ValueError(f"unknown relighting configuration {name!r} (have: "
                         f"{', '.join(config_names(GEOMETRIES))})")
    return GEOMETRIES[geo], mat


# ----------------------------------------------------------------------------- assets

def _mesh_specs(geo: Geometry) -> dict:
    s, r = geo.knot
    return {"teapot": (f"teapot_r{geo.teapot_res}", meshes.teapot, dict(res=geo.teapot_res)),
            "knot": (f"knot_{s}x{r}", meshes.torus_knot, dict(n_seg=s, n_ring=r)),
            "plane": (f"plane_{geo.plane_n}", meshes.ground_plane,
                      dict(size=2.0, n=geo.plane_n, grading=0.4))}


def vertex_counts(geometry: str) -> dict:
    """``{shape id: vertices}`` of a geometry (from the generators' formulas, no meshing)."""
    geo = GEOMETRIES[geometry] if isinstance(geometry, str) else geometry
    s, r = geo.knot
    return {"teapot": teapot_vertex_count(geo.teapot_res), "knot": s * r, "plane": geo.plane_n ** 2}


_TEAPOT_VERTS = {}


def teapot_vertex_count(res: int) -> int:
    """Vertices of :func:`~.meshes.teapot` at resolution ``res`` (built once per res)."""
    if res not in _TEAPOT_VERTS:
        _TEAPOT_VERTS[res] = len(meshes.teapot(res=res)[0])
    return _TEAPOT_VERTS[res]


def relight_envmap_coeffs(order: int) -> np.ndarray:
    """SH coefficients ``[3, order²]`` (world z-up) of the configuration's band-limited map:
    a warm key lobe (elevation 40°, azimuth −135°), a cool fill (20°, 60°), a sky
    gradient and a dark ground; the lobes' width follows the order (κ = order²/4, at
    least 4), Hann-windowed and shifted to a minimum of 0.02."""
    kappa = max(4.0, order * order / 4.0)
    d = envmaps.elev_azim_direction
    return envmaps.design_bandlimited(
        order, lobes=[(d(40.0, -135.0), kappa, (4.0, 3.5, 2.8)), (d(20.0, 60.0), 0.6 * kappa, (0.5, 0.7, 1.1))],
        sky=(0.25, 0.32, 0.45), ground=(0.08, 0.07, 0.06), floor=0.02, window=True)


def asset_paths(geometry: str, asset_dir: str | None = None) -> dict:
    """Write (once) and return the asset files of a geometry: ``{'teapot', 'knot',
    'plane': PLY path, 'env': EXR path}`` (see the module docstring for where)."""
    geo = GEOMETRIES[geometry] if isinstance(geometry, str) else geometry
    if asset_dir is None:
        from ..diskcache import cache_dir
        asset_dir = os.path.join(cache_dir(), "scenegen")
    asset_dir = os.path.abspath(os.path.expanduser(asset_dir))
    os.makedirs(asset_dir, exist_ok=True)
    out = {}
    for sid, (stem, gen, kw) in _mesh_specs(geo).items():
        path = os.path.join(asset_dir, f"{stem}_v{GEN_VERSION}.ply")
        if not os.path.isfile(path):
            v, f, n = gen(**kw)
            write_atomically(path, lambda p: meshes.write_ply(p, v, f, n))
        out[sid] = path
    H, W = ENV_SHAPE
    path = os.path.join(asset_dir, f"env_relight_o{geo.order}_{H}x{W}_v{GEN_VERSION}.exr")
    if not os.path.isfile(path):
        c = relight_envmap_coeffs(geo.order)
        np.save(path[:-4] + "_sh.npy", c)
        img = envmaps.bandlimited_envmap(c, H, W)
        write_atomically(path, lambda p: envmaps.write_exr(p, img))
    out["env"] = path
    return out


# ----------------------------------------------------------------------------- scenes

def integrator_props(config: str, **extra) -> dict:
    """``shprt`` properties of the paper's setting: light, visibility and BRDF order all
    equal to the configuration's order, direct light (``max_depth = 2``, the paper's
    Table 2) (``extra`` added or overriding, e.g. ``method='gaunt'``)."""
    geo, _ = parse_config(config)
    n = geo.order
    return {"max_depth": 2, "light_order": n, "visibility_order": n, "brdf_order": n, **extra}


def _transforms():
    import mitsuba as mi
    T = mi.ScalarTransform4f
    return {"teapot": T().translate(list(TEAPOT_AT)).rotate([0, 0, 1], TEAPOT_ROT).scale(TEAPOT_SCALE),
            "knot": T().translate(list(KNOT_AT)).scale(KNOT_SCALE),
            "plane": T().scale(PLANE_SCALE)}


def relight_scene(config: str, res=(128, 96), spp: int = 1, asset_dir: str | None = None) -> dict:
    """The scene dict of a configuration (``<geometry>_<material>``, e.g.
    ``'n10_45k_glossy'``) at ``res`` = (width, height) pixels and ``spp`` samples
    per pixel, for ``mi.load_dict``. Shape ids ``teapot``, ``knot``, ``plane``; the
    envmap is ``env`` (identity ``to_world``)."""
    import mitsuba as mi
    geo, mat = parse_config(config)
    files = asset_paths(geo, asset_dir)
    T = mi.ScalarTransform4f
    W, H = (int(x) for x in res)
    tw = _transforms()
    scene = {
        "type": "scene",
        "camera": {"type": "perspective", "fov": CAMERA["fov"], "fov_axis": "x",
                   "to_world": T().look_at(origin=list(CAMERA["origin"]), target=list(CAMERA["target"]),
                                           up=list(CAMERA["up"])),
                   "sampler": {"type": "independent", "sample_count": int(spp)},
                   "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}}},
        ENV_ID: {"type": "envmap", "filename": files["env"]},
    }
    for sid in ("teapot", "knot", "plane"):
        bsdf = PLANE_BSDF if sid == "plane" else BSDFS[mat][sid]
        scene[sid] = {"type": "ply", "filename": files[sid], "to_world": tw[sid], "bsdf": dict(bsdf)}
    return scene


LAMP_ID = "lamp"
LAMP_RADIANCE = (20.0, 18.0, 15.0)
LAMP_PATH = (-0.6, 0.0, 0.6, 0.3, -0.3, 0.1, -0.1)     # x of the lamp's centre, frame k -> k mod 7


def lamp_transform(k: int):
    """The area light's ``to_world`` at frame ``k``: a 1 × 1 rectangle 2.6 above the
    ground, its centre at x = :data:`LAMP_PATH` [k mod 7], y = 0.2 x (frame 0 at
    x = -0.6; every frame a new place)."""
    import mitsuba as mi
    x = LAMP_PATH[int(k) % len(LAMP_PATH)]
    return mi.ScalarTransform4f().translate([x, 0.2 * x, 2.6]).scale(0.5)


def area_light_scene(config: str, res=(128, 96), spp: int = 1, asset_dir: str | None = None,
                     env_scale: float = 0.2) -> dict:
    """:func:`relight_scene` lit, as the paper's Fig. 8(b) is, by a rectangular ``area``
    light (shape id :data:`LAMP_ID`, facing down, radiance :data:`LAMP_RADIANCE`,
    placed by :func:`lamp_transform` (0)) above the objects, with the environment
    kept and dimmed by ``env_scale``."""
    d = relight_scene(config, res=res, spp=spp, asset_dir=asset_dir)
    d[ENV_ID]["scale"] = float(env_scale)
    d[LAMP_ID] = {"type": "rectangle", "to_world": lamp_transform(0), "flip_normals": True,
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": list(LAMP_RADIANCE)}}}
    return d


def _xml_bsdf(b: dict, indent: str) -> str:
    lines = [f'{indent}<bsdf type="{b["type"]}">']
    for k, v in b.items():
        if k == "type":
            continue
        if isinstance(v, dict):
            lines.append(f'{indent}    <rgb name="{k}" value="{", ".join(str(x) for x in v["value"])}"/>')
        elif isinstance(v, str):
            lines.append(f'{indent}    <string name="{k}" value="{v}"/>')
        else:
            lines.append(f'{indent}    <float name="{k}" value="{v}"/>')
    return "\n".join(lines + [f"{indent}</bsdf>"])


def write_relight_xml(config: str, path: str, res=(256, 192), spp: int = 1,
                      asset_dir: str | None = None) -> str:
    """Write a configuration's scene (:func:`relight_scene`) as a Mitsuba XML file with
    absolute asset paths; its ``shprt_*`` defaults give the paper's orders
    (:func:`integrator_props`), which ``python -m mi_shprod relight/render`` read.
    Returns ``path``."""
    geo, mat = parse_config(config)
    files = asset_paths(geo, asset_dir)
    W, H = (int(x) for x in res)
    c = CAMERA
    place = {"teapot": [f'<translate x="{TEAPOT_AT[0]}" y="{TEAPOT_AT[1]}" z="{TEAPOT_AT[2]}"/>',
                        f'<rotate z="1" angle="{TEAPOT_ROT}"/>', f'<scale value="{TEAPOT_SCALE}"/>'],
             "knot": [f'<translate x="{KNOT_AT[0]}" y="{KNOT_AT[1]}" z="{KNOT_AT[2]}"/>',
                      f'<scale value="{KNOT_SCALE}"/>'],
             "plane": [f'<scale value="{PLANE_SCALE}"/>']}
    props = integrator_props(config)
    out = ['<?xml version="1.0" encoding="utf-8"?>',
           f"<!-- relighting configuration {config} (mi_shprod.scenegen.relight; paper Table 2(a): "
           f"{geo.paper_scene}), {geo.vertices} vertices -->",
           '<scene version="3.0.0">',
           '    <default name="integrator" value="shprt"/>',
           f'    <default name="spp" value="{int(spp)}"/>',
           f'    <default name="resx" value="{W}"/>',
           f'    <default name="resy" value="{H}"/>']
    out += [f'    <default name="shprt_{k}" value="{v}"/>' for k, v in props.items()]
    out += ['    <integrator type="$integrator"/>',
            '    <sensor type="perspective" id="camera">',
            f'        <float name="fov" value="{c["fov"]}"/>',
            '        <string name="fov_axis" value="x"/>',
            '        <transform name="to_world">',
            f'            <lookat origin="{", ".join(map(str, c["origin"]))}" '
            f'target="{", ".join(map(str, c["target"]))}" up="{", ".join(map(str, c["up"]))}"/>',
            '        </transform>',
            '        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>',
            '        <film type="hdrfilm">',
            '            <integer name="width" value="$resx"/>',
            '            <integer name="height" value="$resy"/>',
            '            <rfilter type="box"/>',
            '        </film>',
            '    </sensor>',
            f'    <emitter type="envmap" id="{ENV_ID}">',
            f'        <string name="filename" value="{files["env"]}"/>',
            '    </emitter>']
    for sid in ("teapot", "knot", "plane"):
        bsdf = PLANE_BSDF if sid == "plane" else BSDFS[mat][sid]
        out += [f'    <shape type="ply" id="{sid}">',
                f'        <string name="filename" value="{files[sid]}"/>',
                '        <transform name="to_world">']
        out += [f"            {t}" for t in place[sid]]
        out += ['        </transform>', _xml_bsdf(bsdf, "        "), '    </shape>']
    out.append("</scene>")
    os.makedirs(os.path.dirname(os.path.abspath(path)) or ".", exist_ok=True)
    with open(path, "w") as fh:
        fh.write("\n".join(out) + "\n")
    return path


def paper_row(config: str) -> dict:
    """The paper's Table 2(a) numbers for a configuration's geometry (FPS of the
    traditional Gaunt, SHFFT and the paper's method), or {} for ``tiny``."""
    geo, _ = parse_config(config)
    return {"n10_45k": dict(paper_vertices=45488, paper_fps_trad=26.43, paper_fps_shfft=31.29,
                            paper_fps_ours=108.29),
            "n15_99k": dict(paper_vertices=98699, paper_fps_trad=1.45, paper_fps_shfft=4.41,
                            paper_fps_ours=15.83)}.get(geo.name, {})

