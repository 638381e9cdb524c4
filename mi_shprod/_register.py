"""Register the ``shprt`` integrator with Mitsuba without importing Mitsuba.

The maths core must not import Mitsuba, yet ``import mi_shprod`` has always made
``<integrator type="shprt">`` available. So: if ``mitsuba`` is already imported,
import :mod:`mi_shprod.prt` (which registers) now; otherwise install a one-shot
import hook that does it right after the first ``import mitsuba`` finishes.

This is the one import from the core up into :mod:`mi_shprod.prt`. It is made
only inside :func:`_register` (never while the core itself is imported), and
``tests/tooling/test_layers.py`` lists it as its one sanctioned upward edge.
"""
from __future__ import annotations

import importlib.abc
import importlib.machinery
import sys


def _register():
    import importlib
    importlib.import_module("mi_shprod.prt")


class _AfterLoader(importlib.abc.Loader):
    """Delegates to Mitsuba's own loader, then registers ``shprt``."""

    def __init__(self, loader):
        self.loader = loader

    def create_module(self, spec):
        return self.loader.create_module(spec)

    def exec_module(self, module):
        self.loader.exec_module(module)
        _register()


class _MitsubaHook(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name != "mitsuba":
            return None
        uninstall()
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is None or spec.loader is None:
            return None
        spec.loader = _AfterLoader(spec.loader)
        return spec


_HOOK = _MitsubaHook()


def uninstall():
    if _HOOK in sys.meta_path:
        sys.meta_path.remove(_HOOK)


def when_mitsuba_loads():
    if "mitsuba" in sys.modules:
        _register()
    elif _HOOK not in sys.meta_path:
        sys.meta_path.insert(0, _HOOK)
