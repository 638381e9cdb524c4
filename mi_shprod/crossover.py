r"""Which method computes the triple product integral fastest, by SH order: the table
that ``method="auto"`` reads (:func:`mi_shprod.product_integral`, the ``shprt``
integrator).

Measured with ``python -m mi_shprod.bench products`` on the 2-core development machine
(Dr.Jit LLVM, float32, 2^18 lanes, 2 threads; ``docs/bench/products_threads2.txt``): the
steady time of one triple product integral (``TPI``), SphGrid against the unrolled Gaunt
triple product,

====  ==================  ================
 n     SphGrid [µs/prod]   Gaunt [µs/prod]
====  ==================  ================
 3     0.016               0.005
 4     0.029               0.014
 5     0.070               0.044
 6     0.084               0.120
 8     0.226               0.66 (TP row)
====  ==================  ================

so Gaunt is faster up to n = 5 and SphGrid from n = 6 on (Gaunt's cost grows like
its ~n⁵ non-zeros, SphGrid's like n³). The benchmark prints the crossover it
measures beside this table. No CUDA measurement exists yet: ``auto`` picks SphGrid
there. Only the *triple* integral with equal-weight exact evaluation has a Gaunt
counterpart; every other case (k ≠ 3 inputs, an approximate ``t``) is SphGrid.

With one input broadcast to every lane (lighting: the rendering case, and every
product of the ``shprt`` integrator), Gaunt contracted with it first is a bilinear
form per lane (:mod:`mi_shprod.bilinear`), cheaper still. Same machine and run
conditions (``bench products``, targets table, "broadcast crossover", 2^18 lanes),
µs per product per core:

====  =========  ========  ===========================
 n     bilinear   SphGrid   lane-wise Gaunt (before)
====  =========  ========  ===========================
 3     0.004      0.017     0.006
 4     0.010      0.032     0.016
 5     0.029      0.070     0.056
 6     0.089      0.126     0.261
 8     0.54       0.24      -
====  =========  ========  ===========================

so with a broadcast input ``auto`` picks the bilinear form up to n = 6.
"""
from __future__ import annotations

# largest max-order at which the Gaunt triple product integral is faster, per backend:
# three lane inputs, and one input broadcast to every lane (the bilinear form)
GAUNT_MAX_ORDER = {"llvm": 5, "cuda": 0}
GAUNT_BCAST_MAX_ORDER = {"llvm": 6, "cuda": 0}
METHODS = ("sphgrid", "gaunt", "auto")


def auto_method(orders, backend: str = "llvm", t=None, broadcast: bool = False) -> str:
    """'gaunt' or 'sphgrid' for a product integral of inputs of ``orders``
    (``broadcast``: one of the three is shared by every lane)."""
    if len(orders) != 3 or t is not None:
        return "sphgrid"
    table = GAUNT_BCAST_MAX_ORDER if broadcast else GAUNT_MAX_ORDER
    return "gaunt" if max(orders) <= table.get(backend, 0) else "sphgrid"
