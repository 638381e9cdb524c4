"""``python -m mi_shprod.bench indirect --quick``: the interreflection benchmark on
the small blobs (``blob1k`` alone, ``blob4k_floor`` on a floor; 64x48 px), each
(scene, max_depth) in a child process: its CSV, table and plot. Correctness only,
no timing thresholds."""
import contextlib
import csv
import io
import math

import numpy as np
import pytest

import mi_shprod  # noqa: F401  (libLLVM selection before drjit/mitsuba)
from mi_shprod.bench import indirect as BI
from mi_shprod.bench.__main__ import COMMANDS

pytestmark = pytest.mark.usefixtures("mi_variant")
SCENES = ["blob1k", "blob4k_floor"]
DEPTHS = [2, 3, 4, -1]          # 2 (direct only) first, then --quick's 3, 4, -1


def _csv(path):
    with open(path) as fh:
        r = csv.DictReader(fh)
        return r.fieldnames, list(r)


def _pos(v):
    x = float(v)
    return math.isfinite(x) and x > 0


def test_registry_options_and_mesh():
    assert COMMANDS["indirect"][0] == "mi_shprod.bench.indirect"
    assert BI.parse_depths("3, 4,-1,3") == [3, 4, -1]
    for bad in ("2", "1", "x"):
        with pytest.raises(SystemExit):
            BI.parse_depths(bad)
    with pytest.raises(SystemExit, match="unknown scene"):
        BI.main(["--quick", "--scenes", "bunny", "--keep-kernel-cache", "--no-plot", "--docs", ""])
    from mi_shprod.scenegen import meshes as M
    v, f, n = BI.blob_mesh(12, 20)
    assert len(v) == 12 * 20 + 2 and BI.vertex_count("blob1k") == 1442
    assert len(M.boundary_edges(f)) == 0 and M.signed_volume(v, f) > 0       # closed, wound outward
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0) and np.all((n * v).sum(1) > 0)
    assert v[:, 2].min() >= BI.blob_zmin() - 1e-9


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench_indirect")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = BI.main(["--quick", "-o", str(out), "--docs", "", "--keep-kernel-cache"])
    return rc, out, buf.getvalue()


def test_quick_run_rows_and_values(quick):
    rc, out, _ = quick
    assert rc == 0
    fields, rows = _csv(out / "indirect.csv")
    assert fields == BI.FIELDS
    assert [(r["scene"], int(r["max_depth"])) for r in rows] == [(s, d) for s in SCENES for d in DEPTHS]
    for r in rows:
        assert r["status"] == "ok", r
        d = int(r["max_depth"])
        assert int(r["vertices"]) == BI.vertex_count(r["scene"])
        for k in ("first_s", "warm_med_s", "warm_min_s", "relit_med_s", "relit_first_s", "relit_warm_ratio",
                  "rss_load_mb", "rss_direct_mb", "rss_peak_mb", "wall_s"):
            assert _pos(r[k]), (k, r[k])
        assert float(r["rss_peak_mb"]) >= float(r["rss_direct_mb"]) >= float(r["rss_load_mb"])
        assert r["relit"] == "2/2"                  # every relit frame rotated the lighting
        assert r["relit_ok"] in ("0", "1")
        if d == 2:
            assert r["bounces"] == "0" and r["indirect_s"] == "" and r["transfer_bytes"] == ""
            assert r["warm_vs_direct"] == "1.0"
            assert _pos(r["direct_prepare_s"])
            continue
        for k in ("indirect_s", "transfer_s", "rays", "hits", "transfer_bytes", "bytes_per_node", "warm_vs_direct"):
            assert _pos(r[k]), (k, r[k])
        assert float(r["indirect_s"]) >= float(r["transfer_s"])
        assert float(r["rss_increase_mb"]) >= 0 and float(r["compile_s"]) >= 0
        assert r["vis_cached"] == "1" and r["transfer_cached"] == "0"      # visibility reused, transfer computed
        nodes, n_L = int(r["nodes"]), int(r["n_L"])
        floor = r["scene"].endswith("_floor")
        assert nodes > int(r["vertices"]) if floor else nodes == int(r["vertices"])
        # diffuse receivers only: T float32 [3 channels, nodes, n_L²]
        assert int(r["transfer_bytes"]) == 3 * nodes * n_L * n_L * 4
        assert float(r["bytes_per_node"]) == pytest.approx(12 * n_L * n_L)
        assert 0 < int(r["hits"]) <= int(r["rays"]) <= nodes * int(r["samples"])
        assert float(r["hit_frac"]) == pytest.approx(int(r["hits"]) / int(r["rays"]))
        added = [float(x) for x in r["added_pct"].split(";")]
        assert len(added) == int(r["bounces"]) and all(a >= 0 for a in added)
        if d == -1:
            assert int(r["bounces"]) >= 1 and r["converged"] == "1"
            assert added[-1] < 1.0                  # the last bounce added < tolerance (1 %)
        else:
            assert int(r["bounces"]) == d - 2
    by = {(r["scene"], int(r["max_depth"])): r for r in rows}
    for s in SCENES:                                # one ray set per scene, whatever the bounces
        assert len({by[s, d]["rays"] for d in DEPTHS[1:]}) == 1
        a3, a4 = by[s, 3]["added_pct"], by[s, 4]["added_pct"]
        assert a4.split(";")[0] == a3               # the first bounce does not depend on how many follow


def test_quick_run_table_and_plot(quick):
    _, out, stdout = quick
    assert (out / "indirect.png").is_file() and (out / "indirect.txt").is_file()
    assert open(out / "indirect.txt").read().strip() in stdout
    assert "(a) precompute and memory" in stdout and "(b) per-frame cost" in stdout
    assert "HOST memory" in stdout and "relit/warm" in stdout
    for s in SCENES:
        assert f"{s} " in stdout
