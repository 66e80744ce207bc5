"""Pose of a query photo in a stored reconstruction (used by `placemine query`).

The query's SIFT features are matched (ratio test + mutual check) against the features of
candidate photos (from retrieval); every match to a feature that observes a 3D point gives a
2D-3D correspondence. The model with most correspondences is tried first: P3P (or P4Pf when
the focal length is unknown) inside LO-RANSAC, then refinement.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from index.store import Store
from sfm import colmap, colmap_estimators, schema
from sfm.colmap import CameraSpec
from sfm.inputs import read_features
from sfm.verify import MatchConfig, match_descriptors


@dataclass(frozen=True)
class LocalizeConfig:
    """Settings of query localization.

    Parameters
    ----------
    ratio : float
        Ratio test of query-to-candidate matching.
    max_error_px : float
        Reprojection threshold of the absolute-pose RANSAC (COLMAP's registration uses 12 px).
    min_inliers : int
        A pose with fewer 2D-3D inliers is not reported.
    max_models : int
        Models tried, in order of correspondence count.
    """

    ratio: float = 0.8
    max_error_px: float = 12.0
    min_inliers: int = 15
    max_models: int = 3


@dataclass
class LocalizeResult:
    """A localized query.

    ``cam_from_world`` is (7,) qw, qx, qy, qz, tx, ty, tz in the model frame; ``centre`` (3,)
    the camera centre there; ``lat_deg`` / ``lon_deg`` / ``alt_m`` where the model is
    geo-registered (else None).
    """

    reconstruction_id: int
    cam_from_world: np.ndarray
    centre: np.ndarray
    n_inliers: int
    n_correspondences: int
    focal_px: float
    matched_image_ids: list[int]
    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_m: float | None = None

    def as_dict(self) -> dict:
        return {"reconstruction_id": self.reconstruction_id,
                "cam_from_world": [float(v) for v in self.cam_from_world],
                "centre": [float(v) for v in self.centre], "n_inliers": self.n_inliers,
                "n_correspondences": self.n_correspondences, "focal_px": self.focal_px,
                "matched_image_ids": self.matched_image_ids, "lat_deg": self.lat_deg,
                "lon_deg": self.lon_deg, "alt_m": self.alt_m}


# The absolute-pose RANSAC's seed: a query gives the same pose on every run.
POSE_SEED = 0


def localize(store: Store, features: tuple[np.ndarray, np.ndarray], camera: CameraSpec,
             candidate_image_ids: list[int] | None = None, cfg: LocalizeConfig = LocalizeConfig(),
             matches: dict[int, np.ndarray] | None = None) -> LocalizeResult | None:
    """Localize a query photo against the stored models.

    Parameters
    ----------
    store : Store
    features : (keypoints, descriptors)
        The query's keypoints (N, 4) float32 or (N, 2) in its oriented full-resolution image
        (placemine convention) and descriptors (N, 128) uint8.
    camera : CameraSpec
        The query image's size and EXIF focal in pixels (``focal_px`` None: estimated).
    candidate_image_ids : list of int
        Registered photos to match against (e.g. the retrieval shortlist); every
        registered photo when None (slow on big collections).
    matches : dict image_id -> (M, 2) int, optional
        Matches ``(query feature, candidate feature)`` already found for some candidates
        (e.g. the inliers of the query's two-view verification): used as they are, so those
        candidates are neither read nor matched again.

    Returns
    -------
    LocalizeResult or None
        None when no model gives ``min_inliers`` inliers.
    """
    keypoints, descriptors = features
    schema.ensure(store)
    if candidate_image_ids is None:
        cand = [int(r[0]) for r in store.con.execute(
            "SELECT DISTINCT image_id FROM image_poses ORDER BY image_id").fetchall()]
    else:
        cand = [int(i) for i in candidate_image_ids]
    if not cand or len(descriptors) < 2:
        return None
    found = _correspondences(store, descriptors, cand, cfg, matches or {})
    if found is None:
        return None
    q2, x3, rids, imgs = found
    kp = np.asarray(keypoints, np.float64)[:, :2]
    order = np.unique(rids, return_counts=True)
    for rid in order[0][np.argsort(-order[1])][:cfg.max_models]:
        sel = np.nonzero(rids == rid)[0]
        # One correspondence per query feature (its first 3D point) so RANSAC sees no duplicates.
        _, first = np.unique(q2[sel], return_index=True)
        sel = sel[first]
        if len(sel) < max(cfg.min_inliers, 4):
            continue
        res = colmap_estimators.estimate_absolute_pose(kp[q2[sel]], x3[sel], camera, cfg.max_error_px, POSE_SEED)
        if res is None or res["n_inliers"] < cfg.min_inliers:
            continue
        return _result(store, int(rid), res, len(sel), sorted(set(imgs[sel][res["inliers"]].tolist())))
    return None


def _correspondences(store: Store, descriptors: np.ndarray, cand: list[int], cfg: LocalizeConfig,
                     given: dict[int, np.ndarray]):
    """The query's 2D-3D correspondences through the candidates' observations.

    Returns
    -------
    (query feature (C,) int64, 3D point (C, 3) float64, its model (C,) int64, the candidate
    photo (C,) int64), or None when no query feature meets a 3D point.
    """
    obs = store.query_df(
        "SELECT o.reconstruction_id, o.image_id, o.feature_idx, p.x, p.y, p.z FROM observations o "
        "JOIN points3d p USING (reconstruction_id, point3d_id) "
        "WHERE o.image_id IN (SELECT unnest(?::INTEGER[]))", [cand])
    if not len(obs["image_id"]):
        return None
    o_rid = np.asarray(obs["reconstruction_id"], np.int64)
    o_key = np.asarray(obs["image_id"], np.int64) * (1 << 32) + np.asarray(obs["feature_idx"], np.int64)
    o_xyz = np.stack([obs["x"], obs["y"], obs["z"]], 1).astype(np.float64)
    observed = sorted(set(np.asarray(obs["image_id"]).tolist()))
    todo = [i for i in observed if i not in given]
    feats = read_features(store, todo) if todo else {}
    pairs = [(i, np.asarray(given[i], np.int64).reshape(-1, 2)) for i in observed if i in given]
    # a query against the few photos observing the candidates' points: exact search
    match_cfg = MatchConfig(ratio=cfg.ratio, mutual=True, nn="exact")
    pairs += [(i, match_descriptors(descriptors, d, match_cfg)) for i, (_kp, d) in feats.items()]
    q2, x3, rids, imgs = [], [], [], []
    for iid, m in pairs:
        if not len(m):
            continue
        key = iid * (1 << 32) + m[:, 1]
        # A feature may observe points of several overlapping models: keep every pairing.
        hit = np.nonzero(np.isin(o_key, key))[0]
        if not len(hit):
            continue
        # the query feature of each hit observation (of a key matched twice, the last match),
        # by sorted search: a dict of every match cost a query 6 ms
        order = np.argsort(key, kind="stable")
        at = np.searchsorted(key[order], o_key[hit], side="right") - 1
        q2.extend(m[order[at], 0].tolist())
        x3.append(o_xyz[hit])
        rids.append(o_rid[hit])
        imgs.extend([iid] * len(hit))
    if not q2:
        return None
    return np.asarray(q2, np.int64), np.concatenate(x3), np.concatenate(rids), np.asarray(imgs, np.int64)


def _result(store: Store, rid: int, res: dict, n_correspondences: int, matched: list[int]) -> LocalizeResult:
    """The pose ``res`` in model ``rid``, placed on the globe when the model is geo-registered."""
    pose = res["cam_from_world"]
    r = colmap.quat_to_matrix(pose[:4])
    centre = -r.T @ pose[4:]
    out = LocalizeResult(rid, pose, centre, res["n_inliers"], n_correspondences, res["focal_px"], matched)
    geo = _geo_transform(store, rid)
    if geo is not None:
        s, rot, t, ref = geo
        lla = colmap.enu_to_geodetic((s * rot @ centre + t)[None], ref)[0]
        out.lat_deg, out.lon_deg, out.alt_m = (float(v) for v in lla)
    return out


def _geo_transform(store: Store, rid: int):
    from index.store import decode_array

    row = store.con.execute(
        "SELECT geo_scale, geo_rotation, geo_translation, ref_lat_deg, ref_lon_deg, ref_alt_m "
        "FROM reconstructions WHERE reconstruction_id = ?", [rid]).fetchall()
    if not row or row[0][0] is None:
        return None
    s, q, t, lat, lon, alt = row[0]
    return (float(s), colmap.quat_to_matrix(decode_array(q, np.float64)), decode_array(t, np.float64),
            (lat, lon, alt))
