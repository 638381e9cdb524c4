r"""The lighting's dot with per-lane transfer vectors, as a Dr.Jit ``CustomOp``:
``I_c = Σ_k T_k L_c,k`` for lanes ``T`` (K Floats of width N) and the lighting
``L`` (C lists of K width-1 Floats), in the gradient passes of
:meth:`~mi_shprod.prt.shading.pixel.Shader._integrals_ad`.

Left to Dr.Jit's AD, the reverse pass of this dot reduces each of the C·K
lighting coefficients' gradients ``Σ_lanes T_k Ī_c`` in a kernel of its own,
each re-reading the lazy adjoint ``Ī_c``: C·K kernels per group (75 at order 5).
The op evaluates ``Ī`` once and reduces all C·K products in one block sum;
the lanes' gradients ``T̄_k = Σ_c L_c,k Ī_c`` (where T carries derivatives, e.g.
to a BSDF's parameters) and the forward-mode tangent
``İ_c = Σ_k (Ṫ_k L_c,k + T_k L̇_c,k)`` follow the same formula.
"""
from __future__ import annotations


BUFFER = 1 << 24      # floats per block sum of the reverse pass (pairs (c, k) per sum: BUFFER // N)


def light_dot(T, L):
    """``[I_c]`` (C Floats of T's width) with derivatives to ``T`` and ``L``."""
    import drjit as dr
    if _Lazy.op is None:
        _Lazy.op = _make_op()
    return dr.custom(_Lazy.op, T, L)


def _make_op():
    import drjit as dr

    class LightDot(dr.CustomOp):
        def eval(self, T, L):
            self.T = [dr.detach(t) for t in T]
            self.L = [[dr.detach(v) for v in row] for row in L]
            self.Float = type(self.T[0])
            out = [_dot(self.T, row) for row in self.L]
            dr.eval(out)
            return out

        def forward(self):
            gT, gL = self.grad_in("T"), self.grad_in("L")
            out = [_dot(self.T, gl) + _dot(gT, row) for row, gl in zip(self.L, gL)]
            dr.eval(out)
            self.set_grad_out(out)

        def backward(self):
            g = [self.Float(x) for x in self.grad_out()]
            dr.eval(g)
            C, K = len(self.L), len(self.T)
            N = max(dr.width(self.T[0]), max(dr.width(x) for x in g))
            # the C·K products Σ_lanes T_k Ī_c: scattered into one buffer per batch of
            # pairs, each batch reduced by one block sum
            UInt = dr.uint32_array_t(self.Float)
            lane = dr.arange(UInt, N)
            pairs = [(c, k) for c in range(C) for k in range(K)]
            per = max(1, BUFFER // N)
            flat = []
            for s0 in range(0, len(pairs), per):
                batch = pairs[s0:s0 + per]
                buf = dr.zeros(self.Float, len(batch) * N)
                for j, (c, k) in enumerate(batch):
                    dr.scatter(buf, self.T[k] * g[c], lane + j * N)
                sums = dr.block_sum(buf, N)
                dr.eval(sums)
                flat += [dr.gather(self.Float, sums, UInt(j)) for j in range(len(batch))]
            gL = [flat[c * K:(c + 1) * K] for c in range(C)]
            gT = [_fsum([self.L[c][k] * g[c] for c in range(C)]) for k in range(K)]
            dr.eval(gL, gT)
            self.set_grad_in("L", gL)
            self.set_grad_in("T", gT)

        def name(self):
            return "LightDot"

    return LightDot


def _dot(T, row):
    import drjit as dr
    acc = T[0] * row[0]
    for k in range(1, len(T)):
        acc = dr.fma(T[k], row[k], acc)
    return acc


def _fsum(xs):
    acc = xs[0]
    for x in xs[1:]:
        acc = acc + x
    return acc


class _Lazy:
    op = None
