"""Photos of a Manhattan scene drawn as lines from a known camera (exact K and R), for the
single-photo geometry tests: a facade with windows (y = 20 m), a side facade (x = 15 m), the
building's edges and ground tiles, world z up."""

from __future__ import annotations

import math

import cv2
import numpy as np


def camera_rotation(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """cam_from_world (OpenCV axes) of a camera turned by yaw (about world z, from +y towards
    +x), pitched up and rolled."""
    y, p, r = (math.radians(a) for a in (yaw_deg, pitch_deg, roll_deg))
    fwd = np.array([math.sin(y) * math.cos(p), math.cos(y) * math.cos(p), math.sin(p)])
    right = np.cross(fwd, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    cr, sr = math.cos(r), math.sin(r)
    return np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1.0]]) @ np.stack([right, down, fwd])


def scene_segments() -> list[tuple[np.ndarray, np.ndarray]]:
    segs = []
    for x0 in np.arange(-14, 14, 2.5):
        for z0 in np.arange(1, 17, 3.0):
            a = np.array([x0, 20, z0])
            segs += [(a, a + [1.4, 0, 0]), (a, a + [0, 0, 2]), (a + [1.4, 0, 0], a + [1.4, 0, 2]),
                     (a + [0, 0, 2], a + [1.4, 0, 2])]
    for y0 in np.arange(21, 39, 2.5):
        for z0 in np.arange(1, 17, 3.0):
            a = np.array([15, y0, z0])
            segs += [(a, a + [0, 1.4, 0]), (a, a + [0, 0, 2]), (a + [0, 1.4, 0], a + [0, 1.4, 2]),
                     (a + [0, 0, 2], a + [0, 1.4, 2])]
    segs += [(np.array([-15, 20, 0.0]), np.array([-15, 20, 18.0])), (np.array([15, 20, 0.0]), np.array([15, 20, 18.0])),
             (np.array([-15, 20, 18.0]), np.array([15, 20, 18.0])), (np.array([15, 20, 18.0]), np.array([15, 40, 18.0]))]
    for x0 in np.arange(-14, 14, 2.0):
        segs.append((np.array([x0, 3, 0.0]), np.array([x0, 19.5, 0.0])))
    for y0 in np.arange(4, 19, 2.0):
        segs.append((np.array([-14, y0, 0.0]), np.array([14, y0, 0.0])))
    return segs


def project(K: np.ndarray, R: np.ndarray, C: np.ndarray, X: np.ndarray) -> np.ndarray:
    """(N, 2) pixels of world points (N, 3) for camera centre C."""
    x = (np.asarray(X, np.float64).reshape(-1, 3) - C) @ R.T @ K.T
    return x[:, :2] / x[:, 2:3]


def draw_lines(K: np.ndarray, R: np.ndarray, C: np.ndarray, width: int, height: int, seed: int = 0) -> np.ndarray:
    """(height, width) uint8 photo of :func:`scene_segments` from camera (K, R, centre C)."""
    rng = np.random.default_rng(seed)
    img = np.clip(128 + rng.normal(0, 6, (height, width)), 0, 255).astype(np.uint8)
    for a, b in scene_segments():
        ca, cb = R @ (a - C), R @ (b - C)
        if ca[2] < 0.5 or cb[2] < 0.5:
            continue
        xa, xb = project(K, R, C, np.stack([a, b]))
        col = int(rng.choice([30, 230]))
        cv2.line(img, tuple(int(round(v * 16)) for v in xa), tuple(int(round(v * 16)) for v in xb), col, 2,
                 cv2.LINE_AA, 4)
    return img
