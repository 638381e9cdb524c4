r"""The cosine-weighted BSDF slice ρ(x, ω_o, ω) = f(x, ω_o, ω) max(0, n·ω) in world SH.

Two paths, chosen per shape from its BSDF:

* ``diffuse`` (also inside ``twosided``): closed form. ``max(0, n·ω)`` is the
  clamped cosine rotated to the shading normal; its zonal coefficients
  ``c_l = ∫ max(0, cos θ) y_l^0 dΩ`` (:func:`mi_shprod.orders.clamped_cosine_zonal`)
  rotate by the addition theorem to ``√(4π/(2l+1)) c_l y_lm(n)``, so

      ρ_lm = (a(x)/π) · √(4π/(2l+1)) · c_l · y_lm(n),

  with the albedo ``a(x)`` of ``bsdf.eval_diffuse_reflectance(si)`` (textures
  included). The lobe *shape* is the same for every colour channel, so the albedo
  is applied per channel outside the product and the three lighting channels
  share one product (``product_integral_channels``).
* any other BSDF without a Dirac lobe (``roughconductor``, ``roughplastic``,
  ``principled``, ``plastic``'s diffuse base, ...): projected per shading point
  from ``bsdf.eval(ctx, si, wo)``, which Mitsuba evaluates in the local shading
  frame *including* the cosine ``|cos θ_o|`` (checked against ``diffuse``). The
  quadrature (:func:`lobe_rule`) is a full-sphere Gauss–Legendre × uniform-φ
  rule whose pole is the lobe's mirror direction, graded toward the pole by a
  per-shape factor κ derived from the lobe's measured width
  (:func:`lobe_width`), with ``(n+6)·s × (2n+8)·s`` nodes (``s`` =
  ``brdf_samples``, default 1); nodes are mapped to world directions, where the
  SH basis is evaluated. ρ is not band-limited, so this is not exact: against
  a rule 6× denser in each dimension, the order-10 projection error of a GGX
  conductor lobe is below 2.5 % of its norm for α >= 0.1 (viewing angles down
  to 3° above the horizon; below 0.5 % with ``brdf_samples = 2``) and 10 % at
  α = 0.05 at grazing view. Colour: ρ is RGB valued (e.g. a conductor's Fresnel
  term); each channel c is projected and shaded with its own
  lighting channel, ``∫ L_c V ρ_c``, unless the BSDF is grey (all channels
  equal at probe points), when the channels share one product like ``diffuse``.

BSDFs made only of Dirac lobes (``dielectric``, ``conductor``,
``thindielectric``, ...) are not low-frequency and raise :class:`BSDFError`
naming the shape and the BSDF. ``plastic`` (a Dirac coating over a diffuse base)
is accepted: its diffuse base is projected, and its coating's mirror reflection
of the environment is shaded exactly at each hit (:mod:`mi_shprod.prt.lighting.direct`).
"""
from __future__ import annotations

import functools
import math

import numpy as np

from ..common.spectra import clamped_cosine_zonal, order_from_spectrum, band_energy, diffuse_order
from ...quadrature import gauss_legendre_01, sphere_rule
from ...sh import eval_sh
from ..common.errors import BSDFError  # noqa: F401  (raised here)




def bsdf_class(bsdf) -> str:
    """The BSDF's plugin class (Mitsuba's ``class_name()``, e.g. 'RoughConductor')."""
    return bsdf.class_name()


class BRDFInfo:
    """How one shape's BSDF is shaded: ``kind`` 'diffuse' | 'projected', ``gray``,
    ``two_sided``, ``note`` (text for the summary)."""

    def __init__(self, kind, cls, gray, two_sided, note="", dirac=False):
        self.kind = kind
        self.cls = cls
        self.gray = gray
        self.two_sided = two_sided
        self.note = note
        self.dirac = dirac      # has a Dirac reflection lobe, shaded exactly (prt/direct.py)

    def __repr__(self):
        return f"BRDFInfo({self.kind}, {self.cls}, gray={self.gray}, two_sided={self.two_sided})"


def classify(bsdf, shape_name: str) -> BRDFInfo:
    """Decide the BRDF path for a shape's BSDF (or raise :class:`BSDFError`)."""
    import mitsuba as mi
    if bsdf is None:
        raise BSDFError(f"shprt: shape '{shape_name}' has no BSDF")
    cls = bsdf_class(bsdf)
    flags = bsdf.flags()
    delta = mi.has_flag(flags, mi.BSDFFlags.Delta) or mi.has_flag(flags, mi.BSDFFlags.Delta1D)
    smooth = mi.has_flag(flags, mi.BSDFFlags.Smooth)
    if not smooth:
        raise BSDFError(
            f"shprt: shape '{shape_name}' has BSDF '{cls}', which is perfectly specular "
            "(only Dirac lobes). PRT represents low-frequency reflectance only: use a "
            "rough BSDF ('roughconductor', 'roughplastic', 'principled') or 'diffuse'.")
    F = mi.BSDFFlags
    # shaded from both sides (``twosided`` and BSDFs that reflect on their back
    # side): visibility must then cover both hemispheres (see visibility.py)
    two_sided = mi.has_flag(flags, F.BackSide)
    ignore = int(F.FrontSide) | int(F.BackSide) | int(F.SpatiallyVarying) | int(F.NonSymmetric)
    if cls in ("SmoothDiffuse", "TwoSidedBRDF") and (int(flags) & ~ignore) == int(F.DiffuseReflection):
        return BRDFInfo("diffuse", "TwoSided(SmoothDiffuse)" if cls == "TwoSidedBRDF" else cls, True,
                        two_sided)
    note = ""
    dirac = bool(mi.has_flag(flags, F.DeltaReflection))
    if dirac:
        note = (f"'{cls}' has a Dirac reflection lobe (e.g. plastic's smooth coating): shaded exactly, "
                "a mirror ray and the environment's radiance per shading point; its smooth lobes through SH")
    elif delta:
        note = f"'{cls}' has a Dirac transmission lobe that is not represented (only its smooth lobes are)"
    return BRDFInfo("projected", cls, _is_gray(bsdf), two_sided, note, dirac)


def _canonical_si(wi_local: np.ndarray, uv: np.ndarray | None = None):
    """SurfaceInteraction at the origin with shading frame = world frame (+z normal)."""
    import mitsuba as mi
    import drjit as dr
    N = wi_local.shape[0]
    si = dr.zeros(mi.SurfaceInteraction3f, N)
    si.n = mi.Normal3f(0, 0, 1)
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    si.wi = mi.Vector3f(wi_local[:, 0], wi_local[:, 1], wi_local[:, 2])
    if uv is None:
        uv = np.full((N, 2), 0.5)
    si.uv = mi.Point2f(uv[:, 0], uv[:, 1])
    si.t = 1.0
    return si


def _spec_np(v) -> np.ndarray:
    import drjit as dr
    a = np.asarray(dr.detach(v), dtype=np.float64)
    return a[None, :] if a.ndim == 1 else a


def _is_gray(bsdf, probes: int = 64, seed: int = 7) -> bool:
    """True when every channel of bsdf.eval is equal at random probe configurations."""
    import mitsuba as mi
    rng = np.random.default_rng(seed)
    def hemi(k):
        z = rng.uniform(0.05, 1, k)
        p = rng.uniform(0, 2 * math.pi, k)
        s = np.sqrt(1 - z * z)
        return np.stack([s * np.cos(p), s * np.sin(p), z], -1)
    si = _canonical_si(hemi(probes), rng.uniform(0, 1, (probes, 2)))
    wo = hemi(probes)
    f = _spec_np(bsdf.eval(mi.BSDFContext(), si, mi.Vector3f(wo[:, 0], wo[:, 1], wo[:, 2])))
    if f.shape[0] == 1:
        return True
    scale = np.maximum(np.abs(f).max(0), 1e-30)
    return bool(np.all(np.abs(f - f[:1]).max(0) <= 1e-6 * scale))


@functools.lru_cache(maxsize=None)
def diffuse_zonal(n: int) -> np.ndarray:
    """(1/π)·√(4π/(2l+1))·c_l for l < n: ρ_lm = albedo · this[l] · y_lm(n).
    A constant per order, computed once (read-only)."""
    c = clamped_cosine_zonal(n)
    l = np.arange(n)
    out = c * np.sqrt(4 * math.pi / (2 * l + 1)) / math.pi
    out.flags.writeable = False
    return out


def diffuse_lobe(n: int, normal):
    """Albedo-free diffuse lobe ``max(0, n·ω)/π`` in world SH at the normals (SoA list).

    ``normal``: a Dr.Jit 3-vector (lazy result) or numpy [..., 3] (numpy [..., n²]).
    """
    A = diffuse_zonal(n)
    Y = eval_sh(n, normal)
    if isinstance(Y, np.ndarray):
        ls = np.concatenate([np.full(2 * l + 1, l) for l in range(n)])
        return Y * A[ls]
    out = []
    for l in range(n):
        for m in range(-l, l + 1):
            out.append(Y[l * l + l + m] * float(A[l]) if A[l] != 0.0 else None)
    import drjit as dr
    zero = dr.zeros(type(Y[0]), 1)
    return [zero if v is None else v for v in out]


def _graded(kappa: float, v: np.ndarray):
    """θ = h(v) = π (e^{κv} - 1)/(e^κ - 1) and h'(v) (κ -> 0: uniform θ = πv)."""
    if kappa < 1e-6:
        return math.pi * v, np.full_like(v, math.pi)
    e = math.expm1(kappa)
    return math.pi * np.expm1(kappa * v) / e, math.pi * kappa * np.exp(kappa * v) / e


def kappa_for_width(width: float, fraction: float = 0.4) -> float:
    """Grading κ that puts ``fraction`` of the θ nodes within ``width`` of the pole."""
    width = float(np.clip(width, 1e-3, math.pi))
    if width >= fraction * math.pi:
        return 0.0
    lo, hi = 0.0, 60.0
    for _ in range(80):
        k = 0.5 * (lo + hi)
        th, _ = _graded(k, np.array([fraction]))
        lo, hi = (k, hi) if th[0] > width else (lo, k)
    return 0.5 * (lo + hi)


def lobe_rule(n: int, kappa: float = 0.0, samples: float = 1.0, frame=None):
    """Full-sphere rule around a pole (the lobe's mirror direction), graded toward it.

    ``n_θ = ⌈(n+6)·samples⌉`` Gauss–Legendre nodes in ``v ∈ [0, 1]`` mapped by
    θ = h(v) (:func:`_graded`; weights ``w_v h'(v) sin θ``), × ``n_φ = ⌈(2n+8)·samples⌉``
    uniform φ offset by half a step (:func:`mi_shprod.quadrature.sphere_rule`). For
    κ = 0 it integrates polynomials in (θ, φ) of the basis's degree well but is not
    a Gauss rule in cos θ; grading concentrates nodes in a narrow lobe. The pole is
    +z, or ``frame[:, 2]`` with ``frame`` (3×3, columns: images of x, y, z).
    Returns (dirs [n_θ·n_φ, 3] θ-major, weights [n_θ·n_φ], θ [n_θ] of the rows).
    """
    nt = max(2, int(math.ceil((n + 6) * samples)))
    nph = max(3, int(math.ceil((2 * n + 8) * samples)))
    v, wv = gauss_legendre_01(nt)
    th, dh = _graded(kappa, v)
    d, w = sphere_rule((th, wv * dh * np.sin(th)), nph, phi_offset=0.5, frame=frame)
    return d, w, th


def project_lobe(si, n: int, samples: float = 1.0, kappa: float = 0.0, bsdf=None,
                 energy: bool = False):
    """Project ρ(ω) = bsdf.eval(ctx, si, to_local(ω)) onto order-n world SH per channel.

    ``si``: a Dr.Jit SurfaceInteraction (width N; ``si.wi`` toward the viewer);
    ``bsdf``: a BSDF object, or None for ``si.bsdf()`` (per-lane, polymorphic).
    The rule (:func:`lobe_rule`) has its pole at the mirror direction of ``si.wi``
    in the shading frame, graded by ``kappa`` (per shape, from the lobe's width).
    Returns a list over channels of lists of n² Floats (evaluated); with
    ``energy=True`` also the list over channels of ∫ρ_c² dΩ. One symbolic loop
    over the nodes accumulates all coefficients.
    """
    import mitsuba as mi
    import drjit as dr
    Float, UInt32 = mi.Float, mi.UInt32
    d, wt, _ = lobe_rule(n, kappa, samples)
    K = d.shape[0]
    from ..common.device import aligned
    tx, ty, tz, tw = (Float(aligned(a)) for a in (d[:, 0], d[:, 1], d[:, 2], wt))
    ctx = mi.BSDFContext()
    b = si.bsdf() if bsdf is None else bsdf
    r = mi.Vector3f(-si.wi.x, -si.wi.y, si.wi.z)      # mirror direction (shading frame)
    fr = mi.Frame3f(dr.normalize(r))
    C = max(1, dr.size_v(mi.Spectrum))
    n2 = n * n
    N = dr.width(si)
    ne = C if energy else 0

    def body(k, *acc):
        q = mi.Vector3f(dr.gather(Float, tx, k), dr.gather(Float, ty, k), dr.gather(Float, tz, k))
        wk = dr.gather(Float, tw, k)
        wo = fr.to_world(q)
        f = b.eval(ctx, si, wo)
        Y = eval_sh(n, si.to_world(wo))
        out = list(acc)
        for c in range(C):
            fc = f[c] * wk
            for i in range(n2):
                out[c * n2 + i] = dr.fma(fc, Y[i], acc[c * n2 + i])
            if energy:
                out[C * n2 + c] = dr.fma(fc, f[c], acc[C * n2 + c])
        return (k + 1, *out)

    acc0 = [dr.zeros(Float, N) for _ in range(C * n2 + ne)]
    res = dr.while_loop(state=(UInt32(0), *acc0), cond=lambda k, *a: k < K, body=body,
                        label="mi_shprod_brdf_projection")
    flat = list(res[1:])
    dr.eval(flat)
    out = [flat[c * n2:(c + 1) * n2] for c in range(C)]
    return (out, flat[C * n2:]) if energy else out


_PROBE_COS = np.array([1.0, 0.75, 0.5, 0.25])


def lobe_width(bsdf, fraction: float = 0.5) -> float:
    """Angle around the mirror direction holding ``fraction`` of ∫ρ dΩ (median over
    viewing elevations cos θ_o ∈ {1, 0.75, 0.5, 0.25}; canonical frame, uv = ½)."""
    import mitsuba as mi
    kappa = kappa_for_width(0.02)
    widths = []
    for c in _PROBE_COS:
        wi = np.array([math.sqrt(1 - c * c), 0.0, c])
        r = np.array([-wi[0], -wi[1], wi[2]])
        t1 = np.cross(r, [0.0, 1.0, 0.0]); t1 /= np.linalg.norm(t1)
        t2 = np.cross(r, t1)
        dirs, w, th = lobe_rule(58, kappa=kappa, samples=1.0, frame=np.column_stack([t1, t2, r]))  # 64 x 124
        si = _canonical_si(np.repeat(wi[None], dirs.shape[0], 0))
        f = _spec_np(bsdf.eval(mi.BSDFContext(), si, mi.Vector3f(dirs[:, 0], dirs[:, 1], dirs[:, 2])))
        mass = (f.mean(0) * w).reshape(th.size, -1).sum(1)
        cum = np.cumsum(mass)
        if cum[-1] <= 0:
            continue
        widths.append(float(th[np.searchsorted(cum, fraction * cum[-1])]))
    return float(np.median(widths)) if widths else math.pi / 2


def lobe_spectrum_order(bsdf, info: BRDFInfo, tolerance: float, max_order: int,
                        kappa: float = 0.0):
    """``auto`` BRDF order: returns ``(order, captured, reached)``.

    Diffuse: the closed-form clamped-cosine spectrum. Otherwise the lobes of
    ``bsdf`` at viewing elevations cos θ_o ∈ {1, 0.75, 0.5, 0.25} (shading frame =
    world frame, uv = ½) projected at ``max_order`` with a 3× denser rule than at
    render time; the total energy ∫ρ² dΩ is integrated with the same rule.
    """
    if info.kind == "diffuse":
        return diffuse_order(tolerance, max_order)
    c = _PROBE_COS
    wi = np.stack([np.sqrt(1 - c ** 2), np.zeros_like(c), c], -1)
    si = _canonical_si(wi)
    coeffs, en = project_lobe(si, max_order, samples=3.0, kappa=kappa, bsdf=bsdf, energy=True)
    A = np.array([[np.asarray(v) for v in ch] for ch in coeffs])     # [C, n², E]
    total = float(sum(np.sum(np.asarray(e)) for e in en))
    return order_from_spectrum(band_energy(np.moveaxis(A, 1, -1)), total, tolerance, max_order)
