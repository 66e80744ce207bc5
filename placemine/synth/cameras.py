"""Pinhole cameras of the synthetic photos: projection, depths, centres, look-at poses.

``x_cam = R @ X + t`` (world to camera, OpenCV: the camera looks along +z, y down).
"""

from __future__ import annotations

import math

import numpy as np


def project_points(K: np.ndarray, R: np.ndarray, t: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Project world points with a pinhole camera (``x_cam = R X + t``).

    Parameters
    ----------
    K : (3, 3) float, R : (3, 3) float, t : (3,) float
    X : (N, 3) float world points

    Returns
    -------
    (N, 2) float64 pixel coordinates (OpenCV convention). Points behind the camera give
    meaningless values; check ``camera_depths`` first.
    """
    K, R, t = (np.asarray(a, dtype=np.float64) for a in (K, R, t))
    Xc = np.asarray(X, dtype=np.float64).reshape(-1, 3) @ R.T + t.reshape(1, 3)
    x = Xc @ K.T
    return x[:, :2] / x[:, 2:3]


def camera_depths(R: np.ndarray, t: np.ndarray, X: np.ndarray) -> np.ndarray:
    """(N,) depth of world points along the optical axis (positive in front)."""
    R, t = np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64)
    return (np.asarray(X, dtype=np.float64).reshape(-1, 3) @ R.T + t.reshape(1, 3))[:, 2]


def camera_center(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(3,) camera centre in world coordinates, ``-R^T t``."""
    R, t = np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64)
    return -R.T @ t


def look_at(center: np.ndarray, target: np.ndarray, roll_rad: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera ``(R, t)`` for a camera at ``center`` looking at ``target`` (z up)."""
    c = np.asarray(center, dtype=np.float64)
    fwd = np.asarray(target, dtype=np.float64) - c
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    R = np.stack([right, down, fwd])
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    R = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1.0]]) @ R
    return R, -R @ c
