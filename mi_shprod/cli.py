r"""The command line: ``python -m mi_shprod {render,demo,validate,relight,cache,fit-lighting}``.

* ``render SCENE.xml`` (:func:`render_file`): loads a scene file
  (``optimize=False``, so shape ids survive), renders it with ``shprt`` (the
  scene's own ``shprt`` integrator when it has one and nothing overrides it, else
  a new one with the scene file's ``shprt_*`` properties and the ``--set``
  values), writes an EXR and a PNG, prints the per-shape orders and grids and the
  time of every stage. ``--reference`` also renders Mitsuba's ``path`` integrator
  at the ``max_depth`` of the ``shprt`` integrator rendered (``path``'s meaning;
  default -1, all bounces) through :func:`mi_shprod.validation.reference`
  (``--ref-spp`` samples per pixel in all, split over ``--ref-seeds`` ≥ 2 seeds so
  the reference's own noise is known; cached on disk unless ``--no-ref-cache``) and
  prints the error and the speed ratio
  (:func:`mi_shprod.validation.report.reference_comparison`). Where that
  ``max_depth`` interreflects (-1 or ≥ 3), ``shprt`` renders once more with the same
  properties and ``max_depth = 2`` (direct light only; ``<out>_direct.exr/png``),
  and its error against the same reference is printed beside, so the output says
  what interreflection buys.
* ``demo`` (:func:`demo`): ``render`` of the default scene (scene (a) in
  :func:`mi_shprod.validation.scenes_dir`) with the reference. Where the scenes
  folder is missing (a non-editable install without ``$MI_SHPROD_SCENES``), it
  says where the scenes are expected and how to point at them, and renders the
  built-in scene :func:`demo_scene_dict` instead.
* ``validate [SCENE]``: :func:`mi_shprod.validation.side_by_side_report`, the
  README picture with its numbers: ``shprt`` with and without interreflection
  (``max_depth`` as the scene file sets it, and 2) over their differences from
  ``path`` at the same ``max_depth`` (SCENE: a file or a short name ``a``,
  ``a_sky``, ``b``, ``c``; default ``a``).
* ``relight SCENE.xml`` (:func:`relight_file`): an animation of the scene's one
  ``envmap`` emitter (:func:`envmap_param`) rotating ``--rotate`` degrees about
  ``--axis`` (default: :func:`~mi_shprod.validation.scenefiles.default_relight_axis`,
  the sky's zenith) over ``--frames`` frames, the Mitsuba way
  (``params = mi.traverse(scene); params['<env id>.to_world'] = R @ T0;
  params.update()``), rendered with ``shprt``, which rotates the projected lighting
  instead of re-projecting it. Writes a GIF (or one PNG per frame into a folder)
  and prints the frames per second of frames 2..N (frame 1, with the precomputation
  and kernel compilation, is reported on its own).
  ``--shading vertex`` shades per vertex (the integrator's ``shading``
  property). A scene without an envmap is a user error.
* ``cache [--info | --clear] [--dir DIR]``: :func:`mi_shprod.diskcache.command`
  (``--info``, the default: directory, entries, size, cap, oldest / newest use,
  temporary files left by killed writes; ``--clear``: deletes the cache's own
  entries and those temporary files only and prints them).
* ``fit-lighting SCENE.xml IMAGES... --order N``: inverse lighting
  (:mod:`mi_shprod.cli_fit`, :func:`mi_shprod.prt.fit.fit_lighting`).

Errors: the project's one definition, :func:`mi_shprod.validation.compare`
(``rel_mse`` = Σ(x − r)² / Σ r², ``psnr`` = 10 log10(peak² / MSE) on linear
radiance with peak = the reference's maximum over the pixels compared), over the
pixels wholly covered by objects (:attr:`~mi_shprod.validation.ShapeMap.objects`;
the background is the envmap itself). Times: ``shading`` is the integrator's own
``timings['shading']``, the one definition used everywhere.

User errors, of every command, are one line ``mi_shprod <command>: error:
<what is wrong and what is accepted>`` on stderr and exit status 2 (:func:`main`,
:func:`mi_shprod.validation.scenefiles.user_error`): argparse's own errors, a
missing, empty, binary or malformed scene file, one Mitsuba cannot load, a bad
``--set``, a variant ``shprt`` does not run on (scalar, spectral, polarized, cuda
without a GPU), an output path that cannot be written, and the errors ``shprt``
raises for what it was given (e.g. a scene without emitters; ``mi.render`` wraps
them, their cause is reported). Everything a command can check without rendering
(options, output path, scene file) is checked before it renders. Anything else is
a bug and keeps its traceback.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from . import cli_fit, validation as V
from .diskcache import write_atomically
from .validation.prt_renders import integrator_properties
from .validation.report import reference_comparison
from .validation.scenefiles import (UsageError, check_output, check_scene_file,  # noqa: F401
                                   default_relight_axis, demo_scene_dict, envmap_param, envmap_up,
                                   load_scene_file, pick_variant, user_error)

PROG = "python -m mi_shprod"


# ---------------------------------------------------------------------------
# images, output paths, properties

srgb = V.srgb


IMAGE_EXTS = (".exr", ".png")


def check_image_path(path: str, option: str = "-o") -> str:
    """``path`` if its extension is one :func:`write_images` writes, else a UsageError."""
    ext = os.path.splitext(path)[1].lower()
    if ext not in IMAGE_EXTS:
        raise UsageError(f"{option} {path}: unsupported image extension {ext or '(none)'!r}; "
                         f"use {' or '.join(IMAGE_EXTS)}")
    return path


def _write_atomic(bitmap, path: str):
    """Write a Bitmap so that a failed write leaves no partial file
    (:func:`mi_shprod.diskcache.write_atomically`)."""
    write_atomically(path, bitmap.write)


def write_images(img, path: str, aovs=()) -> tuple[str, str]:
    """Write ``img`` (an array or an estimate) as linear EXR (with the AOV channels
    ``aovs`` after R, G, B [, A] when the image has them) and as a tonemapped sRGB
    8-bit PNG, chosen by ``path``'s extension (``.exr`` or ``.png``), with the other
    format next to it; both atomically. Returns ``(exr, png)`` paths."""
    import mitsuba as mi
    check_image_path(path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    stem = os.path.splitext(path)[0]
    exr, png = stem + ".exr", stem + ".png"
    full = np.ascontiguousarray(V.as_image(img).astype(np.float32))
    arr = np.ascontiguousarray(full[..., :3])
    names = ["R", "G", "B"] + (["A"] if full.shape[-1] == 4 + len(aovs) else []) + list(aovs)
    _write_atomic(mi.Bitmap(full, mi.Bitmap.PixelFormat.MultiChannel, channel_names=names)
                  if aovs and len(names) == full.shape[-1] else mi.Bitmap(arr), exr)
    disp = np.ascontiguousarray((srgb(arr) * 255.0 + 0.5).astype(np.uint8))
    _write_atomic(mi.Bitmap(disp, pixel_format=mi.Bitmap.PixelFormat.RGB), png)
    return exr, png


def parse_props(items) -> dict:
    """``--set NAME=VALUE`` items, typed by the property table
    (:func:`mi_shprod.prt.plan.properties.convert`)."""
    from .prt.plan.properties import convert
    out = {}
    for it in items or []:
        if "=" not in it:
            raise UsageError(f"--set expects NAME=VALUE, got {it!r}")
        k, v = it.split("=", 1)
        try:
            out[k.strip()] = convert(k.strip(), v)
        except ValueError as ex:
            raise UsageError(f"--set {it}: {ex}") from None
    return out


def parse_params(items) -> dict:
    """``--param NAME=VALUE`` scene load parameters (strings, as Mitsuba takes them)."""
    out = {}
    for it in items or []:
        if "=" not in it:
            raise UsageError(f"--param expects NAME=VALUE, got {it!r}")
        k, v = it.split("=", 1)
        out[k.strip()] = v
    return out


def _positive_int(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer (>= 1), got {v}")
    return v


# ---------------------------------------------------------------------------
# render

def _integrator(scene, props: dict):
    """The scene's own ``shprt`` integrator when it has one and ``props`` is empty,
    else a new one with ``props`` (checked first, so a bad value is one clear line)."""
    import mitsuba as mi
    from .prt.integrator import integrator_class
    from .prt.plan.properties import Config
    own = scene.integrator()
    if isinstance(own, integrator_class()) and not props:
        return own
    try:
        Config(props)
    except ValueError as ex:
        raise UsageError(str(ex)) from None
    return mi.load_dict({"type": "shprt", **props})


def _stage_lines(integ, seconds):
    t = integ.timings
    keys = [("precompute.lighting", "lighting projection"), ("precompute.brdf", "BRDF orders"),
            ("precompute.visibility", "visibility precompute"), ("prepare", "precompute total"),
            ("shading", "shading (render)")]
    lines = [f"  {label:<24} {t[k]:8.3f} s" for k, label in keys if k in t]
    lines.append(f"  {'total (shprt)':<24} {seconds:8.3f} s")
    return lines


def _start(variant, out_stream=None, quiet=False):
    """A command's printer and the variant it set: ``(say, variant)``."""
    import mitsuba as mi
    stream = out_stream or sys.stdout

    def say(*a):
        if not quiet:
            print(*a, file=stream, flush=True)

    v = pick_variant(variant)
    mi.set_variant(v)
    from .prt.common import logs
    logs.echo_errors = False            # the command prints its errors itself, one line on stderr
    return say, v


REF_SEEDS_WHY = "the reference's own noise is estimated from the spread between its seeds' renders"


def check_reference(ref_spp: int, ref_seeds: int):
    """The reference's sample split (:func:`mi_shprod.validation.split_spp`) as asked:
    at least 2 seeds (:data:`REF_SEEDS_WHY`) and at least one sample for each of 2 of
    them; a UsageError otherwise (``split_spp`` would quietly raise either to 2)."""
    if int(ref_seeds) < 2:
        raise UsageError(f"--ref-seeds {ref_seeds}: the reference needs >= 2 seeds ({REF_SEEDS_WHY})")
    if int(ref_spp) < 2:
        raise UsageError(f"--ref-spp {ref_spp}: the reference needs >= 2 samples per pixel in all "
                         "(at least one for each of >= 2 seeds)")


def _file_props(path) -> dict:
    """A scene file's ``shprt_*`` defaults (:func:`mi_shprod.validation.prt_properties`);
    a bad one is a UsageError."""
    if not str(path).endswith(".xml"):
        return {}
    try:
        return V.prt_properties(path)
    except ValueError as ex:
        raise UsageError(str(ex)) from None


def render_file(scene_path, out: str | None = None, spp: int | None = None,
                variant: str | None = None, reference: bool = False, ref_spp: int = 1024,
                ref_seeds: int = 4, ref_cache: bool = True, props: dict | None = None,
                out_stream=None, quiet: bool = False, name: str | None = None) -> dict:
    """Render one scene with ``shprt`` (and, with ``reference``, the path-traced
    reference); returns a report dict. ``scene_path``: a scene file, or a scene dict
    (then ``name`` names the outputs). See the module docstring."""
    import mitsuba as mi
    import drjit as dr
    is_file = isinstance(scene_path, (str, os.PathLike))
    if reference:
        check_reference(ref_spp, ref_seeds)
    name = name or (os.path.basename(scene_path) if is_file else "scene")
    out = out or os.path.join("out", os.path.splitext(name)[0] + ".exr")
    stem = os.path.splitext(check_image_path(out))[0]      # all before any rendering
    check_output(out, also=[stem + ".exr", stem + ".png"] + (
        [stem + x for x in ("_ref.exr", "_ref.png", "_direct.exr", "_direct.png")] if reference else []))
    if is_file:
        check_scene_file(scene_path)
    say, v = _start(variant, out_stream, quiet)
    t0 = time.perf_counter()
    scene = load_scene_file(scene_path) if is_file else V.load_scene(scene_path)
    t_load = time.perf_counter() - t0
    # shprt properties the scene file keeps as <default name="shprt_NAME" .../>
    # (see scenes/README.md), overridden by explicit props
    file_props = _file_props(scene_path) if is_file else {}
    used = {**file_props, **(props or {})}
    integ = _integrator(scene, used)
    film = scene.sensors()[0].film()
    W, H = (int(x) for x in film.crop_size())
    spp_eff = spp or scene.sensors()[0].sampler().sample_count()
    say(f"mi_shprod: {name} | variant {v} | {W}x{H} px, {spp_eff} spp | scene load {t_load:.2f} s")
    t0 = time.perf_counter()
    img = np.array(mi.render(scene, integrator=integ, spp=spp_eff, seed=0))
    dr.sync_thread()
    secs = time.perf_counter() - t0
    say(integ.last_summary)
    say("stages:")
    for line in _stage_lines(integ, secs):
        say(line)
    exr, png = write_images(img, out, aovs=integ.aov_names())
    say(f"wrote {exr} and {png}")
    report = {"scene": scene_path if is_file else name, "variant": v, "spp": spp_eff,
              "timings": dict(integ.timings), "seconds": secs, "out": [exr, png],
              "summary": integ.last_summary}
    if reference:                       # path at integ's max_depth; with interreflection also max_depth=2
        own = used or integrator_properties(scene_path)      # the props integ was made with
        report.update(reference_comparison(say, scene_path, scene, img, integ, own, spp_eff, secs, stem,
                                           write_images, ref_spp, ref_seeds, ref_cache))
    return report


# ---------------------------------------------------------------------------
# demo

def demo(spp: int = 16, ref_spp: int = 1024, variant: str | None = None, out: str | None = None,
         ref_seeds: int = 4, ref_cache: bool = True) -> dict:
    """The README's main job: render the default scene (scene (a)) with shprt and
    compare with the path tracer at the same ``max_depth`` (default -1: all bounces),
    and with shprt without interreflection (``max_depth = 2``); prints orders, grids,
    times and errors. Falls back to :func:`demo_scene_dict`, saying so, where the scenes are
    not found."""
    out = out or os.path.join("out", "demo.exr")
    kw = dict(out=out, spp=spp, variant=variant, reference=True, ref_spp=ref_spp, ref_seeds=ref_seeds,
              ref_cache=ref_cache)
    try:
        path = V.scene_file(None)
    except V.ScenesNotFound as ex:
        print(f"mi_shprod: {ex}; rendering the built-in demo scene instead", file=sys.stderr, flush=True)
        import mitsuba as mi
        mi.set_variant(pick_variant(variant))
        return render_file(demo_scene_dict(), name="demo_scene", **kw)
    return render_file(path, **kw)


# ---------------------------------------------------------------------------
# validate

def validate(scene=None, output=None, spp=None, ref_spp=256, seeds=8, variant=None, params=None) -> dict:
    """``python -m mi_shprod validate``: :func:`mi_shprod.validation.side_by_side_report`."""
    import matplotlib
    import mitsuba as mi
    if int(seeds) < 2:
        raise UsageError(f"--seeds {seeds}: the reference needs >= 2 seeds ({REF_SEEDS_WHY})")
    path = check_scene_file(V.scene_file(scene))
    output = output or os.path.join(V.ROOT, "docs", "images", "side_by_side.png")
    check_output(output, also=[os.path.splitext(output)[0] + ".txt"])     # before any rendering
    mi.set_variant(pick_variant(variant or "llvm_ad_rgb"))
    matplotlib.use("Agg")
    return V.side_by_side_report(path, output, spp=spp, ref_spp=ref_spp,
                                 ref_seeds=V.seed_list(seeds), **(params or {}))


# ---------------------------------------------------------------------------
# relight

def _rgb8(img, exposure: float = 1.0) -> np.ndarray:
    arr = np.asarray(V.as_image(img), dtype=np.float64)[..., :3] * float(exposure)
    return (srgb(arr) * 255.0 + 0.5).astype(np.uint8)


def write_animation(frames, out: str, fps: float = 24.0) -> tuple[str, str]:
    """``frames`` (uint8 [H, W, 3] sRGB) as a looping GIF at ``out`` through Pillow;
    where Pillow is missing or ``out`` does not end in ``.gif``, as PNG files
    ``frame_0000.png``, ... in a folder (``out`` without ``.gif`` and with
    ``_frames``, or ``out`` itself). Returns ``(kind, path, frames stored)``, kind
    ``'gif'`` or ``'png'`` (Pillow merges identical consecutive GIF frames, adding
    their durations, so a GIF may store fewer), and says on stderr why PNG frames
    were written instead of a GIF."""
    import mitsuba as mi
    out = os.fspath(out)
    if out.lower().endswith(".gif"):
        try:
            from PIL import Image
        except ImportError:
            folder = out[:-4] + "_frames"
            print(f"mi_shprod: Pillow is not installed, so no GIF was written: writing {len(frames)} PNG "
                  f"frames to {folder}/ instead (pip install pillow for the GIF)", file=sys.stderr, flush=True)
        else:
            os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
            ims = [Image.fromarray(np.ascontiguousarray(f)) for f in frames]
            ims[0].save(out, save_all=True, append_images=ims[1:], duration=max(1, round(1000.0 / fps)),
                        loop=0)
            with Image.open(out) as im:
                stored = int(getattr(im, "n_frames", 1))
            return "gif", out, stored
    else:
        folder = out
    os.makedirs(folder, exist_ok=True)
    for i, f in enumerate(frames):
        mi.Bitmap(np.ascontiguousarray(f), pixel_format=mi.Bitmap.PixelFormat.RGB).write(
            os.path.join(folder, f"frame_{i:04d}.png"))
    return "png", folder, len(frames)


def relight_file(scene_path, out: str | None = None, frames: int = 72, rotate: float = 360.0,
                 axis=None, shading: str | None = None, spp: int | None = None,
                 variant: str | None = None, props: dict | None = None, params: dict | None = None,
                 gif_fps: float = 24.0, exposure: float = 1.0, progress: bool = True,
                 out_stream=None, quiet: bool = False) -> dict:
    """``python -m mi_shprod relight``: render ``frames`` frames of ``scene_path``
    with its envmap rotated by ``rotate * i / frames`` degrees about ``axis`` (frame
    i = 0..frames-1; ``None``: the envmap's own up axis, :func:`envmap_up`, so the sky
    turns about its zenith), write the animation (:func:`write_animation`) and print
    the FPS; returns a report dict (``axis`` used, ``fps`` over frames 2..N,
    ``first_s``, per-frame ``frame_s``, ``lighting_s``, ``shading_s``, ``image_s``,
    ``relit`` frames). Output path, scene file and options are checked before
    anything renders."""
    import mitsuba as mi
    import drjit as dr
    if int(frames) < 1:
        raise UsageError(f"--frames must be >= 1, got {frames}")
    if axis is not None:
        ax = [float(x) for x in axis]
        if len(ax) != 3 or not any(ax):
            raise UsageError(f"--axis expects X,Y,Z (not all 0), got {axis!r}")
    extra = {} if shading is None else {"shading": shading}
    name = os.path.basename(scene_path)
    out = os.fspath(out or os.path.join("out", os.path.splitext(name)[0] + "_relight.gif"))
    check_output(out, folder=not out.lower().endswith(".gif"))          # all before any rendering
    check_scene_file(scene_path)
    say, v = _start(variant, out_stream, quiet)
    scene = load_scene_file(scene_path, **(params or {}))
    env, key = envmap_param(scene)
    integ = _integrator(scene, {**_file_props(scene_path), **(props or {}), **extra})
    film = scene.sensors()[0].film()
    W, H = (int(x) for x in film.crop_size())
    spp_eff = spp or scene.sensors()[0].sampler().sample_count()
    mp = mi.traverse(scene)
    T0 = mi.Transform4f(mp[key])
    if axis is None:                    # the file's relight_axis, else the envmap's up axis
        ax, source = default_relight_axis(scene_path, T0)
    shown = ", ".join(f"{round(x, 6) + 0.0:g}" for x in ax)
    say(f"mi_shprod relight: {name} | variant {v} | {W}x{H} px, {spp_eff} spp | {frames} frames, "
        f"{rotate:g} deg about ({shown}){f' ({source})' if axis is None else ''} of envmap '{key}'"
        + (f" | shading {extra['shading']}" if "shading" in extra else ""))

    def render(i):
        t0 = time.perf_counter()
        if i > 0:
            mp[key] = mi.Transform4f().rotate(ax, float(rotate) * i / int(frames)) @ T0
            mp.update()
        img = mi.render(scene, integrator=integ, spp=spp_eff, seed=0)
        t1 = time.perf_counter()
        arr = np.array(img)
        dr.sync_thread()
        t2 = time.perf_counter()
        return arr, t2 - t0, t2 - t1

    imgs, rec = [], []
    try:
        arr, first, _ = render(0)
        imgs.append(_rgb8(arr, exposure))
        say(f"frame 1 (precomputation + kernel compilation): {first:.3f} s "
            f"(precompute {integ.timings.get('prepare', 0.0):.3f} s)")
        bar = None
        if frames > 1 and progress and not quiet:
            from tqdm import tqdm
            bar = tqdm(total=frames - 1, desc="relight", unit="frame", file=sys.stderr, leave=False)
        t_loop = time.perf_counter()
        for i in range(1, int(frames)):
            arr, secs, t_img = render(i)
            tm, ch = integ.timings, integ.changes      # ch: what this frame redid (typed)
            changed = not ch.none                      # else the plan (and its timings) are the last frame's
            rec.append(dict(frame_s=secs, shading_s=float(tm.get("shading", 0.0)), image_s=t_img,
                            lighting_s=float(tm.get("precompute.lighting", 0.0)) if changed else 0.0,
                            relit=changed and ch.lighting.relit, unchanged=not changed))
            imgs.append(_rgb8(arr, exposure))
            if bar is not None:
                bar.update(1)
        loop = time.perf_counter() - t_loop
        if bar is not None:
            bar.close()
    finally:
        mp[key] = T0
        mp.update()
    kind, where, stored = write_animation(imgs, out, gif_fps)
    report = {"scene": scene_path, "variant": v, "frames": int(frames), "spp": spp_eff, "first_s": first,
              "axis": tuple(ax),
              "out": where, "kind": kind, "stored_frames": stored, "timings": dict(integ.timings)}
    if rec:
        n = len(rec)
        med = lambda k: float(np.median([r[k] for r in rec]))  # noqa: E731
        fps = n / loop
        relit = sum(r["relit"] for r in rec)
        say(f"FPS {fps:.2f}: frames 2-{frames} ({n} frames) in {loop:.3f} s, excluding frame 1's "
            f"precomputation; per frame (median): lighting {1e3 * med('lighting_s'):.2f} ms, shading "
            f"{med('shading_s'):.4f} s, image {1e3 * med('image_s'):.2f} ms, frame {med('frame_s'):.4f} s; "
            f"lighting rotated (not re-projected) in {relit}/{n} frames"
            + (f" ({sum(r['unchanged'] for r in rec)} frames saw no change)" if any(r["unchanged"] for r in rec)
               else ""))
        report.update(fps=fps, loop_s=loop, relit=relit, per_frame=rec)
    else:
        say("FPS: n/a (one frame: only the first frame, which holds the precomputation)")
        report.update(fps=None, relit=0, per_frame=[])
    merged = (f"; the GIF stores {stored}: Pillow merged identical consecutive frames, same playback"
              if stored != len(imgs) else "")
    say(f"wrote {where} ({len(imgs)} frames{', GIF' if kind == 'gif' else ', PNG files'}{merged})")
    return report


# ---------------------------------------------------------------------------
# cache

def cache_command(clear: bool = False, directory: str | None = None, out_stream=None) -> dict:
    """``python -m mi_shprod cache``: :func:`mi_shprod.diskcache.command`, printed."""
    from .diskcache import command
    try:
        lines, result = command(clear, directory)
    except (ValueError, OSError) as ex:
        raise UsageError(str(ex)) from None
    print("\n".join(lines), file=out_stream or sys.stdout, flush=True)
    return result


# ---------------------------------------------------------------------------
# argument parsing

class _Parser(argparse.ArgumentParser):
    """argparse with its errors as :class:`UsageError` (one line, the command named)
    instead of its usage text and ``exit(2)``: so every user error of every command
    goes through :func:`main`'s one handler."""

    def error(self, message):
        cmd = self.prog[len(PROG):].strip() or None
        raise UsageError(f"{message} (see {self.prog} --help)", command=cmd)


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog=PROG, description="SH PRT rendering with generalized SH products (Mitsuba 3).")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("render", help="render a scene file with the shprt integrator")
    r.add_argument("scene", help="Mitsuba scene XML")
    r.add_argument("-o", "--output", help="output image, .exr (linear) or .png (sRGB 8-bit); the other format "
                                          "is written next to it; default out/<scene>.exr")
    r.add_argument("--spp", type=_positive_int, help="samples per pixel >= 1 (default: the scene's sampler)")
    r.add_argument("--variant", help=VARIANT_HELP)
    r.add_argument("--reference", action="store_true",
                   help="also render path at shprt's max_depth (and, where that interreflects, shprt at "
                        "max_depth=2) and print relative MSE, PSNR and speed ratio")
    _reference_args(r)
    r.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="shprt property, e.g. --set brdf_orders='teapot:11' --set method=gaunt "
                        "(replaces the scene's integrator)")
    r.add_argument("-q", "--quiet", action="store_true")
    d = sub.add_parser("demo", help="render the default scene and compare with the path tracer")
    d.add_argument("--spp", type=_positive_int, default=16, help="shprt samples per pixel (default 16)")
    _reference_args(d)
    d.add_argument("--variant", help=VARIANT_HELP)
    d.add_argument("-o", "--output", help="output EXR (default out/demo.exr)")
    v = sub.add_parser("validate", help="PRT | path-traced reference | difference picture with its numbers")
    v.add_argument("scene", nargs="?", help="scene file or short name a, a_sky, b, c (default a)")
    v.add_argument("-o", "--output", help="PNG (default docs/images/side_by_side.png; numbers in .txt next to it)")
    v.add_argument("--spp", type=_positive_int, help="shprt samples per pixel (default: the scene's)")
    v.add_argument("--ref-spp", type=_positive_int, default=256, help="reference spp per seed (default 256)")
    v.add_argument("--seeds", type=_seed_count, default=8,
                   help=f"number of reference seeds, >= 2: {REF_SEEDS_WHY} (default 8)")
    v.add_argument("--variant", help="Mitsuba variant (default llvm_ad_rgb)")
    v.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="scene load parameter, e.g. resx=128")
    rl = sub.add_parser("relight", help="animation of the scene's envmap rotating (GIF), with the FPS")
    rl.add_argument("scene", help="Mitsuba scene XML with one envmap emitter")
    rl.add_argument("--frames", type=_positive_int, default=72, help="frames (default 72)")
    rl.add_argument("--rotate", type=float, default=360.0,
                    help="degrees the envmap turns over all frames (default 360: frame i at 360*i/frames)")
    rl.add_argument("--axis", type=_axis, default=None,
                    help="rotation axis X,Y,Z in world space (default: the envmap's own up axis, its to_world "
                         "applied to its local +Y, so the sky turns about its zenith: 0,1,0 for an envmap "
                         "without to_world; a scene file may declare <default name=\"relight_axis\" "
                         "value=\"X,Y,Z\"/> for an envmap painted in world axes)")
    rl.add_argument("-o", "--output", help="output GIF (default out/<scene>_relight.gif); a name without "
                                           ".gif is a folder of PNG frames")
    rl.add_argument("--shading", choices=("pixel", "vertex"),
                    help="shprt shading mode: per pixel, or per mesh vertex, interpolated (default: the "
                         "integrator's)")
    rl.add_argument("--spp", type=_positive_int, help="samples per pixel (default: the scene's sampler)")
    rl.add_argument("--variant", help=VARIANT_HELP)
    rl.add_argument("--set", action="append", metavar="NAME=VALUE", help="shprt property (as for render)")
    rl.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="scene load parameter, e.g. resx=128")
    rl.add_argument("--gif-fps", type=float, default=24.0, help="playback rate of the GIF, > 0 (default 24)")
    rl.add_argument("--exposure", type=float, default=1.0, help="linear exposure before sRGB (default 1)")
    rl.add_argument("--no-progress", action="store_true", help="no progress bar")
    rl.add_argument("-q", "--quiet", action="store_true")
    c = sub.add_parser("cache", help="show (--info) or empty (--clear) the disk cache")
    g = c.add_mutually_exclusive_group()
    g.add_argument("--info", action="store_true",
                   help="directory, entries, size, cap, times, temporary files of interrupted writes (default)")
    g.add_argument("--clear", action="store_true",
                   help="delete the cache's entries and the temporary files of interrupted writes")
    c.add_argument("--dir", help="cache directory (default: $MI_SHPROD_CACHE, else "
                                 "$XDG_CACHE_HOME/mi_shprod, else ~/.cache/mi_shprod)")
    cli_fit.add_parser(sub, _positive_int, VARIANT_HELP)
    return ap


VARIANT_HELP = "Mitsuba variant, llvm_* or cuda_* RGB/mono (default: cuda_ad_rgb if available, else llvm_ad_rgb)"


def _axis(text):
    try:
        ax = tuple(float(x) for x in text.split(","))
    except ValueError:
        ax = ()
    if len(ax) != 3 or not any(ax) or not all(np.isfinite(ax)):
        raise argparse.ArgumentTypeError(f"expects X,Y,Z (three finite numbers, not all 0), got {text!r}")
    return ax


def _seed_count(text):
    v = _positive_int(text)
    if v < 2:
        raise argparse.ArgumentTypeError(f"needs >= 2 seeds ({REF_SEEDS_WHY}), got {v}")
    return v


def _reference_args(p):
    p.add_argument("--ref-spp", type=_positive_int, default=1024,
                   help="reference samples per pixel in all, >= 2 (default 1024)")
    p.add_argument("--ref-seeds", type=_seed_count, default=4,
                   help=f"reference renders (seeds) the samples are split over, >= 2: {REF_SEEDS_WHY}; fewer "
                        "when --ref-spp is smaller (default 4)")
    p.add_argument("--no-ref-cache", action="store_true", help="render the reference even if it is cached")


def _run(a):
    if a.cmd == "render":
        render_file(a.scene, out=a.output, spp=a.spp, variant=a.variant, reference=a.reference,
                    ref_spp=a.ref_spp, ref_seeds=a.ref_seeds, ref_cache=not a.no_ref_cache,
                    props=parse_props(a.set), quiet=a.quiet)
    elif a.cmd == "relight":
        if not a.gif_fps > 0:
            raise UsageError(f"--gif-fps must be > 0, got {a.gif_fps}")
        relight_file(a.scene, out=a.output, frames=a.frames, rotate=a.rotate, axis=a.axis,
                     shading=a.shading, spp=a.spp, variant=a.variant, props=parse_props(a.set),
                     params=parse_params(a.param), gif_fps=a.gif_fps, exposure=a.exposure,
                     progress=not a.no_progress, quiet=a.quiet)
    elif a.cmd == "cache":
        from .prt.common import logs  # noqa: F401  (the cache's warnings, e.g. a bad cap, reach stderr)
        cache_command(clear=a.clear, directory=a.dir)
    elif a.cmd == "fit-lighting":
        cli_fit.run(a)
    elif a.cmd == "demo":
        demo(spp=a.spp, ref_spp=a.ref_spp, variant=a.variant, out=a.output, ref_seeds=a.ref_seeds,
             ref_cache=not a.no_ref_cache)
    else:
        validate(a.scene, a.output, spp=a.spp, ref_spp=a.ref_spp, seeds=a.seeds, variant=a.variant,
                 params=parse_params(a.param))


def main(argv=None) -> int:
    """The command line; every user error (:func:`user_error`, argparse's included) is
    one line ``mi_shprod <command>: error: <message>`` on stderr and exit status 2."""
    argv = sys.argv[1:] if argv is None else list(argv)
    cmd = next((x for x in argv if not x.startswith("-")), None)
    try:
        a = build_parser().parse_args(argv)
        cmd = a.cmd
        _run(a)
    except BaseException as ex:         # noqa: B902 - UsageError is a SystemExit
        msg = user_error(ex)
        if msg is None:
            raise
        cmd = getattr(ex, "command", None) or cmd
        line = " ".join(msg.split())
        print(f"mi_shprod{' ' + cmd if cmd else ''}: error: {line}", file=sys.stderr, flush=True)
        return 2
    return 0
