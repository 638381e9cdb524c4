"""The shading stage of ``shprt``: a frame's plan turned into radiance. Camera hits
(:mod:`.pixel`), the per-vertex colours of ``shading='vertex'`` (:mod:`.vertex`),
the dynamic shapes' fields joining the product (:mod:`.fields`), the exact
direct terms at the hits (:mod:`.direct`) and the AOVs (:mod:`.aovs`). Imports
the plan and the stages below it."""
