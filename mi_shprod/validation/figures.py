r"""Pictures of a comparison: display values, signed differences, side-by-side figures.

* :func:`srgb` / :func:`display`: linear RGB to sRGB display values in [0, 1].
* :func:`difference_rgba` / :func:`write_difference`: the signed difference of
  luminance ``img − ref``, ``RdBu_r`` centred at 0 (red where the image is
  brighter, blue where darker), optionally divided by the reference's mean
  luminance over the mask; pixels outside the mask are grey.
* :func:`side_by_side`: PRT | reference | difference (the README picture, drawn
  by :func:`mi_shprod.validation.report.side_by_side_report`).
* :func:`comparison_grid`: several images (e.g. PRT at several orders) over their
  differences from one reference, with the reference in the last column.

Images may be arrays [H, W, C] or estimates (their mean is drawn). Every function
that makes a figure takes ``dpi`` and returns the matplotlib figure (saved to
``path`` when one is given).
"""
from __future__ import annotations

import os

import numpy as np

from .metrics import as_image, luminance

GREY = (0.82, 0.82, 0.82, 1.0)
DIFF_CMAP = "RdBu_r"


def srgb(img) -> np.ndarray:
    """Linear RGB -> sRGB-encoded display values in [0, 1] (clipped)."""
    x = np.clip(np.asarray(img, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def display(img, exposure: float = 1.0) -> np.ndarray:
    """Linear RGB image or estimate -> sRGB display values in [0, 1]."""
    return srgb(as_image(img)[..., :3] * exposure)


def difference_rgba(img, ref, mask=None, vmax: float | None = None, relative: bool = False):
    """Signed difference of luminance ``img − ref`` as an RGBA image (``RdBu_r``,
    centred at 0, range ``[-vmax, vmax]``; default ``vmax`` = the largest |difference|
    over the mask); pixels outside ``mask`` are grey. ``relative``: divide by the
    reference's mean luminance over the mask. Returns ``(rgba [H, W, 4], vmax)``."""
    import matplotlib
    r = as_image(ref)
    d = luminance(img) - luminance(r)
    m = np.ones(d.shape, bool) if mask is None else np.asarray(mask, bool)
    if relative:
        d = d / max(float(np.mean(luminance(r)[m])), 1e-30)
    if vmax is None:
        vmax = float(np.max(np.abs(d[m]))) if m.any() else 1.0
    vmax = vmax if vmax > 0 else 1.0
    cmap = matplotlib.colormaps[DIFF_CMAP]
    rgba = cmap(np.clip(0.5 + 0.5 * d / vmax, 0.0, 1.0))
    rgba[~m] = GREY
    return rgba, vmax


def _save(fig, path, **kw):
    if path:
        os.makedirs(os.path.dirname(os.path.abspath(path)) or ".", exist_ok=True)
        fig.savefig(path, bbox_inches="tight", **kw)


def _image_panel(ax, im, title):
    ax.imshow(im, interpolation="nearest")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title, fontsize=8)


def _colorbar(fig, ax, vmax, label=None, cax=None):
    import matplotlib
    sm = matplotlib.cm.ScalarMappable(norm=matplotlib.colors.Normalize(-vmax, vmax),
                                      cmap=matplotlib.colormaps[DIFF_CMAP])
    if cax is not None:
        cb = fig.colorbar(sm, cax=cax, orientation="horizontal")
    else:
        cb = fig.colorbar(sm, ax=ax, orientation="horizontal", fraction=0.06, pad=0.03)
    cb.set_ticks(np.linspace(-vmax, vmax, 5))          # few ticks: labels that do not overlap
    cb.ax.tick_params(labelsize=7)
    if label:
        cb.set_label(label, fontsize=7)
    return cb


def _diff_panel(ax, fig, rgba, vmax, title):
    _image_panel(ax, rgba, title)
    _colorbar(fig, ax, vmax)


def write_difference(path: str, img, ref, mask=None, vmax=None, relative=False, colorbar=True,
                     title=None, dpi=100):
    """Write the signed difference image (see :func:`difference_rgba`) as a PNG, with a
    colour bar when ``colorbar``. Returns ``vmax``."""
    import matplotlib.pyplot as plt
    rgba, vmax = difference_rgba(img, ref, mask, vmax, relative)
    os.makedirs(os.path.dirname(os.path.abspath(path)) or ".", exist_ok=True)
    if not colorbar:
        plt.imsave(path, rgba)
        return vmax
    H, W = rgba.shape[:2]
    fig, ax = plt.subplots(figsize=(max(3.0, W / 64), max(2.6, H / 64 + 0.6)), dpi=dpi)
    _diff_panel(ax, fig, rgba, vmax, title or ("relative difference" if relative else "difference"))
    _save(fig, path)
    plt.close(fig)
    return vmax


def side_by_side(path: str | None, prt, ref, mask=None, labels=("PRT (shprt)", "reference (path)"),
                 vmax=None, relative=True, exposure=1.0, suptitle=None, dpi=100):
    """Figure PRT | reference | signed difference (``RdBu_r``); saved to ``path`` when
    given. Returns the matplotlib figure."""
    import matplotlib.pyplot as plt
    r = as_image(ref)
    H, W = r.shape[:2]
    fig, axs = plt.subplots(1, 3, figsize=(3 * max(2.5, W / 80) + 0.4, max(2.2, H / 80) + 1.0), dpi=dpi)
    for ax, im, lab in zip(axs[:2], (prt, r), labels):
        _image_panel(ax, display(im, exposure), lab)
    rgba, vmax = difference_rgba(prt, ref, mask, vmax, relative)
    _diff_panel(axs[2], fig, rgba, vmax,
                "PRT − reference" + (" (÷ mean luminance)" if relative else "") + ", luminance")
    if suptitle:
        fig.suptitle(suptitle, fontsize=9)
    fig.tight_layout()
    _save(fig, path)
    return fig


def comparison_grid(images: dict, ref, mask=None, vmax=0.1, relative=True, notes: dict | None = None,
                    ref_label="reference (path)", exposure=1.0, suptitle=None, path=None, dpi=80,
                    panel_in: float = 2.0):
    """Images over their signed differences from ``ref``.

    ``images``: ``{label: image or estimate}``, one column each: the image (sRGB) on
    top, ``image − reference`` in luminance below (:func:`difference_rgba` with
    ``vmax``, ``relative`` and ``mask``: outside it grey), titled with ``notes[label]``
    when given. The last column holds the reference and the colour bar. Panels are
    ``panel_in`` inches wide. Returns the figure (saved to ``path`` when given)."""
    import matplotlib.pyplot as plt
    r = as_image(ref)
    H, W = r.shape[:2]
    nc = len(images) + 1
    ph = panel_in * H / W
    fig, axs = plt.subplots(2, nc, figsize=(panel_in * nc, 2 * ph + 0.9), dpi=dpi, squeeze=False)
    notes = notes or {}
    for j, (label, im) in enumerate(images.items()):
        _image_panel(axs[0, j], display(im, exposure), str(label))
        rgba, _ = difference_rgba(im, ref, mask, vmax, relative)
        _image_panel(axs[1, j], rgba, notes.get(label, "− reference"))
    _image_panel(axs[0, -1], display(r, exposure), ref_label)
    axs[1, -1].axis("off")
    what = "(image − reference)\n/ mean luminance" if relative else "image − reference\n(luminance)"
    _colorbar(fig, None, vmax, what, cax=axs[1, -1].inset_axes([0.08, 0.55, 0.84, 0.12]))
    if suptitle:
        fig.suptitle(suptitle, fontsize=9)
    fig.tight_layout()
    _save(fig, path)
    return fig
