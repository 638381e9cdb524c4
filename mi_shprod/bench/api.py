"""The core functionality the benchmarks use, in one place.

Everything comes through the public package API (``mi_shprod.product``,
``mi_shprod.SphGrid``, ``mi_shprod.exact_resolution``, ...,
``mi_shprod.baselines``) so that renaming the core's modules does not touch the
benchmarks. What the core does not export yet has a local stand-in here, named
after what the core should offer:

* :func:`kernel_grid` -- the ``(N_theta, N_phi)`` grid the SphGrid kernel uses for
  ``(orders, p, t)`` (today ``mi_shprod.product.resolve_grid``, not exported);
* :func:`gaunt_auto_kernel` -- the Gaunt baselines' ``kernel="auto"`` choice
  (today the private ``mi_shprod.baselines._choose_kernel``), rebuilt from the
  rule their docstring states and their public constants;
* :func:`check_order` -- validation of an SH order (``mi_shprod.sh.check_order``);
* :func:`gaunt_nnz` -- nonzeros of the real Gaunt tensor, through
  ``mi_shprod.baselines.gaunt_tensor`` (a public name there only because the
  baselines import it);
* the numpy/BLAS SphGrid product (``np_product``, ``np_product_integral``,
  ``np_flops``): benchmarked itself, so not re-implemented; imported from
  ``mi_shprod.baselines`` when that exports it, else from its module.

Importing this module does not import drjit.
"""
from __future__ import annotations

from .. import (SphGrid, eval_sh, exact_resolution, full_order, gauss_legendre,  # noqa: F401
                grid_shape, product, product_integral, sh_lm)
from .. import baselines

try:   # the numpy SphGrid product: public in baselines once the core exports it there
    from ..baselines import np_flops, np_product, np_product_integral  # noqa: F401
except ImportError:  # today: its own module
    from ..numpy_sphgrid import np_flops, np_product, np_product_integral  # noqa: F401

__all__ = ["SphGrid", "eval_sh", "exact_resolution", "full_order", "gauss_legendre", "grid_shape",
           "product", "product_integral", "sh_lm", "baselines", "np_flops", "np_product",
           "np_product_integral", "kernel_grid", "gaunt_auto_kernel", "check_order", "gaunt_nnz",
           "gaunt_tensor"]


def kernel_grid(orders, p, t=None) -> tuple[int, int]:
    """``(N_theta, N_phi)`` of the grid :func:`mi_shprod.product` uses.

    ``t=None``/``"exact"``: the exact grid t = n_G + p - 1 with N_phi rounded up to
    even (the kernel's 4-fold φ symmetry); an explicit ``t`` (int or pair) as given.
    """
    if t is None or (isinstance(t, str) and t == "exact"):
        nt, nph = grid_shape(exact_resolution(list(orders), p))
        return nt, nph + (nph % 2)
    return grid_shape(t)


def gaunt_auto_kernel(nnz: int, lanes: int, llvm: bool = True) -> str:
    """What the Gaunt baselines' ``kernel="auto"`` picks: ``"unrolled"`` up to
    ``UNROLL_MAX_NNZ`` nonzeros, or on LLVM from ``UNROLL_MIN_LANES`` lanes on,
    else ``"loop"``."""
    if nnz <= baselines.UNROLL_MAX_NNZ:
        return "unrolled"
    if llvm and lanes >= baselines.UNROLL_MIN_LANES:
        return "unrolled"
    return "loop"


def check_order(n, name: str = "n") -> int:
    """``n`` as a positive int, else an error naming ``name``."""
    if isinstance(n, bool) or not hasattr(n, "__index__"):
        raise TypeError(f"{name}: SH order must be a positive integer, got {n!r}")
    n = int(n)
    if n < 1:
        raise ValueError(f"{name}: SH order must be >= 1, got {n}")
    return n


def gaunt_tensor(n1: int, n2: int, p: int):
    """The real Gaunt tensor of the baselines (cached there): building it before a
    timing keeps host-side table construction out of it."""
    return baselines.gaunt_tensor(n1, n2, p)


def gaunt_nnz(n1: int, n2: int, p: int) -> int:
    """Nonzeros of the real Gaunt tensor for orders (n1, n2) -> p."""
    return int(gaunt_tensor(n1, n2, p).nnz)
