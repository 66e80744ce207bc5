"""The pycolmap anchor counts verified two-view pairs, not every two-view row (issue 15)."""

import sys
from pathlib import Path

import numpy as np
import pycolmap

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

from colmap_reference import count_pairs  # noqa: E402


def _geometry(config, n_inliers: int):
    g = pycolmap.TwoViewGeometry()
    g.config = config
    g.inlier_matches = np.tile(np.arange(n_inliers, dtype=np.uint32)[:, None], (1, 2))
    return g


def test_only_verified_configurations_with_inliers_count(tmp_path):
    path = tmp_path / "database.db"
    db = pycolmap.Database.open(str(path))
    cam = db.write_camera(pycolmap.Camera.create_from_model_name(0, "SIMPLE_RADIAL", 100.0, 64, 48))
    ids = [db.write_image(pycolmap.Image(name=f"{i}.jpg", camera_id=cam)) for i in range(5)]
    c = pycolmap.TwoViewGeometryConfiguration
    # what match_exhaustive leaves: a row for every pair it tried, failed verifications included
    rows = {(0, 1): (c.CALIBRATED, 30), (0, 2): (c.DEGENERATE, 0), (0, 3): (c.UNDEFINED, 0),
            (1, 2): (c.PLANAR, 20), (2, 3): (c.WATERMARK, 16), (3, 4): (c.UNCALIBRATED, 15),
            (1, 4): (c.DEGENERATE, 0)}
    for (a, b), (cfg, n) in rows.items():
        db.write_two_view_geometry(ids[a], ids[b], _geometry(cfg, n))
    assert db.num_verified_image_pairs() == len(rows)  # COLMAP's own count: every row
    db.close()
    got = count_pairs(path)
    assert got["images"] == 5 and got["pairs"] == 10 and got["two_view_rows"] == 7
    assert got["verified_pairs"] == 3  # CALIBRATED, PLANAR, UNCALIBRATED; not WATERMARK, not failed rows
    assert got["configs"] == {"CALIBRATED": 1, "PLANAR": 1, "UNCALIBRATED": 1, "WATERMARK": 1}
