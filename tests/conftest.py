import os

import pytest

import mi_shprod  # noqa: F401  (selects libLLVM before drjit loads)
import drjit as dr


def _has_cuda():
    try:
        return bool(dr.has_backend(dr.JitBackend.CUDA))
    except Exception:
        return False


HAS_CUDA = _has_cuda()

BACKENDS = [
    pytest.param("llvm", id="llvm"),
    pytest.param("cuda", id="cuda", marks=[pytest.mark.cuda, pytest.mark.skipif(
        not HAS_CUDA, reason="no CUDA device/driver on this machine")]),
]


def float_t(backend, double=False, ad=True):
    mod = dr.cuda if backend == "cuda" else dr.llvm
    mod = mod.ad if ad else mod
    return mod.Float64 if double else mod.Float


@pytest.fixture(params=BACKENDS)
def backend(request):
    return request.param


@pytest.fixture(scope="module")
def llvm_rgb_variant():
    """Run a test module under Mitsuba's llvm_ad_rgb variant, restoring the previous one."""
    import mitsuba as mi
    old = mi.variant()
    mi.set_variant("llvm_ad_rgb")
    yield
    if old:
        mi.set_variant(old)
