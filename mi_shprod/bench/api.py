"""The core functionality the benchmarks use, in one place: only the public API
(``mi_shprod.product``, ``mi_shprod.kernel_grid``, ``mi_shprod.SphGrid``, ...,
``mi_shprod.baselines``, ``mi_shprod.sh``: its Legendre recurrence and the one
relative coefficient error), so that renaming the core's modules does
not touch the benchmarks. Importing this module does not import drjit.
"""
from __future__ import annotations

from .. import (SphGrid, eval_sh, exact_resolution, full_order, gauss_legendre,  # noqa: F401
                grid_shape, kernel_grid, product, product_integral, product_integral_channels, sh_lm)
from .. import baselines
from ..baselines import gaunt_tensor, np_flops, np_product, np_product_integral  # noqa: F401
from ..sh import SQRT4PI, Y00, check_order, legendre_column, relative_error  # noqa: F401

__all__ = ["SphGrid", "eval_sh", "exact_resolution", "full_order", "gauss_legendre", "grid_shape",
           "kernel_grid", "product", "product_integral", "product_integral_channels", "sh_lm", "baselines", "np_flops", "np_product",
           "np_product_integral", "gaunt_auto_kernel", "check_order", "gaunt_nnz", "gaunt_tensor", "SQRT4PI",
           "Y00", "legendre_column", "relative_error"]


def gaunt_auto_kernel(nnz: int, lanes: int, llvm: bool = True) -> str:
    """What the Gaunt baselines' ``kernel="auto"`` picks (:func:`mi_shprod.baselines.choose_kernel`)."""
    return baselines.choose_kernel(nnz, lanes, llvm=llvm)


def gaunt_nnz(n1: int, n2: int, p: int) -> int:
    """Nonzeros of the real Gaunt tensor for orders (n1, n2) -> p."""
    return int(gaunt_tensor(n1, n2, p).nnz)
