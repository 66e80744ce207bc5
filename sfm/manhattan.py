"""The Manhattan frame under :mod:`sfm.vanishing`: a rotation and focal length (and principal
point, with three finite vanishing points) fitted to a photo's segments.

Each segment's interpretation plane (through the camera centre and the segment) must contain
the direction of the axis it is assigned to; :func:`fit_frame` refines the frame by robust
least squares over those constraints. Also the conversions between vanishing directions,
the horizon and pixels. Arrays in, arrays out; lines in the normalised coordinates
:mod:`sfm.vanishing` prepares.
"""

from __future__ import annotations

import math

import numpy as np

# Vanishing points farther than this many image sizes from the centre are reported as
# directions (w = 0): beyond it their position carries no usable information.
_FAR = 1e6


def rodrigues(w: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(w))
    if th < 1e-12:
        return np.eye(3)
    k = w / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * Kx + (1 - math.cos(th)) * Kx @ Kx


def orthonormal(d0: np.ndarray, d1: np.ndarray) -> np.ndarray:
    """The rotation whose first two columns are nearest ``d0``, ``d1`` (third their cross)."""
    M = np.column_stack([d0, d1, np.cross(d0, d1)])
    u, _, vt = np.linalg.svd(M)
    R = u @ vt
    if np.linalg.det(R) < 0:
        R = u @ np.diag([1, 1, -1]) @ vt
    return R


def plane_normals(lines: np.ndarray, f: float, pp: np.ndarray) -> np.ndarray:
    """Unit normals (N, 3) of the segments' interpretation planes (camera frame, focal ``f``
    and principal point ``pp`` in normalised coordinates): ``K^T l``."""
    n = np.column_stack([f * lines[:, 0], f * lines[:, 1], lines[:, 0] * pp[0] + lines[:, 1] * pp[1] + lines[:, 2]])
    return n / np.linalg.norm(n, axis=1)[:, None]


def assign_axes(normals: np.ndarray, R: np.ndarray, thr: float) -> tuple[np.ndarray, np.ndarray]:
    """Axis of each segment (-1 none) and its |residual| for a frame ``R``."""
    r = np.abs(normals @ R)  # (N, 3): sin of the angle between each axis and each plane
    ax = np.argmin(r, axis=1)
    res = r[np.arange(len(r)), ax]
    return np.where(res < thr, ax, -1), res


def vp_direction(v: np.ndarray, f: float) -> np.ndarray:
    """Unit 3D direction (camera frame) of a normalised homogeneous point for focal ``f``."""
    d = np.array([v[0], v[1], v[2] * f])
    return d / np.linalg.norm(d)


def fit_frame(lines, length, axis, start: tuple, free: tuple[bool, bool]):
    """Robust least squares of the frame (rotation, optionally focal and principal point)
    over the segments assigned to axes, from ``start`` ``(R0, f0, pp0)``; ``free`` says whether
    the focal length and the principal point are fitted. Returns ``(R, f, pp, cov, names)``."""
    R0, f0, pp0 = start
    free_f, free_pp = free
    from scipy.optimize import least_squares

    sel = axis >= 0
    L, w, ax = lines[sel], np.sqrt(length[sel] / length[sel].mean()), axis[sel]
    names = ["w0", "w1", "w2"] + (["logf"] if free_f else []) + (["px", "py"] if free_pp else [])

    def unpack(x):
        R = rodrigues(x[:3]) @ R0
        k = 3
        f = f0
        if free_f:
            f = f0 * math.exp(x[k])
            k += 1
        pp = pp0 if not free_pp else np.array([x[k], x[k + 1]])
        return R, f, pp

    def resid(x):
        R, f, pp = unpack(x)
        n = plane_normals(L, f, pp)
        return w * np.einsum("ij,ji->i", n, R[:, ax])

    x0 = np.zeros(len(names))
    if free_pp:
        x0[-2:] = pp0
    thr = math.sin(math.radians(1.0))
    lo, hi = np.full(len(x0), -np.inf), np.full(len(x0), np.inf)
    if free_f:  # focal lengths between 0.2 and 8 image sizes (beyond, the fit has run off)
        lo[3], hi[3] = math.log(0.2 / f0), math.log(8.0 / f0)
    sol = least_squares(resid, x0, loss="soft_l1", f_scale=thr, method="trf", x_scale="jac", max_nfev=60,
                        bounds=(lo, hi))
    R, f, pp = unpack(sol.x)
    J = sol.jac
    dof = max(1, len(sol.fun) - len(x0))
    sigma2 = float(np.sum(sol.fun ** 2) / dof)
    try:
        cov = np.linalg.inv(J.T @ J) * sigma2
    except np.linalg.LinAlgError:
        cov = np.full((len(x0), len(x0)), np.inf)
    return R, f, pp, cov, names


def horizon_px(up: np.ndarray, f: float, pp: np.ndarray, norm) -> np.ndarray:
    """The vanishing line of planes orthogonal to ``up`` (camera frame), in pixels."""
    cx, cy, s = norm
    # normalised K = [[f, 0, px], [0, f, py], [0, 0, 1]]; l = K^-T up
    Kn = np.array([[f, 0, pp[0]], [0, f, pp[1]], [0, 0, 1.0]])
    ln = np.linalg.solve(Kn.T, up)
    # pixel = s * normalised + c: a line l_n in normalised coords is T^T l_n in pixels
    T = np.array([[1 / s, 0, -cx / s], [0, 1 / s, -cy / s], [0, 0, 1.0]])
    return unit_line(T.T @ ln)


def unit_line(line: np.ndarray) -> np.ndarray:
    n = math.hypot(line[0], line[1])
    if n < 1e-12:
        return np.asarray(line, np.float64) / max(np.linalg.norm(line), 1e-300)
    line = np.asarray(line, np.float64) / n
    return -line if (line[1] < 0 or (line[1] == 0 and line[0] < 0)) else line


def to_pixels(v: np.ndarray, norm) -> np.ndarray:
    """Normalised homogeneous point -> ``[x, y, w]`` in pixels (``w`` 1, or 0 far away)."""
    cx, cy, s = norm
    x, y, w = v
    if abs(w) * _FAR > math.hypot(x, y):
        return np.array([x / w * s + cx, y / w * s + cy, 1.0])
    d = np.array([x, y]) / max(math.hypot(x, y), 1e-300)
    return np.array([d[0], d[1], 0.0])
