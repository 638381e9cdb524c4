"""BRDF projection (mi_shprod.brdf): closed-form diffuse lobe, projected BSDFs, classification."""
import math

import numpy as np
import pytest

import mi_shprod  # noqa: F401  (before drjit/mitsuba)
import drjit as dr
import mitsuba as mi

from mi_shprod.prt.transfer import brdf as B
from mi_shprod.prt.common import spectra as O


pytestmark = pytest.mark.usefixtures("mi_variant")


def _random_frames(N, seed=0):
    rng = np.random.default_rng(seed)
    n = rng.normal(size=(N, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    wi = rng.normal(size=(N, 3))
    wi /= np.linalg.norm(wi, axis=1, keepdims=True)
    wi *= np.sign((wi * n).sum(1))[:, None]
    si = dr.zeros(mi.SurfaceInteraction3f, N)
    si.n = mi.Normal3f(n.T)
    si.sh_frame = mi.Frame3f(mi.Vector3f(n.T))
    si.wi = si.to_local(mi.Vector3f(wi.T))
    si.uv = mi.Point2f(0.5, 0.5)
    return si, n


def _np(soa, N):
    return np.stack([np.broadcast_to(np.asarray(v, dtype=np.float64).reshape(-1), (N,)) for v in soa], -1)


def test_clamped_cosine_coefficients():
    c = O.clamped_cosine_zonal(7)
    assert c[0] == pytest.approx(math.sqrt(math.pi) / 2, rel=1e-13)
    assert c[1] == pytest.approx(math.sqrt(math.pi / 3), rel=1e-13)
    assert c[2] == pytest.approx(math.sqrt(5 * math.pi) / 8, rel=1e-13)
    assert c[3] == 0 and c[5] == 0
    # against brute-force quadrature of max(0, cos θ) y_l0
    x, w = np.polynomial.legendre.leggauss(400)
    from scipy.special import eval_legendre
    for l in range(7):
        ref = 2 * math.pi * np.sum(w * np.maximum(x, 0) * math.sqrt((2 * l + 1) / (4 * math.pi))
                                   * eval_legendre(l, x))
        assert c[l] == pytest.approx(ref, abs=2e-5)


def test_diffuse_closed_form_matches_numpy_quadrature():
    n = 5
    rng = np.random.default_rng(3)
    nrm = rng.normal(size=(7, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    lobe = B.diffuse_lobe(n, nrm)                          # numpy [7, 25]
    # fine GL x uniform quadrature of max(0, n·ω)/π y(ω)
    x, w = np.polynomial.legendre.leggauss(200)
    ph = 2 * math.pi * (np.arange(400) + 0.5) / 400
    s = np.sqrt(1 - x * x)
    d = np.stack([s[:, None] * np.cos(ph), s[:, None] * np.sin(ph),
                  np.broadcast_to(x[:, None], (200, 400))], -1).reshape(-1, 3)
    wt = np.repeat(w * 2 * math.pi / 400, 400)
    Y = mi_shprod.eval_sh(n, d)
    for k in range(7):
        f = np.maximum(d @ nrm[k], 0) / math.pi
        ref = (f * wt) @ Y
        np.testing.assert_allclose(lobe[k], ref, atol=2e-4)


def test_diffuse_closed_form_matches_bsdf_eval_projection():
    N = 48
    si, nrm = _random_frames(N)
    bsdf = mi.load_dict({"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.2, 0.5, 0.8]}})
    proj = B.project_lobe(si, 5, samples=2.0, kappa=0.0, bsdf=bsdf)
    closed = _np(B.diffuse_lobe(5, mi.Vector3f(nrm.T)), N)
    for c, a in enumerate([0.2, 0.5, 0.8]):
        np.testing.assert_allclose(_np(proj[c], N), a * closed, atol=3e-3 * a)


def test_projection_converges_for_rough_conductor():
    N = 12
    ct = np.linspace(0.15, 1, N)
    si = B._canonical_si(np.stack([np.sqrt(1 - ct ** 2), 0 * ct, ct], -1))
    bsdf = mi.load_dict({"type": "roughconductor", "alpha": 0.2, "distribution": "ggx"})
    k = B.kappa_for_width(B.lobe_width(bsdf))
    assert k > 1.0      # graded toward the mirror direction
    a = _np(B.project_lobe(si, 8, kappa=k, bsdf=bsdf)[0], N)
    ref = _np(B.project_lobe(si, 8, samples=4.0, kappa=k, bsdf=bsdf)[0], N)
    rel = np.linalg.norm(a - ref, axis=1) / np.linalg.norm(ref, axis=1)
    assert rel.max() < 0.02


def test_classification_and_errors():
    d = B.classify(mi.load_dict({"type": "diffuse"}), "s")
    assert d.kind == "diffuse" and not d.two_sided
    t = B.classify(mi.load_dict({"type": "twosided", "bsdf": {"type": "diffuse"}}), "s")
    assert t.kind == "diffuse" and t.two_sided
    r = B.classify(mi.load_dict({"type": "roughconductor", "material": "Au"}), "s")
    assert r.kind == "projected" and not r.gray
    g = B.classify(mi.load_dict({"type": "roughconductor", "material": "none"}), "s")
    assert g.gray
    p = B.classify(mi.load_dict({"type": "plastic"}), "s")
    assert p.kind == "projected" and "Dirac" in p.note
    for t in ("dielectric", "conductor", "thindielectric"):
        with pytest.raises(B.BSDFError) as ex:
            B.classify(mi.load_dict({"type": t}), "vase")
        assert "vase" in str(ex.value) and "perfectly specular" in str(ex.value)


def test_auto_orders_follow_roughness():
    assert O.diffuse_order(0.01, 12)[0] == 3
    orders = []
    for alpha in (0.6, 0.3, 0.15):
        b = mi.load_dict({"type": "roughconductor", "alpha": alpha, "distribution": "ggx"})
        info = B.classify(b, "s")
        orders.append(B.lobe_spectrum_order(b, info, 0.01, 16,
                                            kappa=B.kappa_for_width(B.lobe_width(b)))[0])
    assert orders[0] < orders[1] <= orders[2]
    assert orders[0] >= 4
