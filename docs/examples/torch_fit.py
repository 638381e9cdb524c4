"""Inverse lighting with PyTorch in charge: the SH coefficients are a
``torch.nn.Parameter`` optimised by ``torch.optim.Adam``; the render is ``shprt``
through Dr.Jit's ``@dr.wrap(source="torch", target="drjit")``
(:func:`mi_shprod.prt.fit.torch_render`), so ``loss.backward()`` in torch receives
shprt's exact lighting gradient.

    python docs/examples/torch_fit.py

A diffuse ball seen from four sides under a known order-3 ``shenv``; the fit
starts from a grey constant and prints the loss and the coefficient error.
"""
import os

import numpy as np
import torch

import mi_shprod  # noqa: F401  (registers shprt and shenv)
import mitsuba as mi

mi.set_variant("llvm_ad_rgb")
from mi_shprod.prt.fit import fit_scene, make_integrator, torch_render  # noqa: E402
from mi_shprod.prt.lighting.shenv import shenv_dict  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
T = mi.ScalarTransform4f


def scene_dict(env):
    d = {"type": "scene", "env": env,
         "ball": {"type": "ply", "filename": os.path.join(ROOT, "scenes", "assets", "sphere.ply"),
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.5, 0.3]}}}}
    for i, o in enumerate(([0, -4, 0.5], [4, 0, 1], [0, 4, -1], [-3, 0, 3])):
        d[f"view{i}"] = {"type": "perspective", "fov": 40,
                         "to_world": T().look_at(origin=o, target=[0, 0, 0], up=[0, 0, 1]),
                         "film": {"type": "hdrfilm", "width": 64, "height": 48, "rfilter": {"type": "box"}}}
    return d


truth = np.random.default_rng(0).normal(size=(3, 9)) * 0.3
truth[:, 0] = [3.0, 2.4, 3.6]
integ = make_integrator(light_order=3)      # a fixed order: every coefficient is rendered (and differentiated)
ref_scene = mi.load_dict(scene_dict(shenv_dict(truth)))
targets = [torch.tensor(np.array(mi.render(ref_scene, sensor=s, integrator=integ, spp=4)))
           for s in ref_scene.sensors()]

scene, env_id = fit_scene(mi.load_dict(scene_dict({"type": "constant"})), order=3)
params = mi.traverse(scene)
params.keep([f"{env_id}.coeffs"])
render = torch_render(scene, params, f"{env_id}.coeffs", list(scene.sensors()), integ, spp=2)

c0 = np.zeros((3, 9), np.float32)
c0[:, 0] = 2.0
coeffs = torch.nn.Parameter(torch.tensor(c0))
opt = torch.optim.Adam([coeffs], lr=0.3)
sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma=0.95)
for it in range(60):
    opt.zero_grad()
    loss = sum(((img - y) ** 2).mean() for img, y in zip(render(coeffs), targets)) / len(targets)
    loss.backward()
    opt.step()
    sched.step()
    if it % 10 == 0 or it == 59:
        err = np.linalg.norm(coeffs.detach().numpy() - truth) / np.linalg.norm(truth)
        print(f"iteration {it:2d}  loss {float(loss.detach()):.5f}  coefficient error {err:.3f}")
