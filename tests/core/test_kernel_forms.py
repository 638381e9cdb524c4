"""The SphGrid kernel's two forms (mi_shprod.kernel): the rule choosing the looped
form at large orders, and that both forms compute the same sums."""
import numpy as np
import pytest

drjit = pytest.importorskip("drjit")

from mi_shprod import kernel  # noqa: E402

F = drjit.llvm.Float
LANES = 17


def _cols(rng, n, width=LANES, dtype=np.float32):
    return [F(c) for c in rng.uniform(-1, 1, (n * n, width)).astype(dtype)]


def _arr(outs):
    return np.array([[np.asarray(v, dtype=np.float64) * np.ones(LANES) for v in o] for o in outs])


def _labels(monkeypatch, **kw):
    """The labels of the symbolic loops one trace of sphgrid_soa creates."""
    seen = []
    orig = drjit.while_loop

    def spy(*a, **k):
        seen.append(k.get("label"))
        return orig(*a, **k)
    monkeypatch.setattr(drjit, "while_loop", spy)
    kernel.sphgrid_soa(**kw)        # traced only: nothing is evaluated
    monkeypatch.setattr(drjit, "while_loop", orig)
    return seen


def test_loop_order_is_the_measured_threshold():
    # docs/bench/compile_times.md: the looped form from order 40 on
    assert kernel.LOOP_ORDER == 40
    assert kernel.looped_form(40) and not kernel.looped_form(39)


@pytest.mark.parametrize("n, looped", [(kernel.LOOP_ORDER - 1, False), (kernel.LOOP_ORDER, True)])
def test_kernel_form_at_and_below_the_threshold(monkeypatch, n, looped):
    rng = np.random.default_rng(0)
    X = [_cols(rng, n, 1) for _ in range(2)]
    for p in (1, n):   # the largest order decides, whether an input's or the output's
        labels = _labels(monkeypatch, inputs=X, p=p, n_theta=n, n_phi=2 * n, Float=F)
        assert "mi_shprod_sphgrid" in labels
        assert ("mi_shprod_sphgrid_phi" in labels) is looped
        assert ("mi_shprod_sphgrid_theta" in labels) is looped
    # an output order at the threshold switches small inputs to the looped form
    small = [_cols(rng, 3, 1) for _ in range(2)]
    labels = _labels(monkeypatch, inputs=small, p=n, n_theta=n, n_phi=2 * n, Float=F)
    assert ("mi_shprod_sphgrid_phi" in labels) is looped


# (n, n_theta, n_phi): N_phi/2 odd, N_phi/2 even (a second small orbit), N_phi odd
GRIDS = [(5, 7, 14), (5, 8, 16), (4, 6, 11)]


@pytest.mark.parametrize("n, nt, nph", GRIDS)
def test_forms_agree(n, nt, nph):
    rng = np.random.default_rng(n * 100 + nph)
    X = [_cols(rng, n) for _ in range(3)]
    X[2][0] = F(0.5)                           # a width-1 coefficient among lane inputs
    B = rng.uniform(-1, 1, (2, nt, nph))
    D = rng.uniform(-1, 1, (3, 9))
    pch = [_cols(rng, 3) for _ in range(3)]
    cases = [dict(inputs=X, p=1), dict(inputs=X[:2], p=n), dict(inputs=X[:2], p=3, bcast=B),
             dict(inputs=X[:2], p=1, bcast=B), dict(inputs=X[:2], p=3, dot=D),
             dict(inputs=X[:2], p=1, dot=D[:, :1]),
             dict(inputs=X[:1], p=3, dot=D, per_channel=pch), dict(inputs=[_cols(rng, 2), X[0]], p=n + 1)]
    for kw in cases:
        kw.update(n_theta=nt, n_phi=nph, Float=F)
        a = _arr(kernel.sphgrid_soa(looped=False, **kw))
        b = _arr(kernel.sphgrid_soa(looped=True, **kw))
        assert a.shape == b.shape
        np.testing.assert_allclose(b, a, rtol=0, atol=2e-6 * np.abs(a).max())


def test_forms_agree_float64():
    F64 = drjit.llvm.Float64
    rng = np.random.default_rng(5)
    X = [[F64(c) for c in rng.uniform(-1, 1, (36, LANES))] for _ in range(2)]
    for p in (1, 6):
        kw = dict(inputs=X, p=p, n_theta=9, n_phi=18, Float=F64)
        a = _arr(kernel.sphgrid_soa(looped=False, **kw))
        b = _arr(kernel.sphgrid_soa(looped=True, **kw))
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-13 * np.abs(a).max())
