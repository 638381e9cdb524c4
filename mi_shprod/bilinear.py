r"""The triple product integral with one broadcast input as a bilinear form.

When one of three inputs is shared by every lane (lighting, a host vector ``b``):

    ∫ B F G dΩ = Σ_{i,j,k} Γ[i, j, k] b_i f_j g_k = fᵀ M_b g,   M_b[j, k] = Σ_i Γ[i, j, k] b_i,

with Γ the real Gaunt tensor (:func:`mi_shprod.baselines.gaunt_tensor`). M_b is built
once per ``b`` on the host in float64 (the contraction is exact up to rounding), and
each lane costs nnz(M_b) + n_f² FMAs, fewer than the lane-wise Gaunt product
(nnz(Γ)) and, at small orders, than SphGrid: measured by ``bench products``
(targets table, "broadcast crossover") and stored in :mod:`mi_shprod.crossover`.
This is what ``method='gaunt'`` (and ``'auto'`` at small orders) computes for a
product integral of two lane inputs and one broadcast input.

M_b's entries enter the kernel as variables (one upload), so new lighting reuses the
compiled kernel. The result is exact (the Gaunt identity), like SphGrid's. Above
:data:`MAX_TERMS` non-zeros of M_b (one straight-line kernel would take long to
compile) ``method='gaunt'`` uses the lane-wise Gaunt baseline instead.
"""
from __future__ import annotations

import numpy as np

from .baselines.gaunt import gaunt_tensor

# the largest contraction compiled as one straight-line kernel (n = 8 has 4020
# non-zeros, n = 10 9870; compile times in docs/bench/compile_times.md); larger ones
# go to the lane-wise Gaunt baseline, which splits its terms over several kernels
MAX_TERMS = 4096

_M = {}


def contracted_gaunt(b, n_f: int, n_g: int) -> np.ndarray:
    """float64 ``[n_f², n_g²]``: M[j, k] = Σ_i Γ[i, j, k] b_i (cached per b and orders)."""
    b = np.ascontiguousarray(b, dtype=np.float64)
    n_b = int(round(b.size ** 0.5))
    key = (b.tobytes(), n_f, n_g)
    hit = _M.get(key)
    if hit is None:
        G = gaunt_tensor(n_b, n_f, n_g)
        M = np.zeros((n_f * n_f, n_g * n_g))
        np.add.at(M, (G.j, G.k), G.val * b[G.i])
        M.setflags(write=False)
        if len(_M) > 64:
            _M.clear()
        hit = _M[key] = M
    return hit


_OPAQUE = {}


def _matrix_scalars(Float, M):
    """{(j, k): kernel variable} for the non-zeros of M, from one upload
    (:func:`mi_shprod.forms.kernel_scalars`; cached: the same lighting in the next
    frame uploads nothing)."""
    from .forms import kernel_scalars
    key = (Float, M.shape, M.tobytes())
    hit = _OPAQUE.get(key)
    if hit is None:
        if len(_OPAQUE) > 16:
            _OPAQUE.clear()
        nz = np.argwhere(M != 0.0)
        vals = kernel_scalars(Float, M[nz[:, 0], nz[:, 1]])
        hit = _OPAQUE[key] = {(int(j), int(k)): v for (j, k), v in zip(nz, vals)}
    return hit


def bilinear_integral(b, f, g, Float):
    """``∫ B F G dΩ`` per lane: ``b`` a float64 vector [n_b²] (broadcast), ``f`` and ``g``
    lists of n_f² / n_g² Floats (SoA lanes). Returns one Float (lazy)."""
    import drjit as dr
    n_f, n_g = int(round(len(f) ** 0.5)), int(round(len(g) ** 0.5))
    M = contracted_gaunt(b, n_f, n_g)
    ops = _matrix_scalars(Float, M)
    acc = None
    for j in range(n_f * n_f):
        u = None
        for k in np.flatnonzero(M[j]):
            m = ops[(j, int(k))]
            u = m * g[k] if u is None else dr.fma(m, g[k], u)
        if u is not None:
            acc = f[j] * u if acc is None else dr.fma(f[j], u, acc)
    return acc if acc is not None else dr.zeros(Float, max(dr.width(f[0]), dr.width(g[0])))


def fits(b, n_f: int, n_g: int) -> bool:
    """Whether M_b is small enough for one kernel (:data:`MAX_TERMS`)."""
    return int(np.count_nonzero(contracted_gaunt(b, n_f, n_g))) <= MAX_TERMS
