r"""Inverse lighting through ``shprt``: the SH environment (and optionally the
diffuse albedos) of a known scene recovered from images of it.

:func:`fit_lighting` takes a scene with known geometry, materials and cameras and
one image per camera. It puts an ``shenv`` of the requested order in place of the
scene's environment (or uses the scene's own ``shenv``), renders every view with
``shprt`` at ``max_depth = 2`` (direct light), takes the mean squared error
against the images and runs ``mi.ad.Adam`` on the ``shenv`` coefficients (and,
with ``albedo=True``, on the diffuse reflectances), the Mitsuba way
(``mi.traverse`` + ``mi.render(..., seed_grad=...)`` + ``dr.backward``).

Why iterations are cheap: ``shprt``'s derivative with respect to the lighting is
exact and free of Monte-Carlo noise (the image is a fixed linear function of the
coefficients, up to the camera samples' anti-aliasing), so the optimiser sees the
gradient of one deterministic quadratic, at 2 samples per pixel. The learning
rate decays geometrically to 5 % of itself over the iterations (Adam's steps are
about the learning rate in size, so the decay is what brings the error down near
the minimum). Adam normalises each coordinate on its own, and the SH basis images
are far from orthogonal, so it approaches the minimum slowly once near it.

``shprt`` renders without clamping negative radiance here (``clamp_negative =
False``, as ``path`` integrates a signed ``shenv``), and with ``light_order`` set
to the fitted order, so that the image is exactly linear in every coefficient.

Initialisation (documented, not hidden): the start is a grey constant
environment (band 0 only) whose brightness per channel is the least-squares
scale of one render with unit band-0 lighting against the images. This is exact
arithmetic, not a fit of the other coefficients: the image is linear in the
lighting, so the best multiple of one render is a ratio of two sums. With
``init=`` the start is given instead (and nothing is solved). ``solve='lstsq'``
instead starts from the closed-form least-squares lighting (:func:`lstsq_init`:
``n²`` renders per view of the unit lighting of each coefficient, then a linear
solve; exact for the loss the Adam loop minimises, at the cost of ``n²`` forward
renders per view), optionally refined by Adam; the gradient loop stays the
default.

:func:`torch_render` exposes the render to PyTorch through Dr.Jit's
``@dr.wrap(source="torch", target="drjit")``: SH coefficients as a
``torch.Tensor`` in, the image as a ``torch.Tensor`` out, with gradients both ways.

Conditions are ``shprt``'s for lighting gradients (``max_depth = 2``,
``lobe_sampling = 'never'``, exact grid); a render that cannot provide them
raises ``GradientError`` (``mi_shprod.prt.common.errors``).

Layer: the top of :mod:`mi_shprod.prt` (imports its lighting stage and Mitsuba).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .lighting.shenv import _channels  # the variant's colour channels, one definition

ENV_ID = "fit_env"
DEFAULT_ITERATIONS = 40
SHPRT_DEFAULTS = {"type": "shprt", "max_depth": 2, "lobe_sampling": "never", "clamp_negative": False,
                  "progress": False}
ALBEDO_SUFFIXES = (".reflectance.value", ".reflectance.data")


@dataclass
class FitResult:
    """What :func:`fit_lighting` recovered.

    ``coeffs``: the SH coefficients ``[C, n²]`` (numpy float64; C = 3 in RGB
    variants); ``albedo``: parameter key -> recovered value (numpy) for each
    albedo optimised; ``losses``: the loss of every iteration (before its step);
    ``history``: the coefficients after every step; ``times``: seconds since the
    start after every step (the initialisation included); ``init`` and
    ``init_seconds``: the start and the seconds until it (scene, integrator, start); ``seconds``: the whole
    fit; ``seconds_per_iteration``: the mean of one iteration (all views, forward
    and backward, and the step); ``scene``, ``params`` (its ``mi.traverse``),
    ``env_key`` (``'<id>.coeffs'``), ``integrator``: for rendering the result."""
    coeffs: np.ndarray
    albedo: dict
    losses: list
    history: list
    times: list
    seconds: float
    seconds_per_iteration: float
    scene: object = field(repr=False)
    params: object = field(repr=False)
    env_key: str
    integrator: object = field(repr=False)
    init: np.ndarray = field(default=None, repr=False)
    init_seconds: float = 0.0

    @property
    def order(self) -> int:
        return int(round(math.sqrt(self.coeffs.shape[1])))


# --------------------------------------------------------------------------- inputs

def _check_order(order) -> int:
    from ..sh import MAX_ORDER
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or not 1 <= int(order) <= MAX_ORDER:
        raise ValueError(f"fit_lighting: 'order' must be an integer in [1, {MAX_ORDER}], got {order!r}")
    return int(order)


def _sensors(scene, sensors) -> list:
    import mitsuba as mi
    all_s = list(scene.sensors())
    if sensors is None:
        if not all_s:
            raise ValueError("fit_lighting: 'scene' has no sensors; give the cameras of the images in "
                             "the scene or as 'sensors'")
        return all_s
    if isinstance(sensors, (int, mi.Sensor)):
        sensors = [sensors]
    out = []
    for s in sensors:
        if isinstance(s, (int, np.integer)):
            if not 0 <= int(s) < len(all_s):
                raise ValueError(f"fit_lighting: 'sensors' index {s} is out of range; the scene has "
                                 f"{len(all_s)} sensor(s)")
            out.append(all_s[int(s)])
        elif isinstance(s, mi.Sensor):
            out.append(s)
        else:
            raise ValueError(f"fit_lighting: 'sensors' must hold sensor indices or mi.Sensor objects, "
                             f"got {type(s).__name__}")
    if not out:
        raise ValueError("fit_lighting: 'sensors' is empty")
    return out


def film_shape(sensor) -> tuple:
    """``(height, width)`` of a sensor's film (its crop window)."""
    w, h = (int(x) for x in sensor.film().crop_size())
    return h, w


def as_image(img, name: str = "images[0]") -> np.ndarray:
    """An image (numpy, ``mi.Bitmap``, ``mi.TensorXf``, a file name) as float32
    ``[H, W, C]``."""
    import mitsuba as mi
    import drjit as dr
    if isinstance(img, str):
        img = mi.Bitmap(img)
    if isinstance(img, mi.Bitmap):
        img = img.convert(mi.Bitmap.PixelFormat.RGB if _channels() == 3 else mi.Bitmap.PixelFormat.Y,
                          mi.Struct.Type.Float32, srgb_gamma=False)
    if dr.is_array_v(img) or dr.is_tensor_v(img):
        img = dr.detach(img)
    try:
        a = np.array(img, dtype=np.float32)
    except (TypeError, ValueError) as ex:
        raise ValueError(f"fit_lighting: '{name}' is not an image (got {type(img).__name__})") from ex
    if a.ndim == 2:
        a = a[..., None]
    return a


def _images(images, sensors) -> list:
    if isinstance(images, np.ndarray) and images.ndim == 4:
        images = list(images)
    elif not isinstance(images, (list, tuple)):
        images = [images]
    if len(images) != len(sensors):
        raise ValueError(f"fit_lighting: 'images' holds {len(images)} image(s) but there are "
                         f"{len(sensors)} sensor(s); give one image per sensor, in order")
    C = _channels()
    out = []
    for i, img in enumerate(images):
        a = as_image(img, f"images[{i}]")
        h, w = film_shape(sensors[i])
        if a.shape[:2] != (h, w) or a.shape[2] not in (C, 4 if C == 3 else C):
            raise ValueError(f"fit_lighting: 'images[{i}]' has shape {tuple(a.shape)}, but sensor {i}'s film "
                             f"is {w}x{h}: expected ({h}, {w}, {C})")
        a = np.ascontiguousarray(a[..., :C])
        if not np.all(np.isfinite(a)):
            bad = tuple(int(x) for x in np.argwhere(~np.isfinite(a))[0])
            raise ValueError(f"fit_lighting: 'images[{i}]' has a non-finite value {a[bad]} at {bad}")
        out.append(a)
    return out


# --------------------------------------------------------------------------- the scene

def _is_environment(em) -> bool:
    import mitsuba as mi
    f = em.flags()
    return em.get_shape() is None and (mi.has_flag(f, mi.EmitterFlags.Infinite) or
                                   mi.has_flag(f, mi.EmitterFlags.DeltaDirection))


def fit_scene(scene, order: int):
    """``(scene, env id)``: ``scene`` itself when its one environment is an ``shenv``,
    else a scene of the same shapes, sensors and local lights (the same objects)
    with an ``shenv`` in place of its environment (envmap, constant, sky,
    directional lights: all that arrives from infinitely far), grey, of ``order``."""
    import mitsuba as mi
    from .lighting.emitters import emitter_kind
    from .lighting.shenv import shenv_dict
    envs = [e for e in scene.emitters() if _is_environment(e)]
    if len(envs) == 1 and emitter_kind(envs[0]) == "shenv" and envs[0].id():
        return scene, envs[0].id()
    d = {"type": "scene"}
    used = set()

    def key(obj, base):
        k = obj.id() if obj.id() and obj.id() not in used else base
        while k in used:
            k += "_"
        used.add(k)
        return k
    for i, s in enumerate(scene.shapes()):
        d[key(s, f"shape_{i}")] = s
    for i, s in enumerate(scene.sensors()):
        d[key(s, f"sensor_{i}")] = s
    for i, e in enumerate(scene.emitters()):
        if e.get_shape() is None and not _is_environment(e):
            d[key(e, f"emitter_{i}")] = e
    env_id = ENV_ID
    while env_id in used:
        env_id += "_"
    c = np.zeros((1, order * order))
    c[0, 0] = 1.0
    d[env_id] = shenv_dict(c)
    return mi.load_dict(d), env_id


def albedo_keys(params) -> list:
    """The diffuse-reflectance parameters of a traversed scene (``*.reflectance.value``
    colours and ``*.reflectance.data`` textures)."""
    return [k for k in params.keys() if k.endswith(ALBEDO_SUFFIXES)]


def _coeff_tensor(c: np.ndarray):
    import mitsuba as mi
    return mi.TensorXf(np.ascontiguousarray(np.asarray(c, np.float64).T, dtype=np.float32))


def _coeffs_np(t) -> np.ndarray:
    import drjit as dr
    a = np.array(dr.detach(t), dtype=np.float64)
    return a.T if a.ndim == 2 else a[None, :]


def make_integrator(**shprt_props):
    """``shprt`` with the properties lighting gradients need (:data:`SHPRT_DEFAULTS`),
    overridden by ``shprt_props``; give ``light_order`` (the fitted order) so that
    every coefficient is rendered and differentiated (an ``auto`` order drops bands
    below its energy tolerance)."""
    import mitsuba as mi
    return mi.load_dict({**SHPRT_DEFAULTS, **shprt_props})


# --------------------------------------------------------------------------- progress

class _Progress:
    def __init__(self, total, enabled):
        self.bar, self.total, self.enabled, self.last = None, total, enabled, 0.0
        if enabled:
            try:
                from tqdm.auto import tqdm
                self.bar = tqdm(total=total, desc="fit_lighting", unit="it")
            except ImportError:
                self.bar = None

    def update(self, it, loss):
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.set_postfix(loss=f"{loss:.4g}", refresh=False)
            self.bar.update(1)
            return
        now = time.perf_counter()
        if it + 1 == self.total or now - self.last > 1.0:
            import mitsuba as mi
            self.last = now
            mi.Log(mi.LogLevel.Info, f"fit_lighting: iteration {it + 1}/{self.total}, loss {loss:.6g}")

    def close(self):
        if self.bar is not None:
            self.bar.close()


# --------------------------------------------------------------------------- the fit

def _render(scene, params, sensor, integ, spp, seed):
    import mitsuba as mi
    return mi.render(scene, params, sensor=sensor, integrator=integ, spp=spp, seed=seed, seed_grad=seed + 1)


def grey_init(scene, params, env_key, sensors, images, integ, spp, order) -> np.ndarray:
    """The start of the fit: band 0 only, per channel the least-squares multiple
    ``<I₁, Y> / <I₁, I₁>`` of the render ``I₁`` under unit band-0 lighting (the image
    is linear in the lighting, so this is the exact best grey constant)."""
    import mitsuba as mi
    import drjit as dr
    C = images[0].shape[2]
    c = np.zeros((C, order * order))
    c[:, 0] = 1.0
    params[env_key] = _coeff_tensor(c)
    params.update()
    num, den = np.zeros(C), np.zeros(C)
    with dr.suspend_grad():
        for s, y in zip(sensors, images):
            i1 = np.array(mi.render(scene, params, sensor=s, integrator=integ, spp=spp, seed=0),
                          dtype=np.float64)[..., :C]
            num += (i1 * y).sum(axis=(0, 1))
            den += (i1 * i1).sum(axis=(0, 1))
    c[:, 0] = np.where(den > 0, num / np.maximum(den, 1e-30), 1.0)
    return c


def lstsq_init(scene, params, env_key, sensors, images, integ, spp, order, seed=0) -> np.ndarray:
    """The least-squares lighting ``argmin_c Σ_views |I(c) − Y|²`` in closed form: with
    negative radiance not clamped the image is linear in the coefficients, ``I(c) =
    Σ_k c_k B_k`` per channel, so ``n²`` renders per view of the unit lighting of
    each coefficient (the same camera samples as the fit's: fixed ``seed``) give the
    basis ``B_k``, and a per-channel linear least-squares solve the minimiser."""
    import mitsuba as mi
    import drjit as dr
    C, n2 = images[0].shape[2], order * order
    Y = np.concatenate([y.reshape(-1, C) for y in images]).astype(np.float64)
    A = np.empty((Y.shape[0], C, n2))
    with dr.suspend_grad():
        for k in range(n2):
            c = np.zeros((C, n2))
            c[:, k] = 1.0
            params[env_key] = _coeff_tensor(c)
            params.update()
            A[:, :, k] = np.concatenate([np.array(mi.render(scene, params, sensor=s, integrator=integ, spp=spp,
                                                            seed=seed + 2 * v), dtype=np.float64).reshape(-1, C)
                                         for v, s in enumerate(sensors)])
    return np.stack([np.linalg.lstsq(A[:, ch, :], Y[:, ch], rcond=None)[0] for ch in range(C)])


def fit_lighting(scene, images, order, sensors=None, albedo=False, iterations=DEFAULT_ITERATIONS,
                 lr=None, spp=2, progress=True, init=None, lr_decay=0.05, albedo_lr=0.05, seed=0,
                 solve="adam", **shprt_props) -> FitResult:
    """Recover the SH environment of order ``order`` (and, with ``albedo=True``, the
    diffuse albedos) of a known scene from images of it.

    * ``scene``: a loaded ``mi.Scene`` (known shapes, BSDFs, sensors); its
      environment is replaced by an ``shenv`` (module docstring; the scene itself is
      not changed, but the shapes and BSDFs are shared, so ``albedo=True`` updates
      the scene's BSDFs too);
    * ``images``: one image per sensor (numpy ``[H, W, C]``, ``mi.Bitmap``,
      ``mi.TensorXf`` or a file name), linear radiance as ``shprt`` (or ``path`` at
      ``max_depth = 2``) renders it;
    * ``sensors``: the cameras of the images (indices into ``scene.sensors()`` or
      ``mi.Sensor`` objects; default: all of the scene's, in order);
    * ``iterations``, ``lr`` (Adam's learning rate for the coefficients; default a
      tenth of the initial band-0 coefficient), ``lr_decay`` (the learning rate
      decays geometrically to ``lr * lr_decay`` at the last iteration; 1: none),
      ``albedo_lr``, ``spp`` (camera samples per pixel, re-seeded every iteration),
      ``progress`` (a tqdm bar when tqdm is installed, else Mitsuba's log),
      ``init`` (start coefficients, any ``shenv`` layout; default: :func:`grey_init`),
      ``seed``;
    * ``solve``: ``'adam'`` (the default: the gradient loop from :func:`grey_init`)
      or ``'lstsq'``: the start is the closed-form least-squares lighting
      (:func:`lstsq_init`, ``n²`` renders per view; lighting only, not with
      ``albedo``), after which ``iterations`` Adam steps (default learning rate a
      hundredth of the band-0 coefficient) refine it (0: none);
    * ``shprt_props``: properties of the ``shprt`` integrator, over
      :data:`SHPRT_DEFAULTS` and ``light_order = order`` (an ``auto`` light order
      would drop the bands holding less than its tolerance of the energy, and with
      them their gradients).

    The loss is the mean over views of the mean squared pixel error. Returns a
    :class:`FitResult`. ``albedo=True``: the lighting and the albedos are known
    only up to a common factor from shading alone (``a · L`` is what a diffuse
    surface shows); pixels that see the environment directly fix the factor.
    """
    import mitsuba as mi
    import drjit as dr
    from .lighting.shenv import parse_coeffs
    order = _check_order(order)
    if not isinstance(iterations, (int, np.integer)) or iterations < 0:
        raise ValueError(f"fit_lighting: 'iterations' must be an integer >= 0, got {iterations!r}")
    if not isinstance(spp, (int, np.integer)) or spp < 1:
        raise ValueError(f"fit_lighting: 'spp' must be an integer >= 1, got {spp!r}")
    sensors = _sensors(scene, sensors)
    images = _images(images, sensors)
    t0 = time.perf_counter()
    scene2, env_id = fit_scene(scene, order)
    env_key = f"{env_id}.coeffs"
    integ = make_integrator(**{"light_order": order, **shprt_props})
    params = mi.traverse(scene2)
    akeys = albedo_keys(params) if albedo else []
    if albedo and not akeys:
        raise ValueError("fit_lighting: 'albedo=True' but the scene has no diffuse reflectance parameter "
                         f"(keys ending in {ALBEDO_SUFFIXES})")
    params.keep([env_key] + akeys)
    if solve not in ("adam", "lstsq"):
        raise ValueError(f"fit_lighting: 'solve' must be 'adam' or 'lstsq', got {solve!r}")
    if solve == "lstsq" and (albedo or init is not None):
        raise ValueError("fit_lighting: 'solve='lstsq'' fits the lighting alone: not with 'albedo' or 'init'")
    if solve == "lstsq":
        c0 = lstsq_init(scene2, params, env_key, sensors, images, integ, spp, order, seed)
    elif init is None:
        c0 = grey_init(scene2, params, env_key, sensors, images, integ, spp, order)
    else:
        c0 = parse_coeffs(init, name="init")
        c0 = np.pad(c0, ((0, 0), (0, max(0, order * order - c0.shape[1]))))[:, :order * order]
    if lr is None:
        lr = (0.01 if solve == "lstsq" else 0.1) * float(np.abs(c0[:, 0]).mean() or 1.0)
    t_init = time.perf_counter() - t0
    targets = [mi.TensorXf(y) for y in images]
    opt = mi.ad.Adam(lr=lr)
    opt[env_key] = _coeff_tensor(c0)
    for k in akeys:
        opt[k] = params[k]
    if akeys:
        opt.set_learning_rate({k: albedo_lr for k in akeys})
    params.update(opt)
    losses, history, times = [], [], []
    bar = _Progress(iterations, progress)
    try:
        for it in range(iterations):
            f = lr_decay ** (it / max(1, iterations - 1))
            opt.set_learning_rate({env_key: lr * f, **{k: albedo_lr * f for k in akeys}})
            total = 0.0
            for v, (s, y) in enumerate(zip(sensors, targets)):
                img = _render(scene2, params, s, integ, spp, seed + 2 * (it * len(sensors) + v))
                loss = dr.mean(dr.square(img - y), axis=None) / len(sensors)
                dr.backward(loss)
                total += float(loss.array[0])
            opt.step()
            for k in akeys:
                opt[k] = dr.clip(opt[k], 0.0, 1.0)
            params.update(opt)
            losses.append(total)
            history.append(_coeffs_np(opt[env_key]))
            times.append(time.perf_counter() - t0)
            bar.update(it, total)
    finally:
        bar.close()
    seconds = time.perf_counter() - t0
    coeffs = _coeffs_np(opt[env_key]) if iterations else c0
    return FitResult(coeffs=coeffs, albedo={k: np.array(dr.detach(opt[k])) for k in akeys}, losses=losses,
                     history=history, times=times, seconds=seconds,
                     seconds_per_iteration=(times[-1] - times[0]) / (len(times) - 1) if len(times) > 1
                     else (times[0] if times else 0.0),
                     scene=scene2, params=params, env_key=env_key, integrator=integ, init=c0,
                     init_seconds=t_init)


def render_result(result: FitResult, sensor=None, spp: int = 4, integrator=None):
    """A render (numpy ``[H, W, C]``) of the fitted scene with the recovered lighting
    (``shprt`` unless ``integrator`` is given; ``sensor``: an ``mi.Sensor`` or an index
    into the fitted scene's sensors, default the first)."""
    import mitsuba as mi
    import drjit as dr
    if sensor is None or isinstance(sensor, (int, np.integer)):
        sensor = result.scene.sensors()[int(sensor or 0)]
    result.params[result.env_key] = _coeff_tensor(result.coeffs)
    for k, v in result.albedo.items():
        result.params[k] = type(result.params[k])(v) if not dr.is_tensor_v(result.params[k]) else mi.TensorXf(v)
    result.params.update()
    with dr.suspend_grad():
        return np.array(mi.render(result.scene, sensor=sensor, integrator=integrator or result.integrator,
                                  spp=spp))


# --------------------------------------------------------------------------- PyTorch

def torch_render(scene, params, env_key, sensors, integrator, spp: int = 2, seed: int = 0):
    """A function ``f(coeffs: torch.Tensor [C, n²])`` rendering ``scene`` with those SH
    coefficients from ``sensors`` (one ``mi.Sensor``: returns a ``torch.Tensor [H, W,
    C]``; a list: a list of them), differentiable in PyTorch through
    ``@dr.wrap(source='torch', target='drjit')``: ``loss.backward()`` in torch receives
    ``shprt``'s exact lighting gradient. ``params``: ``mi.traverse(scene)``;
    ``env_key``: the ``shenv``'s ``'<id>.coeffs'`` (as :func:`fit_scene` names it).

    All views are rendered in one call on purpose: ``mi.render``'s backward pass
    re-renders the scene in the state it has *then*, so the views whose gradients
    are wanted together must share the one coefficient variable set in ``params``
    (separate calls per view would each set their own, and all but the last would
    receive no gradient)."""
    import mitsuba as mi
    import drjit as dr
    single = isinstance(sensors, mi.Sensor)
    views = [sensors] if single else list(sensors)

    @dr.wrap(source="torch", target="drjit")
    def render(coeffs):
        params[env_key] = _transpose(coeffs)
        params.update()
        return [mi.render(scene, params, sensor=s, integrator=integrator, spp=spp, seed=seed + 2 * v,
                          seed_grad=seed + 2 * v + 1) for v, s in enumerate(views)]

    def f(coeffs):
        # dr.wrap converts plain torch.Tensor objects only: a Parameter goes in as a view
        out = render(coeffs if type(coeffs).__name__ == "Tensor" else coeffs.view_as(coeffs))
        return out[0] if single else out
    return f


def _transpose(t):
    """A ``[C, n²]`` Dr.Jit tensor as ``[n², C]`` (the traversed ``shenv`` layout),
    differentiably."""
    import mitsuba as mi
    import drjit as dr
    C, n2 = t.shape
    idx = mi.UInt32(np.arange(C * n2, dtype=np.uint32).reshape(C, n2).T.ravel())
    return mi.TensorXf(dr.gather(mi.Float, t.array, idx), (n2, C))


def envmap_image(coeffs, height: int = 64) -> np.ndarray:
    """The environment of SH coefficients ``[C, n²]`` as an equirectangular bitmap
    ``[height, 2·height, C]`` in Mitsuba's ``envmap`` layout (rows from θ = 0 to π
    at ``row · π/(H-1)``, the map's Y-up frame): an ``envmap`` of it without a
    ``to_world`` shows the same lighting, band-limited (values not clamped)."""
    from ..geometry import envmap_angles, envmap_directions
    from ..sh import eval_sh
    c = np.atleast_2d(np.asarray(coeffs, np.float64))
    n = int(round(math.sqrt(c.shape[1])))
    H, W = int(height), 2 * int(height)
    th, ph = envmap_angles(np.arange(H), np.arange(W), H, W)
    d = envmap_directions(th, ph)
    return (eval_sh(n, d) @ c.T).astype(np.float32)
