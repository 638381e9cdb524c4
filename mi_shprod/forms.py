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

Refused with a ``TypeError`` naming the argument: a list/tuple holding numpy
arrays (ambiguous: the SoA form in numpy would be read as a ``[n², N]`` array;
use ``np.stack(cols, axis=-1)`` or Dr.Jit Floats; plain nested Python float lists
are numpy-like input), ragged nested lists (rows of different lengths: the error
names the first two rows that differ), numpy masked arrays (their mask would be
ignored; use ``.filled(value)`` or ``.compressed()``), complex or non-numeric dtypes.

numpy precision: float64, longdouble and integer inputs (in any byte order) are
computed in float64; float32 and float16 in float32. Dr.Jit inputs mixing AD and
non-AD arrays of one backend and precision are promoted to the AD type (the
result is the AD tensor / Float type).

Empty batches (numpy ``[0, n²]``, tensors ``[0, n²]``, width-0 Floats) give
empty results of the output's form and shape.

Dynamic range (:func:`scale_lanes`, :func:`restore_scale`, :func:`extreme_lanes`,
:func:`host_normalize`; used by :mod:`mi_shprod.product`, whose docstring
describes the behaviour): inputs are scaled by powers of two (per lane for lane
inputs, per vector on the host for broadcast inputs) so that products of grid
values stay in range, and the result is multiplied back by ``2^Σe`` in at most
three exact steps of one sign: it is ±inf only when the true result is, never NaN.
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


def _ragged(c, name):
    """Where a nested list/tuple is not rectangular: a description naming the first
    offending entries, or None. A Python walk over every entry, so only called once
    numpy has refused the input."""
    level = [(name, c)]
    while level:
        subs = [v for _, v in level]
        seq = [isinstance(v, (list, tuple)) for v in subs]
        if not any(seq):
            return None
        if not all(seq):
            where, _ = level[seq.index(False)]
            other, _ = level[seq.index(True)]
            return f"{where} is a number but {other} is a list"
        nxt = []
        for where, v in level:
            inner = [isinstance(x, (list, tuple)) for x in v]
            if any(inner) and not all(inner):
                i, j = inner.index(True), inner.index(False)
                return f"{where}[{j}] is a number but {where}[{i}] is a list"
            nxt += [(f"{where}[{i}]", x) for i, x in enumerate(v)]
        lengths = {len(v) for _, v in level}
        if len(lengths) > 1:
            first = level[0]
            odd = next((w, v) for w, v in level if len(v) != len(first[1]))
            n = len(first[1])
            return f"{first[0]} has {n} {'entry' if n == 1 else 'entries'} but {odd[0]} has {len(odd[1])}"
        level = nxt
    return None


def check_form(c, name):
    """Refuse numpy-like inputs whose meaning would be silently wrong or that numpy
    cannot convert: masked arrays (the mask would be ignored), lists/tuples holding
    numpy arrays (ambiguous) and ragged nested lists (rows of different lengths)."""
    if isinstance(c, np.ma.MaskedArray):
        raise TypeError(f"{name}: numpy masked arrays are not supported (the mask would be ignored); "
                        "pass c.filled(value) or c.compressed() (an ndarray)")
    if isinstance(c, (list, tuple)) and len(c) > 0:
        first = c[0]
        nested = first if isinstance(first, (list, tuple)) else ()
        if any(isinstance(v, np.ndarray) and v.ndim > 0 for v in c) or \
                any(isinstance(v, np.ndarray) and v.ndim > 0 for v in nested):
            raise TypeError(f"{name}: a list/tuple of numpy arrays is ambiguous (a structure of arrays "
                            "would be read as an array [n², N]); pass one numpy array [..., n²], e.g. "
                            "np.stack(cols, axis=-1), or a list of n² Dr.Jit Floats")
    if isinstance(c, (list, tuple)) and any(isinstance(v, (list, tuple)) for v in c):
        try:
            np.asarray(c)
        except (TypeError, ValueError) as ex:   # numpy's "setting an array element with a sequence"
            why = _ragged(c, name)
            what = (f"a ragged nested {type(c).__name__} ({why}); every row needs the same length n²" if why
                    else f"a nested {type(c).__name__} numpy cannot convert ({ex})")
            raise TypeError(f"{name}: expected a numpy array [..., n²], got {what}") from None


def is_double_dtype(dt) -> bool:
    """numpy inputs computed in float64: float64/longdouble (any byte order), integers."""
    dt = np.dtype(dt)
    return dt.kind in "iu" or (dt.kind == "f" and dt.itemsize >= 8)


def check_max_order(n, name):
    """Input orders of products are limited to ``sh.MAX_ORDER`` (bounded compile time)."""
    from .sh import MAX_ORDER
    if n > MAX_ORDER:
        raise ValueError(f"{name}: SH order {n} ({n * n} coefficients) is above the largest supported "
                         f"order MAX_ORDER={MAX_ORDER} for products (accepted: 1..{MAX_ORDER}; higher "
                         "orders do not compile in bounded time)")
    return n


def numpy_inputs(coeffs, names):
    """Validate numpy-like inputs: real, finite, ``[..., n²]`` with a perfect-square
    last axis and batch shapes that broadcast. Returns (arrays, orders, batch shape);
    every error names the argument."""
    arrs = []
    for c, name in zip(coeffs, names):
        check_form(c, name)
        try:
            a = np.asarray(c)
        except (TypeError, ValueError) as e:  # objects numpy cannot convert, ragged lists
            raise TypeError(f"{name}: expected a numpy array [..., n²], got {type(c).__name__}") from e
        if a.dtype == object or not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
            raise TypeError(f"{name}: expected real SH coefficients (float or int array [..., n²]), "
                            f"got dtype {a.dtype}")
        if a.ndim == 0:
            raise ValueError(f"{name}: expected an array shaped [..., n²] (n² = 1, 4, 9, ...), got a scalar")
        if a.size and not _all_finite(a):
            raise ValueError(f"{name}: contains NaN or Inf; SH coefficients must be finite")
        arrs.append(a)
    orders = [check_max_order(order_of(a.shape[-1], name), name) for a, name in zip(arrs, names)]
    try:
        bshape = np.broadcast_shapes(*[a.shape[:-1] for a in arrs])
    except ValueError:
        raise ValueError("coeffs: batch shapes " + ", ".join(f"{n}: {a.shape[:-1]}" for a, n in zip(arrs, names))
                         + " neither match nor broadcast (numpy rules on the leading dimensions)") from None
    return arrs, orders, bshape


def _all_finite(a) -> bool:
    """Every entry finite, without a boolean temporary of ``a``'s size: the sum is finite
    when every entry is (NaN and ±Inf propagate), one pass; only a non-finite sum (which
    finite entries near the float maximum can also give) takes the exact min/max test."""
    with np.errstate(over="ignore", invalid="ignore"):
        if np.isfinite(np.add.reduce(a.reshape(-1))):
            return True
    return bool(np.isfinite(a.min()) and np.isfinite(a.max()))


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
        except AttributeError:  # pragma: no cover - mitsuba still being imported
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


def prepare(coeffs, names=None) -> Prepared:
    """Validate and convert the inputs. ``names`` label arguments in errors."""
    import drjit as dr
    if len(coeffs) == 0:
        raise ValueError("coeffs: need at least one SH coefficient input")
    names = names or [f"coeffs[{i}]" for i in range(len(coeffs))]
    for c, name in zip(coeffs, names):
        check_form(c, name)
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
        double = any(is_double_dtype(a.dtype) for a in arrs)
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
                # one contiguous upload of the row-major [N, n²] block, columns gathered in
                # the kernel (as for tensors): n² strided host copies cost ~10x the kernel
                full = np.broadcast_to(a, bshape + (n * n,)).reshape(N, n * n)
                if N == 0:
                    P.lane.append((i, [dr.zeros(P.Float, 0) for _ in range(n * n)]))
                    continue
                # the columns are gathers, whose code does not depend on the buffer's
                # alignment: wrap the caller's memory as it is (no aligned copy)
                flat = P.Float(np.ascontiguousarray(full, dtype=dt).reshape(-1))
                idx = dr.arange(dr.uint32_array_t(P.Float), N) * (n * n)
                P.lane.append((i, [dr.gather(P.Float, flat, idx + k) for k in range(n * n)]))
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
    jit_vals = [c if k == "tensor" else v for c, k in zip(coeffs, kinds) if k != "numpy"
                for v in ((c,) if k == "tensor" else [v for v in c if _is_drjit(v)])]
    # AD and non-AD arrays of one backend/precision mix: promote to the AD type
    ad = any(dr.is_diff_v(v) for v in jit_vals)
    P.Float = float_type(backend, double, ad=ad)
    if P.kind == "tensor":
        ttypes = {type(v) for v in jit_vals}
        P.Tensor = ttypes.pop() if len(ttypes) == 1 else dr.tensor_t(P.Float)
    widths = {}
    # a tensor's columns are gathers; where the tensor is one input only they read
    # every entry once, so their reverse-mode derivative is a plain scatter
    # (ReduceMode.Permute) instead of n² atomic scatter-adds, whose LLVM code took
    # minutes to compile in float64 at n = 32; a tensor passed twice keeps Auto
    tensor_uses = {}
    for c, k in zip(coeffs, kinds):
        if k == "tensor":
            tensor_uses[c.array.index] = tensor_uses.get(c.array.index, 0) + 1
    for i, (c, name) in enumerate(zip(coeffs, names)):
        if isinstance(c, np.ndarray) or (isinstance(c, (list, tuple)) and not any(_is_drjit(v) for v in c)):
            a = numpy_inputs([c], [name])[0][0].astype(np.float64)
            n = check_max_order(order_of(a.shape[-1], name), name)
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
            check_max_order(n, name)
            arr = c.array
            mode = dr.ReduceMode.Permute if tensor_uses[arr.index] == 1 else dr.ReduceMode.Auto
            if type(arr) is not P.Float:   # non-AD tensor among AD inputs
                arr = P.Float(arr)
            if N == 0:
                cols = [dr.zeros(P.Float, 0) for _ in range(n * n)]
            elif N == 1:
                cols = [dr.gather(P.Float, arr, dr.uint32_array_t(P.Float)(k), mode=mode) for k in range(n * n)]
            else:
                idx = dr.arange(dr.uint32_array_t(P.Float), N) * (n * n)
                cols = [dr.gather(P.Float, arr, idx + k, mode=mode) for k in range(n * n)]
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
            n = check_max_order(order_of(len(cols), name), name)
            ws = {dr.width(v) for v in cols}
            if len(ws - {1}) > 1:
                raise ValueError(f"{name}: its Floats have different widths {sorted(ws)}")
            N = next(iter(ws - {1}), 1)
        P.orders.append(n)
        if N != 1:
            widths[name] = N
        P.lane.append((i, cols))
    if len(set(widths.values())) > 1:
        raise ValueError("coeffs: batch sizes " + ", ".join(f"{k}={v}" for k, v in widths.items())
                         + " neither match nor broadcast (each must be N or 1)")
    P.width = next(iter(widths.values())) if widths else 1
    return P


def aligned(a, dtype=np.float32):
    """A 64-byte aligned contiguous array of ``dtype`` (the input itself when it already
    is one, else a copy): every numpy upload into a kernel goes through it. Dr.Jit
    wraps numpy memory without a copy and its generated code records the input's
    alignment, so unaligned arrays would change the kernel hash and recompile at random."""
    a = np.asarray(a)
    if a.dtype == np.dtype(dtype) and a.flags.c_contiguous and a.ctypes.data % 64 == 0:
        return a.reshape(-1)                  # already what Dr.Jit should see: no copy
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


# ----------------------------------------------------------------------------- dynamic range
def _exp_bits(Float):
    """(UInt type, Int type, mantissa bits, exponent bias, largest |e| of a normal 2^e)."""
    import drjit as dr
    if dr.type_v(Float) == dr.VarType.Float64:
        return dr.uint64_array_t(Float), dr.int64_array_t(Float), 52, 1023, 1022
    return dr.uint32_array_t(Float), dr.int32_array_t(Float), 23, 127, 126


def _pow2(Float, e):
    """2^e as Float for an integer array e in [-S, S] (S = 126 / 1022): exact, normal."""
    import drjit as dr
    UInt, Int, mant, bias, _ = _exp_bits(Float)
    return dr.reinterpret_array(Float, UInt(Int(e) + bias) << mant)


def _maxabs(cols):
    """Per-lane max |v| over a list of Floats (detached; tree reduction)."""
    import drjit as dr
    mags = [dr.abs(dr.detach(v)) for v in cols]
    while len(mags) > 1:
        mags = [dr.maximum(mags[j], mags[j + 1]) if j + 1 < len(mags) else mags[j]
                for j in range(0, len(mags), 2)]
    return mags[0]


def _lane_exponent(cols, Float):
    """Per-lane e = floor(log2 max_j |f_j|) as an Int32 array (-bias for 0/subnormal)."""
    import drjit as dr
    UInt, Int, mant, bias, _ = _exp_bits(Float)
    Int32 = dr.int32_array_t(Float)
    return Int32(Int(dr.reinterpret_array(UInt, _maxabs(cols)) >> mant) - bias)


def scale_lanes(lane, Float):
    """Lane inputs (list of lists of Float) scaled per lane by ``2^-e``,
    ``e = clip(floor(log2 max_j |f_j|), -S, S)`` (max |f| · 2^-e in [1, 4)), and the
    per-lane sum of the e's (Int32), to be restored by :func:`restore_scale`. The
    scale comes from detached values (piecewise constant): gradients are unaffected."""
    import drjit as dr
    _, _, _, _, S = _exp_bits(Float)
    E = None
    new = []
    for cols in lane:
        e = dr.clip(_lane_exponent(cols, Float), -S, S)
        inv = _pow2(Float, -e)
        new.append([v * inv for v in cols])
        E = e if E is None else E + e
    return new, E


def extreme_lanes(lane, results, Float):
    """Lazy per-lane Bool: True where the *unscaled* computation (without
    :func:`scale_lanes`) may be wrong, from the evaluated results and the inputs:

    * overflow: an intermediate beyond the type's range makes the result non-finite
      (inf, or NaN from inf - inf / 0 · inf): the integral and the l = 0 output sum
      every grid point with a positive weight, so ``~isfinite`` of those (``results``)
      catches it (a result that overflows by itself flags a lane in vain: the scaled
      rerun gives the same ±inf);
    * underflow: partial products lose precision below the normal range when
      ``Σ_k min(0, e_k) <= -(emax - 26)`` (float32; float64 alike), e_k the exponent
      of lane input k's largest coefficient. The l <= 1 coefficients give a lower
      bound of it, so the test is conservative; a lane whose l <= 1 coefficients are
      all 0 (e.g. zero visibility) is not flagged by it.

    It runs as a small kernel after the product's (reading the result and four
    columns per input; a separate kernel measured faster than one fused into the
    product's). Flagged lanes are computed again scaled (``product._checked``)."""
    import drjit as dr
    UInt, Int, mant, bias, S = _exp_bits(Float)
    Int32 = dr.int32_array_t(Float)
    flag = None
    for r in results:
        f = ~dr.isfinite(dr.detach(r))
        flag = f if flag is None else flag | f
    lo = -(S + 1) + (26 if S < 200 else 60)
    sm = None
    for cols in lane:
        m = _maxabs(cols[:4])
        e = Int32(Int(dr.reinterpret_array(UInt, m) >> mant) - bias)
        e = dr.select(m == 0, Int32(0), dr.minimum(e, 0))
        sm = e if sm is None else sm + e
    if sm is not None:
        flag = (sm <= lo) if flag is None else flag | (sm <= lo)
    return flag


def kernel_scalars(Float, values):
    """Host scalars as kernel *variables* of type ``Float``: one upload and a
    literal-index gather per value (a list of width-1 Floats). New values reuse the
    compiled kernel (Python floats would be literals and compile it again), and one
    upload replaces one ``dr.opaque`` transfer per value."""
    import drjit as dr
    vals = np.asarray(values, dtype=np.float64).reshape(-1)
    buf = Float(vals)
    UInt32 = dr.uint32_array_t(Float)
    return [dr.gather(Float, buf, UInt32(i)) for i in range(vals.size)]


_OPAQUE_INT = {}


def _opaque(T, v):
    """A cached width-1 opaque array holding ``v``: host scale factors enter the kernel
    as data, so inputs of another magnitude reuse the compiled kernel."""
    import drjit as dr
    key = (T, v)
    hit = _OPAQUE_INT.get(key)
    if hit is None:
        if len(_OPAQUE_INT) > 256:
            _OPAQUE_INT.clear()
        hit = _OPAQUE_INT[key] = dr.opaque(T, v)
    return hit


def restore_scale(outs, E, E_host, Float):
    """``outs · 2^(E + E_host)`` per lane (E: Int32 array or None; E_host: int), in
    steps of ``2^s``, |s| <= S, all of one sign: an intermediate value never
    overflows unless the result does (then ±inf; never NaN for finite outs)."""
    import drjit as dr
    _, _, _, _, S = _exp_bits(Float)
    if E is None:   # host exponent only: 1 factor (3 at most), opaque
        e = max(-3 * S, min(3 * S, int(E_host)))
        steps = [max(-S, min(S, e))]
        e -= steps[0]
        while e:
            steps.append(max(-S, min(S, e)))
            e -= steps[-1]
        factors = [_opaque(Float, float(2.0 ** s)) for s in steps]
    else:
        Int32 = dr.int32_array_t(Float)
        e = dr.clip(E + _opaque(Int32, int(E_host)), -3 * S, 3 * S)
        factors = []
        for _ in range(3):
            s = dr.clip(e, -S, S)
            factors.append(_pow2(Float, s))
            e = e - s
    res = []
    for v in outs:
        for f in factors:
            v = v * f
        res.append(v)
    return res


def host_normalize(v):
    """(v · 2^-e, e) for a float64 numpy array with ``e`` the exponent of max|v|
    (``np.frexp``; 0 for an all-zero v): exact, max |v · 2^-e| in [0.5, 1)."""
    v = np.asarray(v, dtype=np.float64)
    m = float(np.max(np.abs(v))) if v.size else 0.0
    if m == 0.0 or not np.isfinite(m):
        return v, 0
    e = int(np.frexp(m)[1])
    return np.ldexp(v, -e), e


def can_synchronize() -> bool:
    """False inside symbolic / frozen scopes, where nothing may be evaluated."""
    import drjit as dr
    return not (dr.flag(dr.JitFlag.SymbolicScope) or dr.flag(dr.JitFlag.FreezingScope)
                or dr.flag(dr.JitFlag.ForbidSynchronization))
