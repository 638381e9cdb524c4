"""Procedural test scenes for the SH-PRT integrator (no downloads).

* :mod:`.meshes`   -- icosphere, torus, graded ground plane, the Utah teapot
  (from :mod:`.teapot_data`), a binary PLY writer/reader.
* :mod:`.envmaps`  -- equirectangular EXR environment maps for Mitsuba's
  ``envmap``: exact SH band-limited maps (world z-up SH convention) and an HDR
  sky; the pixel <-> world-direction mapping (:func:`envmap_world_dirs`).
* :mod:`.relight`  -- the relighting benchmark's scenes (paper Table 2(a): about
  45k vertices at all orders 10 and 99k at all orders 15, diffuse and glossy, under
  a band-limited envmap, with a ground plane): scene dicts and XML files whose
  assets go to the cache folder, not to ``scenes/assets/``.
* :func:`generate_all` -- writes every asset that ``scenes/*.xml`` reference
  to ``scenes/assets/`` (``python -m mi_shprod.scenegen``). The output is
  deterministic (no random numbers are involved).

Assets (see ``scenes/README.md``): ``teapot.ply``, ``torus.ply``,
``sphere.ply``, ``plane.ply``, ``env_bl5.exr``, ``env_bl7.exr``,
``env_bl9_top.exr`` (+ ``<name>_sh.npy``: float64 ``[3, n²]`` coefficients,
world convention), ``env_sky.exr`` and ``manifest.json``.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from . import envmaps, meshes, relight, teapot_data  # noqa: F401
from .envmaps import (BANDLIMITED_PRESETS, bandlimited_envmap, design_bandlimited,  # noqa: F401
                      envmap_lookup, envmap_pixel_coords, envmap_world_dirs, sky_envmap,
                      write_exr)
from .meshes import ground_plane, icosphere, teapot, torus, write_ply  # noqa: F401

#: repository's scenes/ folder and its assets/ folder
SCENES_DIR = Path(__file__).resolve().parents[2] / "scenes"
ASSETS_DIR = SCENES_DIR / "assets"

#: mesh asset name -> (generator, kwargs)
MESH_SPECS = {
    "teapot": (teapot, dict(res=12)),
    "torus": (torus, dict(major=1.0, minor=0.35, n_major=48, n_minor=24)),
    "sphere": (icosphere, dict(level=3, radius=1.0)),
    "plane": (ground_plane, dict(size=2.0, n=51, grading=0.4)),
}
#: band-limited maps are H x W = 128 x 256, the sky 256 x 512
BL_SHAPE = (128, 256)
SKY_SHAPE = (256, 512)

SCENE_FILES = ("scene_a_diffuse.xml", "scene_a_sky.xml", "scene_b_glossy.xml",
               "scene_c_spheres.xml")


def generate_all(out_dir=None, verbose: bool = True) -> dict:
    """(Re)write every asset into ``out_dir`` (default ``scenes/assets``).

    Returns the manifest (also written as ``manifest.json``).
    """
    out = Path(out_dir) if out_dir is not None else ASSETS_DIR
    out.mkdir(parents=True, exist_ok=True)
    manifest = {"meshes": {}, "envmaps": {}}
    for name, (gen, kw) in MESH_SPECS.items():
        v, f, n = gen(**kw)
        path = out / f"{name}.ply"
        write_ply(path, v, f, n)
        lo, hi = v.min(0), v.max(0)
        manifest["meshes"][name] = dict(
            file=path.name, vertices=int(len(v)), faces=int(len(f)), params=kw,
            bbox=[np.round(lo, 6).tolist(), np.round(hi, 6).tolist()],
            boundary_loops=len(meshes.boundary_loops(f)),
            signed_volume=round(meshes.signed_volume(v, f), 6), bytes=path.stat().st_size)
    H, W = BL_SHAPE
    for name, (order, kw) in BANDLIMITED_PRESETS.items():
        c = design_bandlimited(order, **kw)
        img = bandlimited_envmap(c, H, W)
        path = out / f"{name}.exr"
        write_exr(path, img)
        np.save(out / f"{name}_sh.npy", c)
        manifest["envmaps"][name] = dict(
            file=path.name, sh_file=f"{name}_sh.npy", order=order, height=H, width=W,
            kind="bandlimited", min=float(img.min()), max=float(img.max()),
            bytes=path.stat().st_size)
    H, W = SKY_SHAPE
    img = sky_envmap(H, W)
    path = out / "env_sky.exr"
    write_exr(path, img)
    manifest["envmaps"]["env_sky"] = dict(file=path.name, height=H, width=W, kind="sky",
                                          sun_elev_deg=envmaps.SUN_ELEV,
                                          sun_azim_deg=envmaps.SUN_AZIM,
                                          min=float(img.min()), max=float(img.max()),
                                          bytes=path.stat().st_size)
    manifest["direction_mapping"] = (
        "bitmap pixel (row j, col i) of an HxW map -> emitter-local (Y-up) direction "
        "(sin(phi) sin(theta), cos(theta), -cos(phi) sin(theta)), theta = j*pi/(H-1), "
        "phi = (i+0.5)*2*pi/W; scenes use identity to_world, so local = world and "
        "SH coefficients are in the world z-up convention of mi_shprod.sh")
    with open(out / "manifest.json", "w") as fh:
        json.dump(manifest, fh, indent=1, sort_keys=True)
        fh.write("\n")
    if verbose:
        total = sum(p.stat().st_size for p in out.iterdir() if p.is_file())
        for k, m in manifest["meshes"].items():
            print(f"  {m['file']:<16} {m['vertices']:6d} vertices {m['faces']:6d} faces "
                  f"{m['bytes'] / 1024:8.1f} KiB")
        for k, m in manifest["envmaps"].items():
            print(f"  {m['file']:<16} {m['height']}x{m['width']} "
                  f"{'order ' + str(m['order']) if 'order' in m else 'sky':<8} "
                  f"range [{m['min']:.3g}, {m['max']:.3g}] {m['bytes'] / 1024:8.1f} KiB")
        print(f"  total {total / 1024 / 1024:.2f} MiB in {out}")
    return manifest
