r"""``python -m mi_shprod fit-lighting SCENE.xml IMAGES... --order N``: inverse
lighting from files (:func:`fit_lighting_files`).

Loads the scene (its sensors are the views, in order), reads one image per
sensor (EXR or anything ``mi.Bitmap`` reads; linear radiance), runs
:func:`mi_shprod.prt.fit.fit_lighting` with a progress bar and writes, into
``--out`` (default ``out/fit_lighting``): ``coeffs.npy`` (the SH coefficients
``[3, n²]``, loadable by ``shenv``'s ``filename``), ``env.exr`` / ``env.png`` (the
recovered environment as an equirectangular map in ``envmap`` layout),
``loss.png`` (the loss per iteration, log scale), ``albedo.json`` with
``--albedo``, and prints the final loss and the time. User errors (a count of
images that differs from the scene's sensors, a wrong image size, a bad order)
are one line and exit status 2, as for every command (:mod:`mi_shprod.cli`).

Layer: tooling (beside :mod:`mi_shprod.cli`, which registers the command).
"""
from __future__ import annotations

import argparse
import json
import os
import sys


def add_parser(sub, positive_int, variant_help):
    f = sub.add_parser("fit-lighting", help="recover the SH environment (and albedos) of a known scene from "
                                            "images of it (shprt's exact lighting gradient + Adam)")
    f.add_argument("scene", help="Mitsuba scene XML: known geometry, BSDFs and one sensor per image")
    f.add_argument("images", nargs="+", help="one image per sensor of the scene, in order (EXR: linear radiance)")
    f.add_argument("--order", type=positive_int, required=True, help="SH order n of the environment (n² per channel)")
    f.add_argument("--albedo", action="store_true", help="also fit the diffuse reflectances")
    f.add_argument("--iterations", type=positive_int, default=40, help="Adam iterations (default 40)")
    f.add_argument("--lr", type=float, help="learning rate (default: a tenth of the initial brightness)")
    f.add_argument("--spp", type=positive_int, default=2, help="samples per pixel per iteration (default 2)")
    f.add_argument("--out", default=os.path.join("out", "fit_lighting"), help="output folder "
                                                                           "(default out/fit_lighting)")
    f.add_argument("--variant", help=variant_help)
    f.add_argument("--no-progress", action="store_true", help="no progress bar")
    f.add_argument("-q", "--quiet", action="store_true")
    return f


def run(a):
    return fit_lighting_files(a.scene, a.images, a.order, albedo=a.albedo, iterations=a.iterations, lr=a.lr,
                              spp=a.spp, out=a.out, variant=a.variant, progress=not a.no_progress,
                              quiet=a.quiet)


def _plot_loss(losses, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(5, 3.2), dpi=100)
    ax.semilogy(range(1, len(losses) + 1), losses)
    ax.set_xlabel("iteration")
    ax.set_ylabel("loss (mean squared error)")
    ax.set_title("fit-lighting")
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def fit_lighting_files(scene_path, image_paths, order, albedo=False, iterations=40, lr=None, spp=2,
                       out=os.path.join("out", "fit_lighting"), variant=None, progress=True, quiet=False,
                       out_stream=None) -> dict:
    """The ``fit-lighting`` command (module docstring); returns a report dict
    (``coeffs``, ``losses``, ``seconds``, ``files``)."""
    from .validation.scenefiles import (UsageError, check_output, check_scene_file, load_scene_file,
                                        pick_variant)
    stream = out_stream or sys.stdout

    def say(*x):
        if not quiet:
            print(*x, file=stream, flush=True)
    check_scene_file(scene_path)
    for p in image_paths:
        if not os.path.isfile(p):
            raise UsageError(f"image {p!r} does not exist")
    if os.path.isfile(out):
        raise UsageError(f"--out {out}: is a file; give a folder")
    check_output(out, option="--out", folder=True)
    import mitsuba as mi
    import numpy as np
    mi.set_variant(pick_variant(variant))
    from .prt.common import logs
    logs.echo_errors = False
    from .prt.fit import envmap_image, fit_lighting
    scene = load_scene_file(scene_path)
    n_s = len(scene.sensors())
    if n_s != len(image_paths):
        raise UsageError(f"{len(image_paths)} image(s) given but the scene has {n_s} sensor(s): give one "
                         "image per sensor, in the scene's order")
    try:
        images = [np.array(mi.Bitmap(p).convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.Float32,
                                                srgb_gamma=False)) for p in image_paths]
    except RuntimeError as ex:
        raise UsageError(f"cannot read the images: {ex}") from None
    say(f"mi_shprod fit-lighting: {scene_path} | {n_s} view(s) | order {order} | "
        f"{iterations} iterations{' | with albedo' if albedo else ''}")
    try:
        r = fit_lighting(scene, images, order, albedo=albedo, iterations=iterations, lr=lr, spp=spp,
                         progress=progress and not quiet)
    except ValueError as ex:
        raise UsageError(str(ex)) from None
    os.makedirs(out, exist_ok=True)
    files = {"coeffs": os.path.join(out, "coeffs.npy"), "env_exr": os.path.join(out, "env.exr"),
             "env_png": os.path.join(out, "env.png"), "loss": os.path.join(out, "loss.png")}
    np.save(files["coeffs"], r.coeffs)
    env = envmap_image(r.coeffs, 64)
    mi.Bitmap(env).write(files["env_exr"])
    png = np.clip(env / max(float(np.percentile(env, 99)), 1e-12), 0, 1)
    mi.Bitmap(png.astype(np.float32)).convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8,
                                              srgb_gamma=True).write(files["env_png"])
    _plot_loss(r.losses or [float("nan")], files["loss"])
    if albedo:
        files["albedo"] = os.path.join(out, "albedo.json")
        with open(files["albedo"], "w") as f:
            json.dump({k: np.asarray(v).reshape(-1).tolist() for k, v in r.albedo.items()}, f, indent=1)
    final = r.losses[-1] if r.losses else float("nan")
    say(f"final loss {final:.4g} (first {r.losses[0]:.4g}) | {r.seconds:.2f} s in all, "
        f"{1000 * r.seconds_per_iteration:.1f} ms per iteration")
    say("wrote " + ", ".join(files.values()))
    return {"coeffs": r.coeffs, "losses": r.losses, "seconds": r.seconds, "files": files,
            "albedo": r.albedo}
