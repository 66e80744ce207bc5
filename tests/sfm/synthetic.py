"""Synthetic scenes without pixels for the sfm tests (pycolmap's dataset synthesizer).

Test scaffolding, not product code: it lives with the tests, so :mod:`sfm.colmap` holds only
what placemine itself calls.
"""

from __future__ import annotations

import numpy as np
import pycolmap

from sfm.colmap import COLMAP_PX_OFFSET


def _rigid_to_array(rig) -> np.ndarray:
    """(7,) float64 qw, qx, qy, qz, tx, ty, tz of a pycolmap Rigid3d (quat is xyzw there)."""
    x, y, z, w = np.asarray(rig.rotation.quat, dtype=np.float64)
    return np.array([w, x, y, z, *np.asarray(rig.translation, dtype=np.float64)])


def synthesize_scene(n_images: int = 8, n_points: int = 400, width: int = 640, height: int = 480,
                     focal_px: float = 600.0, n_noise_points: int = 20, seed: int = 0) -> dict:
    """Correspondences of a synthetic scene: cameras around random 3D points.

    Returns
    -------
    dict
        ``keypoints`` list of (N_i, 2) float32 (placemine convention); ``point_ids`` list of
        (N_i,) int64 (-1: no 3D point); ``cam_from_world`` (R, 7) qw..qz, tx..tz;
        ``centres`` (R, 3); ``xyz`` (P, 3); ``point_index`` dict point id -> row of ``xyz``.
    """
    pycolmap.set_random_seed(int(seed))
    opts = pycolmap.SyntheticDatasetOptions()
    opts.num_rigs = int(n_images)
    opts.num_cameras_per_rig = 1
    opts.num_frames_per_rig = 1
    opts.num_points3D = int(n_points)
    opts.camera_width = int(width)
    opts.camera_height = int(height)
    opts.camera_model_id = pycolmap.CameraModelId.SIMPLE_PINHOLE
    opts.camera_params = [float(focal_px), width / 2.0, height / 2.0]
    opts.num_points2D_without_point3D = int(n_noise_points)
    rec = pycolmap.synthesize_dataset(opts)
    kps, pids, poses, centres = [], [], [], []
    for iid in sorted(rec.images):
        im = rec.images[iid]
        kps.append(np.array([p.xy for p in im.points2D], np.float32).reshape(-1, 2) - COLMAP_PX_OFFSET)
        pids.append(np.array([p.point3D_id if p.has_point3D() else -1 for p in im.points2D], np.int64))
        poses.append(_rigid_to_array(im.cam_from_world()))
        centres.append(np.asarray(im.projection_center(), np.float64))
    ids = sorted(rec.points3D)
    return {"keypoints": kps, "point_ids": pids, "cam_from_world": np.asarray(poses),
            "centres": np.asarray(centres), "xyz": np.array([rec.points3D[i].xyz for i in ids]).reshape(-1, 3),
            "point_index": {int(i): k for k, i in enumerate(ids)}}
