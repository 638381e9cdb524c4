"""The plan stage of ``shprt``: the XML properties (:mod:`.properties`), the order
rules with their caps and overrides (:mod:`.orders`), the typed frame changes
(:mod:`.changes`), the per-frame plan that the shading reads (:mod:`.frame`), its
dynamic part (:mod:`.dynamic`) and the summary (:mod:`.summary`). Imports the
lighting and transfer stages below it, never the shading."""
