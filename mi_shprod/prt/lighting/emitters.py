r"""Mitsuba's emitters as PRT sees them: which are supported, how to read them.

* the environment (``envmap``, ``constant`` or ``sunsky``; at most one) is
  projected onto SH (:mod:`.lighting`); ``directional`` lights are shaded exactly
  (:mod:`.direct`); any other emitter is a :class:`LightingError` naming it;
* the envmap's local frame is Mitsuba's, Y up: ``d = (sinφ sinθ, cosθ, −cosφ sinθ)``
  (:func:`_local_dirs`); radiance is read through ``emitter.eval`` (:func:`_eval_env`).
"""
from __future__ import annotations

import re

import numpy as np

from ...quadrature import product_directions
from ..common.errors import LightingError  # noqa: F401  (raised here)




def emitter_class(emitter) -> str:
    """The emitter's plugin class (Mitsuba's ``class_name()``, e.g. 'EnvironmentMapEmitter')."""
    return emitter.class_name()


def emitter_label(emitter) -> str:
    """'envmap 'env' (file sky.exr)'-style description for error messages."""
    kind = _SUPPORTED.get(emitter_class(emitter), emitter_class(emitter))
    txt = f"{kind} '{emitter.id()}'" if emitter.id() else kind
    m = re.search(r'filename\s*=\s*"([^"]*)"', str(emitter))   # only for the message
    return txt + (f" (file {m.group(1)})" if m else "")


_SUPPORTED = {"EnvironmentMapEmitter": "envmap", "ConstantBackgroundEmitter": "constant",
              "SunskyEmitter": "sunsky"}


_DIRECT = {"DirectionalEmitter": "directional"}


def scene_emitters(scene):
    """``(environment emitter or None, [directional emitters])`` of a scene.

    The environment (``envmap``, ``constant`` or ``sunsky``; at most one) goes
    through SH, ``directional`` emitters are shaded exactly (:mod:`.direct`); any
    other emitter is a :class:`LightingError` naming it, as is a scene without any."""
    ems = list(scene.emitters())
    if not ems:
        raise LightingError(
            "shprt: the scene has no emitter. The PRT integrator shades with distant "
            "lighting: add an <emitter type=\"envmap\"> (or \"constant\", \"sunsky\", \"directional\").")
    bad = []
    for e in ems:
        cls = emitter_class(e)
        if cls not in _SUPPORTED and cls not in _DIRECT:
            what = cls
            shape = e.get_shape() if hasattr(e, "get_shape") else None
            if shape is not None:
                what = f"area light '{cls}' on shape '{shape.id()}'"
            elif e.id():
                what = f"'{cls}' (id '{e.id()}')"
            else:
                what = f"'{cls}'"
            bad.append(what)
    if bad:
        raise LightingError(
            "shprt: unsupported emitter(s): " + ", ".join(bad) + ". Only distant lighting "
            "can be shaded: an 'envmap', 'constant' or 'sunsky' environment (projected onto SH; "
            "sunsky's sun is split off and shaded exactly) and 'directional' lights (shaded "
            "exactly); point, spot and area lights are not supported by this integrator.")
    envs = [e for e in ems if emitter_class(e) in _SUPPORTED]
    if len(envs) > 1:
        raise LightingError(f"shprt: the scene has {len(envs)} environment emitters; "
                            "only one is supported.")
    return (envs[0] if envs else None), [e for e in ems if emitter_class(e) in _DIRECT]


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


def _eval_env(emitter, d_world: np.ndarray) -> np.ndarray:
    """Emitter radiance toward world directions d (arriving from d): [C, N]."""
    import mitsuba as mi
    import drjit as dr
    si = dr.zeros(mi.SurfaceInteraction3f, d_world.shape[0])
    si.wi = mi.Vector3f(-d_world[:, 0], -d_world[:, 1], -d_world[:, 2])
    return _spectrum_np(emitter.eval(si))


def _to_world_matrix(emitter) -> np.ndarray:
    """The 3x3 linear part of the emitter's ``to_world`` (raises, never guesses)."""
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


def _frame_map():
    """A: standard SH-frame coordinates s = (sinθcosφ, sinθsinφ, cosθ) -> envmap local d."""
    # d_local = (sinφ sinθ, cosθ, -cosφ sinθ) = (s_y, s_z, -s_x)
    return np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])


def _local_dirs(th, ph):
    """Mitsuba envmap local frame (Y up): d = (sinφ sinθ, cosθ, -cosφ sinθ), [Nθ, Nφ, 3]."""
    return product_directions(np.cos(th), np.sin(th), ph, frame=_frame_map())


def _scale_of(emitter) -> float:
    import mitsuba as mi
    params = mi.traverse(emitter)
    return float(np.asarray(params["scale"]).reshape(-1)[0]) if "scale" in params else 1.0
