"""Geo-registration of a model from the EXIF GPS of its photos.

Consumer GPS is off by metres to tens of metres and some tags are plain wrong, so the
similarity between the model's camera centres and the GPS positions (in a local ENU frame
around their mean) is estimated robustly (LO-RANSAC over Umeyama fits, in :mod:`sfm.colmap`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sfm import colmap, colmap_estimators


@dataclass(frozen=True)
class GeoConfig:
    """Settings of geo-registration.

    Parameters
    ----------
    min_photos : int
        A model needs at least this many registered photos with GPS (3 fix a similarity).
    max_error_m : float
        RANSAC inlier threshold between an aligned camera centre and its GPS position
        (consumer GPS: a few metres in the open, tens in streets).
    min_spread_ratio : float
        Refuse nearly collinear GPS layouts (second / first singular value of the centred
        positions below this): the rotation about that line would be a guess.
    """

    min_photos: int = 3
    max_error_m: float = 10.0
    min_spread_ratio: float = 0.05


def georegister(centres: np.ndarray, lat_deg: np.ndarray, lon_deg: np.ndarray, alt_m: np.ndarray,
                cfg: GeoConfig, seed: int) -> dict | None:
    """Align a model to GPS.

    Parameters
    ----------
    centres : (R, 3) float64
        Camera centres in the model frame.
    lat_deg, lon_deg, alt_m : (R,) float64
        GPS of each photo; NaN where unknown. A missing altitude is filled with the median of
        the known ones (0 when none is known) so a lat/lon-only tag still counts.

    Returns
    -------
    dict or None
        ``ref`` (lat, lon, alt) of the ENU origin; ``scale``, ``rotation`` (3, 3), ``quat`` (4,)
        qw..qz, ``translation`` (3,) of ``enu = scale * R @ model + t``; ``n_gps``,
        ``n_inliers``, ``rmse_m``; ``lla`` (R, 3) lat, lon, alt of every centre.
        None when too few photos have GPS or the fit fails.
    """
    centres = np.asarray(centres, np.float64)
    lat = np.asarray(lat_deg, np.float64)
    lon = np.asarray(lon_deg, np.float64)
    alt = np.asarray(alt_m, np.float64).copy()
    has = np.isfinite(lat) & np.isfinite(lon)
    n_gps = int(has.sum())
    if n_gps < cfg.min_photos:
        return None
    known_alt = has & np.isfinite(alt)
    alt[has & ~np.isfinite(alt)] = np.median(alt[known_alt]) if known_alt.any() else 0.0
    ref = (float(lat[has].mean()), float(lon[has].mean()), float(alt[has].mean()))
    enu = colmap.geodetic_to_enu(lat[has], lon[has], alt[has], ref)
    sv = np.linalg.svd(enu - enu.mean(0), compute_uv=False)
    if sv[0] <= 0 or sv[1] / sv[0] < cfg.min_spread_ratio:
        return None
    src = centres[has]
    fit = colmap_estimators.estimate_sim3_robust(src, enu, cfg.max_error_m, seed=seed)
    if fit is None or fit["inliers"].sum() < cfg.min_photos:
        return None
    inl = fit["inliers"]
    # Refit on the inliers by least squares (RANSAC's model comes from a minimal sample + LO).
    s, r, t = colmap.sim3_from_points(src[inl], enu[inl])
    aligned = s * centres @ r.T + t
    res = np.linalg.norm(aligned[has][inl] - enu[inl], axis=1)
    quat = _matrix_to_quat(r)
    return {"ref": ref, "scale": s, "rotation": r, "quat": quat, "translation": t,
            "n_gps": n_gps, "n_inliers": int(inl.sum()), "rmse_m": float(np.sqrt(np.mean(res ** 2))),
            "lla": colmap.enu_to_geodetic(aligned, ref)}


def _matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """(4,) qw, qx, qy, qz of a rotation matrix (scipy's, reordered)."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(r).as_quat()
    return np.array([w, x, y, z])
