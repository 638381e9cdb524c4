"""Clear errors for bad command-line values and properties; one metric definition."""
import os
import subprocess
import sys

import numpy as np
import pytest

import mi_shprod  # noqa: F401
import drjit as dr
import mitsuba as mi

from mi_shprod.prt import integrator as IG

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
pytestmark = pytest.mark.usefixtures("mi_variant")


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "mi_shprod", *args], capture_output=True, text=True,
                          timeout=120, env=dict(os.environ, PYTHONPATH=ROOT))


@pytest.mark.parametrize("value", ["-1", "0", "two"])
def test_cli_rejects_bad_spp(value, tmp_path):
    r = _cli("render", str(tmp_path / "missing.xml"), "--spp", value)
    assert r.returncode == 2
    assert "--spp" in r.stderr and "positive integer" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.skipif(dr.has_backend(dr.JitBackend.CUDA), reason="a CUDA device exists here")
def test_cuda_variant_without_a_gpu_says_so():
    from mi_shprod.cli import pick_variant
    if "cuda_ad_rgb" not in mi.variants():
        pytest.skip("this Mitsuba build has no CUDA variants")
    with pytest.raises(SystemExit, match="no CUDA device"):
        pick_variant("cuda_ad_rgb")


@pytest.mark.parametrize("name", ["light_order", "visibility_order", "brdf_order", "max_order"])
def test_orders_beyond_the_measured_limit_are_refused(name):
    with pytest.raises(Exception) as ex:
        mi.load_dict({"type": "shprt", "max_depth": 2, name: 33})
    assert name in str(ex.value) and "32" in str(ex.value)
    mi.load_dict({"type": "shprt", "max_depth": 2, name: 32})          # the limit itself is accepted


def test_grid_t_far_below_the_exact_bound_warns():
    scene = mi.load_dict({"type": "scene", "env": {"type": "constant"},
                          "ball": {"type": "sphere", "bsdf": {"type": "roughconductor"}},
                          "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 8, "height": 8}}})
    integ = mi.load_dict({"type": "shprt", "max_depth": 2, "grid_t": 1, "brdf_orders": "ball:6", "cache": False})
    integ.prepare_scene(scene)
    assert "WARNING: grid_t=1 is far below the exact bound" in integ.last_summary
    near = mi.load_dict({"type": "shprt", "max_depth": 2, "grid_t": 5, "brdf_orders": "ball:6", "cache": False})
    near.prepare_scene(scene)                               # exact t = 6: close, no warning
    assert "WARNING" not in near.last_summary


def test_the_one_metric_definition():
    from mi_shprod import validation as V
    rng = np.random.default_rng(0)
    ref = rng.uniform(0.1, 2.0, (6, 8, 3))
    img = ref + rng.normal(0, 0.05, ref.shape)
    mask = np.zeros((6, 8), bool)
    mask[1:5, 2:7] = True
    a = V.compare(img, ref, mask)
    # the definition: linear radiance, peak = the reference's maximum over the mask
    err = (img - ref)[mask]
    peak = ref[mask].max()
    assert np.isclose(a["psnr"], 10 * np.log10(peak ** 2 / np.mean(err ** 2)))
    assert a["pixels"] == mask.sum()


@pytest.mark.parametrize("ext", [".png", ".exr"])
def test_render_writes_png_or_exr_by_extension(tmp_path, ext):
    from mi_shprod import cli
    scene = {"type": "scene", "env": {"type": "constant"}, "ball": {"type": "sphere"},
             "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 12, "height": 8},
                        "to_world": mi.ScalarTransform4f().look_at(origin=[0, -4, 0], target=[0, 0, 0],
                                                                   up=[0, 0, 1])}}
    out = tmp_path / ("img" + ext)
    rep = cli.render_file(scene, out=str(out), spp=1, variant="llvm_ad_rgb", name="s", quiet=True,
                          props={"cache": False, "progress": False})
    exr, png = rep["out"]
    assert {exr, png} == {str(tmp_path / "img.exr"), str(tmp_path / "img.png")}
    a = np.array(mi.Bitmap(exr))
    b = np.array(mi.Bitmap(png))
    assert a.shape[:2] == (8, 12) and a.dtype == np.float32 and a.max() > 0
    assert b.shape[:2] == (8, 12) and b.dtype == np.uint8 and b.max() > 0
    assert not [p for p in os.listdir(tmp_path) if ".tmp" in p]


def test_render_refuses_an_unknown_image_extension_before_rendering(tmp_path):
    r = _cli("render", os.path.join(ROOT, "scenes", "scene_a_diffuse.xml"), "-o", str(tmp_path / "x.tif"))
    assert r.returncode == 2 and "unsupported image extension" in r.stderr
    assert "Traceback" not in r.stderr and not os.listdir(tmp_path)


def test_integrator_summary_is_a_documented_method():
    scene = mi.load_dict({"type": "scene", "env": {"type": "constant"}, "ball": {"type": "sphere"},
                          "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 8, "height": 8}}})
    integ = mi.load_dict({"type": "shprt", "max_depth": 2, "cache": False})
    mi.render(scene, integrator=integ)
    assert integ.summary() == integ.last_summary and "n_L=" in integ.summary()
    assert integ.summary.__doc__ and "timings" in integ.summary.__doc__


def test_render_writes_the_aov_channels_into_the_exr(tmp_path):
    from mi_shprod import cli
    scene = {"type": "scene", "env": {"type": "constant"}, "ball": {"type": "sphere"},
             "floor": {"type": "rectangle", "to_world": mi.ScalarTransform4f().translate([0, 0, -1]).scale(3)},
             "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 12, "height": 8},
                        "to_world": mi.ScalarTransform4f().look_at(origin=[0, -4, 1], target=[0, 0, 0],
                                                                   up=[0, 0, 1])}}
    rep = cli.render_file(scene, out=str(tmp_path / "img.exr"), spp=1, variant="llvm_ad_rgb", name="s", quiet=True,
                          props={"cache": False, "progress": False, "aovs": "visibility,orders"})
    bmp = mi.Bitmap(rep["out"][0])
    st = bmp.struct_()
    names = [st[i].name for i in range(len(st))]
    assert {"visibility", "orders.nL", "orders.nV", "orders.nrho"} <= set(names), names
    a = np.array(bmp)
    vis, nV = a[..., names.index("visibility")], a[..., names.index("orders.nV")]
    assert vis.shape == (8, 12) and 0.0 <= vis.min() and vis.max() <= 1.0 + 1e-4 and vis.max() > 0.5
    # orders (0 on misses; the film's filter blends them at silhouettes)
    assert nV.max() >= 1 and abs(nV.max() - round(float(nV.max()))) < 1e-3


def test_cuda_check_script_runs_on_llvm(tmp_path):
    """The one script meant for a GPU machine, run on the LLVM backend (its --llvm mode):
    every exactness case passes against its float64 reference (the new bilinear and AD
    cases included), so the script does not rot while no GPU is lent."""
    import json
    import drjit as dr
    from mi_shprod.bench import cuda_check
    threads = dr.thread_count()
    try:
        rc = cuda_check.main(["--llvm", "--skip-bench", "--out", str(tmp_path / "cc.json")])
    finally:
        dr.set_thread_count(threads)
    assert rc == 0
    res = json.load(open(tmp_path / "cc.json"))
    cases = {r["case"] for r in res["exactness"]}
    assert any("bilinear" in c for c in cases) and any("reverse AD" in c for c in cases)
    assert res["all_passed"], [r for r in res["exactness"] if not r["passed"]]


def test_the_benchmarks_do_not_import_the_command_line():
    """The scene-file helpers live below both (mi_shprod.validation.scenefiles): no bench
    module imports mi_shprod.cli, and the CLI's names are the same objects."""
    import ast
    from mi_shprod import cli
    from mi_shprod.validation import scenefiles
    bench = os.path.join(ROOT, "mi_shprod", "bench")
    offenders = []
    for f in sorted(os.listdir(bench)):
        if not f.endswith(".py"):
            continue
        for node in ast.walk(ast.parse(open(os.path.join(bench, f), encoding="utf-8").read())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[-1] == "cli" \
                    or isinstance(node, ast.Import) and any(a.name == "mi_shprod.cli" for a in node.names):
                offenders.append(f)
    assert offenders == []
    for name in ("pick_variant", "envmap_param", "UsageError"):
        assert getattr(cli, name) is getattr(scenefiles, name)
