"""The test suite's one conftest: backends, precisions and the Mitsuba variant.

Layout mirrors the package: ``core/`` (maths core, baselines, libLLVM),
``prt/`` (the integrator and its components), ``validation/`` (against the path
tracer, notebooks), ``tooling/`` (benchmarks, scene generation, CLI, layering).

Fixtures
--------
* ``backend``: ``"llvm"`` and ``"cuda"`` (skipped where no GPU exists);
* ``double``: ``True`` (float64) and ``False`` (float32);
* ``Float``: the Dr.Jit AD float type of every ``backend × double``;
* ``float_t``: ``float_t(backend, double=False, ad=True)`` -> that type;
* ``has_cuda``: whether the CUDA backend is available;
* ``mi_variant``: runs a test under Mitsuba's ``llvm_ad_rgb`` variant and restores
  the previous one afterwards (use ``pytestmark = pytest.mark.usefixtures("mi_variant")``).

``@pytest.mark.slow`` marks the long validation and notebook tests; ``-m "not
slow"`` skips them for a quick run (CI runs everything).
"""
import pytest

import mi_shprod  # noqa: F401  (selects libLLVM before drjit loads)
import drjit as dr


def _has_cuda():
    try:
        return bool(dr.has_backend(dr.JitBackend.CUDA))
    except (RuntimeError, AttributeError):
        return False


HAS_CUDA = _has_cuda()
needs_cuda = [pytest.mark.cuda, pytest.mark.skipif(not HAS_CUDA, reason="no CUDA device/driver on this machine")]
BACKENDS = [pytest.param("llvm", id="llvm"), pytest.param("cuda", id="cuda", marks=needs_cuda)]
DTYPES = [pytest.param(True, id="f64"), pytest.param(False, id="f32")]


def _float_t(backend, double=False, ad=True):
    mod = dr.cuda if backend == "cuda" else dr.llvm
    mod = mod.ad if ad else mod
    return mod.Float64 if double else mod.Float


@pytest.fixture(params=BACKENDS)
def backend(request):
    return request.param


@pytest.fixture(params=DTYPES)
def double(request):
    return request.param


@pytest.fixture
def Float(backend, double):
    return _float_t(backend, double)


@pytest.fixture(scope="session")
def float_t():
    return _float_t


@pytest.fixture(scope="session")
def has_cuda():
    return HAS_CUDA


@pytest.fixture
def mi_variant():
    import mitsuba as mi
    old = mi.variant()
    mi.set_variant("llvm_ad_rgb")
    yield mi
    mi.set_variant(old or "llvm_ad_rgb")

