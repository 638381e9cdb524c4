r"""The frame plan: everything one frame of ``shprt`` shades with, built from the
previous frame's plan and what changed.

    plan, changes = update(previous_plan, fingerprints, config, scene)

A :class:`FramePlan` holds immutable records: the lighting, one
:class:`ShapePlan` per shape (its BRDF record, its visibility and this frame's
orders), the :class:`GroupPlan` s of shading points that share orders (each on
its own exact grid), the dynamic shapes' fields and poses and the direct terms.
What did not change since ``previous_plan`` (:class:`SceneFingerprints`, O(1)
per object) is reused *by reference*: the same lighting projection, the same
BRDF record, the same visibility data; :class:`~mi_shprod.prt.plan.changes.Changes`
says what was redone. When nothing changed, ``update`` returns the previous plan
itself, so ``plan is previous_plan`` is the test of a frame with no precomputation.

The steps of :func:`update`, each a function below:

1. lighting: reused, relit (an envmap's rotation / scale: the coefficients are
   rotated and rescaled, no re-projection) or projected (:func:`_lighting`);
2. shapes: ids, names and which are dynamic, checked against the properties;
3. BRDFs: a record per shape, recomputed only where its BSDF changed (:func:`_brdf`);
4. visibility: per shape, recomputed only where geometry changed; with dynamic
   shapes, the static shapes' against the static scene only
   (:func:`.visibility_records.shape_visibility`);
5. orders: every override and cap once, :func:`mi_shprod.prt.plan.orders.orders_for`;
6. groups: shading points sharing (visibility mode, orders, BRDF path, site);
   then the interreflected transfer (``max_depth``: :mod:`.indirect`), reused while
   the geometry, BSDFs and lighting order are the same, and this frame's view of it;
7. dynamic shapes: their static-shadow lattices where they moved
   (:mod:`mi_shprod.prt.plan.dynamic`);
8. warnings: situations a user cannot see in the image (:func:`.summary.warnings`).
"""
from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field, replace
from types import MappingProxyType

import numpy as np

from . import area_lights as _area
from . import dynamic as _dynamic
from . import indirect as _indirect
from . import orders as _orders
from . import summary as _summary
from . import visibility_records as _visrec
from .records import (BRDFRecord, GroupPlan, ShapeBase, ShapePlan, VisibilityRecord,  # noqa: F401
                      VisibilityView, chunk_lanes, view)
from .changes import Changes, Lighting as LightingChange
from .orders import PropertyError, Request, ShapeRequest, requested
from .properties import Config
from ..common.errors import GradientError, LightingError, UnsupportedShapeError  # noqa: F401
from ..common.fingerprints import fingerprint
from ..lighting.emitters import local_emitters
from ..lighting.local import is_local
from ..lighting import projection as _lighting
from ..lighting import lighting_ad as _lighting_ad
from ..transfer import brdf as _brdf
from ..transfer import instances as _instances
from ..transfer import lobe_ad as _lobe_ad
from ..transfer import lobe_table as _lobe_table
from ..transfer import rigid as _rigid
from ..transfer import visibility as _vis
from ..transfer.keys import geometry_hashes, shape_geometry_hash
from ...diskcache import Cache, Hasher
from ...resolution import exact_resolution

PROBE_POINTS = _visrec.PROBE_POINTS


class SceneFingerprints:
    """What a frame's plan depends on, read in O(1) per object
    (:mod:`mi_shprod.prt.common.fingerprints`): the shapes (identity and geometry),
    their BSDFs and the emitters."""

    def __init__(self, scene):
        expanded = _instances.expand(scene)     # instances: their groups' shapes, placed
        self.scene, self._shapes = scene, [s for s, _ in expanded]   # scene kept alive: id() stays unique
        self.geometry = tuple(fingerprint(s, exclude_nested=True) if r is None else
                              _instances.geometry_fingerprint(r) for s, r in expanded)
        shapes = self._shapes
        # the shapes' identities (class, object, registry id) are part of their fingerprints
        self.shape_ptrs = tuple(fp.key[0] for fp in self.geometry)
        self.bsdfs = tuple(fingerprint(s.bsdf()) for s in shapes)
        # distant emitters (the SH lighting and the exact directional terms) apart
        # from the local lights, which are read live and only re-gather bounced light
        ems = list(scene.emitters())
        local = [is_local(e) for e in ems]
        self.emitters = tuple(fingerprint(e) for e, loc in zip(ems, local) if not loc)
        self.local = tuple(fingerprint(e) for e, loc in zip(ems, local) if loc)
        self._emitter_objs = tuple(e for e, loc in zip(ems, local) if not loc) + \
            tuple(e for e, loc in zip(ems, local) if loc)

    def __eq__(self, other):
        return (isinstance(other, SceneFingerprints) and self.scene is other.scene
                and self.shape_ptrs == other.shape_ptrs and self.geometry == other.geometry
                and self.bsdfs == other.bsdfs and self.emitters == other.emitters
                and self.local == other.local)

    def check_gradients(self, scene):
        """Raise where a parameter with gradients enabled cannot receive any: the
        shapes' geometry (the visibility is precomputed on the host), local lights,
        and the parameters of distant emitters other than those
        :mod:`~mi_shprod.prt.lighting.lighting_ad` differentiates (an envmap's
        ``data``/``scale``/``to_world``, a constant's radiance, an ``shenv``'s
        ``coeffs``/``scale``/``to_world``, a directional light's irradiance and
        ``to_world``)."""
        bad = []
        n_dist = len(self.emitters)
        for i, (em, fp) in enumerate(zip(self._emitter_objs, self.emitters + self.local)):
            ok = _lighting_ad.differentiable_params(em) if i < n_dist else ()
            bad += [f"emitter '{em.id()}': {k}" for k in fp.grad_params if k not in ok]
        for sh, fp in zip(self._shapes, self.geometry):
            bad += [f"shape '{sh.id()}': {k}" for k in fp.grad_params]
        if bad:
            raise GradientError(
                "shprt: gradients are enabled on " + ", ".join(bad) + ", which cannot receive "
                "any: the visibility precomputation (shape geometry) and local lights run on the "
                "host (not differentiable), so their gradients would be silently zero. Disable them "
                "(dr.disable_grad) or use Mitsuba's 'prb'/'direct' integrators for these parameters. "
                "Differentiable through shprt: BSDF parameters, an envmap's data/scale/to_world, a "
                "constant emitter's radiance, an shenv's coeffs/scale/to_world, a directional "
                "light's irradiance/to_world.")

    def light_grad_params(self) -> list:
        """``"emitter 'id': key"`` for the distant emitters' parameters with gradients
        enabled (those :meth:`check_gradients` let through)."""
        return [f"emitter '{em.id()}': {k}" for em, fp in zip(self._emitter_objs, self.emitters)
                for k in fp.grad_params]

    def check_light_gradients(self, plan):
        """Raise where a lighting parameter with gradients enabled would receive a wrong
        or partial gradient in ``plan``: bounced light (precomputed on the host from the
        lighting), a bright region split off the environment (its sun or lobe is taken
        from the bitmap on the host), lobes shaded by BSDF sampling, an approximate
        grid (``grid_t``: the gradient pass integrates on the exact one), area lights
        in the products. A ``sunsky`` has no differentiable projection."""
        named = self.light_grad_params()
        if not named:
            return
        env = ", ".join(named)
        why = None
        split = [dl for dl in plan.lighting.direct if getattr(dl, "emitter", None) is None]
        if plan.indirect is not None:
            why = (f"this render adds light bounced between surfaces (max_depth={plan.config.max_depth}), "
                   "whose transfer is precomputed on the host from the lighting. Render the gradient "
                   "with max_depth=2 (direct light) or use Mitsuba's 'prb'")
        elif plan.lighting.kind == "sunsky":
            why = "a sunsky's sky is projected on the host; use an envmap, constant or shenv emitter"
        elif split:
            why = ("a bright region of the environment is split off and shaded exactly (" +
                   "; ".join(dl.source for dl in split) + "), taken from the bitmap on the host. "
                   "Set sun_threshold=0 (all of the map in SH) for the gradient")
        elif any(e.brdf_record.sampled for e in plan.shapes):
            why = ("shape(s) shade their lobe by BSDF sampling (lobe_sampling); set "
                   "lobe_sampling='never' for the gradient")
        elif plan.config.grid_t is not None:
            why = (f"the products use the approximate grid grid_t={plan.config.grid_t}, the gradient "
                   "pass the exact one; use grid_t='exact'")
        elif any(ll.mode == "sh" for ll in plan.local):
            why = "area lights are in the products (area_lights 'sh'); use the exact mode"
        if why:
            raise GradientError(f"shprt: gradients are enabled on {env}, but {why}.")

    def check_bsdf_gradients(self, plan):
        """Raise where a BSDF parameter with gradients enabled would receive a wrong
        gradient in ``plan``: one bounced light depends on (the interreflected transfer
        is precomputed on the host from every shape's BSDF, so its part of the
        gradient would be missing), or a lobe shaded by BSDF sampling (whose estimate
        is not differentiated with respect to the BSDF), or a parameter the BSDF
        plugin itself differentiates only in part (:func:`~.lobe_ad.derivative_check`,
        once per plugin and parameter). Elsewhere the BSDF's lobe is evaluated or
        projected by Dr.Jit at render time, and its gradient is exact."""
        grads = [(e, [f"bsdf.{k}" for k in self.bsdfs[e.index].grad_params]) for e in plan.shapes]
        grads = [(e, keys) for e, keys in grads if keys]
        if not grads:
            return
        named = ", ".join(f"shape '{e.name}': " + ", ".join(keys) for e, keys in grads)
        if plan.indirect is not None:
            raise GradientError(
                f"shprt: gradients are enabled on {named}, but this render adds light bounced "
                f"between surfaces (max_depth={plan.config.max_depth}), whose transfer is "
                "precomputed on the host from every shape's BSDF: its part of these gradients "
                "would be missing. Render the gradient with max_depth=2 (direct light; the "
                "gradients of BSDF parameters are then exact) or use Mitsuba's 'prb'.")
        wrong = []
        for e, _ in grads:
            bsdf = e.shape.bsdf()
            for k in self.bsdfs[e.index].grad_params:
                why = _lobe_ad.derivative_check(bsdf, k)
                if why:
                    wrong.append(f"shape '{e.name}': bsdf.{k} ({why})")
        if wrong:
            raise GradientError(
                "shprt: gradients are enabled on " + "; ".join(wrong) + ". The plugin differentiates "
                "this parameter only in part, so any integrator's gradient of it would be wrong; "
                "disable its gradient (dr.disable_grad) or optimise another parameter.")
        sampled = [e.name for e, _ in grads if e.brdf_record.sampled]
        if sampled:
            raise GradientError(
                f"shprt: gradients are enabled on {named}, but shape(s) "
                + ", ".join(f"'{n}'" for n in sampled) + " shade their lobe by BSDF sampling "
                "(lobe_sampling), whose estimate shprt does not differentiate with respect to "
                "the BSDF. Set lobe_sampling='never' (the SH lobe up to max_order, differentiable) "
                "or use Mitsuba's 'prb'.")


@dataclass(frozen=True, eq=False)
class FramePlan:
    """Everything one frame shades with (module docstring). ``lighting_raw``: the
    projection as computed (shared across frames while the emitters do not change
    beyond a rotation / scale); ``lighting``: this frame's view of it (its order
    after caps); ``light``: the coefficients the products use [C, n_L²];
    ``shapes``: :class:`ShapePlan` per shape in scene order; ``groups``: key →
    :class:`GroupPlan`; ``dynamic``: the dynamic shapes' state or None;
    ``warnings``: ``(cause, text)`` pairs (``notes``: those about this frame only,
    e.g. a non-rigid rebuild); ``changes``: what this frame redid; ``indirect``: the
    bounced light (an :class:`~.indirect.IndirectView`) or None."""
    config: Config
    fps: SceneFingerprints
    cache: Cache
    channels: int
    lighting_raw: object
    lighting: object
    light: np.ndarray
    shapes: tuple
    groups: MappingProxyType
    dynamic: object
    geometry_hash: str
    shape_hashes: tuple
    eps: float
    changes: Changes
    warnings: tuple
    notes: tuple = ()
    timings: dict = field(default_factory=dict)
    indirect: object = None     # an IndirectView (:mod:`.indirect`), None with max_depth <= 2
    local: tuple = ()           # LocalLight s (:mod:`mi_shprod.prt.lighting.local`), read live at the hits

    @property
    def entries(self):
        """The shapes (:class:`ShapePlan`), in scene order."""
        return self.shapes

    @property
    def env(self):
        """The environment emitter (None without one)."""
        return self.lighting.emitter

    def group_of(self, shape) -> GroupPlan:
        """The group a :class:`ShapePlan` belongs to."""
        return self.groups[shape.group_key]

    def warning_texts(self) -> list:
        return [w for _, w in self.warnings]

    def summary(self) -> str:
        """The table of per-shape orders, grids and times (:func:`.summary.summary`),
        made once per plan on request."""
        text = self.__dict__.get("_summary_text")
        if text is None:
            text = _summary.summary(self)
            object.__setattr__(self, "_summary_text", text)
        return text


# ---------------------------------------------------------------------------- update

class _Build:
    """The mutable state of one :func:`update` call (never seen outside it)."""

    def __init__(self, cfg, scene, cache):
        self.cfg, self.scene, self.cache = cfg, scene, cache
        self.timings = {}
        self.notes = []                  # extra warnings of this frame: (cause, text)
        self.geometry_hash = None
        self.shape_hashes = None
        self.eps = None


def update(previous: FramePlan | None, fps: SceneFingerprints, config: Config, scene):
    """This frame's :class:`FramePlan` and the :class:`~.changes.Changes` that led to it.

    ``previous``: the last frame's plan (or None). Returns ``(previous, Changes())``
    when nothing changed; otherwise a new plan that shares every record whose inputs
    did not change."""
    import mitsuba as mi
    import drjit as dr
    if previous is not None and previous.fps.scene is not fps.scene:
        previous = None
    if previous is not None and previous.fps == fps:
        return previous, Changes()
    t0 = time.perf_counter()
    cfg = config
    b = _Build(cfg, scene, previous.cache if previous is not None else Cache(cfg.cache_dir, cfg.cache))
    prev = previous
    channels = max(1, dr.size_v(mi.Spectrum))

    # 1. lighting: the SH environment and exact directional terms; the local lights
    # (read live at the hits: only their bounced light depends on them here)
    lighting_raw, light_change = _frame_lighting(b, prev, fps)
    local = prev.local if prev is not None and prev.fps.local == fps.local and prev.fps.scene is scene \
        else tuple(local_emitters(scene))

    # 2. shapes (checked once: the same shapes keep their identities)
    same_shapes = prev is not None and prev.fps.shape_ptrs == fps.shape_ptrs
    bases = [e.base for e in prev.shapes] if same_shapes else _shape_bases(scene, cfg)

    # 3. BRDFs (classification errors first: they are cheap)
    t1 = time.perf_counter()
    brdfs, brdf_changed = [], set()
    for base in bases:
        old = prev.shapes[base.index] if same_shapes else None
        if old is not None and prev.fps.bsdfs[base.index] == fps.bsdfs[base.index]:
            brdfs.append(old.brdf_record)
            continue
        brdfs.append(_brdf_record(cfg, base))
        brdf_changed.add(base.name)
    b.timings["brdf"] = time.perf_counter() - t1

    # 4. visibility (and the dynamic shapes' state)
    t2 = time.perf_counter()
    vis, vis_changed, dyn, same_geometry, rebuilt, moved = _visibility_all(b, prev, fps, bases, brdfs,
                                                                         same_shapes)
    b.timings["visibility"] = time.perf_counter() - t2

    # 4b. area lights: through SH where that is right (plan/area_lights.decide)
    named_lights = isinstance(cfg.area_lights, frozenset)     # ids: checked against the scene's lights
    if (named_lights or any(ll.kind == "area" for ll in local)) and (
            prev is None or prev.fps.local != fps.local or prev.fps.geometry != fps.geometry):
        t_area = time.perf_counter()
        local = _area.decide(cfg, local, dyn.static_scene if dyn is not None else scene,
                             [b_.shape for b_ in bases if not b_.dynamic], channels)
        b.timings["area"] = time.perf_counter() - t_area
        if prev is not None and same_shapes:          # the area lights whose shapes moved
            moved_shapes = [b_.shape for b_ in bases if prev.fps.geometry[b_.index] != fps.geometry[b_.index]]
            b.notes += _area.literal_pose_notes(local, moved_shapes)

    # 5. orders: overrides, auto and the exact caps, once
    light_req = Request(lighting_raw.order, cfg.light_order is None
                        and lighting_raw.kind not in ("constant", "none"))
    extra = [_dynamic.extra_orders(cfg, dyn, base) for base in bases] if dyn is not None else [0] * len(bases)
    extra = _area.extra_orders(cfg, local, bases, extra)
    reqs = [ShapeRequest(None if v.data.mode == "none" else Request(v.data.order, v.source != _orders.SHAPE),
                         Request(r.order, r.source != _orders.SHAPE), x)
            for v, r, x in zip(vis, brdfs, extra)]
    fo = _orders.orders_for(light_req, reqs)
    if prev is not None and lighting_raw is prev.lighting_raw and fo.n_L == prev.lighting.order \
            and fo.light_capped == prev.lighting.capped:
        lighting, light = prev.lighting, prev.light     # the same lighting at the same order
    else:
        lighting = copy.copy(lighting_raw)          # this frame's view: its order after caps
        lighting.order, lighting.capped = fo.n_L, fo.light_capped
        light = lighting.truncated(window=cfg.light_window)

    # 6. groups: the previous frame's, by reference, when every record and order is the same
    same_records = _same_shapes_and_orders(prev, same_shapes, brdfs, vis, fo, dyn)
    if same_records:
        shapes, groups = list(prev.shapes), dict(prev.groups)
    else:
        shapes, groups = _groups(cfg, scene, bases, brdfs, vis, fo, dyn, lighting, channels)

    # 6b. interreflection: the transfer (the previous frame's while its inputs are the
    # same) and this frame's view of it (the previous one's under the same lighting)
    t3 = time.perf_counter()
    prev_ind = prev.indirect if prev is not None else None
    ind_rec = _indirect.record(cfg, dyn.static_scene if dyn is not None else scene, shapes, fps,
                               lighting.order, channels, b.cache, b.eps, b.shape_hashes,
                               prev_ind.record if prev_ind is not None else None,
                               _progress_bar() if cfg.progress else None,
                               exact_lights=bool(lighting.direct) or bool(local))
    ind_view = _indirect.view(ind_rec, light, lighting.direct, prev_ind, local)
    redid_indirect = ind_rec is not None and (prev_ind is None or prev_ind.record is not ind_rec)
    b.timings["indirect"] = time.perf_counter() - t3 if redid_indirect else 0.0

    # 7. dynamic shapes: the static-shadow lattices of those that moved
    if dyn is not None:
        _dynamic.frame_fields(cfg, dyn, b.eps, same_geometry)
        b.timings["fields"] = dyn.time
    b.timings["lighting"] = lighting_raw.time if light_change != LightingChange.NONE else 0.0
    b.timings["precompute"] = time.perf_counter() - t0

    changes = Changes(first=prev is None, lighting=light_change, brdfs=frozenset(brdf_changed),
                      visibility=frozenset(vis_changed), moved=frozenset(moved),
                      rebuilt=frozenset(rebuilt), indirect=None if ind_rec is None else redid_indirect,
                      local=prev is not None and prev.fps.local != fps.local)
    plan = FramePlan(config=cfg, fps=fps, cache=b.cache, channels=channels, lighting_raw=lighting_raw,
                     lighting=lighting, light=light, shapes=tuple(shapes),
                     groups=MappingProxyType(groups), dynamic=dyn, geometry_hash=b.geometry_hash,
                     shape_hashes=tuple(b.shape_hashes), eps=b.eps, changes=changes, warnings=(),
                     timings=b.timings, indirect=ind_view, local=local)
    # 8. warnings (the previous frame's when nothing they read changed: the same shape
    # and group records and a lighting that captures as much)
    if same_records and lighting.captured == prev.lighting.captured and lighting.reached == prev.lighting.reached \
            and not redid_indirect:
        warnings = tuple(w for w in prev.warnings if w not in prev.notes)
    else:
        warnings = tuple(_summary.warnings(plan))
    plan = replace(plan, warnings=warnings + tuple(b.notes), notes=tuple(b.notes))
    return plan, changes


def _same_shapes_and_orders(prev, same_shapes, brdfs, vis, fo, dyn) -> bool:
    """Whether this frame's shapes and groups are the previous frame's: the same
    records (by reference), orders and lighting order, and the same static scene."""
    if prev is None or not same_shapes or fo.n_L != prev.lighting.order:
        return False
    if (dyn is None) != (prev.dynamic is None):
        return False
    if dyn is not None and dyn.static_scene is not prev.dynamic.static_scene:
        return False
    return all(e.brdf_record is r and e.vis_record is v and e.orders == o
               for e, r, v, o in zip(prev.shapes, brdfs, vis, fo.shapes))


def _frame_lighting(b, prev, fps):
    """The lighting as projected (not capped) and how it came from the previous
    frame: reused when no emitter changed, rotated/scaled when only the envmap's
    ``to_world`` / ``scale`` did (no re-projection), else projected."""
    cfg = b.cfg
    if prev is not None and prev.fps.emitters == fps.emitters:
        return prev.lighting_raw, LightingChange.NONE
    if prev is not None and len(prev.fps.emitters) == len(fps.emitters) == 1:
        changed = prev.fps.emitters[0].changed(fps.emitters[0])
        L = _lighting.relight(prev.lighting_raw, prev.lighting_raw.emitter, changed)
        if L is not None:
            how = LightingChange.NONE
            if "to_world" in changed:
                how |= LightingChange.ROTATED
            if "scale" in changed:
                how |= LightingChange.SCALED
            return L, how
    L = _lighting.project_lighting(b.scene, cfg.light_order, cfg.tolerance, cfg.max_order, cfg.sun_threshold)
    return L, LightingChange.REPROJECTED


def _shape_bases(scene, cfg) -> list:
    """The shapes' identities, checked: every shape id the properties name exists,
    ``oof_orders`` names only dynamic shapes, no ``dynamic`` with instances. An
    instance is no shape of its own: each shape of its group is one, with the
    instances placing it (:mod:`~..transfer.instances`)."""
    import mitsuba as mi
    shapes = _instances.expand(scene)
    if not shapes:
        raise ValueError("shprt: the scene has no shapes")
    _instances.refuse(shapes, cfg.dynamic)
    bases, seen = [], {}
    for i, (s, rec) in enumerate(shapes):
        sid = s.id()
        cls = _vis.shape_class(s)
        name = sid if sid else f"<unnamed {i}: {cls}>"
        bases.append(ShapeBase(i, s, name, cls, mi.ShapePtr(s), bool(sid) and sid in cfg.dynamic, rec))
        if sid:
            seen[sid] = bases[-1]
    ids = sorted(seen)
    named = [(prop, sid) for prop, table in (("brdf_orders", cfg.brdf_orders),
                                             ("visibility_orders", cfg.visibility_orders))
             for sid in table]
    if cfg.pixel_visibility is not True:
        named += [("pixel_visibility", sid) for sid in sorted(cfg.pixel_visibility)]
    named += [("dynamic", sid) for sid in sorted(cfg.dynamic)]
    named += [("oof_orders", sid) for sid in sorted(cfg.oof_orders)]
    for prop, sid in named:
        if sid not in seen:
            raise PropertyError(
                f"shprt: property '{prop}' names shape id '{sid}', which is not in the scene "
                f"(shape ids: {', '.join(ids) if ids else 'none'}). Note that Mitsuba merges meshes "
                "sharing a BSDF when it loads a scene: keep ids with mi.load_file(path, "
                "optimize=False) or mi.load_dict(scene_dict, optimize=False).")
    for sid in cfg.oof_orders:
        if sid not in cfg.dynamic:
            raise PropertyError(f"shprt: property 'oof_orders' names shape '{sid}', which is not "
                                f"dynamic (dynamic: {', '.join(sorted(cfg.dynamic)) or 'none'}); only "
                                "dynamic shapes have occlusion fields")
    return bases


def _brdf_record(cfg, base) -> BRDFRecord:
    """Classify the shape's BSDF and choose its order (auto: the lobe's spectrum)."""
    bsdf = base.shape.bsdf()
    info = _brdf.classify(bsdf, base.name)
    order, source = requested(cfg.brdf_orders, cfg.brdf_order, base.shape.id())
    kappa = _brdf.kappa_for_width(_brdf.lobe_width(bsdf)) if info.kind == "projected" else 0.0
    reached, cap = True, 1.0
    if order is None:
        order, cap, reached = _brdf.lobe_spectrum_order(bsdf, info, cfg.tolerance, cfg.max_order, kappa=kappa)
    sampled, swhy = _orders.lobe_path(cfg.lobe_sampling, info.kind, base.shape.id(), source == _orders.AUTO_SOURCE,
                                      cap, cfg.tolerance, cfg.max_order)
    table, why = None, ""
    if info.kind == "projected" and not sampled:
        ok, why = _lobe_table.eligible(bsdf, info) if cfg.brdf_tables else (False, "brdf_tables is off")
        if ok:
            table = _lobe_table.build(bsdf, order, cfg.brdf_samples, kappa, cfg.tolerance)
    return BRDFRecord(info, kappa, order, source, reached, table, why, sampled, swhy)


def _visibility_all(b, prev, fps, bases, brdfs, same_shapes):
    """Every shape's :class:`VisibilityRecord`: reused where no geometry it depends
    on changed (and it is shaded from the same side(s)), else computed or loaded.
    With dynamic shapes: the static shapes' against the static scene, a dynamic
    shape's against itself in its rest pose (and its field), carried by its motion.

    Returns ``(records, names recomputed, dynamic state, static geometry unchanged,
    names rebuilt, names moved)``."""
    cfg = b.cfg
    same_geometry = same_shapes and prev.fps.geometry == fps.geometry
    dyn, recompute, rebuilt, moved = None, set(), set(), set()
    if cfg.dynamic:
        dyn, static_same, recompute, notes = _dynamic.setup(cfg, b.scene, bases, prev, fps, same_shapes)
        b.notes += notes
        same_geometry = static_same
        rebuilt = {bases[i].name for i in recompute if prev is not None and prev.dynamic is not None
                   and i in prev.dynamic.shapes}
        moved = {d.name for d in dyn.shapes.values() if d.moved and d.entry.index not in recompute}
    b.notes += _dynamic.moved_light_notes(prev, fps, bases)
    if same_geometry:
        b.geometry_hash, b.shape_hashes, b.eps = prev.geometry_hash, list(prev.shape_hashes), prev.eps
    else:
        b.geometry_hash, b.shape_hashes = geometry_hashes(b.scene)
        b.eps = cfg.ray_offset if cfg.ray_offset > 0 else _vis.default_eps(b.scene)
    progress = _progress_bar() if cfg.dynamic and cfg.progress else None

    def static_hash():
        # keys of the static shapes' entries: the static geometry only (a moved
        # dynamic shape does not invalidate them); of a dynamic one: its own
        return Hasher("static", *sorted(b.shape_hashes[x.index] for x in bases if not x.dynamic)).hexdigest()
    out, changed = [], set()
    for base, br in zip(bases, brdfs):
        old = prev.shapes[base.index] if same_geometry and base.index not in recompute else None
        if cfg.dynamic and base.dynamic and base.index not in recompute:
            old = prev.shapes[base.index]       # carried by its motion (setup() checked it)
        if old is not None and old.brdf.two_sided == br.info.two_sided:
            out.append(old.vis_record)
            continue
        changed.add(base.name)
        if not cfg.dynamic:
            out.append(_visrec.shape_visibility(b, b.scene, base, br))
        elif not base.dynamic:
            out.append(_visrec.shape_visibility(b, dyn.static_scene, base, br, scope=static_hash()))
        else:                                   # a dynamic shape's rest pose: its geometry now
            d = dyn.shapes[base.index]
            d.kind, d.rest = _rigid.rest_geometry(base.shape)
            d.pose, d.moved = _rigid.Pose(), True
            d.rest_hash = shape_geometry_hash(base.shape)
            b.shape_hashes = [d.rest_hash if i == base.index else h for i, h in enumerate(b.shape_hashes)]
            out.append(_visrec.shape_visibility(b, _vis.sub_scene([base.shape]), base, br,
                                   scope=Hasher("self", d.rest_hash).hexdigest()))
            _dynamic.build_field(cfg, d, b.eps, b.cache, progress)
    return out, changed, dyn, same_geometry, rebuilt, moved


def site(cfg, base, vis_mode) -> str:
    """Where a shape is shaded this frame: 'vertex' when ``shading = 'vertex'`` and
    its visibility is per vertex (mode 'vertex', or 'none' for a mesh whose
    visibility would have been per vertex), else 'pixel' (analytic and few-vertex
    shapes, shapes named by ``pixel_visibility`` and instanced shapes)."""
    if cfg.shading != "vertex" or base.instanced is not None:
        return "pixel"
    if vis_mode == "vertex":
        return "vertex"
    shape = base.shape
    if vis_mode != "none" or not _vis.uses_vertices(shape) or shape.vertex_count() == 0:
        return "pixel"
    sid = shape.id()
    named = cfg.pixel_visibility is True or (sid and sid in cfg.pixel_visibility)
    return "pixel" if named else "vertex"


def _groups(cfg, scene, bases, brdfs, vis, fo, dyn, lighting, channels):
    """The shapes' :class:`ShapePlan` s and the groups of shading points sharing
    (visibility mode, n_V, n_ρ, BRDF path, gray, κ, sides, site[, dynamic shape])."""
    from ...product import kernel_grid
    shapes, members, first = [], {}, {}
    for base, br, vr, o in zip(bases, brdfs, vis, fo.shapes):
        vis_view = view(vr.data, o.n_V if vr.data.mode != "none" else vr.data.order, o.vis_capped)
        vmode = vr.data.mode
        kappa = round(br.kappa, 2) if br.info.kind == "projected" else 0.0
        two = bool(br.info.two_sided) if vmode == "pixel" else False
        where = "pixel" if br.sampled else site(cfg, base, vmode)
        key = (vmode, o.n_V, o.n_rho, br.info.kind, br.info.gray, kappa, two, where, br.sampled)
        if cfg.dynamic:     # a dynamic shape is its own group (its pose, its fields)
            key += (("dynamic", base.index) if base.dynamic else ("static",),)
        sp = ShapePlan(base, br, vr, vis_view, o, where, key)
        shapes.append(sp)
        members.setdefault(key, []).append(sp)
        first.setdefault(key, (base, br, vmode, o, kappa, two, where))
    groups = {}
    for key, ms in members.items():
        base, br, vmode, o, kappa, two, where = first[key]
        nV = o.n_V
        cast_scene = scene
        if cfg.dynamic:
            cast_scene = _vis.sub_scene([base.shape]) if base.dynamic and vmode == "pixel" else dyn.static_scene
        orders = [lighting.order, o.n_rho] + ([nV] if vmode != "none" else [])
        t_exact = exact_resolution(orders, 1)
        t = t_exact if cfg.grid_t is None else cfg.grid_t
        # exact groups pass t=None: the core then picks an even N_phi (>= t), which
        # is as exact and lets the kernel use its 4-fold phi symmetry
        t_arg = None if t == t_exact else t
        per_channel = br.info.kind == "projected" and not br.info.gray
        grid = kernel_grid(orders, 1, t_arg)
        method = _resolve_method(cfg, [lighting.order, o.n_rho] + ([nV] if vmode != "none" else [1]),
                                 per_channel=per_channel)
        groups[key] = GroupPlan(
            key=key, n_L=lighting.order, n_V=nV, n_rho=o.n_rho, vmode=vmode, kind=br.info.kind,
            gray=br.info.gray, kappa=kappa, two_sided=two, site=where, dynamic=base.dynamic,
            cast_scene=cast_scene, members=tuple(ms), t=t, t_exact=t_exact, t_arg=t_arg,
            shape_grid=grid,
            rule=_vis.SphereRule(nV, cfg.pixel_visibility_samples) if vmode == "pixel" else None,
            method=method, chunk=chunk_lanes(nV, o.n_rho, per_channel, grid[1], channels), sampled=br.sampled)
    return shapes, groups


def _resolve_method(cfg, orders, per_channel=False):
    """The group's method: ``auto`` reads the crossover table (:mod:`mi_shprod.crossover`).

    A group shades every channel of the lighting (RGB) at once. With one lobe for all
    channels its Gaunt path is one Gaunt product V ⊗ ρ and a dot per channel, the cost
    of a lane-wise Gaunt triple integral: the three-lane-input table. With per-channel
    lobes (coloured glossy BSDFs) Gaunt would repeat its work per channel while
    SphGrid shares the visibility's (``per_channel``): SphGrid."""
    if cfg.method != "auto":
        return cfg.method
    if per_channel:
        return "sphgrid"
    import mitsuba as mi
    from ...crossover import auto_method
    return auto_method(orders, "cuda" if mi.variant().startswith("cuda") else "llvm", cfg.grid_t)


def _progress_bar():
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm
