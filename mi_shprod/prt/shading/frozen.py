r"""Frozen camera passes: a vertex-shaded frame's camera rays replayed without
re-tracing (``dr.freeze``; the ``freeze`` property, off by default: on the LLVM
backend the pass traces in well under a millisecond and a replay measured no
faster, ``docs/bench/relight_freeze.txt``).

With ``shading='vertex'`` the camera pass of a frame only intersects the camera
rays and interpolates the frame's vertex colours (and looks up the environment
where a ray escapes). Its code is the same from frame to frame while the scene's
*structure* stays (the vertex-shaded shapes, their faces and colour buffers'
layout, the sensor, film, seed and sample count); only array contents change:
new vertex colours on a relit frame, a camera or an environment rotation. Such a
pass is recorded once by ``dr.freeze`` and replayed: Dr.Jit launches the recorded
kernels on the new inputs and skips Python tracing and kernel assembly.

The frozen function's inputs are explicit (Dr.Jit refuses implicit ones): the
scene and the sensor (Mitsuba objects, whose arrays ``dr.freeze`` traverses:
the environment's ``to_world`` and bitmap, the sensor's transform) and, per
vertex-shaded shape, its colour buffer, face buffer and shape pointer.
Everything the pass decides in Python enters the *key* (:func:`structure_key`);
a different key records anew. A pass is frozen only where nothing else runs in it
(:func:`eligible`): no pixel-shaded group, no exact direct terms (their
directions are host values), no visible area lights, no AOVs, one render pass,
and no gradients (a frozen function cannot pass derivatives through).
"""
from __future__ import annotations


def eligible(shader, vframe, n_passes: int, aovs: bool) -> bool:
    """Whether this frame's camera pass may be frozen (module docstring)."""
    import drjit as dr
    cfg = shader.config
    if not cfg.freeze or vframe is None or vframe.grads or aovs or n_passes != 1:
        return False
    if shader.has_direct or shader.has_area or shader.light_ad is not None or cfg.max_depth < 2:
        return False
    if any(g.site != "vertex" for g in shader.plan.groups.values()):
        return False
    return not any(dr.grad_enabled(it.colours) for it in vframe.items)


def structure_key(shader, vframe, scene, sensor, seed, spp, develop, evaluate) -> tuple:
    """What the camera pass's Python code depends on besides array contents."""
    import drjit as dr
    plan = shader.plan
    items = tuple((id(it.entry.shape), it.offset, dr.width(it.colours), dr.width(it.faces)) for it in vframe.items)
    film = sensor.film()
    return (id(scene), id(sensor), int(seed), int(spp), bool(develop), bool(evaluate),
            tuple(film.crop_size()), id(plan.env), shader.config.hide_emitters, items)


class FrozenPass:
    """The integrator's recorded camera pass (one per integrator, re-recorded
    when the structure key changes). ``replays``: passes replayed since the last
    recording; ``recordings``: how many were made."""

    def __init__(self):
        self._key, self._fn = None, None
        self.replays, self.recordings = 0, 0

    def render(self, integrator, scene, sensor, seed, spp, develop, evaluate, vframe, shader):
        """The image of the camera pass, through the recording for this structure."""
        import mitsuba as mi
        import drjit as dr
        key = structure_key(shader, vframe, scene, sensor, seed, spp, develop, evaluate)
        if key != self._key:
            def camera_pass(scene_, sensor_, buffers):
                return mi.SamplingIntegrator.render(integrator, scene_, sensor_, seed, spp, develop, evaluate)
            self._fn, self._key = dr.freeze(camera_pass), key
            self.recordings += 1
            self.replays = -1
        buffers = [(it.colours, it.faces, it.ptr) for it in vframe.items]
        img = self._fn(scene, sensor, buffers)
        self.replays += 1
        return img
