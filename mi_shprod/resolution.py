"""The exactness rule: which grid makes a generalized SH product exact.

For k band-limited inputs of orders n_1..n_k the product has full order
``n_G = sum(n_i) - k + 1`` (paper Eq. 15, Appendix A). Its order-p truncation
is computed *exactly* on a SphGrid with (paper Eq. 41, Appendix B-C)::

    N_theta >= ceil((n_G + p - 1) / 2),   N_phi >= n_G + p - 1.

A single parameter t sets both (paper Eq. 42): ``N_theta = ceil(t/2)``,
``N_phi = t``; so ``t = n_G + p - 1`` is the smallest exact grid and smaller t
is the approximate variant (paper Table 1 (a)/(b)). The bound is tight for
generic inputs.

A plain grid round trip (analysis of one order-p function, k = 1, n_G = p) is
therefore exact for ``N_theta >= p`` and ``N_phi >= 2p - 1``:
:func:`round_trip_order` is the largest such p of a grid. (θ: the analysis
integrates ``C_l^m C_l'^m``, a polynomial of degree ``l + l' <= 2p - 2`` in
``cos θ``, which N_theta Gauss–Legendre nodes integrate exactly up to degree
``2 N_theta - 1``; φ: ``cos/sin`` of frequencies ``|m ± m'| <= 2p - 2`` stay
orthogonal on ``N_phi`` uniform nodes while ``2p - 2 < N_phi``.)
``SphGrid.inverse(values, p, exact=True)`` refuses a larger p.
"""
from __future__ import annotations

from .sh import check_order

MAX_T = 4096   # largest grid parameter / N_theta / N_phi accepted


def full_order(orders) -> int:
    """n_G = sum(n_i) - k + 1 (paper Eq. 15)."""
    orders = [check_order(n, f"orders[{i}]") for i, n in enumerate(orders)]
    if not orders:
        raise ValueError("orders: need at least one input order")
    return sum(orders) - len(orders) + 1


def check_p(p, orders) -> int:
    nG = full_order(orders)
    if isinstance(p, bool) or not isinstance(p, int) and not hasattr(p, "__index__"):
        raise TypeError(f"p: output order must be an integer in [1, n_G={nG}], got {p!r}")
    p = int(p)
    if p < 1 or p > nG:
        raise ValueError(f"p: output order must be in [1, n_G={nG}] for input orders "
                         f"{tuple(orders)} (n_G = sum(n_i) - k + 1), got {p}")
    return p


def exact_resolution(orders, p: int) -> int:
    """Smallest grid parameter t = n_G + p - 1 that makes the product exact."""
    p = check_p(p, orders)
    return full_order(orders) + p - 1


def grid_shape(t) -> tuple[int, int]:
    """(N_theta, N_phi) = (ceil(t/2), t) for grid parameter t (paper Eq. 42).

    ``t`` may also be a ``(n_theta, n_phi)`` pair, returned validated.
    """
    if isinstance(t, (tuple, list)):
        if len(t) != 2:
            raise ValueError(f"t: a resolution pair must be (n_theta, n_phi), got {t!r}")
        nt = _check_pos(t[0], "t[0] (n_theta)")
        nph = _check_pos(t[1], "t[1] (n_phi)")
        return nt, nph
    t = _check_pos(t, "t")
    return (t + 1) // 2, t


def _check_pos(v, name) -> int:
    if isinstance(v, bool) or not hasattr(v, "__index__"):
        raise TypeError(f"{name}: grid parameter must be an integer >= 1, got {v!r}")
    v = int(v)
    if v < 1 or v > MAX_T:
        raise ValueError(f"{name}: grid parameter must be in [1, {MAX_T}], got {v}")
    return v


def round_trip_order(n_theta: int, n_phi: int) -> int:
    """Largest order p whose SH -> grid -> SH round trip (the analysis of an order-p
    function) is exact on an ``n_theta × n_phi`` grid: ``min(N_theta, ⌊(N_phi + 1)/2⌋)``
    (0 when the grid resolves no order; see the module docstring)."""
    return max(0, min(int(n_theta), (int(n_phi) + 1) // 2))
