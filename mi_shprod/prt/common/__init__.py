"""The bottom stage of ``shprt``: what every other stage may use. Host data into
kernels (:mod:`.device`), user messages (:mod:`.logs`), O(1) change fingerprints
of Mitsuba objects (:mod:`.fingerprints`), the energy rule of ``auto`` orders
(:mod:`.spectra`) and the integrator's error types (:mod:`.errors`)."""
