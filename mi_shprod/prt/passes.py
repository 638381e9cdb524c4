r"""How one ``render()`` call of ``shprt`` is split into passes: at most
``max_wavefront`` camera samples are traced at once (bounded memory), each pass
with its own seed so that the passes' samples are independent."""
from __future__ import annotations


def passes(scene, sensor, spp, max_wavefront) -> list:
    """Samples per pixel of each pass: at most ``max_wavefront`` camera samples at once."""
    s = scene.sensors()[sensor] if isinstance(sensor, int) else sensor
    spp = int(spp) if spp else int(s.sampler().sample_count())
    if max_wavefront <= 0:
        return [spp]
    size = s.film().crop_size()
    pixels = max(1, int(size[0]) * int(size[1]))
    per = max(1, int(max_wavefront) // pixels)
    if per >= spp:
        return [spp]
    n = -(-spp // per)
    base, extra = divmod(spp, n)       # n near-equal passes
    return [base + (1 if i < extra else 0) for i in range(n)]


def pass_seed(seed: int, i: int) -> int:
    """Distinct, decorrelated seeds per pass (pass 0 keeps the caller's seed)."""
    return int(seed) if i == 0 else (int(seed) * 0x9E3779B1 + i * 0x85EBCA6B) & 0x7FFFFFFF
