r"""The ``shprt`` Mitsuba integrator: PRT shading through generalized SH products.

``import mi_shprod`` registers it for the active variant and, through
``mi.detail.add_variant_callback``, for every variant set later, so a scene file
can say ``<integrator type="shprt"/>``. Its documentation (the XML properties) is
:data:`DOC`, which is also the class docstring.
"""
from __future__ import annotations

import logging
import time

from .common.errors import GradientError, PropertyError  # noqa: F401  (re-exported)
from .common.logs import error, warn
from .passes import pass_seed, passes as render_passes
from .lighting import shenv as _shenv
from .plan.frame import FramePlan, SceneFingerprints, update  # noqa: F401
from .plan.properties import DEFAULTS, Config, channel_names, doc_table  # noqa: F401
from .shading.pixel import Shader, shade_with_aovs
from .shading.vertex import VertexShader
from .shading import frozen as _frozen
from .shading.frozen import FrozenPass

log = logging.getLogger("mi_shprod")

DOC = r"""
.. _integrator-shprt:

Spherical-harmonics PRT (:monosp:`shprt`)
-----------------------------------------

{PROPERTIES}
Shades every camera ray's first hit x with the direct environment lighting
L_o = ∫ L(ω) V(x, ω) ρ(x, ω_o, ω) dω, where L is the scene's environment
emitter projected onto SH per RGB channel, V the binary visibility of the
environment (precomputed per mesh vertex, or on an analytic shape's (u, v) grid,
and interpolated) and ρ the shape's BSDF slice; each at
its own order, multiplied and integrated by ``mi_shprod.product_integral``.
Shading points are grouped by their orders and each group runs on its own exact
grid. Light bounced between surfaces (interreflection) is added as precomputed
transfer, linear in the lighting (``mi_shprod.prt.transfer.indirect``): a
transfer vector per node and channel for diffuse receivers, the bounced incident
radiance at its own order n_I (a matrix [n_I², n_L²] per node) for glossy ones,
shaded with ∫ L_ind ρ beside ∫ L V ρ. ``max_depth`` has ``path``'s meaning and
default (-1: all bounces), so ``shprt`` and ``path`` in one scene file render the
same light transport; the summary says how many bounces were added and what each
added. Not carried: glossy senders' highlights (a sender reflects as a diffuse
surface of its directional albedo), light reflected by a surface's back side,
bounced light on analytic shapes named in ``pixel_visibility`` (meshes with render-time
visibility carry it on a refined lattice), and, with ``dynamic``
shapes, bounced light to, from or blocked by the dynamic shapes.

Lighting: an ``envmap``, ``constant`` or ``sunsky`` environment through SH (or a
``shenv``, SH coefficients as an emitter, taken exactly), and
what SH cannot carry shaded exactly at each hit with a shadow ray and
``bsdf.eval`` (``mi_shprod.prt.lighting.direct``): ``directional`` lights,
``sunsky``'s sun, an envmap's compact sun where SH cannot carry it
(``sun_threshold``, ``auto`` by default; a lobe wider than 10°, up to 30°, by
sampling its pixels), and the mirror term of Dirac coatings
such as ``plastic``'s. Local lights (``point``, ``spot``, ``projector``,
``area`` on any shape) are shaded by emitter sampling as
``direct`` does (``mi_shprod.prt.lighting.local``): one exact shadow ray for a
delta light, ``emitter_samples`` per camera sample for an area light (noisy like
``direct``, averaged by the camera samples), read live from the emitter so that
moving or recolouring one through ``mi.traverse`` needs no precomputation; their
bounced light goes through the interreflection nodes, from shadow rays per node.
The camera sees an area light's emitted radiance unless ``hide_emitters``.
Lobes that SH cannot carry at ``max_order`` (near-mirror BSDFs) are shaded by
BSDF sampling against the environment with a shadow ray per sample
(``lobe_sampling``, ``mi_shprod.prt.shading.sampled``).
An environment whose ``to_world`` is not a rotation (scaled, sheared) and
perfectly specular BSDFs raise an error naming them. Requires a JIT variant
(``llvm_*`` or ``cuda_*``) in RGB or monochrome mode.

Load scenes with ``mi.load_file(path, optimize=False)`` to keep shape ids
(Mitsuba merges meshes sharing a BSDF by default); merged meshes still render.

Changing the scene between frames the Mitsuba way (``params = mi.traverse(scene)``,
``params[...] = ...``, ``params.update()``) is noticed at O(1) cost per frame (see
``mi_shprod.prt.common.fingerprints``) and redoes only what depends on the change: the lighting
for emitter parameters, one shape's BRDF for its BSDF parameters, visibility for
geometry (the frame's plan, ``integ.plan``, shares every record that did not change;
``integ.changes`` says, typed, what the frame redid; a warning is given once per
cause). Moving shapes: name them in ``dynamic`` (shadow fields, ``mi_shprod.prt.plan.dynamic``).
Each gets an occlusion field around its rest pose; the other shapes' visibility is
precomputed against the static shapes only, and each frame the fields of the
dynamic shapes in range join the product at their own orders (``oof_orders``):
moving a dynamic shape (``vertex_positions``, ``to_world``) recovers its rigid
motion and re-casts no receiver ray. A shape not named ``dynamic`` that moves
has its scene's visibility recomputed.

Gradients (``mi.render(scene, params, ...)``, forward and reverse): exact, noise-free
gradients reach the lighting (an envmap's ``data``, ``scale`` and ``to_world``, a
``constant``'s radiance, an ``shenv``'s ``coeffs``, ``scale`` and ``to_world``, a
``directional`` light's irradiance and direction; ``mi_shprod.prt.lighting.lighting_ad``)
and the BSDF parameters (a diffuse reflectance, a roughness ``alpha``, textures), with
``max_depth=2``. Where a gradient would be missing or wrong a ``GradientError`` names
the parameter and the reason: shape geometry and local lights (precomputed on the
host), bounced light (``max_depth`` other than 2), a bright region split off the
environment (set ``sun_threshold=0``), lobes shaded by BSDF sampling, an
approximate grid (``grid_t``) and area lights in the products.

.. tabs::

    .. code-tab:: xml

        <integrator type="shprt">
            <string name="brdf_orders" value="teapot:11"/>
            <integer name="visibility_order" value="5"/>
        </integrator>

    .. code-tab:: python

        'type': 'shprt',
        'brdf_orders': 'teapot:11',
        'visibility_order': 5
"""
DOC = DOC.replace("{PROPERTIES}", doc_table())


# ---------------------------------------------------------------------------
# the Mitsuba plugin class (defined per variant) and its registration

_CLASSES = {}


def _check_variant(variant):
    if variant is None:
        raise RuntimeError("shprt: no Mitsuba variant is set")
    if variant.startswith("scalar"):
        raise RuntimeError(f"shprt: the '{variant}' variant is not supported: the PRT integrator needs "
                           "a JIT variant such as 'llvm_ad_rgb' or 'cuda_ad_rgb' (mi.set_variant(...)).")
    if "spectral" in variant or "polarized" in variant:
        raise RuntimeError(f"shprt: the '{variant}' variant is not supported: the PRT integrator "
                           "shades RGB (or monochrome) channels; use e.g. 'llvm_ad_rgb' or 'cuda_ad_rgb'.")


def integrator_class(variant=None):
    """The ``SHPRTIntegrator`` class for a JIT variant (default: the active one)."""
    import mitsuba as mi
    variant = variant or mi.variant()
    _check_variant(variant)
    if variant != mi.variant():
        raise RuntimeError(f"shprt: integrator_class({variant!r}) needs that variant to be active")
    cls = _CLASSES.get(variant)
    if cls is None:
        cls = _define_class()
        _CLASSES[variant] = cls
    return cls


def _define_class():
    import mitsuba as mi
    import drjit as dr

    class SHPRTIntegrator(mi.SamplingIntegrator):
        __doc__ = DOC

        def __init__(self, props=None):
            if props is None:
                props = mi.Properties("shprt")
            super().__init__(props)
            _check_variant(mi.variant())
            self.config = Config.from_props(props)   # the XML properties, parsed once
            self._aov_channels = channel_names(self.config.aovs)
            self.plan = None            # FramePlan of the last frame (None before the first)
            self.changes = None         # Changes that led to it
            self.shader = None          # Shader of self.plan
            self._fps = None            # SceneFingerprints of the last prepare_scene()
            self._vertex = VertexShader()   # shading='vertex': per-vertex colours across frames
            self._vframe = None         # this render() call's VertexFrame (or None)
            self._frozen = FrozenPass()   # the recorded camera pass of vertex-shaded frames
            self._in_render = False     # the C++ render re-enters render() through this override
            self._warned = set()        # causes already warned about (once per cause)
            self.timings = {}

        # -- the frame plan (once per scene; what a change touches is redone)
        def prepare_scene(self, scene):
            """The plan of ``scene`` for this frame (:func:`~mi_shprod.prt.plan.frame.update`).

            Change detection costs O(1) per object (:mod:`mi_shprod.prt.common.fingerprints`);
            when something changed, only what depends on it is recomputed, and
            ``self.changes`` says what."""
            fps = SceneFingerprints(scene)
            fps.check_gradients(scene)
            self._fps = fps
            plan, changes = update(self.plan, fps, self.config, scene)
            self.changes = changes
            if plan is not self.plan:
                self.plan, self.shader = plan, Shader(plan)
                if log.isEnabledFor(logging.INFO):
                    log.info("%s", plan.summary())
                for cause, text in plan.warnings:       # once per cause, not per frame
                    if cause not in self._warned:
                        self._warned.add(cause)
                        warn("shprt: " + text)
            fps.check_bsdf_gradients(plan)   # after the plan is kept: a later frame reuses it
            fps.check_light_gradients(plan)
            return plan

        @property
        def state(self):
            """The current :class:`~mi_shprod.prt.plan.frame.FramePlan` (None before the
            first render); the same object as :attr:`plan`."""
            return self.plan

        def summary(self) -> str:
            """What ``shprt`` chose for the last precomputation, in words: orders, grids,
            visibility mode, times and memory per shape, notes and warnings (the same
            text the CLI prints). ``timings`` holds the last render's stage times
            (``prepare``, ``shading``, ``total``, ``passes``, ``precomputed`` and
            ``precompute.*``)."""
            return self.plan.summary() if self.plan is not None else ""

        @property
        def last_summary(self) -> str:
            """:meth:`summary` (the text of the last frame's plan)."""
            return self.summary()

        @property
        def vertex_frame(self):
            """The last frame's per-vertex colours (``shading='vertex'``), or None."""
            return self._vertex.frame

        def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
            if self._in_render:   # the C++ render re-enters through this override
                return mi.SamplingIntegrator.render(self, scene, sensor, seed, spp, develop, evaluate)
            try:
                return self._render(scene, sensor, seed, spp, develop, evaluate)
            except Exception as ex:
                # mi.render wraps this exception in drjit.custom(...): say the real one
                error(f"shprt: {type(ex).__name__}: {ex}")
                raise

        def _render(self, scene, sensor, seed, spp, develop, evaluate):
            t0 = time.perf_counter()
            before = self.plan
            # 1. this frame's plan (reused as it is when nothing changed)
            plan = self.prepare_scene(scene)
            shader = self.shader
            shader.begin_pass(self._fps)      # the lighting's derivatives, in a pass that has any
            if shader.fields is not None:
                shader.fields.lanes_by_k = {}
            t1 = time.perf_counter()
            # 2. the passes: at most max_wavefront camera samples at once, each its own seed
            passes = render_passes(scene, sensor, spp, self.config.max_wavefront) if develop else [int(spp)]
            self._in_render = True
            vf = None
            frozen = False
            try:
                # 3. shading='vertex': the vertex colours once for the whole call (all passes)
                vf = self._vertex.prepare(shader, scene, sensor, plan.fps) \
                    if self.config.shading == "vertex" else None
                self._vframe = vf
                # 4. the camera samples (sample() below), pass by pass
                frozen = _frozen.eligible(shader, vf, len(passes), bool(self.config.aovs))
                if frozen:      # replayed without re-tracing (shading.frozen)
                    sens = scene.sensors()[sensor] if isinstance(sensor, int) else sensor
                    img = self._frozen.render(self, scene, sens, seed, passes[0], develop, evaluate, vf, shader)
                elif len(passes) == 1:
                    img = mi.SamplingIntegrator.render(self, scene, sensor, seed, passes[0], develop, evaluate)
                else:
                    acc = None
                    for i, n in enumerate(passes):
                        part = mi.SamplingIntegrator.render(self, scene, sensor, pass_seed(seed, i), n,
                                                            True, True)
                        acc = part * float(n) if acc is None else acc + part * float(n)
                        dr.eval(acc)
                    img = acc * (1.0 / float(sum(passes)))
                # shading time = until the image exists (mi.render asks for a lazy
                # image; PRT evaluates its shading anyway, so evaluating is free)
                dr.eval(img)
                dr.sync_thread()
            finally:
                self._in_render = False
                self._vframe = None
            t2 = time.perf_counter()
            # 5. what this call did
            fresh = plan is not before
            self.timings = {"prepare": t1 - t0, "shading": t2 - t1, "total": t2 - t0,
                            "passes": len(passes), "precomputed": fresh,
                            "frozen": "replayed" if frozen and self._frozen.replays > 0 else
                                      ("recorded" if frozen else "no")}
            if plan.dynamic is not None:
                # shading lanes per number of product inputs k (vertex-site lanes only
                # when the vertex colours were recomputed this call)
                self.timings["lanes_by_k"] = dict(sorted(shader.fields.lanes_by_k.items()))
                self.timings["moved"] = [d.name for d in plan.dynamic.shapes.values() if d.moved] \
                    if fresh else []
            if vf is not None:
                self.timings.update({"vertex": vf.seconds, "vertex_lanes": 0 if vf.reused else vf.lanes,
                                     "vertex_reused": vf.reused})
            # this frame's precomputation: zeros when nothing changed (the plan is reused)
            self.timings.update({f"precompute.{k}": (v if fresh else 0.0) for k, v in plan.timings.items()})
            return img

        def sample(self, scene, sampler, ray, medium=None, active=True):
            # the frame's shader: render() prepared it; called on its own, prepare now
            shader = self.shader if self._in_render else None
            if shader is None:
                self.prepare_scene(scene)
                shader = self.shader
                shader.begin_pass(self._fps)
            # the radiance of the camera rays' first hits (and the AOVs of aov_names())
            if self.config.aovs:
                return shade_with_aovs(shader, scene, ray, active, vertex=self._vframe,
                                       names=self.config.aovs, sampler=sampler)
            # shading='vertex': hits on vertex-shaded shapes interpolate the frame's colours
            L, valid = shader.radiance(scene, ray, active, vertex=self._vframe, sampler=sampler)
            return L, valid, []

        def aov_names(self):
            """The film channels of the ``aovs`` property (:mod:`mi_shprod.prt.shading.aovs`):
            e.g. ``['visibility', 'transfer', 'orders.nL', 'orders.nV', 'orders.nrho']``;
            ``mi.render`` returns them after the R, G, B (, A) channels."""
            return self._aov_channels

        def to_string(self):
            return f"SHPRTIntegrator[{self.config!r}]"

    SHPRTIntegrator.__name__ = "SHPRTIntegrator"
    SHPRTIntegrator.__qualname__ = "SHPRTIntegrator"
    return SHPRTIntegrator


def _factory(props):
    import mitsuba as mi
    return integrator_class(mi.variant())(props)


def register():
    """Register ``shprt`` for the active variant (no-op when none is set)."""
    import mitsuba as mi
    v = mi.variant()
    if v is None:
        return False
    mi.register_integrator("shprt", _factory)
    _shenv.register()        # the SH environment emitter, for the same variants
    return True


def _on_variant_change(old, new):
    if new is not None:
        try:
            register()
        except (RuntimeError, TypeError, ValueError) as ex:  # never break mi.set_variant
            log.warning("shprt: could not register for variant %s: %s", new, ex)


def _install():
    import mitsuba as mi
    try:
        mi.detail.add_variant_callback(_on_variant_change)
    except AttributeError as ex:  # pragma: no cover - a Mitsuba without variant callbacks
        log.warning("shprt: mi.detail.add_variant_callback unavailable (%s); call "
                    "mi_shprod.prt.register() after mi.set_variant()", ex)
    register()


_install()
