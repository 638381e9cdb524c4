r"""``shprt`` renders for validation: images, Monte-Carlo estimates and their cost.

``shprt`` is deterministic per camera ray, but the box pixel filter averages
random positions, so a PRT image is a Monte-Carlo estimate of the pixel
integral too: :func:`prt_estimate` renders it with several seeds and returns an
:class:`~mi_shprod.validation.reference.Estimate` (mean, per-pixel standard
error, shading times). :func:`product_work` is the deterministic SH-product cost
of a render, :func:`orders_of` the orders a render used, and
:func:`contact_pixels` marks pixels on mesh faces with a heavily occluded vertex,
where per-vertex visibility cannot represent a contact shadow inside the face.

Interreflection: ``shprt``'s ``max_depth`` has ``path``'s meaning (default -1, all
bounces; 2: direct light only), and every comparison renders the path-traced
reference at the integrator's own ``max_depth``. :func:`depth_text` says in words what
a ``max_depth`` carries, :func:`interreflects` whether it adds bounced light,
:func:`integrator_properties` reads the properties of a scene's own ``shprt``
integrator and :func:`direct_integrator` builds the same integrator at
``max_depth = 2`` (the image without interreflection, shown beside the one with it).
"""
from __future__ import annotations

import math
import os
import time

import numpy as np

from .metrics import ShapeMap
from .reference import Estimate
from .scenes import load_scene

DIRECT_DEPTH = 2        # path's max_depth of direct light only (no interreflection)


def depth_text(max_depth) -> str:
    """``path``'s ``max_depth`` with what it carries, for printed lines:
    ``'max_depth=-1 (all bounces)'``, ``'max_depth=2 (direct light)'``,
    ``'max_depth=3 (direct light + 1 bounce)'``, ..."""
    d = int(max_depth)
    what = {0: "nothing", 1: "emitters only", 2: "direct light"}.get(d)
    if d < 0:
        what = "all bounces"
    elif what is None:
        what = f"direct light + {d - 2} bounce{'s' if d > 3 else ''}"
    return f"max_depth={d} ({what})"


def interreflects(max_depth) -> bool:
    """Whether ``max_depth`` adds light bounced between surfaces (-1 or >= 3)."""
    d = int(max_depth)
    return d < 0 or d > DIRECT_DEPTH


def integrator_properties(scene, **params) -> dict | None:
    """The properties of the ``shprt`` integrator a scene declares: of a scene file's
    ``<integrator type="shprt">`` (its ``<default>`` values and the load ``params``
    substituted, through ``mi.parser``), or of a scene dict's integrator entry; ``{}``
    where the scene declares none (or another integrator), None where a file cannot be
    parsed."""
    import mitsuba as mi
    if isinstance(scene, dict):
        own = [v for v in scene.values() if isinstance(v, dict) and v.get("type") == "shprt"]
        return {k: v for k, v in own[0].items() if k not in ("type", "id")} if own else {}
    if not isinstance(scene, (str, os.PathLike)):
        return {}
    try:
        state = mi.parser.parse_file(mi.parser.ParserConfig(mi.variant()), os.fspath(scene),
                                     **{k: str(v) for k, v in params.items()})
    except Exception:                   # noqa: BLE001 - the caller says it could not be read
        return None
    for node in state.nodes:
        if node.type == mi.ObjectType.Integrator and node.props.plugin_name() == "shprt":
            return {k: node.props[k] for k in node.props.keys()}
    return {}


def direct_integrator(props: dict):
    """A ``shprt`` integrator with ``props`` and ``max_depth = 2``: the same
    configuration without interreflection (its visibility comes from the disk cache
    the first render filled)."""
    import mitsuba as mi
    return mi.load_dict({"type": "shprt", **dict(props), "max_depth": DIRECT_DEPTH})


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
        nt, nph = st.group_of(e).shape_grid
        nv = e.vis.order if e.vis.mode != "none" else 0
        c = (nv * nv if nv else 0) + e.brdf_order ** 2
        g_pts += n * nt * nph
        coeffs += n * c
        per_shape[e.name] = {"samples": n, "grid": (nt, nph), "t": st.group_of(e).t, "n_V": e.vis.order,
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
    rendered integrator and ``smap`` from :func:`~mi_shprod.validation.metrics.shape_map`).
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
    return {e.name: (st.lighting.order, e.vis.order if e.vis.mode != "none" else 1, e.brdf_order, st.group_of(e).t)
            for e in st.entries}
