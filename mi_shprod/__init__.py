"""mi_shprod: generalized spherical-harmonics products on spherical grids
for Mitsuba 3 and Dr.Jit (An et al. 2026, "Generalized Spherical Harmonics
Products using Spherical Grids").

Layers (the folder layout shows them):

* the maths core, this package's top-level modules (:mod:`.sh`, :mod:`.resolution`,
  :mod:`.quadrature`, :mod:`.kernel`, :mod:`.product`, :mod:`.forms`) and
  :mod:`.baselines`: Dr.Jit and numpy only, no Mitsuba;
* :mod:`.prt`: the ``shprt`` Mitsuba integrator and its precomputation;
* tooling: :mod:`.validation` (path-traced references, metrics, figures),
  :mod:`.cli` (``python -m mi_shprod``), :mod:`.bench`, :mod:`.scenegen`.

Importing the package first makes sure Dr.Jit's LLVM backend gets a working
libLLVM (see :mod:`mi_shprod._llvm`), then exposes the math core. It registers the
``shprt`` integrator with Mitsuba without importing Mitsuba itself: at once if
Mitsuba is already imported, else right after ``import mitsuba`` runs.
"""
from . import _llvm

LIBLLVM_PATH = _llvm.configure()

from .sh import eval_sh, sh_index, sh_lm  # noqa: E402
from .resolution import exact_resolution, full_order, grid_shape  # noqa: E402
from .quadrature import SphGrid, gauss_legendre  # noqa: E402
from .product import kernel_grid, product, product_integral, product_integral_channels  # noqa: E402
from .rotation import sh_rotate, sh_rotation  # noqa: E402
from . import _register  # noqa: E402

__version__ = "0.1.0"
__all__ = ["eval_sh", "sh_index", "sh_lm", "exact_resolution", "full_order", "grid_shape",
           "SphGrid", "gauss_legendre", "kernel_grid", "product", "product_integral", "product_integral_channels",
           "sh_rotation", "sh_rotate",
           "LIBLLVM_PATH", "__version__"]

_register.when_mitsuba_loads()
