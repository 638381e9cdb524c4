r"""Which method computes the triple product integral fastest, by SH order: the table
that ``method="auto"`` reads (:func:`mi_shprod.product_integral`, the ``shprt``
integrator).

Measured with ``python -m mi_shprod.bench products --threads 2`` on the 2-core
development machine (Dr.Jit LLVM, float32, 2^18 lanes; ``docs/bench/products_threads2.txt``,
the last run of 2026-12-16): the steady time of one triple product integral (``TPI``) in µs
per product per core, SphGrid against the unrolled Gaunt triple product,

====  ==========  ========
 n     SphGrid     Gaunt
====  ==========  ========
 3     0.017       0.011
 4     0.042       0.023
 5     0.083       0.069
 6     0.111       0.163
 8     0.241       0.957
====  ==========  ========

so Gaunt is faster up to n = 5 and SphGrid from n = 6 on (Gaunt's cost grows like
its ~n⁵ non-zeros, SphGrid's like n³). The benchmark prints the crossover it
measures beside this table. No CUDA measurement exists yet: ``auto`` picks SphGrid
there. Only the *triple* integral with equal-weight exact evaluation has a Gaunt
counterpart; every other case (k ≠ 3 inputs, an approximate ``t``) is SphGrid.

With one input broadcast to every lane (lighting), Gaunt contracted with it first is
a bilinear form per lane (:mod:`mi_shprod.bilinear`), cheaper still for one channel.
Same machine, ``bench products --threads 2`` targets table ("broadcast crossover",
2^18 lanes; the lane-wise Gaunt column from an ad-hoc run before the bilinear form
existed), µs per product per core:

====  =========  ========  ===========================
 n     bilinear   SphGrid   lane-wise Gaunt (before)
====  =========  ========  ===========================
 3     0.0076     0.017     0.006
 4     0.015      0.032     0.016
 5     0.053      0.078     0.056
 6     0.118      0.104     0.261
 7     0.24       0.18      -
 8     0.43       0.24      -
====  =========  ========  ===========================

so with a broadcast input ``auto`` picks the bilinear form up to n = 5 (n = 6 is close:
0.107 against 0.105 µs in the previous run of the day, 1.4x faster in an ad-hoc run).

The bilinear form's cost grows with the number of lighting channels, while SphGrid's
channels share the grid work. So the ``shprt`` integrator (RGB) does not use it for
``auto`` (``mi_shprod.prt.plan.frame._resolve_method``): a group with one lobe for all
channels runs one Gaunt product V ⊗ ρ and a dot per channel (the cost of a lane-wise
Gaunt triple integral: the first table), and a group with per-channel lobes runs
SphGrid. On ``scenes/scene_a_diffuse.xml`` (256x192, 4 spp, warm frames, best of 12;
ad hoc): auto 9.2 ms against SphGrid 11.0 ms at orders 3, 17.3 against 18.6 ms at
orders 5; the bilinear form per channel had made auto slower (24.9 against 15.8 ms
at orders 3, best of 3).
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
