"""Baselines the SphGrid products are compared with (maths core: numpy and Dr.Jit, no Mitsuba).

* :mod:`.gaunt`: the sparse real Gaunt tensor ``G[i, j, k] = ∫ y_i y_j y_k dΩ``;
* :mod:`.recursive`: Gaunt-tensor products (Ng et al. 2004) and the recursive
  approximation of multiple products (paper Eq. 13), on numpy and Dr.Jit inputs;
* :mod:`.numpy_sphgrid`: the SphGrid product as plain numpy/BLAS matrix products.

The kernels' tuning constants (``UNROLL_MAX_NNZ``, ``CHUNK_TERMS``, ...) are
re-exported for reading; they act where they are defined, in :mod:`.recursive`.
"""
from .gaunt import GauntTensor, gaunt_tensor  # noqa: F401
from .numpy_sphgrid import np_flops, np_product, np_product_integral  # noqa: F401
from .recursive import (CHUNK_TERMS, KERNELS, LOOP_BLOCK, NUMPY_CHUNK, UNROLL_MAX_NNZ,  # noqa: F401
                        UNROLL_MIN_LANES, choose_kernel, gaunt_product, gaunt_triple_integral,
                        recursive_product)

__all__ = ["choose_kernel", "gaunt_product", "gaunt_triple_integral", "recursive_product", "gaunt_tensor", "GauntTensor",
           "np_product", "np_product_integral", "np_flops", "KERNELS", "UNROLL_MAX_NNZ",
           "UNROLL_MIN_LANES", "CHUNK_TERMS", "NUMPY_CHUNK", "LOOP_BLOCK"]
