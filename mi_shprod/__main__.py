"""Command line: ``python -m mi_shprod render SCENE.xml [...]`` and ``python -m mi_shprod demo``."""
from __future__ import annotations

import argparse
import sys


def _props(items):
    """``--set NAME=VALUE`` items, typed by the property table."""
    from .prt.properties import convert
    out = {}
    for it in items or []:
        if "=" not in it:
            raise SystemExit(f"mi_shprod: --set expects NAME=VALUE, got {it!r}")
        k, v = it.split("=", 1)
        try:
            out[k.strip()] = convert(k.strip(), v)
        except ValueError as ex:
            raise SystemExit(f"mi_shprod: --set {it}: {ex}") from None
    return out


def _positive_int(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer (>= 1), got {v}")
    return v


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mi_shprod",
                                 description="SH PRT rendering with generalized SH products (Mitsuba 3).")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("render", help="render a scene file with the shprt integrator")
    r.add_argument("scene", help="Mitsuba scene XML")
    r.add_argument("-o", "--output", help="output EXR (a PNG is written next to it); default out/<scene>.exr")
    r.add_argument("--spp", type=_positive_int, help="samples per pixel >= 1 (default: the scene's sampler)")
    r.add_argument("--variant", help="Mitsuba variant (default: cuda_ad_rgb if available, else llvm_ad_rgb)")
    r.add_argument("--reference", action="store_true",
                   help="also render path (max_depth=2) and print relative MSE, PSNR and speed ratio")
    r.add_argument("--ref-spp", type=_positive_int, default=1024, help="reference samples per pixel (default 1024)")
    r.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="shprt property, e.g. --set brdf_orders='teapot:11' --set method=gaunt "
                        "(replaces the scene's integrator)")
    r.add_argument("-q", "--quiet", action="store_true")
    d = sub.add_parser("demo", help="render the default scene and compare with the path tracer")
    d.add_argument("--spp", type=_positive_int, default=16)
    d.add_argument("--ref-spp", type=_positive_int, default=1024)
    d.add_argument("--variant")
    d.add_argument("-o", "--output")
    a = ap.parse_args(argv)
    from . import render as R
    if a.cmd == "render":
        R.render_file(a.scene, out=a.output, spp=a.spp, variant=a.variant, reference=a.reference,
                      ref_spp=a.ref_spp, props=_props(a.set), quiet=a.quiet)
    else:
        R.demo(spp=a.spp, ref_spp=a.ref_spp, variant=a.variant, out=a.output)
    return 0


if __name__ == "__main__":
    sys.exit(main())
