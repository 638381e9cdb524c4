r"""The orders of a frame's components: the order properties (``parse_order``,
``parse_overrides``, ...) and the one pure function :func:`orders_for` that turns
the chosen orders of the lighting, each shape's visibility and BRDF (and the
dynamic shapes' fields) into the orders a frame integrates with: the per-shape
overrides, the global properties, ``auto`' (:mod:`mi_shprod.prt.common.spectra`)
and the exact caps between them, each written once.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from ...sh import MAX_ORDER
from ..common.errors import PropertyError  # noqa: F401  (raised here)




# Largest SH order the integrator accepts for any component: beyond it compile
# time and per-vertex memory (n² floats per vertex) grow steeply (first-render
# times per order: docs/bench/compile_times.md), so larger orders are refused
# rather than left to run for minutes.
PRT_MAX_ORDER = 32


AUTO = "auto"


def parse_order(value, name: str, allow_auto: bool = True):
    """An SH order property: an int >= 1 (or its string) or ``'auto'`` (-> None)."""
    if isinstance(value, str):
        v = value.strip().lower()
        if allow_auto and v == AUTO:
            return None
        if re.fullmatch(r"[+]?\d+", v):
            value = int(v)
        else:
            raise PropertyError(
                f"shprt: property '{name}' must be an integer SH order >= 1"
                + (" or 'auto'" if allow_auto else "") + f", got {value!r}")
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise PropertyError(
                f"shprt: property '{name}' must be an integer SH order >= 1"
                + (" or 'auto'" if allow_auto else "") + f", got {value!r}")
    value = int(value)
    limit = min(MAX_ORDER, PRT_MAX_ORDER)
    if value < 1 or value > limit:
        raise PropertyError(f"shprt: property '{name}' must be an SH order in [1, {limit}] "
                            f"(order n = bands l = 0..n-1; orders above {limit} are refused: "
                            f"their kernels take minutes to compile), got {value}")
    return value


def parse_overrides(value, name: str) -> dict:
    """``"teapot:11, dragon:5"`` -> ``{'teapot': 11, 'dragon': 5}`` (``auto`` -> None)."""
    if value is None:
        return {}
    if not isinstance(value, str):
        raise PropertyError(f"shprt: property '{name}' must be a string 'shape_id:order, ...', "
                            f"got {value!r}")
    out = {}
    for item in value.replace(";", ",").split(","):
        item = item.strip()
        if not item:
            continue
        if ":" not in item:
            raise PropertyError(f"shprt: property '{name}': entry {item!r} is not of the form "
                                "'shape_id:order' (e.g. 'teapot:11, dragon:5')")
        sid, order = item.rsplit(":", 1)
        sid = sid.strip()
        if not sid:
            raise PropertyError(f"shprt: property '{name}': entry {item!r} has an empty shape id")
        if sid in out:
            raise PropertyError(f"shprt: property '{name}': shape id {sid!r} is given twice")
        out[sid] = parse_order(order, f"{name}[{sid}]")
    return out


def parse_tolerance(value, name: str = "tolerance") -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise PropertyError(f"shprt: property '{name}' must be a number in (0, 1), got {value!r}")
    if not (0.0 < v < 1.0):
        raise PropertyError(f"shprt: property '{name}' must be in (0, 1) (the energy fraction "
                            f"an 'auto' order may miss), got {v}")
    return v


def parse_grid_t(value, name: str = "grid_t"):
    """``'exact'`` -> None, else an int grid parameter >= 1 (approximate variant)."""
    if isinstance(value, str):
        v = value.strip().lower()
        if v == "exact":
            return None
        if re.fullmatch(r"[+]?\d+", v):
            value = int(v)
        else:
            raise PropertyError(f"shprt: property '{name}' must be 'exact' or an integer grid "
                                f"parameter t >= 1, got {value!r}")
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise PropertyError(f"shprt: property '{name}' must be 'exact' or an integer grid "
                            f"parameter t >= 1, got {value!r}")
    if not (1 <= int(value) <= 4096):
        raise PropertyError(f"shprt: property '{name}' must be in [1, 4096], got {value}")
    return int(value)


def parse_choice(value, name: str, choices):
    v = str(value).strip().lower()
    if v not in choices:
        raise PropertyError(f"shprt: property '{name}' must be one of {', '.join(choices)}; "
                            f"got {value!r}")
    return v


def parse_positive_int(value, name: str, lo: int = 1, hi: int = 1 << 30) -> int:
    if isinstance(value, str) and re.fullmatch(r"\s*[+]?\d+\s*", value):
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= int(value) <= hi:
        raise PropertyError(f"shprt: property '{name}' must be an integer in [{lo}, {hi}], "
                            f"got {value!r}")
    return int(value)


def parse_id_list(value, name: str):
    """``"all"`` -> True, ``""`` -> empty set, else the set of shape ids."""
    if value is None:
        return set()
    if not isinstance(value, str):
        raise PropertyError(f"shprt: property '{name}' must be a string of shape ids or 'all', "
                            f"got {value!r}")
    v = value.strip()
    if v.lower() == "all":
        return True
    return {s.strip() for s in v.replace(";", ",").split(",") if s.strip()}


def parse_lobe_sampling(value, name: str):
    """``lobe_sampling``: ``"auto"``, ``"never"``, ``"all"`` or shape ids (a set)."""
    if value is None:
        return "auto"
    if not isinstance(value, str):
        raise PropertyError(f"shprt: property '{name}' must be 'auto', 'never', 'all' or shape ids, got {value!r}")
    v = value.strip().lower()
    if v in ("auto", "never", "all"):
        return v
    ids = parse_id_list(value, name)
    return ids if ids else "never"


def parse_area_lights(value, name: str):
    """``area_lights``: ``"exact"``, ``"auto"``, ``"sh"`` or area-light ids (a frozenset:
    those lights through SH, every other area light exact); ``""`` is ``"exact"``.
    Whether each id names an area light is checked against the scene
    (:func:`mi_shprod.prt.plan.area_lights.decide`)."""
    if value is None:
        return "exact"
    if not isinstance(value, str):
        raise PropertyError(f"shprt: property '{name}' must be 'exact', 'auto', 'sh' or area-light ids "
                            f"(comma separated), got {value!r}")
    v = value.strip().lower()
    if v in ("exact", "auto", "sh"):
        return v
    ids = parse_id_list(value, name)
    if ids is True:
        raise PropertyError(f"shprt: property '{name}' must be 'exact', 'auto', 'sh' or area-light ids "
                            f"(comma separated), got {value!r} (for every area light through SH: 'sh')")
    return frozenset(ids) if ids else "exact"


SAMPLE_FACTOR = 10     # auto samples a lobe whose SH at max_order misses over SAMPLE_FACTOR x tolerance


def lobe_path(mode, kind: str, sid: str, auto: bool, captured: float, tolerance: float, max_order: int):
    """Whether a shape's lobe is shaded by BSDF sampling instead of SH
    (:mod:`mi_shprod.prt.shading.sampled`), and why: ``(sampled, reason)``.

    ``mode`` (the ``lobe_sampling`` property): ``"auto"`` samples a projected
    (non-diffuse) auto-order lobe whose SH at ``max_order`` captures less than
    ``1 − SAMPLE_FACTOR · tolerance`` of its energy (a near-mirror lobe: at
    tolerance 0.01 and max_order 12, GGX α below ~0.19; measured, SH stops being
    the cheaper path for a given image error between α 0.1 and 0.2,
    docs/bench/lobe_sampling.md); ``"all"`` every projected lobe; a set of ids those
    shapes' projected lobes; ``"never"`` none. Diffuse lobes are never sampled."""
    if kind != "projected" or mode == "never":
        return False, ""
    if mode == "all" or (isinstance(mode, set) and sid in mode):
        return True, "lobe_sampling names it"
    bound = 1.0 - SAMPLE_FACTOR * tolerance
    if mode == "auto" and auto and captured < bound:
        return True, (f"at max_order={max_order} SH captures {100 * captured:.1f}% of the lobe's energy, "
                      f"less than 1 - {SAMPLE_FACTOR} x tolerance = {100 * bound:.1f}%")
    return False, ""


# ---------------------------------------------------------------------------
# the orders of a frame: overrides, auto, caps

SHAPE, GLOBAL, AUTO_SOURCE = "shape", "global", "auto"


def requested(overrides: dict, global_order, sid: str):
    """The order asked for one shape's component and where it comes from:
    ``(order or None for auto, source)``, ``source`` one of ``'shape'`` (a
    per-shape override such as ``visibility_orders = "teapot:7"``, which may itself
    say ``auto``), ``'global'`` (the global property) or ``'auto'``.

    The one lookup of the per-shape override tables (``brdf_orders``,
    ``visibility_orders``, ``oof_orders``): an override wins over the global
    property; orders with source ``'auto'`` or ``'global'`` may be lowered by the
    exact caps of :func:`orders_for`, per-shape ones are kept as given."""
    if sid and sid in overrides:
        order = overrides[sid]
        return order, (SHAPE if order is not None else AUTO_SOURCE)
    return global_order, (GLOBAL if global_order is not None else AUTO_SOURCE)


@dataclass(frozen=True)
class Request:
    """One component's order as chosen (explicit, or ``auto``'s result) and whether
    the exact caps may lower it (``auto`` and global-property orders)."""
    order: int
    cappable: bool


@dataclass(frozen=True)
class ShapeRequest:
    """A shape's requested orders: ``visibility`` (None where V ≡ 1), ``brdf``, and
    ``extra`` = Σ (n_j − 1) over the further inputs that may multiply its product
    (other dynamic shapes' fields, the static-shadow lattice): each raises the caps."""
    visibility: Request | None
    brdf: Request
    extra: int = 0


@dataclass(frozen=True)
class ShapeOrders:
    """A shape's orders this frame: ``n_V`` (1 where V ≡ 1), ``n_rho``, and whether
    each was lowered by a cap."""
    n_V: int
    n_rho: int
    vis_capped: bool = False
    brdf_capped: bool = False


@dataclass(frozen=True)
class FrameOrders:
    """The orders a frame integrates with: ``n_L`` (and whether it was capped) and
    :class:`ShapeOrders` per shape, in the order of the requests."""
    n_L: int
    light_capped: bool
    shapes: tuple


def orders_for(light: Request, shapes) -> FrameOrders:
    r"""The frame's orders from the requested ones, with every exact cap applied once.

    ∫ L V ρ Π_j F_j dΩ = ⟨L·ρ·Π_j F_j, V⟩, and a product of functions of orders
    n_1..n_k has order Σ n_i − k + 1, so bands of V at or above
    n_L + n_ρ − 1 + extra integrate to zero against the other factors (``extra`` =
    Σ_j (n_j − 1)): capping there is exact, not an approximation. In this order:

    1. n_V ← min(n_V, n_L + n_ρ − 1 + extra)            (cappable visibility)
    2. n_ρ ← min(n_ρ, n_L + n_V − 1 + extra)            (cappable BRDF; n_V after 1.)
    3. n_L ← min(n_L, max over shapes of n_V + n_ρ − 1 + extra)  (cappable lighting)

    ``light``: the lighting's :class:`Request` (cappable when ``light_order`` is
    ``auto`` and the lighting is not constant); ``shapes``: :class:`ShapeRequest`
    per shape. Caps apply to ``auto`` and global-property orders only: raising the
    global ``visibility_order`` for one glossy object does not make a diffuse
    ground pay for bands it cannot use, while a per-shape override is kept as given.
    """
    n_L = int(light.order)
    out = []
    for s in shapes:
        n_rho = int(s.brdf.order)
        n_V, v_cap = 1, False
        if s.visibility is not None:
            n_V = int(s.visibility.order)
            cap = n_L + n_rho - 1 + s.extra
            if s.visibility.cappable and n_V > cap:
                n_V, v_cap = cap, True
        b_cap = False
        cap = n_L + n_V - 1 + s.extra
        if s.brdf.cappable and n_rho > cap:
            n_rho, b_cap = cap, True
        out.append(ShapeOrders(n_V, n_rho, v_cap, b_cap))
    l_cap = False
    if light.cappable and out:
        cap = max(o.n_V + o.n_rho - 1 + s.extra for o, s in zip(out, shapes))
        if n_L > cap:
            n_L, l_cap = cap, True
    return FrameOrders(n_L, l_cap, tuple(out))
