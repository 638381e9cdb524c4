"""User-facing messages of the ``shprt`` integrator and of the disk cache.

Warnings of :func:`warn` go to both Python's ``logging`` (logger ``mi_shprod``, so
tests and applications can capture them) and Mitsuba's own logger at ``Warn``
level (so a Mitsuba user sees them where Mitsuba's warnings appear).
Informational notes only go to ``logging`` at ``INFO``; :func:`error` says an
error about to be raised through Mitsuba's appenders too.

The disk cache (:mod:`mi_shprod.diskcache`, maths core: no Mitsuba) logs its
warnings (a corrupt entry recomputed, a bad ``$MI_SHPROD_CACHE_MAX_MB``, the cache
turned off) to the Python logger ``mi_shprod.cache`` only. Importing this module
installs, once, a handler on that logger (:class:`CacheForward`) that passes
WARNING and above on to Mitsuba's logger at ``Warn`` when a Mitsuba variant is set,
else to stderr. Each message is shown once: the handler sits on
``mi_shprod.cache`` alone (not on ``mi_shprod``, whose messages :func:`warn`
forwards itself), and the ``mi_shprod`` logger's NullHandler keeps Python's "last
resort" stderr copy away. Records still propagate to ``mi_shprod`` and the root
logger, so ``caplog`` and an application's own logging configuration see them too.
"""
from __future__ import annotations

import logging
import sys

log = logging.getLogger("mi_shprod")
if not any(isinstance(h, logging.NullHandler) for h in log.handlers):
    log.addHandler(logging.NullHandler())   # no "last resort" copy on stderr: Mitsuba prints warnings
CACHE_LOGGER = "mi_shprod.cache"


def _mitsuba_warn(msg: str) -> bool:
    """``msg`` at Mitsuba's ``Warn`` level where Mitsuba is imported and a variant is
    set (never at ``Error``: ``mi.Log`` raises there); whether it was sent."""
    mi = sys.modules.get("mitsuba")     # never import Mitsuba just to print a warning
    try:
        if mi is None or mi.variant() is None:
            return False
        mi.Log(mi.LogLevel.Warn, msg)
        return True
    except (AttributeError, RuntimeError):  # pragma: no cover - a partly initialised Mitsuba
        return False


def warn(msg: str):
    log.warning("%s", msg)
    _mitsuba_warn(msg)


def note(msg: str):
    log.info("%s", msg)


#: whether :func:`error` also writes to Mitsuba's appenders; a caller that prints
#: the error itself (the command line, one line on stderr) turns it off
echo_errors = True


def error(msg: str):
    """An error about to be raised, said where a Mitsuba user looks: Python's
    ``logging`` at ERROR, and (``echo_errors``) Mitsuba's appenders at ``Error``
    (``mi.Log`` at ``Error`` would raise), because ``mi.render`` wraps an
    integrator's exception in ``drjit.custom(...) (see above)`` and the real
    message would otherwise only be the exception's ``__cause__``."""
    log.error("%s", msg)
    mi = sys.modules.get("mitsuba")
    if not echo_errors or mi is None:
        return
    try:
        logger = mi.logger()
        for i in range(logger.appender_count()):
            logger.appender(i).append(mi.LogLevel.Error, msg)
    except (AttributeError, RuntimeError):  # pragma: no cover - no logger
        pass


class CacheForward(logging.Handler):
    """WARNING and above of the ``mi_shprod.cache`` logger to Mitsuba's logger (a
    variant set) or to stderr (``mi_shprod: warning: ...``)."""

    def __init__(self):
        super().__init__(logging.WARNING)

    def emit(self, record):
        try:
            msg = record.getMessage()
            if not _mitsuba_warn(msg):
                sys.stderr.write(f"mi_shprod: warning: {msg}\n")
                sys.stderr.flush()
        except Exception:  # noqa: BLE001 - logging's own contract: report, never raise
            self.handleError(record)


def install_cache_forward() -> CacheForward:
    """The one :class:`CacheForward` of the ``mi_shprod.cache`` logger, added if it has
    none (a module reload finds the one already there: no second copy of a message)."""
    cache_log = logging.getLogger(CACHE_LOGGER)
    for h in cache_log.handlers:
        if type(h).__name__ == CacheForward.__name__ and type(h).__module__ == __name__:
            return h
    h = CacheForward()
    cache_log.addHandler(h)
    return h


install_cache_forward()
