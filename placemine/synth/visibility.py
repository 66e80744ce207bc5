"""Which scene points a camera sees (occlusion by the scene's planes), points sampled on
surfaces, and plane homographies: the geometric ground truth of the tests.
"""

from __future__ import annotations

import numpy as np

from placemine.synth.cameras import camera_center, camera_depths, project_points
from placemine.synth.render import NEAR_M
from placemine.synth.scene import Plane


def _planes_arrays(planes) -> tuple[np.ndarray, ...]:
    """Origins, u, v, normals (P, 3) and sizes (P, 2) from Plane objects or their JSON dicts."""
    def get(p, k):
        return getattr(p, k) if isinstance(p, Plane) else p[k]
    o = np.array([get(p, "origin") for p in planes], dtype=np.float64)
    u = np.array([get(p, "u_axis") for p in planes], dtype=np.float64)
    v = np.array([get(p, "v_axis") for p in planes], dtype=np.float64)
    n = np.array([get(p, "normal") for p in planes], dtype=np.float64)
    s = np.array([get(p, "size_m") for p in planes], dtype=np.float64)
    return o, u, v, n, s


def visible_mask(planes, camera, X, margin_px: float = 0.0) -> np.ndarray:
    """Which world points a camera sees (in front, inside the image, not occluded).

    Parameters
    ----------
    planes : list of Plane or of the ``"planes"`` dicts of ``ground_truth.json``'s places
    camera : mapping with ``K``, ``R``, ``t`` (world to camera) and the image's ``width``,
        ``height`` (a photo's record of ``ground_truth.json`` is one)
    X : (N, 3) float world points, normally on the scene's surfaces
    margin_px : float keep points at least this far inside the image border

    Returns
    -------
    (N,) bool
    """
    K, R, t = (np.asarray(camera[k], np.float64) for k in ("K", "R", "t"))
    width, height = camera["width"], camera["height"]
    X = np.asarray(X, dtype=np.float64).reshape(-1, 3)
    o, u, v, n, s = _planes_arrays(planes)
    C = camera_center(R, t)
    z = camera_depths(R, t, X)
    x = project_points(K, R, t, X)
    ok = (z > NEAR_M) & (x[:, 0] >= margin_px - 0.5) & (x[:, 0] <= width - 0.5 - margin_px) \
        & (x[:, 1] >= margin_px - 0.5) & (x[:, 1] <= height - 0.5 - margin_px)
    D = X - C  # (N, 3) rays camera -> point
    num = ((o - C) * n).sum(1)  # (P,)
    den = D @ n.T  # (N, P)
    with np.errstate(divide="ignore", invalid="ignore"):  # rays parallel to a plane
        s_hit = num[None, :] / den
        hit = C[None, None, :] + s_hit[..., None] * D[:, None, :]  # (N, P, 3)
        a = ((hit - o[None]) * u[None]).sum(-1)
        b = ((hit - o[None]) * v[None]).sum(-1)
    inside = (a >= 0) & (a <= s[None, :, 0]) & (b >= 0) & (b <= s[None, :, 1])
    dist = np.linalg.norm(D, axis=1)[:, None]
    # Occluded if the ray crosses another plane more than 1 mm before reaching the point.
    occl = inside & np.isfinite(s_hit) & (s_hit > 0) & (s_hit * dist < dist - 1e-3)
    ok &= ~occl.any(1)
    # A point on a plane seen from its back side is hidden (culled when rendering).
    on = np.abs(((X[:, None, :] - o[None]) * n[None]).sum(-1)) < 1e-6
    a0 = ((X[:, None, :] - o[None]) * u[None]).sum(-1)
    b0 = ((X[:, None, :] - o[None]) * v[None]).sum(-1)
    on &= (a0 >= -1e-6) & (a0 <= s[None, :, 0] + 1e-6) & (b0 >= -1e-6) & (b0 <= s[None, :, 1] + 1e-6)
    facing = ((C[None, :] - X) @ n.T) > 0
    ok &= ~(on & ~facing).any(1)
    return ok


def sample_surface_points(planes, n: int, rng: np.random.Generator, kinds: tuple[str, ...],
                          border_m: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Random points on planes of the given kinds (area-weighted), away from their edges.

    Parameters
    ----------
    planes : list of Plane or of ``ground_truth.json`` plane dicts
    n : int
    rng : numpy Generator
    kinds : plane kinds to sample ("facade", "roof", "ground")
    border_m : float distance kept from each plane's edges

    Returns
    -------
    points : (n, 3) float64 world points
    plane_index : (n,) int64 index into ``planes`` of each point's plane
    """
    o, u, v, _, s = _planes_arrays(planes)
    kind = np.array([p.kind if isinstance(p, Plane) else p["kind"] for p in planes])
    idx = np.flatnonzero(np.isin(kind, kinds) & (s.min(1) > 2 * border_m))
    if len(idx) == 0:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    area = s[idx, 0] * s[idx, 1]
    pick = idx[rng.choice(len(idx), size=n, p=area / area.sum())]
    a = rng.uniform(border_m, s[pick, 0] - border_m)
    b = rng.uniform(border_m, s[pick, 1] - border_m)
    return o[pick] + a[:, None] * u[pick] + b[:, None] * v[pick], pick.astype(np.int64)


def plane_homography(camera, frame, m_per_px: float) -> np.ndarray:
    """(3, 3) homography from a metric grid on a plane (``origin + i*m_per_px*u + j*m_per_px*v``,
    pixel (i, j)) to image pixels. Use with ``cv2.warpPerspective(photo, H, size,
    flags=cv2.WARP_INVERSE_MAP)`` to rectify a patch of a facade seen in any photo.

    ``camera``: a mapping with ``K``, ``R``, ``t`` (a photo's record of ``ground_truth.json``);
    ``frame``: the plane's ``(origin, u_axis, v_axis)``.
    """
    K, R, t = (np.asarray(camera[k], dtype=np.float64) for k in ("K", "R", "t"))
    origin, u_axis, v_axis = frame
    U = np.asarray(u_axis, dtype=np.float64) * m_per_px
    V = np.asarray(v_axis, dtype=np.float64) * m_per_px
    return K @ np.column_stack([R @ U, R @ V, R @ np.asarray(origin, dtype=np.float64) + t])
