"""The adapter's robust estimators (COLMAP's RANSAC through pycolmap): two-view geometry,
absolute pose and similarity transforms.

Part of the pycolmap adapter with :mod:`sfm.colmap` (the database, the mapper, models and
cameras), whose import of pycolmap (and its pixel convention, :data:`COLMAP_PX_OFFSET`) this
module uses: pycolmap is imported in one place.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sfm.colmap import COLMAP_PX_OFFSET, CameraSpec, make_camera, pycolmap, rigid_to_array

_CONFIG_MODEL = {
    "CALIBRATED": "E",
    "UNCALIBRATED": "F",
    "PLANAR": "H",
    "PANORAMIC": "H",
    "PLANAR_OR_PANORAMIC": "H",
}


def two_view_config_name(cfg) -> str:
    """The name of a two-view geometry configuration (CALIBRATED, DEGENERATE, ...)."""
    # 4.2 returns the configuration as a plain int; older releases as the enum.
    if hasattr(cfg, "name"):
        return cfg.name
    return pycolmap.TwoViewGeometryConfiguration(int(cfg)).name


@dataclass(frozen=True)
class Ransac:
    """The RANSAC options the adapter sets on COLMAP's estimators (they travel together; the
    caller's config holds their values: ``MatchConfig``'s ``max_error_px``, ``max_trials``,
    ``min_trials``, ``seed``).

    ``confidence`` and ``min_trials`` left None keep COLMAP's own (0.999 and 100 trials for
    two-view geometry); ``min_trials`` never exceeds ``max_trials``.
    """

    max_error_px: float
    max_trials: int
    seed: int
    confidence: float | None = None
    min_trials: int | None = None

    def set_on(self, ro) -> None:
        """Set these options on a ``pycolmap.RANSACOptions``."""
        ro.max_error = float(self.max_error_px)
        if self.confidence is not None:
            ro.confidence = float(self.confidence)
        ro.max_num_trials = int(self.max_trials)
        floor = ro.min_num_trials if self.min_trials is None else int(self.min_trials)
        ro.min_num_trials = min(floor, int(self.max_trials))
        ro.random_seed = int(self.seed)


def verify_two_view(points_a: np.ndarray, points_b: np.ndarray, matches: np.ndarray,
                    cams: tuple[CameraSpec, CameraSpec], min_inliers: int, ransac: Ransac) -> dict:
    """Geometric verification of putative matches with COLMAP's two-view estimator.

    COLMAP estimates F (7/8-point inside LO-RANSAC), E (5-point) when both cameras carry a
    focal prior, and H, and picks the configuration: CALIBRATED (E explains almost as many
    inliers as F), UNCALIBRATED (F), or PLANAR / PANORAMIC (H explains most of them).

    Parameters
    ----------
    points_a, points_b : (Na, 2), (Nb, 2) float
        Keypoint positions (placemine pixel convention).
    matches : (M, 2) integer
        Putative matches, rows into ``points_a`` and ``points_b``.
    cams : (CameraSpec, CameraSpec), the cameras of a and b
    min_inliers : int
        Fewest inliers of a configuration (COLMAP's ``min_num_inliers``).
    ransac : Ransac
        ``min_trials``: RANSAC's floor of trials before its stopping rule may end.

    Returns
    -------
    dict
        ``config`` (str), ``model`` ('E', 'F', 'H' or 'none'), ``inliers`` ((K, 2) uint32),
        ``geometry`` ((3, 3) float64 or None), ``cam_b_from_a`` ((7,) float64 or None),
        ``tri_angle_deg`` (float or None).
    """
    cam_a, cam_b = cams
    opts = pycolmap.TwoViewGeometryOptions()
    opts.min_num_inliers = int(min_inliers)
    opts.compute_relative_pose = True
    ransac.set_on(opts.ransac)
    m = np.ascontiguousarray(matches, dtype=np.uint32).reshape(-1, 2)
    tvg = pycolmap.estimate_two_view_geometry(
        make_camera(cam_a), np.asarray(points_a, np.float64)[:, :2] + COLMAP_PX_OFFSET,
        make_camera(cam_b), np.asarray(points_b, np.float64)[:, :2] + COLMAP_PX_OFFSET,
        m, opts)
    config = two_view_config_name(tvg.config)
    model = _CONFIG_MODEL.get(config, "none")
    inl = np.asarray(tvg.inlier_matches, dtype=np.uint32).reshape(-1, 2)
    if model == "none":
        inl = np.zeros((0, 2), np.uint32)
    geometry = {"E": tvg.E, "F": tvg.F, "H": tvg.H}.get(model)
    rel = None
    tri = None
    if model == "E":
        rel = rigid_to_array(tvg.cam2_from_cam1)
        tri = float(np.degrees(tvg.tri_angle))
    return {"config": config, "model": model, "inliers": inl,
            "geometry": None if geometry is None else np.asarray(geometry, np.float64),
            "cam_b_from_a": rel, "tri_angle_deg": tri}


def estimate_sim3_robust(src: np.ndarray, tgt: np.ndarray, max_error: float, seed: int) -> dict | None:
    """LO-RANSAC similarity ``tgt ~ scale * R @ src + t`` (Umeyama inside).

    Parameters
    ----------
    src, tgt : (M, 3) float64, M >= 3
    max_error : float
        Inlier threshold in ``tgt`` units.

    Returns
    -------
    dict or None
        ``scale`` float, ``rotation`` (3, 3), ``quat`` (4,) qw..qz, ``translation`` (3,),
        ``inliers`` (M,) bool.
    """
    opts = pycolmap.RANSACOptions()
    opts.max_error = float(max_error)
    opts.min_inlier_ratio = 0.2
    opts.random_seed = int(seed)
    res = pycolmap.estimate_sim3d_robust(np.asarray(src, np.float64), np.asarray(tgt, np.float64), opts)
    if res is None:
        return None
    sim = res["tgt_from_src"]
    x, y, z, w = np.asarray(sim.rotation.quat, np.float64)
    return {"scale": float(sim.scale), "rotation": np.asarray(sim.rotation.matrix(), np.float64),
            "quat": np.array([w, x, y, z]), "translation": np.asarray(sim.translation, np.float64),
            "inliers": np.asarray(res["inlier_mask"], bool)}


def estimate_absolute_pose(points2d: np.ndarray, points3d: np.ndarray, camera: CameraSpec,
                           max_error_px: float, seed: int) -> dict | None:
    """P3P / P4Pf LO-RANSAC + refinement of a query camera from 2D-3D matches.

    Parameters
    ----------
    points2d : (M, 2) float, placemine pixel convention
    points3d : (M, 3) float64, model frame
    camera : CameraSpec
        The photo's size and focal length; when its ``focal_px`` is None (or not a positive
        number) the focal length is estimated too.

    Returns
    -------
    dict or None
        ``cam_from_world`` (7,) qw..qz, tx..tz; ``n_inliers`` int; ``inliers`` (M,) bool;
        ``focal_px`` float.
    """
    focal_px = camera.focal_px
    known = focal_px is not None and np.isfinite(focal_px) and focal_px > 0
    cam = make_camera(CameraSpec(camera.width, camera.height, focal_px if known else None, model="SIMPLE_PINHOLE"))
    est = pycolmap.AbsolutePoseEstimationOptions()
    est.estimate_focal_length = not known
    est.ransac.max_error = float(max_error_px)
    est.ransac.random_seed = int(seed)
    ref = pycolmap.AbsolutePoseRefinementOptions()
    ref.refine_focal_length = not known
    res = pycolmap.estimate_and_refine_absolute_pose(
        np.asarray(points2d, np.float64)[:, :2] + COLMAP_PX_OFFSET, np.asarray(points3d, np.float64),
        cam, est, ref)
    if res is None:
        return None
    mask = np.asarray(res["inlier_mask"], bool)
    return {"cam_from_world": rigid_to_array(res["cam_from_world"]), "n_inliers": int(mask.sum()),
            "inliers": mask, "focal_px": float(cam.mean_focal_length())}


def screen_two_view(points_a: np.ndarray, points_b: np.ndarray, matches: np.ndarray,
                    ransac: Ransac, enough: int | None = None) -> int:
    """Most RANSAC inliers of a fundamental matrix or a homography over putative matches.

    The same LO-RANSAC estimators (7/8-point F, 4-point H) and options that
    :func:`verify_two_view` runs inside COLMAP's two-view estimator, without its E estimate
    (the 5-point solver, most of its cost) and model selection: an uncalibrated pair with
    fewer F and H inliers than ``min_inliers`` cannot verify. About 10x cheaper than
    :func:`verify_two_view` on a pair that fails.

    Parameters and the estimates are those of :func:`fundamental_or_homography` (``enough``:
    stop after F when it already has this many inliers).

    Returns
    -------
    int
        ``max(F inliers, H inliers)`` (0 when neither estimate succeeds).
    """
    return len(fundamental_or_homography(points_a, points_b, matches, ransac, enough)[1])


def fundamental_or_homography(points_a: np.ndarray, points_b: np.ndarray, matches: np.ndarray,
                              ransac: Ransac, enough: int | None = None) -> tuple[str, np.ndarray]:
    """The fundamental matrix or homography with most LO-RANSAC inliers, and those inliers.

    COLMAP's 7/8-point F and 4-point H estimators with its two-view RANSAC options: what
    :func:`verify_two_view` runs without the 5-point E estimate (most of its cost when both
    cameras have a focal prior) and the choice of configuration. Enough where only "do these
    photos see one scene, through which matches" is asked (a query against its shortlist,
    the screen of :func:`screen_two_view`), not a relative pose.

    Parameters
    ----------
    points_a, points_b : (Na, 2), (Nb, 2) float
        Keypoint positions (placemine pixel convention).
    matches : (M, 2) integer
        Putative matches, rows into ``points_a`` and ``points_b``.
    ransac : Ransac
        On COLMAP's two-view RANSAC defaults.
    enough : int, optional
        Keep F without trying H when F has this many inliers.

    Returns
    -------
    model : {'F', 'H', 'none'}
    inliers : (K, 2) int64
        The rows of ``matches`` consistent with it (empty for 'none').
    """
    m = np.asarray(matches, np.int64).reshape(-1, 2)
    if len(m) < 8:
        return "none", np.zeros((0, 2), np.int64)
    ro = pycolmap.TwoViewGeometryOptions().ransac  # COLMAP's two-view RANSAC defaults
    ransac.set_on(ro)
    pa = np.asarray(points_a, np.float64)[m[:, 0], :2] + COLMAP_PX_OFFSET
    pb = np.asarray(points_b, np.float64)[m[:, 1], :2] + COLMAP_PX_OFFSET
    best, mask = "none", None
    f = pycolmap.estimate_fundamental_matrix(pa, pb, ro)
    if f and f["num_inliers"] > 0:
        best, mask = "F", np.asarray(f["inlier_mask"], bool)
    if enough is None or best == "none" or int(mask.sum()) < enough:
        h = pycolmap.estimate_homography_matrix(pa, pb, ro)
        if h and h["num_inliers"] > (0 if mask is None else int(mask.sum())):
            best, mask = "H", np.asarray(h["inlier_mask"], bool)
    return best, (m[mask] if mask is not None else np.zeros((0, 2), np.int64))
