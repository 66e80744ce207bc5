"""Views of points, related views and annotations (sfm.views, sfm.annotate)."""

from __future__ import annotations

import numpy as np
import pytest

from sfm.views import Cameras, RelatedConfig, project, related_views, surface_normal, view_scores


def _cams(centres, forward=None, focal=500.0, size=(640, 480)):
    """Cameras at ``centres`` all looking along +z (identity rotation) unless ``forward`` gives
    rotations."""
    C = np.asarray(centres, np.float64)
    R = np.repeat(np.eye(3)[None], len(C), 0) if forward is None else np.asarray(forward, np.float64)
    t = -np.einsum("kab,kb->ka", R, C)
    n = len(C)
    return Cameras(image_id=np.arange(1, n + 1, dtype=np.int64), R=R, t=t, centre=C,
                   focal_px=np.full(n, focal), cx_px=np.full(n, size[0] / 2), cy_px=np.full(n, size[1] / 2),
                   k1=np.zeros(n), k2=np.zeros(n), width=np.full(n, float(size[0])), height=np.full(n, float(size[1])))


def _observe(cams, xyz, margin=0.0):
    obs_i, obs_p = [], []
    for r in range(len(cams.image_id)):
        px, z = project(cams, r, xyz)
        ok = (z > 0) & (px[:, 0] >= margin) & (px[:, 0] <= cams.width[r] - margin) \
            & (px[:, 1] >= margin) & (px[:, 1] <= cams.height[r] - margin)
        obs_i.append(np.full(ok.sum(), r))
        obs_p.append(np.flatnonzero(ok))
    return np.concatenate(obs_i), np.concatenate(obs_p)


def _wall(n=40, z=10.0, half=6.0):
    g = np.linspace(-half, half, n)
    x, y = np.meshgrid(g, g)
    return np.column_stack([x.ravel(), y.ravel(), np.full(x.size, z)])


def test_project_centre_and_sign():
    cams = _cams([[0, 0, 0]])
    px, z = project(cams, 0, np.array([[0, 0, 10.0], [1, 0, 10.0], [0, 1, 10.0]]))
    assert np.allclose(px[0], [320, 240]) and np.allclose(z, 10)
    assert px[1, 0] > 320 and px[2, 1] > 240  # x right, y down


def test_related_directions():
    # source 0 at the origin; 1 two metres to its right (+x), 2 to its left, 3 above it (-y,
    # image y is down), 4 four metres closer to the wall, 5 ten metres further back
    cams = _cams([[0, 0, 0], [2, 0, 0], [-2, 0, 0], [0, -2, 0], [0, 0, 5], [0, 0, -10]])
    xyz = _wall()
    oi, op = _observe(cams, xyz)
    rel = related_views(cams, oi, op, xyz, RelatedConfig(min_shared=5))
    of0 = {}
    for i, o, r in zip(rel["image_id"], rel["other_image_id"], rel["relation"], strict=True):
        if i == 1:
            of0.setdefault(str(r), []).append(int(o))
    assert 2 in of0["right"] and 2 not in of0.get("left", [])
    assert 3 in of0["left"] and 3 not in of0.get("right", [])
    assert 4 in of0["up"] and 4 not in of0.get("down", [])
    assert of0["closer"] == [5]
    assert of0["wider"] == [6]
    # and the reverse: from the camera on the right, the source is to its left
    from_right = {str(r): [] for r in rel["relation"]}
    for i, o, r in zip(rel["image_id"], rel["other_image_id"], rel["relation"], strict=True):
        if i == 2:
            from_right[str(r)].append(int(o))
    assert 1 in from_right["left"]


def test_related_turned_camera_uses_its_own_frame():
    # a camera turned 180 degrees about y (looking -z at a wall behind it): its right is -x
    Ry = np.diag([-1.0, 1.0, -1.0])
    cams = _cams([[0, 0, 20], [-2, 0, 20]], forward=[Ry, Ry])
    xyz = _wall()
    oi, op = _observe(cams, xyz)
    rel = related_views(cams, oi, op, xyz, RelatedConfig(min_shared=5))
    got = {(int(i), int(o)): str(r) for i, o, r in zip(rel["image_id"], rel["other_image_id"], rel["relation"],
                                                         strict=True)}
    assert got[(1, 2)] == "right" and got[(2, 1)] == "left"


def test_view_score_prefers_frontal_and_large():
    xyz = _wall(10, half=2.0)
    a = np.radians(50)
    Ry = np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])
    # 0 head-on at 10 m, 1 head-on at 5 m, 2 at 50 degrees to the wall's normal, 10 m away
    C2 = np.array([0, 0, 10.0]) - 10 * (Ry.T @ np.array([0, 0, 1.0]))
    cams = _cams([[0, 0, 0], [0, 0, 5], C2], forward=[np.eye(3), np.eye(3), Ry])
    seen = np.ones((3, len(xyz)), bool)
    sc = view_scores(cams, xyz, seen, surface_normal(xyz, cams.centre[0]))
    assert sc["score"][1] > sc["score"][0] > sc["score"][2]
    assert sc["frontal"][0] == pytest.approx(1.0) and sc["frontal"][2] == pytest.approx(np.cos(a), abs=1e-6)
    # the head-on box: 4 m at 10 m with f = 500 is 200 px wide, centred
    assert np.allclose(sc["box"][0], [220, 140, 420, 340])
    # a photo that does not observe the points (occluded) does not get them
    seen[2] = False
    assert view_scores(cams, xyz, seen, None)["n_points"][2] == 0


def test_path_takes_small_supported_steps_not_fewest_hops():
    from sfm.paths import PathConfig, plan_path

    # five cameras turning 20 degrees each; 0 -> 4 directly is a 80 degree turn
    ang = np.radians(np.arange(5) * 20.0)
    axes = np.column_stack([np.sin(ang), np.zeros(5), np.cos(ang)])
    a = np.array([0, 1, 2, 3, 0, 0])
    b = np.array([1, 2, 3, 4, 4, 2])
    inl = np.array([200, 200, 200, 200, 500, 30])  # 0-2 (40 degrees) has too few inliers
    rows, steps = plan_path({"axes": axes, "a": a, "b": b, "inliers": inl}, 0, 4, PathConfig())
    assert rows == [0, 1, 2, 3, 4]
    assert all(s["inliers"] >= 50 and s["angle_deg"] <= 45 for s in steps) and len(steps) == 4
    assert plan_path({"axes": axes, "a": a[:2], "b": b[:2], "inliers": inl[:2]}, 0, 4) is None


def test_label_is_not_shown_on_a_photo_seeing_under_a_quarter_of_its_box():
    """A photo that frames 4 of the box's 15 sample columns and 14 of its 15 rows (a quarter
    of the box less a sliver) does not show the label; one framing 9 columns does, its box the
    part it sees. At the old min_fraction (0.2) the first showed it too: a photo truly seeing
    18-19 % of a box got the label (bench/browse.py's false transfers)."""
    from sfm.annotate import TransferConfig
    from sfm.views import ModelViews, views_of

    xyz = _wall(n=60)
    cams = _cams([[0, 0, 0], [-7.4, 2.94, 0], [-6.0, 0, 0]])
    oi, op = _observe(cams, xyz)
    mv = ModelViews(1, cams, np.arange(len(xyz)), xyz, np.arange(len(xyz)), oi, op, np.arange(len(oi)))
    box = (220.0, 140.0, 420.0, 340.0)  # the wall's x, y in [-2, 2] at 10 m
    px, z = project(cams, 0, xyz)
    inside = np.flatnonzero((px[:, 0] >= 220) & (px[:, 0] <= 420) & (px[:, 1] >= 140) & (px[:, 1] <= 340))
    cfg = TransferConfig()
    shown = {v["image_id"]: v for v in views_of(mv, inside, 1, cfg.min_points, cfg.min_fraction, box=box)}
    assert set(shown) == {1, 3}
    # camera 3 sees the wall's x up to 0.4: the box's left edge (x = -2) at 320 + 50 * 4 px,
    # its ninth sample column (x = -2 + 8 * 4 / 14) near the frame's right edge
    x0, y0, x1, y1 = shown[3]["box"]
    assert x0 == pytest.approx(520, abs=1) and y0 == pytest.approx(140, abs=1) and y1 == pytest.approx(340, abs=1)
    assert 320 + 50 * (-2 + 8 * 4 / 14 + 6.0) - 1 <= x1 <= 640
    old = {v["image_id"] for v in views_of(mv, inside, 1, cfg.min_points, 0.2, box=box)}
    assert old == {1, 2, 3}
