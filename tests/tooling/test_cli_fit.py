"""``python -m mi_shprod fit-lighting``: a tiny scene file (a diffuse ball, four
cameras, a constant sky) and images of it rendered by ``shprt`` under a known
order-3 ``shenv``; the command writes the coefficients, the environment map and
the loss plot, and the coefficients approach the truth; a count of images that
differs from the scene's sensors, and a wrong order, are one-line user errors."""
import os
import subprocess
import sys

import numpy as np
import pytest

import mi_shprod  # noqa: F401
import mitsuba as mi

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SPHERE_PLY = os.path.join(ROOT, "scenes", "assets", "sphere.ply")
pytestmark = [pytest.mark.usefixtures("mi_variant"),
              pytest.mark.skipif(not os.path.isfile(SPHERE_PLY), reason="scene assets not generated")]
VIEWS = ([0, -4, 0.5], [4, 0, 1], [0, 4, -1], [-3, 0, 3])


def _xml(views=VIEWS):
    sensors = "".join(f"""
  <sensor type="perspective"><float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="{','.join(map(str, o))}" target="0,0,0" up="0,0,1"/></transform>
    <film type="hdrfilm"><integer name="width" value="32"/><integer name="height" value="24"/>
      <rfilter type="box"/></film></sensor>""" for o in views)
    return f"""<scene version="3.0.0">{sensors}
  <shape type="ply" id="ball"><string name="filename" value="{SPHERE_PLY}"/>
    <bsdf type="diffuse"><rgb name="reflectance" value="0.7, 0.5, 0.3"/></bsdf></shape>
  <emitter type="constant"/>
</scene>"""


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    from mi_shprod.prt.lighting.shenv import shenv_dict
    mi.set_variant("llvm_ad_rgb")
    d = tmp_path_factory.mktemp("fit")
    scene_path = d / "scene.xml"
    scene_path.write_text(_xml())
    c = np.random.default_rng(0).normal(size=(3, 9)) * 0.3
    c[:, 0] = [3.0, 2.4, 3.6]
    scene = mi.load_file(str(scene_path), optimize=False)
    d2 = {"type": "scene", "ball": scene.shapes()[0], "env": shenv_dict(c)}
    truth = mi.load_dict(d2)
    integ = mi.load_dict({"type": "shprt", "max_depth": 2, "progress": False, "lobe_sampling": "never"})
    paths = []
    for i, s in enumerate(scene.sensors()):
        p = str(d / f"view{i}.exr")
        mi.Bitmap(mi.render(truth, sensor=s, integrator=integ, spp=4)).write(p)
        paths.append(p)
    return d, str(scene_path), paths, c


def test_fit_lighting_command_writes_its_outputs_and_recovers_the_coefficients(files, capsys):
    from mi_shprod.cli import main
    d, scene_path, paths, c = files
    out = str(d / "out")
    rc = main(["fit-lighting", scene_path, *paths, "--order", "3", "--iterations", "40", "--out", out,
               "--no-progress"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "final loss" in text and "ms per iteration" in text
    for name in ("coeffs.npy", "env.exr", "env.png", "loss.png"):
        assert os.path.getsize(os.path.join(out, name)) > 0, name
    got = np.load(os.path.join(out, "coeffs.npy"))
    assert got.shape == (3, 9)
    assert np.linalg.norm(got - c) / np.linalg.norm(c) < 0.05
    env = np.array(mi.Bitmap(os.path.join(out, "env.exr")))
    assert env.shape == (64, 128, 3)


def test_fit_lighting_command_user_errors(files, capsys):
    from mi_shprod.cli import main
    d, scene_path, paths, _ = files
    assert main(["fit-lighting", scene_path, *paths[:3], "--order", "3", "--out", str(d / "o2")]) == 2
    err = capsys.readouterr().err
    assert "fit-lighting: error:" in err and "3 image(s)" in err and "4 sensor(s)" in err
    assert main(["fit-lighting", scene_path, *paths, "--order", "0"]) == 2
    assert "--order" in capsys.readouterr().err


def test_fit_lighting_help_runs_in_a_fresh_process():
    r = subprocess.run([sys.executable, "-m", "mi_shprod", "fit-lighting", "--help"], capture_output=True,
                       text=True, timeout=120, cwd=ROOT, env=dict(os.environ, PYTHONPATH=ROOT))
    assert r.returncode == 0 and "--order" in r.stdout and "--albedo" in r.stdout
