"""Fixtures for sfm: stores filled with synthetic correspondences (no pixels needed).

Each place is a pycolmap synthetic scene (:func:`tests.sfm.synthetic.synthesize_scene`); every 3D point
gets a random SIFT-like descriptor, each observation a noisy copy of it, so the real matching
stage (ratio test, mutual check, RANSAC) finds the true correspondences and nothing across
places. Camera centres are placed in a local ENU frame (metres) and written as GPS.
"""

from __future__ import annotations

import numpy as np
import pytest

from index.store import Store, encode_array

PLACE_REFS = [(48.8530, 2.3499, 35.0), (41.9022, 12.4539, 40.0), (35.0, 139.0, 10.0)]
METRES_PER_UNIT = 4.0


def _enu_from_model(place: int) -> tuple[float, np.ndarray, np.ndarray]:
    """A known similarity model -> ENU per place (scale, R, t)."""
    a = 0.4 + place
    r = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
    return METRES_PER_UNIT, r, np.array([5.0, -3.0, 2.0])


def build_store(path, n_places: int = 2, n_images: int = 8, n_points: int = 300, seed: int = 0,
                gps: bool = True, pixel_noise: float = 0.3, focal_prior: bool = True,
                width: int = 640, height: int = 480, focal_px: float = 600.0) -> tuple[Store, dict]:
    """A store with images, features and exhaustive candidate pairs of synthetic places.

    Returns the store and the ground truth: per image id, place, cam_from_world (model
    frame of its place), centre in ENU metres and (lat, lon, alt).
    """
    from sfm import colmap
    from tests.sfm.synthetic import synthesize_scene

    rng = np.random.default_rng(seed)
    store = Store(path)
    img_rows = {k: [] for k in ("image_id", "path", "root", "content_hash", "bytes", "width",
                                "height", "lat_deg", "lon_deg", "alt_m", "focal_px")}
    feats = {"image_id": [], "n_features": [], "keypoints": [], "descriptors": [],
             "extract_scale": [], "extractor": []}
    gt = {}
    iid = 0
    for p in range(n_places):
        sc = synthesize_scene(n_images, n_points, width, height, focal_px, seed=seed * 10 + p + 1)
        base_desc = rng.integers(0, 256, size=(len(sc["xyz"]), 128)).astype(np.int16)
        s, r, t = _enu_from_model(p)
        enu = s * sc["centres"] @ r.T + t
        lla = colmap.enu_to_geodetic(enu, PLACE_REFS[p])
        for k in range(n_images):
            iid += 1
            kp = sc["keypoints"][k].astype(np.float64)
            pid = sc["point_ids"][k]
            kp = kp + rng.normal(0, pixel_noise, kp.shape)
            rows = np.array([sc["point_index"].get(int(q), -1) for q in pid])
            desc = np.where(rows[:, None] >= 0, base_desc[np.maximum(rows, 0)],
                            rng.integers(0, 256, size=(len(rows), 128)))
            desc = np.clip(desc + rng.integers(-4, 5, size=desc.shape), 0, 255).astype(np.uint8)
            kp4 = np.concatenate([kp, np.full((len(kp), 1), 2.0), np.zeros((len(kp), 1))], 1).astype(np.float32)
            img_rows["image_id"].append(iid)
            img_rows["path"].append(f"place{p}/img{k:03d}.jpg")
            img_rows["root"].append(str(path) + "_photos")
            img_rows["content_hash"].append(f"h{iid}")
            img_rows["bytes"].append(0)
            img_rows["width"].append(width)
            img_rows["height"].append(height)
            img_rows["lat_deg"].append(float(lla[k, 0]) if gps else None)
            img_rows["lon_deg"].append(float(lla[k, 1]) if gps else None)
            img_rows["alt_m"].append(float(lla[k, 2]) if gps else None)
            img_rows["focal_px"].append(focal_px if focal_prior else None)
            feats["image_id"].append(iid)
            feats["n_features"].append(len(kp4))
            feats["keypoints"].append(encode_array(kp4, np.float32, (4,)))
            feats["descriptors"].append(encode_array(desc, np.uint8, (128,)))
            feats["extract_scale"].append(1.0)
            feats["extractor"].append("synthetic")
            gt[iid] = {"place": p, "cam_from_world": sc["cam_from_world"][k], "enu": enu[k],
                       "lla": lla[k], "point_ids": pid, "point_index": sc["point_index"], "xyz": sc["xyz"],
                       "keypoints": kp4}
    ids = np.arange(1, iid + 1)
    a, b = np.triu_indices(len(ids), 1)
    with store.transaction():
        store.insert_arrow("images", img_rows)
        store.insert_arrow("features", feats)
        store.insert_arrow("candidate_pairs", {
            "image_id_a": ids[a].astype(np.int32), "image_id_b": ids[b].astype(np.int32),
            "score": np.ones(len(a)), "rank": np.ones(len(a), np.int32), "source": ["exhaustive"] * len(a)})
    return store, gt


@pytest.fixture(scope="module")
def synth_store(tmp_path_factory):
    store, gt = build_store(tmp_path_factory.mktemp("sfm") / "sfm.duckdb")
    yield store, gt
    store.close()


@pytest.fixture
def synth_db_path(tmp_path):
    """A closed database file of two synthetic places (for CLI tests)."""
    path = tmp_path / "cli.duckdb"
    store, _ = build_store(path, n_images=6, n_points=200)
    store.close()
    return path
