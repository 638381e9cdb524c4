"""User-facing messages of the ``shprt`` integrator.

Warnings go to both Python's ``logging`` (logger ``mi_shprod``, so tests and
applications can capture them) and Mitsuba's own logger at ``Warn`` level (so a
Mitsuba user sees them where Mitsuba's warnings appear). Informational notes
only go to ``logging`` at ``INFO``.
"""
from __future__ import annotations

import logging

log = logging.getLogger("mi_shprod")
log.addHandler(logging.NullHandler())   # no "last resort" copy on stderr: Mitsuba prints warnings


def warn(msg: str):
    log.warning("%s", msg)
    try:
        import mitsuba as mi
        if mi.variant() is not None:
            mi.Log(mi.LogLevel.Warn, msg)
    except (ImportError, AttributeError, RuntimeError):  # pragma: no cover - no Mitsuba / no variant
        pass


def note(msg: str):
    log.info("%s", msg)
