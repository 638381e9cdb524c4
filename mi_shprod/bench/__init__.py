"""Benchmarks of mi_shprod: ``python -m mi_shprod.bench <command> [options]``.

Each command lives in its own module of this package and is registered in
:data:`mi_shprod.bench.__main__.COMMANDS`; a module provides ``main(argv) -> int``
(and ideally ``build_parser()``). Modules must not import drjit at import time
(neither do ``import mi_shprod`` and the dispatcher): benchmarks that time first
calls set ``DRJIT_CACHE_DIR`` before drjit loads
(:func:`mi_shprod.bench.common.fresh_kernel_cache`), in this process; nothing
re-executes the interpreter.

Support modules: :mod:`.common` (environment, timers, tables), :mod:`.flops`
(flop counts from the traced kernel), :mod:`.api` (the core functions the
benchmarks use, through the public API), :mod:`.inputs` (rendering-like inputs);
``*_report`` / ``*_plots`` / ``*_sweep`` modules hold a command's tables, figures
and measurements.
"""
