"""Single view metrology (Criminisi, Reid & Zisserman, IJCV 2000): heights from one photo.

With the vertical vanishing point ``v`` and the vanishing line ``l`` of the ground (the
horizon), the height ``Z`` of a segment from ``b`` (on the ground) to ``t`` (straight above
it) satisfies ``alpha Z = -|b x t| / ((l . b) |v x t|)`` (homogeneous points with ``w = 1``,
``l`` and ``v`` of any fixed scale): one reference of known height gives ``alpha``, and every
other height follows -- a cross ratio along each vertical line. A homography from four or more
ground points of known coordinates measures the ground plane itself.

Where the photo is registered in a geo-registered model, :func:`height_from_model` gives the
same height from the model's metric points, with no reference: the bottom point is placed
where the 3D points seen around it lie, the top on the vertical through it.

Pixels are OpenCV's (centre of the top-left pixel at ``(0, 0)``) in the oriented photo.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _h(p) -> np.ndarray:
    p = np.asarray(p, np.float64).ravel()
    return np.array([p[0], p[1], 1.0]) if len(p) == 2 else p


def vertical_foot(bottom, top, vertical_vp) -> np.ndarray:
    """``top`` moved onto the line through ``bottom`` and the vertical vanishing point.

    Clicked points are never exactly on one vertical; the cross ratio assumes they are, so the
    top is projected (orthogonally, in the image) onto the vertical line of the bottom.

    Returns
    -------
    (2,) float64 pixels
    """
    b, t, v = _h(bottom), _h(top), _h(vertical_vp)
    line = np.cross(b, v)
    n = np.hypot(line[0], line[1])
    if n < 1e-12:
        return t[:2] / t[2]
    line = line / n
    tp = t[:2] / t[2]
    return tp - (line[:2] @ tp + line[2]) * line[:2]


def metric_factor(bottom, top, height_m: float, vertical_vp, horizon) -> float:
    """``alpha`` of Criminisi et al. from one reference of known height (metres)."""
    b, v, hz = _h(bottom), _h(vertical_vp), np.asarray(horizon, np.float64)
    t = _h(vertical_foot(bottom, top, vertical_vp))
    den = height_m * (hz @ b) * np.linalg.norm(np.cross(v, t))
    if not np.isfinite(den) or abs(den) < 1e-300:
        raise ValueError("the reference is degenerate (its bottom on the horizon, or its top at the "
                         "vertical vanishing point)")
    return float(-np.linalg.norm(np.cross(b, t)) / den)


def height_from_alpha(bottom, top, alpha: float, vertical_vp, horizon) -> float:
    """Height (metres) of a segment standing on the ground, from ``alpha`` (:func:`metric_factor`)."""
    b, v, hz = _h(bottom), _h(vertical_vp), np.asarray(horizon, np.float64)
    t = _h(vertical_foot(bottom, top, vertical_vp))
    den = alpha * (hz @ b) * np.linalg.norm(np.cross(v, t))
    if abs(den) < 1e-300:
        return float("nan")
    return float(-np.linalg.norm(np.cross(b, t)) / den)


def heights_from_reference(ref: tuple, ref_height_m: float, targets: list[tuple], vertical_vp, horizon
                           ) -> list[float]:
    """Heights of ``targets`` (each ``(bottom, top)`` pixels) from one reference ``(bottom, top)``.

    Parameters
    ----------
    ref : ((2,), (2,)) float
        Bottom (on the ground) and top of the reference, pixels.
    ref_height_m : float
    targets : list of ((2,), (2,))
    vertical_vp : (3,) float
        The vertical vanishing point ``[x, y, w]`` (``w`` 0 at infinity).
    horizon : (3,) float
        ``a, b, c`` of the ground's vanishing line in pixels.

    Returns
    -------
    list of float
        Metres (NaN where a target is degenerate).
    """
    alpha = metric_factor(ref[0], ref[1], ref_height_m, vertical_vp, horizon)
    return [height_from_alpha(b, t, alpha, vertical_vp, horizon) for b, t in targets]


# --- the ground plane --------------------------------------------------------------------------


def ground_homography(pixels: np.ndarray, ground_m: np.ndarray) -> np.ndarray:
    """(3, 3) float64 homography from pixels to ground coordinates (metres), by normalised DLT.

    Parameters
    ----------
    pixels : (N, 2) float, N >= 4
    ground_m : (N, 2) float
        Known coordinates of the same points on the ground plane (any metric frame).

    Raises
    ------
    ValueError
        Fewer than four points, or three of them on one line.
    """
    x = np.asarray(pixels, np.float64).reshape(-1, 2)
    X = np.asarray(ground_m, np.float64).reshape(-1, 2)
    if len(x) < 4 or len(x) != len(X):
        raise ValueError(f"a ground homography needs four or more point pairs, got {len(x)}")

    def norm(p):
        c = p.mean(0)
        s = np.sqrt(2) / max(np.mean(np.linalg.norm(p - c, axis=1)), 1e-12)
        return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]])

    Tx, TX = norm(x), norm(X)
    xh = np.column_stack([x, np.ones(len(x))]) @ Tx.T
    Xh = np.column_stack([X, np.ones(len(X))]) @ TX.T
    A = []
    for (u, v, w), (U, V, W) in zip(xh, Xh, strict=True):
        A.append([0, 0, 0, -W * u, -W * v, -W * w, V * u, V * v, V * w])
        A.append([W * u, W * v, W * w, 0, 0, 0, -U * u, -U * v, -U * w])
    _, sv, vt = np.linalg.svd(np.asarray(A))
    if sv[-2] < 1e-9 * sv[0]:
        raise ValueError("the ground points are degenerate (three or more on one line)")
    Hn = vt[-1].reshape(3, 3)
    H = np.linalg.inv(TX) @ Hn @ Tx
    return H / H[2, 2] if abs(H[2, 2]) > 1e-12 else H


def to_ground(H: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """(N, 2) ground coordinates (metres) of pixels (N, 2) through ``H``."""
    p = np.column_stack([np.asarray(pixels, np.float64).reshape(-1, 2), np.ones(len(np.atleast_2d(pixels)))])
    g = p @ np.asarray(H).T
    return g[:, :2] / g[:, 2:3]


def ground_distance_m(H: np.ndarray, a, b) -> float:
    """Distance (metres) on the ground between the points seen at pixels ``a`` and ``b``."""
    g = to_ground(H, np.array([a, b], np.float64))
    return float(np.linalg.norm(g[1] - g[0]))


# --- the same height from a geo-registered model ----------------------------------------------


# Fewest model points near a segment that give its distance (a median of three).
MIN_MODEL_POINTS = 3


@dataclass(frozen=True)
class PhotoInModel:
    """A photo registered in a geo-registered model, as :func:`height_from_model` reads it.

    ``R`` (3, 3), ``t`` (3,): the camera, ``x_cam = R X + t`` in the model frame; ``up_model``
    (3,): the world's up in the model frame (from the geo-registration); ``metres_per_unit``:
    the geo-registration's scale; ``points_xyz`` (M, 3): the model points the photo observes,
    ``points_px`` (M, 2) where it observes them.
    """

    R: np.ndarray
    t: np.ndarray
    up_model: np.ndarray
    metres_per_unit: float
    points_xyz: np.ndarray
    points_px: np.ndarray


def pinhole_rays(K: np.ndarray, *pixels) -> tuple[np.ndarray, ...]:
    """Camera-frame rays (3,) of pixels through a pinhole camera ``K`` (3, 3)."""
    Kinv = np.linalg.inv(K)
    return tuple(Kinv @ _h(p) for p in pixels)


def height_from_model(bottom, top, rays: tuple, photo: PhotoInModel, radius_px: float,
                      min_points: int) -> dict | None:
    """Height of a segment from a model's 3D points, no reference needed.

    Everything on a vertical segment (a facade's edge, a pole) lies at one horizontal distance
    from the camera, so the model points the photo observes within ``radius_px`` of the segment
    in the image give it (their median): the bottom and the top are the points of their pixels'
    rays at that horizontal distance, and the height is their difference along the up
    direction. The bottom itself needs no 3D point (the foot of a facade rarely has any).

    Parameters
    ----------
    bottom, top : (2,) float pixels
    rays : ((3,), (3,))
        The camera-frame rays of ``bottom`` and ``top`` (:func:`pinhole_rays`; a camera with
        distortion: :func:`sfm.colmap.camera_rays`).
    photo : PhotoInModel
    radius_px : float
    min_points : int

    Returns
    -------
    dict or None
        ``height_m``, ``n_points`` (points used), ``distance_m`` (horizontal, camera to the
        segment); None when fewer than ``min_points`` points lie near the segment.
    """
    R, t, up_model, metres_per_unit = photo.R, photo.t, photo.up_model, photo.metres_per_unit
    points_xyz, points_px = photo.points_xyz, photo.points_px
    xyz = np.asarray(points_xyz, np.float64).reshape(-1, 3)
    px = np.asarray(points_px, np.float64).reshape(-1, 2)
    b, tp = np.asarray(bottom, np.float64), np.asarray(top, np.float64)
    d = tp - b
    along = np.clip((px - b) @ d / max(float(d @ d), 1e-12), 0.0, 1.0)
    near = np.linalg.norm(px - (b + along[:, None] * d), axis=1) < radius_px
    if near.sum() < min_points:
        return None
    up = np.asarray(up_model, np.float64) / np.linalg.norm(up_model)
    C = -R.T @ t

    def horizontal(v):  # (N, 3) -> horizontal lengths
        v = np.atleast_2d(v)
        return np.linalg.norm(v - np.outer(v @ up, up), axis=1)

    dist = float(np.median(horizontal(xyz[near] - C)))
    z = []
    for ray in rays:
        r = R.T @ np.asarray(ray, np.float64)
        hr = float(horizontal(r)[0])
        if hr < 1e-9:  # a ray straight up or down meets no vertical line at a distance
            return None
        z.append(dist / hr * float(r @ up))
    return {"height_m": float((z[1] - z[0]) * metres_per_unit), "n_points": int(near.sum()),
            "distance_m": dist * metres_per_unit}


def heights_from_photo_model(model: dict, targets: list[tuple], radius_px: float = 15.0) -> list[dict | None]:
    """:func:`height_from_model` of each target ``(bottom, top)`` in a photo's stored model.

    ``model`` is :func:`sfm.readers.read_photo_model`'s; the camera's distortion is undone
    through :func:`sfm.colmap.camera_rays`.
    """
    from sfm import colmap

    q = model["cam_from_world"]
    R, t = colmap.quat_to_matrix(q[:4]), np.asarray(q[4:7], np.float64)
    up_model = colmap.quat_to_matrix(model["geo_quat"]).T @ np.array([0.0, 0.0, 1.0])  # ENU up, model frame
    photo = PhotoInModel(R, t, up_model, model["geo_scale"], model["points_xyz"], model["points_px"])
    out = []
    for bottom, top in targets:
        rays = colmap.camera_rays(model["camera_model"], model["camera_params"], np.array([bottom, top], np.float64))
        out.append(height_from_model(bottom, top, (rays[0], rays[1]), photo, radius_px, MIN_MODEL_POINTS))
    return out
