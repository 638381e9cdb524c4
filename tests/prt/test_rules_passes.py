"""How one ``render()`` call is split into passes (mi_shprod/prt/passes.py).

The split is checked against its contract, computed here from first principles
for every case: the passes add up to the requested samples per pixel (or the
sampler's count when none is requested); no pass traces more than
``max_wavefront`` camera samples (unless a single sample per pixel already does,
then one sample per pass); no split with fewer passes could respect that bound;
passes differ by at most one sample. Seeds: pass 0 keeps the caller's seed, the
others are distinct from each other and from small caller seeds, in
``[0, 2^31)``, the same on every call, and a bijection of the seed (for a fixed
pass) and of the pass (for a fixed seed) modulo 2^31. A Mitsuba scene checks that the
sensor's film crop and sampler are read as Mitsuba exposes them.
"""
import math

import pytest

from mi_shprod.prt.passes import pass_seed, passes


class Film:
    def __init__(self, crop):
        self._crop = crop

    def crop_size(self):
        return self._crop

    def size(self):                      # deliberately different from the crop
        return (self._crop[0] + 17, self._crop[1] + 5)


class Sampler:
    def __init__(self, n):
        self.n = n

    def sample_count(self):
        return self.n


class Sensor:
    def __init__(self, crop, spp):
        self._film, self._sampler = Film(crop), Sampler(spp)

    def film(self):
        return self._film

    def sampler(self):
        return self._sampler


class Scene:
    def __init__(self, *sensors):
        self._sensors = list(sensors)

    def sensors(self):
        return self._sensors


def check_split(split, spp, pixels, wavefront):
    """The contract, from first principles."""
    assert all(isinstance(n, int) and n >= 1 for n in split), split
    assert sum(split) == spp
    per = max(1, wavefront // max(1, pixels))          # samples per pixel a pass may take
    assert max(split) <= per
    assert len(split) == math.ceil(spp / per)          # no fewer passes could respect the bound
    assert max(split) - min(split) <= 1


@pytest.mark.parametrize("crop", [(1, 1), (4, 3), (16, 16), (37, 11), (640, 480)])
@pytest.mark.parametrize("spp", [1, 2, 3, 7, 16, 64, 100, 257])
@pytest.mark.parametrize("wavefront", [1, 5, 12, 13, 100, 1024, 1 << 20])
def test_split_respects_the_contract(crop, spp, wavefront):
    pixels = crop[0] * crop[1]
    split = passes(Scene(Sensor(crop, 999)), 0, spp, wavefront)
    check_split(split, spp, pixels, wavefront)


def test_split_examples():
    s = Scene(Sensor((10, 10), 4))
    assert passes(s, 0, 8, 800) == [8]                 # 8 spp x 100 px = 800: one pass
    assert passes(s, 0, 9, 800) == [5, 4]              # 900 > 800: two, larger first
    assert passes(s, 0, 10, 300) == [3, 3, 2, 2]       # 3 spp per pass at most
    assert passes(s, 0, 3, 99) == [1, 1, 1]            # fewer than one spp fits: 1 per pass
    assert passes(Scene(Sensor((1, 1), 4)), 0, 5, 2) == [2, 2, 1]


def test_spp_from_the_sampler_when_not_given():
    s = Scene(Sensor((8, 8), 12))
    for spp in (0, None):
        assert passes(s, 0, spp, 1 << 20) == [12]
        assert passes(s, 0, spp, 64 * 5) == [4, 4, 4]
    assert passes(s, 0, 3, 1 << 20) == [3]             # a given spp wins over the sampler's
    assert passes(s, 0, 4.0, 1 << 20) == [4]


def test_sensor_by_index_or_object():
    a, b = Sensor((4, 4), 2), Sensor((100, 100), 2)
    s = Scene(a, b)
    assert passes(s, 0, 8, 64) == [4, 4]
    assert passes(s, 1, 8, 64) == [1] * 8
    assert passes(s, b, 8, 64) == [1] * 8              # a sensor object is used as it is
    assert passes(s, a, 8, 64) == [4, 4]


@pytest.mark.parametrize("wavefront", [0, -1, -(1 << 20)])
def test_no_bound_renders_one_pass(wavefront):
    s = Scene(Sensor((640, 480), 4))
    assert passes(s, 0, 4096, wavefront) == [4096]
    assert passes(s, 0, 0, wavefront) == [4]


def test_empty_crop_counts_as_one_pixel():
    """A zero-area crop must not divide by zero: it is taken as one pixel."""
    assert passes(Scene(Sensor((0, 7), 1)), 0, 9, 4) == [3, 3, 3]


def test_wavefront_taken_as_int():
    assert passes(Scene(Sensor((2, 2), 1)), 0, 6, 8.9) == [2, 2, 2]


# --------------------------------------------------------------------------- seeds
@pytest.mark.parametrize("seed", [0, 1, 7, 12345, (1 << 31) - 1])
def test_pass_zero_keeps_the_callers_seed(seed):
    assert pass_seed(seed, 0) == seed
    assert type(pass_seed(float(seed) if seed < 1 << 20 else seed, 0)) is int


def test_seeds_distinct_in_range_and_reproducible():
    for seed in (0, 1, 2, 99, 2 ** 31 - 1, 2 ** 40 + 3):
        got = [pass_seed(seed, i) for i in range(1, 4097)]
        assert all(type(s) is int and 0 <= s < 2 ** 31 for s in got)
        assert len(set(got)) == len(got)
        assert seed not in got
        assert got == [pass_seed(seed, i) for i in range(1, 4097)]


def test_seeds_are_a_bijection_of_the_seed_and_of_the_pass():
    """For a fixed pass, caller seeds distinct modulo 2^31 get distinct pass seeds, and
    for a fixed seed every pass gets its own, over the whole range: no two inputs
    differing by any power of two (where a hash whose multipliers share a factor 2
    would first collide) share a seed."""
    for k in range(31):
        for x in (0, 1, 12345, 2 ** 31 - 1 - 2 ** k):
            for i in (1, 2, 77):
                assert pass_seed(x, i) != pass_seed(x + 2 ** k, i), (x, k, i)
            for s in (0, 5):
                assert pass_seed(s, x + 1) != pass_seed(s, x + 1 + 2 ** k), (s, x, k)


def test_seeds_of_nearby_callers_do_not_overlap():
    """Renders with seeds 0..63 (e.g. accumulated by a caller) share no pass seed with
    each other, nor with any of those caller seeds."""
    callers = range(64)
    seen = set(callers)
    n = 0
    for s in callers:
        for i in range(1, 64):
            seen.add(pass_seed(s, i))
            n += 1
    assert len(seen) == 64 + n


# --------------------------------------------------------------------------- with Mitsuba
def test_mitsuba_sensor_crop_and_sampler(mi_variant):
    mi = mi_variant
    scene = mi.load_dict({
        "type": "scene",
        "sensor": {"type": "perspective",
                   "film": {"type": "hdrfilm", "width": 40, "height": 30,
                            "crop_width": 10, "crop_height": 6, "crop_offset_x": 3, "crop_offset_y": 2},
                   "sampler": {"type": "independent", "sample_count": 11}},
    })
    check_split(passes(scene, 0, 0, 60 * 4), 11, 60, 60 * 4)
    assert passes(scene, 0, 0, 60 * 4) == [4, 4, 3]
    assert passes(scene, scene.sensors()[0], 5, 1 << 20) == [5]
