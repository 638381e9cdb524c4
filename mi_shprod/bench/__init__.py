"""Benchmarks of mi_shprod: ``python -m mi_shprod.bench <command> [options]``.

Each command lives in its own module of this package and is registered in
:data:`mi_shprod.bench.__main__.COMMANDS`; a module provides ``main(argv) -> int``
(and ideally ``build_parser()``). Modules must not import drjit at import time:
benchmarks that time first calls set ``DRJIT_CACHE_DIR`` before drjit loads
(:func:`mi_shprod.bench.common.fresh_kernel_cache`).
"""
