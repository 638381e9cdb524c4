"""``python -m mi_shprod {render,demo,validate}``: see :mod:`mi_shprod.cli`."""
import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
