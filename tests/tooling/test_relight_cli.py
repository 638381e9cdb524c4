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

from mi_shprod.scenegen import relight as SR

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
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
    assert SR.integrator_props("n15_99k_glossy") == dict(max_depth=2, light_order=15, visibility_order=15, brdf_order=15)
    with pytest.raises(ValueError, match="n10_45k_diffuse"):
        SR.parse_config("n10_45k_shiny")


@pytest.mark.parametrize("shading", ["pixel", "vertex"])
def test_relight_writes_a_gif_with_the_requested_frames(tiny_xml, tmp_path, shading):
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
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("mi_shprod relight: error: the scene has no envmap emitter (found: "
                               "ConstantBackgroundEmitter)"), r.stderr
    assert not (tmp_path / "x.gif").exists()


def _latitude_sky(tmp_path, to_world=""):
    """A Y-up scene whose envmap varies with latitude only (brighter towards the image's
    top row, local +Y): rotating it about its own up axis leaves the lighting unchanged,
    about any other axis it does not."""
    import numpy as np
    img = np.broadcast_to(np.linspace(0.9, 0.02, 32, dtype=np.float32)[:, None, None], (32, 64, 3))
    mi.Bitmap(np.ascontiguousarray(img)).write(str(tmp_path / "lat.exr"))
    xml = tmp_path / "yup.xml"
    xml.write_text(f"""<scene version="3.0.0">
  <emitter type="envmap" id="env"><string name="filename" value="lat.exr"/>{to_world}</emitter>
  <shape type="sphere"><bsdf type="diffuse"/></shape>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-90"/><translate y="-1"/>
    <scale value="3"/></transform></shape>
  <sensor type="perspective"><transform name="to_world"><lookat origin="1,2,5" target="0,0,0" up="0,1,0"/>
    </transform><film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="12"/></film>
    <sampler type="independent"><integer name="sample_count" value="1"/></sampler></sensor>
</scene>""")
    return str(xml)


def _frames(folder):
    import numpy as np
    return [np.array(mi.Bitmap(str(folder / f)), dtype=np.int64) for f in sorted(os.listdir(folder))]


def test_relight_turns_the_sky_about_the_envmaps_own_up_axis_by_default(tmp_path, capsys):
    from mi_shprod import cli
    xml = _latitude_sky(tmp_path)
    common = ["--frames", "3", "--rotate", "240", "--no-progress", "--set", "cache=false"]
    assert cli.main(["relight", xml, "-o", str(tmp_path / "default"), *common]) == 0
    out = capsys.readouterr().out
    assert "240 deg about (0, 1, 0) (the envmap up axis)" in out          # Y up: no to_world
    frames = _frames(tmp_path / "default")
    assert len(frames) == 3 and frames[0].max() > 20
    assert max(abs(f - frames[0]).max() for f in frames) <= 1             # the sky turned about its zenith
    # --axis still overrides: about world z the same sky tips over and the images change
    assert cli.main(["relight", xml, "-o", str(tmp_path / "z"), "--axis", "0,0,1", *common]) == 0
    assert "240 deg about (0, 0, 1) of envmap" in capsys.readouterr().out
    z = _frames(tmp_path / "z")
    assert abs(z[0] - frames[0]).max() <= 1 and abs(z[1] - z[0]).max() > 10


def test_relight_default_axis_follows_the_envmaps_to_world(tmp_path, capsys):
    from mi_shprod import cli
    # local +Y rotated 90 deg about x goes to +z (a Z-up sky)
    xml = _latitude_sky(tmp_path, '<transform name="to_world"><rotate x="1" angle="90"/></transform>')
    rep = cli.relight_file(xml, out=str(tmp_path / "f"), frames=2, props={"cache": False}, progress=False,
                           quiet=True)
    assert [round(x, 6) + 0.0 for x in rep["axis"]] == [0.0, 0.0, 1.0]
    a, b = _frames(tmp_path / "f")
    assert abs(a - b).max() <= 1
    with pytest.raises(SystemExit):
        cli.main(["relight", "--help"])
    assert "default: the envmap's own up axis" in " ".join(capsys.readouterr().out.split())


def test_a_scene_file_may_declare_its_relight_axis(tmp_path, capsys):
    """An envmap painted in world axes (the project's z-up scenes): the file's
    ``relight_axis`` default wins over the envmap's own up axis; ``--axis`` over both."""
    from mi_shprod import cli
    xml = _latitude_sky(tmp_path)
    text = open(xml).read().replace('<scene version="3.0.0">',
                                    '<scene version="3.0.0">\n  <default name="relight_axis" value="0, 0, 1"/>')
    open(xml, "w").write(text)
    rep = cli.relight_file(xml, out=str(tmp_path / "f"), frames=2, props={"cache": False}, progress=False,
                           quiet=True)
    assert [round(x, 6) + 0.0 for x in rep["axis"]] == [0.0, 0.0, 1.0]
    rep = cli.relight_file(xml, out=str(tmp_path / "g"), frames=2, axis=(1, 0, 0), props={"cache": False},
                           progress=False, quiet=True)
    assert [round(x, 6) + 0.0 for x in rep["axis"]] == [1.0, 0.0, 0.0]
    for name in ("scene_a_diffuse", "scene_a_sky", "scene_b_glossy", "scene_c_spheres"):   # ours: z up
        from mi_shprod.validation.scenes import xml_defaults
        assert xml_defaults(os.path.join(ROOT, "scenes", name + ".xml"))["relight_axis"] == "0, 0, 1"


def test_bench_relight_quick_writes_its_csv(tmp_path):
    out = tmp_path / "bench"
    r = _run("relight", "--quick", "-o", str(out), "--docs", "", "--configs", "tiny_diffuse",
             module="mi_shprod.bench")
    assert r.returncode == 0, r.stderr
    with open(out / "relight.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4                                   # pixel/vertex x sphgrid/gaunt
    assert {(r["mode"], r["method"]) for r in rows} == {(m, k) for m in ("pixel", "vertex")
                                                        for k in ("sphgrid", "gaunt")}
    for row in rows:
        assert row["status"] == "ok", row
        assert row["relit"] == "3/3" and float(row["fps"]) > 0 and float(row["relit_warm_ratio"]) > 0
        assert float(row["closure"]) < 1e-4                 # back at 0 deg after 360
    with open(out / "relight_frames.csv") as fh:
        assert len(list(csv.DictReader(fh))) == 3 * sum(r["status"] == "ok" for r in rows)
    assert (out / "relight.png").is_file() and (out / "relight.txt").is_file()
    assert "relit/warm" in r.stdout and "FPS" in r.stdout


def test_bench_relight_relit_transfer_on_and_off(tmp_path):
    """``--relit-transfer on,off``: each variant twice, the column says which; both
    come back to the first frame after 360 deg."""
    out = tmp_path / "bench"
    r = _run("relight", "--quick", "-o", str(out), "--docs", "", "--configs", "tiny_glossy", "--modes", "vertex",
             "--methods", "sphgrid", "--relit-transfer", "on,off", "--no-plot", module="mi_shprod.bench")
    assert r.returncode == 0, r.stderr
    with open(out / "relight.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["transfer"] for r in rows] == ["on", "off"]
    for row in rows:
        assert row["status"] == "ok" and float(row["closure"]) < 1e-4, row
        assert row["compiled_later"] == "0", row       # after the first relit frame nothing compiles
    with open(out / "relight_frames.csv") as fh:
        assert {f["transfer"] for f in csv.DictReader(fh)} == {"on", "off"}
    r = _run("relight", "--quick", "--relit-transfer", "maybe", "-o", str(out), "--docs", "",
             module="mi_shprod.bench")
    assert r.returncode != 0 and "relit_transfer" in r.stderr


def test_bench_relight_area_quick_writes_its_csv(tmp_path):
    from mi_shprod.bench import relight_area as RA
    out = tmp_path / "bench"
    r = _run("relight", "--light", "area", "--quick", "-o", str(out), "--docs", "", module="mi_shprod.bench")
    assert r.returncode == 0, r.stderr
    with open(out / "relight_area.csv") as fh:
        reader = csv.DictReader(fh)
        assert reader.fieldnames == RA.FIELDS
        rows = list(reader)
    assert {(r["mode"], r["area_lights"]) for r in rows} == {(m, a) for m in ("pixel", "vertex")
                                                             for a in ("exact", "sh")}
    for row in rows:
        assert row["status"] == "ok", row
        assert row["path"] == row["area_lights"]              # the light took the path asked for
        assert row["frames_done"] == "2" and float(row["fps"]) > 0 and float(row["moved_warm_ratio"]) > 0
        for k in ("update_med_ms", "plan_med_ms", "shading_med_s", "image_med_ms", "compiled_per_frame"):
            assert float(row[k]) >= 0, (k, row[k])
        assert float(row["fresh_diff"]) < 1e-3                # a moved frame is a fresh render's frame
        # a fresh kernel cache, the pose written opaque: moving the light compiles nothing
        assert float(row["compiled_per_frame"]) == 0, row
    with open(out / "relight_area_frames.csv") as fh:
        fr = list(csv.DictReader(fh))
    assert [f["phase"] for f in fr[:6]] == ["first", "warm", "moved", "still", "moved", "still"]
    assert len(fr) == 6 * len(rows)
    assert int(fr[0]["compiled"]) + int(fr[0]["loaded"]) > 0   # the first frame's kernels, in the history
    assert "moved/warm" in r.stdout and "paper FPS" in r.stdout
    # the options are checked
    r = _run("relight", "--light", "area", "--quick", "--area-lights", "exact,soft", "-o", str(out), "--docs", "",
             module="mi_shprod.bench")
    assert r.returncode != 0 and "exact, sh" in r.stderr
    r = _run("relight", "--quick", "--area-lights", "sh", "-o", str(out), module="mi_shprod.bench")
    assert r.returncode != 0 and "--area-lights needs --light area" in r.stderr


def test_area_light_scene_moves_its_lamp(tmp_path):
    d = SR.area_light_scene("tiny_diffuse", res=(16, 12), asset_dir=str(tmp_path))
    scene = mi.load_dict(d, optimize=False)
    (lamp,) = [s for s in scene.shapes() if s.id() == SR.LAMP_ID]
    assert lamp.is_emitter() and d[SR.ENV_ID]["scale"] == 0.2
    c = [SR.lamp_transform(k) @ mi.ScalarPoint3f(0, 0, 0) for k in range(7)]
    assert len({(round(p[0], 6), round(p[1], 6)) for p in c}) == 7 and all(abs(p[2] - 2.6) < 1e-6 for p in c)
    n = SR.lamp_transform(0) @ mi.ScalarNormal3f(0, 0, 1)
    assert n[2] > 0 and d[SR.LAMP_ID]["flip_normals"]            # flipped: it shines down
