"""sfm's readers (what placemine shows of the sfm tables) over a few rows written by hand."""

from __future__ import annotations

import numpy as np
import pytest

from index.store import Store, encode_array
from sfm import readers as R
from sfm.schema import ensure


@pytest.fixture
def store(tmp_path):
    s = Store(tmp_path / "r.duckdb")
    ensure(s)
    c = s.con
    for a, b, n, v in ((1, 2, 40, True), (1, 3, 9, False), (2, 3, 25, True), (3, 4, 30, True)):
        c.execute("INSERT INTO matches (image_id_a, image_id_b, n_putative, n_inliers, verified, model, config) "
                  "VALUES (?, ?, ?, ?, ?, 'E', 'CALIBRATED')", [a, b, n + 5, n, v])
    c.execute("INSERT INTO components (component_id, n_images, n_edges, is_place, status) VALUES "
              "(0, 3, 2, true, 'done'), (1, 1, 0, false, 'skipped')")
    c.execute("INSERT INTO image_components (image_id, component_id) VALUES (1, 0), (2, 0), (3, 0), (4, 1)")
    rot = encode_array(np.array([1.0, 0, 0, 0]), np.float64)
    tra = encode_array(np.array([1.0, 2.0, 3.0]), np.float64)
    c.execute("INSERT INTO reconstructions (reconstruction_id, component_id, mapper, n_images, n_points3d, "
              "n_observations, geo_scale, geo_rotation, geo_translation) VALUES "
              "(7, 0, 'incremental', 2, 2, 4, 2.0, ?, ?), (8, 0, 'incremental', 1, 0, 0, NULL, NULL, NULL)",
              [rot, tra])
    for rid, iid, lat in ((7, 1, 48.1), (7, 2, None), (8, 3, 48.3)):
        c.execute("INSERT INTO image_poses (reconstruction_id, image_id, qw, qx, qy, qz, tx, ty, tz, cx, cy, cz, "
                  "n_points3d, lat_deg, lon_deg, alt_m) VALUES (?, ?, 1, 0, 0, 0, 0.5, 0, 0, 0, 0, 0, 5, ?, 2.0, 30.0)",
                  [rid, iid, lat])
        c.execute("INSERT INTO cameras (reconstruction_id, image_id, model, width, height, focal_px, cx_px, cy_px, "
                  "params, has_prior_focal) VALUES (?, ?, 'SIMPLE_RADIAL', 640, 480, 500.0, 320.0, 240.0, ?, true)",
                  [rid, iid, encode_array(np.array([500.0, 320, 240, 0]), np.float64)])
    c.execute("INSERT INTO points3d (reconstruction_id, point3d_id, x, y, z, r, g, b, error_px, track_id, n_obs) "
              "VALUES (7, 11, 1, 2, 3, 255, 0, 0, 0.5, 0, 2), (7, 10, 4, 5, 6, 0, 255, 0, 1.5, 1, 3)")
    c.execute("INSERT INTO unregistered (image_id, reason) VALUES (4, 'small component')")
    c.execute("INSERT INTO tracks (track_id, image_id, feature_idx) VALUES (0, 1, 5), (0, 2, 6), (0, 3, 7), "
              "(1, 1, 8), (1, 2, 9)")
    yield s
    s.close()


def test_counts_and_match_readers(store):
    assert R.count_matches(store) == 4 and R.count_matches(store, verified_only=True) == 3
    assert R.count_tracks(store) == 2 and sorted(R.read_track_lengths(store).tolist()) == [2, 3]
    assert R.count_registered_images(store) == 3
    v = R.read_match_verdicts(store)
    assert v["verified"].dtype == bool and v["verified"].tolist() == [True, False, True, True]
    assert v["n_inliers"].tolist() == [40, 9, 25, 30]
    p = R.read_verified_pairs(store, [1, 2, 3])
    assert list(zip(p["image_id_a"].tolist(), p["image_id_b"].tolist(), p["n_inliers"].tolist(), strict=True)) == [
        (1, 2, 40), (2, 3, 25)]
    assert len(R.read_verified_pairs(store)["image_id_a"]) == 3


def test_model_readers(store):
    assert [c["component_id"] for c in R.read_component_table(store)] == [0, 1]
    assert R.read_component_table(store, places_only=True)[0]["status"] == "done"
    models = R.read_reconstructions(store)
    assert [m["reconstruction_id"] for m in models] == [7, 8]   # largest first
    assert models[0]["geo_rotation"].tolist() == [1.0, 0, 0, 0] and models[0]["geo_translation"].shape == (3,)
    assert models[1]["geo_rotation"] is None
    assert R.registered_per_component(store) == {0: 3}
    pts = R.read_points3d(store, 7)
    assert pts["point3d_id"].tolist() == [10, 11] and pts["xyz"][0].tolist() == [4, 5, 6]
    assert pts["rgb"].dtype == np.uint8 and pts["rgb"][0].tolist() == [0, 255, 0]
    assert len(R.read_points3d(store, 8)["xyz"]) == 0
    cams = R.read_model_cameras(store, 7)
    assert cams["image_id"].tolist() == [1, 2] and cams["cam_from_world"].shape == (2, 7)
    assert cams["focal_px"].tolist() == [500.0, 500.0]
    reg = R.read_registrations(store, [1, 3, 4])
    assert list(zip(reg["image_id"].tolist(), reg["reconstruction_id"].tolist(), strict=True)) == [(1, 7), (3, 8)]
    assert R.read_unregistered(store) == {4: "small component"} and R.read_unregistered(store, [1]) == {}
    g = R.read_pose_geopositions(store)
    assert list(zip(g["reconstruction_id"].tolist(), g["image_id"].tolist(), strict=True)) == [(7, 1), (8, 3)]


def test_a_read_only_database_without_sfm_tables_reads_empty(tmp_path):
    Store(tmp_path / "e.duckdb").close()
    with Store(tmp_path / "e.duckdb", read_only=True) as s:
        assert R.count_matches(s) == 0 and R.count_tracks(s) == 0 and R.read_reconstructions(s) == []
        assert len(R.read_match_verdicts(s)["verified"]) == 0 and R.read_component_table(s) == []
        assert R.read_points3d(s)["xyz"].shape == (0, 3) and R.read_model_cameras(s, 1)["cam_from_world"].shape == (0, 7)
