"""Small helpers shared by the notebooks in this folder (not part of the package).

* :func:`fast_mode` -- True when ``MI_SHPROD_NB_FAST=1`` (the test suite runs the
  notebooks at small sizes this way).
* :func:`rel_l2` -- relative L2 error of SH coefficient vectors.
* :func:`sphere_image` / :func:`show_sphere` -- equirectangular pictures of SH
  functions (θ vertical from the north pole at the top, φ horizontal from 0 at
  the left to 2π at the right; grayscale for functions, a blue--red diverging
  map centred at 0 for differences).
* :func:`show_figure` / :func:`show_png` -- put a matplotlib figure, or a PNG a
  benchmark wrote, into the notebook as a compact image (palette PNG for plots,
  JPEG for pictures), so the saved notebooks stay small.
* :func:`read_csv` -- a benchmark CSV as rows of dicts (numbers as floats);
  :func:`relight_grid` -- frames at several rotations over their differences from
  references (``04_relighting``).
* :func:`cap`, :func:`latlong_box`, :func:`visibility_sh` -- binary
  "visibility-like" functions (1 = visible, 0 = blocked by spherical caps or
  lat-long boxes) projected to SH with a fine Gauss--Legendre SphGrid.

Conventions are the package's (:mod:`mi_shprod.sh`): θ from +z, φ from +x
toward +y, real orthonormal SH, flat index ``l*l + l + m``.
"""
from __future__ import annotations

import math
import os

import numpy as np

import mi_shprod  # noqa: F401  (selects libLLVM before drjit is imported anywhere)
from mi_shprod import SphGrid, eval_sh
from mi_shprod.sh import order_of

FUNC_CMAP = "gray"
DIFF_CMAP = "RdBu_r"   # blue = negative, red = positive


def fast_mode() -> bool:
    """True when the environment variable ``MI_SHPROD_NB_FAST`` is set to 1/true/yes."""
    return os.environ.get("MI_SHPROD_NB_FAST", "").strip().lower() in ("1", "true", "yes", "on")


def rel_l2(approx, ref):
    """Per-row relative L2 error ``|a - r| / |r|`` of coefficient arrays ``[..., n²]``.

    When the orders differ, the shorter vector is zero-padded.
    """
    a, r = np.asarray(approx, float), np.asarray(ref, float)
    q = max(a.shape[-1], r.shape[-1])
    a = np.concatenate([a, np.zeros(a.shape[:-1] + (q - a.shape[-1],))], -1)
    r = np.concatenate([r, np.zeros(r.shape[:-1] + (q - r.shape[-1],))], -1)
    return np.linalg.norm(a - r, axis=-1) / np.linalg.norm(r, axis=-1)


# ----------------------------------------------------------------------------- pictures

def image_directions(height: int) -> np.ndarray:
    """Unit directions at the pixel centres of an equirectangular image [H, 2H, 3]."""
    theta = (np.arange(height) + 0.5) * math.pi / height
    phi = (np.arange(2 * height) + 0.5) * 2 * math.pi / (2 * height)
    st = np.sin(theta)[:, None]
    return np.stack([st * np.cos(phi)[None], st * np.sin(phi)[None],
                     np.broadcast_to(np.cos(theta)[:, None], (height, 2 * height))], -1)


def sphere_image(coeffs, height: int = 96) -> np.ndarray:
    """Values ``F(θ, φ) = Σ f_i y_i`` of SH coefficients ``[n²]`` on an
    equirectangular image ``[height, 2*height]`` (row 0 = north pole)."""
    coeffs = np.asarray(coeffs, float)
    n = order_of(coeffs.shape[-1], "coeffs")
    return eval_sh(n, image_directions(height)) @ coeffs


def show_sphere(ax, img, title=None, diff=False, vmax=None, vmin=None, colorbar=True):
    """Draw an equirectangular image on ``ax``.

    Functions (``diff=False``) use a grayscale map (range ``[vmin, vmax]``, the
    image's own range by default); differences use a blue--red map with the
    symmetric range ``[-vmax, vmax]`` centred at 0 (``vmax`` defaults to the
    image's largest magnitude).
    """
    img = np.asarray(img)
    if diff:
        vmax = float(np.max(np.abs(img))) if vmax is None else float(vmax)
        vmax = vmax if vmax > 0 else 1.0
        vmin, cmap = -vmax, DIFF_CMAP
    else:
        vmin = float(img.min()) if vmin is None else vmin
        vmax = float(img.max()) if vmax is None else vmax
        cmap = FUNC_CMAP
    im = ax.imshow(img, cmap=cmap, vmin=vmin, vmax=vmax, extent=(0, 360, 180, 0),
                   interpolation="bilinear", aspect="equal")
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=9)
    if colorbar:
        cb = ax.figure.colorbar(im, ax=ax, orientation="horizontal", fraction=0.08, pad=0.04)
        cb.ax.tick_params(labelsize=7)
        from matplotlib.ticker import MaxNLocator
        cb.locator = MaxNLocator(3)
        cb.update_ticks()
    return im


# ----------------------------------------------------------------------------- compact inline images

def _quantized_png(im, colors: int) -> bytes:
    # an octree palette without dithering keeps plots sharp and compresses them ~4x
    import io
    from PIL import Image as PILImage
    buf = io.BytesIO()
    im.convert("RGB").quantize(colors=colors, method=PILImage.Quantize.FASTOCTREE,
                               dither=PILImage.Dither.NONE).save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def _show(data: bytes, fmt: str):
    from IPython.display import Image, display
    display(Image(data=data, format=fmt))


def show_figure(fig, fmt: str = "png", dpi: float | None = None, quality: int = 80, colors: int = 32):
    """Show ``fig`` as one inline image and close it: ``fmt="png"`` (plots; a
    ``colors``-colour palette PNG) or ``"jpeg"`` (rendered images and sphere maps;
    JPEG ``quality``). ``dpi``: the figure's own by default."""
    import io
    import matplotlib.pyplot as plt
    from PIL import Image as PILImage
    buf = io.BytesIO()
    if fmt == "jpeg":
        fig.savefig(buf, format="jpeg", dpi=dpi, bbox_inches="tight", pil_kwargs={"quality": quality})
        data = buf.getvalue()
    else:
        fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
        data = _quantized_png(PILImage.open(io.BytesIO(buf.getvalue())), colors)
    plt.close(fig)
    _show(data, fmt)


def show_png(path, max_width: int = 800, colors: int = 32):
    """Show a PNG file (e.g. a benchmark's plot) inline, scaled down to at most
    ``max_width`` pixels and stored as a ``colors``-colour palette PNG."""
    from PIL import Image as PILImage
    im = PILImage.open(path)
    if im.width > max_width:
        im = im.resize((max_width, round(im.height * max_width / im.width)), PILImage.LANCZOS)
    _show(_quantized_png(im, colors), "png")


# ----------------------------------------------------------------------------- visibility-like inputs

def _dirs(theta, phi):
    st = np.sin(theta)
    return np.stack([st * np.cos(phi), st * np.sin(phi), np.cos(theta)], -1)


def cap(dirs, theta_deg: float, phi_deg: float, radius_deg: float) -> np.ndarray:
    """Boolean mask: directions within ``radius_deg`` of the cap centre (θ, φ in degrees)."""
    c = _dirs(math.radians(theta_deg), math.radians(phi_deg))
    return dirs @ c >= math.cos(math.radians(radius_deg))


def latlong_box(dirs, theta_deg, phi_deg) -> np.ndarray:
    """Boolean mask of a lat-long box: θ in ``theta_deg = (lo, hi)``, φ in ``phi_deg = (lo, hi)``
    (degrees; φ wraps around 360)."""
    th = np.degrees(np.arccos(np.clip(dirs[..., 2], -1, 1)))
    ph = np.degrees(np.arctan2(dirs[..., 1], dirs[..., 0])) % 360.0
    lo, hi = phi_deg[0] % 360.0, phi_deg[1] % 360.0
    in_phi = (ph >= lo) & (ph <= hi) if lo <= hi else (ph >= lo) | (ph <= hi)
    return (th >= theta_deg[0]) & (th <= theta_deg[1]) & in_phi


def visibility_sh(blocked, n: int, t: int = 1024) -> np.ndarray:
    """Order-``n`` SH coefficients of ``V = 1 - blocked(dirs)``.

    ``blocked`` maps grid directions ``[N_theta, N_phi, 3]`` to a boolean mask.
    The 0/1 values are sampled on ``SphGrid(t)`` (Gauss--Legendre in θ, uniform in
    φ) and analysed with its quadrature (:meth:`SphGrid.inverse`). For a
    discontinuous function this is not exact (the error falls roughly like 1/t
    and is a few 1e-3 per coefficient at t = 1024), but it is far finer than an
    order-n truncation resolves.
    """
    g = SphGrid(t)
    V = 1.0 - np.asarray(blocked(g.directions()), dtype=float)
    return g.inverse(V, n)


# ----------------------------------------------------------------------------- relighting (04_relighting)

def read_csv(path) -> list:
    """Rows of a benchmark CSV as dicts; numbers become floats, empty cells None."""
    import csv

    def conv(v):
        if v is None or v == "":
            return None
        try:
            return float(v)
        except ValueError:
            return v
    with open(path, newline="") as fh:
        return [{k: conv(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def relight_grid(columns: dict, rows: list, mask=None, vmax: float = 0.1, dpi: float = 72,
                 panel_in: float = 2.2, suptitle=None):
    """One column per rotation, one row per image kind, the last row(s) signed differences.

    ``columns``: ``{column title: {row label: image or estimate}}``; ``rows``: the row
    labels to draw, in order. A row label ``"a − b"`` draws
    :func:`mi_shprod.validation.difference_rgba` of images ``a`` and ``b`` (luminance,
    divided by ``b``'s mean luminance over ``mask``, ``RdBu_r`` clipped at ``±vmax``);
    any other label draws that image (:func:`mi_shprod.validation.display`, sRGB).
    ``columns[title]['notes']`` (optional) maps a row label to a subtitle. Returns the figure."""
    import matplotlib.pyplot as plt
    from mi_shprod import validation as V
    titles = list(columns)
    first = next(iter(columns[titles[0]][r] for r in rows if " − " not in r))
    H, W = V.as_image(first).shape[:2]
    ph = panel_in * H / W
    fig, axs = plt.subplots(len(rows), len(titles), figsize=(panel_in * len(titles), (ph + 0.32) * len(rows) + 0.5),
                            dpi=dpi, squeeze=False)
    for j, t in enumerate(titles):
        col = columns[t]
        notes = col.get("notes", {})
        for i, r in enumerate(rows):
            ax = axs[i, j]
            if " − " in r:
                a, b = r.split(" − ")
                im, _ = V.difference_rgba(col[a], col[b], mask, vmax, relative=True)
            else:
                im = V.display(col[r])
            ax.imshow(im, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{t}: {r}" + (f"\n{notes[r]}" if r in notes else ""), fontsize=7)
    if suptitle:
        fig.suptitle(suptitle, fontsize=9)
    fig.tight_layout()
    return fig
