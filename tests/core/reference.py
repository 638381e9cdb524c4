"""Independent float64 references built on scipy (not on mi_shprod's SH code).

Real SH from ``scipy.special.sph_harm_y`` (complex, Condon–Shortley phase):
ours are y_l^m = √2 (-1)^m Re Y_l^m (m > 0), √2 (-1)^m Im Y_l^|m| (m < 0), Y_l^0.
Products are projected with a high-resolution scipy Gauss–Legendre × uniform-φ
quadrature that is exact far beyond the degrees involved.
"""
import numpy as np
from scipy.special import roots_legendre, sph_harm_y


def real_sh_scipy(n, theta, phi):
    theta = np.asarray(theta, float)
    phi = np.asarray(phi, float)
    out = np.empty(theta.shape + (n * n,))
    for l in range(n):
        for m in range(-l, l + 1):
            Y = sph_harm_y(l, abs(m), theta, phi)
            if m > 0:
                v = np.sqrt(2) * (-1) ** m * Y.real
            elif m < 0:
                v = np.sqrt(2) * (-1) ** m * Y.imag
            else:
                v = Y.real
            out[..., l * l + l + m] = v
    return out


class Quadrature:
    """Tensor-product rule exact for band limit < min(2*nt, nphi)."""

    def __init__(self, nt, nphi):
        x, w = roots_legendre(nt)
        self.theta = np.arccos(x)[:, None] * np.ones((1, nphi))
        self.phi = (2 * np.pi * np.arange(nphi) / nphi)[None, :] * np.ones((nt, 1))
        self.w = (w[:, None] * (2 * np.pi / nphi)) * np.ones((1, nphi))
        self._cache = {}

    def basis(self, n):
        if n not in self._cache:
            self._cache[n] = real_sh_scipy(n, self.theta, self.phi)
        return self._cache[n]

    def values(self, f):
        f = np.asarray(f, float)
        n = int(round(np.sqrt(f.shape[-1])))
        return np.einsum("ijk,...k->...ij", self.basis(n), f)

    def project(self, values, p):
        return np.einsum("...ij,ij,ijk->...k", values, self.w, self.basis(p))


def product_reference(fs, p, quad=None):
    """Order-p coefficients of ΠF_i (float64), plus the full-order product."""
    orders = [int(round(np.sqrt(np.shape(f)[-1]))) for f in fs]
    nG = sum(orders) - len(orders) + 1
    if quad is None:
        quad = Quadrature(nG + 4, 2 * nG + 8)
    G = 1.0
    for f in fs:
        G = G * quad.values(f)
    return quad.project(G, p), quad.project(G, nG)
