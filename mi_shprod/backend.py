"""Input forms, backends and precision: turning user inputs into the kernel's
structure-of-arrays form and back.

Accepted input forms (for every public product function):

* numpy arrays shaped ``[..., n²]``; leading dimensions broadcast like numpy.
  Result: numpy. Computed in float64 when any input is float64 (numpy's
  default), else float32; on the backend of the active Mitsuba variant
  (``cuda_*`` → CUDA) or LLVM. NaN/Inf raise ``ValueError``.
* Dr.Jit tensors ``TensorXf``/``TensorXf64`` shaped ``[N, n²]`` (or ``[n²]``,
  broadcast). Result: the same tensor type.
* structure of arrays (SoA): a list/tuple of ``n²`` Dr.Jit ``Float`` arrays of
  width N (width 1 broadcasts). Result: a list of Floats. Dr.Jit inputs stay
  lazy: a NaN in them propagates to the output rather than forcing a
  synchronizing check inside kernels.

A 1-D numpy vector ``[n²]`` passed with Dr.Jit inputs broadcasts against their
lanes (lighting shared by every shading point).
"""
from __future__ import annotations

import numpy as np

from .sh import order_of


class Prepared:
    """Inputs normalized to SoA lists on one backend/precision."""

    def __init__(self):
        self.lane = []        # list of (index, list of Float)
        self.bcast = []       # list of (index, float64 numpy [n²])
        self.orders = []      # order of every input, in argument order
        self.kind = None      # 'numpy' | 'tensor' | 'soa'
        self.Float = None
        self.Tensor = None
        self.width = 1
        self.batch_shape = ()


def numpy_inputs(coeffs, names):
    """Validate numpy-like inputs: real, finite, ``[..., n²]`` with a perfect-square
    last axis and batch shapes that broadcast. Returns (arrays, orders, batch shape);
    every error names the argument."""
    arrs = []
    for c, name in zip(coeffs, names):
        try:
            a = np.asarray(c)
        except Exception as e:  # pragma: no cover - exotic objects
            raise TypeError(f"{name}: expected a numpy array [..., n²], got {type(c).__name__}") from e
        if a.dtype == object or not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
            raise TypeError(f"{name}: expected real SH coefficients (float or int array [..., n²]), "
                            f"got dtype {a.dtype}")
        if a.ndim == 0:
            raise ValueError(f"{name}: expected an array shaped [..., n²] (n² = 1, 4, 9, ...), got a scalar")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}: contains NaN or Inf; SH coefficients must be finite")
        arrs.append(a)
    orders = [order_of(a.shape[-1], name) for a, name in zip(arrs, names)]
    try:
        bshape = np.broadcast_shapes(*[a.shape[:-1] for a in arrs])
    except ValueError:
        raise ValueError("coeffs: batch shapes " + ", ".join(f"{n}: {a.shape[:-1]}" for a, n in zip(arrs, names))
                         + " neither match nor broadcast (numpy rules on the leading dimensions)") from None
    return arrs, orders, bshape


def _is_drjit(x):
    import drjit as dr
    return dr.is_array_v(x)


def default_backend():
    """The Dr.Jit backend for numpy inputs: the active Mitsuba variant's, else LLVM."""
    import sys
    import drjit as dr
    mi = sys.modules.get("mitsuba")
    if mi is not None:
        try:
            v = mi.variant()
        except Exception:  # pragma: no cover
            v = None
        if v and v.startswith("cuda"):
            return dr.JitBackend.CUDA
    return dr.JitBackend.LLVM


def float_type(backend, double: bool, ad: bool = True):
    import drjit as dr
    mod = dr.cuda if backend == dr.JitBackend.CUDA else dr.llvm
    if ad:
        mod = mod.ad
    return mod.Float64 if double else mod.Float


def tensor_type(Float):
    import drjit as dr
    return dr.tensor_t(Float)


def prepare(coeffs, names=None) -> Prepared:
    """Validate and convert the inputs. ``names`` label arguments in errors."""
    import drjit as dr
    if len(coeffs) == 0:
        raise ValueError("coeffs: need at least one SH coefficient input")
    names = names or [f"coeffs[{i}]" for i in range(len(coeffs))]
    P = Prepared()
    kinds = []
    for c in coeffs:
        if isinstance(c, np.ndarray) or np.isscalar(c):
            kinds.append("numpy")
        elif _is_drjit(c) and dr.is_tensor_v(c):
            kinds.append("tensor")
        elif isinstance(c, (list, tuple)) and len(c) > 0 and all(_is_drjit(v) or isinstance(v, (int, float)) for v in c) \
                and any(_is_drjit(v) for v in c):
            kinds.append("soa")
        elif isinstance(c, (list, tuple)):
            kinds.append("numpy")
        elif _is_drjit(c) and dr.depth_v(c) == 1:
            raise TypeError(f"{names[len(kinds)]}: a single Dr.Jit Float is not an SH vector; pass a "
                            "list of n² Floats (structure of arrays) or a TensorXf [N, n²]")
        else:
            raise TypeError(f"{names[len(kinds)]}: unsupported input type {type(c).__name__}; expected a "
                            "numpy array [..., n²], a Dr.Jit TensorXf [N, n²] or a list of n² Dr.Jit Floats")
    jit = [k for k in kinds if k != "numpy"]
    if jit and len(set(jit)) > 1:
        raise TypeError("coeffs: mix of Dr.Jit tensors and Float lists; use one form for all Dr.Jit inputs")
    P.kind = jit[0] if jit else "numpy"

    # determine backend/precision
    if P.kind == "numpy":
        arrs, orders, bshape = numpy_inputs(coeffs, names)
        double = any(a.dtype == np.float64 or np.issubdtype(a.dtype, np.integer) for a in arrs)
        P.Float = float_type(default_backend(), double)
        P.batch_shape = bshape
        N = int(np.prod(bshape)) if bshape else 1
        P.width = N
        P.orders = orders
        dt = np.float64 if double else np.float32
        for i, (a, n) in enumerate(zip(arrs, orders)):
            if a.shape[:-1] == () or a.size == n * n:
                P.bcast.append((i, a.reshape(-1).astype(np.float64)))
            else:
                full = np.broadcast_to(a, bshape + (n * n,)).reshape(N, n * n)
                P.lane.append((i, [P.Float(_aligned(full[:, k], dt)) for k in range(n * n)]))
        return P

    # Dr.Jit inputs
    ref = next(c if k == "tensor" else next(v for v in c if _is_drjit(v))
               for c, k in zip(coeffs, kinds) if k != "numpy")
    backend = dr.backend_v(ref)
    if backend not in (dr.JitBackend.LLVM, dr.JitBackend.CUDA):
        raise TypeError("coeffs: Dr.Jit inputs must be JIT arrays (LLVM or CUDA backend), not scalar arrays")
    vt = dr.type_v(ref)
    double = vt == dr.VarType.Float64
    if vt not in (dr.VarType.Float32, dr.VarType.Float64):
        raise TypeError(f"coeffs: Dr.Jit inputs must be float32 or float64 arrays, got {vt}")
    P.Float = float_type(backend, double, ad=dr.is_diff_v(ref))
    if P.kind == "tensor":
        P.Tensor = type(ref)
    widths = {}
    for i, (c, name) in enumerate(zip(coeffs, names)):
        if isinstance(c, np.ndarray) or (isinstance(c, (list, tuple)) and not any(_is_drjit(v) for v in c)):
            a = np.asarray(c, dtype=np.float64)
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{name}: contains NaN or Inf; SH coefficients must be finite")
            n = order_of(a.shape[-1], name)
            if a.size != n * n:
                raise ValueError(f"{name}: a numpy input mixed with Dr.Jit inputs must be one vector [n²] "
                                 f"(broadcast to every lane); got shape {a.shape}")
            P.orders.append(n)
            P.bcast.append((i, a.reshape(-1)))
            continue
        if P.kind == "tensor":
            _check_same(c, backend, vt, name)
            shp = tuple(c.shape)
            if len(shp) == 1:
                n = order_of(shp[0], name)
                N = 1
            elif len(shp) == 2:
                n = order_of(shp[1], name)
                N = shp[0]
            else:
                raise ValueError(f"{name}: expected a tensor shaped [N, n²] or [n²], got {shp}")
            arr = c.array
            if N == 1:
                cols = [dr.gather(P.Float, arr, dr.uint32_array_t(P.Float)(k)) for k in range(n * n)]
            else:
                idx = dr.arange(dr.uint32_array_t(P.Float), N) * (n * n)
                cols = [dr.gather(P.Float, arr, idx + k) for k in range(n * n)]
        else:
            cols = []
            for v in c:
                if _is_drjit(v):
                    _check_same(v, backend, vt, name)
                    if dr.depth_v(v) != 1:
                        raise TypeError(f"{name}: each SoA entry must be a 1-D Dr.Jit Float, got {type(v).__name__}")
                    cols.append(v if type(v) is P.Float else P.Float(v))
                else:
                    cols.append(P.Float(float(v)))
            n = order_of(len(cols), name)
            ws = {dr.width(v) for v in cols}
            if len(ws - {1}) > 1:
                raise ValueError(f"{name}: its Floats have different widths {sorted(ws)}")
            N = max(ws)
        P.orders.append(n)
        if N != 1:
            widths[name] = N
        P.lane.append((i, cols))
    if len(set(widths.values())) > 1:
        raise ValueError("coeffs: batch sizes " + ", ".join(f"{k}={v}" for k, v in widths.items())
                         + " neither match nor broadcast (each must be N or 1)")
    P.width = next(iter(widths.values())) if widths else 1
    return P


def _aligned(a, dtype):
    """A 64-byte aligned contiguous copy. Dr.Jit wraps numpy memory without a copy
    and its generated code records the input's alignment, so unaligned arrays would
    change the kernel hash and recompile at random."""
    a = np.asarray(a)
    nbytes = a.size * np.dtype(dtype).itemsize
    buf = np.empty(nbytes + 64, dtype=np.uint8)
    off = (-buf.ctypes.data) % 64
    out = buf[off:off + nbytes].view(dtype)
    out[...] = a.reshape(-1)
    return out


def _check_same(v, backend, vt, name):
    import drjit as dr
    if dr.backend_v(v) != backend:
        raise TypeError(f"{name}: mixed backends ({dr.backend_v(v)} vs {backend}); move all inputs to one backend")
    if dr.type_v(v) != vt:
        raise TypeError(f"{name}: mixed precisions ({dr.type_v(v)} vs {vt}); use float32 or float64 throughout")


def finish(P: Prepared, outs, n_out):
    """Convert kernel outputs (list of n_out Floats) back to the input form."""
    import drjit as dr
    if P.kind == "soa":
        return outs
    N = P.width
    if P.kind == "tensor":
        Tensor = P.Tensor
        if n_out == 0:
            return Tensor()
        UInt32 = dr.uint32_array_t(P.Float)
        buf = dr.zeros(P.Float, N * n_out)
        idx = dr.arange(UInt32, N) * n_out
        for k, v in enumerate(outs):
            if dr.width(v) != N:
                v = v + dr.zeros(P.Float, N)
            dr.scatter(buf, v, idx + k)
        return Tensor(buf, shape=(N, n_out))
    # numpy
    cols = []
    dr.eval(outs)
    for v in outs:
        a = np.asarray(v, dtype=np.float64)
        if a.size == 1 and N != 1:
            a = np.full(N, a.reshape(-1)[0])
        cols.append(a.reshape(-1))
    res = np.stack(cols, axis=-1) if cols else np.zeros((N, 0))
    dt = np.float64 if dr.type_v(P.Float) == dr.VarType.Float64 else np.float32
    return res.astype(dt).reshape(P.batch_shape + (n_out,))
