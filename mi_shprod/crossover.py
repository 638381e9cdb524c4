r"""Which method computes the triple product integral fastest, by SH order: the
tables that ``method="auto"`` reads (:func:`mi_shprod.product_integral`, the
``shprt`` integrator).

The tables are data, measured per backend: :data:`GAUNT_MAX_ORDER` is the
largest input order at which the unrolled Gaunt triple product integral beats
SphGrid for three lane inputs, :data:`GAUNT_BCAST_MAX_ORDER` the same for one
input broadcast to every lane (lighting), where Gaunt contracted with the
broadcast input first is a bilinear form per lane (:mod:`mi_shprod.bilinear`).
A backend without a measurement has 0 (SphGrid everywhere; CUDA so far).

:func:`auto_method` reads them: a product integral of exactly three inputs,
without an explicit grid ``t``, whose largest order is at most the table's entry
for the backend goes to Gaunt; everything else (k ≠ 3 inputs, an explicit ``t``,
larger orders) goes to SphGrid, the one method that computes every case.
``python -m mi_shprod.bench products`` re-measures both crossovers and prints
them beside these tables. The measurements behind the stored values, and why
the ``shprt`` integrator (RGB lighting) does not use the broadcast table, are in
``docs/bench/crossover.md``.
"""
from __future__ import annotations

# largest max-order at which the Gaunt triple product integral is faster, per backend:
# three lane inputs, and one input broadcast to every lane (the bilinear form)
GAUNT_MAX_ORDER = {"llvm": 5, "cuda": 0}
GAUNT_BCAST_MAX_ORDER = {"llvm": 5, "cuda": 0}
METHODS = ("sphgrid", "gaunt", "auto")


def auto_method(orders, backend: str = "llvm", t=None, broadcast: bool = False) -> str:
    """'gaunt' or 'sphgrid' for a product integral of inputs of ``orders``
    (``broadcast``: one of the three is shared by every lane)."""
    if len(orders) != 3 or t is not None:
        return "sphgrid"
    table = GAUNT_BCAST_MAX_ORDER if broadcast else GAUNT_MAX_ORDER
    return "gaunt" if max(orders) <= table.get(backend, 0) else "sphgrid"
