r"""Validation of ``shprt`` against Mitsuba's path tracer: scenes, references, masks,
metrics, PRT renders and pictures.

``from mi_shprod import validation as V`` gives every public name below; the
modules hold one idea each:

| module | holds |
|---|---|
| :mod:`.scenes` | :data:`SCENES`, :func:`scenes_dir` (``$MI_SHPROD_SCENES``, else the repository's ``scenes/``), :func:`load_scene`, per-scene ``shprt`` properties, :func:`scene_key` |
| :mod:`.reference` | path-traced references over several seeds: :class:`Estimate`, :class:`Reference`, :func:`reference` (cached on disk) |
| :mod:`.metrics` | :class:`ShapeMap` / :func:`shape_map` (which pixels are compared), :func:`compare` (the one relative MSE and PSNR: linear, peak = the reference's max over the mask), :func:`format_metrics`, :func:`luminance` |
| :mod:`.prt_renders` | ``shprt`` renders: :func:`render_prt`, :func:`prt_estimate`, :func:`product_work`, :func:`contact_pixels`, :func:`orders_of` |
| :mod:`.figures` | :func:`display`, :func:`difference_rgba`, :func:`write_difference`, :func:`side_by_side`, :func:`comparison_grid` |
| :mod:`.report` | :func:`side_by_side_report`: the README picture and its numbers (``python -m mi_shprod validate``) |

Nothing here imports the command line (:mod:`mi_shprod.cli` imports this package).
"""
from .scenes import (ROOT, SCENES, SCENES_ENV, ScenesNotFound, load_scene, prt_integrator,  # noqa: F401
                     prt_properties, scene_file, scene_key, scenes_dir, xml_defaults)
from .metrics import (LUMA, ShapeMap, as_image, compare, format_metrics, luminance, mask3,  # noqa: F401
                      shape_map)
from .reference import DEFAULT_SEEDS, Estimate, Reference, reference, seed_list, split_spp  # noqa: F401
from .prt_renders import contact_pixels, orders_of, product_work, prt_estimate, render_prt  # noqa: F401
from .figures import (comparison_grid, difference_rgba, display, side_by_side, srgb,  # noqa: F401
                      write_difference)
from .report import side_by_side_report  # noqa: F401

__all__ = ["ROOT", "SCENES", "SCENES_ENV", "ScenesNotFound", "load_scene", "prt_integrator",
           "prt_properties", "scene_file", "scene_key", "scenes_dir", "xml_defaults",
           "LUMA", "ShapeMap", "as_image", "compare", "format_metrics", "luminance", "mask3", "shape_map",
           "DEFAULT_SEEDS", "Estimate", "Reference", "reference", "seed_list", "split_spp",
           "contact_pixels", "orders_of", "product_work", "prt_estimate", "render_prt",
           "comparison_grid", "difference_rgba", "display", "side_by_side", "srgb", "write_difference",
           "side_by_side_report"]
