"""The order and property parsers of ``shprt`` (``mi_shprod.prt.plan.orders``), pinned:
each accepted range at its bounds and one past them, every accepted spelling, and
the whole error message (it names the property and what is accepted). Pure, no
rendering: these are the tests ``make mutants`` runs for the module."""
import re

import numpy as np
import pytest

from mi_shprod.prt.plan import orders as O
from mi_shprod.prt.common.errors import PropertyError
from mi_shprod.sh import MAX_ORDER

LIMIT = min(MAX_ORDER, O.PRT_MAX_ORDER)


def _msg(fn, *a, **k):
    with pytest.raises(PropertyError) as ex:
        fn(*a, **k)
    return str(ex.value)


def test_order_limit_is_32():
    assert O.PRT_MAX_ORDER == 32 and LIMIT == 32


@pytest.mark.parametrize("value,want", [(1, 1), (LIMIT, LIMIT), ("7", 7), (" +7 ", 7), ("AUTO", None),
                                        (" auto ", None), (np.int64(5), 5), (5.0, 5), ("32", 32)])
def test_parse_order_accepts(value, want):
    got = O.parse_order(value, "light_order")
    assert got == want and (got is None or type(got) is int)


def test_parse_order_bounds_and_messages():
    over = _msg(O.parse_order, LIMIT + 1, "brdf_order")
    assert over == (f"shprt: property 'brdf_order' must be an SH order in [1, {LIMIT}] (order n = bands "
                    f"l = 0..n-1; orders above {LIMIT} are refused: their kernels take minutes to compile), "
                    f"got {LIMIT + 1}")
    assert _msg(O.parse_order, 0, "x").endswith("got 0") and "in [1, 32]" in _msg(O.parse_order, "0", "x")
    assert _msg(O.parse_order, -3, "x").endswith("got -3")
    assert _msg(O.parse_order, "33", "x").endswith("got 33")
    assert _msg(O.parse_order, "seven", "visibility_order") == (
        "shprt: property 'visibility_order' must be an integer SH order >= 1 or 'auto', got 'seven'")
    assert _msg(O.parse_order, "auto", "oof", allow_auto=False) == (
        "shprt: property 'oof' must be an integer SH order >= 1, got 'auto'")
    assert _msg(O.parse_order, 2.5, "n") == "shprt: property 'n' must be an integer SH order >= 1 or 'auto', got 2.5"
    assert _msg(O.parse_order, 2.5, "n", allow_auto=False) == (
        "shprt: property 'n' must be an integer SH order >= 1, got 2.5")
    assert _msg(O.parse_order, True, "n").endswith("got True")
    assert _msg(O.parse_order, None, "n").endswith("got None")
    assert _msg(O.parse_order, "-2", "n").endswith("got '-2'")


def test_parse_overrides():
    assert O.parse_overrides(None, "brdf_orders") == {}
    assert O.parse_overrides("", "brdf_orders") == {}
    assert O.parse_overrides(" teapot : 11 ;dragon:auto, , a:b:3", "brdf_orders") == \
        {"teapot": 11, "dragon": None, "a:b": 3}
    assert _msg(O.parse_overrides, 5, "brdf_orders") == (
        "shprt: property 'brdf_orders' must be a string 'shape_id:order, ...', got 5")
    assert _msg(O.parse_overrides, "teapot 11", "brdf_orders") == (
        "shprt: property 'brdf_orders': entry 'teapot 11' is not of the form 'shape_id:order' "
        "(e.g. 'teapot:11, dragon:5')")
    assert _msg(O.parse_overrides, " :3", "v") == "shprt: property 'v': entry ':3' has an empty shape id"
    assert _msg(O.parse_overrides, "a:3, a:4", "v") == "shprt: property 'v': shape id 'a' is given twice"
    assert _msg(O.parse_overrides, "a:33", "v").startswith("shprt: property 'v[a]' must be an SH order")


def test_parse_tolerance():
    assert O.parse_tolerance("0.01") == 0.01 and O.parse_tolerance(0.999) == 0.999
    assert _msg(O.parse_tolerance, 0.0) == ("shprt: property 'tolerance' must be in (0, 1) (the energy fraction "
                                            "an 'auto' order may miss), got 0.0")
    assert _msg(O.parse_tolerance, 1.0).endswith("got 1.0")
    assert _msg(O.parse_tolerance, "abc", "tol") == "shprt: property 'tol' must be a number in (0, 1), got 'abc'"
    assert _msg(O.parse_tolerance, None).endswith("got None")
    assert 1e-300 == O.parse_tolerance(1e-300)


def test_parse_grid_t():
    assert O.parse_grid_t("exact") is None and O.parse_grid_t(" EXACT ") is None
    assert O.parse_grid_t(1) == 1 and O.parse_grid_t("4096") == 4096 and O.parse_grid_t("+8") == 8
    assert O.parse_grid_t(np.int32(7)) == 7
    assert _msg(O.parse_grid_t, 0) == "shprt: property 'grid_t' must be in [1, 4096], got 0"
    assert _msg(O.parse_grid_t, 4097).endswith("got 4097")
    assert _msg(O.parse_grid_t, "fine", "t") == ("shprt: property 't' must be 'exact' or an integer grid "
                                                 "parameter t >= 1, got 'fine'")
    assert _msg(O.parse_grid_t, 8.0).endswith("got 8.0")
    assert _msg(O.parse_grid_t, True).endswith("got True")


def test_parse_choice():
    assert O.parse_choice(" Gaunt ", "method", ("sphgrid", "gaunt")) == "gaunt"
    assert _msg(O.parse_choice, "fast", "method", ("sphgrid", "gaunt")) == (
        "shprt: property 'method' must be one of sphgrid, gaunt; got 'fast'")


def test_parse_positive_int():
    assert O.parse_positive_int(" 12 ", "n") == 12 and O.parse_positive_int(1, "n") == 1
    assert O.parse_positive_int(1 << 30, "n") == 1 << 30
    assert O.parse_positive_int(np.int64(5), "n", lo=5, hi=5) == 5
    assert _msg(O.parse_positive_int, 0, "samples") == (
        f"shprt: property 'samples' must be an integer in [1, {1 << 30}], got 0")
    assert _msg(O.parse_positive_int, (1 << 30) + 1, "n").endswith(f"got {(1 << 30) + 1}")
    assert _msg(O.parse_positive_int, 4, "n", lo=5, hi=9) == "shprt: property 'n' must be an integer in [5, 9], got 4"
    assert _msg(O.parse_positive_int, 10, "n", lo=5, hi=9).endswith("got 10")
    assert _msg(O.parse_positive_int, True, "n").endswith("got True")
    assert _msg(O.parse_positive_int, "1.5", "n").endswith("got '1.5'")


def test_parse_id_list():
    assert O.parse_id_list(None, "pixel_visibility") == set()
    assert O.parse_id_list(" ALL ", "pixel_visibility") is True
    assert O.parse_id_list("", "p") == set()
    assert O.parse_id_list(" a, b;c ,, ", "p") == {"a", "b", "c"}
    assert _msg(O.parse_id_list, 3, "dynamic") == (
        "shprt: property 'dynamic' must be a string of shape ids or 'all', got 3")


def test_every_message_names_the_property():
    for fn, bad in ((O.parse_order, "x"), (O.parse_tolerance, "x"), (O.parse_grid_t, "x"),
                    (O.parse_overrides, 1), (O.parse_id_list, 1), (O.parse_positive_int, "x")):
        assert re.search(r"property 'the_prop'", _msg(fn, bad, "the_prop"))
