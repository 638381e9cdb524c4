"""The transfer stage of ``shprt``: what maps the lighting to a shading point's
exitant radiance besides the lighting itself. Visibility (:mod:`.visibility`:
per vertex, on a (u, v) grid or cast at render time), BSDF lobes
(:mod:`.brdf`), rigid poses of moving shapes (:mod:`.rigid`), their occlusion
fields (:mod:`.oof`) and the content keys of cached transfer (:mod:`.keys`).
Imports only :mod:`mi_shprod.prt.common` and the maths core."""
