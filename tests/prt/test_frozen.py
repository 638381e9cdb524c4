"""Frozen camera passes (mi_shprod.prt.shading.frozen): a vertex-shaded frame
replayed by dr.freeze equals the traced one bit for bit, over a sequence of relit,
rescaled and camera-moved frames; it is recorded once per scene structure and
re-recorded when the structure changes; passes it cannot replay are traced."""
import os

import numpy as np
import pytest

import mi_shprod  # noqa: F401
import mitsuba as mi

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SCENE = os.path.join(ROOT, "scenes", "scene_a_diffuse.xml")
pytestmark = [pytest.mark.usefixtures("mi_variant"),
              pytest.mark.skipif(not os.path.isfile(os.path.join(ROOT, "scenes", "assets", "teapot.ply")),
                                 reason="scene assets not generated")]


def _integ(freeze, **kw):
    return mi.load_dict({"type": "shprt", "max_depth": 2, "shading": "vertex", "progress": False,
                         "cache": False, "light_order": 5, "freeze": freeze, **kw})


def _render(scene, integ, spp=1):
    return np.array(mi.render(scene, integrator=integ, spp=spp, seed=0))


def test_replayed_frames_equal_traced_ones_over_a_sequence():
    scene = mi.load_file(SCENE, resx=40, resy=30, optimize=False)
    params = mi.traverse(scene)
    T0, C0 = mi.Transform4f(params["envmap.to_world"]), mi.Transform4f(params["camera.to_world"])
    A, B = _integ(True), _integ(False)
    states, prev = [], None
    for i in range(7):
        params["envmap.to_world"] = mi.Transform4f().rotate([0, 0, 1], 25.0 * i) @ T0
        if i == 3:
            params["camera.to_world"] = mi.Transform4f().rotate([0, 0, 1], 4.0) @ C0
        if i == 5:
            params["envmap.scale"] = 1.7
        params.update()
        a, b = _render(scene, A), _render(scene, B)
        assert np.array_equal(a, b), (i, np.abs(a - b).max())
        states.append(A.timings["frozen"])
        assert B.timings["frozen"] == "no"
        assert prev is None or not np.array_equal(a, prev)     # every frame changed the image
        prev = a
    assert states[0] == "recorded" and set(states[1:]) == {"replayed"}, states
    assert A._frozen.recordings == 1


def test_a_new_structure_records_again():
    scene = mi.load_file(SCENE, resx=40, resy=30, optimize=False)
    A = _integ(True)
    _render(scene, A)
    _render(scene, A, spp=2)                  # another sample count: another kernel sequence
    assert A._frozen.recordings == 2 and A.timings["frozen"] == "recorded"
    assert np.array_equal(_render(scene, A, spp=2), _render(scene, _integ(False), spp=2))
    assert A.timings["frozen"] == "replayed"


@pytest.mark.parametrize("case", ["directional", "pixel", "aovs"])
def test_passes_it_cannot_replay_are_traced(case):
    """Exact direct terms read host values in the pass; pixel shading runs the
    products in it; AOVs add outputs: each is traced every frame."""
    import sys
    sys.path.insert(0, os.path.dirname(__file__))
    from test_gradients import scene_dict
    d = scene_dict()
    if case == "directional":
        d["sun"] = {"type": "directional", "direction": [0.3, 0.4, -1.0]}
    props = {"shading": "pixel"} if case == "pixel" else ({"aovs": "visibility"} if case == "aovs" else {})
    scene = mi.load_dict(d)
    A = _integ(True, **props)
    for _ in range(2):
        _render(scene, A)
        assert A.timings["frozen"] == "no"
    assert A._frozen.recordings == 0


def test_replayed_frames_equal_traced_ones_while_a_dynamic_shape_moves():
    """Moved geometry (a dynamic shape's vertex buffer, the scene's ray-tracing
    structure rebuilt by params.update) reaches the replayed pass too."""
    import sys
    sys.path.insert(0, os.path.dirname(__file__))
    from test_shadow_fields import _move, _props, _scene
    scene = _scene()
    params = mi.traverse(scene)
    rest = (np.array(params["ball.vertex_positions"]).reshape(-1, 3),
            np.array(params["ball.vertex_normals"]).reshape(-1, 3))
    A = mi.load_dict(_props(dynamic="ball", shading="vertex", freeze=True))
    B = mi.load_dict(_props(dynamic="ball", shading="vertex", freeze=False))
    prev = None
    for i in range(4):
        R = np.array(mi.ScalarTransform4f().rotate([0, 0, 1], 30.0 * i).matrix)[:3, :3]
        _move(scene, "ball", R, np.array([0.15 * i, 0.0, 0.0]), rest)
        a, b = _render(scene, A), _render(scene, B)
        assert np.array_equal(a, b), (i, np.abs(a - b).max())
        assert prev is None or not np.array_equal(a, prev)
        prev = a
    assert A.timings["frozen"] == "replayed" and A._frozen.recordings == 1


def test_freeze_is_off_by_default():
    """Replays measured no faster than tracing on the CPU: the default traces."""
    scene = mi.load_file(SCENE, resx=40, resy=30, optimize=False)
    integ = mi.load_dict({"type": "shprt", "max_depth": 2, "shading": "vertex", "progress": False,
                          "cache": False, "light_order": 5})
    _render(scene, integ)
    _render(scene, integ)
    assert integ.timings["frozen"] == "no" and integ._frozen.recordings == 0
