r"""Host data on its way into Dr.Jit kernels, without recompiling them.

Three rules, measured by the shadow-field benchmark's kernel diffs and kernel history:

* Dr.Jit wraps numpy memory without a copy and records its alignment in the
  kernels it generates: arrays that land at random alignments compile the same
  kernel again. :func:`aligned` gives every upload 64-byte alignment.
* Python floats enter kernels as literals: a new pose, light direction or camera
  position compiles a new kernel. :func:`kernel_scalars` makes them kernel
  *variables* from one upload (one ``dr.opaque`` per scalar would launch one tiny
  kernel each, hundreds per moved frame).
* A width-1 array traces as a scalar, so the same computation on one lane
  compiles other kernels than on many: :func:`lane_index` never makes a lane
  selection one wide.

And one rule for the host side of a frame: numpy's BLAS threads compete with
Dr.Jit's pool (and anything else on the machine) for the same cores, and a small
product waits for threads to wake; :func:`one_blas_thread` runs small per-frame
products on the calling thread.
"""
from __future__ import annotations

# the core's aligned copy (float32 unless told), the one every upload goes through
from ...forms import aligned  # noqa: F401


def kernel_scalars(values):
    """Host scalars as kernel variables of the variant's Float
    (:func:`mi_shprod.forms.kernel_scalars`: one upload, a literal-index gather each)."""
    import mitsuba as mi
    from ...forms import kernel_scalars as _scalars
    return _scalars(mi.Float, values)


def lane_index(selection):
    """The lanes ``selection`` (host integer indices, at least one) as a UInt32 index
    for gathers and scatters, never one lane wide: a single lane is repeated (its
    scatter then writes the same value twice)."""
    import numpy as np
    import mitsuba as mi
    sel = np.asarray(selection, dtype=np.uint32).reshape(-1)
    if sel.size == 1:
        sel = np.repeat(sel, 2)
    return mi.UInt32(aligned(sel, np.uint32))


_UNSET = 0xFFFFFFFF


def place(target, values, index):
    """``target`` with ``values[k]`` written at lane ``index[k]`` (distinct lanes):
    ``dr.scatter(target, values, index)``, returned rather than done in place.

    Without gradients it is that scatter. With gradients on either array it is a
    *gather*: the inverse of ``index`` (lane -> k, from a UInt32 scatter evaluated
    at once) selects ``values[k]`` where a lane was written and ``target`` elsewhere.
    A differentiated scatter is what forward-mode AD cannot carry through a
    Mitsuba film: each scatter's tangent is a lazy scatter into the target's
    tangent buffer, which the ``box`` filter's block ``put`` then reads inside a
    kernel still holding that pending write (``jit_assemble(): dirty variable``,
    the process aborts). A gather's derivatives are an ordinary gather (forward)
    and a scatter-add into the values' gradient (reverse), which AD handles."""
    import drjit as dr
    import mitsuba as mi
    if not (dr.grad_enabled(values) or dr.grad_enabled(target)):
        dr.scatter(target, values, index)
        return target
    pos = dr.full(mi.UInt32, _UNSET, dr.width(target))
    dr.scatter(pos, dr.arange(mi.UInt32, dr.width(index)), index)
    dr.eval(pos)
    written = pos != _UNSET
    return dr.select(written, dr.gather(type(values), values, pos, written), target)


_CONTROLLER = []


def one_blas_thread():
    """A context in which numpy's BLAS runs on the calling thread only (threadpoolctl;
    a no-op context without it): for products too small to gain from threads, which
    would otherwise wait for BLAS threads that compete with Dr.Jit's pool."""
    import contextlib
    try:
        if not _CONTROLLER:
            from threadpoolctl import ThreadpoolController
            _CONTROLLER.append(ThreadpoolController())
        return _CONTROLLER[0].limit(limits=1, user_api="blas")
    except Exception:          # pragma: no cover  (threadpoolctl missing or failing)
        return contextlib.nullcontext()
