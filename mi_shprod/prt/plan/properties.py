r"""The XML properties of the ``shprt`` integrator: ONE declarative table.

Every property is a :class:`Prop` (name, RST type, default, parser, doc). The
table generates the plugin documentation (:func:`doc_table`, part of the
integrator's docstring), the validated :class:`Config`, the conversion of
command-line ``NAME=VALUE`` strings and of scene-file ``<default name="shprt_NAME">``
values (:func:`convert`), so a property is added or changed in one place.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from . import orders as _o
from .orders import PropertyError


# AOVs (mi_shprod.prt.shading.aovs computes them): name -> its film channels, in output order
CHANNELS = {
    "visibility": ("visibility",),
    "transfer": ("transfer",),
    "orders": ("orders.nL", "orders.nV", "orders.nrho"),
    "indirect": ("indirect.R", "indirect.G", "indirect.B"),
}
NAMES = tuple(CHANNELS)


def parse_aovs(value, name: str = "aovs") -> tuple:
    """The ``aovs`` property: ``"visibility, transfer"`` -> ``('visibility', 'transfer')``
    (in the given order; ``""`` -> ``()``); unknown or repeated names are errors
    naming the property and the accepted names."""
    accepted = ", ".join(NAMES)
    if value is None:
        return ()
    if not isinstance(value, str):
        raise PropertyError(f"shprt: property '{name}' must be a comma-separated string of AOV "
                            f"names (accepted: {accepted}), got {value!r}")
    out = []
    for item in value.replace(";", ",").split(","):
        item = item.strip()
        if not item:
            continue
        if item not in CHANNELS:
            raise PropertyError(f"shprt: property '{name}': unknown AOV {item!r} (accepted: "
                                f"{accepted}; comma separated)")
        if item in out:
            raise PropertyError(f"shprt: property '{name}': AOV {item!r} is given twice")
        out.append(item)
    return tuple(out)


def channel_names(aovs) -> list:
    """The film channels of the AOVs ``aovs`` (names from :func:`parse_aovs`), in order."""
    return [c for a in aovs for c in CHANNELS[a]]



@dataclass(frozen=True)
class Prop:
    name: str
    rst_type: str           # |int|, |string|, |float|, |bool|, or combinations
    default: Any
    parse: Callable          # (value, name) -> parsed value; raises PropertyError
    doc: str
    default_doc: str = ""   # how the default reads in the docs (else repr-ish)


def _float_in(lo, hi, open_lo=False):
    def parse(value, name):
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise PropertyError(f"shprt: property '{name}' must be a number in [{lo}, {hi}], "
                                f"got {value!r}") from None
        if not (math.isfinite(v) and (v > lo if open_lo else v >= lo) and v <= hi):
            raise PropertyError(f"shprt: property '{name}' must be a number in "
                                f"{'(' if open_lo else '['}{lo}, {hi}], got {v}")
        return v
    return parse


def _sun_threshold(value, name):
    """``sun_threshold``: ``'auto'``, 0 (never split) or a number > 0."""
    if isinstance(value, str) and value.strip().lower() == "auto":
        return "auto"
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = float("nan")
    if isinstance(value, bool) or not (math.isfinite(v) and v >= 0):
        raise PropertyError(f"shprt: property '{name}' must be 'auto', 0 (keep the whole map in SH) or a "
                            f"number > 0 (× the median luminance), got {value!r}")
    return v


def _bool(value, name):
    import numpy as np
    if isinstance(value, str) and value.strip().lower() in ("true", "false"):
        return value.strip().lower() == "true"
    if not isinstance(value, (bool, np.bool_)):
        raise PropertyError(f"shprt: property '{name}' must be a boolean, got {value!r}")
    return bool(value)


def _string(value, name):
    if not isinstance(value, str):
        raise PropertyError(f"shprt: property '{name}' must be a string, got {value!r}")
    return value


def _order(value, name):
    return _o.parse_order(value, name)


def _overrides(value, name):
    return _o.parse_overrides(value or None, name)


def _choice(*choices):
    return lambda value, name: _o.parse_choice(value, name, choices)


def _int(lo, hi):
    return lambda value, name: _o.parse_positive_int(value, name, lo, hi)


METHODS = ("sphgrid", "gaunt", "recursive", "auto")
WINDOWS = ("none", "hann", "lanczos")
SHADINGS = ("pixel", "vertex")
STATIC_SHADOWS = ("lattice", "none")
NONRIGID = ("recompute", "error")


def _max_depth(value, name):
    """``path``'s ``max_depth``: -1 (all bounces) or an integer >= 0."""
    if isinstance(value, str) and re.fullmatch(r"\s*[+-]?\d+\s*", value):
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or int(value) < -1:
        raise PropertyError(f"shprt: property '{name}' must be -1 (all bounces) or an integer >= 0 "
                            f"(path's meaning: 1 = emitters only, 2 = direct light, 3 = one bounce, "
                            f"...), got {value!r}")
    return int(value)


def _dynamic_ids(value, name):
    ids = _o.parse_id_list(value, name)
    if ids is True:
        raise PropertyError(f"shprt: property '{name}' must name shape ids (comma separated); "
                            "'all' is not accepted (a static receiver needs no occlusion field)")
    return ids

TABLE = (
    Prop("max_depth", "|int|", -1, _max_depth,
         "Longest light path, in ``path``'s meaning, so that ``shprt`` and ``path`` in one "
         "scene file render the same light transport: ``-1`` all bounces, ``0`` nothing, "
         "``1`` only directly visible emitters, ``2`` direct light (the product ∫ L V ρ "
         "alone), ``3`` one interreflection bounce, and so on. Bounced light is "
         "precomputed transfer, linear in the lighting (``mi_shprod.prt.transfer.indirect``): "
         "relighting still costs one product per shading point. With ``-1`` bounces are "
         "added until one adds less than ``tolerance`` (||T_b|| / ||T_0||; the summary "
         "says how many and what each added). No Russian roulette (the sum is "
         "deterministic), so there is no ``rr_depth``.", "-1"),
    Prop("indirect_samples", "|int|", 512, _int(16, 1 << 16),
         "Directions per node of the interreflection gather (a full-sphere rule; the half "
         "above the node's horizon is cast, one ray each).", "512"),
    Prop("indirect_order", "|int| or |string|", "auto", _order,
         "SH order n_I of the bounced incident radiance at glossy receivers (a transfer "
         "matrix [n_I², n_L²] per node and channel), or ``auto``: the smallest order "
         "capturing ``1 - tolerance`` of its energy, at most 4 and at most the shape's "
         "n_ρ (∫ L_ind ρ sees no band of L_ind above ρ's). Diffuse receivers need none "
         "(a transfer vector per node and channel).", "``auto``"),
    Prop("light_order", "|int| or |string|", "auto", _order,
         "SH order n_L (bands 0..n_L-1) of the environment lighting, or ``auto``: the "
         "smallest order capturing ``1 - tolerance`` of the lighting's energy (its SH "
         "power spectrum). A ``constant`` emitter is always order 1.", "``auto``"),
    Prop("visibility_order", "|int| or |string|", "auto", _order,
         "SH order n_V of the binary visibility of every shape, or ``auto`` (from the "
         "shape's transfer spectrum). A shape that nothing occludes always gets order "
         "1 and no precomputation.", "``auto``"),
    Prop("brdf_order", "|int| or |string|", "auto", _order,
         "SH order n_ρ of the cosine-weighted BSDF slice f·max(0, n·ω) of every shape, "
         "or ``auto`` (from the projected lobe: 3 for ``diffuse`` at the default "
         "tolerance, more for rough conductors as their roughness falls).", "``auto``"),
    Prop("visibility_orders", "|string|", "", _overrides,
         "Per-shape overrides of ``visibility_order`` by shape id, e.g. "
         "``\"sphere3:3, sphere5:5, sphere9:9\"`` (values: integers or ``auto``).", "none"),
    Prop("brdf_orders", "|string|", "", _overrides,
         "Per-shape overrides of ``brdf_order`` by shape id, e.g. ``\"teapot:11, dragon:5\"``.",
         "none"),
    Prop("tolerance", "|float|", 0.01, lambda v, n: _o.parse_tolerance(v, n),
         "Energy fraction an ``auto`` order may miss, in (0, 1).", "0.01"),
    Prop("max_order", "|int|", 12, lambda v, n: _o.parse_order(v, n, allow_auto=False),
         f"Largest order ``auto`` may choose (at most {_o.PRT_MAX_ORDER}, like every order).", "12"),
    Prop("grid_t", "|string| or |int|", "exact", lambda v, n: _o.parse_grid_t(v, n),
         "Spherical-grid parameter of the product: ``exact`` uses t = n_G + p - 1 with "
         "p = 1 (n_G = n_L + n_V + n_ρ - 2) for every group of shading points, which "
         "makes the product integral exact; an integer t selects the approximate, "
         "cheaper grid (N_θ = ⌈t/2⌉, N_φ = t) for all of them (the summary warns when t is "
         "below half the exact bound).", "``exact``"),
    Prop("method", "|string|", "sphgrid", _choice(*METHODS),
         "``sphgrid`` (the spherical-grid generalized product), ``gaunt`` (exact "
         "Gaunt-tensor triple product) or ``recursive`` (recursive pairwise Gaunt "
         "products, truncated to max order; an approximation), or ``auto``: per group of "
         "shading points, Gaunt where the measured crossover table says it is faster "
         "(three inputs up to order 5 on the LLVM backend, ``mi_shprod.crossover``), else "
         "SphGrid; both exact.", "``sphgrid``"),
    Prop("shading", "|string|", "pixel", _choice(*SHADINGS),
         "Where the exitant radiance is computed. ``pixel``: at every camera sample's hit "
         "point. ``vertex``: once per frame (per ``render()`` call, shared by all its "
         "samples and passes) at every vertex of each mesh whose visibility is per vertex "
         "(with V the vertex's own coefficients, ρ the BSDF lobe at the vertex seen from "
         "the camera), then interpolated at the hits with their barycentrics, as in the "
         "paper's per-vertex PRT: the frame's product count is the vertex count, not "
         "pixels × spp, so a mesh with fewer vertices than camera samples shades faster; "
         "the price is the interpolation error of the exitant radiance across a triangle "
         "(~h²·|∂²L_o| for edge length h: negligible on fine meshes, visible on coarse "
         "ones and on glossy highlights narrower than a triangle; vertices facing away "
         "from the camera shade to 0 for one-sided BSDFs, darkening silhouette "
         "triangles). Analytic shapes and render-time-visibility shapes stay per pixel.",
         "``pixel``"),
    Prop("dynamic", "|string|", "", _dynamic_ids,
         "Shape ids (comma separated) that may move rigidly between frames (shadow fields, "
         "Zhou et al. 2005; see ``mi_shprod.prt.plan.dynamic``). Each gets an object occlusion "
         "field (OOF) precomputed once around its rest pose; every other shape's visibility "
         "is precomputed against the static shapes only, and at render time the OOFs of "
         "the dynamic shapes in range multiply in: ∫ L ρ V_self Π_j V_j dω, a product of "
         "3 + J inputs at their own orders. Move them the Mitsuba way (``vertex_positions`` "
         "of meshes, ``to_world`` of analytic shapes, then ``params.update()``): the rigid "
         "motion is recovered from the geometry and nothing is re-cast.", "none"),
    Prop("oof_orders", "|string|", "", _overrides,
         "Per-shape SH order of the occlusion fields of dynamic shapes, e.g. "
         "``\"blob:9, ball:3\"`` (integers or ``auto``: from the field's transfer "
         "spectrum). Unlisted dynamic shapes use ``visibility_order``.", "``visibility_order``"),
    Prop("oof_shells", "|int|", 16, _int(2, 256),
         "Concentric spheres of an occlusion field (radii geometric between "
         "``oof_inner`` and ``oof_extent`` bounding radii).", "16"),
    Prop("oof_directions", "|int|", 32, _int(2, 512),
         "Latitudes N_θ of an occlusion field's direction grid per sphere (N_φ = 2 N_θ).", "32"),
    Prop("oof_inner", "|float|", 0.2, _float_in(0.0, 1.0, open_lo=True),
         "Radius of an occlusion field's innermost sphere, in bounding radii.", "0.2"),
    Prop("oof_extent", "|float|", 8.0, _float_in(1.0, 1e4, open_lo=True),
         "Radius beyond which a dynamic shape casts no shadow, in bounding radii (the "
         "solid angle it could block there is at most 2π(1 − √(1 − 1/b²)): 0.4 % of the "
         "sphere at 8).", "8"),
    Prop("static_shadows", "|string|", "lattice", _choice(*STATIC_SHADOWS),
         "How static shapes shadow dynamic ones. ``lattice``: on each frame where a "
         "dynamic shape moved, the static shapes' visibility is cast at the 3×3×3 cell "
         "centres of its moved bounding cube (27 points, ``visibility_samples`` rays each) "
         "and interpolated trilinearly at its shading points (exact for distant or large "
         "occluders such as a ground plane, parallax error for close ones). ``none``: they "
         "do not (the model of Zhou et al. 2005; no ray after the precomputation).",
         "``lattice``"),
    Prop("nonrigid", "|string|", "recompute", _choice(*NONRIGID),
         "What a dynamic shape that changed non-rigidly (scaled, deformed) gets: "
         "``recompute`` (a logged warning; its field and visibility are recomputed from "
         "its new geometry, which becomes its rest pose) or ``error``.", "``recompute``"),
    Prop("visibility_samples", "|int|", 2048, _int(1, 1 << 20),
         "Number of ray directions per vertex (or shading point) over the sphere for "
         "the visibility projection: a Gauss-Legendre × uniform grid N_θ × 2N_θ with "
         "N_θ = max(n_V, ⌈√(S/2)⌉).", "2048"),
    Prop("pixel_visibility_samples", "|int|", 512, _int(1, 1 << 20),
         "The same for shapes whose visibility is computed at the shading points at "
         "render time (see ``pixel_visibility``): every camera sample casts this many "
         "rays (over the upper hemisphere: about half), so it is kept smaller.", "512"),
    Prop("brdf_tables", "|bool|", True, _bool,
         "Glossy lobes of isotropic, one-sided, spatially uniform BSDFs from a table over "
         "the view elevation, rotated per shading point (``mi_shprod.prt.transfer.lobe_table``: "
         "interpolation error within ``tolerance`` of the lobe's norm, measured at the "
         "table's midpoints), instead of projecting ``bsdf.eval`` at every point; "
         "anisotropic, two-sided and textured BSDFs are projected per point either way.",
         "|true|"),
    Prop("brdf_samples", "|float|", 1.0, _float_in(0.1, 16),
         "Density multiplier of the BSDF projection rule ((n_ρ+6)·s × (2n_ρ+8)·s "
         "nodes around the mirror direction) for non-diffuse BSDFs, in [0.1, 16].", "1.0"),
    Prop("lobe_sampling", "|string|", "auto", lambda v, n: _o.parse_lobe_sampling(v, n),
         "Which shapes' BSDF lobes are shaded by *BSDF sampling* (``lobe_samples`` "
         "``bsdf.sample`` directions per camera sample, the environment's radiance and a "
         "shadow ray each, as ``path``'s first bounce; ``mi_shprod.prt.shading.sampled``) "
         "instead of SH: ``auto`` those whose SH at ``max_order`` captures less than "
         "1 − 10 × ``tolerance`` of the lobe's energy (near-mirror lobes: GGX α below "
         "~0.19 at the defaults; ``mi_shprod.prt.plan.orders.lobe_path``), ``all`` every "
         "non-diffuse shape, shape ids (comma separated) those, ``never`` none. The "
         "summary says which path each shape took.", "auto"),
    Prop("lobe_samples", "|int|", 16, _int(1, 4096),
         "BSDF samples per camera sample on shapes shaded by ``lobe_sampling``.", "16"),
    Prop("pixel_visibility", "|string|", "", lambda v, n: _o.parse_id_list(v, n),
         "Shape ids (comma separated) or ``all`` whose visibility is computed at the "
         "shading points at render time instead of per vertex. Mitsuba's analytic and "
         "few-vertex built-in shapes (``sphere``, ``cylinder``, ``disk``, "
         "``rectangle``, ``cube``) always are.", "none"),
    Prop("coarse_check", "|bool|", True, _bool,
         "Check that a mesh is fine enough for per-vertex visibility: after its vertices "
         "are cast, 256 seeded interior points are cast too and compared with the vertices' "
         "interpolation (``mi_shprod.prt.transfer.coarse``: the energy of V it gets wrong at "
         "the shape's n_V, beyond the rule's own noise, as a fraction of V's); a mesh that "
         "errs by more than ``tolerance`` (or than an auto n_V that ``max_order`` stopped "
         "short misses anyway), e.g. a Cornell-box wall of one quad, whose corners see "
         "none of the room's shadows, gets its visibility at render time, as if "
         "``pixel_visibility`` named it, and the summary says so. Costs 256 × "
         "``visibility_samples`` rays per occluded mesh, stored with its visibility in the "
         "cache. Dynamic shapes and shapes ``pixel_visibility`` names are not checked.",
         "|true|"),
    Prop("analytic_grid", "|int|", 64, _int(0, 1024),
         "Analytic shapes (``rectangle``, ``sphere``, ``disk``, ``cylinder``) get their "
         "visibility precomputed once at the (N+1)² nodes of an N × N grid over their own "
         "(u, v) parametrization and interpolated bilinearly at each hit's ``si.uv`` (like a "
         "mesh's vertices), instead of casting ``pixel_visibility_samples`` rays per camera "
         "sample every frame; 0 casts at render time as shapes named by "
         "``pixel_visibility`` do.", "64"),
    Prop("ray_offset", "|float|", 0.0, _float_in(0.0, float("inf")),
         "Offset of the precomputed rays' origins (visibility, occlusion fields, "
         "interreflection) along the normal, an absolute distance in scene units; 0 "
         "makes it relative to each origin p, as Mitsuba's ``spawn_ray`` does: "
         "1e-4·(1 + max_i |p_i|), independent of the scene's extent (it was 1e-4 of the "
         "scene's bounding-box diagonal, which a small shape far away made large).", "0"),
    Prop("light_window", "|string|", "none", _choice(*WINDOWS),
         "Ringing control for the truncated lighting: ``none`` (the exact truncation), "
         "``hann`` or ``lanczos`` (per-band factors σ_l that taper bands toward n_L, "
         "trading sharpness for less overshoot around compact bright sources; see "
         "``mi_shprod.prt.lighting.projection.band_window``).", "``none``"),
    Prop("sun_threshold", "|float| or |string|", "auto", _sun_threshold,
         "Pull the brightest compact lobe (a sun) out of an ``envmap`` and shade it exactly "
         "(a shadow ray and ``bsdf.eval`` per shading point) instead of through SH, where it "
         "would ring: pixels brighter than a threshold × the map's median luminance, "
         "connected to the brightest one, filled with the sky around them "
         "(``mi_shprod.prt.lighting.direct``): within 10° of their centre one direction (a "
         "sun), up to 30° its pixels sampled (``emitter_samples`` per camera sample), wider "
         "left in SH. ``auto``: only where SH at the "
         "lighting's order (``max_order`` for an ``auto`` ``light_order``, else the given "
         "order) cannot capture ``1 − tolerance`` of the map's energy; the threshold is the "
         "first of 50, 20, 10 that the brightest pixel exceeds, and the split is kept only "
         "if it raises the fraction of the lighting's energy the image gets right (the SH "
         "part's captured energy with the exact lights counted as captured); the summary "
         "says what was split and both fractions, or why nothing was. A number > 0: always "
         "that threshold; 0 keeps the whole map in SH. ``directional`` lights and "
         "``sunsky``'s sun are always shaded exactly.", "``auto``"),
    Prop("clamp_negative", "|bool|", True, _bool,
         "Clamp the exitant radiance at zero. A truncated SH product can be negative "
         "where the truncated lighting rings (a sharp sun at a low n_L); radiance "
         "cannot.", "|true|"),
    Prop("max_wavefront", "|int|", 1 << 20, _int(0, 1 << 30),
         "Largest number of camera samples shaded at once. Larger renders are split "
         "into passes of ``max(1, max_wavefront // pixels)`` samples per pixel (with "
         "distinct seeds) and averaged, so memory stays bounded as spp grows; 0 renders "
         "every sample in one pass.", "1048576"),
    Prop("cache", "|bool|", True, _bool,
         "Cache precomputed visibility vectors on disk, keyed by the scene geometry, "
         "shape, shaded side(s), order, what the entry holds and sample counts; entries "
         "are validated on load and recomputed when they do not match. The directory is "
         "capped (2 GiB, ``$MI_SHPROD_CACHE_MAX_MB`` megabytes, 0 = no cap); saves evict "
         "the least recently used entries.", "|true|"),
    Prop("cache_dir", "|string|", "", _string,
         "Cache directory; an unusable one turns the cache off with a warning.",
         "``$MI_SHPROD_CACHE``, else ``$XDG_CACHE_HOME/mi_shprod``, else "
         "``~/.cache/mi_shprod``"),
    Prop("progress", "|bool|", True, _bool,
         "Show a progress bar for long precomputations.", "|true|"),
    Prop("hide_emitters", "|bool|", False, _bool,
         "Hide directly visible emitters (the background envmap, area lights' surfaces).", "|false|"),
    Prop("area_lights", "|string|", "exact", lambda v, n: _o.parse_area_lights(v, n),
         "How ``area`` lights are shaded: ``exact`` by emitter sampling "
         "(``emitter_samples``; noisy like ``direct``, as exact as ``path``), ``sh`` "
         "through SH (the polygon's analytic projection in the product with V and ρ, "
         "``mi_shprod.prt.plan.area_lights``: noise-free, band-limited by the receivers' "
         "n_V; an error where a light cannot), ``auto`` through SH where that is "
         "structurally right (a polygonal light of constant radiance whose shape is the "
         "one ``dynamic`` shape, with nothing static behind it as seen from the "
         "receivers), else exact. Area-light ids (comma separated; a light's id is its "
         "shape's or its emitter's): the named lights through SH, as ``sh`` does (an "
         "error naming the light and the reason where one cannot), every other area "
         "light exact; an id that names no area light is an error listing the area "
         "lights' ids. Not ``auto`` by default: the visibility's auto order follows the "
         "environment, and a small light's shadows need more bands.", "exact"),
    Prop("relit_transfer", "|bool|", True, _bool,
         "Keep the per-vertex transfer (V ⊗ ρ to the lighting's order) of static "
         "vertex-shaded groups while only the lighting changes, so relit frames are one "
         "dot product per vertex instead of a product (exact: the same integral; "
         "``mi_shprod.prt.shading.relit``). Built on the second frame in a row with the "
         "same camera, geometry and BSDFs; ``false`` computes the product every frame "
         "(to measure the product methods themselves).", "|true|"),
    Prop("freeze", "|bool|", False, _bool,
         "Replay the camera pass of vertex-shaded frames with ``dr.freeze`` (recorded once "
         "per scene structure, then launched on each frame's new vertex colours, camera, "
         "environment and moved geometry without re-tracing; ``mi_shprod.prt.shading.frozen``), "
         "where the pass does nothing else (no pixel-shaded shapes, exact direct terms, AOVs "
         "or gradients). The image is the same bit for bit. Off by default: on the LLVM "
         "backend that pass traces in well under a millisecond, and a replay (which "
         "traverses the scene's arrays) measured no faster (``docs/bench/relight_freeze.txt``).",
         "|false|"),
    Prop("emitter_samples", "|int|", 4, _int(1, 1024),
         "Emitter samples per camera sample for each ``area`` light "
         "(``mi_shprod.prt.lighting.local``): a shadow ray and ``bsdf.eval`` each, as "
         "``direct``'s emitter sampling; point and spot lights take one exact sample. The "
         "same count of pixels is drawn for an envmap's bright lobe too wide to be one "
         "direction (``sun_threshold``).", "4"),
    Prop("aovs", "|string|", "", parse_aovs,
         "Optional per-pixel outputs (AOVs), comma separated, added to the film after "
         "the R, G, B (, A) channels in the order given: ``visibility`` (channel "
         "``visibility``: V's DC term as the unoccluded fraction v_00/(2√π) of the "
         "sphere, 1 where V ≡ 1; directions below a one-sided surface's horizon count "
         "as unoccluded, so it reads >= 0.5 there), ``transfer`` (channel ``transfer``: "
         "the diffuse transfer ∫ V max(0, n·ω) dω/π = Σ v_i ρ_i over V's n_V² "
         "coefficients and the clamped-cosine lobe ρ, 1 for an unoccluded point; not "
         "clamped, so values outside [0, 1] show truncation ringing of a too-low n_V), "
         "``orders`` (channels ``orders.nL``, ``orders.nV``, ``orders.nrho``: the orders "
         "of the hit's group, as the summary reports them), ``indirect`` (channels "
         "``indirect.R``, ``indirect.G``, ``indirect.B``: the radiance the bounced light adds "
         "at the hit, part of the image's; 0 with ``max_depth`` <= 2). All are 0 on misses and "
         "filtered like the image (pixels straddling shapes average). They reuse the "
         "shading's visibility (V per vertex interpolated at the hit, also with "
         "``shading = 'vertex'``; render-time V at the hit; no extra ray). With "
         "``dynamic`` shapes they report V_self only: the occlusion fields of dynamic "
         "shapes and the ``static_shadows`` lattice are not included. Example: "
         "``\"visibility, transfer, orders\"`` (see ``mi_shprod.prt.shading.aovs``).", "none"),
)
BY_NAME = {p.name: p for p in TABLE}
DEFAULTS = {p.name: p.default for p in TABLE}


def doc_table() -> str:
    """The ``pluginparameters`` RST block of every property, from :data:`TABLE`."""
    import textwrap
    out = [".. pluginparameters::", ""]
    for p in TABLE:
        body = textwrap.wrap(f"{p.doc} (Default: {p.default_doc})", 80)
        out += [f" * - {p.name}", f"   - {p.rst_type}", "   - " + body[0]]
        out += ["     " + line for line in body[1:]]
        out.append("")
    return "\n".join(out)


class Config:
    """Validated integrator properties (see :data:`TABLE`); attributes by name,
    ``None`` for ``auto`` orders and ``exact`` grids."""

    def __init__(self, values: dict | None = None, **kw):
        v = dict(DEFAULTS)
        v.update(values or {})
        v.update(kw)
        unknown = set(v) - set(DEFAULTS)
        if unknown:
            raise PropertyError(f"shprt: unknown propert{'ies' if len(unknown) > 1 else 'y'} "
                                f"{', '.join(sorted(unknown))} (known: {', '.join(DEFAULTS)})")
        for p in TABLE:
            setattr(self, p.name, p.parse(v[p.name], p.name))
        self.cache_dir = self.cache_dir or None
        if self.grid_t is not None and self.method not in ("sphgrid", "auto"):
            raise PropertyError(f"shprt: property 'grid_t' = {self.grid_t} selects the approximate "
                                f"spherical grid, which only method 'sphgrid' uses (method is "
                                f"'{self.method}'); use grid_t = 'exact'")

    @classmethod
    def from_props(cls, props):
        """From a ``mi.Properties`` (the XML/dict plugin arguments)."""
        return cls({name: props.get(name) for name in DEFAULTS if name in props})

    def __repr__(self):
        def o(x):
            return "auto" if x is None else x
        return (f"light_order={o(self.light_order)}, visibility_order={o(self.visibility_order)}, "
                f"brdf_order={o(self.brdf_order)}, method={self.method}, "
                f"grid_t={'exact' if self.grid_t is None else self.grid_t}, tolerance={self.tolerance}")


def convert(name: str, text: str):
    """A property's value from a string (command line ``--set``, scene-file
    ``<default>``), typed by the table: booleans, integers and floats where the
    property takes them; ``auto``/``exact`` and other words stay strings."""
    if name not in BY_NAME:
        raise PropertyError(f"shprt: unknown property '{name}' (known: {', '.join(DEFAULTS)})")
    p = BY_NAME[name]
    t = text.strip()
    if "|bool|" in p.rst_type:
        if t.lower() in ("true", "false"):
            return t.lower() == "true"
        raise PropertyError(f"shprt: property '{name}' must be true or false, got {text!r}")
    if "|int|" in p.rst_type:
        try:
            return int(t)
        except ValueError:
            if "|string|" in p.rst_type:
                return t
            raise PropertyError(f"shprt: property '{name}' must be an integer, got {text!r}") from None
    if "|float|" in p.rst_type:
        try:
            return float(t)
        except ValueError:
            if "|string|" in p.rst_type:
                return t
            raise PropertyError(f"shprt: property '{name}' must be a number, got {text!r}") from None
    return t
