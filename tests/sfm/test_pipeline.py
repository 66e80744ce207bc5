"""match -> tracks -> reconstruct on synthetic correspondences; export, geo, localization."""

import numpy as np
import pytest

from sfm import colmap
from sfm.colmap import CameraSpec
from sfm.export import export_colmap, export_ply, load_model
from sfm.localize import localize
from sfm.match import MatchConfig, read_matches, run_match
from sfm.readers import read_camera_geopositions, stats
from sfm.reconstruct import ReconstructConfig, run_reconstruct
from sfm.tracks import run_tracks, track_length_histogram


@pytest.fixture(scope="module")
def done_store(synth_store):
    store, gt = synth_store
    run_match(store, MatchConfig(), workers=1)
    run_tracks(store)
    run_reconstruct(store, ReconstructConfig())
    return store, gt


def test_tracks_and_graph_read_in_chunks_give_the_same_tables(done_store, tmp_path):
    """Memory follows the chunk: one pair per chunk gives the same tracks and components."""
    import shutil

    from index.store import Store
    from sfm.tracks import TrackConfig

    store, _ = done_store
    cols = {"tracks": "track_id, image_id, feature_idx", "image_components": "image_id, component_id",
            "components": "component_id, n_images, n_edges, is_place"}
    before = {t: store.con.execute(f"SELECT {c} FROM {t} ORDER BY ALL").fetchall() for t, c in cols.items()}
    store.con.execute("CHECKPOINT")
    shutil.copy(store.path, tmp_path / "copy.duckdb")
    with Store(tmp_path / "copy.duckdb") as s:
        c = run_tracks(s, TrackConfig(chunk_pairs=1))
        assert c["matches_dropped"] == 0 and c["matches_used"] > 0
        run_reconstruct(s, ReconstructConfig(chunk_pairs=1), redo=True)
        for t, cl in cols.items():
            assert s.con.execute(f"SELECT {cl} FROM {t} ORDER BY ALL").fetchall() == before[t], t
        assert s.count("image_poses") == store.count("image_poses")


def _rot_err_deg(ra, rb):
    c = (np.trace(ra.T @ rb) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1, 1))))


def test_matches_are_verified_within_places_only(done_store):
    store, gt = done_store
    m = read_matches(store, verified_only=False, with_inliers=False)
    same = np.array([gt[a]["place"] == gt[b]["place"] for a, b in zip(m["image_id_a"], m["image_id_b"], strict=True)])
    assert m["verified"][same].all()
    assert not m["verified"][~same].any()
    # a focal prior is known, so the essential matrix is chosen
    assert set(m["model"][m["verified"]]) == {"E"}
    v = read_matches(store)
    a, b, inl = v["image_id_a"][0], v["image_id_b"][0], v["inliers"][0]
    pa, pb = gt[a]["point_ids"][inl[:, 0]], gt[b]["point_ids"][inl[:, 1]]
    assert (pa == pb).mean() > 0.99


def test_two_places_two_components_two_models(done_store):
    store, gt = done_store
    comps = store.con.execute("SELECT n_images, is_place, status FROM components ORDER BY component_id").fetchall()
    assert comps == [(8, True, "done"), (8, True, "done")]
    rec = store.con.execute("SELECT reconstruction_id, component_id, n_images FROM reconstructions "
                            "ORDER BY reconstruction_id").fetchall()
    assert [r[2] for r in rec] == [8, 8]
    assert {r[1] for r in rec} == {0, 1}
    # every model holds photos of one place
    for rid, _c, _n in rec:
        ids = [r[0] for r in store.con.execute("SELECT image_id FROM image_poses WHERE reconstruction_id = ?",
                                               [rid]).fetchall()]
        assert len({gt[i]["place"] for i in ids}) == 1
    st = stats(store)
    assert st["reconstructions"] == 2 and st["registered_images"] == 16 and st["places"] == 2
    assert track_length_histogram(store) == {8: 600}
    assert st["mean_reproj_error_px"] < 1.0
    # the stored statistic is the mean of the stored points' errors, each within COLMAP's filter
    for rid, mean_px, pts_px, worst_px in store.con.execute(
            "SELECT r.reconstruction_id, r.mean_reproj_error_px, avg(p.error_px), max(p.error_px) "
            "FROM reconstructions r JOIN points3d p USING (reconstruction_id) GROUP BY ALL").fetchall():
        assert abs(mean_px - pts_px) < 1e-6 and worst_px <= 4.0, rid
    # a photo has one pose at most
    assert store.con.execute("SELECT count(*) FROM (SELECT image_id FROM image_poses GROUP BY image_id "
                             "HAVING count(*) > 1)").fetchall()[0][0] == 0


def test_rotation_error_below_one_degree(done_store):
    store, gt = done_store
    for rid in (1, 2):
        rows = store.con.execute("SELECT image_id, qw, qx, qy, qz, cx, cy, cz FROM image_poses "
                                 "WHERE reconstruction_id = ? ORDER BY image_id", [rid]).fetchall()
        ids = [r[0] for r in rows]
        centres = np.array([r[5:8] for r in rows])
        gt_c = np.array([-colmap.quat_to_matrix(gt[i]["cam_from_world"][:4]).T @ gt[i]["cam_from_world"][4:]
                         for i in ids])
        s, r_align, t = colmap.sim3_from_points(centres, gt_c)
        assert np.abs(s * centres @ r_align.T + t - gt_c).max() < 0.05 * np.ptp(gt_c, axis=0).max()
        for row, i in zip(rows, ids, strict=True):
            r_est = colmap.quat_to_matrix(np.array(row[1:5])) @ r_align.T
            r_gt = colmap.quat_to_matrix(gt[i]["cam_from_world"][:4])
            assert _rot_err_deg(r_est, r_gt) <= 1.0


def test_georegistration_recovers_gps(done_store):
    store, gt = done_store
    geo = read_camera_geopositions(store)
    assert len(geo["image_id"]) == 16
    for i, lat, lon, alt in zip(geo["image_id"], geo["lat_deg"], geo["lon_deg"], geo["alt_m"], strict=True):
        ref = gt[int(i)]["lla"]
        enu = colmap.geodetic_to_enu(np.array([lat]), np.array([lon]), np.array([alt]), tuple(ref))
        assert np.linalg.norm(enu) < 3.0  # metres


def test_export_round_trip(done_store, tmp_path):
    store, gt = done_store
    dirs = export_colmap(store, tmp_path / "models")
    assert len(dirs) == 2
    rec = colmap.read_model(dirs[0])
    names = {im.name for im in rec.images.values()}
    paths = {r[0] for r in store.con.execute(
        "SELECT i.path FROM images i JOIN image_poses p USING (image_id) WHERE p.reconstruction_id = 1").fetchall()}
    assert names == paths
    assert rec.num_points3D() == store.con.execute(
        "SELECT count(*) FROM points3d WHERE reconstruction_id = 1").fetchall()[0][0]
    # the stored model reprojects as well as it did when it was mapped
    stored_err = store.con.execute("SELECT mean_reproj_error_px FROM reconstructions WHERE reconstruction_id = 1"
                                   ).fetchall()[0][0]
    assert abs(rec.compute_mean_reprojection_error() - stored_err) < 1e-3
    assert load_model(store, 1).num_reg_images() == 8
    n = export_ply(store, tmp_path / "pts.ply")
    assert n == 600
    assert (tmp_path / "pts.ply").read_bytes().startswith(b"ply\nformat binary_little_endian")


def test_localize_a_registered_view(done_store):
    store, gt = done_store
    from sfm.inputs import read_features

    kp, desc = read_features(store, [3])[3]
    res = localize(store, (kp, desc), CameraSpec(640, 480, 600.0), candidate_image_ids=[1, 2, 4, 5])
    assert res is not None and res.n_inliers >= 100
    stored = store.con.execute("SELECT reconstruction_id, cx, cy, cz FROM image_poses WHERE image_id = 3"
                               ).fetchall()[0]
    assert res.reconstruction_id == stored[0]
    assert np.linalg.norm(res.centre - np.array(stored[1:])) < 0.05
    assert res.lat_deg is not None and abs(res.lat_deg - gt[3]["lla"][0]) < 1e-4
    # descriptors of another place localize nowhere
    kp9, desc9 = read_features(store, [9])[9]
    assert localize(store, (kp9, desc9), CameraSpec(640, 480, 600.0), candidate_image_ids=[1, 2]) is None


def test_match_is_resumable_and_reconstruct_skips_done(done_store):
    store, _ = done_store
    again = run_match(store, MatchConfig(), workers=1)
    assert again["pairs"] == 0 and again["skipped"] == 120
    r = run_reconstruct(store, ReconstructConfig())
    assert r["skipped_done"] == 2 and r["models"] == 0
    assert store.count("reconstructions") == 2


def _street(n_images=8, n_points=600, step_m=1.0, seed=0, f=600.0, w=640, h=480):
    """Correspondences of a walk along a street: the camera moves along its viewing axis."""
    rng = np.random.default_rng(seed)
    side = rng.choice([-1.0, 1.0], n_points)  # facades at x = +-4 m
    xyz = np.stack([side * 4 + rng.normal(0, 0.2, n_points), rng.uniform(-1.5, 3, n_points),
                    rng.uniform(3, 30, n_points)], axis=1)
    kps, ids, centres = [], [], []
    for k in range(n_images):
        c = np.array([rng.normal(0, 0.1), rng.normal(0, 0.1), k * step_m])  # a hand-held walk
        p = xyz - c
        uv = f * p[:, :2] / p[:, 2:3] + [w / 2, h / 2]
        vis = (p[:, 2] > 0.5) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
        idx = np.nonzero(vis)[0]
        kps.append((uv[idx] + rng.normal(0, 0.3, (len(idx), 2)) - 0.5).astype(np.float32))
        ids.append(idx)
        centres.append(c)
    pairs = []
    for i in range(n_images):
        for j in range(i + 1, n_images):
            _, ia, ib = np.intersect1d(ids[i], ids[j], return_indices=True)
            pairs.append((i, j, np.stack([ia, ib], 1).astype(np.uint32), "CALIBRATED", "E", None))
    return kps, pairs, np.array(centres)


def test_forward_walk_needs_relaxed_initialisation(capfd):
    from sfm.colmap import CameraSpec
    from sfm.reconstruct import Component, reconstruct_component

    kps, pairs, gt = _street()
    names = [f"s{i}.jpg" for i in range(len(kps))]
    cams = [CameraSpec(640, 480, 600.0)] * len(kps)
    strict = reconstruct_component(Component(names, cams, kps, pairs), ReconstructConfig(relax_init=False),
                                   num_threads=1)
    # COLMAP's forward-motion check rejects every initial pair (its own relaxation does not lift it)
    assert sum(len(m["image_pos"]) for m in strict) < len(names)
    models = reconstruct_component(Component(names, cams, kps, pairs), ReconstructConfig(), num_threads=1)
    assert len(models) == 1 and sorted(models[0]["image_pos"].tolist()) == list(range(len(names)))
    c = models[0]["centres"]
    s, r, t = colmap.sim3_from_points(c, gt[models[0]["image_pos"]])
    assert np.abs(s * c @ r.T + t - gt[models[0]["image_pos"]]).max() < 0.05  # metres, 7 m walk
    # neither the mapper nor the final bundle adjustment wrote log lines
    out, err = capfd.readouterr()
    assert "bundle_adjustment" not in out + err and "Elapsed time" not in out + err
    assert "Failed to create" not in out + err


def test_models_below_min_size_are_dropped():
    import os
    import tempfile

    from sfm.colmap import CameraSpec

    kps, pairs, _ = _street(n_images=4)
    with tempfile.TemporaryDirectory() as tmp:
        db = os.path.join(tmp, "database.db")
        colmap.write_database(db, [f"s{i}.jpg" for i in range(4)], [CameraSpec(640, 480, 600.0)] * 4, kps,
                              pairs)
        opts = colmap.MapperOptions("incremental", {
            "num_threads": 1, "mapper": {"init_max_forward_motion": 1.0, "init_min_tri_angle": 8.0}})
        assert [r.num_reg_images() for r in colmap.run_mapper(db, tmp, opts.merged({"min_model_size": 3}))] == [4]
        assert colmap.run_mapper(db, tmp, opts.merged({"min_model_size": 5}), out_name="big") == []


def test_mapper_options_checked_against_pycolmap_classes():
    from sfm.reconstruct import RELAXED_INIT, ReconstructConfig, mapper_options

    opts = colmap.MapperOptions("incremental", {"min_model_size": 3, "mapper": {"init_min_tri_angle": 8}})
    assert opts.options == {"min_model_size": 3, "mapper": {"init_min_tri_angle": 8.0}}
    po = opts.to_pycolmap()
    assert po.min_model_size == 3 and po.mapper.init_min_tri_angle == 8.0 and not po.extract_colors
    assert po.mapper.init_min_num_inliers == 100  # untouched options keep COLMAP's defaults
    relaxed = opts.merged(RELAXED_INIT).to_pycolmap()
    assert relaxed.mapper.init_min_tri_angle == 8.0 and relaxed.triangulation.min_angle == 0.75
    assert relaxed.min_model_size == 3  # merged, not replaced
    with pytest.raises(ValueError, match="unknown pycolmap option IncrementalPipelineOptions.mapper.init_min_tri"):
        colmap.MapperOptions("incremental", {"mapper": {"init_min_tri": 8.0}})
    with pytest.raises(ValueError, match="min_model_size must be int"):
        colmap.MapperOptions("incremental", {"min_model_size": 2.5})
    with pytest.raises(ValueError, match="extract_colors must be bool"):
        colmap.MapperOptions("incremental", {"extract_colors": 1})
    with pytest.raises(ValueError, match="unknown mapper"):
        colmap.MapperOptions("hierarchical")
    # the incremental mapper's options are not the global mapper's: no silent drop
    with pytest.raises(ValueError, match="GlobalPipelineOptions.mapper.init_min_num_inliers"):
        colmap.MapperOptions("global", {"mapper": {"init_min_num_inliers": 50}})
    g = mapper_options(ReconstructConfig(mapper="global", min_component_images=4), num_threads=1)
    assert g.to_pycolmap().min_model_size == 4 and "mapper" not in g.options
    i = mapper_options(ReconstructConfig(init_min_num_inliers=42), num_threads=1).to_pycolmap()
    assert i.mapper.init_min_num_inliers == 42


def test_auto_camera_sharing_groups_photos_without_make_and_model_by_folder():
    from sfm.camera_priors import camera_groups, photo_folders

    n = 6
    w, h = np.full(n, 1024), np.full(n, 768)
    focal = np.array([1035.4, 1035.4, 1035.4, 1035.4, 800.0, np.nan])
    make = np.array(["", "", "", "Canon", "", ""], object)
    model = np.array(["", "", "", "EOS", "", ""], object)
    folder = photo_folders(np.array(["/r"] * n, object),
                           np.array(["street/01.jpg", "street/02.jpg", "other/01.jpg", "street/03.jpg",
                                     "street/04.jpg", "street/05.jpg"], object))
    cams = {"width": w, "height": h, "focal_px": focal, "make": make, "model": model}
    g = camera_groups("auto", cams, folder)
    assert g[0] == g[1]                       # one folder, one focal, no make or model: one camera
    assert len(set(g[1:])) == 5               # another folder, a named camera, another focal, no focal
    # without folders (or per-image) every such photo keeps its own camera, as before
    assert len(set(camera_groups("auto", cams))) == n
    assert camera_groups("per-image", cams, folder) == list(range(n))
    assert len(set(camera_groups("single", cams, folder))) == 1


def test_reconstruct_default_workers_run_places_in_parallel(done_store, tmp_path, monkeypatch):
    """Unset workers means all cores: two places get two processes (one thread each), and the
    same models as one process."""
    import shutil

    import sfm.reconstruct as rec
    from index.store import Store

    store, _ = done_store
    store.con.execute("CHECKPOINT")
    shutil.copy(store.path, tmp_path / "copy.duckdb")
    seen = []
    real = rec.run_chunked

    def spy(*a, **kw):
        seen.append(a[3].workers)
        return real(*a, **kw)

    monkeypatch.setattr(rec, "run_chunked", spy)
    monkeypatch.setattr(rec, "default_workers", lambda: 4)
    with Store(tmp_path / "copy.duckdb") as s:
        r = run_reconstruct(s, ReconstructConfig(), redo=True)
        assert seen == [2]  # min(cores, places)
        assert r["models"] == 2
        q = "SELECT count(*) FROM image_poses"
        assert s.con.execute(q).fetchall() == store.con.execute(q).fetchall()


def test_a_match_stream_hands_back_duckdbs_blocks_and_reads_every_pair(done_store, monkeypatch):
    from sfm import match as match_mod
    from sfm.match import iter_matches

    store, _ = done_store
    whole = read_matches(store)
    released = []
    monkeypatch.setattr(store, "release_cache", lambda: released.append(1))
    chunks = list(iter_matches(store, chunk_pairs=3))
    n = len(whole["image_id_a"])
    assert sum(len(c["image_id_a"]) for c in chunks) == n
    np.testing.assert_array_equal(np.concatenate([c["n_inliers"] for c in chunks]), whole["n_inliers"])
    # every RELEASE_EVERY_CHUNKS chunks, and after the last
    n_chunks = len(chunks) + (n % 3 == 0)  # a full last chunk is followed by an empty read
    assert len(released) >= n_chunks // match_mod.RELEASE_EVERY_CHUNKS >= 1
