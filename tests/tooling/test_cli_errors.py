"""User errors of ``python -m mi_shprod``: every one is a single line
``mi_shprod <command>: error: <what is wrong and what is accepted>`` on stderr and
exit status 2, raised before anything renders (the output path included). Most
cases call :func:`mi_shprod.cli.main` in-process (fast); one runs the real
``python -m mi_shprod`` to check that no traceback escapes."""
import os
import subprocess
import sys

import pytest

import mi_shprod  # noqa: F401

from mi_shprod import cli

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
pytestmark = pytest.mark.usefixtures("mi_variant")

FILM = ('<sensor type="perspective"><film type="hdrfilm"><integer name="width" value="8"/>'
        '<integer name="height" value="6"/></film><sampler type="independent">'
        '<integer name="sample_count" value="1"/></sampler></sensor>')
OK_XML = f'<scene version="3.0.0"><emitter type="constant"/><shape type="sphere"/>{FILM}</scene>'


def one_line_error(capsys, argv, command):
    """Run ``cli.main(argv)``: it must return 2 and print exactly one line to stderr,
    ``mi_shprod <command>: error: ...``; returns (that line, stdout)."""
    rc = cli.main(argv)
    cap = capsys.readouterr()
    lines = [ln for ln in cap.err.splitlines() if ln.strip()]
    assert rc == 2, (rc, cap.err)
    assert len(lines) == 1, cap.err
    assert lines[0].startswith(f"mi_shprod {command}: error: "), lines[0]
    return lines[0], cap.out


@pytest.fixture
def files(tmp_path):
    d = {"ok": OK_XML, "malformed": '<scene version="3.0.0">\n<shape type="sphere">\n<bsdf type="diffuse">\n</scene>\n',
         "empty": "", "noemitter": f'<scene version="3.0.0"><shape type="sphere"/>{FILM}</scene>',
         "notscene": '<?xml version="1.0"?>\n<html><body/></html>\n',
         "badplugin": f'<scene version="3.0.0"><emitter type="constant"/><shape type="nosuchshape"/>{FILM}</scene>'}
    out = {}
    for k, text in d.items():
        p = tmp_path / f"{k}.xml"
        p.write_text(text)
        out[k] = str(p)
    b = tmp_path / "binary.xml"
    b.write_bytes(bytes(range(256)) * 8)          # e.g. an image given as the scene
    out["binary"] = str(b)
    return out


@pytest.mark.parametrize("command", ["render", "relight", "validate"])
@pytest.mark.parametrize("kind, expect", [
    ("malformed", "not a Mitsuba scene file (XML parse error at line 4, column 3: mismatched tag)"),
    ("empty", "not a Mitsuba scene file (the file is empty"),
    ("binary", "not a Mitsuba scene file (a binary file"),
    ("notscene", "not a Mitsuba scene file (its root element is <html>; expected <scene"),
])
def test_a_file_that_is_not_a_scene(files, tmp_path, capsys, command, kind, expect):
    out = str(tmp_path / ("o.gif" if command == "relight" else "o.png"))
    line, stdout = one_line_error(capsys, [command, files[kind], "-o", out], command)
    assert f"{files[kind]}: {expect}" in line
    assert not os.path.exists(out) and "variant" not in stdout          # refused before rendering


def test_mitsuba_load_errors_are_one_line(files, tmp_path, capsys):
    line, _ = one_line_error(capsys, ["render", files["badplugin"], "-o", str(tmp_path / "o.exr")], "render")
    assert "Mitsuba cannot load the scene" in line and "nosuchshape" in line
    assert ".cpp:" not in line                                 # Mitsuba's source locations dropped
    line, _ = one_line_error(capsys, ["render", str(tmp_path / "missing.xml")], "render")
    assert line.endswith(f"scene file not found: {tmp_path / 'missing.xml'}")


def test_a_scene_without_emitters_reports_the_integrators_reason(files, tmp_path, capsys):
    # mi.render wraps shprt's LightingError in drjit.custom(...)'s RuntimeError: the cause is reported
    line, _ = one_line_error(capsys, ["render", files["noemitter"], "-o", str(tmp_path / "o.exr"),
                                      "--set", "cache=false", "--set", "progress=false"], "render")
    assert "the scene has no emitter" in line and 'emitter type="envmap"' in line
    assert "drjit.custom" not in line


def test_user_error_follows_the_cause_chain():
    from mi_shprod.prt.common.errors import LightingError
    from mi_shprod.validation.scenefiles import user_error
    try:
        try:
            raise LightingError("shprt: no emitter")
        except LightingError as inner:
            raise RuntimeError("drjit.custom(<_RenderOp>): error while performing ... (see above).") from inner
    except RuntimeError as ex:
        assert user_error(ex) == "shprt: no emitter"
    assert user_error(RuntimeError("a bug")) is None
    assert user_error(FileNotFoundError(2, "No such file or directory", "/x/y.exr")) == \
        "/x/y.exr: No such file or directory"


@pytest.mark.parametrize("variant, expect", [
    ("scalar_rgb", "the shprt integrator needs a JIT RGB or monochrome variant"),
    ("llvm_ad_spectral", "the shprt integrator needs a JIT RGB or monochrome variant"),
    ("no_such_variant", "not a variant of this Mitsuba build"),
])
def test_unsupported_variants(files, tmp_path, capsys, variant, expect):
    for command in ("render", "relight", "validate"):
        line, _ = one_line_error(capsys, [command, files["ok"], "--variant", variant,
                                          "-o", str(tmp_path / ("o.gif" if command == "relight" else "o.png"))],
                                 command)
        assert f"--variant {variant}: {expect}" in line and "llvm_ad_rgb" in line


def test_output_under_a_regular_file_is_refused_before_rendering(files, tmp_path, capsys):
    f = tmp_path / "somefile.txt"
    f.write_text("x")
    for command, name in (("render", "out.exr"), ("relight", "anim.gif"), ("relight", "frames"),
                          ("validate", "side.png")):
        line, stdout = one_line_error(capsys, [command, files["ok"], "-o", str(f / name)], command)
        assert f"-o {f / name}: {f} is a file, not a folder" in line
        assert stdout == ""                                   # nothing was loaded or rendered
    assert f.read_text() == "x"


def test_output_that_is_a_folder_is_refused(files, tmp_path, capsys):
    (tmp_path / "img.png").mkdir()                            # the PNG written next to img.exr
    line, _ = one_line_error(capsys, ["render", files["ok"], "-o", str(tmp_path / "img.exr")], "render")
    assert f"{tmp_path / 'img.png'} is a folder" in line


def test_output_in_a_read_only_folder_is_refused_before_rendering(files, tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        probe = ro / "probe"
        try:
            probe.write_text("x")                             # root writes anyway: then this case cannot occur
            probe.unlink()
            pytest.skip("this user can write into a read-only folder (root)")
        except PermissionError:
            pass
        line, stdout = one_line_error(capsys, ["render", files["ok"], "-o", str(ro / "sub" / "o.exr")], "render")
        assert f"cannot write to the folder {ro}" in line and "Permission denied" in line
        assert stdout == "" and os.listdir(ro) == []
    finally:
        ro.chmod(0o755)


def test_unwritable_output_folder_message(files, tmp_path, capsys, monkeypatch):
    """The probe's failure (a read-only mount, an ACL) as the user sees it, for any user."""
    from mi_shprod.validation import scenefiles

    def refuse(*a, **k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(scenefiles.tempfile, "mkstemp", refuse)
    line, stdout = one_line_error(capsys, ["render", files["ok"], "-o", str(tmp_path / "o.exr")], "render")
    assert f"cannot write to the folder {tmp_path} (Permission denied)" in line and stdout == ""


@pytest.mark.parametrize("argv, expect", [
    (["--ref-seeds", "1"], "argument --ref-seeds: needs >= 2 seeds (the reference's own noise is estimated"),
    (["--ref-seeds", "0"], "argument --ref-seeds: must be a positive integer"),
    (["--reference", "--ref-spp", "1"], "--ref-spp 1: the reference needs >= 2 samples per pixel"),
])
def test_reference_seed_counts_below_two_are_refused(files, tmp_path, capsys, argv, expect):
    line, stdout = one_line_error(capsys, ["render", files["ok"], "-o", str(tmp_path / "o.exr"), *argv], "render")
    assert expect in line and stdout == ""


def test_reference_seeds_in_the_python_api_validate_and_help(files, tmp_path, capsys):
    out = tmp_path / "out"
    with pytest.raises(SystemExit, match=r"--ref-seeds 1: the reference needs >= 2 seeds"):
        cli.render_file(files["ok"], out=str(out / "o.exr"), reference=True, ref_seeds=1, quiet=True)
    assert not out.exists()
    line, _ = one_line_error(capsys, ["validate", files["ok"], "--seeds", "1"], "validate")
    assert "argument --seeds: needs >= 2 seeds" in line
    with pytest.raises(SystemExit) as ex:
        cli.main(["render", "--help"])
    assert ex.value.code == 0
    help_text = " ".join(capsys.readouterr().out.split())
    assert "seeds) the samples are split over, >= 2: the reference's own noise is estimated" in help_text


def test_argparse_errors_are_one_line_too(capsys):
    line, _ = one_line_error(capsys, ["render", "x.xml", "--spp", "two"], "render")
    assert "argument --spp: must be a positive integer, got 'two'" in line
    line, _ = one_line_error(capsys, ["relight", "x.xml", "--axis", "0,0"], "relight")
    assert "argument --axis: expects X,Y,Z" in line
    line, _ = one_line_error(capsys, ["nosuchcommand"], "nosuchcommand")
    assert "invalid choice" in line and "render" in line


def test_a_bug_keeps_its_traceback(monkeypatch):
    """Only user errors become one line: anything else (a bug) still raises."""
    monkeypatch.setattr(cli, "render_file", lambda *a, **k: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        cli.main(["render", "x.xml"])


def test_the_real_command_line_prints_no_traceback(files, tmp_path):
    r = subprocess.run([sys.executable, "-m", "mi_shprod", "render", files["malformed"], "-o",
                        str(tmp_path / "o.exr")], capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, PYTHONPATH=ROOT))
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.startswith(f"mi_shprod render: error: {files['malformed']}: not a Mitsuba scene file "
                               "(XML parse error at line 4"), r.stderr
