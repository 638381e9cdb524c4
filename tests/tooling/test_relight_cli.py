"""``python -m mi_shprod relight`` (animation of a rotating envmap, FPS) and
``python -m mi_shprod.bench relight --quick``, on tiny scenes
(:mod:`mi_shprod.scenegen.relight`'s ``tiny`` geometry at 16x12 px)."""
import csv
import os
import subprocess
import sys

import pytest

import mi_shprod  # noqa: F401
import mitsuba as mi

from mi_shprod.prt.plan.properties import DEFAULTS as PROPS
from mi_shprod.scenegen import relight as SR

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
HAS_SHADING = "shading" in PROPS
NO_VERTEX = ("per-vertex shading not available yet: 'shading' is not a shprt property "
             "(mi_shprod.prt.plan.properties.DEFAULTS)")
pytestmark = pytest.mark.usefixtures("mi_variant")


def _run(*args, module="mi_shprod", cwd=None):
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True, timeout=300,
                          env=dict(os.environ, PYTHONPATH=ROOT), cwd=cwd)


@pytest.fixture(scope="module")
def tiny_xml(tmp_path_factory):
    d = tmp_path_factory.mktemp("relight")
    return SR.write_relight_xml("tiny_diffuse", str(d / "tiny.xml"), res=(16, 12), spp=1,
                                asset_dir=str(d / "assets"))


def test_tiny_scene_builders(tmp_path):
    scene = mi.load_dict(SR.relight_scene("tiny_glossy", res=(16, 12), asset_dir=str(tmp_path)))
    counts = {s.id(): int(s.vertex_count()) for s in scene.shapes()}
    assert counts == SR.vertex_counts("tiny")
    assert [e.id() for e in scene.emitters()] == [SR.ENV_ID]
    assert "env.to_world" in mi.traverse(scene)
    assert SR.integrator_props("n15_99k_glossy") == dict(light_order=15, visibility_order=15, brdf_order=15)
    with pytest.raises(ValueError, match="n10_45k_diffuse"):
        SR.parse_config("n10_45k_shiny")


@pytest.mark.parametrize("shading", ["pixel", "vertex"])
def test_relight_writes_a_gif_with_the_requested_frames(tiny_xml, tmp_path, shading):
    if shading == "vertex" and not HAS_SHADING:
        pytest.skip(NO_VERTEX)
    PIL = pytest.importorskip("PIL.Image")
    out = tmp_path / "anim.gif"
    r = _run("relight", tiny_xml, "--frames", "3", "--rotate", "360", "-o", str(out), "--shading", shading,
             "--spp", "1", "--variant", "llvm_ad_rgb", "--no-progress")
    assert r.returncode == 0, r.stderr
    assert out.is_file()
    with PIL.open(out) as im:
        assert im.n_frames == 3 and im.size == (16, 12)
    assert "FPS" in r.stdout and "excluding frame 1's precomputation" in r.stdout
    assert "lighting rotated (not re-projected) in 2/2 frames" in r.stdout


def test_relight_falls_back_to_png_frames_without_pillow(tiny_xml, tmp_path, monkeypatch, capsys):
    from mi_shprod import cli
    monkeypatch.setitem(sys.modules, "PIL", None)         # `from PIL import Image` -> ImportError
    out = tmp_path / "anim.gif"
    assert cli.main(["relight", tiny_xml, "--frames", "2", "-o", str(out), "--no-progress"]) == 0
    cap = capsys.readouterr()
    folder = tmp_path / "anim_frames"
    assert sorted(os.listdir(folder)) == ["frame_0000.png", "frame_0001.png"]
    assert not out.exists()
    assert "Pillow is not installed" in cap.err and str(folder) in cap.err
    assert "FPS" in cap.out


def test_relight_without_an_envmap_is_one_line_and_exit_2(tmp_path):
    xml = tmp_path / "noenv.xml"
    xml.write_text('<scene version="3.0.0"><emitter type="constant"/><shape type="sphere"/>'
                   '<sensor type="perspective"><film type="hdrfilm"><integer name="width" value="16"/>'
                   '<integer name="height" value="12"/></film></sensor></scene>')
    r = _run("relight", str(xml), "--frames", "2", "-o", str(tmp_path / "x.gif"))
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("mi_shprod: relight: the scene has no envmap emitter"), r.stderr
    assert not (tmp_path / "x.gif").exists()


def test_bench_relight_quick_writes_its_csv(tmp_path):
    out = tmp_path / "bench"
    r = _run("relight", "--quick", "-o", str(out), "--docs", "", "--configs", "tiny_diffuse",
             module="mi_shprod.bench")
    assert r.returncode == 0, r.stderr
    with open(out / "relight.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4                                   # pixel/vertex x sphgrid/gaunt
    for row in rows:
        if row["mode"] == "vertex" and not HAS_SHADING:
            assert row["status"].startswith("skipped") and "'shading'" in row["status"]
            continue
        assert row["status"] == "ok", row
        assert row["relit"] == "3/3" and float(row["fps"]) > 0 and float(row["relit_warm_ratio"]) > 0
        assert float(row["closure"]) < 1e-4                 # back at 0 deg after 360
    with open(out / "relight_frames.csv") as fh:
        assert len(list(csv.DictReader(fh))) == 3 * sum(r["status"] == "ok" for r in rows)
    assert (out / "relight.png").is_file() and (out / "relight.txt").is_file()
    assert "relit/warm" in r.stdout and "FPS" in r.stdout
