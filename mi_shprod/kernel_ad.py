r"""Derivatives of the SphGrid kernel as a Dr.Jit ``CustomOp`` (forward and reverse).

The kernel (:func:`mi_shprod.kernel.sphgrid_soa`) is a symbolic loop over θ rows,
and Dr.Jit cannot differentiate a symbolic loop in reverse mode. Unrolling it
instead makes kernels whose size grows with the grid and the order, which take
minutes to compile at n = 32. This op keeps the loop symbolic in all three passes.
The derivatives are SphGrid products themselves, on the *same* grid, so they are
the exact derivatives of the discrete computation for any grid, exact or not.

Notation (one lane; W: the grid's quadrature weights; S_n: synthesis of an
order-n input on the grid; A_n g = Σ_grid W g y_lm for l < n: the analysis):

* ``p > 1``:  y = A_p[B · Π_i S f_i]   (B: the broadcast table, or 1)
    reverse:  f̄_j = A_{n_j}[B · S_p ȳ · Π_{i≠j} S f_i]
* ``p = 1`` (the integral) and ``dot`` rows b_c (lighting in the SH domain):
    y_c = Σ_grid W B_c Π_i S f_i, with B_c = S b_c (or the table's row c, or 1)
    reverse:  f̄_j = Σ_c ȳ_c · A_{n_j}[B_c · Π_{i≠j} S f_i]
* forward (both):  ẏ = Σ_j y(f_1, …, ḟ_j, …, f_k)   (the product is multilinear)

So each input's gradient is one kernel call with one input fewer (or ȳ in its
place), and the compiled sizes stay those of the primal kernel. Broadcast
tables (host float64) are constants: they get no gradient. A width-1 input of a
wider call (e.g. lighting with gradients) gets the lanes' sum.

The derivatives are evaluated before the op hands them on (``dr.eval`` of one
pass's tangents together; in reverse mode of each input's gradients, one kernel
per input: inputs of equal orders share its code, so it compiles once, and no
kernel holds every input's analysis at once, which at n = 32 in float64 took
minutes to compile). Left lazy, each
coefficient's gradient would be a separate output of the same symbolic loop,
and reading them one at a time (``dr.grad(f[i])[0]`` in a loop) would compile
and run one copy of the derivative kernel per coefficient: n² kernels for an
order-n input. Evaluated, any way of reading them costs the same few kernels.
"""
from __future__ import annotations

import numpy as np

from . import kernel
from .quadrature import SphGrid
from .sh import Y00


def _order(cols):
    return int(round(len(cols) ** 0.5))


class _Config:
    """Static (non-differentiable) arguments of one kernel call."""

    def __init__(self, p, n_theta, n_phi, Float, bcast, dot, needs):
        self.p, self.n_theta, self.n_phi, self.Float = p, n_theta, n_phi, Float
        self.bcast, self.dot, self.needs = bcast, dot, needs

    def grid_tables(self):
        """float64 [C, n_theta, n_phi] broadcast factor per output channel, or None."""
        if self.dot is not None:   # the kernel uses the first p² columns of dot
            return SphGrid(self.n_theta, self.n_phi).forward(self.dot[:, :self.p * self.p])
        return self.bcast


def _analysis(cfg, lanes, n, table):
    """A_n[T_c · Π lanes] per channel c of ``table`` (or of 1): C lists of n² Floats."""
    outs = kernel.sphgrid_soa(lanes, n, cfg.n_theta, cfg.n_phi, cfg.Float, bcast=table)
    if n == 1:  # the kernel's p = 1 output is the integral Σ W g, i.e. A_1 / y_0^0
        outs = [[o[0] * Y00] for o in outs]
    return outs


def _reduce_to(v, width, Float):
    import drjit as dr
    if width == 1 and dr.width(v) > 1:
        return dr.sum(v)
    if dr.width(v) != width:
        return v + dr.zeros(Float, width)
    return v


def _make_op():
    import drjit as dr

    class SphGridOp(dr.CustomOp):
        def eval(self, lanes, cfg):
            self.lanes, self.cfg = lanes, cfg
            self.widths = [[dr.width(v) for v in cols] for cols in lanes]
            out = kernel.sphgrid_soa(lanes, cfg.p, cfg.n_theta, cfg.n_phi, cfg.Float,
                                     bcast=cfg.bcast, dot=cfg.dot)
            self.out_widths = [[dr.width(v) for v in o] for o in out]
            return out

        def forward(self):
            cfg, lanes = self.cfg, self.lanes
            tang = self.grad_in("lanes")
            total = None
            for j, tj in enumerate(tang):
                if not cfg.needs[j]:
                    continue
                args = lanes[:j] + [list(tj)] + lanes[j + 1:]
                o = kernel.sphgrid_soa(args, cfg.p, cfg.n_theta, cfg.n_phi, cfg.Float,
                                       bcast=cfg.bcast, dot=cfg.dot)
                total = o if total is None else [[a + b for a, b in zip(x, y)] for x, y in zip(total, o)]
            if total is None:
                total = [[dr.zeros(cfg.Float, w) for w in ws] for ws in self.out_widths]
            dr.eval(total)      # all tangents in one kernel (module docstring)
            self.set_grad_out(total)

        def backward(self):
            cfg, lanes = self.cfg, self.lanes
            gy = self.grad_out()
            table = cfg.grid_tables()
            integral = cfg.p == 1 or cfg.dot is not None
            grads = []
            for j, cols in enumerate(lanes):
                n_j = _order(cols)
                if not cfg.needs[j]:
                    grads.append([dr.zeros(cfg.Float, w) for w in self.widths[j]])
                    continue
                others = lanes[:j] + lanes[j + 1:]
                if integral:
                    per_c = _analysis(cfg, others, n_j, table)
                    g = None
                    for c, R in enumerate(per_c):
                        term = [gy[c][0] * r for r in R]
                        g = term if g is None else [a + b for a, b in zip(g, term)]
                else:
                    (g,) = _analysis(cfg, [list(gy[0])] + others, n_j, table)
                grads.append([_reduce_to(v, w, cfg.Float) for v, w in zip(g, self.widths[j])])
                dr.eval(grads[-1])      # each input's gradients in a kernel of their own (module docstring)
            self.set_grad_in("lanes", grads)

        def name(self):
            return "mi_shprod.sphgrid"

    return SphGridOp


_OP = None


def sphgrid_ad(lanes, p, n_theta, n_phi, Float, bcast=None, dot=None):
    """:func:`mi_shprod.kernel.sphgrid_soa` (same arguments and result) for inputs with
    gradients: one primal kernel, and SphGrid kernels for the derivatives."""
    import drjit as dr
    global _OP
    if _OP is None:
        _OP = _make_op()
    cfg = _Config(p, n_theta, n_phi, Float, None if bcast is None else np.asarray(bcast, dtype=np.float64),
                  None if dot is None else np.asarray(dot, dtype=np.float64),
                  [any(dr.grad_enabled(v) for v in cols) for cols in lanes])
    return dr.custom(_OP, [list(c) for c in lanes], cfg)
