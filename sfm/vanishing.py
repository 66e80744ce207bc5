"""Vanishing points, the horizon and calibration from one photo's lines (the pure core).

The classic pipeline (Caprile & Torre, IJCV 1990; Cipolla, Drummond & Robertson, BMVC 1999):

1. **Segments**: OpenCV's line segment detector (LSD, von Gioi et al. 2010) on the photo
   decoded at ``max_side_px`` (:func:`detect_segments`).
2. **Vanishing points**: RANSAC over pairs of segments -- the intersection of two segments
   is a hypothesis, its support the summed length of the segments pointing at it -- the
   point of largest support refined by least squares over its segments, its segments
   removed, and again (:func:`find_vanishing_points`).
3. **Orthogonality and calibration**: with the principal point at the image centre, two
   finite vanishing points of orthogonal directions give the focal length,
   ``f^2 = -(v1 - c) . (v2 - c)``; every pair of points and a few prior focal lengths are
   tried as hypotheses of a Manhattan frame (three orthogonal scene directions), the one
   whose three vanishing points explain most segment length is kept, and its focal length
   and rotation are refined jointly by robust least squares over every segment assigned to
   an axis (each segment's interpretation plane must contain its axis' direction). The
   focal length is reported only where the fit constrains it (its standard error below
   ``max_focal_rel_std``: a frontal facade seen level has two of its points at infinity,
   and then no focal length can be read from it). With three finite vanishing points the
   principal point is freed too (the orthocentre of their triangle, Caprile & Torre) and
   reported with its standard error.
4. **Vertical, horizon**: the frame's axis nearest the image's vertical is the scene's up;
   the horizon is the vanishing line of the ground, ``l = K^-T up``.

Coordinates: pixels of the oriented photo at full resolution, OpenCV's convention (the
centre of the top-left pixel is ``(0, 0)``); the camera frame is OpenCV's (x right, y down,
z forward). Homogeneous points ``[x, y, w]``: ``w = 1`` a point in pixels, ``w = 0`` a
direction (a point at infinity).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from index.config import setting
from sfm.manhattan import (
    fit_frame,
    horizon_px,
    orthonormal,
    plane_normals,
    to_pixels,
    unit_line,
    vp_direction,
)


@dataclass(frozen=True)
class VanishingConfig:
    """Settings of the vanishing point stage.

    Parameters
    ----------
    max_side_px : int
        Photos are decoded at this longer side for the segment detector (800: LSD takes
        0.08 s on one core there against 0.34 s at 1,600 px, and the segments it loses are
        short ones that vote badly anyway).
    min_length : float
        Segments shorter than this share of the image's longer side are dropped (short
        segments' directions are too noisy to vote for a distant point).
    max_segments : int
        The longest segments kept (bounds the RANSAC's cost on busy photos).
    inlier_deg : float
        A segment supports a vanishing point when the line from its midpoint to the point is
        within this angle of its direction.
    n_hypotheses : int
        Pairs of segments tried per vanishing point.
    max_vps : int
        Vanishing points searched at most (three orthogonal ones and a spare).
    min_support : int
        Segments a vanishing point needs.
    max_focal_rel_std : float
        The focal length is reported when its standard error is below this share of it.
    max_up_spread_deg : float
        Without a focal length, the vertical is still reported when it moves less than this
        over the plausible focal lengths (0.6 to 2 image widths): the vertical vanishing
        point is then nearly at infinity.
    seed : int
        RANSAC seed.
    chunk_images : int
        Photos per committed chunk of the stage.
    """

    max_side_px: int = setting(800, "Longer side photos are decoded at for the segment detector.", min=64)
    min_length: float = setting(0.025, "Shortest segment kept, as a share of the image's longer side.",
                                min=0.0, max=0.5)
    max_segments: int = setting(600, "Longest segments kept per photo.", min=10)
    inlier_deg: float = setting(1.0, "Angle within which a segment points at a vanishing point.", min=0.05,
                                max=20.0)
    n_hypotheses: int = setting(300, "Segment pairs tried per vanishing point (RANSAC).", min=10)
    max_vps: int = setting(4, "Vanishing points searched at most.", min=1, max=8)
    min_support: int = setting(8, "Segments a vanishing point needs.", min=2)
    max_focal_rel_std: float = setting(0.03, "Report the focal length when its standard error is below "
                                             "this share of it.", min=0.0, min_open=True)
    max_up_spread_deg: float = setting(2.0, "Without a focal length, report the vertical when it moves less "
                                            "than this over plausible focal lengths.", min=0.0)
    seed: int = setting(0, "RANSAC seed.")
    chunk_images: int = setting(64, "Photos per committed chunk.", flags=("--chunk",), min=1)

    def __post_init__(self):
        if self.max_side_px < 64:
            raise ValueError("max_side_px must be at least 64")
        if not 0.0 <= self.min_length <= 0.5:
            raise ValueError("min_length must be in [0, 0.5] (a share of the longer side)")
        if not 0.05 <= self.inlier_deg <= 20.0:
            raise ValueError("inlier_deg must be in [0.05, 20] degrees")
        if self.min_support < 2:
            raise ValueError("min_support must be at least 2 segments")
        if self.max_focal_rel_std <= 0:
            raise ValueError("max_focal_rel_std must be > 0")


@dataclass
class VanishingResult:
    """What one photo's lines say (see :func:`analyse_segments`).

    Attributes
    ----------
    vanishing_points : (K, 4) float64
        ``x, y, w, n_segments`` per point, largest support first (``w`` 1 or 0).
    axis : (K,) int8
        The Manhattan axis of each point: 0, 1 horizontal, 2 vertical, -1 none.
    horizon : (3,) float64 or None
        ``a, b, c`` of ``a x + b y + c = 0`` in pixels, ``a^2 + b^2 = 1``, ``b >= 0``.
    focal_px, focal_std_px : float or None
    principal_px, principal_std_px : (2,) float64 / float or None
        The principal point where three finite vanishing points fix it.
    rotation : (3, 3) float64 or None
        ``cam_from_scene``: columns are the scene's x, y (horizontal) and z (up) axes in the
        camera frame.
    rotation_std_deg : float or None
    up_camera : (3,) float64 or None
        The scene's up in the camera frame (unit).
    confidence : float
        In [0, 1]: the share of the photo's segment length that points at the frame's
        vanishing points (0 when nothing was found).
    n_segments : int
        Segments kept after the length filter.
    """

    vanishing_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    axis: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8))
    horizon: np.ndarray | None = None
    focal_px: float | None = None
    focal_std_px: float | None = None
    principal_px: np.ndarray | None = None
    principal_std_px: float | None = None
    rotation: np.ndarray | None = None
    rotation_std_deg: float | None = None
    up_camera: np.ndarray | None = None
    confidence: float = 0.0
    n_segments: int = 0


# --- segments ----------------------------------------------------------------------------------


def detect_segments(grey: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """Line segments of a greyscale photo by OpenCV's LSD.

    Parameters
    ----------
    grey : (H, W) uint8
    scale : float
        ``grey``'s pixels per full-resolution pixel (:func:`index.imageio.load_image`'s).

    Returns
    -------
    (N, 4) float64
        ``x1, y1, x2, y2`` in full-resolution pixels.
    """
    import cv2

    lsd = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD)
    seg = lsd.detect(np.ascontiguousarray(grey, np.uint8))[0]
    if seg is None:
        return np.zeros((0, 4))
    # LSD's coordinates are OpenCV's (pixel centres at integers, checked on a step edge);
    # pixel i of the decoded image covers full-resolution [(i - 0.5) / scale, (i + 0.5) / scale]
    seg = seg.reshape(-1, 4).astype(np.float64)
    return (seg + 0.5) / scale - 0.5


def _prepare(segments: np.ndarray, width: int, height: int, cfg: VanishingConfig):
    """Segments in normalised coordinates (centre at the image centre, longer side 1).

    Returns ``(p1, p2, lines, length, norm)``: endpoints (N, 2), unit lines (N, 3) with
    ``a^2 + b^2 = 1``, lengths (N,), and ``(cx, cy, s)`` of the normalisation.
    """
    s = float(max(width, height))
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    seg = np.asarray(segments, np.float64).reshape(-1, 4)
    p1 = (seg[:, :2] - [cx, cy]) / s
    p2 = (seg[:, 2:] - [cx, cy]) / s
    length = np.hypot(*(p2 - p1).T)
    keep = length >= max(cfg.min_length, 1e-9)
    p1, p2, length = p1[keep], p2[keep], length[keep]
    if len(length) > cfg.max_segments:
        top = np.argsort(-length, kind="stable")[:cfg.max_segments]
        p1, p2, length = p1[top], p2[top], length[top]
    h1 = np.column_stack([p1, np.ones(len(p1))])
    h2 = np.column_stack([p2, np.ones(len(p2))])
    lines = np.cross(h1, h2)
    lines /= np.maximum(np.hypot(lines[:, 0], lines[:, 1]), 1e-12)[:, None]
    return p1, p2, lines, length, (cx, cy, s)


def _sin_to_vp(p1: np.ndarray, p2: np.ndarray, v: np.ndarray) -> np.ndarray:
    """|sin| of the angle between each segment and the line from its midpoint to each point.

    ``v`` (M, 3) homogeneous points; returns (M, N).
    """
    mid = (p1 + p2) / 2.0
    d = p2 - p1
    d = d / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)[:, None]
    # direction from the midpoint to v, valid for points at infinity too (w = 0)
    ex = v[:, 0:1] - v[:, 2:3] * mid[None, :, 0]
    ey = v[:, 1:2] - v[:, 2:3] * mid[None, :, 1]
    nrm = np.maximum(np.hypot(ex, ey), 1e-12)
    return np.abs(ex * d[None, :, 1] - ey * d[None, :, 0]) / nrm


def _refine_vp(lines: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """The point minimising ``sum w (l . v)^2`` over unit ``v`` (least squares, homogeneous)."""
    A = lines * np.sqrt(weight)[:, None]
    _, _, vt = np.linalg.svd(A, full_matrices=False)
    v = vt[-1]
    return v / np.linalg.norm(v)


def find_vanishing_points(p1: np.ndarray, p2: np.ndarray, lines: np.ndarray, length: np.ndarray,
                          cfg: VanishingConfig, rng: np.random.Generator) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Sequential RANSAC: the point of largest support, its segments removed, and again.

    Returns
    -------
    vps : list of (3,) float64 unit homogeneous points (normalised coordinates)
    members : list of (N,) bool masks of their supporting segments
    """
    thr = math.sin(math.radians(cfg.inlier_deg))
    free = np.ones(len(length), bool)
    vps, members = [], []
    for _ in range(cfg.max_vps):
        idx = np.nonzero(free)[0]
        if len(idx) < cfg.min_support:
            break
        w = length[idx] / length[idx].sum()
        a = rng.choice(len(idx), cfg.n_hypotheses, p=w)
        b = rng.choice(len(idx), cfg.n_hypotheses, p=w)
        ok = a != b
        hyp = np.cross(lines[idx[a[ok]]], lines[idx[b[ok]]])
        hn = np.linalg.norm(hyp, axis=1)
        hyp = hyp[hn > 1e-12] / hn[hn > 1e-12, None]
        if not len(hyp):
            break
        inl = _sin_to_vp(p1[idx], p2[idx], hyp) < thr
        score = inl.astype(np.float64) @ length[idx]
        best = int(np.argmax(score))
        mask = inl[best]
        v = hyp[best]
        for _ in range(2):  # least squares over the support, then the support of the refined point
            if mask.sum() < 2:
                break
            v = _refine_vp(lines[idx[mask]], length[idx[mask]])
            mask = _sin_to_vp(p1[idx], p2[idx], v[None])[0] < thr
        if mask.sum() < cfg.min_support:
            break
        full = np.zeros(len(length), bool)
        full[idx[mask]] = True
        vps.append(v)
        members.append(full)
        free &= ~full
    return vps, members


# --- the Manhattan frame -----------------------------------------------------------------------


def analyse_segments(segments: np.ndarray, width: int, height: int, cfg: VanishingConfig = VanishingConfig(),
                     focal_hint_px: float | None = None) -> VanishingResult:
    """Vanishing points, Manhattan frame, calibration and horizon of one photo's segments.

    Parameters
    ----------
    segments : (N, 4) float
        ``x1, y1, x2, y2`` in full-resolution pixels (:func:`detect_segments`).
    width, height : int
        The photo's size.
    cfg : VanishingConfig
    focal_hint_px : float, optional
        A known focal length (EXIF): used for the vertical and the horizon when the lines
        alone do not fix the focal length. Never reported as ``focal_px``, nor used to find it.

    Returns
    -------
    VanishingResult
        Empty (no points, every estimate None, confidence 0) when the photo has no lines.
    """
    rng = np.random.default_rng(cfg.seed)
    p1, p2, lines, length, norm = _prepare(segments, width, height, cfg)
    out = VanishingResult(n_segments=len(length))
    if len(length) < cfg.min_support:
        return out
    vps, members = find_vanishing_points(p1, p2, lines, length, cfg, rng)
    if not vps:
        return out
    pp0 = np.zeros(2)
    seg_len = [float(length[m].sum()) for m in members]
    best = _best_frame(vps, seg_len)
    if best is None:  # no two orthogonal directions: the points alone
        out.vanishing_points = np.array([[*to_pixels(v, norm), m.sum()] for v, m in zip(vps, members, strict=True)])
        out.axis = np.full(len(vps), -1, np.int8)
        out.confidence = float(sum(length[m].sum() for m in members) / length.sum())
        return out
    _, f, R, used = best
    # Only the frame's own vanishing points' segments vote: texture edges that happen to lie
    # near an axis of a wrong focal length (cobbles, tiles seen at grazing angles) would pull
    # the fit towards that focal length.
    axis = np.full(len(length), -1, np.int64)
    for ax, k in used.items():
        axis[members[k]] = ax
    if len(used) == 3:
        _drop_a_stray_third(vps, used, axis, seg_len)
    observed = sorted(used)
    R, f_fit, axis, cov = _fit_observed(lines, length, axis, (R, f, pp0), observed, cfg)
    counts = np.bincount(axis[axis >= 0], minlength=3)
    finite = []
    for k in observed:
        d = R[:, k]
        finite.append(abs(d[2]) > 0.02 * math.hypot(d[0], d[1]) / f_fit)  # within ~50 image sizes
    f_rel_std = math.sqrt(max(cov[3, 3], 0.0)) if np.isfinite(cov[3, 3]) else math.inf
    focal_ok = f_rel_std < cfg.max_focal_rel_std and 0.25 < f_fit < 6.0 and len(observed) >= 2
    hint = float(focal_hint_px) / norm[2] if focal_hint_px and np.isfinite(focal_hint_px) and focal_hint_px > 0 \
        else None
    if not focal_ok:
        # The lines do not fix the focal length, which then drifts anywhere in the fit: fit the
        # rotation at the hint (or a typical focal length) so that the axes' image points,
        # which the segments do fix, are read from a sane frame.
        f_fit = hint or 1.2
        R, _, _, cov, _ = fit_frame(lines, length, axis, (R, f_fit, pp0), free=(False, False))
    # Which axis is up: the one nearest the camera's -y (photos are taken upright, give or
    # take less than 45 degrees of roll and pitch); horizontals ordered by camera x.
    vert = int(np.argmax(np.abs(R[1, :])))
    hor = [k for k in range(3) if k != vert]
    hor.sort(key=lambda k: -abs(R[0, k]))
    f_use = f_fit if focal_ok else hint
    out.up_camera, out.horizon = _up_and_horizon(R, (f_fit, f_use), (vert, hor), counts, norm, cfg)
    if focal_ok:
        z = R[:, vert] * (-1.0 if R[1, vert] > 0 else 1.0)
        x = R[:, hor[0]] * (1.0 if R[0, hor[0]] >= 0 else -1.0)
        out.focal_px = float(f_fit * norm[2])
        out.focal_std_px = float(f_rel_std * f_fit * norm[2])
        out.rotation = np.column_stack([x, np.cross(z, x), z])
        out.rotation_std_deg = (math.degrees(math.sqrt(max(np.trace(cov[:3, :3]), 0.0)))
                                if np.all(np.isfinite(cov[:3, :3])) else None)
        # Three finite points: the principal point is observable (the orthocentre).
        if len(observed) == 3 and all(finite):
            _principal_point(out, lines, length, axis, (R, f_fit, pp0), norm)
    out.vanishing_points, out.axis = _labelled_points(vps, members, axis, {hor[0]: 0, hor[1]: 1, vert: 2}, norm)
    out.confidence = float(length[axis >= 0].sum() / length.sum())
    return out


def _pair_focal(vi: np.ndarray, vj: np.ndarray) -> float | None:
    """f^2 = -v_i . v_j of two finite vanishing points of orthogonal directions (normalised
    homogeneous image points), or None when either is at infinity."""
    if abs(vi[2]) > 1e-9 and abs(vj[2]) > 1e-9:
        return -(vi[0] * vj[0] + vi[1] * vj[1]) / (vi[2] * vj[2])
    return None


def _best_frame(vps: list[np.ndarray], seg_len: list[float]):
    """The Manhattan frame the vanishing points support best over focal hypotheses.

    Returns
    -------
    (score, f, R (3, 3), {axis: index of its vanishing point}) or None (no two orthogonal
    directions at any hypothesis)
    """
    # Focal hypotheses: every pair of finite points of (nearly) orthogonal directions and a
    # spread of plausible focal lengths (normalised: image widths)
    # (never the hint: ``focal_px`` is what the lines say alone)
    fs = [1.2, 0.6, 0.9, 1.8]
    for i in range(len(vps)):
        for j in range(i + 1, len(vps)):
            f2 = _pair_focal(vps[i], vps[j])
            if f2 is not None and 0.25 ** 2 < f2 < 6.0 ** 2:
                fs.append(math.sqrt(f2))
    best = None  # (score, f, R, {axis: index of its vanishing point})
    # a third point joins a pair's frame only when it is this close to their cross product: a
    # weak texture point within 5 degrees pulled the fitted focal length 13 % off
    cos_same = math.cos(math.radians(2.0))
    for f in fs:
        dirs = [vp_direction(v, f) for v in vps]
        for i in range(len(vps)):
            for j in range(i + 1, len(vps)):
                if abs(dirs[i] @ dirs[j]) > math.sin(math.radians(10.0)):
                    continue
                R = orthonormal(dirs[i], dirs[j])
                used = {0: i, 1: j}
                third = [k for k in range(len(vps)) if k not in (i, j) and abs(dirs[k] @ R[:, 2]) > cos_same]
                if third:
                    used[2] = max(third, key=lambda k: seg_len[k])
                # support, less a little for a pair short of orthogonal: a pair with a point at
                # infinity is orthogonal at every focal length, two finite ones at one only
                score = sum(seg_len[k] for k in used.values()) * (1.0 - abs(float(dirs[i] @ dirs[j])))
                if best is None or score > best[0] + 1e-12:
                    best = (score, f, R, used)
    return best


def _drop_a_stray_third(vps: list[np.ndarray], used: dict[int, int], axis: np.ndarray,
                        seg_len: list[float]) -> None:
    """Three points: every finite pair gives its own focal length (f^2 = -v_i . v_j); when they
    disagree, the weakest point is not the third direction (a texture point near it), and the
    fit must not bend the focal length to make it one. Drops it from ``used`` and ``axis``."""
    pair_f = []
    for a_, b_ in ((0, 1), (0, 2), (1, 2)):
        f2 = _pair_focal(vps[used[a_]], vps[used[b_]])
        if f2 is not None and f2 > 0:
            pair_f.append(math.sqrt(f2))
    if len(pair_f) >= 2 and max(pair_f) / min(pair_f) > 1.05:
        weakest = min(used, key=lambda ax: seg_len[used[ax]])
        axis[axis == weakest] = -1
        del used[weakest]


def _fit_observed(lines, length, axis, start, observed: list[int], cfg: VanishingConfig):
    """Fit the frame to the observed axes' segments, reassign every segment once among them
    (the sequential RANSAC hands a segment to the first point it fits) and refit.

    Returns ``(R, f, axis, cov)``.
    """
    pp0 = start[2]
    thr = math.sin(math.radians(cfg.inlier_deg))
    R, f_fit, _, cov, _ = fit_frame(lines, length, axis, start, free=(True, False))
    r = np.abs(plane_normals(lines, f_fit, pp0) @ R[:, observed])
    near = np.argmin(r, axis=1)
    axis = np.where(r[np.arange(len(r)), near] < thr, np.asarray(observed)[near], -1)
    counts = np.bincount(axis[axis >= 0], minlength=3)
    if all(counts[k] >= cfg.min_support for k in observed):
        R, f_fit, _, cov, _ = fit_frame(lines, length, axis, (R, f_fit, pp0), free=(True, False))
    return R, f_fit, axis, cov


def _up_and_horizon(R: np.ndarray, focal: tuple[float, float | None], axes: tuple[int, list[int]],
                    counts: np.ndarray, norm, cfg: VanishingConfig):
    """The camera's up (3,) and the horizon line in pixels (3,), each None when not fixed.

    ``focal``: the fitted focal length and the one to use (None: not known); ``axes``: the
    vertical axis and the two horizontal ones.

    The vertical needs its vanishing point observed; without a focal length (``f_use``
    None), it is kept only when it hardly moves over the plausible focal lengths (a point
    nearly at infinity).
    """
    (f_fit, f_use), (vert, hor) = focal, axes
    up = None
    if counts[vert] >= cfg.min_support:
        # its image point (normalised homogeneous), fixed by its segments whatever the focal
        vv = np.array([R[0, vert], R[1, vert], R[2, vert] / max(f_fit, 1e-9)])
        if f_use is not None:
            up = vp_direction(vv, f_use)
        else:
            a, b = vp_direction(vv, 0.6), vp_direction(vv, 2.0)
            if math.degrees(math.acos(min(1.0, abs(float(a @ b))))) < cfg.max_up_spread_deg:
                up = vp_direction(vv, 1.2)
        if up is not None and up[1] > 0:
            up = -up
    horizon = None
    if up is not None and f_use is not None:
        horizon = horizon_px(up, f_use, np.zeros(2), norm)
    elif up is not None and all(counts[k] >= cfg.min_support for k in hor):
        # no focal length: the join of the two horizontal vanishing points (exact whatever it is)
        a, b = (np.array([R[0, k], R[1, k], R[2, k] / max(f_fit, 1e-9)]) for k in hor)
        cx, cy, s = norm
        T = np.array([[1 / s, 0, -cx / s], [0, 1 / s, -cy / s], [0, 0, 1.0]])
        horizon = unit_line(T.T @ np.cross(a, b))
    return up, horizon


def _principal_point(out: VanishingResult, lines, length, axis, start, norm) -> None:
    """Three finite points: the principal point is observable (the orthocentre); set on
    ``out`` when the fit fixes it to 5 % of the image width."""
    _, _, pp3, cov3, _ = fit_frame(lines, length, axis, start, free=(True, True))
    pp_std = math.sqrt(max(cov3[4, 4] + cov3[5, 5], 0.0)) if np.all(np.isfinite(cov3[4:, 4:])) else math.inf
    if pp_std < 0.05:
        cx, cy, s = norm
        out.principal_px = np.array([pp3[0] * s + cx, pp3[1] * s + cy])
        out.principal_std_px = float(pp_std * s)


def _labelled_points(vps, members, axis: np.ndarray, remap: dict[int, int], norm):
    """The points as found by the RANSAC, (K, 4) pixels + support, each labelled (K,) int8
    with the frame axis its segments vote for (-1: none)."""
    rows, labels = [], []
    for v, m in zip(vps, members, strict=True):
        rows.append([*to_pixels(v, norm), float(m.sum())])
        got = axis[m]
        got = got[got >= 0]
        lab = int(np.bincount(got, minlength=3).argmax()) if len(got) and np.bincount(got, minlength=3).max() \
            >= 0.5 * m.sum() else -1
        labels.append(remap[lab] if lab >= 0 else -1)
    return np.array(rows, np.float64).reshape(-1, 4), np.array(labels, np.int8)


def analyse_image(grey: np.ndarray, scale: float, width: int, height: int,
                  cfg: VanishingConfig = VanishingConfig(), focal_hint_px: float | None = None) -> VanishingResult:
    """:func:`detect_segments` then :func:`analyse_segments` (``grey`` decoded at ``scale``)."""
    return analyse_segments(detect_segments(grey, scale), width, height, cfg, focal_hint_px)


def result_json(photo: str, res: VanishingResult) -> dict:
    """The ``placemine vanishing --json`` record of a result (the issue's contract, plus detail)."""
    def lst(a):
        return None if a is None else [float(v) for v in np.asarray(a).ravel()]

    return {"photo": photo,
            "vanishing_points": [[float(x), float(y), float(w), int(n)] for x, y, w, n in res.vanishing_points],
            "axes": [int(a) for a in res.axis],
            "horizon": lst(res.horizon),
            "focal_px": res.focal_px, "focal_std_px": res.focal_std_px,
            "principal_point_px": lst(res.principal_px), "principal_std_px": res.principal_std_px,
            "rotation": None if res.rotation is None else np.asarray(res.rotation).tolist(),
            "rotation_std_deg": res.rotation_std_deg,
            "up_camera": lst(res.up_camera), "confidence": float(res.confidence),
            "n_segments": int(res.n_segments)}



def analyse_file(path: str, width: int | None = None, height: int | None = None,
                 cfg: VanishingConfig = VanishingConfig(), focal_hint_px: float | None = None) -> VanishingResult:
    """Decode a photo (EXIF orientation applied, at ``cfg.max_side_px``) and analyse its lines.

    ``width``, ``height`` default to the oriented photo's own size.
    """
    from index.imageio import load_image

    grey, scale = load_image(path, max_size=cfg.max_side_px, grey=True, draft=True)
    if width is None or height is None:
        height, width = (round(n / scale) for n in grey.shape[:2])
    return analyse_image(grey, scale, int(width), int(height), cfg, focal_hint_px)
