"""Floating-point operations per product, for the benchmarks' GFLOP/s columns.

SphGrid (:func:`sphgrid_flops`): counted in the *real* kernel. One call of
:func:`mi_shprod.product` (:func:`mi_shprod.product_integral` for p = 1) on a few
float32 lanes runs with Dr.Jit's kernel history on (``dr.JitFlag.KernelHistory``);
the JIT kernel holding the SphGrid row loop (the ``dr.while_loop`` labelled
``mi_shprod_sphgrid``) gives its LLVM IR, whose floating-point instructions
:func:`ir_flops` counts (vector instructions, one op per lane; FMA = 2,
mul/add/sub/div = 1, negation 0), inside and outside the loop body. The loop runs
once per pair of θ rows; its trip count is read from the loop condition in the IR
(:func:`ir_loop_trips`; where the IR does not show it, the kernel grid's
``ceil(N_theta/2)``). Flops of one product = loop body × trip count (what the
GFLOP/s columns use); the few ops of the same kernel outside the loop are
reported apart (``outside``), other kernels of the call (e.g. the product's range
check) are not counted. Dr.Jit's tracing simplifications (literal folding, x·1,
x·0, common subexpressions, dead code) are already gone from its IR; LLVM's later
optimizations are not seen. Counting needs the kernel compiled (or cached), so
the counts are cached per (orders, p, t, precision) for the process.

Gaunt baselines (:func:`gaunt_flops`): 2 per nonzero of the Gaunt tensor (one
FMA per term), plus the final dot of the triple product integral.
"""
from __future__ import annotations

import re
from functools import lru_cache

import numpy as np

from . import api

LOOP_LABEL = "mi_shprod_sphgrid"
COUNT_LANES = 32          # lanes of the counting call (any width gives the same kernel)

_IR_FLOP = re.compile(r"=\s*(fmul|fadd|fsub|fdiv|fneg)\s|@llvm\.(fma|fmuladd)\.")


def ir_flops(ir: str):
    """(loop_body_flops, other_flops) per lane, counted in a Dr.Jit LLVM IR kernel
    (vector instructions; FMA = 2). The loop body is the block(s) between a
    ``*_body:`` label and the matching ``*_end:`` label."""
    body = other = 0
    in_body = False
    for line in ir.splitlines():
        s = line.strip()
        if s.endswith(":") and not s.startswith(";"):
            lab = s[:-1]
            if lab.endswith("_body"):
                in_body = True
            elif lab.endswith("_end") or lab.endswith("_done"):
                in_body = False
            continue
        m = _IR_FLOP.search(s)
        if not m:
            continue
        f = 2 if m.group(2) else (0 if m.group(1) == "fneg" else 1)
        if in_body:
            body += f
        else:
            other += f
    return body, other


_ICMP = re.compile(r"=\s*icmp\s+(?:ult|slt)\s+<\d+ x i32>\s+(%\w+),\s+(%\w+)")
_PHI = re.compile(r"^(%\w+)\s*=\s*phi\s")
_SPLAT = re.compile(r"^(%\w+)_1\s*=\s*insertelement\s+<\d+ x i32>\s+\w+,\s+i32\s+(\d+),\s+i32 0")


def ir_loop_trips(ir: str, label: str = LOOP_LABEL):
    """Trip count of the symbolic loop ``label`` in a Dr.Jit LLVM IR kernel: the
    literal bound its counter (a phi of the loop's condition block) is compared
    with (``counter < R``). None where the IR does not show one."""
    lines = [s.strip() for s in ir.splitlines()]
    try:
        start = next(i for i, s in enumerate(lines) if s.startswith(";") and f"Symbolic loop: {label}" in s)
    except StopIteration:
        return None
    phis, splats = set(), {}
    for s in lines[start + 1:]:
        if s.startswith("br "):
            break
        m = _PHI.match(s)
        if m:
            phis.add(m.group(1))
            continue
        m = _SPLAT.match(s)
        if m:
            splats[m.group(1)] = int(m.group(2))
            continue
        m = _ICMP.search(s)
        if m and m.group(1) in phis and m.group(2) in splats:
            return splats[m.group(2)]
    return None


def _ir_text(entry):
    ir = entry.get("ir")
    return ir if isinstance(ir, str) else (ir.read() if ir is not None else "")


@lru_cache(maxsize=None)
def _count(orders: tuple, p: int, t, single: bool) -> dict:
    import drjit as dr
    Float = dr.llvm.Float if single else dr.llvm.Float64
    rng = np.random.default_rng(0)
    ins = [[Float(rng.uniform(-1.0, 1.0, COUNT_LANES)) for _ in range(n * n)] for n in orders]
    dr.eval(ins)
    dr.sync_thread()
    dr.kernel_history_clear()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
        out = api.product(*ins, p=p, t=t) if p > 1 else api.product_integral(*ins, t=t)
        dr.eval(out)
        dr.sync_thread()
        hist = dr.kernel_history([dr.KernelType.JIT])
    irs = [ir for ir in map(_ir_text, hist) if f"Symbolic loop: {LOOP_LABEL}" in ir]
    if not irs:
        raise RuntimeError(f"sphgrid_flops: no kernel with the '{LOOP_LABEL}' loop among the "
                           f"{len(hist)} JIT kernels of product(orders={orders}, p={p}, t={t})")
    body, other = ir_flops(irs[0])
    n_theta, n_phi = api.kernel_grid(orders, p, t)
    rows_grid = (n_theta + 1) // 2
    trips = ir_loop_trips(irs[0])
    rows = trips if trips is not None else rows_grid
    return dict(total=body * rows, per_row=body, rows=rows, rows_grid=rows_grid,
                rows_from_ir=trips is not None, outside=other, with_outside=body * rows + other,
                n_theta=n_theta, n_phi=n_phi, loop_kernels=len(irs))


def sphgrid_flops(orders, p, t=None, detail=False, single=True):
    """Floating-point operations of one product (one lane) of the SphGrid kernel
    for inputs of ``orders`` to order ``p`` on grid ``t`` (None: the exact grid),
    counted in the traced kernel (see the module docstring): loop body × trip count.

    ``detail=True``: a dict with ``total``, ``per_row`` (loop body), ``rows`` (trip
    count; ``rows_from_ir`` says whether the IR showed it), ``rows_grid``
    (``ceil(N_theta/2)``), ``outside`` (ops outside the loop), ``with_outside``,
    ``n_theta``, ``n_phi``. ``single``: float32 (else float64) kernel.
    """
    t = tuple(t) if isinstance(t, list) else t
    d = _count(tuple(int(n) for n in orders), int(p), t, bool(single))
    return dict(d) if detail else d["total"]


def gaunt_flops(n1: int, n2: int, p: int, n3: int | None = None) -> int:
    """Flops per lane of the Gaunt baselines: 2 per nonzero of G[n1, n2, p] (one
    FMA per term, unrolled kernel), plus 2·q² for the final dot with f3 (TPI)."""
    f = 2 * api.gaunt_nnz(n1, n2, p)
    if n3 is not None:
        f += 2 * min(p, n3) ** 2
    return f
