"""Single view metrology (sfm.metrology) and `placemine measure`."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from sfm import metrology as M
from tests.sfm.lines import camera_rotation, draw_lines, project

W, H = 800, 600
CENTRE = np.array([0.0, -5.0, 1.6])


@pytest.fixture(scope="module")
def camera():
    K = np.array([[700.0, 0, W / 2], [0, 700.0, H / 2], [0, 0, 1.0]])
    return K, camera_rotation(20, 10, 5)


def _segment(K, R, x, y, h):
    return tuple(project(K, R, CENTRE, np.array([[x, y, 0.0], [x, y, h]])))


def test_heights_from_one_reference_are_exact_on_a_known_camera(camera):
    K, R = camera
    v = K @ R @ [0, 0, 1.0]  # vertical vanishing point
    horizon = np.linalg.inv(K).T @ (R @ [0, 0, 1.0])  # vanishing line of the ground
    ref = _segment(K, R, -3, 15, 3.0)
    targets = [_segment(K, R, 4, 25, 7.5), _segment(K, R, 0, 12, 1.2), _segment(K, R, 8, 40, 21.0)]
    got = M.heights_from_reference(ref, 3.0, targets, v, horizon)
    assert got == pytest.approx([7.5, 1.2, 21.0], rel=1e-9)
    # a top clicked off the vertical is moved onto it (here 3 px to the side)
    b, t = targets[0]
    assert M.heights_from_reference(ref, 3.0, [(b, t + [3.0, 0])], v, horizon)[0] == pytest.approx(7.5, rel=5e-3)
    # the geometry matters: a horizon 10 px off gives heights off by more than 1 %
    wrong = horizon.copy()
    wrong[2] -= 10 * math.hypot(wrong[0], wrong[1])
    bad = M.heights_from_reference(ref, 3.0, targets, v, wrong)
    assert max(abs(g / h - 1) for g, h in zip(bad, [7.5, 1.2, 21.0], strict=True)) > 0.01
    with pytest.raises(ValueError, match="degenerate"):
        M.metric_factor(ref[0], ref[1], 3.0, v, np.array([0.0, 0.0, 0.0]))


def test_heights_from_the_lines_of_a_drawn_photo(camera):
    from sfm.vanishing import analyse_image

    K, R = camera
    res = analyse_image(draw_lines(K, R, CENTRE, W, H), 1.0, W, H)
    v = res.vanishing_points[res.axis == 2][0, :3]
    ref = _segment(K, R, 15, 20, 18.0)  # the building's right corner
    truth = [7.0, 12.0, 3.5]
    targets = [_segment(K, R, 0, 20, 7.0), _segment(K, R, 10, 20, 12.0), _segment(K, R, 3, 10, 3.5)]
    got = M.heights_from_reference(ref, 18.0, targets, v, res.horizon)
    assert np.median([abs(g / h - 1) for g, h in zip(got, truth, strict=True)]) < 0.03


def test_ground_distances_through_four_known_points(camera):
    K, R = camera
    ground = np.array([[0, 5], [6, 5], [6, 15], [0, 15.0]])
    px = project(K, R, CENTRE, np.column_stack([ground, np.zeros(4)]))
    Hg = M.ground_homography(px, ground)
    a, b = project(K, R, CENTRE, np.array([[1, 6, 0], [4, 14, 0.0]]))
    assert M.ground_distance_m(Hg, a, b) == pytest.approx(math.hypot(3, 8), rel=1e-9)
    with pytest.raises(ValueError, match="four or more"):
        M.ground_homography(px[:3], ground[:3])
    with pytest.raises(ValueError, match="degenerate"):
        line = np.array([[0, 5], [1, 6], [2, 7], [3, 8.0]])
        M.ground_homography(project(K, R, CENTRE, np.column_stack([line, np.zeros(4)])), line)


def test_height_from_model_points(camera):
    K, R = camera
    t = -R @ CENTRE
    # a model in its own frame: 0.5 m per unit, up along the model's -y
    s, Rm = 0.5, np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # model <- world
    pts_w = np.array([[4 + dx, 25 + dy, 0.0] for dx in (-0.3, 0, 0.3) for dy in (-0.3, 0, 0.3)])
    pts_m = pts_w @ Rm.T / s
    R_m = R @ Rm.T  # camera from model
    t_m = t
    b, top = _segment(K, R, 4, 25, 7.5)
    px = project(K, R, CENTRE, pts_w)
    def height(b, top, xyz, px):
        photo = M.PhotoInModel(R_m, t_m / s, Rm @ [0, 0, 1.0], s, xyz, px)
        return M.height_from_model(b, top, M.pinhole_rays(K, b, top), photo, 15.0, M.MIN_MODEL_POINTS)

    got = height(b, top, pts_m, px)
    assert got["height_m"] == pytest.approx(7.5, rel=1e-6) and got["n_points"] == 9
    assert height(b + [200, 0], top, pts_m, px) is None
    # points on the object above its foot only (a facade whose foot has no 3D point)
    wall_w = np.array([[4.0 + dx, 25.0, z] for dx in (-0.2, 0, 0.2) for z in (2.0, 4.0, 6.0)])
    got = height(b, top, wall_w @ Rm.T / s, project(K, R, CENTRE, wall_w))
    assert got["height_m"] == pytest.approx(7.5, rel=1e-3) and got["n_points"] == 9
    assert got["distance_m"] == pytest.approx(math.hypot(4.0, 30.0), rel=1e-3)


def test_photo_model_reader_and_check_on_a_geo_registered_model(tmp_path):
    from sfm import colmap, read_photo_model
    from sfm.match import MatchConfig, run_match
    from sfm.reconstruct import ReconstructConfig, run_reconstruct
    from sfm.tracks import TrackConfig, run_tracks
    from tests.sfm.conftest import build_store

    store, gt = build_store(tmp_path / "m.duckdb", n_places=1, n_images=6, n_points=200)
    run_match(store, MatchConfig(), workers=1)
    run_tracks(store, TrackConfig())
    run_reconstruct(store, ReconstructConfig(), workers=1)
    model = read_photo_model(store, 1)
    assert model is not None and model["geo_scale"] > 0  # the mapper picks its own gauge
    assert len(model["points_xyz"]) == len(model["points_px"]) > 50
    # the scale and rotation into ENU are the true ones: camera centre differences come out in metres
    other = read_photo_model(store, 4)
    Rg = colmap.quat_to_matrix(model["geo_quat"])

    def centre(m):
        return -colmap.quat_to_matrix(m["cam_from_world"][:4]).T @ m["cam_from_world"][4:]

    d_enu = model["geo_scale"] * Rg @ (centre(model) - centre(other))
    assert np.allclose(d_enu, gt[1]["enu"] - gt[4]["enu"], atol=0.05 * np.linalg.norm(d_enu))
    # a point the photo sees and one 6 m straight above it (ENU up), projected by its camera
    q = model["cam_from_world"]
    R, t = colmap.quat_to_matrix(q[:4]), q[4:]
    up = colmap.quat_to_matrix(model["geo_quat"]).T @ [0, 0, 1.0]
    depth = (model["points_xyz"] @ R.T + t)[:, 2]
    k = int(np.argmin(depth))  # the nearest point: nothing in front of it near its pixel
    cam = colmap.camera_rays(model["camera_model"], model["camera_params"], model["points_px"][[k]])
    assert np.allclose(cam[0, :2], ((R @ model["points_xyz"][k] + t) / depth[k])[:2], atol=5e-3)
    top_m = model["points_xyz"][k] + 6.0 / model["geo_scale"] * up
    xc = R @ top_m + t
    f, cx, cy = model["camera_params"][:3]
    top_px = np.array([f * xc[0] / xc[2] + cx - 0.5, f * xc[1] / xc[2] + cy - 0.5])
    iso = {**model, "points_xyz": model["points_xyz"][[k]].repeat(3, 0), "points_px": model["points_px"][[k]].repeat(3, 0)}
    got = M.heights_from_photo_model(iso, [(model["points_px"][k], top_px)])[0]
    assert got["height_m"] == pytest.approx(6.0, rel=0.02)
    store.close()


def test_measure_cli_json_and_errors(camera, tmp_path):
    from placemine.cli import cli

    K, R = camera
    photo = tmp_path / "p.png"
    cv2.imwrite(str(photo), draw_lines(K, R, CENTRE, W, H))

    def fmt(seg):
        return ",".join(f"{v:.2f}" for v in np.ravel(seg))

    ground = np.array([[0, 5], [6, 5], [6, 15], [0, 15.0]])
    gpx = project(K, R, CENTRE, np.column_stack([ground, np.zeros(4)]))
    args = ["measure", str(photo), "--db", str(tmp_path / "none.duckdb"), "--json",
            "--ref", fmt(_segment(K, R, 15, 20, 18.0)) + "=18", "--target", fmt(_segment(K, R, 0, 20, 7.0))]
    for p, g in zip(gpx, ground, strict=True):
        args += ["--ground", f"{p[0]:.3f},{p[1]:.3f}={g[0]},{g[1]}"]
    args += ["--distance", fmt(project(K, R, CENTRE, np.array([[1, 6, 0], [4, 14, 0.0]])))]
    r = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    assert out["photo"] == str(photo) and out["reference"]["height_m"] == 18
    assert out["targets"][0]["height_m"] == pytest.approx(7.0, rel=0.03)
    assert out["targets"][0]["model_height_m"] is None  # no database, no model
    assert out["ground_distances"][0]["distance_m"] == pytest.approx(math.hypot(3, 8), rel=0.01)
    for bad, msg in [(["--ref", "1,2,3=4", "--target", "1,2,3,4"], "X1,Y1,X2,Y2=HEIGHT_M"),
                     (["--ref", "1,2,3,4=-1", "--target", "1,2,3,4"], "must be > 0"),
                     (["--distance", "1,2,3,4", "--ground", "1,2=3,4"], "four or more"),
                     (["--target", "1,2,3,4"], "--ref"),
                     (["--ref", fmt(_segment(K, R, 15, 20, 18.0)[::-1]) + "=18", "--target", "1,2,3,4"], "bottom first")]:
        r = CliRunner().invoke(cli, ["measure", str(photo), "--db", str(tmp_path / "none.duckdb"), *bad])
        assert r.exit_code != 0 and msg in r.output, (bad, r.output)
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((H, W), 100, np.uint8))
    r = CliRunner().invoke(cli, ["measure", str(blank), "--db", str(tmp_path / "none.duckdb"),
                                 "--ref", "1,2,3,4=5", "--target", "5,6,7,8"])
    assert r.exit_code != 0 and "no vertical vanishing point" in r.output
