"""The pure figure builders: frustum geometry, map framing, histograms, escaping."""

from __future__ import annotations

import numpy as np
import pytest

from placemine.explore import figures as F
from placemine.explore.data import quat_to_matrix


def test_frustum_lines_geometry():
    # a camera at (1, 2, 3) looking down +x (camera z -> world x)
    rot = np.array([[[0, 0, 1], [1, 0, 0], [0, 1, 0]]], float)   # world_from_cam columns: x_c, y_c, z_c
    c = np.array([[1.0, 2.0, 3.0]])
    cam = {"width": np.array([640]), "height": np.array([480]), "focal_px": np.array([500.0]),
           "cx_px": np.array([320.0]), "cy_px": np.array([240.0])}
    seg = F.frustum_lines(c, rot, cam, size=2.0)
    assert seg.shape == (12, 3) and np.isnan(seg[-1]).all()
    pts = seg[~np.isnan(seg).any(1)]
    assert np.allclose(pts[0], c[0])
    corners = np.unique(pts[~np.all(np.isclose(pts, c[0]), 1)].round(9), axis=0)
    assert len(corners) == 4
    # every image corner sits at depth `size` along the optical axis (world +x)
    assert np.allclose(corners[:, 0], 1.0 + 2.0)
    # and spans the field of view: half-width 320 / 500 * size
    assert np.isclose(np.ptp(corners[:, 1]), 2 * 320 / 500 * 2.0)
    assert np.isclose(np.ptp(corners[:, 2]), 2 * 240 / 500 * 2.0)


def test_quat_to_matrix_is_a_rotation():
    rng = np.random.default_rng(1)
    q = rng.normal(size=(5, 4))
    r = quat_to_matrix(q)
    assert np.allclose(r @ np.transpose(r, (0, 2, 1)), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(r), 1.0)
    assert np.allclose(quat_to_matrix(np.array([1.0, 0, 0, 0])), np.eye(3))


def test_map_view_frames_points():
    v = F.map_view(np.array([48.85, 48.86]), np.array([2.35, 2.36]))
    lon, lat = v["lonaxis"]["range"], v["lataxis"]["range"]
    assert lon[1] - lon[0] >= 30.0 and lat[1] - lat[0] >= 13.0   # one city: at least 30 degrees shown
    assert (lon[1] - lon[0]) / (lat[1] - lat[0]) == pytest.approx(2.2)  # the figure's proportions
    assert lon[0] < 2.35 < lon[1] and lat[0] < 48.85 < lat[1]
    # across the antimeridian: the 20-degree arc through 180, not the world
    w = F.map_view(np.array([-10.0, 10.0]), np.array([-170.0, 170.0]))
    assert abs(w["projection"]["rotation"]["lon"]) == 180.0 and w["lonaxis"]["range"][1] - w["lonaxis"]["range"][0] < 90
    assert F.map_view(np.array([np.nan]), np.array([np.nan]))["lonaxis"]["range"] == [-180.0, 180.0]


def test_map_view_holds_every_place():
    """The map was centred on the median place at a fixed zoom: a place at (-31, -120) beside
    places at (40, 50) was off screen, and the map was cut near 10 N."""
    lat = np.array([39.9, 40.1, 40.0, -31.0, -9.1])
    lon = np.array([51.2, 51.3, 51.25, -120.0, -143.8])
    v = F.map_view(lat, lon)
    lo, hi = v["lonaxis"]["range"]
    la0, la1 = v["lataxis"]["range"]
    for a, o in zip(lat, lon, strict=True):
        o = o if lo <= o <= hi else o + 360.0  # the range runs past 180 to stay increasing
        assert lo < o < hi and la0 < a < la1, (a, o, v)
    assert la1 > 40.0 + 5 and la0 < -31.0 - 5  # a margin, not cut at the points
    assert hi - lo < 300  # the shortest arc (across the Pacific), not the whole world


def test_histograms_count_every_value():
    v = np.array([2, 2, 2, 3, 5, 5])
    fig = F.histogram_figure(v, ("t", "x"), integer=True)
    meta = fig.data[0].meta
    assert meta["counts"] == [3, 1, 0, 2] and meta["edges"] == [1.5, 2.5, 3.5, 4.5, 5.5]
    assert list(fig.data[0].y) == [3, 1, 0, 2, 2]          # step line: the last bin held to its edge
    e = np.random.default_rng(0).random(1000)
    fig = F.histogram_figure(e, ("e", "px"), bins=np.linspace(0, 1, 11))
    assert sum(fig.data[0].meta["counts"]) == 1000 and fig.data[0].type == "scatter"


def test_hover_text_is_escaped():
    fig = F.world_map_figure([{"name": "<b>x</b>", "lat_deg": [1.0], "lon_deg": [2.0], "text": ["<script>"]}])
    assert fig.data[0].hovertext[0] == "&lt;script&gt;" and fig.data[0].name == "&lt;b&gt;x&lt;/b&gt;"


def test_model_figure_subsamples_points_and_keeps_every_camera():
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(5000, 3))
    rgb = rng.integers(0, 255, size=(5000, 3)).astype(np.uint8)
    c = rng.normal(size=(7, 3)) * 5
    rot = np.tile(np.eye(3), (7, 1, 1))
    cam = {k: np.full(7, v) for k, v in dict(width=640, height=480, focal_px=500, cx_px=320, cy_px=240).items()}
    fig = F.model_figure(xyz, rgb, c, rot, cam, np.arange(10, 17), max_points=1000)
    names = [t.name for t in fig.data]
    assert names == ["points", "frusta", "cameras"]
    assert len(fig.data[0].x) == 1000 and list(fig.data[2].customdata) == list(range(10, 17))


def test_view_box_ignores_stray_points_but_keeps_cameras():
    rng = np.random.default_rng(2)
    xyz = np.concatenate([rng.normal(size=(2000, 3)), [[1000.0, 0, 0]]])
    cams = np.array([[0.0, 0, -8], [0.5, 0, -9]])
    lo, hi = F.view_box(xyz, cams)
    assert hi[0] < 10 and lo[2] < -9 and hi[2] > 1.5
