"""The lighting-dot custom op (mi_shprod.prt.shading.light_dot) against Dr.Jit's
own AD of the same expression: values, reverse gradients to the lighting and to
the lanes, forward tangents; and the reverse pass's batching of (channel,
coefficient) pairs into block sums at every batch size around the buffer limit."""
import numpy as np
import pytest

import mi_shprod  # noqa: F401
import drjit as dr
from drjit.llvm.ad import Float

from mi_shprod.prt.shading import light_dot as LD


def _inputs(K=9, C=3, N=37, seed=0):
    rng = np.random.default_rng(seed)
    T = [Float(rng.standard_normal(N).astype(np.float32)) for _ in range(K)]
    L = [[Float(float(v)) for v in rng.standard_normal(K)] for _ in range(C)]
    return T, L, rng


def _plain(T, L):
    out = []
    for row in L:
        acc = T[0] * row[0]
        for k in range(1, len(T)):
            acc = dr.fma(T[k], row[k], acc)
        out.append(acc)
    return out


@pytest.mark.parametrize("buffer", [None, 37, 36, 38, 37 * 5])
def test_reverse_gradients_equal_plain_ad(monkeypatch, buffer):
    """``buffer``: floats per block sum; 37 = one pair per batch (N = 37), 36 one
    too few (still one pair: a batch holds at least one), 38 one more, 5 pairs."""
    if buffer is not None:
        monkeypatch.setattr(LD, "BUFFER", buffer)
    T, L, rng = _inputs()
    w = [Float(rng.standard_normal(37).astype(np.float32)) for _ in range(3)]
    grads = []
    for f in (LD.light_dot, _plain):
        Tg = [Float(t) for t in T]
        Lg = [[Float(v) for v in row] for row in L]
        dr.enable_grad(Tg, Lg)
        out = f(Tg, Lg)
        loss = sum(dr.sum(o * wc) for o, wc in zip(out, w))
        dr.backward(loss)
        grads.append(([np.array(o) for o in out], [[float(dr.grad(v)[0]) for v in row] for row in Lg],
                      [np.array(dr.grad(t)) for t in Tg]))
    (o1, gL1, gT1), (o2, gL2, gT2) = grads
    for a, b in zip(o1, o2):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.array(gL1), np.array(gL2), rtol=1e-4, atol=1e-4)
    for a, b in zip(gT1, gT2):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)


def test_forward_tangents_equal_plain_ad():
    T, L, rng = _inputs(K=4, C=2, N=11)
    tT = [Float(rng.standard_normal(11).astype(np.float32)) for _ in range(4)]
    tL = [[Float(float(v)) for v in rng.standard_normal(4)] for _ in range(2)]
    res = []
    for f in (LD.light_dot, _plain):
        Tg = [Float(t) for t in T]
        Lg = [[Float(v) for v in row] for row in L]
        dr.enable_grad(Tg, Lg)
        for a, b in zip(Tg, tT):
            dr.set_grad(a, b)
        for ra, rb in zip(Lg, tL):
            for a, b in zip(ra, rb):
                dr.set_grad(a, b)
        out = f(Tg, Lg)
        res.append([np.array(g) for g in dr.forward_to(*out)])
    for a, b in zip(*res):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
