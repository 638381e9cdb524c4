r"""Path-traced references: Mitsuba's ``path`` integrator over several seeds.

What is compared
----------------
``shprt`` computes, for the first hit x of every camera ray, the direct lighting
from the environment with shadows, ``∫ L(ω) V(x, ω) ρ(x, ω_o, ω) dω``, plus (with
``max_depth`` -1 or >= 3, ``path``'s meaning; its default is -1, all bounces) the
distant light interreflected between surfaces, as precomputed transfer
(:mod:`mi_shprod.prt.plan.indirect`). Mitsuba's ``path`` integrator at the *same*
``max_depth`` estimates the same light transport, so it is the reference
(:func:`reference`, whose ``max_depth`` the comparisons of this package set to the
integrator's: ``validate``, ``render --reference``, ``demo``, the sun report, the
notebooks). ``max_depth = 2`` is direct light alone (the camera ray's hit plus one
bounce that reaches the environment: emitter sampling and BSDF sampling combined by
MIS), exactly the integral PRT computes without interreflection; it is
:func:`reference`'s default, which the tests of the direct model use. What the
interreflected transfer leaves out, and so where ``shprt`` at -1 stays below
``path`` at -1: the highlights of glossy senders (a sender reflects as a diffuse
surface of its directional albedo), light reflected by back sides, bounced light
on shapes with render-time visibility and on ``dynamic`` shapes, Dirac (mirror)
paths of bounced light (the summary's "not carried" line). Both integrators see the *same*
emitter: Mitsuba's bilinearly interpolated envmap.
The integrator projects that very function (``emitter.eval``) onto SH, so for a
band-limited map the lighting PRT shades with differs from what the path
tracer sees only by the part of the interpolation residual above the lighting
order (see ``tests/test_validation.py`` for the bound).

How
---
:func:`reference` renders ``k = len(seeds)`` independent images (one per seed,
``spp`` samples each) on the scene's own sensor, film and pixel filter. Their
mean is the reference image and ``std / √k`` its per-pixel standard error of
the mean (the noise of the reference itself): an :class:`Estimate`. Results are
cached on disk in ``<cache_dir>/refs/<key>.npz`` (``cache_dir``: the argument,
else :func:`mi_shprod.diskcache.cache_dir`'s default, e.g. ``~/.cache/mi_shprod``;
loads mark the entry used and saves apply the cache's size cap and LRU
eviction, :func:`~mi_shprod.diskcache.enforce_cap`), where the key hashes the
scene (:func:`~mi_shprod.validation.scenes.scene_key`: file contents, referenced
files, load parameters; or a dict's values), ``spp``, the seeds, ``max_depth``,
``hide_emitters``, the variant and the Mitsuba version. A loaded ``mi.Scene`` is
not cached.
"""
from __future__ import annotations

import math
import os
import time

import numpy as np

from ..diskcache import Hasher, cache_dir as _cache_dir, enforce_cap, touch, write_atomically
from .metrics import mask3
from .scenes import FORMAT_VERSION, load_scene, scene_key

FIRST_SEED = 1001
DEFAULT_SEEDS = tuple(range(FIRST_SEED, FIRST_SEED + 8))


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
        m = mask3(mask, self.mean.shape)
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


def seed_list(seeds) -> list:
    """``seeds`` as a list: an iterable of seeds, or an int k for the k seeds
    ``1001, 1002, ...`` (:data:`FIRST_SEED`)."""
    if isinstance(seeds, (int, np.integer)):
        return list(range(FIRST_SEED, FIRST_SEED + int(seeds)))
    return [int(s) for s in seeds]


def split_spp(total_spp: int, seeds: int = 4) -> tuple[int, int]:
    """``(k, spp)``: ``total_spp`` samples per pixel as ``k ≥ 2`` seeds (at most
    ``seeds``) of ``spp = total_spp // k ≥ 1`` each."""
    k = max(2, min(int(seeds), int(total_spp)))
    return k, max(1, int(total_spp) // k)


def reference(scene, spp: int = 128, seeds=DEFAULT_SEEDS, *, max_depth: int = 2,
              hide_emitters: bool = False, cache: bool = True, cache_dir: str | None = None,
              progress=None, **params) -> Reference:
    """Path-traced reference of ``scene`` (file path, dict, or loaded scene).

    Renders Mitsuba's ``path`` integrator once per seed with ``spp`` samples on the
    scene's own sensor/film/filter. ``max_depth``: ``path``'s (part of the cache key);
    pass the ``shprt`` integrator's (``integ.config.max_depth``, default -1: all
    bounces) to compare like with like; the default 2 is direct lighting from the
    environment with shadows (``shprt`` at ``max_depth = 2``). ``seeds``: the seeds (at least two, distinct) or their number
    k (seeds 1001..1000+k, :func:`seed_list`); :func:`split_spp` turns a total sample
    count into k and ``spp``. ``params`` are the scene file's load parameters
    (``resx``, ``resy``, ``envmap``, ...). Cached on disk unless ``cache=False`` (see
    the module docstring); a loaded ``mi.Scene`` is not cached. ``progress``: optional
    callable(str).
    """
    import mitsuba as mi
    import drjit as dr
    seeds = seed_list(seeds)
    if len(seeds) < 2:
        raise ValueError("reference: need at least two seeds to know the noise")
    if len(set(seeds)) != len(seeds):
        raise ValueError("reference: seeds must be distinct")
    if int(spp) < 1:
        raise ValueError(f"reference: spp must be >= 1, got {spp}")
    skey = scene_key(scene, params)
    key = path = None
    if skey is not None:
        key = Hasher("validate-reference", FORMAT_VERSION, skey, int(spp), seeds, int(max_depth),
                     bool(hide_emitters), mi.variant(), mi.__version__).hexdigest()
        path = os.path.join(_cache_dir(cache_dir), "refs", key + ".npz")
        if cache and os.path.isfile(path):
            try:
                with np.load(path, allow_pickle=False) as z:
                    hit = Reference(z["images"], int(z["spp"]), z["seeds"].tolist(), float(z["seconds"]),
                                    key, path, cached=True, max_depth=int(z["max_depth"]))
                touch(path)                    # LRU recency
                return hit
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
        write_atomically(path, lambda tmp: np.savez_compressed(
            tmp, images=ref.images, spp=ref.spp, seeds=np.array(seeds), seconds=secs, max_depth=max_depth))
        try:
            enforce_cap(_cache_dir(cache_dir), keep=(path,))
        except OSError:
            pass
    return ref
