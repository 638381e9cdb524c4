"""The Mitsuba layer: the ``shprt`` PRT integrator, in the stages a frame passes
through. Everything that imports Mitsuba lives here; importing this package
registers ``shprt`` for the active variant and for every variant set later.

Each stage imports only the stages below it (``tests/tooling/test_layers.py``):

| stage | holds |
|---|---|
| :mod:`.integrator` | the plugin class, its documentation, registration, render passes |
| :mod:`.transfer_io` | export / import of per-vertex transfer vectors |
| :mod:`.shading` | a frame's plan turned into radiance: pixels, vertices, fields, direct terms, AOVs |
| :mod:`.plan` | properties, order rules and caps, typed changes, the frame plan, the summary |
| :mod:`.lighting` | emitters, SH projection and relighting, direct lights and suns |
| :mod:`.transfer` | visibility, BSDF lobes, rigid poses, occlusion fields, cache keys |
| :mod:`.common` | device uploads, messages, fingerprints, the energy rule, errors |
"""
from . import integrator  # noqa: F401  (registers 'shprt')
from .integrator import integrator_class, register  # noqa: F401
