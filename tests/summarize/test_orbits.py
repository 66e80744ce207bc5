"""Orbits and panoramas (issue 34, part 5): the detection core on known cameras, the stage over
a stored model, the readers and `placemine orbits`."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pytest
from click.testing import CliRunner

from summarize.orbits import OrbitsConfig, capture_groups, scene_depths


def _look(c, target):
    fwd = (target - c) / np.linalg.norm(target - c)
    right = np.cross(fwd, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    return np.stack([right, np.cross(fwd, right), fwd])


def world(seed: int = 0):
    """A facade (plane y = 0) seen by an orbit of 8 cameras around (0, 0, 3), a panorama of 6
    turning at (8, -20, 1.6) and 12 free photos from two viewpoints; members shuffled.

    Returns R (N, 3, 3), t (N, 3), centres (N, 3), truth labels (N,) ('orbit', 'panorama',
    'free'), the true order within each group, points (P, 3) and observations (rows)."""
    rng = np.random.default_rng(seed)
    cams, truth, order = [], [], []
    P = np.array([0.0, 0.0, 3.0])
    for k, az in enumerate(np.radians(np.linspace(-40, 40, 8))):
        c = P + 12 * np.array([np.sin(az), -np.cos(az), 0]) + [0, 0, -1.4]
        cams.append((c, _look(c, P + rng.normal(0, 0.1, 3))))
        truth.append("orbit")
        order.append(k)
    spot = np.array([8.0, -20.0, 1.6])
    for k, hd in enumerate(np.radians(np.linspace(-30, 30, 6))):
        c = spot + rng.normal(0, 0.03, 3)
        cams.append((c, _look(c, c + [np.sin(hd), np.cos(hd), 0.05])))
        truth.append("panorama")
        order.append(k)
    for vp, tgt in (((-10, -25, 1.6), (-4, 0, 4)), ((12, -18, 1.6), (10, 0, 3))):
        for _ in range(6):
            c = np.array(vp) + rng.normal(0, 1.2, 3) * [1, 1, 0.1]
            cams.append((c, _look(c, np.array(tgt) + rng.normal(0, 0.8, 3))))
            truth.append("free")
            order.append(-1)
    perm = rng.permutation(len(cams))
    C = np.array([cams[i][0] for i in perm])
    R = np.array([cams[i][1] for i in perm])
    t = -np.einsum("kab,kb->ka", R, C)
    xyz = np.column_stack([rng.uniform(-25, 25, 4000), np.zeros(4000), rng.uniform(0, 12, 4000)])
    oi, op = [], []
    for r in range(len(C)):
        X = xyz @ R[r].T + t[r]
        u, v = 500 * X[:, 0] / X[:, 2] + 320, 500 * X[:, 1] / X[:, 2] + 240
        keep = np.flatnonzero((X[:, 2] > 0) & (u >= 0) & (u < 640) & (v >= 0) & (v < 480))
        keep = keep[rng.random(len(keep)) < 0.5]
        oi.append(np.full(len(keep), r))
        op.append(keep)
    return (R, t, C, np.array(truth)[perm], np.array(order)[perm], xyz, np.concatenate(oi),
            np.concatenate(op))


def test_finds_the_orbit_and_the_panorama_in_order_and_nothing_else():
    R, t, C, truth, order, xyz, oi, op = world()
    depth = scene_depths(R, t, oi, op, xyz)
    assert np.all(np.isfinite(depth)) and 5 < np.median(depth) < 40
    groups = capture_groups(C, R[:, 2, :], R[:, 1, :], depth, points=xyz)
    assert sorted(g["kind"] for g in groups) == ["orbit", "panorama"]
    for g in groups:
        rows = g["rows"]
        assert set(truth[rows]) == {g["kind"]}  # no free photo, no member of the other group
        assert len(rows) == (truth == g["kind"]).sum()  # all of it
        o = order[rows]
        assert list(o) in (sorted(o), sorted(o, reverse=True))  # along the arc / the turn
        assert np.all(np.diff(g["angle_deg"]) > 0) and g["angle_deg"][0] == 0
    orbit = next(g for g in groups if g["kind"] == "orbit")
    assert np.linalg.norm(orbit["point"] - [0, 0, 3]) < 0.5 and abs(orbit["radius"] - 12) < 1.0
    assert 75 < orbit["span_deg"] < 85
    pano = next(g for g in groups if g["kind"] == "panorama")
    assert np.linalg.norm(pano["point"] - [8, -20, 1.6]) < 0.1 and 55 < pano["span_deg"] < 65


def test_free_photos_of_one_viewpoint_are_no_group():
    R, t, C, truth, order, xyz, oi, op = world()
    free = np.flatnonzero(truth == "free")
    keep = np.isin(oi, free)
    remap = np.full(len(C), -1)
    remap[free] = np.arange(len(free))
    depth = scene_depths(R[free], t[free], remap[oi[keep]], op[keep], xyz)
    assert capture_groups(C[free], R[free, 2, :], R[free, 1, :], depth, points=xyz) == []


def test_a_gap_splits_an_orbit_and_short_arcs_are_dropped():
    R, t, C, truth, order, xyz, oi, op = world()
    depth = scene_depths(R, t, oi, op, xyz)
    # without the orbit's middle photos the arc has a 34-degree gap: two arcs of 23 degrees
    drop = (truth == "orbit") & np.isin(order, [3, 4])
    keep = ~drop
    groups = capture_groups(C[keep], R[keep, 2, :], R[keep, 1, :], depth[keep], OrbitsConfig(min_photos=3), xyz)
    assert [g["kind"] for g in groups] == ["panorama"]
    groups = capture_groups(C[keep], R[keep, 2, :], R[keep, 1, :], depth[keep],
                            OrbitsConfig(min_photos=3, max_gap_deg=40, gap_factor=4), xyz)
    assert sorted(g["kind"] for g in groups) == ["orbit", "panorama"]


def test_config_names_the_bad_option():
    with pytest.raises(ValueError, match="max_gap_deg"):
        OrbitsConfig(max_gap_deg=0)


def write_model(store, R, t, C, xyz, oi, op):
    """One model (reconstruction 1, component 0) of these cameras and points, photos 1..N."""
    from index.store import encode_array
    from sfm import schema

    schema.ensure(store)
    n = len(C)
    ids = np.arange(1, n + 1)
    q = np.array([_quat(r) for r in R])
    z = np.zeros(n)
    with store.transaction():
        store.insert_arrow("images", {
            "image_id": ids.astype(np.int32), "path": [f"p/{i:03d}.jpg" for i in ids], "root": ["/nowhere"] * n,
            "content_hash": [f"h{i}" for i in ids], "bytes": np.zeros(n, np.int64),
            "width": np.full(n, 640, np.int32), "height": np.full(n, 480, np.int32)})
        store.insert_arrow("reconstructions", {
            "reconstruction_id": pa.array([1], pa.int32()), "component_id": pa.array([0], pa.int32()),
            "mapper": ["incremental"], "n_images": pa.array([n], pa.int32()),
            "n_points3d": pa.array([len(xyz)], pa.int32()), "n_observations": pa.array([len(oi)], pa.int32())})
        store.insert_arrow("cameras", {
            "reconstruction_id": np.ones(n, np.int32), "image_id": ids.astype(np.int32), "model": ["PINHOLE"] * n,
            "width": np.full(n, 640, np.int32), "height": np.full(n, 480, np.int32), "focal_px": np.full(n, 500.0),
            "cx_px": np.full(n, 320.0), "cy_px": np.full(n, 240.0),
            "params": [encode_array(np.array([500, 500, 320, 240.0]), np.float64)] * n, "has_prior_focal": np.zeros(n, bool)})
        store.insert_arrow("image_poses", {
            "reconstruction_id": np.ones(n, np.int32), "image_id": ids.astype(np.int32),
            **{k: q[:, i] for i, k in enumerate(("qw", "qx", "qy", "qz"))},
            **{k: t[:, i] for i, k in enumerate(("tx", "ty", "tz"))},
            **{k: C[:, i] for i, k in enumerate(("cx", "cy", "cz"))},
            "n_points3d": np.full(n, 100, np.int32), "lat_deg": z, "lon_deg": z, "alt_m": z})
        store.insert_arrow("points3d", {
            "reconstruction_id": np.ones(len(xyz), np.int32), "point3d_id": np.arange(len(xyz), dtype=np.int64),
            "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2], "r": np.zeros(len(xyz), np.uint8),
            "g": np.zeros(len(xyz), np.uint8), "b": np.zeros(len(xyz), np.uint8), "error_px": np.zeros(len(xyz)),
            "track_id": np.arange(len(xyz), dtype=np.int32), "n_obs": np.ones(len(xyz), np.int32)})
        store.insert_arrow("observations", {
            "reconstruction_id": np.ones(len(oi), np.int32), "point3d_id": op.astype(np.int64),
            "image_id": (oi + 1).astype(np.int32), "feature_idx": np.arange(len(oi), dtype=np.int32)})
    return ids


def _quat(R):
    """qw, qx, qy, qz of a rotation matrix (w > 0)."""
    from scipy.spatial.transform import Rotation

    x, y, zz, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, zz]) * (1 if w >= 0 else -1)


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    from index.store import Store
    from summarize.orbits import run_orbits

    path = tmp_path_factory.mktemp("orbits") / "o.duckdb"
    R, t, C, truth, order, xyz, oi, op = world()
    with Store(path) as store:
        write_model(store, R, t, C, xyz, oi, op)
        counts = run_orbits(store)
        again = run_orbits(store)  # a rerun replaces, never duplicates
    return str(path), truth, order, counts, again


def test_stage_stores_groups_and_readers_return_them(db):
    from index.store import Store
    from summarize.readers import read_capture_groups, read_photo_capture_groups

    path, truth, order, counts, again = db
    assert counts["orbits"] == 1 and counts["panoramas"] == 1 and counts["photos"] == 14
    assert {k: again[k] for k in ("orbits", "panoramas", "photos")} == {"orbits": 1, "panoramas": 1, "photos": 14}
    with Store(path, read_only=True) as store:
        groups = read_capture_groups(store)
        assert [g["kind"] for g in groups] == ["orbit", "panorama"] and all(g["component_id"] == 0 for g in groups)
        for g in groups:
            rows = np.array(g["image_ids"]) - 1
            assert set(truth[rows]) == {g["kind"]} and g["n_photos"] == len(rows)
            assert list(order[rows]) in (sorted(order[rows]), sorted(order[rows], reverse=True))
        assert read_capture_groups(store, "panorama")[0]["radius"] is None
        first = groups[0]["image_ids"][0]
        assert read_photo_capture_groups(store, first) == [
            {"group_id": groups[0]["group_id"], "kind": "orbit", "position": 0, "n_photos": 8}]
        free = int(np.flatnonzero(truth == "free")[0]) + 1
        assert read_photo_capture_groups(store, free) == []


def test_orbits_command_json_contract(db):
    from placemine.cli import cli

    path, truth, order, _, _ = db
    r = CliRunner().invoke(cli, ["orbits", "--db", path, "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    assert [g["kind"] for g in out] == ["orbit", "panorama"]
    for g in out:
        assert {"kind", "place", "photos"} <= set(g) and g["place"] == 0
        assert all(p.startswith("p/") for p in g["photos"])
    r = CliRunner().invoke(cli, ["orbits", "--db", path])
    assert r.exit_code == 0 and r.output.count("\n") == 2 and "orbit" in r.output


def test_orbits_command_before_the_stage(tmp_path):
    from index.store import Store
    from placemine.cli import cli

    R, t, C, _, _, xyz, oi, op = world()
    with Store(tmp_path / "n.duckdb") as store:
        write_model(store, R, t, C, xyz, oi, op)
    r = CliRunner().invoke(cli, ["orbits", "--db", str(tmp_path / "n.duckdb"), "--json"])
    assert r.exit_code == 0 and json.loads(r.output) == []
    r = CliRunner().invoke(cli, ["orbits", "--db", str(tmp_path / "n.duckdb")])
    assert r.exit_code == 0 and "searched for yet" in r.output
    with Store(tmp_path / "n.duckdb") as store:  # a model with no group: searched, none found
        store.con.execute("DELETE FROM image_poses WHERE image_id > 3")
        from summarize.orbits import run_orbits

        assert run_orbits(store)["photos"] == 0
    r = CliRunner().invoke(cli, ["orbits", "--db", str(tmp_path / "n.duckdb")])
    assert r.exit_code == 0 and "no orbits or panoramas in the 1 model(s)" in r.output
