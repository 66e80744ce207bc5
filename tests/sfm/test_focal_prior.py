"""reconstruct --focal-prior: EXIF, else the vanishing points' focal length; recorded per camera."""

from __future__ import annotations

import numpy as np
import pytest

from sfm.camera_priors import focal_priors
from sfm.reconstruct import ReconstructConfig, run_reconstruct


def test_focal_priors_choose_exif_then_vanishing():
    ex = np.array([500.0, np.nan, np.nan, 0.0])
    vp = np.array([450.0, 610.0, np.nan, np.nan])
    f, src = focal_priors("auto", ex, vp)
    assert np.allclose(f[:2], [500, 610]) and np.isnan(f[2:]).all()
    assert src.tolist() == ["exif", "vanishing", "none", "none"]
    f, src = focal_priors("exif", ex, vp)
    assert np.allclose(f[:1], [500]) and np.isnan(f[1:]).all() and src.tolist() == ["exif", "none", "none", "none"]
    f, src = focal_priors("none", ex, vp)
    assert np.isnan(f).all() and set(src) == {"none"}
    with pytest.raises(ValueError, match="focal_prior"):
        ReconstructConfig(focal_prior="vp")


def test_vanishing_focal_becomes_the_prior_where_exif_has_none(tmp_path):
    from sfm import schema
    from sfm.match import MatchConfig, run_match
    from sfm.tracks import TrackConfig, run_tracks
    from sfm.vanishing import VanishingResult
    from sfm.vanishing_stage import _result_rows
    from tests.sfm.conftest import build_store

    store, _ = build_store(tmp_path / "p.duckdb", n_places=1, n_images=6, n_points=200, focal_prior=False,
                           focal_px=600.0)
    schema.ensure(store)
    ids = [int(i) for i, in store.con.execute("SELECT image_id FROM images ORDER BY image_id").fetchall()]
    # the vanishing points of four photos gave a focal length (the truth, 3 % off), two none
    res = [VanishingResult(focal_px=618.0 if k < 4 else None) for k in range(len(ids))]
    store.insert_arrow("vanishing_points", _result_rows(ids, res, [None] * len(ids), None))
    run_match(store, MatchConfig(), workers=1)
    run_tracks(store, TrackConfig())
    counts = run_reconstruct(store, ReconstructConfig(camera_sharing="per-image"), workers=1)
    assert counts["focal_priors"] == {"exif": 0, "vanishing": 4, "none": 2}
    rows = store.con.execute("SELECT image_id, focal_prior, has_prior_focal FROM cameras ORDER BY image_id").fetchall()
    assert len(rows) == 6
    assert {i: (p, h) for i, p, h in rows} == {i: (("vanishing", True) if k < 4 else ("none", False))
                                              for k, i in enumerate(ids)}
    # exif: today's behaviour, no prior for any of them
    counts = run_reconstruct(store, ReconstructConfig(camera_sharing="per-image", focal_prior="exif"),
                             workers=1, redo=True)
    assert counts["focal_priors"] == {"exif": 0, "vanishing": 0, "none": 6}
    assert {p for p, in store.con.execute("SELECT focal_prior FROM cameras").fetchall()} == {"none"}
    store.close()


def test_gravity_prior_aligns_the_global_model(tmp_path):
    """With the vertical as a gravity prior, the global mapper's model has gravity along +y
    (COLMAP's convention); without it the model's frame is arbitrary."""
    from sfm import colmap
    from sfm.inputs import read_image_table, read_keypoints
    from sfm.match import MatchConfig, camera_specs, run_match
    from sfm.reconstruct import Component, _component_pairs, reconstruct_component
    from sfm.tracks import TrackConfig, run_tracks
    from tests.sfm.conftest import build_store

    store, gt = build_store(tmp_path / "g.duckdb", n_places=1, n_images=8, n_points=300)
    run_match(store, MatchConfig(), workers=1)
    run_tracks(store, TrackConfig())
    cfg = ReconstructConfig(mapper="global")
    ids = np.array(sorted(gt))
    specs, kps = camera_specs(read_image_table(store)), read_keypoints(store, ids.tolist())
    pairs = _component_pairs(store, ids, cfg)
    down_world = np.array([0.3, -0.2, -1.0]) / np.linalg.norm([0.3, -0.2, -1.0])
    down = [colmap.quat_to_matrix(gt[int(i)]["cam_from_world"][:4]) @ down_world for i in ids]
    args = ([f"i{i}" for i in ids], [specs[int(i)] for i in ids], [kps[int(i)] for i in ids], pairs)
    for gravity, aligned in ((down, True), (None, False)):
        m = reconstruct_component(Component(*args, gravity=gravity), cfg)[0]
        assert len(m["image_pos"]) == 8
        world_down = np.array([colmap.quat_to_matrix(q[:4]).T @ down[p]
                               for q, p in zip(m["cam_from_world"], m["image_pos"], strict=True)])
        assert np.allclose(world_down, world_down[0], atol=0.02)  # one down for every camera
        assert np.allclose(world_down[0], [0, 1, 0], atol=0.02) == aligned
    store.close()
