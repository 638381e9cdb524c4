"""Glossy lobes from elevation tables (mi_shprod.prt.transfer.lobe_table) against the
per-point projection of bsdf.eval (the independent reference: the same rule, no table,
no rotation), which BSDFs qualify, and the render with and without tables."""
import math
import os

import numpy as np
import pytest

import mi_shprod  # noqa: F401
import drjit as dr
import mitsuba as mi

from mi_shprod.prt.transfer import brdf as B
from mi_shprod.prt.transfer import lobe_table as LT

pytestmark = pytest.mark.usefixtures("mi_variant")
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _frames_and_views(N, seed=0):
    rng = np.random.default_rng(seed)
    n = rng.normal(size=(N, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    a = np.cross(n, rng.normal(size=(N, 3)))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    z = rng.uniform(0.02, 1.0, N)                 # views above the horizon, grazing included
    p = rng.uniform(0, 2 * math.pi, N)
    wi = np.stack([np.sqrt(1 - z * z) * np.cos(p), np.sqrt(1 - z * z) * np.sin(p), z], -1)
    return n, a, wi


def _si(n, s, wi):
    N = n.shape[0]
    si = dr.zeros(mi.SurfaceInteraction3f, N)
    nn = mi.Vector3f(*(n[:, j] for j in range(3)))
    ss = mi.Vector3f(*(s[:, j] for j in range(3)))
    si.sh_frame = mi.Frame3f(ss, dr.cross(nn, ss), nn)
    si.n = mi.Normal3f(nn)
    si.wi = mi.Vector3f(*(wi[:, j] for j in range(3)))
    si.uv = mi.Point2f(0.5, 0.5)
    si.t = mi.Float(1.0)
    return si


@pytest.mark.parametrize("bsdf", [{"type": "roughconductor", "material": "Au", "alpha": 0.2},
                                  {"type": "roughplastic", "alpha": 0.3,
                                   "diffuse_reflectance": {"type": "rgb", "value": [0.6, 0.3, 0.2]}}],
                         ids=["roughconductor", "roughplastic"])
def test_table_lobe_matches_the_per_point_projection(bsdf):
    b = mi.load_dict(bsdf)
    info = B.classify(b, "x")
    assert LT.eligible(b, info) == (True, "")
    n_rho, kappa, tol = 8, B.kappa_for_width(B.lobe_width(b)), 0.01
    t = LT.build(b, n_rho, 1.0, kappa, tol)
    assert t.error <= tol and t.rows >= LT.START_ROWS
    N = 256
    n, s, wi = _frames_and_views(N)
    si = _si(n, s, wi)
    got = LT.lobe(t, si, n_rho)
    ref = B.project_lobe(si, n_rho, kappa=kappa, bsdf=b)
    for c in range(len(ref)):
        g = np.array([np.asarray(v) for v in got[c]])         # [n², N]
        r = np.array([np.asarray(v) for v in ref[c]])
        scale = np.sqrt((r ** 2).sum(0)).max()
        err = np.sqrt(((g - r) ** 2).sum(0)) / scale
        # the bound is measured at the table's midpoints; lanes between rows stay within it
        # (x2 for lanes past the last row, at 89.5-90 deg, and float32 rotation)
        assert err.max() <= 2 * tol, (c, err.max())
    # a view below the horizon reflects nothing (one-sided)
    below = _si(n[:4], s[:4], wi[:4] * np.array([1, 1, -1]))
    assert all(float(np.abs(np.asarray(v)).max()) == 0 for v in LT.lobe(t, below, n_rho)[0])


def test_only_isotropic_one_sided_uniform_bsdfs_get_tables():
    cases = {
        "anisotropic": {"type": "roughconductor", "distribution": "ggx", "alpha_u": 0.1, "alpha_v": 0.4},
        "two-sided": {"type": "twosided", "bsdf": {"type": "roughconductor", "alpha": 0.2}},
        "spatially varying (a texture)": {"type": "roughplastic", "diffuse_reflectance": {"type": "checkerboard"}},
    }
    for why, d in cases.items():
        b = mi.load_dict(d)
        ok, got = LT.eligible(b, B.classify(b, "x"))
        assert not ok and got == why, (why, got)


def test_rows_double_until_the_midpoint_error_is_within_the_bound():
    b = mi.load_dict({"type": "roughconductor", "alpha": 0.1})
    kappa = B.kappa_for_width(B.lobe_width(b))
    loose = LT.build(b, 10, 1.0, kappa, 0.2)
    tight = LT.build(b, 10, 1.0, kappa, 0.005)
    assert loose.error <= 0.2 and tight.error <= 0.005
    assert tight.rows > loose.rows and (tight.rows - 1) % (loose.rows - 1) == 0   # doubled, same nodes kept
    # the next coarser table (every other row) would not have met the tight bound: its
    # midpoints are the odd rows, which its interpolation misses by more than 0.5 %
    assert tight.rows > LT.START_ROWS
    r = tight.coeffs.astype(np.float64)
    lerp = 0.5 * (r[..., 0:-2:2] + r[..., 2::2])
    scale = np.sqrt((r[..., 0::2] ** 2).sum(1)).max()
    assert np.sqrt(((lerp - r[..., 1::2]) ** 2).sum(1)).max() / scale > 0.005


def test_render_with_tables_matches_the_projection():
    scene = mi.load_file(os.path.join(ROOT, "scenes", "scene_b_glossy.xml"), optimize=False, resx=48, resy=36)
    imgs = {}
    for tab in (False, True):
        integ = mi.load_dict({"type": "shprt", "max_depth": 2, "cache": False, "progress": False,
                              "brdf_tables": tab})
        imgs[tab] = np.asarray(mi.render(scene, integrator=integ, spp=4, seed=2))
        teapot = next(e for e in integ.plan.shapes if e.name == "teapot")
        assert (teapot.brdf_record.table is not None) == tab
        assert ("elevation table" in integ.summary()) == tab
    d = imgs[True] - imgs[False]
    assert float((d ** 2).sum() / (imgs[False] ** 2).sum()) < 1e-5
