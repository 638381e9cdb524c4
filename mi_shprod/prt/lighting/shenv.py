r"""``shenv``: an environment emitter defined by real SH coefficients (Mitsuba plugin).

The same scene renders with Mitsuba's own integrators (``path``, ``prb``: the
band-limited environment is evaluated per ray) and with ``shprt`` (which takes
the coefficients as its SH lighting exactly, without a projection), and its
coefficients are optimisable the Mitsuba way (``mi.traverse``).

The emitter's documentation is :data:`DOC` (the class docstring). Host-side
helpers: :func:`world_coefficients` (the frame's world coefficients, float64,
what ``shprt`` shades with) and :func:`coefficients_ad` (the same as Dr.Jit
arrays carrying gradients from ``coeffs`` and ``scale``).

Layer: imports only :mod:`mi_shprod.prt.common`, :mod:`mi_shprod.prt.lighting`
and the maths core.
"""
from __future__ import annotations

import math
import os

import numpy as np

from ...sh import MAX_ORDER, check_order, eval_sh

DOC = r"""
SH environment emitter (:monosp:`shenv`)
-----------------------------------------

.. pluginparameters::

 * - coeffs
   - |tensor|
   - The SH coefficients of the environment, order ``n`` (bands ``0 .. n-1``,
     ``n²`` coefficients per channel, flat index ``l² + l + m``; real orthonormal
     SH without the Condon–Shortley phase, θ from +z: :mod:`mi_shprod.sh`).
     Accepted shapes: ``[3, n²]`` (RGB, channels first), ``[n², 3]`` (the traversed
     layout), ``[n²]``, ``[1, n²]`` or ``[n², 1]`` (grey: the same in every channel).
     Mitsuba's parser does not take numpy arrays: pass ``mi.TensorXf(array)``
     (or use :func:`shenv_dict`). Exactly one of ``coeffs`` and ``filename``.
 * - filename
   - |string|
   - A ``.npy`` file of coefficients (shapes as for ``coeffs``), or an image
     (``.exr``, ``.hdr``, ``.png``, ... anything ``envmap`` reads) projected onto SH
     of order ``order`` exactly as ``shprt`` projects an ``envmap`` of that image
     (pixel-aligned quadrature; the map's Y-up frame, so ``shenv`` of an image with
     a ``to_world`` equals the same ``envmap`` band-limited).
 * - order
   - |int| or |string|
   - Only with an image ``filename``: the SH order, an integer in ``[1, 64]``, or
     ``auto`` (default): the smallest order capturing ``1 - tolerance`` of the map's
     energy, at most ``max_order``. With coefficients the order is implied (``n²``).
 * - tolerance
   - |float|
   - Energy tolerance of ``order = auto`` (default: 0.01).
 * - max_order
   - |int|
   - Largest order of ``order = auto`` (default: 12).
 * - scale
   - |float|
   - Radiance multiplier (default: 1). Differentiable.
 * - to_world
   - |transform|
   - A rotation of the environment (default: none): the radiance arriving from
     world direction ``d`` is ``F(d) = scale · Σ c_lm y_lm(to_world⁻¹ d)``.
     Translations are ignored; scales, shears and mirrors are refused.

The emitted radiance is the band-limited function itself, **not clamped**: a
truncated SH expansion may go negative somewhere, and ``path`` and ``shprt`` then
integrate the same (signed) function.

Sampling: directions are sampled uniformly on the sphere (pdf ``1/(4π)``), which
is correct for any coefficients (signed ones included) and costs variance only
for very peaked environments. Particle tracing (``ptracer``, ``sample_ray``) is
not supported (the emitter does not know the scene's bounds): it returns zero.
RGB and monochrome JIT variants only (``llvm_ad_rgb``, ``cuda_ad_rgb``, ``*_mono``;
a mono variant takes the luminance of RGB coefficients); spectral and scalar
variants are refused at construction.

Parameters exposed by ``mi.traverse``: ``coeffs`` (a ``mi.TensorXf`` of shape
``[n², C]``, C = 3 in RGB variants, row ``i`` = flat SH index; differentiable),
``scale`` (``mi.Float``, differentiable) and ``to_world`` (not differentiable).
After ``params['env.coeffs'] = new; params.update()`` both ``path`` and ``shprt``
render the new lighting; the order may change with the new shape.

.. tabs::

    .. code-tab:: xml

        <emitter type="shenv">
            <string name="filename" value="sky.exr"/>
            <integer name="order" value="5"/>
            <transform name="to_world"><rotate z="1" angle="30"/></transform>
        </emitter>

    .. code-tab:: python

        'type': 'shenv',
        'coeffs': mi.TensorXf(c),      # numpy [3, n²]
        'scale': 2.0
"""

_CLASSES = {}
FAR = 1.0e6          # shadow-ray distance of sampled directions (times 1 + |p|): see _far


def _check_variant(variant):
    if variant is None:
        raise RuntimeError("shenv: no Mitsuba variant is set")
    if variant.startswith("scalar") or "spectral" in variant or "polarized" in variant:
        raise RuntimeError(f"shenv: the '{variant}' variant is not supported: the SH environment emits "
                           "RGB (or monochrome) channels in a JIT variant; use e.g. 'llvm_ad_rgb' or "
                           "'cuda_ad_rgb'.")


def _channels() -> int:
    import mitsuba as mi
    return 1 if "mono" in mi.variant() else 3


def _is_square(k: int) -> bool:
    r = int(round(math.sqrt(k)))
    return k >= 1 and r * r == k


SHAPES = "[3, n²], [n², 3], [n²], [1, n²] or [n², 1] (n ≥ 1)"


def parse_coeffs(value, C: int | None = None, name: str = "coeffs") -> np.ndarray:
    """Coefficients in any accepted layout (numpy, a Dr.Jit tensor or array, a list)
    -> float64 ``[C, n²]``; a ValueError naming ``name`` for a bad shape, a count
    that is no square, an order above MAX_ORDER or non-finite values."""
    import drjit as dr
    C = _channels() if C is None else C
    if dr.is_tensor_v(value) or dr.is_array_v(value):
        value = dr.detach(value)
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as ex:
        raise ValueError(f"shenv: '{name}' must be an array of shape {SHAPES}, got {type(value).__name__}") from ex
    if a.ndim == 1 and _is_square(a.size):
        a = a[None, :]
    elif a.ndim == 2 and a.shape[0] in (1, 3) and _is_square(a.shape[1]):
        pass
    elif a.ndim == 2 and a.shape[1] in (1, 3) and _is_square(a.shape[0]):
        a = a.T
    else:
        raise ValueError(f"shenv: '{name}' must have shape {SHAPES}, i.e. a square number of "
                         f"coefficients per channel; got shape {tuple(a.shape)}")
    n = int(round(math.sqrt(a.shape[1])))
    if n > MAX_ORDER:
        raise ValueError(f"shenv: '{name}' has order {n} (n² = {a.shape[1]} coefficients per channel); "
                         f"the accepted range is 1 <= n <= {MAX_ORDER}")
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0]
        raise ValueError(f"shenv: '{name}' must be finite; entry (channel {bad[0]}, index {bad[1]}) "
                         f"is {a[tuple(bad)]}")
    if a.shape[0] == C:
        return a
    if C == 1:        # mono variant, RGB coefficients: their luminance
        return (np.array([0.212671, 0.715160, 0.072169]) @ a)[None, :]
    return np.repeat(a, C, axis=0)


def shenv_dict(coeffs, **props) -> dict:
    """``{'type': 'shenv', 'coeffs': mi.TensorXf(...), **props}`` from numpy
    coefficients of any accepted layout (Mitsuba's parser takes no numpy arrays)."""
    import mitsuba as mi
    c = parse_coeffs(coeffs)
    return {"type": "shenv", "coeffs": mi.TensorXf(np.ascontiguousarray(c.T, dtype=np.float32)), **props}


def _order_prop(props):
    if "order" not in props:
        return None
    v = props["order"]
    if isinstance(v, str):
        if v.strip().lower() == "auto":
            return None
        try:
            v = int(v)
        except ValueError:
            raise ValueError(f"shenv: 'order' must be an integer in [1, {MAX_ORDER}] or 'auto', got {v!r}") from None
    if isinstance(v, float) and v.is_integer():
        v = int(v)
    if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= MAX_ORDER:
        raise ValueError(f"shenv: 'order' must be an integer in [1, {MAX_ORDER}] or 'auto', got {v!r}")
    return v


def load_file(filename: str, order=None, tolerance: float = 0.01, max_order: int = 12, C: int | None = None):
    """Coefficients ``[C, n²]`` (float64) of a ``.npy`` file, or of an image projected
    onto SH like an ``envmap`` of it (``order=None``: the energy rule)."""
    import mitsuba as mi
    path = str(mi.file_resolver().resolve(filename))
    if not os.path.isfile(path):
        raise ValueError(f"shenv: 'filename' {filename!r} does not exist")
    if path.lower().endswith(".npy"):
        if order is not None:
            raise ValueError("shenv: 'order' applies only to an image 'filename'; a .npy file's order "
                             "is implied by its n² coefficients")
        return parse_coeffs(np.load(path), C, name="filename")
    from .projection import _pick_order, project_envmap
    env = mi.load_dict({"type": "envmap", "filename": path})
    coeffs, energy, _ = project_envmap(env, order if order is not None else max_order)
    _, n, _, _ = _pick_order(coeffs, energy, order, tolerance, max_order)
    return parse_coeffs(coeffs[:, :n * n], C, name="filename")


def check_rotation_matrix(M, name: str = "to_world") -> np.ndarray:
    """The 3x3 rotation part of a 4x4 (or 3x3) matrix; a ValueError naming ``name``
    unless it is a rotation (singular values 1 within 1e-5, det +1)."""
    M = np.asarray(M, dtype=np.float64)
    R = M[:3, :3]
    if not np.all(np.isfinite(R)):
        raise ValueError(f"shenv: '{name}' must be a finite rotation, got\n{R}")
    sv = np.linalg.svd(R, compute_uv=False)
    if np.abs(sv - 1.0).max() > 1e-5 or np.linalg.det(R) < 0:
        raise ValueError(f"shenv: '{name}' must be a rotation (singular values 1, det +1); got singular "
                         f"values {np.round(sv, 6).tolist()}, det {np.linalg.det(R):.4g}: scales, shears and "
                         "mirrors are not supported (use 'scale' for brightness)")
    return R


def _matrix_np(T) -> np.ndarray:
    import drjit as dr
    M = np.array(dr.detach(T.matrix), dtype=np.float64)
    return M.reshape(4, 4) if M.size == 16 else M[..., 0]


def shenv_class(variant=None):
    """The ``SHEnvEmitter`` class for a JIT variant (default: the active one)."""
    import mitsuba as mi
    variant = variant or mi.variant()
    _check_variant(variant)
    if variant != mi.variant():
        raise RuntimeError(f"shenv: shenv_class({variant!r}) needs that variant to be active")
    cls = _CLASSES.get(variant)
    if cls is None:
        cls = _CLASSES[variant] = _define_class()
    return cls


def _define_class():
    import mitsuba as mi
    import drjit as dr

    class SHEnvEmitter(mi.Emitter):
        __doc__ = DOC

        def __init__(self, props=None):
            if props is None:
                props = mi.Properties("shenv")
            super().__init__(props)
            _check_variant(mi.variant())
            self.m_flags = mi.EmitterFlags.Infinite | mi.EmitterFlags.SpatiallyVarying
            C = _channels()
            has_c, has_f = "coeffs" in props, "filename" in props
            order = _order_prop(props)
            tol = float(props.get("tolerance", 0.01))
            if not (0.0 <= tol < 1.0):
                raise ValueError(f"shenv: 'tolerance' must be in [0, 1), got {tol}")
            max_order = props.get("max_order", 12)
            check_order(max_order, "shenv: 'max_order'")
            if has_c == has_f:
                raise ValueError("shenv: give exactly one of 'coeffs' (an array of shape "
                                 f"{SHAPES}) and 'filename' (.npy coefficients or an image)")
            if has_c:
                if order is not None:
                    raise ValueError("shenv: 'order' applies only to an image 'filename'; with 'coeffs' "
                                     "the order is implied by the n² coefficients")
                c = parse_coeffs(props["coeffs"], C)
            else:
                c = load_file(str(props["filename"]), order, tol, max_order, C)
            sc = float(props.get("scale", 1.0))
            if not math.isfinite(sc):
                raise ValueError(f"shenv: 'scale' must be finite, got {sc}")
            T = props.get("to_world", None)
            M = np.eye(4) if T is None else np.array(T.matrix, dtype=np.float64).reshape(4, 4)
            check_rotation_matrix(M)
            self.coeffs = mi.TensorXf(np.ascontiguousarray(c.T, dtype=np.float32))
            self.scale = mi.Float(sc)
            self.to_world = mi.Transform4f(M)
            self.parameters_changed([])

        # ---- parameters
        def traverse(self, cb):
            cb.put("coeffs", self.coeffs, mi.ParamFlags.Differentiable)
            cb.put("scale", self.scale, mi.ParamFlags.Differentiable)
            cb.put("to_world", self.to_world, mi.ParamFlags.NonDifferentiable)

        def parameters_changed(self, keys=None):
            """Re-derives the order, channel count and the inverse rotation (and checks
            the new values) from the traversed ``coeffs``, ``scale`` and ``to_world``."""
            c = self.coeffs
            if not dr.is_tensor_v(c):
                c = mi.TensorXf(c)
            shape = tuple(c.shape)
            C = _channels()
            if len(shape) != 2 or shape[1] != C or not _is_square(shape[0]):
                # another accepted layout (e.g. [3, n²] or flat): bring it to [n², C]
                host = parse_coeffs(c, C)
                c = mi.TensorXf(np.ascontiguousarray(host.T, dtype=np.float32)) if not dr.grad_enabled(c) \
                    else _relayout(c, host.shape[1], C)
            self.coeffs = c
            n = int(round(math.sqrt(c.shape[0])))
            if n > MAX_ORDER:
                raise ValueError(f"shenv: 'coeffs' has order {n}; the accepted range is 1 <= n <= {MAX_ORDER}")
            if keys is None or not keys or "coeffs" in keys:
                if not np.all(np.isfinite(np.asarray(dr.detach(c.array)))):
                    raise ValueError("shenv: 'coeffs' must be finite (NaN or Inf given)")
            s = self.scale
            if not dr.is_array_v(s):
                self.scale = s = mi.Float(s)
            if not np.all(np.isfinite(np.asarray(dr.detach(s)))):
                raise ValueError(f"shenv: 'scale' must be finite, got {s}")
            R = check_rotation_matrix(_matrix_np(self.to_world))
            self.n, self.C = n, C
            self.rotation = R                        # float64, world from local
            self._to_local = mi.Matrix3f(R.T.astype(np.float32))

        # ---- evaluation
        def _radiance(self, d_world, active=True):
            """F(d) for world directions d (arriving-from): scale · Σ c_i y_i(R⁻¹ d)."""
            d = self._to_local @ d_world
            Y = eval_sh(self.n, d)
            out = dr.zeros(mi.Spectrum, dr.width(d))
            arr = self.coeffs.array
            for i, y in enumerate(Y):
                out += dr.gather(mi.Spectrum, arr, mi.UInt32(i)) * y
            return out * self.scale

        def eval(self, si, active=True):
            return dr.select(active, self._radiance(-si.wi, active), 0.0)

        def sample_direction(self, it, sample, active=True):
            d = mi.warp.square_to_uniform_sphere(sample)
            dist = _far(it.p)
            ds = dr.zeros(mi.DirectionSample3f)
            ds.p = dr.fma(d, dist, it.p)
            ds.n = -d
            ds.uv = sample
            ds.time = it.time
            ds.pdf = dr.select(active, 1.0 / (4.0 * math.pi), 0.0)
            ds.delta = mi.Bool(False)
            ds.emitter = mi.EmitterPtr(self)
            ds.d = d
            ds.dist = dist
            w = dr.select(active, self._radiance(d, active) * (4.0 * math.pi), 0.0)
            return ds, w

        def pdf_direction(self, it, ds, active=True):
            return dr.select(active, 1.0 / (4.0 * math.pi), 0.0)

        def eval_direction(self, it, ds, active=True):
            return dr.select(active, self._radiance(ds.d, active), 0.0)

        def sample_ray(self, time, sample1, sample2, sample3, active=True):
            # unsupported (the scene's bounds are unknown to a Python emitter): no energy
            return dr.zeros(mi.Ray3f), dr.zeros(mi.Spectrum)

        def sample_position(self, time, sample, active=True):
            return dr.zeros(mi.PositionSample3f), mi.Float(0.0)

        def pdf_position(self, ps, active=True):
            return mi.Float(0.0)

        def sample_wavelengths(self, si, sample, active=True):
            return dr.zeros(mi.Wavelength), dr.full(mi.Spectrum, 1.0)

        def bbox(self):
            return mi.ScalarBoundingBox3f()

        def to_string(self):
            return f"SHEnvEmitter[order={self.n}, channels={self.C}]"

    SHEnvEmitter.__name__ = SHEnvEmitter.__qualname__ = "SHEnvEmitter"
    return SHEnvEmitter


def _relayout(c, k, C):
    """A gradient-carrying tensor of another accepted layout as ``[k, C]`` (Dr.Jit
    gathers, so gradients flow back to the given tensor)."""
    import drjit as dr
    import mitsuba as mi
    shape = tuple(c.shape)
    i = dr.arange(mi.UInt32, k * C)
    row, ch = i // C, i % C
    if len(shape) == 1 or (len(shape) == 2 and shape[0] == 1):        # grey
        idx = row
    elif len(shape) == 2 and shape[1] == k:                             # [C', k]
        idx = (ch if shape[0] == C else 0 * ch) * k + row
    else:                                                               # [k, C'] with C' != C
        idx = row * shape[1]
    return mi.TensorXf(dr.gather(mi.Float, c.array, idx), (k, C))


def _far(p):
    """Distance of a sampled direction's end point: far outside any realistic scene
    (a Python emitter is not told the scene's bounds), growing with |p| so that the
    shadow ray passes every occluder."""
    import drjit as dr
    return FAR * (1.0 + dr.norm(p))


def _factory(props):
    return shenv_class()(props)


def register():
    """Register ``shenv`` for the active variant (no-op when none is set or the
    variant is not supported: the error then comes with the first construction)."""
    import mitsuba as mi
    v = mi.variant()
    if v is None:
        return False
    mi.register_emitter("shenv", _factory)
    return True


def is_shenv(emitter) -> bool:
    return type(emitter).__name__ == "SHEnvEmitter" and hasattr(emitter, "coeffs")


def world_coefficients(emitter) -> np.ndarray:
    """This frame's world coefficients ``[C, n²]`` (float64): the traversed ``coeffs``
    rotated by ``to_world`` band by band and times ``scale``, so that
    ``F(d) = Σ c_world · y(d)`` exactly (what ``shprt`` shades with)."""
    from .projection import shenv_coefficients
    return shenv_coefficients(emitter)


def coefficients_ad(emitter) -> list:
    """This frame's world coefficients as ``C`` lists of ``n²`` width-1 ``mi.Float``,
    computed by Dr.Jit arithmetic from the traversed ``coeffs`` and ``scale`` (so they
    carry their gradients; the rotation by ``to_world`` is a constant per band)."""
    import drjit as dr
    import mitsuba as mi
    from .projection import band_rotations
    n, C = emitter.n, emitter.C
    arr = emitter.coeffs.array
    s = emitter.scale
    loc = [[dr.gather(mi.Float, arr, mi.UInt32(i * C + ch)) for i in range(n * n)] for ch in range(C)]
    R = emitter.rotation
    if np.allclose(R, np.eye(3), atol=1e-12):
        return [[v * s for v in row] for row in loc]
    out = [[None] * (n * n) for _ in range(C)]
    for l, D in enumerate(band_rotations(R, n)):
        b = l * l
        for ch in range(C):
            for i in range(2 * l + 1):
                acc = None
                for j in range(2 * l + 1):
                    if abs(D[i, j]) > 1e-15:
                        t = loc[ch][b + j] * float(D[i, j])
                        acc = t if acc is None else acc + t
                out[ch][b + i] = (acc if acc is not None else dr.zeros(mi.Float, 1)) * s
    return out
