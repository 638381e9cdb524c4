"""Inverse lighting (:mod:`mi_shprod.prt.fit`): ``fit_lighting`` recovers a known
``shenv`` of order 3 from ``shprt``'s own images of a diffuse ball seen from four
sides (the environment visible around it), and with ``albedo=True`` the albedo
times the lighting (and, the environment being in view, each of them); its input
errors name the argument; the scene's own ``shenv`` is used when it has one; and
the render exposed to PyTorch (``torch_render``, ``@dr.wrap``) gives
``loss.backward()`` the gradient of the Dr.Jit path, and ``torch.optim.Adam``
reduces the loss with it."""
import os

import numpy as np
import pytest

import mi_shprod  # noqa: F401  (registers 'shprt' and 'shenv')
import drjit as dr
import mitsuba as mi

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SPHERE_PLY = os.path.join(ROOT, "scenes", "assets", "sphere.ply")
pytestmark = [pytest.mark.usefixtures("mi_variant"),
              pytest.mark.skipif(not os.path.isfile(SPHERE_PLY), reason="scene assets not generated")]

ALBEDO = [0.7, 0.5, 0.3]
VIEWS = ([0, -4, 0.5], [4, 0, 1], [0, 4, -1], [-3, 0, 3])


def true_coeffs(n=3):
    c = np.random.default_rng(0).normal(size=(3, n * n)) * 0.3
    c[:, 0] = [3.0, 2.4, 3.6]
    return c


def scene_dict(env, albedo=ALBEDO, views=VIEWS, w=32, h=24):
    T = mi.ScalarTransform4f
    d = {"type": "scene",
         "ball": {"type": "ply", "filename": SPHERE_PLY,
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": list(albedo)}}}}
    for i, o in enumerate(views):
        d[f"view{i}"] = {"type": "perspective", "fov": 40,
                         "to_world": T().look_at(origin=o, target=[0, 0, 0], up=[0, 0, 1]),
                         "film": {"type": "hdrfilm", "width": w, "height": h, "rfilter": {"type": "box"}}}
    if env is not None:
        d["env"] = env
    return d


def truth_images(c, spp=4, **kw):
    from mi_shprod.prt.lighting.shenv import shenv_dict
    scene = mi.load_dict(scene_dict(shenv_dict(c), **kw))
    integ = mi.load_dict({"type": "shprt", "max_depth": 2, "progress": False, "lobe_sampling": "never"})
    return [np.array(mi.render(scene, sensor=s, integrator=integ, spp=spp)) for s in scene.sensors()]


def rel(a, b):
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(b))


@pytest.fixture(scope="module")
def images():
    mi.set_variant("llvm_ad_rgb")
    return truth_images(true_coeffs())


def test_fit_recovers_a_known_order_3_environment(images):
    """From a grey constant (an ``envmap`` in the scene is replaced) to the truth."""
    from mi_shprod.prt.fit import fit_lighting
    c = true_coeffs()
    scene = mi.load_dict(scene_dict({"type": "constant"}))
    r = fit_lighting(scene, images, 3, iterations=40, progress=False)
    assert r.coeffs.shape == (3, 9) and r.order == 3
    assert len(r.losses) == len(r.history) == len(r.times) == 40
    assert rel(r.init, c) > 0.15                     # the start is far
    assert rel(r.coeffs, c) < 0.05, rel(r.coeffs, c)
    assert r.losses[-1] < 0.3 * r.losses[0]
    assert 0 < r.seconds_per_iteration < r.seconds
    assert r.env_key == "fit_env.coeffs"
    from mi_shprod.prt.fit import render_result
    img = render_result(r, 0)
    assert rel(img, images[0]) < 0.05


def test_fit_with_albedo_recovers_albedo_times_lighting(images):
    """Shading shows ``a · L``; the environment in view around the ball fixes ``L``
    itself, so both are recovered (start: albedo 0.5 grey)."""
    from mi_shprod.prt.fit import fit_lighting
    c = true_coeffs()
    scene = mi.load_dict(scene_dict({"type": "constant"}, albedo=[0.5, 0.5, 0.5]))
    r = fit_lighting(scene, images, 3, albedo=True, iterations=60, progress=False)
    a = np.asarray(r.albedo["ball.bsdf.reflectance.value"]).reshape(3)
    prod, prod_true = r.coeffs * a[:, None], c * np.array(ALBEDO)[:, None]
    assert rel(prod, prod_true) < 0.05, rel(prod, prod_true)
    assert np.abs(a - ALBEDO).max() < 0.05, a
    assert rel(r.coeffs, c) < 0.08, rel(r.coeffs, c)


def test_fit_uses_the_scenes_own_shenv_and_a_subset_of_sensors(images):
    from mi_shprod.prt.fit import fit_lighting
    from mi_shprod.prt.lighting.shenv import shenv_dict
    scene = mi.load_dict(scene_dict(shenv_dict(np.ones((1, 4)))))
    r = fit_lighting(scene, images[:2], 3, sensors=[0, 1], iterations=3, progress=False)
    assert r.scene is scene and r.env_key == "env.coeffs"
    assert r.coeffs.shape == (3, 9)


def test_fit_input_errors_name_the_argument(images):
    from mi_shprod.prt.fit import fit_lighting
    scene = mi.load_dict(scene_dict({"type": "constant"}))
    cases = [
        (dict(images=images, order=0), "'order'"),
        (dict(images=images, order=2.5), "'order'"),
        (dict(images=images[:3], order=2), "4 sensor"),
        (dict(images=[im[:, :-1] for im in images], order=2), "'images[0]'"),
        (dict(images=images, order=2, iterations=-1), "'iterations'"),
        (dict(images=images, order=2, sensors=[7] * 4), "'sensors'"),
    ]
    bad = [im.copy() for im in images]
    bad[2][3, 4, 1] = np.nan
    cases.append((dict(images=bad, order=2), "'images[2]'"))
    bad = [im.copy() for im in images]
    bad[1][0, 0, 0] = np.inf
    cases.append((dict(images=bad, order=2), "non-finite"))
    for kw, word in cases:
        with pytest.raises(ValueError) as ex:
            fit_lighting(scene, progress=False, **kw)
        assert word in str(ex.value), (kw.keys(), str(ex.value))
    empty = mi.load_dict({"type": "scene", "ball": scene_dict(None)["ball"], "env": {"type": "constant"}})
    assert not list(empty.sensors())
    with pytest.raises(ValueError, match="'scene' has no sensors"):
        fit_lighting(empty, [], 2, progress=False)
    plain = scene_dict({"type": "constant"})
    plain["ball"]["bsdf"] = {"type": "conductor"}
    with pytest.raises(ValueError, match="albedo"):
        fit_lighting(mi.load_dict(plain), images, 2, albedo=True, progress=False)


# ------------------------------------------------------------------ PyTorch

def test_torch_gradients_equal_drjit_and_adam_reduces_the_loss(images):
    torch = pytest.importorskip("torch")
    from mi_shprod.prt.fit import _coeff_tensor, fit_scene, make_integrator, torch_render
    scene, env_id = fit_scene(mi.load_dict(scene_dict({"type": "constant"})), 3)
    key = f"{env_id}.coeffs"
    params = mi.traverse(scene)
    params.keep([key])
    integ = make_integrator(light_order=3)
    views = list(scene.sensors())[:2]
    c0 = true_coeffs() * 0.8
    c0[:, 4:] = 0.0

    # Dr.Jit: two views, their losses summed (the seeds torch_render uses)
    x = _coeff_tensor(c0)
    dr.enable_grad(x)
    params[key] = x
    params.update()
    for v, s in enumerate(views):
        img = mi.render(scene, params, sensor=s, integrator=integ, spp=2, seed=5 + 2 * v, seed_grad=6 + 2 * v)
        dr.backward(dr.mean(dr.square(img - mi.TensorXf(images[v])), axis=None))
    g_dr = np.array(dr.grad(x)).T

    # PyTorch: both views in one wrapped call (each view's backward re-renders the scene)
    render = torch_render(scene, params, key, views, integ, spp=2, seed=5)
    targets = [torch.tensor(im) for im in images[:2]]
    p = torch.nn.Parameter(torch.tensor(c0, dtype=torch.float32))

    def loss_fn():
        return sum(((img - y) ** 2).mean() for img, y in zip(render(p), targets))
    loss = loss_fn()
    loss.backward()
    g_t = p.grad.detach().numpy()
    assert np.abs(g_dr).max() > 1e-4
    assert np.allclose(g_t, g_dr, rtol=1e-4, atol=1e-6 * np.abs(g_dr).max()), (g_t, g_dr)

    opt = torch.optim.Adam([p], lr=0.1)
    losses = []
    for _ in range(8):
        opt.zero_grad()
        loss = loss_fn()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.5 * losses[0], losses


def test_lstsq_start_is_the_least_squares_lighting(images):
    """``solve='lstsq'``: with negative radiance unclamped the image is linear in the
    coefficients, so the closed form recovers the truth from shprt's own images (to
    the anti-aliasing of the camera samples) without iterations, and the fit's
    render equals the sum of the basis renders."""
    from mi_shprod.prt.fit import fit_lighting
    c = true_coeffs()
    scene = mi.load_dict(scene_dict({"type": "constant"}))
    r = fit_lighting(scene, images, 3, iterations=0, solve="lstsq", progress=False)
    assert r.losses == [] and rel(r.coeffs, c) < 0.05, rel(r.coeffs, c)
    r2 = fit_lighting(scene, images, 3, iterations=5, solve="lstsq", progress=False)
    assert rel(r2.coeffs, c) < 0.05
    with pytest.raises(ValueError, match="'solve'"):
        fit_lighting(scene, images, 3, solve="newton", progress=False)
    with pytest.raises(ValueError, match="albedo"):
        fit_lighting(scene, images, 3, solve="lstsq", albedo=True, progress=False)
