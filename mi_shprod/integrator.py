r"""The ``shprt`` Mitsuba integrator: PRT shading through generalized SH products.

``import mi_shprod`` registers it for the active variant and, through
``mi.detail.add_variant_callback``, for every variant set later, so a scene file
can say ``<integrator type="shprt"/>``. Its documentation (the XML properties) is
:data:`DOC`, which is also the class docstring.
"""
from __future__ import annotations

import copy
import logging
import math
import time

import numpy as np

from . import brdf as _brdf
from . import lighting as _lighting
from . import orders as _orders
from . import visibility as _vis
from .cache import Cache, Hasher, scene_geometry_hash
from .changes import fingerprint
from .logs import warn
from .orders import PropertyError
from .resolution import exact_resolution

log = logging.getLogger("mi_shprod")
SQRT4PI = 2.0 * math.sqrt(math.pi)

DOC = r"""
.. _integrator-shprt:

Spherical-harmonics PRT (:monosp:`shprt`)
-----------------------------------------

.. pluginparameters::

 * - light_order
   - |int| or |string|
   - SH order n_L (bands 0..n_L-1) of the environment lighting, or ``auto``: the
     smallest order capturing ``1 - tolerance`` of the lighting's energy (its SH
     power spectrum). A ``constant`` emitter is always order 1. (Default: ``auto``)

 * - visibility_order
   - |int| or |string|
   - SH order n_V of the binary visibility of every shape, or ``auto`` (from the
     shape's transfer spectrum). A shape that nothing occludes always gets order
     1 and no precomputation. (Default: ``auto``)

 * - brdf_order
   - |int| or |string|
   - SH order n_ρ of the cosine-weighted BSDF slice f·max(0, n·ω) of every shape,
     or ``auto`` (from the projected lobe: 3 for ``diffuse`` at the default
     tolerance, more for rough conductors as their roughness falls). (Default: ``auto``)

 * - visibility_orders
   - |string|
   - Per-shape overrides of ``visibility_order`` by shape id, e.g.
     ``"sphere3:3, sphere5:5, sphere9:9"`` (values: integers or ``auto``).
     (Default: none)

 * - brdf_orders
   - |string|
   - Per-shape overrides of ``brdf_order`` by shape id, e.g. ``"teapot:11, dragon:5"``.
     (Default: none)

 * - tolerance
   - |float|
   - Energy fraction an ``auto`` order may miss, in (0, 1). (Default: 0.01)

 * - max_order
   - |int|
   - Largest order ``auto`` may choose. (Default: 12)

 * - grid_t
   - |string| or |int|
   - Spherical-grid parameter of the product: ``exact`` uses t = n_G + p - 1 with
     p = 1 (n_G = n_L + n_V + n_ρ - 2) for every group of shading points, which
     makes the product integral exact; an integer t selects the approximate,
     cheaper grid (N_θ = ⌈t/2⌉, N_φ = t) for all of them. (Default: ``exact``)

 * - method
   - |string|
   - ``sphgrid`` (the spherical-grid generalized product), ``gaunt`` (exact
     Gaunt-tensor triple product) or ``recursive`` (recursive pairwise Gaunt
     products, truncated to max order; an approximation). (Default: ``sphgrid``)

 * - visibility_samples
   - |int|
   - Number of ray directions per vertex (or shading point) over the sphere for
     the visibility projection: a Gauss-Legendre × uniform grid N_θ × 2N_θ with
     N_θ = max(n_V, ⌈√(S/2)⌉). (Default: 2048)

 * - pixel_visibility_samples
   - |int|
   - The same for shapes whose visibility is computed at the shading points at
     render time (see ``pixel_visibility``): every camera sample casts this many
     rays (over the upper hemisphere: about half), so it is kept smaller.
     (Default: 512)

 * - brdf_samples
   - |float|
   - Density multiplier of the BSDF projection rule ((n_ρ+6)·s × (2n_ρ+8)·s
     nodes around the mirror direction) for non-diffuse BSDFs. (Default: 1.0)

 * - pixel_visibility
   - |string|
   - Shape ids (comma separated) or ``all`` whose visibility is computed at the
     shading points at render time instead of per vertex. Mitsuba's analytic and
     few-vertex built-in shapes (``sphere``, ``cylinder``, ``disk``,
     ``rectangle``, ``cube``) always are. (Default: none)

 * - ray_offset
   - |float|
   - Offset of the visibility rays' origins along the vertex normal; 0 picks
     1e-4 of the scene's bounding-box diagonal. (Default: 0)

 * - light_window
   - |string|
   - Ringing control for the truncated lighting: ``none`` (the exact truncation),
     ``hann`` or ``lanczos`` (per-band factors σ_l that taper bands toward n_L,
     trading sharpness for less overshoot around compact bright sources; see
     ``mi_shprod.lighting.band_window``). (Default: ``none``)

 * - clamp_negative
   - |bool|
   - Clamp the exitant radiance at zero. A truncated SH product can be negative
     where the truncated lighting rings (a sharp sun at a low n_L); radiance
     cannot. (Default: |true|)

 * - max_wavefront
   - |int|
   - Largest number of camera samples shaded at once. Larger renders are split
     into passes of ``max(1, max_wavefront // pixels)`` samples per pixel (with
     distinct seeds) and averaged, so memory stays bounded as spp grows; 0 renders
     every sample in one pass. (Default: 1048576)

 * - cache
   - |bool|
   - Cache precomputed visibility vectors on disk, keyed by the scene geometry,
     shape, shaded side(s), order, what the entry holds and sample counts; entries
     are validated on load and recomputed when they do not match. (Default: |true|)

 * - cache_dir
   - |string|
   - Cache directory; an unusable one turns the cache off with a warning.
     (Default: ``$MI_SHPROD_CACHE``, else ``.cache/mi_shprod``)

 * - progress
   - |bool|
   - Show a progress bar for long precomputations. (Default: |true|)

 * - hide_emitters
   - |bool|
   - Hide directly visible emitters (the background envmap). (Default: |false|)

Shades every camera ray's first hit x with the direct environment lighting
L_o = ∫ L(ω) V(x, ω) ρ(x, ω_o, ω) dω, where L is the scene's ``envmap``
(or ``constant``) emitter projected onto SH per RGB channel, V the binary
visibility of the environment (precomputed per mesh vertex and interpolated, or
at the shading point for analytic shapes) and ρ the shape's BSDF slice; each at
its own order, multiplied and integrated by ``mi_shprod.product_integral``.
Shading points are grouped by their orders and each group runs on its own exact
grid. Light that arrives through other surfaces (interreflection) is not
included: compare against ``path`` with ``max_depth = 2``.

Only distant lighting (``envmap``, ``constant``) and BSDFs with non-Dirac lobes
are supported; other emitters and perfectly specular BSDFs raise an error naming
them. Requires a JIT variant (``llvm_*`` or ``cuda_*``) in RGB or monochrome mode.

Load scenes with ``mi.load_file(path, optimize=False)`` to keep shape ids
(Mitsuba merges meshes sharing a BSDF by default); merged meshes still render.

Changing the scene between frames the Mitsuba way (``params = mi.traverse(scene)``,
``params[...] = ...``, ``params.update()``) is noticed at O(1) cost per frame (see
``mi_shprod.changes``) and redoes only what depends on the change: the lighting
for emitter parameters, one shape's BRDF for its BSDF parameters, visibility for
geometry. Gradients: the SH lighting and the visibility are precomputed on the
host, so a render whose emitter or shape-geometry parameters have gradients
enabled raises an error instead of returning zero gradients; BSDF parameters
(e.g. a diffuse reflectance) do receive gradients.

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

METHODS = ("sphgrid", "gaunt", "recursive")
PROPERTIES = {
    "light_order": "auto", "visibility_order": "auto", "brdf_order": "auto",
    "visibility_orders": "", "brdf_orders": "", "tolerance": 0.01, "max_order": 12,
    "grid_t": "exact", "method": "sphgrid", "visibility_samples": 2048,
    "pixel_visibility_samples": 512, "brdf_samples": 1.0,
    "pixel_visibility": "", "ray_offset": 0.0, "light_window": "none", "clamp_negative": True,
    "max_wavefront": 1 << 20, "cache": True, "cache_dir": "", "progress": True, "hide_emitters": False,
}


class Config:
    """Validated integrator properties (see :data:`DOC`)."""

    def __init__(self, values: dict | None = None, **kw):
        v = dict(PROPERTIES)
        v.update(values or {})
        v.update(kw)
        unknown = set(v) - set(PROPERTIES)
        if unknown:
            raise PropertyError(f"shprt: unknown propert{'ies' if len(unknown) > 1 else 'y'} "
                                f"{', '.join(sorted(unknown))}")
        self.light_order = _orders.parse_order(v["light_order"], "light_order")
        self.visibility_order = _orders.parse_order(v["visibility_order"], "visibility_order")
        self.brdf_order = _orders.parse_order(v["brdf_order"], "brdf_order")
        self.visibility_orders = _orders.parse_overrides(v["visibility_orders"] or None, "visibility_orders")
        self.brdf_orders = _orders.parse_overrides(v["brdf_orders"] or None, "brdf_orders")
        self.tolerance = _orders.parse_tolerance(v["tolerance"])
        self.max_order = _orders.parse_order(v["max_order"], "max_order", allow_auto=False)
        self.grid_t = _orders.parse_grid_t(v["grid_t"])
        self.method = _orders.parse_choice(v["method"], "method", METHODS)
        self.visibility_samples = _orders.parse_positive_int(v["visibility_samples"], "visibility_samples",
                                                             1, 1 << 20)
        self.pixel_visibility_samples = _orders.parse_positive_int(
            v["pixel_visibility_samples"], "pixel_visibility_samples", 1, 1 << 20)
        try:
            self.brdf_samples = float(v["brdf_samples"])
        except (TypeError, ValueError):
            raise PropertyError(f"shprt: property 'brdf_samples' must be a positive number, "
                                f"got {v['brdf_samples']!r}")
        if not (0.1 <= self.brdf_samples <= 16):
            raise PropertyError(f"shprt: property 'brdf_samples' must be in [0.1, 16], "
                                f"got {self.brdf_samples}")
        self.pixel_visibility = _orders.parse_id_list(v["pixel_visibility"], "pixel_visibility")
        try:
            self.ray_offset = float(v["ray_offset"])
        except (TypeError, ValueError):
            raise PropertyError(f"shprt: property 'ray_offset' must be a number >= 0, got {v['ray_offset']!r}")
        if not (self.ray_offset >= 0 and math.isfinite(self.ray_offset)):
            raise PropertyError(f"shprt: property 'ray_offset' must be a number >= 0, got {self.ray_offset}")
        self.light_window = _orders.parse_choice(v["light_window"], "light_window", _lighting.WINDOWS)
        self.max_wavefront = _orders.parse_positive_int(v["max_wavefront"], "max_wavefront", 0, 1 << 30)
        for b in ("cache", "progress", "hide_emitters", "clamp_negative"):
            if not isinstance(v[b], (bool, np.bool_)):
                raise PropertyError(f"shprt: property '{b}' must be a boolean, got {v[b]!r}")
            setattr(self, b, bool(v[b]))
        if not isinstance(v["cache_dir"], str):
            raise PropertyError(f"shprt: property 'cache_dir' must be a string, got {v['cache_dir']!r}")
        self.cache_dir = v["cache_dir"] or None
        if self.grid_t is not None and self.method != "sphgrid":
            raise PropertyError(f"shprt: property 'grid_t' = {self.grid_t} selects the approximate "
                                f"spherical grid, which only method 'sphgrid' uses (method is "
                                f"'{self.method}'); use grid_t = 'exact'")

    @classmethod
    def from_props(cls, props):
        vals = {}
        for name in PROPERTIES:
            if name in props:
                vals[name] = props.get(name)
        return cls(vals)

    def __repr__(self):
        def o(x):
            return "auto" if x is None else x
        return (f"light_order={o(self.light_order)}, visibility_order={o(self.visibility_order)}, "
                f"brdf_order={o(self.brdf_order)}, method={self.method}, "
                f"grid_t={'exact' if self.grid_t is None else self.grid_t}, tolerance={self.tolerance}")


# ---------------------------------------------------------------------------
# per-scene precomputation

class SceneFingerprints:
    """What a frame's precomputation depends on, read in O(1) per object
    (:mod:`mi_shprod.changes`): the shapes (identity and geometry), their BSDFs
    and the emitters."""

    def __init__(self, scene):
        import mitsuba as mi
        shapes = list(scene.shapes())
        self.scene = scene                      # kept alive: id() stays unique
        self.shape_ptrs = tuple(_ptr_id(mi.ShapePtr(s)) for s in shapes)
        self.geometry = tuple(fingerprint(s, exclude_nested=True) for s in shapes)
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


class GradientError(RuntimeError):
    """A gradient-enabled parameter that the PRT integrator cannot differentiate."""


class ShapeEntry:
    def __init__(self, index, shape, name):
        self.index = index
        self.shape = shape
        self.name = name
        self.cls = _vis.shape_class(shape)
        self.brdf = None           # BRDFInfo
        self.brdf_order_raw = None # the order as chosen (auto or explicit), before caps
        self.brdf_order = None     # after caps
        self.brdf_captured = 1.0
        self.brdf_reached = True
        self.kappa = 0.0
        self.vis_raw = None        # ShapeVisibility as computed (shared across frames)
        self.vis = None            # this frame's copy (order after caps)
        self.vis_auto = False
        self.brdf_auto = False
        self.brdf_capped = False
        self.ptr = None
        self.group = None


class Group:
    """Shading points of shapes sharing (visibility mode, n_V, n_ρ, BRDF path)."""

    def __init__(self, key, n_L, n_V, n_rho, vmode, kind, gray, kappa, grid_t, two_sided=False):
        self.key = key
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
        from .product import resolve_grid
        self.shape_grid = resolve_grid(orders, 1, self.t_arg)
        self.rule = None

    def chunk_lanes(self, channels: int, budget_floats: int = 1 << 26) -> int:
        """Lanes shaded at once: bounds the per-lane state (SH vectors, grid rows)."""
        per_lane = self.n_V ** 2 + (channels if self.kind == "projected" and not self.gray else 1) \
            * self.n_rho ** 2 + 2 * self.shape_grid[1] + 64
        return int(max(1 << 14, min(1 << 24, budget_floats // per_lane)))

    def describe_grid(self):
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
        self.reused = []
        t0 = time.perf_counter()
        cfg = config
        self.cache = previous.cache if previous is not None else Cache(cfg.cache_dir, cfg.cache)
        self.channels = max(1, dr.size_v(mi.Spectrum))
        prev = previous
        if prev is not None and prev.fps.scene is not self.fps.scene:
            prev = None

        # -- lighting (reprojected only when an emitter changed)
        if prev is not None and prev.fps.emitters == self.fps.emitters:
            self.lighting = copy.copy(prev.lighting)
            self.lighting.order, self.lighting.capped = prev.light_order_raw, False
            self.reused.append("lighting")
            self.timings["lighting"] = 0.0
        else:
            self.lighting = _lighting.project_lighting(scene, cfg.light_order, cfg.tolerance, cfg.max_order)
            self.timings["lighting"] = self.lighting.time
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
        ids = sorted(seen)
        for prop, table in (("brdf_orders", cfg.brdf_orders), ("visibility_orders", cfg.visibility_orders)):
            for sid in table:
                if sid not in seen:
                    raise PropertyError(
                        f"shprt: property '{prop}' names shape id '{sid}', which is not in the scene "
                        f"(shape ids: {', '.join(ids) if ids else 'none'}). Note that mi.load_file() "
                        "merges meshes sharing a BSDF unless called with optimize=False.")
        if cfg.pixel_visibility is not True:
            for sid in cfg.pixel_visibility:
                if sid not in seen:
                    raise PropertyError(
                        f"shprt: property 'pixel_visibility' names shape id '{sid}', which is not in "
                        f"the scene (shape ids: {', '.join(ids) if ids else 'none'})")
        same_shapes = prev is not None and prev.fps.shape_ptrs == self.fps.shape_ptrs

        # -- BRDFs (classification errors first: they are cheap); redone per changed BSDF
        t1 = time.perf_counter()
        for e in self.entries:
            old = prev.entries[e.index] if same_shapes else None
            if old is not None and prev.fps.bsdfs[e.index] == self.fps.bsdfs[e.index]:
                for f in ("brdf", "kappa", "brdf_auto", "brdf_order_raw", "brdf_captured", "brdf_reached"):
                    setattr(e, f, getattr(old, f))
                continue
            e.brdf = _brdf.classify(e.shape.bsdf(), e.name)
            self._brdf_order(e)
            if old is not None:
                self.reused.append(f"BRDF of '{e.name}' recomputed")
        for e in self.entries:
            e.brdf_order = e.brdf_order_raw
        self.timings["brdf"] = time.perf_counter() - t1

        # -- visibility (recomputed when any geometry changed)
        t2 = time.perf_counter()
        same_geometry = same_shapes and prev.fps.geometry == self.fps.geometry
        if same_geometry:
            self.geometry_hash, self.eps = prev.geometry_hash, prev.eps
        else:
            self.geometry_hash = scene_geometry_hash(scene)
            self.eps = cfg.ray_offset if cfg.ray_offset > 0 else _vis.default_eps(scene)
        for e in self.entries:
            old = prev.entries[e.index] if same_geometry else None
            if old is not None and old.brdf.two_sided == e.brdf.two_sided:
                e.vis_raw, e.vis_auto = old.vis_raw, old.vis_auto
            else:
                self._visibility(scene, e)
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
            key = (vmode, nV, e.brdf_order, e.brdf.kind, e.brdf.gray, kappa, two)
            g = self.groups.get(key)
            if g is None:
                g = Group(key, self.lighting.order, nV, e.brdf_order, vmode, e.brdf.kind,
                          e.brdf.gray, kappa, cfg.grid_t, two)
                if vmode == "pixel":
                    g.rule = _vis.SphereRule(nV, cfg.pixel_visibility_samples)
                self.groups[key] = g
            g.members.append(e)
            e.group = g
        self._collect_warnings()
        self.timings["precompute"] = time.perf_counter() - t0

    # .....................................................................
    def _apply_caps(self):
        """Cap ``auto`` orders where higher bands cannot change the result.

        ∫ L V ρ dΩ = ⟨L·ρ, V⟩ and L·ρ has order n_L + n_ρ - 1, so bands of V at or
        above it integrate to zero: an auto n_V is capped at n_L + n_ρ - 1 (exact,
        not an approximation); then an auto n_ρ at n_L + n_V - 1, and an auto n_L at
        max over shapes of n_V + n_ρ - 1. Explicit orders are kept as given.
        """
        cfg = self.config
        L = self.lighting
        for e in self.entries:
            v = e.vis
            if e.vis_auto and v.mode != "none":
                cap = L.order + e.brdf_order - 1
                if v.order > cap:
                    v.order, v.capped = cap, True
        for e in self.entries:
            if e.brdf_auto:
                nV = e.vis.order if e.vis.mode != "none" else 1
                cap = L.order + nV - 1
                if e.brdf_order > cap:
                    e.brdf_order, e.brdf_capped = cap, True
        if cfg.light_order is None and L.kind != "constant":
            cap = max((e.vis.order if e.vis.mode != "none" else 1) + e.brdf_order - 1 for e in self.entries)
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
        if order is None:
            e.brdf_order_raw, e.brdf_captured, e.brdf_reached = _brdf.lobe_spectrum_order(
                e.shape.bsdf(), e.brdf, cfg.tolerance, cfg.max_order, kappa=e.kappa)
        else:
            e.brdf_order_raw, e.brdf_captured, e.brdf_reached = order, 1.0, True

    def _visibility(self, scene, e: ShapeEntry):
        """Compute (or load from the disk cache) the shape's visibility: ``e.vis_raw``."""
        cfg = self.config
        sid = e.shape.id()
        order = cfg.visibility_orders[sid] if sid in cfg.visibility_orders else cfg.visibility_order
        auto = order is None
        e.vis_auto = auto
        n_pre = cfg.max_order if auto else order
        pixel = (not _vis.uses_vertices(e.shape)) or cfg.pixel_visibility is True \
            or (sid and sid in cfg.pixel_visibility)
        two = bool(e.brdf.two_sided)
        mode = "pixel" if pixel else "vertex"
        # what the entry holds: render-time shapes store the occlusion probe, plus
        # its coefficients only when they choose an auto order
        holds = ("probe+coeffs" if auto else "probe") if pixel else "vertex coeffs"
        t0 = time.perf_counter()
        rule = _vis.SphereRule(n_pre, cfg.visibility_samples)
        if pixel:
            P, Nn = _vis.sample_shape_points(e.shape, PROBE_POINTS)
            F = None
        else:
            P, Nn, F = _vis.mesh_vertex_data(e.shape)
        needs_coeffs = holds != "probe"
        key = Hasher("visibility", self.geometry_hash, e.index, sid, e.cls, mode, holds, two,
                     n_pre, rule.n_theta, rule.n_phi, float(self.eps)).hexdigest()
        expect = {"kind": "visibility", "shape": e.name, "index": e.index, "mode": mode, "holds": holds,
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
                                                progress=None if pixel else progress,
                                                desc=f"visibility {e.name}", two_sided=two)
            self.cache.save(key, {"coeffs": np.ascontiguousarray(coeffs, dtype=np.float32)},
                            dict(expect, occluded=bool(occluded)))
        secs = time.perf_counter() - t0
        cached = hit is not None
        if not occluded:
            e.vis_raw = _vis.ShapeVisibility("none", 1, seconds=secs, cached=cached)
            return
        n, cap, reached = (_orders.visibility_order(coeffs, cfg.tolerance, cfg.max_order)
                           if auto else (order, 1.0, True))
        if pixel:
            e.vis_raw = _vis.ShapeVisibility(
                "pixel", n, seconds=secs, cached=cached, captured=cap, reached=reached,
                occluded_fraction=_vis.occluded_fraction(coeffs) if coeffs.size else 0.0)
            return
        import mitsuba as mi
        e.vis_raw = _vis.ShapeVisibility("vertex", n, coeffs=coeffs,
                                         faces=mi.UInt32(np.ascontiguousarray(F.reshape(-1), dtype=np.uint32)),
                                         rule=rule, seconds=secs, cached=cached,
                                         captured=cap, reached=reached,
                                         occluded_fraction=_vis.occluded_fraction(coeffs))

    # .....................................................................
    def _collect_warnings(self):
        """Situations a user cannot see in the image: surfaced as warnings."""
        cfg = self.config
        L = self.lighting
        w = self.warnings
        if cfg.light_order is None and not L.reached:
            w.append(f"lighting order n_L={L.order} captures {100 * L.captured:.1f}% of the lighting's "
                     f"energy, less than the {100 * (1 - cfg.tolerance):.1f}% that tolerance={cfg.tolerance} "
                     "asks (a compact bright source such as a sun?): expect ringing"
                     + ("" if cfg.light_window != "none" else "; light_window='hann' reduces it")
                     + ("" if cfg.clamp_negative else ", and negative radiance since clamp_negative is off"))
        for e in self.entries:
            lim = [x for x, hit in (("n_rho", e.brdf_auto and not e.brdf_reached and not e.brdf_capped),
                                    ("n_V", e.vis_auto and not e.vis.reached and not e.vis.capped)) if hit]
            if lim:
                w.append(f"shape '{e.name}': auto {' and '.join(lim)} limited by max_order={cfg.max_order} "
                         "(tolerance not reached)")
        if cfg.grid_t is not None:
            low = sorted({g.t_exact for g in self.groups.values() if 2 * g.t < g.t_exact})
            if low:
                w.append(f"grid_t={cfg.grid_t} is far below the exact bound (t={', '.join(map(str, low))} "
                         "for these orders): the approximate products will be far from exact; use "
                         "grid_t='exact' or a t near the bound")

    def summary(self) -> str:
        L = self.lighting
        cfg = self.config
        lines = [
            f"shprt: method {cfg.method}, grid {'exact' if cfg.grid_t is None else f't={cfg.grid_t}'}, "
            f"tolerance {cfg.tolerance}",
            f"  lighting: {L.kind}, order n_L={L.order} (captures {100 * L.captured:.2f}% of its energy"
            f"{'' if L.reached else ', max_order reached'}"
            f"{'; capped at max(n_V + n_rho - 1), exact' if getattr(L, 'capped', False) else ''}"
            f"{'' if cfg.light_window == 'none' else f'; {cfg.light_window} window'}); "
            f"{L.quadrature}; {L.time:.2f} s",
        ]
        hdr = f"  {'shape':<24} {'type':<10} {'BSDF':<20} {'n_L':>3} {'n_V':>3} {'n_rho':>5}  " \
              f"{'visibility':<26} {'grid':<16} {'precompute':>10} {'memory':>9}"
        lines.append(hdr)
        lines.append("  " + "-" * (len(hdr) - 2))
        for e in self.entries:
            v = e.vis
            if v.mode == "none":
                vdesc = "unoccluded (V=1)"
            elif v.mode == "vertex":
                vdesc = f"per vertex ({e.shape.vertex_count()})"
            else:
                vdesc = "render time"
            if e.brdf.two_sided and v.mode != "none":
                vdesc += ", 2-sided"
            if v.cached:
                vdesc += " [cache]"
            nv = "1" if v.mode == "none" else str(v.order)
            bname = e.brdf.cls + ("" if e.brdf.kind == "diffuse" else "*")
            mem = v.memory_bytes
            lines.append(
                f"  {e.name[:24]:<24} {e.cls[:10]:<10} {bname[:20]:<20} {L.order:>3} {nv:>3} "
                f"{e.brdf_order:>5}  {vdesc[:26]:<26} {e.group.describe_grid():<16} "
                f"{v.time:>9.2f}s {_fmt_bytes(mem):>9}")
        notes = []
        if any(e.brdf.kind == "projected" for e in self.entries):
            notes.append("* BSDF projected per shading point from bsdf.eval at render time")
        for e in self.entries:
            if e.brdf.note:
                notes.append(f"note: shape '{e.name}': {e.brdf.note}")
            if e.vis.mode == "pixel":
                notes.append(f"note: shape '{e.name}': visibility cast at render time "
                             f"({e.group.rule.size} rays per "
                             "shading point; slower than per-vertex precomputation)")
            caps = [w for w, c in (("n_V", getattr(e.vis, "capped", False)), ("n_rho", e.brdf_capped)) if c]
            if caps:
                notes.append(f"note: shape '{e.name}': auto {' and '.join(caps)} capped where higher bands "
                             "integrate to zero against the other factors (exact)")
        if self.reused:
            notes.append("reused from the previous frame: " + ", ".join(self.reused))
        lines.append(f"  groups: {len(self.groups)} (orders / BSDF path); "
                     f"precompute total {self.timings.get('precompute', 0):.2f} s "
                     f"(lighting {self.timings.get('lighting', 0):.2f}, BRDF {self.timings.get('brdf', 0):.2f}, "
                     f"visibility {self.timings.get('visibility', 0):.2f})")
        lines += ["  WARNING: " + w for w in self.warnings]
        lines += ["  " + n for n in notes]
        return "\n".join(lines)

    # .....................................................................
    # shading

    def shade(self, scene, ray, active=True):
        """Radiance of camera rays (Spectrum) and the hit mask."""
        import mitsuba as mi
        import drjit as dr
        active = mi.Bool(active)
        pi = scene.ray_intersect_preliminary(ray, coherent=True, active=active)
        si = pi.compute_surface_interaction(ray, mi.RayFlags.All, active)
        valid = active & si.is_valid()
        result = dr.zeros(mi.Spectrum, dr.width(valid))
        if not self.config.hide_emitters:
            miss = active & ~valid
            result = dr.select(miss, self.env.eval(si, miss), result)
        prim_uv = mi.Point2f(pi.prim_uv)
        dr.eval(si, prim_uv, result, valid)
        for g in self.groups.values():
            mask = mi.Bool(False)
            for e in g.members:
                mask |= valid & (si.shape == e.ptr)
            idx = dr.compress(mask)
            M = dr.width(idx)
            if M == 0:
                continue
            chunk = g.chunk_lanes(self.channels)
            for s0 in range(0, M, chunk):
                sub = idx if M <= chunk else dr.gather(mi.UInt32, idx, dr.opaque(mi.UInt32, s0) + dr.arange(mi.UInt32, min(M, s0 + chunk) - s0))
                sig = dr.gather(mi.SurfaceInteraction3f, si, sub)
                uvg = dr.gather(mi.Point2f, prim_uv, sub)
                col = self._shade_group(g, scene, sig, uvg)
                if self.config.clamp_negative:
                    col = dr.maximum(col, 0.0)
                dr.scatter(result, col, sub)
                dr.eval(result)
        return result, valid

    def _visibility_lanes(self, g, scene, si, uv):
        import drjit as dr
        if g.vmode == "none":
            return None
        if g.vmode == "pixel":
            return _vis.shading_point_visibility(scene, si, g.n_V, g.rule, two_sided=g.two_sided)
        V = None
        for e in g.members:
            bufs = e.vis.buffers_for_render()
            if len(g.members) == 1:
                return _vis.interpolate(bufs, e.vis.faces, si.prim_index, uv)
            m = si.shape == e.ptr
            vals = _vis.interpolate(bufs, e.vis.faces, si.prim_index, uv, m)
            V = vals if V is None else [dr.select(m, a, b) for a, b in zip(vals, V)]
        return V

    def _shade_group(self, g, scene, si, uv):
        import mitsuba as mi
        import drjit as dr
        V = self._visibility_lanes(g, scene, si, uv)
        C = self.channels
        cos_i = mi.Frame3f.cos_theta(si.wi)
        if g.kind == "diffuse":
            two = [e for e in g.members if e.brdf.two_sided]
            nrm = si.sh_frame.n
            front = cos_i > 0
            if two:
                flip = ~front
                if len(two) != len(g.members):
                    is_two = mi.Bool(False)
                    for e in two:
                        is_two |= si.shape == e.ptr
                    flip &= is_two
                nrm = dr.select(flip, -nrm, nrm)
                lit = front | flip
            else:
                lit = front
            lobe = _brdf.diffuse_lobe(g.n_rho, nrm)
            albedo = si.bsdf().eval_diffuse_reflectance(si, lit)
            I = self._integrals(g, V, [lobe], shared=True)
            out = mi.Spectrum(*[albedo[c] * I[c] for c in range(C)])
            return dr.select(lit, out, 0.0)
        rho = _brdf.project_lobe(si, g.n_rho, samples=self.config.brdf_samples, kappa=g.kappa)
        if g.gray:
            I = self._integrals(g, V, [rho[0]], shared=True)
        else:
            I = self._integrals(g, V, rho, shared=False)
        return mi.Spectrum(*I)

    def _integrals(self, g, V, lobes, shared):
        """∫ L_c V ρ dΩ per channel c. ``lobes``: [ρ] (shared by channels) or [ρ_c]."""
        import drjit as dr
        from .product import product_integral, product_integral_channels
        method = self.config.method
        L = self.light
        C = L.shape[0]
        if method == "sphgrid":
            lane = [V] if V is not None else []
            if shared:
                res = product_integral_channels(L, *lane, lobes[0], t=g.t_arg)
            else:
                res = [product_integral(L[c], *lane, lobes[c], t=g.t_arg) for c in range(C)]
            dr.eval(res)
            return res
        from . import baselines as _bl
        Vin = V if V is not None else np.array([SQRT4PI])
        res = []
        for c in range(C):
            rho = lobes[0] if shared else lobes[c]
            if method == "gaunt":
                res.append(_bl.gaunt_triple_integral(L[c], Vin, rho))
            else:
                r = _bl.recursive_product(L[c], Vin, rho, p=1)
                res.append(r[0] * SQRT4PI)
        dr.eval(res)
        return res


def _ptr_id(ptr) -> int:
    import mitsuba as mi
    import drjit as dr
    return int(np.asarray(dr.reinterpret_array(mi.UInt32, ptr)).reshape(-1)[0])


def _frame_view(raw):
    """This frame's copy of a shape's visibility: caps change ``order`` on the copy."""
    v = copy.copy(raw)
    v.capped = False
    v.buffers = None
    return v


def _attach_buffers(v, raw):
    """Per-vertex buffers at the frame's order, uploaded once per (shape, order)."""
    if v.mode != "vertex":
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


def _fmt_bytes(b):
    if b <= 0:
        return "-"
    for unit in ("B", "KB", "MB", "GB"):
        if b < 1024 or unit == "GB":
            return f"{b:.0f} {unit}" if unit == "B" else f"{b:.1f} {unit}"
        b /= 1024.0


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
            self.config = Config.from_props(props)
            self._state = None
            self._frame = None
            self._in_render = False
            self.timings = {}
            self.last_summary = ""

        # -- precomputation (once per scene; the parts a change touches are redone)
        def prepare_scene(self, scene):
            """Precompute (or fetch) everything for ``scene``; returns the PRTScene.

            Change detection costs O(1) per object (:mod:`mi_shprod.changes`); when
            something changed, only what depends on it is recomputed.
            """
            fps = SceneFingerprints(scene)
            fps.check_gradients(scene)
            prev = self._state
            if prev is not None and prev.fps == fps:
                return prev
            state = PRTScene(self.config, scene, fps, previous=prev)
            self._state = state
            self.last_summary = state.summary()
            log.info("%s", self.last_summary)
            for w in state.warnings:
                warn("shprt: " + w)
            return state

        @property
        def state(self):
            return self._state

        def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
            if self._in_render:   # the C++ render re-enters through this override
                return mi.SamplingIntegrator.render(self, scene, sensor, seed, spp, develop, evaluate)
            t0 = time.perf_counter()
            state = self.prepare_scene(scene)
            t1 = time.perf_counter()
            passes = _passes(scene, sensor, spp, self.config.max_wavefront) if develop else [int(spp)]
            self._in_render = True
            self._frame = state
            try:
                if len(passes) == 1:
                    img = mi.SamplingIntegrator.render(self, scene, sensor, seed, passes[0], develop, evaluate)
                else:
                    acc = None
                    for i, n in enumerate(passes):
                        part = mi.SamplingIntegrator.render(self, scene, sensor, _pass_seed(seed, i), n,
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
                self._frame = None
            t2 = time.perf_counter()
            self.timings = {"prepare": t1 - t0, "shading": t2 - t1, "total": t2 - t0,
                            "passes": len(passes)}
            self.timings.update({f"precompute.{k}": v for k, v in state.timings.items()})
            return img

        def sample(self, scene, sampler, ray, medium=None, active=True):
            state = self._frame if self._frame is not None else self.prepare_scene(scene)
            L, valid = state.shade(scene, ray, active)
            return L, valid, []

        def aov_names(self):
            return []

        def to_string(self):
            return f"SHPRTIntegrator[{self.config!r}]"

    SHPRTIntegrator.__name__ = "SHPRTIntegrator"
    SHPRTIntegrator.__qualname__ = "SHPRTIntegrator"
    return SHPRTIntegrator


def _passes(scene, sensor, spp, max_wavefront) -> list:
    """Samples per pixel of each pass: at most ``max_wavefront`` camera samples at once."""
    s = scene.sensors()[sensor] if isinstance(sensor, int) else sensor
    spp = int(spp) if spp else int(s.sampler().sample_count())
    if max_wavefront <= 0:
        return [spp]
    size = s.film().crop_size()
    pixels = max(1, int(size[0]) * int(size[1]))
    per = max(1, int(max_wavefront) // pixels)
    if per >= spp:
        return [spp]
    n = -(-spp // per)
    base, extra = divmod(spp, n)       # n near-equal passes
    return [base + (1 if i < extra else 0) for i in range(n)]


def _pass_seed(seed: int, i: int) -> int:
    """Distinct, decorrelated seeds per pass (pass 0 keeps the caller's seed)."""
    return int(seed) if i == 0 else (int(seed) * 0x9E3779B1 + i * 0x85EBCA6B) & 0x7FFFFFFF


def _factory(props):
    import mitsuba as mi
    return integrator_class(mi.variant())(props)


def register(variant=None):
    """Register ``shprt`` for the active variant (no-op when none is set)."""
    import mitsuba as mi
    v = mi.variant()
    if v is None:
        return False
    mi.register_integrator("shprt", _factory)
    return True


def _on_variant_change(old, new):
    if new is not None:
        try:
            register()
        except Exception as ex:  # never break mi.set_variant
            log.warning("shprt: could not register for variant %s: %s", new, ex)


def _install():
    import mitsuba as mi
    try:
        mi.detail.add_variant_callback(_on_variant_change)
    except Exception as ex:  # pragma: no cover
        log.warning("shprt: mi.detail.add_variant_callback unavailable (%s); call "
                    "mi_shprod.integrator.register() after mi.set_variant()", ex)
    register()


_install()
