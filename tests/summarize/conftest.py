"""A store with hand-made places: known viewpoints, models, tracks, GPS, times, cameras, tags.

No pixels and no pycolmap: the sfm tables are written directly, so the summarize stage is
tested against exactly known view clusters in a fraction of a second.
"""

from __future__ import annotations

import datetime as dt

import numpy as np
import pyarrow as pa
import pytest

from index.store import Store

PARIS = (48.8584, 2.2945)
ROME = (41.8902, 12.4922)


def _offset(lat, lon, rng, sigma_m, n):
    e, nn = rng.normal(0, sigma_m, (2, n))
    return (lat + np.degrees(nn / 6371008.8), lon + np.degrees(e / (6371008.8 * np.cos(np.radians(lat)))))


def build_summary_store(path, seed: int = 0) -> tuple[Store, dict]:
    """Place A (component 0): 30 photos in viewpoints of 15/10/5, 28 in a model, 2 outside it
    (tracks only). Place B (component 1): 6 photos, no model. Component 2: 2 photos (not a
    place). 4 GPS-only photos near B. Returns the store and the truth."""
    from sfm import schema as sfm_schema

    rng = np.random.default_rng(seed)
    store = Store(path)
    sfm_schema.ensure(store)
    n_a, n_b, n_c, n_gps = 30, 6, 2, 4
    n = n_a + n_b + n_c + n_gps
    ids = np.arange(1, n + 1)
    vp_a = np.repeat([0, 1, 2], [15, 10, 5])
    rng.shuffle(vp_a)
    comp = np.concatenate([np.zeros(n_a, int), np.ones(n_b, int), np.full(n_c, 2), np.full(n_gps, -1)])
    lat, lon = np.full(n, np.nan), np.full(n, np.nan)
    lat[:n_a], lon[:n_a] = _offset(*PARIS, rng, 15.0, n_a)
    lat[n_a:n_a + n_b], lon[n_a:n_a + n_b] = _offset(*ROME, rng, 15.0, n_b)
    lat[-n_gps:], lon[-n_gps:] = _offset(*ROME, rng, 15.0, n_gps)
    lat[3] = lon[3] = np.nan  # a place photo without GPS
    day0 = dt.datetime(2008, 5, 1, 12)
    taken = [day0 + dt.timedelta(days=int(i % 5), minutes=int(i)) for i in range(n_a)]
    taken += [day0 + dt.timedelta(minutes=int(i)) for i in range(n_b)]
    taken += [None] * (n_c + n_gps)
    make = ["Canon" if i % 2 else "Nikon" for i in range(n_a)] + ["Sony"] * n_b + [None] * (n_c + n_gps)
    model = ["EOS" if i % 2 else "D70" for i in range(n_a)] + ["A7"] * n_b + [None] * (n_c + n_gps)
    store.insert_arrow("images", {
        "image_id": pa.array(ids.astype(np.int32)), "path": [f"p/{i:03d}.jpg" for i in ids],
        "root": [str(path) + "_photos"] * n, "content_hash": [f"h{i}" for i in ids],
        "bytes": pa.array(np.zeros(n, np.int64)), "width": pa.array(np.full(n, 640, np.int32)),
        "height": pa.array(np.full(n, 480, np.int32)),
        "lat_deg": pa.array(lat, from_pandas=True), "lon_deg": pa.array(lon, from_pandas=True),
        "taken_at": pa.array(taken, pa.timestamp("us")), "make": make, "model": model})
    # visibility: each viewpoint of A sees its own 300 points (each photo 50 % of them) and
    # 20 points shared with the next viewpoint; B sees 200 points
    obs_img, obs_pt, trk_img, trk_id = [], [], [], []
    for k in range(n_a):
        v = vp_a[k]
        own = v * 1000 + np.flatnonzero(rng.random(300) < 0.5)
        shared = 5000 + v * 100 + np.flatnonzero(rng.random(20) < 0.3)
        pts = np.concatenate([own, shared])
        if k < 28:
            obs_img.append(np.full(len(pts), ids[k]))
            obs_pt.append(pts)
        else:  # outside the model: its tracks are tracks of those very points
            trk_img.append(np.full(len(pts), ids[k]))
            trk_id.append(pts)
    for k in range(n_a, n_a + n_b):
        pts = 20000 + np.flatnonzero(rng.random(200) < 0.5)
        trk_img.append(np.full(len(pts), ids[k]))
        trk_id.append(pts)
    obs_img, obs_pt = np.concatenate(obs_img), np.concatenate(obs_pt)
    # tracks of the registered photos too (every 3D point came from a track of the same id)
    t_img = np.concatenate([obs_img] + trk_img)
    t_id = np.concatenate([obs_pt] + trk_id)
    u_pts = np.unique(obs_pt)
    with store.transaction():
        store.insert_arrow("components", {
            "component_id": pa.array([0, 1, 2], pa.int32()), "n_images": pa.array([n_a, n_b, n_c], pa.int32()),
            "n_edges": pa.array([100, 10, 1], pa.int32()), "is_place": [True, True, False],
            "status": ["done", "done", "skipped"], "n_models": pa.array([1, 0, 0], pa.int32()),
            "graph_component_id": pa.array([0, 1, 2], pa.int32())})
        in_comp = comp >= 0
        store.insert_arrow("image_components", {"image_id": pa.array(ids[in_comp].astype(np.int32)),
                                                "component_id": pa.array(comp[in_comp].astype(np.int32))})
        store.insert_arrow("tracks", {"track_id": pa.array(t_id.astype(np.int32)),
                                      "image_id": pa.array(t_img.astype(np.int32)),
                                      "feature_idx": pa.array(np.arange(len(t_id), dtype=np.int32))})
        store.insert_arrow("reconstructions", {
            "reconstruction_id": pa.array([1], pa.int32()), "component_id": pa.array([0], pa.int32()),
            "mapper": ["incremental"], "n_images": pa.array([28], pa.int32()),
            "n_points3d": pa.array([len(u_pts)], pa.int32()), "n_observations": pa.array([len(obs_pt)], pa.int32())})
        store.insert_arrow("points3d", {
            "reconstruction_id": pa.array(np.ones(len(u_pts), np.int32)), "point3d_id": pa.array(u_pts.astype(np.int64)),
            "x": np.zeros(len(u_pts)), "y": np.zeros(len(u_pts)), "z": np.zeros(len(u_pts)),
            "r": pa.array(np.zeros(len(u_pts), np.uint8)), "g": pa.array(np.zeros(len(u_pts), np.uint8)),
            "b": pa.array(np.zeros(len(u_pts), np.uint8)), "error_px": np.zeros(len(u_pts)),
            "track_id": pa.array(u_pts.astype(np.int32)), "n_obs": pa.array(np.ones(len(u_pts), np.int32))})
        store.insert_arrow("observations", {
            "reconstruction_id": pa.array(np.ones(len(obs_pt), np.int32)),
            "point3d_id": pa.array(obs_pt.astype(np.int64)), "image_id": pa.array(obs_img.astype(np.int32)),
            "feature_idx": pa.array(np.arange(len(obs_pt), dtype=np.int32))})
        reg = ids[:28]
        glat, glon = _offset(*PARIS, rng, 15.0, 28)
        z = np.zeros(28)
        store.insert_arrow("image_poses", {
            "reconstruction_id": pa.array(np.ones(28, np.int32)), "image_id": pa.array(reg.astype(np.int32)),
            "qw": np.ones(28), "qx": z, "qy": z, "qz": z, "tx": rng.normal(size=28), "ty": z, "tz": z,
            "cx": z, "cy": z, "cz": z, "n_points3d": pa.array(np.full(28, 100, np.int32)),
            "lat_deg": glat, "lon_deg": glon, "alt_m": z})
        # tags: A "eiffel" on most photos, B "colosseum", generic tags everywhere
        tag_img, tag = [], []
        for k in range(n):
            if k < n_a and k % 4 != 0:
                tag_img.append(ids[k])
                tag.append("eiffel")
            if n_a <= k < n_a + n_b and k % 3 != 0:
                tag_img.append(ids[k])
                tag.append("colosseum")
            if k >= n - n_gps:
                tag_img.append(ids[k])
                tag.append("forum")
            tag_img.append(ids[k])
            tag.append("travel")
        store.insert_arrow("image_tags", {"image_id": pa.array(np.array(tag_img, np.int32)), "tag": tag,
                                          "source": ["csv"] * len(tag)})
    truth = {"ids": ids, "vp_a": vp_a, "comp": comp}
    return store, truth


@pytest.fixture
def summary_store(tmp_path):
    store, truth = build_summary_store(tmp_path / "sum.duckdb")
    yield store, truth
    store.close()


@pytest.fixture
def make_summary_store():
    """Build further stores like ``summary_store`` (closed by the test)."""
    return build_summary_store
