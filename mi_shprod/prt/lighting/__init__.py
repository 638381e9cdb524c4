"""The lighting stage of ``shprt``: which emitters a scene has and how to read them
(:mod:`.emitters`), their SH projection and its reuse under rotation and scale
(:mod:`.projection`), and the direct terms SH does not carry: directional lights,
suns split off an envmap or a ``sunsky`` (:mod:`.direct`). Imports only
:mod:`mi_shprod.prt.common` and the maths core."""
