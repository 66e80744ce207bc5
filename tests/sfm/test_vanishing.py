"""Vanishing points and calibration from one photo's lines (sfm.vanishing)."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from sfm.vanishing import VanishingConfig, analyse_image, analyse_segments
from sfm.vanishing_stage import read_vanishing, run_vanishing
from tests.sfm.lines import camera_rotation, draw_lines, project

W, H = 800, 600
CENTRE = np.array([0.0, -5.0, 1.6])


def _camera(f, yaw, pitch, roll):
    K = np.array([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1.0]])
    return K, camera_rotation(yaw, pitch, roll)


def _angle_deg(a, b):
    return math.degrees(math.acos(min(1.0, abs(float(np.dot(a, b))) / np.linalg.norm(a) / np.linalg.norm(b))))


@pytest.mark.parametrize("f, yaw, pitch, roll", [(700.0, 20, 10, 5), (520.0, -12, 15, -8), (640.0, 25, 20, 15)])
def test_rotated_camera_gives_its_focal_up_and_horizon(f, yaw, pitch, roll):
    K, R = _camera(f, yaw, pitch, roll)
    res = analyse_image(draw_lines(K, R, CENTRE, W, H), 1.0, W, H)
    assert res.focal_px is not None and abs(res.focal_px / f - 1) < 0.03
    up_true = R @ [0, 0, 1.0]
    assert res.up_camera is not None and _angle_deg(res.up_camera, up_true) < 1.0
    assert float(np.dot(res.up_camera, up_true)) > 0  # up, not down
    # the rotation's columns are the scene's axes: z is up
    assert res.rotation is not None and _angle_deg(res.rotation[:, 2], up_true) < 1.0
    # the horizon: the images of two far points at eye height lie on it (within 0.5 % of the width)
    far = project(K, R, CENTRE, np.array([[-1e5 * math.sin(math.radians(yaw)) + 1e5, 1e5, 1.6],
                                          [1e5 * math.sin(math.radians(yaw)), 1e5, 1.6]]))
    a, b, c = res.horizon
    assert math.hypot(a, b) == pytest.approx(1.0)
    assert np.all(np.abs(far @ [a, b] + c) < 0.005 * W)
    # the vertical vanishing point is one of the points, labelled axis 2, where K R e_z projects
    v = K @ up_true
    vert = res.vanishing_points[res.axis == 2]
    assert len(vert) == 1
    x, y, w, n = vert[0]
    assert w == 1 and n >= 8
    assert math.hypot(x - v[0] / v[2], y - v[1] / v[2]) < 0.02 * math.hypot(v[0] / v[2] - W / 2, v[1] / v[2] - H / 2)


def test_wrong_geometry_is_caught_by_the_checks():
    # the same photo analysed as if it were another size: a different principal point moves
    # every direction, so the estimates must move too (the test above is not vacuous)
    K, R = _camera(700.0, 20, 10, 5)
    img = draw_lines(K, R, CENTRE, W, H)
    res = analyse_image(img, 1.0, W + 400, H + 300)
    up_true = R @ [0, 0, 1.0]
    assert res.up_camera is None or res.focal_px is None or abs(res.focal_px / 700 - 1) > 0.03 \
        or _angle_deg(res.up_camera, up_true) > 1.0


def test_frontal_level_view_reports_no_focal():
    # a facade seen square on and level: its horizontal and vertical points are at infinity,
    # the lines say nothing about the focal length
    K, R = _camera(700.0, 0, 0, 0)
    res = analyse_image(draw_lines(K, R, CENTRE, W, H), 1.0, W, H)
    assert res.focal_px is None
    # but the vertical does not depend on it there
    assert res.up_camera is not None and _angle_deg(res.up_camera, [0, -1, 0]) < 1.0


def test_photo_without_lines_reports_nothing():
    rng = np.random.default_rng(0)
    smooth = cv2.GaussianBlur(rng.normal(128, 40, (H, W)).astype(np.float32), (0, 0), 25)
    res = analyse_image(np.clip(smooth, 0, 255).astype(np.uint8), 1.0, W, H)
    assert len(res.vanishing_points) == 0
    assert res.focal_px is None and res.up_camera is None and res.horizon is None and res.rotation is None
    assert res.confidence == 0.0
    empty = analyse_segments(np.zeros((0, 4)), W, H)
    assert empty.n_segments == 0 and len(empty.vanishing_points) == 0


def test_config_checks_name_the_option():
    with pytest.raises(ValueError, match="inlier_deg"):
        VanishingConfig(inlier_deg=0.0)
    with pytest.raises(ValueError, match="min_support"):
        VanishingConfig(min_support=1)


@pytest.fixture(scope="module")
def line_photos(tmp_path_factory):
    root = tmp_path_factory.mktemp("lines")
    K, R = _camera(700.0, 20, 10, 5)
    cv2.imwrite(str(root / "rotated.png"), draw_lines(K, R, CENTRE, W, H))
    cv2.imwrite(str(root / "blank.png"), np.full((H, W), 120, np.uint8))
    return root, K, R


def test_stage_stores_reads_and_resumes(line_photos, tmp_path):
    from index.ingest import run_ingest
    from index.store import Store

    root, K, R = line_photos
    with Store(tmp_path / "db.duckdb") as store:
        run_ingest(store, str(root), workers=1)
        counts = run_vanishing(store, VanishingConfig(), workers=1)
        assert counts["photos"] == 2 and counts["with_focal"] == 1 and counts["errors"] == 0
        got = read_vanishing(store)
        assert len(got["image_id"]) == 2
        f = got["focal_px"][np.isfinite(got["focal_px"])]
        assert len(f) == 1 and abs(f[0] / 700 - 1) < 0.03
        k = int(np.nonzero(np.isfinite(got["focal_px"]))[0][0])
        assert _angle_deg(got["up_camera"][k], R @ [0, 0, 1.0]) < 1.0
        assert got["points"][k].shape[1] == 5 and got["rotation"][k].shape == (3, 3)
        blank = 1 - k
        assert len(got["points"][blank]) == 0 and np.isnan(got["focal_px"][blank])
        # a rerun has nothing to do; a photo gone from disk is an error row, not a failure
        assert run_vanishing(store, VanishingConfig(), workers=1)["photos"] == 0
        (root / "blank.png").rename(tmp_path / "gone.png")
        try:
            counts = run_vanishing(store, VanishingConfig(), workers=1, redo=True)
        finally:
            (tmp_path / "gone.png").rename(root / "blank.png")
        assert counts["photos"] == 1 and counts["errors"] == 1
        assert store.count("vanishing_errors") == 1


def test_cli_json_contract(line_photos, tmp_path):
    from placemine.cli import cli

    root, K, R = line_photos
    r = CliRunner().invoke(cli, ["vanishing", str(root / "rotated.png"), "--db", str(tmp_path / "none.duckdb"),
                                 "--json"], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    assert out["photo"] == str(root / "rotated.png")
    assert {"vanishing_points", "horizon", "focal_px", "up_camera", "confidence"} <= set(out)
    assert all(len(v) == 4 and isinstance(v[3], int) for v in out["vanishing_points"])
    assert abs(out["focal_px"] / 700 - 1) < 0.03
    assert len(out["horizon"]) == 3 and 0 < out["confidence"] <= 1
    up = np.array(out["up_camera"])
    assert abs(np.linalg.norm(up) - 1) < 1e-9 and _angle_deg(up, R @ [0, 0, 1.0]) < 1.0
    assert out["source"] == "computed" and not (tmp_path / "none.duckdb").exists()
    r = CliRunner().invoke(cli, ["vanishing", str(root / "blank.png"), "--db", str(tmp_path / "none.duckdb"),
                                 "--json"], catch_exceptions=False)
    out = json.loads(r.output)
    assert r.exit_code == 0 and out["vanishing_points"] == [] and out["focal_px"] is None
    assert out["up_camera"] is None and out["horizon"] is None and out["confidence"] == 0
    # a stored photo is answered from the database
    db = str(tmp_path / "db.duckdb")
    assert CliRunner().invoke(cli, ["ingest", str(root), "--db", db, "--workers", "1"]).exit_code == 0
    assert CliRunner().invoke(cli, ["vanishing-points", "--db", db, "--workers", "1"]).exit_code == 0
    r = CliRunner().invoke(cli, ["vanishing", str(root / "rotated.png"), "--db", db, "--json"])
    out = json.loads(r.output)
    assert out["source"] == "stored" and abs(out["focal_px"] / 700 - 1) < 0.03
    r = CliRunner().invoke(cli, ["vanishing", str(tmp_path / "missing.jpg"), "--db", db])
    assert r.exit_code != 0 and "no such photo" in r.output


def test_an_older_database_gets_the_tables(tmp_path):
    from index.store import Store
    from sfm import schema

    with Store(tmp_path / "old.duckdb") as store:
        store.ensure_schema("sfm", schema.SFM_MIGRATIONS[:4])  # a database from before v5
        assert not store.has_table("vanishing_points")
    with Store(tmp_path / "old.duckdb") as store:
        assert len(read_vanishing(store)["image_id"]) == 0  # the reader upgrades it
        assert store.has_table("vanishing_points") and store.has_table("vanishing_errors")
        cols = [r[0] for r in store.con.execute("DESCRIBE cameras").fetchall()]
        assert "focal_prior" in cols
