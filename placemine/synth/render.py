"""Rendering a view of a scene: frustum clipping, plane-induced homographies, a per-pixel
depth test, the sky and skyline as functions of the ray, and the photographic finish
(lighting, noise, blur).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from placemine.synth.scene import Scene

NEAR_M = 0.1


def _clip_polygon(poly: np.ndarray, normals: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Clip a convex 3D polygon (N, 3) by half-spaces ``normals @ X >= offsets`` (Sutherland-Hodgman)."""
    for n, b in zip(normals, offsets, strict=True):
        if len(poly) == 0:
            break
        d = poly @ n - b
        out = []
        for i in range(len(poly)):
            j = (i + 1) % len(poly)
            if d[i] >= 0:
                out.append(poly[i])
            if (d[i] >= 0) != (d[j] >= 0):
                s = d[i] / (d[i] - d[j])
                out.append(poly[i] + s * (poly[j] - poly[i]))
        poly = np.array(out) if out else np.zeros((0, 3))
    return poly


def _frustum(K: np.ndarray, w: int, h: int, margin: float = 2.0):
    """Half-spaces (in camera coordinates) of the visible frustum, near plane included."""
    e3 = np.array([0.0, 0.0, 1.0])
    normals = np.stack([e3, K[0] + margin * e3 + 0.5 * e3, (w - 0.5 + margin) * e3 - K[0],
                        K[1] + margin * e3 + 0.5 * e3, (h - 0.5 + margin) * e3 - K[1]])
    return normals, np.array([NEAR_M, 0, 0, 0, 0])


# Geometric classes of a pixel (``placemine synth --labels``; the pop-up classifier's targets).
LABEL_GROUND, LABEL_VERTICAL, LABEL_SKY = 0, 1, 2
# Roofs belong to the building standing on the ground (Hoiem et al.'s "vertical": what a
# pop-up folds up), not to the ground it stands on.
PLANE_LABELS = {"ground": LABEL_GROUND, "facade": LABEL_VERTICAL, "roof": LABEL_VERTICAL}


def _ray_angles(K: np.ndarray, R: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Elevation (degrees above the horizontal) and azimuth (radians) of pixel rays. (N,) each."""
    pix = np.stack([xs, ys, np.ones_like(xs)], -1).reshape(-1, 3)
    d = pix @ (R.T @ np.linalg.inv(K)).T.astype(np.float32)
    horiz = np.hypot(d[:, 0], d[:, 1])
    return np.degrees(np.arctan2(d[:, 2], horiz)), np.arctan2(d[:, 0], d[:, 1])


def _skyline_deg(style: dict, az: np.ndarray) -> np.ndarray:
    """Elevation (degrees) of the distant skyline's top in the direction of azimuth ``az``."""
    ph = style["skyline_phase"]
    return style["skyline_deg"] * (0.55 + 0.25 * np.sin(2 * az + ph[0]) + 0.15 * np.sin(5 * az + ph[1])
                                   + 0.05 * np.sin(11 * az + ph[2]))


def background_labels(style: dict, K: np.ndarray, R: np.ndarray, w: int, h: int) -> np.ndarray:
    """Ground / vertical / sky of the background at every pixel centre. (h, w) uint8.

    What :func:`_background` draws, exactly (not on its coarse grid): below the horizon the
    far ground (0), the distant skyline (hills, town: 1), the sky above it (2).
    """
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    el, az = _ray_angles(np.asarray(K, np.float64), np.asarray(R, np.float64), xs, ys)
    lab = np.full(el.shape, LABEL_SKY, np.uint8)
    lab[el < _skyline_deg(style, az)] = LABEL_VERTICAL
    lab[el < 0] = LABEL_GROUND
    return lab.reshape(h, w)


def _background(style: dict, K: np.ndarray, R: np.ndarray, w: int, h: int) -> np.ndarray:
    """Sky gradient, distant skyline and far ground as functions of the ray direction. (h, w, 3) float32.

    Computed on a 4x coarser grid and upsampled: the background is smooth, and it is a third
    of the rendering time at full resolution.
    """
    step = 4
    hs, ws = (h + step - 1) // step, (w + step - 1) // step
    ys, xs = np.mgrid[0:hs, 0:ws].astype(np.float32) * step + (step - 1) / 2.0
    el, az = _ray_angles(K, R, xs, ys)
    zen, hor = np.array(style["sky_zenith"], np.float32), np.array(style["sky_horizon"], np.float32)
    a = np.clip(el / 60.0, 0, 1)[:, None] ** 0.7
    img = hor * (1 - a) + zen * a
    prof = _skyline_deg(style, az)
    hill = (el >= 0) & (el < prof)
    img[hill] = np.array(style["skyline_rgb"], np.float32) * (0.85 + 0.15 * (el[hill] / np.maximum(prof[hill], 1e-3)))[:, None]
    below = el < 0
    img[below] = np.array(style["far_rgb"], np.float32)
    img = cv2.resize(img.reshape(hs, ws, 3), (ws * step, hs * step), interpolation=cv2.INTER_LINEAR)
    return np.ascontiguousarray(img[:h, :w])


def render_view(scene: Scene, camera: tuple, size: tuple[int, int],
                labels_out: np.ndarray | None = None, planes_out: np.ndarray | None = None) -> np.ndarray:
    """Render the scene from camera ``(K, R, t)`` (world to camera) into an image of
    ``size = (w, h)`` pixels.

    Parameters
    ----------
    labels_out : (h, w) uint8, optional
        Filled with each pixel's class (:data:`PLANE_LABELS` of the plane that wins the depth
        test, else :func:`background_labels`): the same occlusion as the colours.
    planes_out : (h, w) int16, optional
        Filled with the index in ``scene.planes`` of the plane that wins the depth test at each
        pixel, -1 where the background (sky, skyline, far ground) shows.

    Returns
    -------
    (h, w, 3) float32 RGB in [0, 255], before lighting, noise and compression.
    """
    K, R, t = (np.asarray(a, dtype=np.float64) for a in camera)
    w, h = size
    img = _background(scene.style, K, R, w, h)
    if labels_out is not None:
        labels_out[:] = background_labels(scene.style, K, R, w, h)
    if planes_out is not None:
        planes_out[:] = -1
    inv_depth = np.zeros((h, w), np.float32)  # 0 = infinitely far (sky)
    Kinv = np.linalg.inv(K)
    fr_n, fr_b = _frustum(K, w, h)
    for i_plane, pl in enumerate(scene.planes):
        n_c = R @ pl.normal
        p_c = R @ pl.origin + t
        d_c = float(n_c @ p_c)
        if d_c >= -1e-9:  # camera behind the plane or in it: back-face culled
            continue
        poly = _clip_polygon(pl.corners() @ R.T + t, fr_n, fr_b)
        if len(poly) < 3:
            continue
        pts = poly @ K.T
        pts = pts[:, :2] / pts[:, 2:3]
        x0, y0 = max(0, int(np.floor(pts[:, 0].min()))), max(0, int(np.floor(pts[:, 1].min())))
        x1, y1 = min(w, int(np.ceil(pts[:, 0].max())) + 1), min(h, int(np.ceil(pts[:, 1].max())) + 1)
        if x1 <= x0 or y1 <= y0:
            continue
        tex0 = pl.pyramid[0]
        sx, sy = pl.size_m[0] / tex0.shape[1], pl.size_m[1] / tex0.shape[0]
        U, V = pl.u_axis * sx, pl.v_axis * sy
        o0 = pl.origin + 0.5 * U + 0.5 * V  # texel centres
        Hm = K @ np.column_stack([R @ U, R @ V, R @ o0 + t])  # level-0 texel -> pixel
        # Mip level from the pixel -> texel Jacobian at the visible centroid: its larger
        # singular value (the more minified axis) so grazing views of the ground do not alias;
        # facades, seen more frontally, use the geometric mean to stay sharp.
        G = np.linalg.inv(Hm)
        xc = np.array([pts[:, 0].mean(), pts[:, 1].mean(), 1.0])
        c = G @ xc
        J = (G[:2, :2] - np.outer(c[:2] / c[2], G[2, :2])) / c[2]
        sv = np.linalg.svd(J, compute_uv=False)
        texels_per_px = sv[0] if pl.kind == "ground" else math.sqrt(sv[0] * sv[1])
        lvl = int(np.clip(math.floor(math.log2(max(texels_per_px, 1e-6)) + 0.3), 0, len(pl.pyramid) - 1))
        f = 2.0 ** lvl
        L = np.array([[f, 0, (f - 1) / 2], [0, f, (f - 1) / 2], [0, 0, 1.0]])  # level-l -> level-0 texel
        T = np.array([[1, 0, -x0], [0, 1, -y0], [0, 0, 1.0]]) @ Hm @ L
        bw, bh = x1 - x0, y1 - y0
        warped = cv2.warpPerspective(pl.pyramid[lvl], T, (bw, bh), flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_REPLICATE)
        mask = np.zeros((bh, bw), np.uint8)
        cv2.fillConvexPoly(mask, np.round((pts - [x0, y0]) * 16).astype(np.int32), 1, cv2.LINE_8, 4)
        coef = (n_c @ Kinv) / d_c  # inverse depth is affine in pixel coordinates
        xs = np.arange(x0, x1, dtype=np.float32)
        ys = np.arange(y0, y1, dtype=np.float32)
        iz = (coef[0] * xs)[None, :] + (coef[1] * ys + coef[2])[:, None]
        zb = inv_depth[y0:y1, x0:x1]
        sel = (mask > 0) & (iz > zb)
        # copyto with a mask is several times faster than boolean fancy indexing here.
        np.copyto(img[y0:y1, x0:x1], warped.astype(np.float32) * np.float32(pl.shade), where=sel[..., None])
        np.copyto(zb, iz, where=sel)
        if labels_out is not None:
            labels_out[y0:y1, x0:x1][sel] = PLANE_LABELS[pl.kind]
        if planes_out is not None:
            planes_out[y0:y1, x0:x1][sel] = i_plane
    return img


def finish_photo(img: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, dict]:
    """Photographic variation: gain, gamma, colour cast, vignetting, blur, sensor noise."""
    h, w = img.shape[:2]
    gain = rng.uniform(0.8, 1.2)
    gamma = rng.uniform(0.8, 1.25)
    cast = (1.0 + rng.normal(0, 0.04, 3)).astype(np.float32)
    vig = rng.uniform(0.0, 0.3)
    blur = rng.uniform(0.3, 0.9) if rng.random() < 0.3 else 0.0
    sigma = rng.uniform(0.5, 3.0)
    # Gain, cast and gamma through a per-channel lookup table on the quantised rendering
    # (a float power over every pixel costs more than the rendering itself).
    levels = np.arange(256, dtype=np.float32)[:, None]
    lut = np.clip(levels * (gain / 255.0) * cast[None, :], 0, 1) ** np.float32(gamma)  # (256, 3)
    q = np.clip(img + 0.5, 0, 255).astype(np.uint8)
    x = np.empty(img.shape, np.float32)
    for c in range(3):
        x[..., c] = lut[q[..., c], c]
    if vig > 0:
        yy, xx = np.ogrid[0:h, 0:w]
        r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
        x *= (1.0 - vig * 0.5 * r2).astype(np.float32)[..., None]
    if blur > 0:
        x = cv2.GaussianBlur(x, (0, 0), blur)
    # Luminance noise per pixel plus coarser chroma noise (as in real sensors after
    # demosaicing); a full-resolution normal draw per channel would dominate the run time.
    luma = rng.standard_normal((h, w), dtype=np.float32) * np.float32(sigma)
    chroma = rng.standard_normal(((h + 1) // 2, (w + 1) // 2, 3), dtype=np.float32) * np.float32(sigma * 0.5)
    chroma = cv2.resize(chroma, ((w + 1) // 2 * 2, (h + 1) // 2 * 2), interpolation=cv2.INTER_NEAREST)[:h, :w]
    x = x * 255.0 + luma[..., None] + chroma
    return np.clip(x + 0.5, 0, 255).astype(np.uint8), {"gain": gain, "gamma": gamma, "noise_sigma": sigma}
