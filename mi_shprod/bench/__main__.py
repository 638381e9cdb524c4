"""``python -m mi_shprod.bench <command> [options]``: benchmark dispatcher.

To add a command, write ``mi_shprod/bench/<name>.py`` with ``main(argv) -> int``
and register it in :data:`COMMANDS` (module path, one-line help). The chosen
module is imported only when its command runs, and nothing here (nor
``import mi_shprod``) loads drjit, so a command can configure Dr.Jit (e.g. its
kernel cache folder) before drjit is imported.
"""
from __future__ import annotations

import importlib
import sys

COMMANDS = {
    "products": ("mi_shprod.bench.products",
                 "timings of the truncated triple product and triple product integral "
                 "(SphGrid, Gaunt, recursive, numpy) vs SH order"),
    "tradeoff": ("mi_shprod.bench.tradeoff",
                 "paper Fig. 5: relative error and runtime vs the grid parameter t (+ multiple products up to k = 8)"),
    "render": ("mi_shprod.bench.render",
               "shprt render time (precompute, steady shading) and error vs path over orders/t/method; "
               "Pareto front; FPS at the paper's settings"),
    "relight": ("mi_shprod.bench.relight",
                "FPS while the envmap rotates (paper Table 2a: ~45k vertices at n = 10, ~99k at n = 15; "
                "diffuse/glossy, pixel/vertex shading, sphgrid/gaunt), relit vs warm frame"),
    "dynamic": ("mi_shprod.bench.dynamic",
                "FPS while shadow-field objects move (paper Table 2b/c: k = 4..6 inputs, n = 9..15; exact / "
                "approximate (t = 3n-2) sphgrid, recursive), moved vs reshaded frame, error vs exact"),
    "indirect": ("mi_shprod.bench.indirect",
                 "interreflection (max_depth 3..6, -1): transfer precompute time and memory (bytes per node, "
                 "peak host RSS per fresh process) at ~36k and ~100k vertices; warm and relit frames vs direct only"),
    "stability": ("mi_shprod.bench.stability",
                  "float32 vs float64 error of round trips and products up to n = 64 (where float32 breaks down)"),
    "fit-lighting": ("mi_shprod.bench.fit_lighting",
                     "inverse lighting: time to a lighting error, shprt + fit_lighting (SH coefficients) vs "
                     "prb optimising an envmap bitmap, on path-traced views of a scanned-like mesh"),
    "cuda-check": ("mi_shprod.bench.cuda_check",
                   "exactness cases + product benchmark on the CUDA backend (JSON); exits 0 without a GPU"),
}


def usage() -> str:
    w = max(len(c) for c in COMMANDS)
    lines = ["usage: python -m mi_shprod.bench <command> [options]   (<command> --help for its options)",
             "", "commands:"]
    lines += [f"  {c.ljust(w)}  {h}" for c, (_, h) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0 if argv else 2
    cmd, rest = argv[0], argv[1:]
    if cmd not in COMMANDS:
        print(f"unknown command {cmd!r}\n\n{usage()}", file=sys.stderr)
        return 2
    mod = importlib.import_module(COMMANDS[cmd][0])
    return int(mod.main(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
