r"""Mitsuba's emitters as PRT sees them: which are supported, how to read them.

* the environment (``envmap``, ``constant``, ``sunsky`` or our ``shenv``; at most
  one) is projected onto SH (:mod:`.projection`; ``shenv`` is read from its
  coefficients); ``directional`` lights are shaded exactly
  (:mod:`.direct`); local lights (point, spot, area) by emitter sampling
  (:mod:`.local`); any other emitter is a :class:`LightingError` naming it
  (:func:`scene_emitters`, :func:`emitter_kind`);
* an emitter's radiance is read through ``emitter.eval`` (:func:`eval_radiance`),
  its orientation and scale through its parameters (:func:`to_world_matrix`,
  :func:`emitter_scale`); the envmap's local frame and bitmap layout are
  :mod:`mi_shprod.geometry`'s.
"""
from __future__ import annotations

import re

import numpy as np

from ..common.errors import LightingError  # noqa: F401  (raised here)

# plugin class -> kind: environments (projected onto SH) and direct lights
_ENVIRONMENTS = {"EnvironmentMapEmitter": "envmap", "ConstantBackgroundEmitter": "constant",
                 "SunskyEmitter": "sunsky", "SHEnvEmitter": "shenv"}
_DIRECT = {"DirectionalEmitter": "directional"}


def emitter_class(emitter) -> str:
    """The emitter's plugin class (Mitsuba's ``class_name()``, e.g. 'EnvironmentMapEmitter')."""
    cls = emitter.class_name()
    # a plugin written in Python (``shenv``) reports its C++ base class: use its own
    return type(emitter).__name__ if cls == "Emitter" else cls


def emitter_kind(emitter) -> str:
    """What PRT calls the emitter: 'envmap', 'constant', 'sunsky', 'directional', or
    its plugin class when PRT does not support it."""
    cls = emitter_class(emitter)
    return _ENVIRONMENTS.get(cls) or _DIRECT.get(cls) or cls


def emitter_label(emitter) -> str:
    """'envmap 'env' (file sky.exr)'-style description for error messages."""
    kind = _ENVIRONMENTS.get(emitter_class(emitter), emitter_class(emitter))
    txt = f"{kind} '{emitter.id()}'" if emitter.id() else kind
    m = re.search(r'filename\s*=\s*"([^"]*)"', str(emitter))   # only for the message
    return txt + (f" (file {m.group(1)})" if m else "")


def scene_emitters(scene):
    """``(environment emitter or None, [directional emitters])`` of a scene.

    The environment (``envmap``, ``constant`` or ``sunsky``; at most one) goes
    through SH, ``directional`` emitters are shaded exactly (:mod:`.direct`), local
    lights (point, spot, area: :func:`local_emitters`) by emitter sampling
    (:mod:`.local`); any other emitter is a :class:`LightingError` naming it, as is
    a scene without any."""
    from .local import is_local
    ems = list(scene.emitters())
    if not ems:
        raise LightingError(
            "shprt: the scene has no emitter: add an <emitter type=\"envmap\"> (or \"constant\", "
            "\"sunsky\", \"shenv\", \"directional\", \"point\", \"spot\", or an \"area\" emitter on a shape).")
    bad = []
    for e in ems:
        cls = emitter_class(e)
        if cls not in _ENVIRONMENTS and cls not in _DIRECT and not is_local(e):
            bad.append(f"'{cls}' (id '{e.id()}')" if e.id() else f"'{cls}'")
    if bad:
        raise LightingError(
            "shprt: unsupported emitter(s): " + ", ".join(bad) + ". Supported: an 'envmap', 'constant', "
            "'shenv' or 'sunsky' environment (projected onto SH; sunsky's sun is split off and shaded exactly), "
            "'directional' lights (shaded exactly) and local lights at a finite distance ('point', "
            "'spot', 'projector', 'area': shaded by emitter sampling with shadow rays).")
    envs = [e for e in ems if emitter_class(e) in _ENVIRONMENTS]
    if len(envs) > 1:
        raise LightingError(f"shprt: the scene has {len(envs)} environment emitters; "
                            "only one is supported.")
    return (envs[0] if envs else None), [e for e in ems if emitter_class(e) in _DIRECT]


def local_emitters(scene) -> list:
    """The scene's local lights (point, spot, projector, area) as
    :class:`~.local.LocalLight` s, in the scene's emitter order."""
    from .local import is_local, local_light
    return [local_light(e) for e in scene.emitters() if is_local(e)]


def environment_emitter(scene):
    """The scene's environment emitter (``envmap``/``constant``/``sunsky``), None when
    it has only ``directional`` lights (else :class:`LightingError`)."""
    return scene_emitters(scene)[0]


def _spectrum_np(v) -> np.ndarray:
    """Mitsuba Spectrum/Color value -> numpy [C, N] float64."""
    import drjit as dr
    a = np.asarray(dr.detach(v), dtype=np.float64)
    if a.ndim == 1:
        a = a[None, :]
    return a


def eval_radiance(emitter, d_world) -> np.ndarray:
    """The emitter's radiance arriving from world directions ``d_world [N, 3]``
    (``emitter.eval`` at ``wi = -d``): float64 ``[C, N]``. The one way PRT reads an
    environment: Mitsuba's own lookup (bilinear for an envmap), ``to_world`` and
    ``scale`` included."""
    import mitsuba as mi
    import drjit as dr
    d_world = np.asarray(d_world, dtype=np.float64)
    si = dr.zeros(mi.SurfaceInteraction3f, d_world.shape[0])
    si.wi = mi.Vector3f(-d_world[:, 0], -d_world[:, 1], -d_world[:, 2])
    return _spectrum_np(emitter.eval(si))


def to_world_matrix(emitter) -> np.ndarray:
    """The 3x3 linear part of the emitter's ``to_world`` (float64), read from its
    parameters; a :class:`LightingError` when it is missing, singular or not
    finite (the lighting's orientation is never guessed)."""
    import mitsuba as mi
    params = mi.traverse(emitter)
    if "to_world" not in params:
        raise LightingError(f"shprt: cannot read the 'to_world' transform of {emitter_label(emitter)} "
                            f"(its parameters: {', '.join(params.keys())}); the lighting's orientation "
                            "would be unknown")
    M = np.array(params["to_world"].matrix, dtype=np.float64)
    M = M.reshape(4, 4) if M.size == 16 else M[..., 0]
    R = M[:3, :3]
    if not (np.all(np.isfinite(R)) and abs(np.linalg.det(R)) > 1e-12):
        raise LightingError(f"shprt: the 'to_world' transform of {emitter_label(emitter)} is singular "
                            f"or not finite:\n{R}")
    return R


def check_rotation(emitter) -> None:
    """A :class:`LightingError` unless the environment's ``to_world`` is a rotation
    (singular values 1 within 1e-5, det +1). With a scale or shear, ``path``'s
    image of the map differs from the projection of ``emitter.eval`` that SH
    lighting is made of, so such a transform is refused rather than shaded unlike
    the reference."""
    R = to_world_matrix(emitter)
    err = float(np.abs(np.linalg.svd(R, compute_uv=False) - 1.0).max())     # its scales, from 1
    if err > 1e-5 or np.linalg.det(R) < 0:
        raise LightingError(
            f"shprt: the 'to_world' of {emitter_label(emitter)} is not a rotation (singular values "
            f"differ from 1 by {err:.3g}, "
            f"det {np.linalg.det(R):.4g}): scales, shears and mirrors of an environment are not "
            "supported; use a pure rotation (and the emitter's 'scale' for brightness)")


def emitter_scale(emitter) -> float:
    """The emitter's ``scale`` parameter (1 when it has none)."""
    import mitsuba as mi
    params = mi.traverse(emitter)
    return float(np.asarray(params["scale"]).reshape(-1)[0]) if "scale" in params else 1.0
