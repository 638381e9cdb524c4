r"""Host data on its way into Dr.Jit kernels, without recompiling them.

Two rules, measured by the shadow-field benchmark's kernel diffs:

* Dr.Jit wraps numpy memory without a copy and records its alignment in the
  kernels it generates: arrays that land at random alignments compile the same
  kernel again. :func:`aligned` gives every upload 64-byte alignment.
* Python floats enter kernels as literals: a new pose, light direction or camera
  position compiles a new kernel. :func:`kernel_scalars` makes them kernel
  *variables* from one upload (one ``dr.opaque`` per scalar would launch one tiny
  kernel each, hundreds per moved frame).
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
