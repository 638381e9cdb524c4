r"""Validation of ``shprt`` against Mitsuba's path tracer: references, masks, metrics, pictures.

What is compared
----------------
PRT computes, for the first hit x of every camera ray,
``L_o = ∫ L(ω) V(x, ω) ρ(x, ω_o, ω) dω`` -- direct lighting from the
environment with shadows and no interreflection. Mitsuba's ``path`` integrator
with ``max_depth = 2`` estimates exactly that integral (the camera ray's hit
plus one bounce that reaches the environment: emitter sampling and BSDF
sampling combined by MIS), so it is the reference (:func:`reference`). Both
integrators see the *same* emitter: Mitsuba's bilinearly interpolated envmap.
The integrator projects that very function (``emitter.eval``) onto SH, so for a
band-limited map the lighting PRT shades with differs from what the path
tracer sees only by the part of the interpolation residual above the lighting
order (see ``tests/test_validation.py`` for the bound).

References
----------
:func:`reference` renders ``k = len(seeds)`` independent images (one per seed,
``spp`` samples each) on the scene's own sensor, film and pixel filter. Their
mean is the reference image and ``std / √k`` its per-pixel standard error of
the mean (the noise of the reference itself). Results are cached on disk in
``<cache_dir>/refs/<key>.npz`` (``cache_dir``: the argument, else
``$MI_SHPROD_CACHE``, else ``.cache/mi_shprod``), where the key hashes the scene
file's contents, every file it references (meshes, envmaps; after substituting
``<default>`` values and ``params``), the load parameters, ``spp``, the seeds,
``max_depth``, ``hide_emitters``, the variant and the Mitsuba version. A
``dict`` scene is hashed through its values (bitmaps and transforms by value,
``filename`` entries by file contents).

Masks
-----
:func:`shape_map` casts the sensor's rays on a regular ``sub × sub`` grid of
sub-pixel positions (deterministic, no sampler) and records which shape (and
primitive) each hits. ``ShapeMap.interior``: pixels whose every sub-sample hits
the *same* shape, and so do those of their 8 neighbours (the erosion catches
silhouettes thinner than the sub-pixel grid) -- the object pixels used by the
metrics. Background pixels, and pixels on silhouettes or where one shape meets
another, are excluded: there the image is discontinuous inside the pixel and a
few-spp render is dominated by pixel sampling, not by shading.
``ShapeMap.objects``: every sub-sample hits some shape; ``ShapeMap.background``:
no sub-sample hits one (eroded likewise). :func:`contact_pixels` marks pixels on
mesh faces with a heavily occluded vertex, where per-vertex visibility cannot
represent a contact shadow inside the face.

PRT renders
-----------
``shprt`` is deterministic per camera ray, but the box pixel filter averages
random positions, so a PRT image is a Monte-Carlo estimate of the pixel
integral too: :func:`prt_estimate` renders it with several seeds and returns an
:class:`Estimate` (mean, per-pixel standard error, shading times).
:func:`product_work` is the deterministic SH-product cost of a render.

Metrics (linear radiance, over the mask; all channels)
------------------------------------------------------
* ``rel_mse``: ``Σ (x − r)² / Σ r²``;
* ``psnr``: ``10 log10(peak² / MSE)`` with ``peak`` = the reference's largest
  value over the mask (linear, not display values);
* ``mean_err``: relative error of the mean, ``(Σ x − Σ r) / Σ r``, with its
  standard error ``mean_se`` from the reference's per-pixel errors and
  ``mean_z = mean_err / mean_se``;
* ``noise_rel_mse``: ``Σ σ² / Σ r²``, the relative MSE that the reference's own
  noise alone contributes (``σ`` = per-pixel standard error), and
  ``noise_psnr`` likewise. When the image is itself an :class:`Estimate` (PRT
  rendered with several seeds: its pixel-filter sampling is random too),
  ``img_noise_rel_mse`` is its noise and ``total_noise_rel_mse`` the sum, the
  expected ``rel_mse`` of two unbiased estimates of the same pixels;
  ``excess = rel_mse / total_noise_rel_mse`` (≈ 1 when nothing but noise differs).

Pictures: :func:`difference_rgba` / :func:`write_difference` (signed
difference of luminance, ``RdBu_r`` centred at 0: red where PRT is brighter,
blue where darker; background grey) and :func:`side_by_side`
(PRT | reference | difference); :func:`side_by_side_report` renders the README
picture and writes the numbers it prints (``python -m mi_shprod.validate
[SCENE] [-o PNG]``; defaults: scene (a), ``docs/images/side_by_side.png``).

Per-scene ``shprt`` properties
------------------------------
The scene files keep ``<integrator type="$integrator"/>`` (so they also load
with ``integrator="path"``); properties meant only for ``shprt`` are stored as
``<default name="shprt_<property>" value="..."/>`` entries, which Mitsuba
ignores. :func:`prt_properties` reads them and :func:`prt_integrator` builds the
integrator with ``mi.load_dict({'type': 'shprt', ...})``; render with
``mi.render(scene, integrator=integ)``.
"""
from __future__ import annotations

import math
import os
import re
import time
import xml.etree.ElementTree as ET

import numpy as np

from .prt.cache import Hasher, cache_dir as _cache_dir

FORMAT_VERSION = 1
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENES_DIR = os.path.join(ROOT, "scenes")
SCENES = {
    "a": os.path.join(SCENES_DIR, "scene_a_diffuse.xml"),
    "a_sky": os.path.join(SCENES_DIR, "scene_a_sky.xml"),
    "b": os.path.join(SCENES_DIR, "scene_b_glossy.xml"),
    "c": os.path.join(SCENES_DIR, "scene_c_spheres.xml"),
}
PROP_PREFIX = "shprt_"
LUMA = np.array([0.2126, 0.7152, 0.0722])


# ---------------------------------------------------------------------------
# scene files, their <default>s and per-scene shprt properties

def xml_defaults(path: str) -> dict:
    """``{name: value}`` of the top-level ``<default>`` entries of a scene file."""
    root = ET.parse(path).getroot()
    return {d.get("name"): d.get("value") for d in root.findall("default")}


def prt_properties(path: str) -> dict:
    """The scene file's ``shprt`` properties (``<default name="shprt_NAME" value=...>``),
    as a dict ``{NAME: value}`` typed by the property table (:func:`mi_shprod.prt.properties.convert`)."""
    from .prt.properties import DEFAULTS, convert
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
    """A Mitsuba scene from a file path (``optimize=False``: shape ids survive), a
    dict (``mi.load_dict``) or a loaded ``mi.Scene`` (returned as is)."""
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
    h = Hasher("validate-scene", FORMAT_VERSION)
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


# ---------------------------------------------------------------------------
# references

class Estimate:
    """A Monte-Carlo image from ``k`` independent renders: ``images`` [k, H, W, C],
    ``mean`` (float64), ``stderr`` (per-pixel standard error of the mean,
    ``std / √k``), ``spp`` per render, ``seeds``, ``seconds``; ``timings`` holds
    whatever the renders measured (e.g. summed ``shading`` time of ``shprt``)."""

    def __init__(self, images, spp, seeds, seconds=0.0, timings=None):
        self.images = np.asarray(images, dtype=np.float32)
        self.spp = int(spp)
        self.seeds = [int(s) for s in seeds]
        self.seconds = float(seconds)
        self.timings = dict(timings or {})
        k = self.images.shape[0]
        x = self.images.astype(np.float64)
        self.mean = x.mean(0)
        self.stderr = x.std(0, ddof=1) / math.sqrt(k) if k > 1 else np.zeros_like(self.mean)

    @property
    def total_spp(self) -> int:
        return self.spp * len(self.seeds)

    def noise(self, mask=None) -> dict:
        """The estimate's own noise over ``mask``: ``rel_mse`` = Σσ²/Σr², ``rel_rms`` its
        square root, ``mean_se`` = standard error of the relative mean."""
        m = _mask3(mask, self.mean.shape)
        r, s = self.mean[m], self.stderr[m]
        den = float(np.sum(r * r))
        return {"rel_mse": float(np.sum(s * s) / den), "rel_rms": math.sqrt(float(np.sum(s * s) / den)),
                "mean_se": float(math.sqrt(np.sum(s * s)) / np.sum(r))}

    def __repr__(self):
        H, W = self.mean.shape[:2]
        return f"Estimate({W}x{H}, {len(self.seeds)} x {self.spp} spp, {self.seconds:.2f} s)"


class Reference(Estimate):
    """A path-traced reference (an :class:`Estimate` over seeds) plus ``key``, ``path``
    (cache file), ``cached`` (loaded from disk) and ``max_depth``. ``seconds``: render
    time of all images when they were rendered (also when loaded from the cache)."""

    def __init__(self, images, spp, seeds, seconds, key=None, path=None, cached=False,
                 max_depth=2):
        super().__init__(images, spp, seeds, seconds)
        self.key = key
        self.path = path
        self.cached = cached
        self.max_depth = max_depth

    def __repr__(self):
        H, W = self.mean.shape[:2]
        return (f"Reference({W}x{H}, {len(self.seeds)} x {self.spp} spp, max_depth={self.max_depth}, "
                f"{self.seconds:.2f} s{', cached' if self.cached else ''})")


def reference(scene, spp: int = 128, seeds=tuple(range(1001, 1009)), *, max_depth: int = 2,
              hide_emitters: bool = False, cache: bool = True, cache_dir: str | None = None,
              progress=None, **params) -> Reference:
    """Path-traced reference of ``scene`` (file path, dict, or loaded scene).

    Renders Mitsuba's ``path`` integrator (``max_depth`` 2: direct lighting from the
    environment with shadows) once per seed with ``spp`` samples on the scene's own
    sensor/film/filter; ``params`` are the scene file's load parameters (``resx``,
    ``resy``, ``envmap``, ...). Cached on disk (see the module docstring); a loaded
    ``mi.Scene`` is not cached. ``progress``: optional callable(str).
    """
    import mitsuba as mi
    import drjit as dr
    seeds = [int(s) for s in seeds]
    if len(seeds) < 2:
        raise ValueError("reference: need at least two seeds to know the noise")
    if len(set(seeds)) != len(seeds):
        raise ValueError("reference: seeds must be distinct")
    skey = scene_key(scene, params)
    key = path = None
    if skey is not None:
        key = Hasher("validate-reference", FORMAT_VERSION, skey, int(spp), seeds, int(max_depth),
                     bool(hide_emitters), mi.variant(), mi.__version__).hexdigest()
        path = os.path.join(_cache_dir(cache_dir), "refs", key + ".npz")
        if cache and os.path.isfile(path):
            try:
                with np.load(path, allow_pickle=False) as z:
                    return Reference(z["images"], int(z["spp"]), z["seeds"].tolist(), float(z["seconds"]),
                                     key, path, cached=True, max_depth=int(z["max_depth"]))
            except Exception:
                pass
    sc = load_scene(scene, **params)
    integ = mi.load_dict({"type": "path", "max_depth": int(max_depth), "hide_emitters": bool(hide_emitters)})
    imgs = []
    t0 = time.perf_counter()
    for i, s in enumerate(seeds):
        img = mi.render(sc, integrator=integ, spp=int(spp), seed=s)
        imgs.append(np.array(img, dtype=np.float32))
        dr.sync_thread()
        if progress:
            progress(f"reference {i + 1}/{len(seeds)}")
    secs = time.perf_counter() - t0
    ref = Reference(np.stack(imgs), spp, seeds, secs, key, path, cached=False, max_depth=max_depth)
    if cache and path is not None:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        tmp = path + f".tmp{os.getpid()}.npz"
        np.savez_compressed(tmp, images=ref.images, spp=ref.spp, seeds=np.array(seeds),
                            seconds=secs, max_depth=max_depth)
        os.replace(tmp, path)
    return ref


# ---------------------------------------------------------------------------
# which shape every pixel sees

class ShapeMap:
    """Per-pixel shape coverage from a deterministic ray-cast of the sensor.

    ``fractions`` [S, H, W]: fraction of the ``sub²`` sub-pixel rays hitting shape s
    (scene order, ``names``); ``coverage`` [H, W]: fraction hitting any shape;
    ``index`` [H, W]: the shape covering the whole pixel, -1 for background only,
    -2 for mixed pixels; ``hits`` / ``prims`` [H, W, sub²]: shape index (-1: none)
    and primitive index of every sub-sample.
    """

    def __init__(self, fractions, names, prims=None, hits=None):
        self.fractions = fractions
        self.prims = prims          # [H, W, sub²] primitive index of every sub-sample
        self.hits = hits            # [H, W, sub²] shape index (-1: background)
        self.names = list(names)
        self.coverage = fractions.sum(0)
        full = np.isclose(fractions, 1.0)
        self.index = np.where(full.any(0), full.argmax(0), np.where(self.coverage == 0, -1, -2))

    @property
    def interior(self) -> np.ndarray:
        """Pixels entirely covered by one shape whose 8 neighbours are covered by that
        same shape too (the erosion catches silhouettes thinner than the sub-pixel grid:
        a random pixel sample must never land on another shape or the background)."""
        k = self.index
        ok = k >= 0
        pad = np.pad(k, 1, constant_values=-3)
        H, W = k.shape
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                ok &= pad[1 + dy:1 + dy + H, 1 + dx:1 + dx + W] == k
        return ok

    @property
    def background(self) -> np.ndarray:
        """Pixels (and their 8 neighbours) where no sub-sample hits a shape."""
        return self._eroded(self.index == -1)

    def _eroded(self, m):
        pad = np.pad(m, 1, constant_values=False)
        H, W = m.shape
        out = m.copy()
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                out &= pad[1 + dy:1 + dy + H, 1 + dx:1 + dx + W]
        return out

    @property
    def covered(self) -> np.ndarray:
        """Pixels whose every sub-sample hits one and the same shape (no erosion)."""
        return self.index >= 0

    @property
    def objects(self) -> np.ndarray:
        """Pixels entirely covered by shapes (any of them)."""
        return np.isclose(self.coverage, 1.0)

    def shape(self, name: str, interior: bool = True) -> np.ndarray:
        k = self.names.index(name)
        return (self.index == k) if interior else self.fractions[k] > 0

    def samples(self, spp: int) -> dict:
        """Expected camera samples per shape for a render with ``spp`` samples per pixel."""
        return {n: float(self.fractions[k].sum() * spp) for k, n in enumerate(self.names)}


def shape_map(scene, sub: int = 4, sensor: int = 0) -> ShapeMap:
    """Cast ``sub × sub`` regular sub-pixel rays per pixel of the sensor and record the
    shape each hits (the mask for the metrics; see :class:`ShapeMap`)."""
    import mitsuba as mi
    import drjit as dr
    sc = load_scene(scene)
    sens = sc.sensors()[sensor]
    film = sens.film()
    W, H = (int(v) for v in film.crop_size())
    ox, oy = (int(v) for v in film.crop_offset())
    FW, FH = (int(v) for v in film.size())
    idx = np.arange(H * W * sub * sub)
    pix, s = idx // (sub * sub), idx % (sub * sub)
    py, px = pix // W, pix % W
    sy, sx = s // sub, s % sub
    fx = (ox + px + (sx + 0.5) / sub) / FW
    fy = (oy + py + (sy + 0.5) / sub) / FH
    pos = mi.Point2f(fx.astype(np.float32), fy.astype(np.float32))
    ray, _ = sens.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5, 0.5))
    si = sc.ray_intersect(ray)
    shapes = list(sc.shapes())
    k_idx = dr.full(mi.Int32, -1, dr.width(pos))
    for k, shp in enumerate(shapes):
        k_idx = dr.select(si.is_valid() & (si.shape == mi.ShapePtr(shp)), k, k_idx)
    k_np = np.asarray(k_idx).reshape(H, W, sub * sub)
    fr = np.stack([(k_np == k).mean(-1) for k in range(len(shapes))]) if shapes else np.zeros((0, H, W))
    names = [shp.id() or f"shape{k}" for k, shp in enumerate(shapes)]
    prims = np.asarray(dr.select(si.is_valid(), si.prim_index, 0)).reshape(H, W, sub * sub)
    return ShapeMap(fr, names, prims, k_np)


# ---------------------------------------------------------------------------
# metrics

def _mask3(mask, shape):
    if mask is None:
        return np.ones(shape, dtype=bool)
    m = np.asarray(mask, dtype=bool)
    if m.ndim == 2 and len(shape) == 3:
        m = np.broadcast_to(m[..., None], shape)
    return m


def compare(img, ref, mask=None) -> dict:
    """Error metrics of ``img`` (an array or an :class:`Estimate`) against ``ref`` (a
    :class:`Reference`/:class:`Estimate` or an array) over ``mask`` (2-D object
    mask; None = all pixels), on linear radiance; see the module docstring. When
    both carry standard errors, ``noise_rel_mse`` is the reference's and
    ``img_noise_rel_mse`` the image's; ``mean_se`` and ``excess`` use their sum
    (the expected relative MSE of two unbiased estimates of the same pixels)."""
    sx = img.stderr[..., :3] if isinstance(img, Estimate) else None
    x = np.asarray(img.mean if isinstance(img, Estimate) else img, dtype=np.float64)[..., :3]
    if isinstance(ref, Estimate):
        r, se = ref.mean[..., :3], ref.stderr[..., :3]
    else:
        r, se = np.asarray(ref, dtype=np.float64)[..., :3], None
    m = _mask3(mask, r.shape)
    if not m.any():
        raise ValueError("compare: the mask selects no pixels")
    xv, rv = x[m], r[m]
    err = xv - rv
    den = float(np.sum(rv * rv))
    mse = float(np.mean(err * err))
    peak = float(rv.max())
    out = {
        "pixels": int(m.sum() // r.shape[-1]),
        "rel_mse": float(np.sum(err * err) / den) if den > 0 else float("inf"),
        "psnr": float("inf") if mse == 0 else 10.0 * math.log10(peak * peak / mse),
        "mean_err": float(np.sum(err) / np.sum(rv)),
        "mean_err_rgb": [float(np.sum(x[..., c][m[..., c]] - r[..., c][m[..., c]]) /
                               np.sum(r[..., c][m[..., c]])) for c in range(r.shape[-1])],
        "mean": float(np.mean(xv)), "ref_mean": float(np.mean(rv)),
    }
    if se is not None:
        s2 = se[m] ** 2
        nmse = float(np.sum(s2) / den)
        out.update(noise_rel_mse=nmse,
                   noise_psnr=float("inf") if nmse == 0 else 10 * math.log10(peak * peak / float(np.mean(s2))))
        tot = s2
        if sx is not None:
            x2 = sx[m] ** 2
            out["img_noise_rel_mse"] = float(np.sum(x2) / den)
            tot = s2 + x2
        out["total_noise_rel_mse"] = float(np.sum(tot) / den)
        out["mean_se"] = float(math.sqrt(float(np.sum(tot))) / np.sum(rv))
        out["excess"] = out["rel_mse"] / out["total_noise_rel_mse"] if out["total_noise_rel_mse"] > 0 \
            else float("inf")
        out["mean_z"] = out["mean_err"] / out["mean_se"] if out["mean_se"] > 0 else float("inf")
    return out


def format_metrics(m: dict) -> str:
    s = (f"relative MSE {m['rel_mse']:.3e}, PSNR {m['psnr']:.2f} dB (linear, peak = reference max), "
         f"mean error {100 * m['mean_err']:+.3f} %")
    if "noise_rel_mse" in m:
        s += (f" ({m['mean_z']:+.2f} SE); reference noise: relative MSE {m['noise_rel_mse']:.3e}, "
              f"PSNR {m['noise_psnr']:.2f} dB")
        if "img_noise_rel_mse" in m:
            s += f"; image noise: relative MSE {m['img_noise_rel_mse']:.3e}"
        s += f"; SE of the mean {100 * m['mean_se']:.3f} %"
    return s + f"; {m['pixels']} object pixels"


# ---------------------------------------------------------------------------
# PRT renders and their cost

def render_prt(scene, integrator, spp: int = 4, seed: int = 0):
    """Render with a ``shprt`` integrator; returns ``(image, timings)`` where timings
    holds the integrator's stages (``prepare``, ``shading``, ``total``, ...)."""
    import mitsuba as mi
    import drjit as dr
    sc = load_scene(scene)
    img = mi.render(sc, integrator=integrator, spp=int(spp), seed=int(seed))
    img = np.array(img, dtype=np.float32)
    dr.sync_thread()
    return img, dict(integrator.timings)


def prt_estimate(scene, integrator, spp: int = 4, seeds=range(4)) -> Estimate:
    """Render ``scene`` with one ``shprt`` integrator once per seed (the
    precomputation is done once); the result's ``stderr`` is PRT's own pixel-sampling
    noise (its shading is deterministic per camera ray). ``timings``: ``shading``
    summed over the renders, ``prepare`` of the first, ``first_shading`` (includes
    kernel compilation), ``warm_shading`` and ``warm_shading_min`` (mean and minimum
    of the others: the minimum is the robust one on a shared machine)."""
    sc = load_scene(scene)
    imgs, shade = [], []
    prep = 0.0
    t0 = time.perf_counter()
    for i, s in enumerate(seeds):
        img, tm = render_prt(sc, integrator, spp, s)
        imgs.append(img)
        shade.append(tm.get("shading", 0.0))
        if i == 0:
            prep = tm.get("prepare", 0.0)
    secs = time.perf_counter() - t0
    warm = shade[1:] if len(shade) > 1 else shade
    timings = {"shading": float(sum(shade)), "prepare": prep, "first_shading": shade[0],
               "warm_shading": float(np.mean(warm)), "warm_shading_min": float(np.min(warm))}
    return Estimate(np.stack(imgs), spp, list(seeds), secs, timings)


def product_work(integrator, smap: ShapeMap, spp: int) -> dict:
    """Deterministic SH-product cost of a render: for the expected number of camera
    samples on each shape (from ``smap`` and ``spp``), the grid points
    ``N_θ·N_φ`` of the shape's group (``grid_points``) and the SH coefficients of the
    per-lane factors ``n_V² + n_ρ²`` (``coefficients``), summed."""
    st = integrator.state
    g_pts = coeffs = 0.0
    per_shape = {}
    for e in st.entries:
        n = float(smap.fractions[e.index].sum() * spp) if e.index < len(smap.fractions) else 0.0
        nt, nph = e.group.shape_grid
        nv = e.vis.order if e.vis.mode != "none" else 0
        c = (nv * nv if nv else 0) + e.brdf_order ** 2
        g_pts += n * nt * nph
        coeffs += n * c
        per_shape[e.name] = {"samples": n, "grid": (nt, nph), "t": e.group.t, "n_V": e.vis.order,
                             "n_rho": e.brdf_order}
    return {"grid_points": g_pts, "coefficients": coeffs, "shapes": per_shape}


def contact_pixels(integrator, smap: ShapeMap, threshold: float = 0.5) -> np.ndarray:
    """Pixels where per-vertex visibility cannot represent contact shadows.

    A face one of whose vertices has more than ``threshold`` of its upper hemisphere
    occluded (a vertex under or against an occluder, e.g. where a torus touches the
    ground) interpolates that vertex's dark visibility linearly across the face,
    into points that see much more of the sky: the classic per-vertex PRT contact
    artifact, an error of the visibility's discretization that no SH order removes.
    Returns the [H, W] mask of pixels with a sub-sample on such a face (needs a
    rendered integrator and ``smap`` from :func:`shape_map`).
    """
    import drjit as dr
    st = integrator.state
    out = np.zeros(smap.index.shape, bool)
    for e in st.entries:
        if e.vis.mode != "vertex" or e.vis.coeffs is None or smap.hits is None:
            continue
        v00 = e.vis.coeffs[:, 0].astype(np.float64)
        # ∫V dΩ = 2√π v00 = 2π (lower hemisphere, V := 1) + visible part of the upper one
        upper = (2.0 * math.sqrt(math.pi) * v00 - 2.0 * math.pi) / (2.0 * math.pi)
        F = np.asarray(dr.detach(e.shape.faces_buffer()), dtype=np.int64).reshape(-1, 3)
        bad_face = (upper[F] < 1.0 - threshold).any(1)
        hit = smap.hits == e.index
        out |= (hit & bad_face[np.where(hit, smap.prims, 0)]).any(-1)
    return out


def orders_of(integrator) -> dict:
    """``{shape: (n_L, n_V, n_ρ, t)}`` of a rendered integrator."""
    st = integrator.state
    return {e.name: (st.lighting.order, e.vis.order if e.vis.mode != "none" else 1, e.brdf_order, e.group.t)
            for e in st.entries}


# ---------------------------------------------------------------------------
# pictures

def _arr(x) -> np.ndarray:
    return np.asarray(x.mean if isinstance(x, Estimate) else x, dtype=np.float64)


def luminance(img) -> np.ndarray:
    a = _arr(img)
    return a[..., :3] @ LUMA if a.ndim == 3 else a


def display(img, exposure: float = 1.0) -> np.ndarray:
    """Linear RGB -> sRGB display values in [0, 1]."""
    from .render import srgb
    return srgb(_arr(img)[..., :3] * exposure)


def difference_rgba(img, ref, mask=None, vmax: float | None = None, relative: bool = False):
    """Signed difference of luminance ``img − ref`` as an RGBA image (``RdBu_r``,
    centred at 0, range ``[-vmax, vmax]``; default ``vmax`` = the largest |difference|
    over the mask); pixels outside ``mask`` are grey. ``relative``: divide by the
    reference's mean luminance over the mask. Returns ``(rgba [H, W, 4], vmax)``."""
    import matplotlib
    r = _arr(ref)
    d = luminance(img) - luminance(r)
    m = np.ones(d.shape, bool) if mask is None else np.asarray(mask, bool)
    if relative:
        d = d / max(float(np.mean(luminance(r)[m])), 1e-30)
    if vmax is None:
        vmax = float(np.max(np.abs(d[m]))) if m.any() else 1.0
    vmax = vmax if vmax > 0 else 1.0
    cmap = matplotlib.colormaps["RdBu_r"]
    rgba = cmap(np.clip(0.5 + 0.5 * d / vmax, 0.0, 1.0))
    rgba[~m] = (0.82, 0.82, 0.82, 1.0)
    return rgba, vmax


def write_difference(path: str, img, ref, mask=None, vmax=None, relative=False, colorbar=True,
                     title=None):
    """Write the signed difference image (see :func:`difference_rgba`) as a PNG, with a
    colour bar when ``colorbar``. Returns ``vmax``."""
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    rgba, vmax = difference_rgba(img, ref, mask, vmax, relative)
    os.makedirs(os.path.dirname(os.path.abspath(path)) or ".", exist_ok=True)
    if not colorbar:
        plt.imsave(path, rgba)
        return vmax
    H, W = rgba.shape[:2]
    fig, ax = plt.subplots(figsize=(max(3.0, W / 64), max(2.6, H / 64 + 0.6)), dpi=100)
    _diff_panel(ax, fig, rgba, vmax, title or ("relative difference" if relative else "difference"))
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return vmax


def _diff_panel(ax, fig, rgba, vmax, title):
    import matplotlib
    ax.imshow(rgba, interpolation="nearest")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title, fontsize=9)
    sm = matplotlib.cm.ScalarMappable(norm=matplotlib.colors.Normalize(-vmax, vmax),
                                      cmap=matplotlib.colormaps["RdBu_r"])
    cb = fig.colorbar(sm, ax=ax, orientation="horizontal", fraction=0.06, pad=0.03)
    cb.ax.tick_params(labelsize=7)


def side_by_side(path: str | None, prt, ref, mask=None, labels=("PRT (shprt)", "reference (path)"),
                 vmax=None, relative=True, exposure=1.0, suptitle=None, dpi=100):
    """Figure PRT | reference | signed difference (``RdBu_r``); saved to ``path`` when
    given. Returns the matplotlib figure."""
    import matplotlib.pyplot as plt
    r = _arr(ref)
    H, W = r.shape[:2]
    fig, axs = plt.subplots(1, 3, figsize=(3 * max(2.5, W / 80) + 0.4, max(2.2, H / 80) + 1.0), dpi=dpi)
    for ax, im, lab in zip(axs[:2], (prt, r), labels):
        ax.imshow(display(im, exposure), interpolation="nearest")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(lab, fontsize=9)
    rgba, vmax = difference_rgba(prt, ref, mask, vmax, relative)
    _diff_panel(axs[2], fig, rgba, vmax,
                "PRT − reference" + (" (÷ mean luminance)" if relative else "") + ", luminance")
    if suptitle:
        fig.suptitle(suptitle, fontsize=9)
    fig.tight_layout()
    if path:
        os.makedirs(os.path.dirname(os.path.abspath(path)) or ".", exist_ok=True)
        fig.savefig(path, bbox_inches="tight")
    return fig


# ---------------------------------------------------------------------------
# the README picture: PRT | reference | difference, with the numbers printed

def side_by_side_report(scene_path: str | None = None, out_png: str = "docs/images/side_by_side.png",
                        out_txt: str | None = None, spp: int | None = None, ref_spp: int = 256,
                        ref_seeds=tuple(range(1001, 1009)), cache_dir: str | None = None,
                        out=None, **params) -> dict:
    """Render ``scene_path`` (default: the default scene, scene (a)) with ``shprt`` as the
    scene file configures it (:func:`prt_integrator`) and with the path-traced
    reference (:func:`reference`), write the PRT | reference | difference figure to
    ``out_png`` and the printed numbers to ``out_txt`` (default: ``out_png`` with
    ``.txt``). ``spp``: PRT samples per pixel (default: the scene's). Returns the
    metrics and timings."""
    import sys
    import mitsuba as mi
    out = out or sys.stdout
    scene_path = scene_path or SCENES["a"]
    out_txt = out_txt or os.path.splitext(out_png)[0] + ".txt"
    lines = []

    def say(s=""):
        lines.append(s)
        print(s, file=out, flush=True)

    scene = load_scene(scene_path, **params)
    film = scene.sensors()[0].film()
    W, H = (int(v) for v in film.crop_size())
    spp = spp or int(scene.sensors()[0].sampler().sample_count())
    integ = prt_integrator(scene_path, progress=False, **({"cache_dir": cache_dir} if cache_dir else {}))
    img0, t0 = render_prt(scene, integ, spp=spp, seed=0)        # precompute + kernel compilation
    img, t1 = render_prt(scene, integ, spp=spp, seed=0)         # warm: the same image, timed again
    ref = reference(scene_path, spp=ref_spp, seeds=ref_seeds, cache_dir=cache_dir, **params)
    smap = shape_map(scene)
    mask = smap.interior
    m = compare(img, ref, mask)
    mo = compare(img, ref, smap.objects)
    rel = os.path.relpath(scene_path, ROOT) if scene_path.startswith(ROOT) else scene_path
    say(f"scene: {rel} ({W}x{H} px, box filter), variant {mi.variant()}, Mitsuba {mi.__version__}")
    say(integ.last_summary)
    say(f"shprt: {spp} spp; first render {t0['total']:.3f} s (precompute {t0['prepare']:.3f} s incl. "
        f"visibility {t0.get('precompute.visibility', 0):.3f} s, shading {t0['shading']:.3f} s incl. kernel "
        f"compilation); warm render {t1['total']:.3f} s (shading {t1['shading']:.3f} s)")
    say(f"reference: path, max_depth=2 (direct lighting with shadows), {len(ref.seeds)} seeds x {ref.spp} spp "
        f"= {ref.total_spp} spp, rendered in {ref.seconds:.3f} s{' (loaded from the cache)' if ref.cached else ''}")
    say(f"error over {m['pixels']} interior object pixels (linear radiance): relative MSE {m['rel_mse']:.3e}, "
        f"PSNR {m['psnr']:.2f} dB, mean error {100 * m['mean_err']:+.3f} % "
        f"({m['mean_z']:+.1f} x the reference's standard error of the mean)")
    say(f"  reference noise alone: relative MSE {m['noise_rel_mse']:.3e}, PSNR {m['noise_psnr']:.2f} dB "
        f"(standard error of the mean {100 * m['mean_se']:.3f} %)")
    say(f"error over all {mo['pixels']} object pixels (silhouettes included): relative MSE "
        f"{mo['rel_mse']:.3e}, PSNR {mo['psnr']:.2f} dB, mean error {100 * mo['mean_err']:+.3f} %")
    say(f"speed: reference / shprt = {ref.seconds / t0['total']:.1f}x (first render), "
        f"{ref.seconds / t1['total']:.1f}x (warm render)")
    say(f"difference image: luminance (PRT - reference) / mean reference luminance over the object "
        f"pixels, RdBu_r, range +-{0.1:.0%}")
    side_by_side(out_png, img, ref, smap.objects, vmax=0.1, relative=True,
                 suptitle=f"{os.path.basename(scene_path)}: shprt {spp} spp vs path (max_depth=2) "
                          f"{ref.total_spp} spp; relative MSE {m['rel_mse']:.2e}, PSNR {m['psnr']:.1f} dB")
    with open(out_txt, "w") as f:
        f.write("\n".join(lines) + "\n")
    return {"metrics": m, "metrics_objects": mo, "timings_first": t0, "timings_warm": t1,
            "reference_seconds": ref.seconds, "reference_spp": ref.total_spp, "spp": spp}


def _main(argv=None):
    import argparse
    import mitsuba as mi
    ap = argparse.ArgumentParser(prog="python -m mi_shprod.validate",
                                 description="PRT | path-traced reference | difference picture with its numbers")
    ap.add_argument("scene", nargs="?", default=SCENES["a"])
    ap.add_argument("-o", "--output", default=os.path.join(ROOT, "docs", "images", "side_by_side.png"))
    ap.add_argument("--spp", type=int, help="shprt samples per pixel (default: the scene's)")
    ap.add_argument("--ref-spp", type=int, default=256, help="reference spp per seed (default 256)")
    ap.add_argument("--seeds", type=int, default=8, help="number of reference seeds (default 8)")
    ap.add_argument("--variant", default="llvm_ad_rgb")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="scene load parameter, e.g. resx=128")
    a = ap.parse_args(argv)
    mi.set_variant(a.variant)
    params = dict(p.split("=", 1) for p in a.param)
    side_by_side_report(a.scene, a.output, spp=a.spp, ref_spp=a.ref_spp,
                        ref_seeds=tuple(range(1001, 1001 + a.seeds)), **params)


if __name__ == "__main__":
    import mi_shprod  # noqa: F401  (libLLVM selection + registration)
    _main()
