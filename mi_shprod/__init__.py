"""mi_shprod: generalized spherical-harmonics products on spherical grids
for Mitsuba 3 and Dr.Jit (An et al. 2026, "Generalized Spherical Harmonics
Products using Spherical Grids").

Importing the package first makes sure Dr.Jit's LLVM backend gets a working
libLLVM (see :mod:`mi_shprod._llvm`), then exposes the math core.
"""
from . import _llvm

LIBLLVM_PATH = _llvm.configure()

from .sh import eval_sh, sh_index, sh_lm  # noqa: E402
from .resolution import exact_resolution, full_order, grid_shape  # noqa: E402

__version__ = "0.1.0"
from .grid import SphGrid, gauss_legendre  # noqa: E402
from .product import product, product_integral, product_integral_channels  # noqa: E402
from . import integrator as _integrator  # registers 'shprt'
