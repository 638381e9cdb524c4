"""The Mitsuba layer: the ``shprt`` PRT integrator and its precomputation.

Everything that imports Mitsuba lives here. Importing this package registers
``shprt`` for the active variant and for every variant set later.

| module | holds |
|---|---|
| :mod:`.integrator` | the plugin class, its documentation, registration, render passes |
| :mod:`.properties` | the one table of XML properties (name, type, default, parser, doc) |
| :mod:`.precompute` | :class:`PRTScene`: lighting, BRDF orders, visibility, caps, groups |
| :mod:`.shading` | shading camera rays with a PRTScene |
| :mod:`.summary` | the summary table and warnings |
| :mod:`.lighting`, :mod:`.visibility`, :mod:`.brdf`, :mod:`.orders` | the PRT components |
| :mod:`.cache`, :mod:`.changes`, :mod:`.logs` | disk cache, O(1) change detection, messages |
"""
from . import integrator  # noqa: F401  (registers 'shprt')
from .integrator import integrator_class, register  # noqa: F401
