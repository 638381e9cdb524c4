"""The exactness rule (mi_shprod/resolution.py) pinned from both sides.

The references are independent of the package's SH and grid code: real SH from
scipy (``reference.real_sh_scipy``), Gauss–Legendre nodes from
``scipy.special.roots_legendre`` and a high-resolution quadrature for the true
product. For each case the grid the rule names must reproduce the order-p
truncation of the product to rounding, and each one-step-smaller grid (one fewer
θ node, one fewer φ node, and the parameter ``t - 1``) must miss it for generic
inputs: so the rule is the smallest exact grid, not merely an exact one.
``full_order`` is checked against the highest band the product actually has, and
``round_trip_order`` against the largest order whose analysis Gram matrix on the
grid is the identity.
"""
import math

import numpy as np
import pytest
from scipy.special import roots_legendre

from mi_shprod import resolution as res
from reference import real_sh_scipy

RNG = np.random.default_rng(20260311)
EXACT = 1e-11          # relative error of an exact rule (float64 rounding)
INEXACT = 1e-6         # a missing node leaves far more than this for random inputs


def grid(nt, nph):
    """Tensor grid: θ from ``nt`` Gauss–Legendre nodes, φ uniform; weights sum to 4π."""
    x, w = roots_legendre(nt)
    th = np.repeat(np.arccos(x), nph)
    ph = np.tile(2 * np.pi * np.arange(nph) / nph, nt)
    return th, ph, np.repeat(w, nph) * (2 * np.pi / nph)


def project_product(fs, p, nt, nph):
    """Order-p coefficients of Π f_i computed on the ``nt × nph`` grid."""
    th, ph, w = grid(nt, nph)
    G = np.ones_like(th)
    for f in fs:
        n = math.isqrt(f.size)
        G = G * (real_sh_scipy(n, th, ph) @ f)
    return (w * G) @ real_sh_scipy(p, th, ph)


def reference_product(fs, p):
    """The same on a grid far finer than any degree involved (band < 2·48)."""
    return project_product(fs, p, 48, 96)


def rel(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def rand_inputs(orders):
    return [RNG.uniform(-1, 1, n * n) for n in orders]


# (orders, p): k = 1..3, p from 1 to n_G, even and odd t
CASES = [((3,), 3), ((4,), 2), ((2, 3), 1), ((2, 3), 2), ((2, 3), 4), ((3, 3, 2), 1),
         ((3, 3, 2), 3), ((3, 3, 2), 6), ((4, 5), 8), ((5, 2), 3), ((1, 4), 4)]


# --------------------------------------------------------------------------- full_order
@pytest.mark.parametrize("orders", [(1,), (4,), (2, 3), (3, 3, 2), (1, 1, 5), (4, 1)])
def test_full_order_is_the_products_band_limit(orders):
    """n_G is one more than the highest band the product of generic inputs has."""
    fs = rand_inputs(orders)
    L = sum(orders) + 2                             # beyond any band the product can have
    g = reference_product(fs, L)
    band = np.array([np.linalg.norm(g[l * l:(l + 1) ** 2]) for l in range(L)])
    top = int(np.flatnonzero(band > 1e-8 * band.max()).max())
    assert res.full_order(orders) == top + 1
    assert band[top + 1:].max() < 1e-11 * band.max()


def test_full_order_refuses_bad_orders():
    with pytest.raises(ValueError, match=r"^orders: need at least one input order$"):
        res.full_order([])
    with pytest.raises(ValueError, match=r"orders\[1\]"):
        res.full_order([3, 0])
    with pytest.raises(TypeError, match=r"orders\[0\]"):
        res.full_order([2.5])
    assert res.full_order(np.array([3, 4])) == 6


# --------------------------------------------------------------------------- exact_resolution / grid_shape
@pytest.mark.parametrize("orders, p", CASES)
def test_exact_resolution_is_the_smallest_exact_grid(orders, p):
    fs = rand_inputs(orders)
    ref = reference_product(fs, p)
    t = res.exact_resolution(orders, p)
    assert isinstance(t, int)
    nt, nph = res.grid_shape(t)
    assert rel(project_product(fs, p, nt, nph), ref) < EXACT
    # one θ node fewer, one φ node fewer, and the next smaller parameter all miss it
    smaller = [(nt, nph - 1)] + ([(nt - 1, nph)] if nt > 1 else [])
    if t > 1:
        smaller.append(res.grid_shape(t - 1))
    for g in smaller:
        assert rel(project_product(fs, p, *g), ref) > INEXACT, g


def test_exact_resolution_examples_of_the_paper():
    """Paper Table 1 (c)-(e): t = 3n - 2 for two or three order-n inputs at p = n or 1,
    and t = 4n - 3 for two inputs at p = 2n - 1."""
    assert res.exact_resolution((10, 10), 10) == 28
    assert res.exact_resolution((10, 10, 10), 1) == 28
    assert res.exact_resolution((10, 10), 19) == 37


@pytest.mark.parametrize("t", list(range(1, 40)) + [res.MAX_T - 1, res.MAX_T])
def test_grid_shape_is_ceil_half(t):
    assert res.grid_shape(t) == (math.ceil(t / 2), t)
    assert res.grid_shape(np.int64(t)) == (math.ceil(t / 2), t)


def test_grid_shape_accepts_and_validates_pairs():
    assert res.grid_shape((3, 7)) == (3, 7)
    assert res.grid_shape([res.MAX_T, 1]) == (res.MAX_T, 1)
    assert type(res.grid_shape((np.int32(2), 5))[0]) is int
    with pytest.raises(ValueError, match=r"t: a resolution pair must be \(n_theta, n_phi\), got \(1, 2, 3\)"):
        res.grid_shape((1, 2, 3))
    with pytest.raises(ValueError, match=r"t: a resolution pair"):
        res.grid_shape([4])
    with pytest.raises(ValueError, match=r"t\[0\] \(n_theta\): grid parameter must be in \[1, 4096\], got 0"):
        res.grid_shape((0, 4))
    with pytest.raises(ValueError, match=r"t\[1\] \(n_phi\): grid parameter must be in \[1, 4096\], got 4097"):
        res.grid_shape((4, 4097))
    with pytest.raises(TypeError, match=r"t\[1\] \(n_phi\): grid parameter must be an integer >= 1, got 2\.0"):
        res.grid_shape((4, 2.0))


@pytest.mark.parametrize("bad, exc, msg", [
    (0, ValueError, r"t: grid parameter must be in \[1, 4096\], got 0"),
    (-3, ValueError, r"t: grid parameter must be in \[1, 4096\], got -3"),
    (4097, ValueError, r"t: grid parameter must be in \[1, 4096\], got 4097"),
    (True, TypeError, r"t: grid parameter must be an integer >= 1, got True"),
    (3.0, TypeError, r"t: grid parameter must be an integer >= 1, got 3\.0"),
    ("5", TypeError, r"t: grid parameter must be an integer >= 1, got '5'"),
])
def test_grid_shape_refuses(bad, exc, msg):
    with pytest.raises(exc, match=msg):
        res.grid_shape(bad)


def test_max_t():
    assert res.MAX_T == 4096


# --------------------------------------------------------------------------- check_p
def test_check_p_accepts_1_to_nG():
    assert [res.check_p(p, (3, 4)) for p in range(1, 7)] == [1, 2, 3, 4, 5, 6]
    out = res.check_p(np.int64(2), (3, 4))
    assert out == 2 and type(out) is int
    assert res.exact_resolution((3, 4), np.int16(6)) == 11


@pytest.mark.parametrize("p, exc, msg", [
    (0, ValueError, r"p: output order must be in \[1, n_G=6\] for input orders \(3, 4\) "
                    r"\(n_G = sum\(n_i\) - k \+ 1\), got 0"),
    (7, ValueError, r"p: output order must be in \[1, n_G=6\] .* got 7$"),
    (-1, ValueError, r"got -1$"),
    (True, TypeError, r"p: output order must be an integer in \[1, n_G=6\], got True"),
    (2.0, TypeError, r"p: output order must be an integer in \[1, n_G=6\], got 2\.0"),
    ("2", TypeError, r"p: output order must be an integer in \[1, n_G=6\], got '2'"),
])
def test_check_p_refuses(p, exc, msg):
    with pytest.raises(exc, match=msg):
        res.check_p(p, [3, 4])
    with pytest.raises(exc, match=msg):
        res.exact_resolution([3, 4], p)


# --------------------------------------------------------------------------- round_trip_order
def analysis_exact_order(nt, nph, pmax=9):
    """Largest p whose analysis on the grid is exact: the Gram matrix of the order-p
    basis under the grid's weights is the identity (0 if not even p = 1 is)."""
    if nt < 1 or nph < 1:
        return 0
    th, ph, w = grid(nt, nph)
    Y = real_sh_scipy(pmax, th, ph)
    best = 0
    for p in range(1, pmax + 1):
        B = Y[:, :p * p]
        if np.abs(B.T @ (w[:, None] * B) - np.eye(p * p)).max() < 1e-12:
            best = p
        else:
            break
    return best


@pytest.mark.parametrize("nt", range(0, 8))
def test_round_trip_order_matches_the_analysis(nt):
    for nph in range(0, 14):
        assert res.round_trip_order(nt, nph) == analysis_exact_order(nt, nph), (nt, nph)
        assert type(res.round_trip_order(np.int64(nt), np.int64(nph))) is int
