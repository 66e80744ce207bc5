"""The model post-processing of sfm.colmap: COLMAP's filters after the final bundle adjustment,
and each photo in one model."""

from __future__ import annotations

import numpy as np
import pycolmap

from sfm import colmap


def _model(n_images: int = 8, seed: int = 3) -> pycolmap.Reconstruction:
    pycolmap.set_random_seed(seed)
    opts = pycolmap.SyntheticDatasetOptions()
    opts.num_rigs = n_images
    opts.num_cameras_per_rig = 1
    opts.num_frames_per_rig = 1
    opts.num_points3D = 300
    opts.camera_width, opts.camera_height = 640, 480
    opts.camera_model_id = pycolmap.CameraModelId.SIMPLE_RADIAL
    opts.camera_params = [600.0, 320.0, 240.0, 0.0]
    opts.num_points2D_without_point3D = 0
    return pycolmap.synthesize_dataset(opts)


def _reg(rec) -> list[int]:
    return sorted(int(i) for i in rec.reg_image_ids())


def test_a_bogus_camera_is_deregistered_and_the_error_stays_finite():
    # The mixed collection's reconstruction 2 stored mean_reproj_error_px = 5.6e152: one photo's
    # camera came out of the mapper with focal 1.3e8 px and k = -1.5e8 and the final bundle
    # adjustment was stored as it came out. Here a camera of a clean model gets such values.
    rec = _model()
    bad = sorted(rec.images)[2]
    cam = rec.cameras[rec.images[bad].camera_id]
    cam.params = np.array([1.3e8, 320.0, 240.0, -1.5e8])
    rec.update_point_3d_errors()
    assert rec.cameras[rec.images[bad].camera_id].has_bogus_params(0.1, 10.0, 1.0)
    assert not np.isfinite(rec.compute_mean_reprojection_error()) or rec.compute_mean_reprojection_error() > 100
    models = colmap.finish_models([rec], pycolmap.IncrementalPipelineOptions({"min_model_size": 3}))
    assert len(models) == 1
    m = models[0]
    assert bad not in _reg(m) and len(_reg(m)) == 7
    err = m.compute_mean_reprojection_error()
    assert np.isfinite(err) and err < 4.0
    assert max(p.error for p in m.points3D.values()) <= 4.0
    for i in m.reg_image_ids():
        assert not m.cameras[m.images[i].camera_id].has_bogus_params(0.1, 10.0, 1.0)
    arr = colmap.reconstruction_arrays(m, {i: i - 1 for i in m.images})
    assert arr["mean_reproj_error_px"] < 4.0 and np.all(arr["error_px"] <= 4.0)


def test_clean_model_is_kept_whole():
    rec = _model()
    models = colmap.finish_models([rec], pycolmap.IncrementalPipelineOptions({"min_model_size": 3}))
    assert [len(_reg(m)) for m in models] == [8]
    assert models[0].compute_mean_reprojection_error() < 0.5


def test_a_photo_stays_in_one_model_only():
    big, small = _model(8, seed=1), _model(8, seed=1)
    # the smaller model shares photos 1..3 with the bigger one and has 4 of its own
    for i in sorted(small.images)[:4]:
        pycolmap.ObservationManager(small).deregister_frame(small.images[i].frame_id)
    for i in sorted(big.images)[5:]:
        pycolmap.ObservationManager(big).deregister_frame(big.images[i].frame_id)
    assert _reg(big) == [1, 2, 3, 4, 5] and _reg(small) == [5, 6, 7, 8]
    models = colmap.finish_models([small, big], pycolmap.IncrementalPipelineOptions({"min_model_size": 2}))
    assert [_reg(m) for m in models] == [[1, 2, 3, 4, 5], [6, 7, 8]]
    for m in models:  # no observation of a de-registered photo is left behind
        seen = {el.image_id for p in m.points3D.values() for el in p.track.elements}
        assert seen <= set(_reg(m))
    # below min_model_size after the shared photos leave: the model is dropped
    models = colmap.finish_models([_model(8, seed=1), _model(8, seed=1)],
                                  pycolmap.IncrementalPipelineOptions({"min_model_size": 2}))
    assert [_reg(m) for m in models] == [list(range(1, 9))]


def test_a_model_without_points_is_no_model():
    # Three webcams (fixed spots: no parallax) gave "1 models of 3 places, 6 photos
    # registered, 0 3D points": the mapper registered their photos by rotation and the
    # filters removed every point (each seen under too small an angle).
    rec = _model()
    for pid in list(rec.points3D):
        rec.delete_point3D(pid)
    assert rec.num_reg_images() == 8 and rec.num_points3D() == 0
    models = colmap.finish_models([rec], pycolmap.IncrementalPipelineOptions({"min_model_size": 3}))
    assert models == []
    # the same photos with their points are a model
    assert len(colmap.finish_models([_model()], pycolmap.IncrementalPipelineOptions({"min_model_size": 3}))) == 1


def test_vocab_tree_rankings_rank_a_photo_with_its_copy_first(tmp_path):
    from sfm.colmap_retrieval import vocab_tree_rankings

    rng = np.random.default_rng(0)
    feats = {}
    for place in range(3):
        d = rng.integers(0, 120, (300, 128)).astype(np.uint8)
        kp = rng.uniform(0, 300, (300, 4)).astype(np.float32)
        feats[2 * place + 1] = (kp, d)
        feats[2 * place + 2] = (kp + 1.0, d)  # the same place seen again
    rankings, info = vocab_tree_rankings(feats, {i: (320, 320) for i in feats}, tmp_path, (64, 2, 1, 1))
    assert sorted(rankings) == sorted(feats)
    twin = {1: 2, 2: 1, 3: 4, 4: 3, 5: 6, 6: 5}
    # pycolmap lists the query itself among its images (num_images counts it)
    assert all([j for j in rankings[i] if j != i][0] == twin[i] for i in feats), rankings
    assert info["descriptors"] == 1800 and info["pairing_options"]["num_images"] == 6
