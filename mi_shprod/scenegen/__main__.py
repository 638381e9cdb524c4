"""``python -m mi_shprod.scenegen [--out DIR]``: regenerate scenes/assets/."""
import argparse

import mi_shprod  # noqa: F401  (selects a working libLLVM before mitsuba/drjit)

from . import ASSETS_DIR, generate_all


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m mi_shprod.scenegen",
                                 description="Regenerate the procedural scene assets.")
    ap.add_argument("--out", default=str(ASSETS_DIR), help="output folder (default: %(default)s)")
    args = ap.parse_args(argv)
    print(f"writing assets to {args.out}")
    generate_all(args.out)


if __name__ == "__main__":
    main()
