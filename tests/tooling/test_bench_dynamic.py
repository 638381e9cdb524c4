"""``python -m mi_shprod.bench dynamic --quick``: the shadow-field FPS benchmark on
the ``tiny`` configuration (:mod:`mi_shprod.scenegen.dynamic`, 32x24 px, 3 frames):
its CSVs, table, plot and error columns. No timing thresholds."""
import contextlib
import csv
import io
import math

import pytest

import mi_shprod  # noqa: F401  (libLLVM selection before drjit/mitsuba)
from mi_shprod.bench import dynamic as BD
from mi_shprod.bench.__main__ import COMMANDS

pytestmark = pytest.mark.usefixtures("mi_variant")
METHODS = ["exact", "approx", "recursive"]


def _csv(path):
    with open(path) as fh:
        r = csv.DictReader(fh)
        return r.fieldnames, list(r)


def _finite_pos(v):
    x = float(v)
    return math.isfinite(x) and x > 0


def test_variants_and_registry():
    assert COMMANDS["dynamic"][0] == "mi_shprod.bench.dynamic"
    assert BD.variant_props("exact", 10) == dict(method="sphgrid", grid_t="exact")
    assert BD.variant_props("approx", 10) == dict(method="sphgrid", grid_t=28)      # 3n - 2
    assert BD.variant_props("recursive", 15)["method"] == "recursive"
    assert BD.lanes_text({6: 10, 4: 2}) == "4:2 6:10"
    with pytest.raises(SystemExit, match="unknown method"):
        BD.main(["--quick", "--methods", "exact,fast", "--keep-kernel-cache", "--no-plot"])


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench_dynamic")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):     # each run in a child process (the default with --quick)
        rc = BD.main(["--quick", "-o", str(out), "--docs", "", "--keep-kernel-cache"])
    return rc, out, buf.getvalue()


def test_quick_run_writes_rows_frames_table_and_plot(quick):
    rc, out, stdout = quick
    assert rc == 0
    fields, rows = _csv(out / "dynamic.csv")
    assert fields == BD.FIELDS
    assert [r["method"] for r in rows] == METHODS and {r["config"] for r in rows} == {"tiny"}
    for r in rows:
        assert r["status"] == "ok", r
        for k in ("fps", "fps_best", "reshade_fps", "warm_fps", "moved_reshade_ratio", "first_s", "frame_med_s"):
            assert _finite_pos(r[k]), (k, r[k])
        assert r["frames_done"] == "3" and r["moved_ok"] == "3/3"
        assert r["warm_reused"] == "3/3" and r["reshade_reshaded"] == "3/3"
        assert int(r["k"]) == 5 and 3 <= int(r["k_max"]) <= 5
        assert int(r["lanes"]) == int(r["vertices"]) == 2646      # every tiny mesh is shaded per vertex
        assert r["lanes_by_k"] and all(int(x.split(":")[0]) <= 5 for x in r["lanes_by_k"].split())
    assert rows[1]["t"] == "10"                                   # approx: 3n - 2 at n = 4
    ffields, frames = _csv(out / "dynamic_frames.csv")
    assert ffields == BD.FRAME_FIELDS
    for m in METHODS:
        phases = [f["phase"] for f in frames if f["method"] == m]
        assert phases.count("first") == 1 and phases.count("moved") == 3
        assert phases.count("warm") == 3 and phases.count("reshade") == 3
    assert (out / "dynamic.png").is_file() and (out / "dynamic.txt").is_file()
    table = stdout.split("-------")[-1]
    for m in METHODS:
        assert f" {m} " in table, m
    assert "FPS" in stdout and "moved/reshade" in stdout
    assert open(out / "dynamic.txt").read().strip() in stdout


def test_quick_run_errors_against_exact(quick):
    _, out, _ = quick
    rows = {r["method"]: r for r in _csv(out / "dynamic.csv")[1]}
    assert rows["exact"]["rel_rmse"] == "" and rows["exact"]["psnr"] == ""
    for m in ("approx", "recursive"):
        r = rows[m]
        assert math.isfinite(float(r["rel_rmse"])) and math.isfinite(float(r["vrel_rmse"]))
        assert int(r["err_pixels"]) > 0 and r["err_frame"] == rows["exact"]["err_frame"]
    assert float(rows["approx"]["rel_rmse"]) < 1e-2 and float(rows["approx"]["psnr"]) > 40.0
    assert float(rows["approx"]["vrel_rmse"]) < 1e-2
