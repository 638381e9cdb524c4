"""mi_shprod.geometry: Mitsuba's envmap frame and bitmap layout (against the
formulas by hand; against Mitsuba itself in tests/tooling/test_scenegen.py) and
the two vertex-normal weightings (against hand-computed normals)."""
import math

import numpy as np
import pytest

from mi_shprod import geometry as G


def test_envmap_frame_is_the_documented_y_up_map():
    th = np.linspace(0.0, math.pi, 7)
    ph = np.linspace(0.1, 2 * math.pi, 9)
    d = G.envmap_directions(th, ph)
    T, P = np.meshgrid(th, ph, indexing="ij")
    want = np.stack([np.sin(P) * np.sin(T), np.cos(T), -np.cos(P) * np.sin(T)], -1)
    np.testing.assert_allclose(d, want, atol=1e-15)
    # A maps the SH-frame coordinates (sinθcosφ, sinθsinφ, cosθ) onto the same directions
    s = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1)
    np.testing.assert_allclose(s @ G.envmap_frame().T, want, atol=1e-15)
    R = np.array([[0.0, -2.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, 2.0]])
    np.testing.assert_allclose(G.envmap_directions(th, ph, R), want @ R.T, atol=1e-15)


def test_envmap_pixel_angles_and_their_inverse():
    H, W = 9, 16
    th, ph = G.envmap_angles(np.arange(H), np.arange(W), H, W)
    np.testing.assert_allclose(th, np.arange(H) * math.pi / (H - 1), rtol=1e-15)
    np.testing.assert_allclose(ph, (np.arange(W) + 0.5) * 2 * math.pi / W, rtol=1e-15)
    # the inverse map reads the pixel back (up to row/column rounding), any length of d
    d = 3.0 * G.envmap_directions(th[1:-1], ph)
    row, col = G.envmap_pixel_coords(d, H, W)
    np.testing.assert_allclose(row, np.broadcast_to(np.arange(1, H - 1)[:, None], row.shape), atol=1e-12)
    np.testing.assert_allclose(col, np.broadcast_to(np.arange(W)[None, :], col.shape), atol=1e-12)
    with pytest.raises(ValueError, match="H, W"):
        G.envmap_angles(0, 0, 1, 4)


def _corner():
    """Vertex 0 shared by face A (xy plane, +z, area 1/2, angle 90°) and face B
    (xz plane, +y, area 3/2, angle 90°) and face C (a sliver in the xy plane, +z,
    area 1/200, angle atan(1/100) at vertex 0)."""
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 3], [-1, 0, 0], [-1, -0.01, 0]], float)
    f = np.array([[0, 1, 2], [0, 3, 1], [0, 4, 5]])
    return v, f


def test_vertex_normals_area_and_angle_weighting():
    v, f = _corner()
    # area: the cross products summed: (0, 0, 1) + (0, 3, 0) + (0, 0, 0.01)
    area = G.vertex_normals(v, f, weighting="area")
    np.testing.assert_allclose(area[0], np.array([0, 3, 1.01]) / math.hypot(3, 1.01), atol=1e-15)
    # angle: unit normals times the corner angles π/2 (+z), π/2 (+y), atan(0.01) (+z)
    a = math.atan(0.01)
    ang = G.vertex_normals(v, f, weighting="angle")
    want = np.array([0, math.pi / 2, math.pi / 2 + a])
    np.testing.assert_allclose(ang[0], want / np.linalg.norm(want), atol=1e-15)
    assert G.vertex_normals(v, f)[0] == pytest.approx(ang[0])       # "angle" is the default
    np.testing.assert_allclose(np.linalg.norm(area, axis=1), 1.0, atol=1e-15)
    with pytest.raises(ValueError, match="weighting: must be one of angle, area"):
        G.vertex_normals(v, f, weighting="uniform")


def test_unused_vertex_gets_a_zero_normal():
    v, f = _corner()
    v = np.vstack([v, [5.0, 5.0, 5.0]])
    for w in G.NORMAL_WEIGHTINGS:
        assert np.all(G.vertex_normals(v, f, weighting=w)[-1] == 0.0)
