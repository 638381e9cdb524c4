r"""Per-scene precomputation of the ``shprt`` integrator: lighting, per-shape BRDF
orders and visibility, the exact caps between them, and the groups of shading
points that share orders (each group on its own exact grid).

A :class:`PRTScene` is built per frame from the previous one: what did not
change (:class:`SceneFingerprints`, O(1) per object) is reused.
"""
from __future__ import annotations

import copy
import time

import numpy as np

from ..transfer import brdf as _brdf
from ..lighting import projection as _lighting
from . import orders as _orders
from ..common import spectra as _spectra
from ..transfer import rigid as _rigid
from ..transfer import visibility as _vis
from ..common.device import aligned
from ...diskcache import Cache, Hasher
from ..transfer.keys import geometry_hashes, shape_geometry_hash
from ..common.fingerprints import fingerprint
from .orders import PropertyError
from .properties import Config
from ...resolution import exact_resolution
from ...sh import SQRT4PI
from ..common.errors import GradientError, UnsupportedShapeError  # noqa: F401  (raised here)

class SceneFingerprints:
    """What a frame's precomputation depends on, read in O(1) per object
    (:mod:`mi_shprod.changes`): the shapes (identity and geometry), their BSDFs
    and the emitters."""

    def __init__(self, scene):
        shapes = list(scene.shapes())
        self.scene = scene                      # kept alive: id() stays unique
        self.geometry = tuple(fingerprint(s, exclude_nested=True) for s in shapes)
        # the shapes' identities (class, object, registry id) are part of their fingerprints
        self.shape_ptrs = tuple(fp.key[0] for fp in self.geometry)
        self.bsdfs = tuple(fingerprint(s.bsdf()) for s in shapes)
        self.emitters = tuple(fingerprint(e) for e in scene.emitters())

    def __eq__(self, other):
        return (isinstance(other, SceneFingerprints) and self.scene is other.scene
                and self.shape_ptrs == other.shape_ptrs and self.geometry == other.geometry
                and self.bsdfs == other.bsdfs and self.emitters == other.emitters)

    def check_gradients(self, scene):
        """Raise where a parameter with gradients enabled cannot receive any."""
        bad = []
        for em, fp in zip(scene.emitters(), self.emitters):
            bad += [f"emitter '{em.id()}': {k}" for k in fp.grad_params]
        for sh, fp in zip(scene.shapes(), self.geometry):
            bad += [f"shape '{sh.id()}': {k}" for k in fp.grad_params]
        if bad:
            raise GradientError(
                "shprt: gradients are enabled on " + ", ".join(bad) + ", which cannot receive "
                "any: the SH lighting projection and the visibility precomputation run on the host "
                "(not differentiable), so their gradients would be silently zero. Disable them "
                "(dr.disable_grad) or use Mitsuba's 'prb'/'direct' integrators for these parameters; "
                "BSDF parameters (e.g. a diffuse reflectance) do receive gradients through shprt.")






class ShapeEntry:
    def __init__(self, index, shape, name):
        self.index = index
        self.shape = shape
        self.name = name
        self.cls = _vis.shape_class(shape)
        self.brdf = None           # BRDFInfo
        self.brdf_order_raw = None # the order as chosen (auto or explicit), before caps
        self.brdf_order = None     # after caps
        self.brdf_reached = True
        self.kappa = 0.0
        self.vis_raw = None        # ShapeVisibility as computed (shared across frames)
        self.vis = None            # this frame's copy (order after caps)
        self.vis_auto = False
        self.brdf_auto = False
        self.vis_global = False    # order from the global property (capped like auto)
        self.brdf_global = False
        self.brdf_capped = False
        self.ptr = None
        self.group = None
        self.site = "pixel"        # where it is shaded: 'pixel' (camera hits) or 'vertex'
        self.dynamic = False       # named by the 'dynamic' property (moves rigidly; has an OOF)


class Group:
    """Shading points of shapes sharing (visibility mode, n_V, n_ρ, BRDF path, site).

    ``site``: 'pixel' (the group's points are camera hits) or 'vertex' (its points are
    the members' mesh vertices, shaded once per frame: :mod:`.vertex_shading`)."""

    def __init__(self, key, n_L, n_V, n_rho, vmode, kind, gray, kappa, grid_t, two_sided=False,
                 site="pixel", dynamic=False, cast_scene=None):
        self.key = key
        self.site = site
        self.dynamic = dynamic          # the group of one dynamic shape (its own group)
        self.cast_scene = cast_scene    # scene the render-time visibility rays are cast in
        self.n_L, self.n_V, self.n_rho = n_L, n_V, n_rho
        self.vmode, self.kind, self.gray, self.kappa = vmode, kind, gray, kappa
        self.two_sided = two_sided
        self.members = []
        orders = [n_L, n_rho] + ([n_V] if vmode != "none" else [])
        self.t_exact = exact_resolution(orders, 1)
        self.t = self.t_exact if grid_t is None else grid_t
        # exact groups pass t=None: the core then picks an even N_phi (>= t), which
        # is as exact and lets the kernel use its 4-fold phi symmetry
        self.t_arg = None if self.t == self.t_exact else self.t
        from ...product import kernel_grid
        self.shape_grid = kernel_grid(orders, 1, self.t_arg)
        self.rule = None
        self.method = None          # set by PRTScene: the method its products use

    def chunk_lanes(self, channels: int, budget_floats: int = 1 << 26) -> int:
        """Lanes shaded at once: bounds the per-lane state (SH vectors, grid rows)."""
        per_lane = self.n_V ** 2 + (channels if self.kind == "projected" and not self.gray else 1) \
            * self.n_rho ** 2 + 2 * self.shape_grid[1] + 64
        return int(max(1 << 14, min(1 << 24, budget_floats // per_lane)))

    def describe_grid(self):
        if self.method == "gaunt":
            return "Gaunt (exact)"
        nt, nph = self.shape_grid
        return f"t={self.t}: {nt}x{nph}" + ("" if self.t == self.t_exact else f" (exact t={self.t_exact})")


PROBE_POINTS = 1024   # points sampled on a render-time-visibility shape to decide occlusion / auto n_V


class PRTScene:
    """Everything precomputed for one scene: lighting, per-shape orders/visibility, groups.

    ``previous``: the PRTScene of the last frame; parts whose inputs did not change
    (``fps`` against ``previous.fps``) are reused: the lighting when no emitter
    changed, a shape's BRDF when its BSDF did not, all visibility when no geometry
    did (and the shape's shaded side(s) are the same).
    """

    def __init__(self, config: Config, scene, fps: SceneFingerprints | None = None, previous=None):
        import mitsuba as mi
        import drjit as dr
        self.config = config
        self.fps = fps if fps is not None else SceneFingerprints(scene)
        self.timings = {}
        self.warnings = []
        self.warnings_extra = []
        self.reused = []
        self.dynamic = None
        t0 = time.perf_counter()
        cfg = config
        self.cache = previous.cache if previous is not None else Cache(cfg.cache_dir, cfg.cache)
        self.channels = max(1, dr.size_v(mi.Spectrum))
        prev = previous
        if prev is not None and prev.fps.scene is not self.fps.scene:
            prev = None

        # -- lighting: reused when no emitter changed, rotated/scaled when only the
        # envmap's to_world/scale did (no re-projection), else projected
        self.lighting = None
        if prev is not None and prev.fps.emitters == self.fps.emitters:
            self.lighting = copy.copy(prev.lighting)
            self.reused.append("lighting")
        elif prev is not None and len(prev.fps.emitters) == len(self.fps.emitters) == 1:
            base = copy.copy(prev.lighting)
            base.order = prev.light_order_raw
            self.lighting = _lighting.relight(base, prev.lighting.emitter,
                                              prev.fps.emitters[0].changed(self.fps.emitters[0]))
            if self.lighting is not None:
                self.reused.append("lighting (rotated/scaled)")
        if self.lighting is None:
            self.lighting = _lighting.project_lighting(scene, cfg.light_order, cfg.tolerance, cfg.max_order,
                                                       cfg.sun_threshold)
        else:
            self.lighting.order, self.lighting.capped = prev.light_order_raw, False
        self.timings["lighting"] = self.lighting.time if "lighting" not in self.reused else 0.0
        self.light_order_raw = self.lighting.order
        self.env = self.lighting.emitter

        # -- shapes
        shapes = list(scene.shapes())
        if not shapes:
            raise ValueError("shprt: the scene has no shapes")
        self.entries = []
        seen = {}
        for i, s in enumerate(shapes):
            sid = s.id()
            name = sid if sid else f"<unnamed {i}: {_vis.shape_class(s)}>"
            e = ShapeEntry(i, s, name)
            e.ptr = mi.ShapePtr(s)
            self.entries.append(e)
            if sid:
                seen[sid] = e
            if s.is_emitter():
                raise _lighting.LightingError(
                    f"shprt: shape '{name}' is an area light; only distant lighting (envmap, "
                    "constant) is supported")
            if s.class_name() == "Instance":
                raise UnsupportedShapeError(
                    f"shprt: shape '{name}' is an instance of a shapegroup; instancing is not supported "
                    "(visibility and BRDFs are precomputed per shape, and an instance has no geometry of "
                    "its own to sample): give each copy its own shape (e.g. the same mesh file loaded "
                    "with its own to_world), or render with Mitsuba's 'path' or 'direct' integrator")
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
        for e in self.entries:
            e.dynamic = bool(e.shape.id()) and e.shape.id() in cfg.dynamic
        same_shapes = prev is not None and prev.fps.shape_ptrs == self.fps.shape_ptrs

        # -- BRDFs (classification errors first: they are cheap); redone per changed BSDF
        t1 = time.perf_counter()
        for e in self.entries:
            old = prev.entries[e.index] if same_shapes else None
            if old is not None and prev.fps.bsdfs[e.index] == self.fps.bsdfs[e.index]:
                for f in ("brdf", "kappa", "brdf_auto", "brdf_global", "brdf_order_raw", "brdf_reached"):
                    setattr(e, f, getattr(old, f))
                continue
            e.brdf = _brdf.classify(e.shape.bsdf(), e.name)
            self._brdf_order(e)
            if old is not None:
                self.reused.append(f"BRDF of '{e.name}' recomputed")
        for e in self.entries:
            e.brdf_order = e.brdf_order_raw
        self.timings["brdf"] = time.perf_counter() - t1

        # -- visibility (recomputed when any geometry changed; with dynamic shapes,
        # when a static shape's did, and per dynamic shape when it moved non-rigidly)
        t2 = time.perf_counter()
        same_geometry = same_shapes and prev.fps.geometry == self.fps.geometry
        recompute = set()
        if cfg.dynamic:
            static_same, recompute = _dynamic.setup(self, scene, prev, same_shapes)
            same_geometry = static_same
        if same_geometry:
            self.geometry_hash, self.shape_hashes, self.eps = prev.geometry_hash, prev.shape_hashes, prev.eps
        else:
            self.geometry_hash, self.shape_hashes = geometry_hashes(scene)
            self.eps = cfg.ray_offset if cfg.ray_offset > 0 else _vis.default_eps(scene)
        if cfg.dynamic:
            # keys of the static shapes' entries: the static geometry only (a moved
            # dynamic shape does not invalidate them); of a dynamic one: its own
            static_hash = Hasher("static", *sorted(self.shape_hashes[e.index] for e in self.entries
                                                   if not e.dynamic)).hexdigest()
            progress = _progress_bar() if cfg.progress else None
        for e in self.entries:
            old = prev.entries[e.index] if same_geometry and e.index not in recompute else None
            if cfg.dynamic and e.dynamic and e.index not in recompute:
                old = prev.entries[e.index]     # carried by its motion (setup() checked it)
            if old is not None and old.brdf.two_sided == e.brdf.two_sided:
                e.vis_raw, e.vis_auto, e.vis_global = old.vis_raw, old.vis_auto, old.vis_global
            elif not cfg.dynamic:
                self._visibility(scene, e)
            elif not e.dynamic:
                self._visibility(self.dynamic.static_scene, e, scope=static_hash)
            else:                               # a dynamic shape's rest pose: its geometry now
                d = self.dynamic.shapes[e.index]
                d.kind, d.rest = _rigid.rest_geometry(e.shape)
                d.pose, d.moved = _rigid.Pose(), True
                d.rest_hash = shape_geometry_hash(e.shape)
                self.shape_hashes = [d.rest_hash if i == e.index else h
                                     for i, h in enumerate(self.shape_hashes)]
                self._visibility(_vis.sub_scene([e.shape]), e, scope=Hasher("self", d.rest_hash).hexdigest())
                _dynamic.build_field(self, d, progress)
            e.vis = _frame_view(e.vis_raw)
        if same_geometry:
            self.reused.append("visibility")
        self._apply_caps()
        for e in self.entries:
            _attach_buffers(e.vis, e.vis_raw)
        self.light = self.lighting.truncated(window=cfg.light_window)
        self.timings["visibility"] = time.perf_counter() - t2

        # -- groups
        self.groups = {}
        for e in self.entries:
            vmode = e.vis.mode
            nV = e.vis.order if vmode != "none" else 1
            kappa = round(e.kappa, 2) if e.brdf.kind == "projected" else 0.0
            two = bool(e.brdf.two_sided) if vmode == "pixel" else False
            e.site = _vertex_shading.site(cfg, e)
            key = (vmode, nV, e.brdf_order, e.brdf.kind, e.brdf.gray, kappa, two, e.site)
            cast_scene = scene
            if cfg.dynamic:     # a dynamic shape is its own group (its pose, its fields)
                key += (("dynamic", e.index) if e.dynamic else ("static",),)
                cast_scene = _vis.sub_scene([e.shape]) if e.dynamic and vmode == "pixel" \
                    else self.dynamic.static_scene
            g = self.groups.get(key)
            if g is None:
                g = Group(key, self.lighting.order, nV, e.brdf_order, vmode, e.brdf.kind,
                          e.brdf.gray, kappa, cfg.grid_t, two, site=e.site, dynamic=e.dynamic,
                          cast_scene=cast_scene)
                if vmode == "pixel":
                    g.rule = _vis.SphereRule(nV, cfg.pixel_visibility_samples)
                g.method = _resolve_method(cfg, [g.n_L, g.n_rho] + ([nV] if vmode != "none" else [1]),
                                           per_channel=e.brdf.kind == "projected" and not e.brdf.gray)
                self.groups[key] = g
            g.members.append(e)
            e.group = g
        if cfg.dynamic:
            _dynamic.frame_fields(self, same_geometry)
            self.timings["fields"] = self.dynamic.time
        self.warnings = _summary.warnings(self) + self.warnings_extra
        self.timings["precompute"] = time.perf_counter() - t0

    # .....................................................................
    def _apply_caps(self):
        """Cap orders where higher bands cannot change the result.

        ∫ L V ρ dΩ = ⟨L·ρ, V⟩ and L·ρ has order n_L + n_ρ - 1, so bands of V at or
        above it integrate to zero: n_V is capped at n_L + n_ρ - 1 (exact, not an
        approximation); then n_ρ at n_L + n_V - 1, and an auto n_L at max over shapes
        of n_V + n_ρ - 1. This applies to ``auto`` orders and to orders given by the
        *global* properties (``visibility_order``, ``brdf_order``: raising them for
        one glossy object does not make a diffuse ground pay for bands it cannot
        use); per-shape overrides (``visibility_orders``, ``brdf_orders``) are kept
        as given.
        """
        cfg = self.config
        L = self.lighting
        # with dynamic shapes, the other factors also include the fields (and the
        # static-shadow term) that may multiply in: their orders raise each cap
        extra = {e.index: _dynamic.extra_orders(self, e) for e in self.entries}
        for e in self.entries:
            v = e.vis
            if (e.vis_auto or e.vis_global) and v.mode != "none":
                cap = L.order + e.brdf_order - 1 + extra[e.index]
                if v.order > cap:
                    v.order, v.capped = cap, True
        for e in self.entries:
            if e.brdf_auto or e.brdf_global:
                nV = e.vis.order if e.vis.mode != "none" else 1
                cap = L.order + nV - 1 + extra[e.index]
                if e.brdf_order > cap:
                    e.brdf_order, e.brdf_capped = cap, True
        if cfg.light_order is None and L.kind not in ("constant", "none"):
            cap = max((e.vis.order if e.vis.mode != "none" else 1) + e.brdf_order - 1 + extra[e.index]
                      for e in self.entries)
            if L.order > cap:
                L.order, L.capped = cap, True

    def _brdf_order(self, e: ShapeEntry):
        cfg = self.config
        order = cfg.brdf_orders.get(e.shape.id(), cfg.brdf_order) if e.shape.id() in cfg.brdf_orders \
            else cfg.brdf_order
        e.kappa = 0.0
        if e.brdf.kind == "projected":
            e.kappa = _brdf.kappa_for_width(_brdf.lobe_width(e.shape.bsdf()))
        e.brdf_auto = order is None
        e.brdf_global = order is not None and e.shape.id() not in cfg.brdf_orders
        if order is None:
            e.brdf_order_raw, _, e.brdf_reached = _brdf.lobe_spectrum_order(
                e.shape.bsdf(), e.brdf, cfg.tolerance, cfg.max_order, kappa=e.kappa)
        else:
            e.brdf_order_raw, e.brdf_reached = order, True

    def _visibility(self, scene, e: ShapeEntry, scope=None):
        """Compute (or load from the disk cache) the shape's visibility: ``e.vis_raw``.

        ``scene``: the scene its rays are cast in; ``scope``: the hash of that
        scene's geometry in the cache key (default: the whole scene's)."""
        cfg = self.config
        sid = e.shape.id()
        order = cfg.visibility_orders[sid] if sid in cfg.visibility_orders else cfg.visibility_order
        auto = order is None
        e.vis_auto = auto
        e.vis_global = not auto and sid not in cfg.visibility_orders
        n_pre = cfg.max_order if auto else order
        pixel = (not _vis.uses_vertices(e.shape)) or cfg.pixel_visibility is True \
            or (sid and sid in cfg.pixel_visibility)
        two = bool(e.brdf.two_sided)
        # analytic receivers: tabulated on their (u, v) grid unless named for render time
        named = cfg.pixel_visibility is True or (sid and sid in cfg.pixel_visibility)
        grid = cfg.analytic_grid if (pixel and not named and cfg.analytic_grid > 0
                                     and e.cls in _vis.UV_GRID_CLASSES) else 0
        mode = "uvgrid" if grid else ("pixel" if pixel else "vertex")
        # what the entry holds: render-time shapes store the occlusion probe, plus
        # its coefficients only when they choose an auto order
        holds = f"uvgrid {grid} coeffs" if grid else \
            (("probe+coeffs" if auto else "probe") if pixel else "vertex coeffs")
        t0 = time.perf_counter()
        rule = _vis.SphereRule(n_pre, cfg.visibility_samples)
        P, F = None, None
        if grid:
            P, Nn = _vis.uv_grid_points(e.shape, grid)
            if P is None:                       # no usable (u, v) grid: render time
                grid, mode = 0, "pixel"
                holds = "probe+coeffs" if auto else "probe"
        if P is None and pixel:
            P, Nn = _vis.sample_shape_points(e.shape, PROBE_POINTS)
        elif P is None:
            P, Nn, F = _vis.mesh_vertex_data(e.shape)
        needs_coeffs = holds != "probe"
        # keyed by the shape's own geometry, not its index: mi.load_dict does not keep
        # the order of scene.shapes() from one load to the next
        key = Hasher("visibility", scope or self.geometry_hash, self.shape_hashes[e.index], sid, e.cls, mode, holds, two,
                     n_pre, rule.n_theta, rule.n_phi, float(self.eps)).hexdigest()
        expect = {"kind": "visibility", "shape": e.name, "mode": mode, "holds": holds,
                  "two_sided": two, "order": n_pre, "rule": [rule.n_theta, rule.n_phi],
                  "rows": int(P.shape[0]), "dtype": "float32"}
        hit = self.cache.load(key, expect, _visibility_check(n_pre, int(P.shape[0]), needs_coeffs))
        progress = _progress_bar() if cfg.progress else None
        if hit is not None:
            coeffs, occluded = hit[0]["coeffs"], bool(hit[1]["occluded"])
        else:
            occluded = _vis.probe_occluded(scene, P, Nn, self.eps, two_sided=two)
            coeffs = np.zeros((0, n_pre * n_pre), np.float32)
            if occluded and needs_coeffs:
                coeffs, _ = _vis.project_points(scene, P, Nn, n_pre, rule, self.eps,
                                                progress=None if mode == "pixel" else progress,
                                                desc=f"visibility {e.name}", two_sided=two)
            self.cache.save(key, {"coeffs": np.ascontiguousarray(coeffs, dtype=np.float32)},
                            dict(expect, occluded=bool(occluded)))
        secs = time.perf_counter() - t0
        cached = hit is not None
        if not occluded:
            e.vis_raw = _vis.ShapeVisibility("none", 1, seconds=secs, cached=cached)
            return
        n, cap, reached = (_spectra.visibility_order(coeffs, cfg.tolerance, cfg.max_order)
                           if auto else (order, 1.0, True))
        if grid:
            e.vis_raw = _vis.ShapeVisibility("uvgrid", n, coeffs=coeffs, rule=rule, seconds=secs, cached=cached,
                                             captured=cap, reached=reached, grid=grid,
                                             occluded_fraction=_vis.occluded_fraction(coeffs))
            return
        if pixel:
            e.vis_raw = _vis.ShapeVisibility(
                "pixel", n, seconds=secs, cached=cached, captured=cap, reached=reached,
                occluded_fraction=_vis.occluded_fraction(coeffs) if coeffs.size else 0.0)
            return
        import mitsuba as mi
        e.vis_raw = _vis.ShapeVisibility("vertex", n, coeffs=coeffs,
                                         faces=mi.UInt32(aligned(F.reshape(-1), np.uint32)),
                                         rule=rule, seconds=secs, cached=cached,
                                         captured=cap, reached=reached,
                                         occluded_fraction=_vis.occluded_fraction(coeffs))

    # .....................................................................
    # .....................................................................
    def summary(self) -> str:
        """The table of per-shape orders, grids and times (:func:`summary.summary`)."""
        return _summary.summary(self)

    def shade(self, scene, ray, active=True):
        """Radiance of camera rays and the hit mask (:func:`shading.shade`)."""
        return _shading.shade(self, scene, ray, active)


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


def _frame_view(raw):
    """This frame's copy of a shape's visibility: caps change ``order`` on the copy."""
    v = copy.copy(raw)
    v.capped = False
    v.buffers = None
    return v


def _attach_buffers(v, raw):
    """Per-vertex (or uv-grid) buffers at the frame's order, uploaded once per (shape, order)."""
    if v.mode not in ("vertex", "uvgrid"):
        return
    store = raw.__dict__.setdefault("_buffers_by_order", {})
    if v.order not in store:
        store.clear()                  # one order at a time: no stale uploads kept
        v.buffers = None
        store[v.order] = v.buffers_for_render()
    v.buffers = store[v.order]


def _visibility_check(n_pre, rows, needs_coeffs):
    """Validator of a cached visibility entry (see :meth:`Cache.load`)."""
    def check(arrays, meta):
        c = arrays.get("coeffs")
        if c is None:
            return "no 'coeffs' array"
        if not isinstance(meta.get("occluded"), bool):
            return "no 'occluded' flag"
        if c.dtype != np.float32:
            return f"coeffs dtype {c.dtype}, expected float32"
        want = (rows if (meta["occluded"] and needs_coeffs) else 0, n_pre * n_pre)
        if c.shape != want:
            return f"coeffs shape {c.shape}, expected {want}"
        if not np.all(np.isfinite(c)):
            return "coeffs contain NaN or Inf"
        if c.size and not (c[:, 0].min() >= -1e-3 and c[:, 0].max() <= SQRT4PI * (1 + 1e-3)):
            return "coeffs are not those of a binary visibility (v_00 outside [0, 2√π])"
        return None
    return check


def _progress_bar():
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm



from ..shading import pixel as _shading  # noqa: E402  (they use the classes above)
from . import summary as _summary  # noqa: E402
from ..shading import vertex as _vertex_shading  # noqa: E402
from . import dynamic as _dynamic  # noqa: E402
