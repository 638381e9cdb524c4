r"""Real Gaunt tensor G[i, j, k] = ∫ y_i y_j y_k dΩ (float64, sparse, cached).

Basis and flat indices are those of :mod:`mi_shprod.sh` (real orthonormal SH,
no Condon-Shortley phase, ``i = l*l + l + m``). For orders ``(n1, n2, n3)`` the
indices run over ``i < n1**2``, ``j < n2**2``, ``k < n3**2``.

Construction (no computer algebra; everything in float64 numpy)
----------------------------------------------------------------
Each basis function separates as ``y_l^m = C_l^|m|(cos θ) · Φ_m(φ)`` with
``C_l^μ = s_μ K_l^μ P_l^μ`` (``s_0 = 1``, ``s_μ = sqrt(2)`` otherwise, from
:func:`mi_shprod.sh.legendre_table`) and ``Φ_m = cos(mφ)`` (m > 0), ``1``
(m = 0), ``sin(|m|φ)`` (m < 0). Hence::

    G = A(m1, m2, m3) · B(l1, l2, l3; |m1|, |m2|, |m3|)
    A = ∫_0^{2π} Φ_m1 Φ_m2 Φ_m3 dφ,      B = ∫_{-1}^{1} C_l1^|m1| C_l2^|m2| C_l3^|m3| dx.

* ``A`` is computed for all (m1, m2, m3) by the uniform rule with
  ``N_φ = n1 + n2 + n3`` points, exact because the integrand is a trigonometric
  polynomial of degree ``|m1|+|m2|+|m3| <= n1+n2+n3-3 < N_φ``. It is nonzero
  only when ``|m3| = |m1| + |m2|`` or ``|m3| = ||m1| - |m2||`` and the number of
  negative m is even, which selects the few (μ1, μ2, μ3) triples needed below.
* ``B`` depends only on the absolute orders μ. For those triples, the
  product of three associated Legendre functions is a polynomial in ``x`` of
  degree ``<= l1+l2+l3 <= L = n1+n2+n3-3`` (the ``sqrt(1-x²)`` factors pair up
  since ``μ1+μ2+μ3`` is even), so Gauss-Legendre quadrature with
  ``N_θ = L//2 + 1`` nodes is exact; one ``einsum`` per μ triple gives B for all
  (l1, l2, l3) at once.

Entries with ``|G| <= 1e-14`` (the selection rules: triangle inequality, even
``l1+l2+l3``, m rules above; quadrature round-off is ~1e-17) are dropped. The
result is a :class:`GauntTensor` of COO arrays sorted by (k, i, j), built once
per order triple (``functools.lru_cache``) and read-only.

Size: orders (10, 10, 10) have 40k nonzeros; (20, 20, 20) 1.37M (~33 MB); (20, 20, 39) 2.5M.
"""
from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np

from ..quadrature import gauss_legendre
from ..sh import check_order, legendre_table, sh_index

ZERO_TOL = 1e-14


class GauntTensor(NamedTuple):
    """Sparse real Gaunt tensor in COO form, sorted by (k, i, j).

    ``i, j, k`` are int64 flat SH indices, ``val`` float64, all read-only;
    ``orders = (n1, n2, n3)`` is the tensor shape ``(n1**2, n2**2, n3**2)`` in SH
    orders.
    """
    i: np.ndarray
    j: np.ndarray
    k: np.ndarray
    val: np.ndarray
    orders: tuple[int, int, int]

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(n * n for n in self.orders)

    @property
    def nnz(self) -> int:
        return int(self.val.size)

    def dense(self) -> np.ndarray:
        """Dense float64 array ``[n1**2, n2**2, n3**2]`` (for small orders / tests)."""
        out = np.zeros(self.shape)
        out[self.i, self.j, self.k] = self.val
        return out


def _phi_integrals(n1: int, n2: int, n3: int) -> np.ndarray:
    """A[m1 + n1-1, m2 + n2-1, m3 + n3-1] = ∫ Φ_m1 Φ_m2 Φ_m3 dφ (exact uniform rule)."""
    nphi = n1 + n2 + n3
    phi = 2.0 * np.pi * np.arange(nphi) / nphi

    def table(n):
        m = np.arange(-(n - 1), n)[:, None]
        return np.where(m > 0, np.cos(m * phi), np.where(m < 0, np.sin(-m * phi), 1.0))

    T1, T2, T3 = table(n1), table(n2), table(n3)
    A = np.einsum("ap,bp,cp->abc", T1, T2, T3) * (2.0 * np.pi / nphi)
    A[np.abs(A) < 1e-12] = 0.0  # exact zeros (round-off ~1e-15; nonzeros are >= π/2)
    return A


@lru_cache(maxsize=None)
def gaunt_tensor(n1: int, n2: int, n3: int) -> GauntTensor:
    """Sparse real Gaunt tensor ``∫ y_i y_j y_k dΩ`` for orders (n1, n2, n3)."""
    n1, n2, n3 = (check_order(n, name) for n, name in ((n1, "n1"), (n2, "n2"), (n3, "n3")))
    L = n1 + n2 + n3 - 3
    x, w = gauss_legendre(L // 2 + 1)
    nmax = max(n1, n2, n3)
    # C[t, l, μ] = K_l^μ P_l^μ(x_t); multiply by sqrt(2) for μ > 0 -> θ factor of y_l^{±μ}
    C = legendre_table(nmax, x.tobytes()).copy()
    C[:, :, 1:] *= np.sqrt(2.0)
    A = _phi_integrals(n1, n2, n3)

    I, J, K, V = [], [], [], []
    for mu1 in range(n1):
        for mu2 in range(n2):
            for mu3 in sorted({mu1 + mu2, abs(mu1 - mu2)}):
                if mu3 >= n3:
                    continue
                # B[l1, l2, l3] for l_i >= μ_i (offset by μ_i)
                B = np.einsum("t,ta,tb,tc->abc", w, C[:, mu1:n1, mu1], C[:, mu2:n2, mu2],
                              C[:, mu3:n3, mu3], optimize=True)
                la, lb, lc = np.nonzero(np.abs(B) > ZERO_TOL)
                if la.size == 0:
                    continue
                bvals = B[la, lb, lc]
                l1, l2, l3 = la + mu1, lb + mu2, lc + mu3
                for s1 in ((mu1, -mu1) if mu1 else (0,)):
                    for s2 in ((mu2, -mu2) if mu2 else (0,)):
                        for s3 in ((mu3, -mu3) if mu3 else (0,)):
                            a = A[s1 + n1 - 1, s2 + n2 - 1, s3 + n3 - 1]
                            if a == 0.0:
                                continue
                            v = a * bvals
                            keep = np.abs(v) > ZERO_TOL
                            I.append(sh_index(l1[keep], s1))
                            J.append(sh_index(l2[keep], s2))
                            K.append(sh_index(l3[keep], s3))
                            V.append(v[keep])
    if V:
        I, J, K, V = (np.concatenate(a) for a in (I, J, K, V))
    else:  # pragma: no cover - (1,1,1) always has the constant term
        I = J = K = np.zeros(0, np.int64)
        V = np.zeros(0)
    order = np.lexsort((J, I, K))
    out = [np.ascontiguousarray(a[order]) for a in (I.astype(np.int64), J.astype(np.int64),
                                                     K.astype(np.int64), V.astype(np.float64))]
    for a in out:
        a.setflags(write=False)
    return GauntTensor(*out, orders=(n1, n2, n3))
