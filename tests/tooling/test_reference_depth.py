"""The comparisons render path at the shprt integrator's own max_depth, and, where it
interreflects, shprt once more at max_depth=2 (the image without interreflection)."""
import os

import numpy as np
import pytest

import mi_shprod  # noqa: F401
import mitsuba as mi

from mi_shprod.validation import prt_renders as PR

pytestmark = pytest.mark.usefixtures("mi_variant")

# cheap interreflection: a coarse (u, v) grid and few gather directions
CHEAP = {"cache": False, "progress": False, "analytic_grid": 6, "indirect_samples": 16}


def _scene(integrator=None):
    T = mi.ScalarTransform4f
    d = {"type": "scene", "env": {"type": "constant"},
         "ball": {"type": "sphere", "to_world": T().translate([0, 0, 0.5]).scale(0.5)},
         "floor": {"type": "rectangle", "to_world": T().scale(2.0)},
         "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 12, "height": 8},
                    "to_world": T().look_at(origin=[0, -4, 2], target=[0, 0, 0.4], up=[0, 0, 1])}}
    if integrator is not None:
        d["integrator"] = integrator
    return d


def test_depth_text_says_what_each_max_depth_carries():
    assert PR.depth_text(-1) == "max_depth=-1 (all bounces)"
    assert PR.depth_text(0) == "max_depth=0 (nothing)"
    assert PR.depth_text(1) == "max_depth=1 (emitters only)"
    assert PR.depth_text(2) == "max_depth=2 (direct light)"
    assert PR.depth_text(3) == "max_depth=3 (direct light + 1 bounce)"
    assert PR.depth_text(5) == "max_depth=5 (direct light + 3 bounces)"
    assert [d for d in (-1, 0, 1, 2, 3, 7) if PR.interreflects(d)] == [-1, 3, 7]


def test_integrator_properties_of_files_and_dicts(tmp_path):
    xml = tmp_path / "s.xml"
    xml.write_text('<scene version="3.0.0"><default name="d" value="3"/>'
                   '<integrator type="shprt"><integer name="max_depth" value="$d"/>'
                   '<string name="brdf_orders" value="ball:5"/><boolean name="cache" value="false"/>'
                   '</integrator></scene>')
    assert PR.integrator_properties(str(xml)) == {"max_depth": 3, "brdf_orders": "ball:5", "cache": False}
    assert PR.integrator_properties(str(xml), d=6)["max_depth"] == 6         # load parameters count
    other = tmp_path / "p.xml"
    other.write_text('<scene version="3.0.0"><integrator type="path"/></scene>')
    assert PR.integrator_properties(str(other)) == {}
    bad = tmp_path / "bad.xml"
    bad.write_text("<scene version='3.0.0'><integrator type=")
    assert PR.integrator_properties(str(bad)) is None
    assert PR.integrator_properties(_scene({"type": "shprt", "max_depth": 4})) == {"max_depth": 4}
    assert PR.integrator_properties(_scene()) == {}
    direct = PR.direct_integrator({"max_depth": 5, "brdf_order": 4, **CHEAP})
    assert direct.config.max_depth == 2 and direct.config.brdf_order == 4


def test_render_reference_uses_the_integrators_max_depth_and_shows_the_direct_image(tmp_path):
    from mi_shprod import cli
    lines = []

    class Out:
        def write(self, s):
            lines.append(s)

        def flush(self):
            pass

    rep = cli.render_file(_scene(), out=str(tmp_path / "img.exr"), spp=1, variant="llvm_ad_rgb", name="s",
                          reference=True, ref_spp=4, ref_seeds=2, ref_cache=False,
                          props={**CHEAP, "max_depth": 3}, out_stream=Out())
    text = "".join(lines)
    assert rep["max_depth"] == 3
    assert "reference: path, max_depth=3 (direct light + 1 bounce)" in text
    assert "shprt at max_depth=2 (direct light), without interreflection" in text
    assert "interreflection lowers the relative MSE" in text
    assert rep["metrics_direct"]["rel_mse"] > 0 and os.path.isfile(rep["direct_out"][0])
    a = np.array(mi.Bitmap(rep["out"][0]))[..., :3]
    b = np.array(mi.Bitmap(rep["direct_out"][0]))[..., :3]
    assert a.sum() > b.sum()            # the bounced light adds

    lines.clear()
    rep = cli.render_file(_scene(), out=str(tmp_path / "d.exr"), spp=1, variant="llvm_ad_rgb", name="s",
                          reference=True, ref_spp=4, ref_seeds=2, ref_cache=False,
                          props={**CHEAP, "max_depth": 2}, out_stream=Out())
    text = "".join(lines)
    assert rep["max_depth"] == 2 and "metrics_direct" not in rep
    assert "reference: path, max_depth=2 (direct light)" in text and "without interreflection" not in text
    assert not (tmp_path / "d_direct.exr").exists()
