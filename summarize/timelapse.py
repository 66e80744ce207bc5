"""Time-lapses of a viewpoint cluster: the pure core (warps, colour, temporal filter, video).

Martin-Brualla, Gallup & Seitz, "Time-lapse Mining from Internet Photos" (SIGGRAPH 2015): for
a popular viewpoint, pick a reference view, warp every photo of it into the reference through
the scene's geometry, order them by date and stabilise their appearance so passing things
(people, cars, light flicker) fade and lasting change stays. Without dense depth maps, the
sparse 3D points a photo shares with the reference carry its warp: one homography when those
points lie near one plane, else a piecewise-affine warp over their Delaunay triangulation.
Photos from one fixed spot (a webcam: no parallax, so no model) are aligned by the homography
of their verified matches.

Everything here works on arrays; :mod:`summarize.timelapse_stage` reads the store and the
photos and writes the frames and tables.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from index.config import setting

WARPS = ("identity", "homography", "piecewise-affine")


@dataclass(frozen=True)
class TimelapseConfig:
    """Settings of ``placemine timelapse``.

    Parameters
    ----------
    min_photos : int
        Dated photos aligned to a view cluster's reference a time-lapse needs (fewer: the
        command says so and makes none).
    window : int
        Frames of the sliding per-pixel median (odd; 1 turns the temporal filter off). A
        passer-by in one photo is outvoted by the others of its window; a change that lasts
        more than half the window stays (the paper's robust temporal filter).
    window_days : float
        Days from a frame within which the frames of its window are taken: a frame after a
        long gap in the photos is filtered with the frames near it in time only (alone, when
        none is), so a state of the place seen only before or after the gap is not outvoted
        by photos taken months away (two months: less than a season).
    fps : float
        Frames per second of the video.
    max_size : int
        Longer side of the frames in pixels (the reference photo downscaled to it).
    plane_px : float
        Distance (frame px) within which a shared point lies on the homography's plane.
    plane_share : float
        Share of the shared points a homography must explain within ``plane_px`` to be the
        warp; below it the points do not lie near one plane and the warp is piecewise affine.
    min_points : int
        Correspondences with the reference a photo needs to be warped at all.
    normalize : bool
        Match each frame's light to the reference's (a gain per channel, from the pixels
        whose content did not change) before the temporal filter.
    """

    min_photos: int = setting(5, "Dated photos aligned to a view cluster's reference a time-lapse needs.", min=2)
    window: int = setting(5, "Frames of the sliding per-pixel median (odd; 1: no temporal filter).", min=1)
    window_days: float = setting(60.0, "Days from a frame within which its window's frames are taken.",
                                 min=0, min_open=True)
    fps: float = setting(4.0, "Frames per second of the video.", min=0, min_open=True)
    max_size: int = setting(800, "Longer side of the frames in pixels.", min=16)
    plane_px: float = setting(3.0, "Distance (frame px) within which a shared point lies on the homography's plane.",
                              min=0, min_open=True)
    plane_share: float = setting(0.8, "Share of the shared points a homography must explain to be the warp "
                                      "(else piecewise affine).", min=0, max=1)
    min_points: int = setting(8, "Correspondences with the reference a photo needs to be warped.", min=4)
    normalize: bool = setting(True, "Match each frame's light to the reference's (a gain per channel).")

    def __post_init__(self) -> None:
        if self.window < 1 or self.window % 2 == 0:
            raise ValueError(f"window must be an odd number of frames >= 1, not {self.window}")
        if self.min_photos < 2:
            raise ValueError(f"min_photos must be >= 2, not {self.min_photos}")
        if not self.window_days > 0:
            raise ValueError(f"window_days must be > 0, not {self.window_days}")
        if not self.fps > 0:
            raise ValueError(f"fps must be > 0, not {self.fps}")
        if self.max_size < 16:
            raise ValueError(f"max_size must be >= 16, not {self.max_size}")
        if not self.plane_px > 0:
            raise ValueError(f"plane_px must be > 0, not {self.plane_px}")
        if not 0 <= self.plane_share <= 1:
            raise ValueError(f"plane_share must be in [0, 1], not {self.plane_share}")
        if self.min_points < 4:
            raise ValueError(f"min_points must be >= 4 (a homography), not {self.min_points}")


# --- geometry ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Warp:
    """How one photo maps into its reference frame.

    Attributes
    ----------
    method : str
        One of :data:`WARPS`.
    H : (3, 3) float64
        Reference frame px -> photo px (the homography; for a piecewise-affine warp the
        homography of all its points, used outside their triangulation).
    ref_px, photo_px : (K, 2) float64
        The triangulation's vertices in the reference frame and in the photo (piecewise
        affine only; empty otherwise).
    residual_px : float
        Median distance in reference frame px between where the warp puts the photo's points
        and where the reference sees them (for a piecewise-affine warp, points held out of
        the triangulation: its vertices fit exactly by construction).
    n_points : int
        Correspondences it was fitted to.
    """

    method: str
    H: np.ndarray
    ref_px: np.ndarray
    photo_px: np.ndarray
    residual_px: float
    n_points: int


def identity_warp() -> Warp:
    """The reference's own warp."""
    return Warp("identity", np.eye(3), np.zeros((0, 2)), np.zeros((0, 2)), 0.0, 0)


def _homography(ref_px: np.ndarray, photo_px: np.ndarray, thresh_px: float) -> tuple[np.ndarray | None, np.ndarray]:
    import cv2

    if len(ref_px) < 4:
        return None, np.zeros(len(ref_px), bool)
    H, mask = cv2.findHomography(ref_px.astype(np.float64), photo_px.astype(np.float64), cv2.RANSAC,
                                 float(thresh_px), maxIters=2000, confidence=0.999)
    if H is None or not np.all(np.isfinite(H)):
        return None, np.zeros(len(ref_px), bool)
    return H, mask.reshape(-1).astype(bool)


def _project(H: np.ndarray, px: np.ndarray) -> np.ndarray:
    q = np.c_[px, np.ones(len(px))] @ H.T
    with np.errstate(divide="ignore", invalid="ignore"):
        return q[:, :2] / q[:, 2:3]


def _inverse_residual(H: np.ndarray, ref_px: np.ndarray, photo_px: np.ndarray) -> np.ndarray:
    """Distances in reference px between the photo's points mapped back and the reference's."""
    try:
        Hi = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return np.full(len(ref_px), np.inf)
    return np.linalg.norm(_project(Hi, photo_px) - ref_px, axis=1)


def fit_warp(ref_px: np.ndarray, photo_px: np.ndarray, cfg: TimelapseConfig,
             planar: bool = False) -> Warp | None:
    """The warp of one photo into the reference frame from their correspondences.

    Parameters
    ----------
    ref_px : (N, 2) float
        Where the reference frame sees the correspondences (frame px).
    photo_px : (N, 2) float
        Where the photo sees them (px of the photo as it is warped).
    cfg : TimelapseConfig
    planar : bool
        A homography whatever the points (a fixed spot: no parallax, and the correspondences
        are verified matches, not 3D points).

    Returns
    -------
    Warp or None
        None when fewer than ``cfg.min_points`` correspondences or no homography fits them.
    """
    ref_px = np.asarray(ref_px, np.float64).reshape(-1, 2)
    photo_px = np.asarray(photo_px, np.float64).reshape(-1, 2)
    n = len(ref_px)
    if n < cfg.min_points:
        return None
    H, inl = _homography(ref_px, photo_px, cfg.plane_px)
    if H is None or inl.sum() < 4:
        return None
    err = _inverse_residual(H, ref_px, photo_px)
    share = float(np.mean(err <= cfg.plane_px))
    if planar or share >= cfg.plane_share or n < max(cfg.min_points, 8):
        resid = err[inl] if planar else err
        return Warp("homography", H, np.zeros((0, 2)), np.zeros((0, 2)), float(np.median(resid)), n)
    # The shared points do not lie near one plane: a piecewise-affine warp over their
    # triangulation in the reference frame. Its residual is measured on every fifth point,
    # held out of a triangulation of the others.
    keep = _unique_rows(ref_px)
    ref_px, photo_px = ref_px[keep], photo_px[keep]
    held = np.arange(len(ref_px)) % 5 == 4
    resid = float(np.median(_inverse_residual(H, ref_px, photo_px)))
    if held.sum() >= 1 and (~held).sum() >= 4:
        got = _piecewise_map(ref_px[~held], photo_px[~held], ref_px[held])
        ok = np.isfinite(got[:, 0])
        if ok.any():
            # held-out points outside the others' hull fall back to the homography there
            pred = np.where(ok[:, None], got, _project(H, ref_px[held]))
            resid = float(np.median(_photo_to_ref_error(H, pred, photo_px[held])))
    return Warp("piecewise-affine", H, ref_px, photo_px, resid, n)


def _photo_to_ref_error(H: np.ndarray, pred_photo_px: np.ndarray, photo_px: np.ndarray) -> np.ndarray:
    """An error in the photo (predicted vs seen) expressed in reference px through the local
    scale of the homography (the warp's own scale is close to it)."""
    try:
        Hi = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return np.linalg.norm(pred_photo_px - photo_px, axis=1)
    return np.linalg.norm(_project(Hi, pred_photo_px) - _project(Hi, photo_px), axis=1)


def _unique_rows(px: np.ndarray) -> np.ndarray:
    """Indexes of the first of each distinct (rounded to 0.01 px) point (Delaunay needs them
    distinct)."""
    _, first = np.unique(np.round(px, 2), axis=0, return_index=True)
    return np.sort(first)


def _piecewise_map(ref_px: np.ndarray, photo_px: np.ndarray, query_px: np.ndarray) -> np.ndarray:
    """Photo px of ``query_px`` (reference px) by barycentric interpolation in the Delaunay
    triangulation of ``ref_px``; NaN outside it. (Q, 2) float64."""
    from scipy.spatial import Delaunay, QhullError

    out = np.full((len(query_px), 2), np.nan)
    try:
        tri = Delaunay(ref_px)
    except (QhullError, ValueError):
        return out
    s = tri.find_simplex(query_px)
    inside = s >= 0
    if not inside.any():
        return out
    T = tri.transform[s[inside]]
    b = np.einsum("nij,nj->ni", T[:, :2], query_px[inside] - T[:, 2])
    bary = np.c_[b, 1.0 - b.sum(1)]
    out[inside] = np.einsum("ni,nij->nj", bary, photo_px[tri.simplices[s[inside]]])
    return out


def warp_photo(photo: np.ndarray, warp: Warp, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Resample a photo into the reference frame.

    Parameters
    ----------
    photo : (h, w, 3) uint8
        In the pixels ``warp`` maps into.
    warp : Warp
    size : (width, height) of the frame

    Returns
    -------
    frame : (height, width, 3) uint8
    valid : (height, width) bool
        Pixels the photo covers.
    """
    import cv2

    w, h = size
    if warp.method == "identity" and photo.shape[:2] == (h, w):
        return photo.copy(), np.ones((h, w), bool)
    ph, pw = photo.shape[:2]
    if warp.method != "piecewise-affine" or len(warp.ref_px) < 3:
        # one homography: OpenCV maps every pixel itself (H takes frame px to photo px, the
        # inverse map it asks for); the pixels whose source lies inside the photo are valid
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        frame = cv2.warpPerspective(photo, warp.H, (w, h), flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return frame, _inside(warp.H, (w, h), (pw, ph))
    ys, xs = np.mgrid[0:h, 0:w]
    grid = np.column_stack([xs.ravel(), ys.ravel()]).astype(np.float64)
    src = _project(warp.H, grid)
    got = _piecewise_map(warp.ref_px, warp.photo_px, grid)
    ok = np.isfinite(got[:, 0])
    src[ok] = got[ok]
    src = np.where(np.isfinite(src), src, -1e6)
    mx = src[:, 0].reshape(h, w).astype(np.float32)
    my = src[:, 1].reshape(h, w).astype(np.float32)
    frame = cv2.remap(photo, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    valid = (mx >= 0) & (my >= 0) & (mx <= pw - 1) & (my <= ph - 1)
    return frame, valid


def _inside(H: np.ndarray, size: tuple[int, int], photo_size: tuple[int, int]) -> np.ndarray:
    """(h, w) bool: the frame pixels whose source ``H @ (x, y, 1)`` lies in front of the
    photo and inside it (its pixel centres 0 .. w - 1, 0 .. h - 1)."""
    w, h = size
    pw, ph = photo_size
    xs = np.arange(w, dtype=np.float32)[None, :]
    ys = np.arange(h, dtype=np.float32)[:, None]
    Hf = H.astype(np.float32)
    den = Hf[2, 0] * xs + Hf[2, 1] * ys + Hf[2, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        mx = (Hf[0, 0] * xs + Hf[0, 1] * ys + Hf[0, 2]) / den
        my = (Hf[1, 0] * xs + Hf[1, 1] * ys + Hf[1, 2]) / den
    return (den > 0) & (mx >= 0) & (my >= 0) & (mx <= pw - 1) & (my <= ph - 1)


def scale_matrix(scale: float) -> np.ndarray:
    """(3, 3) px of the full-resolution photo -> px of it resized by ``scale`` (pixel centres
    at integers: ``x' + 0.5 = (x + 0.5) * scale``)."""
    return np.array([[scale, 0, 0.5 * scale - 0.5], [0, scale, 0.5 * scale - 0.5], [0, 0, 1.0]])


def to_scaled(px: np.ndarray, scale: float) -> np.ndarray:
    """(N, 2) full-resolution px -> px of the photo resized by ``scale``."""
    return (np.asarray(px, np.float64) + 0.5) * scale - 0.5


# --- appearance --------------------------------------------------------------------------------


def match_colours(frame: np.ndarray, valid: np.ndarray, reference: np.ndarray,
                  ref_valid: np.ndarray | None = None) -> np.ndarray:
    """Each channel scaled by the gain that maps the frame's light onto the reference's.

    Light and exposure scale a scene's colours (a gain per channel: brightness and white
    balance); what changes in the scene (snow on the ground, a new facade, a passer-by) does
    not: it moves the ratio of its pixels every which way. So the gain is taken from the pixels
    that agree on one: the mode of the per-pixel log luminance ratio (frame to reference),
    then each channel's median log ratio over the pixels near that mode. Matching statistics
    of the whole frame instead (its quartiles) would turn a snowy frame's white ground into
    the reference's and tint everything else to pay for it. Computed over the pixels both
    cover, on one pixel in 16. (h, w, 3) uint8 in and out.
    """
    both = valid if ref_valid is None else (valid & ref_valid)
    # one pixel in 16 (a 4 x 4 grid) estimates the gains as well as all of them
    sub = np.zeros_like(both)
    sub[::4, ::4] = both[::4, ::4]
    if sub.sum() >= 64:
        both = sub
    a = frame[both].astype(np.float32)
    b = reference[both].astype(np.float32)
    # black and clipped pixels carry no ratio
    ok = (a.min(1) >= 4) & (a.max(1) <= 250) & (b.min(1) >= 4) & (b.max(1) <= 250)
    if ok.sum() < 64:
        return frame
    d = np.log(b[ok]) - np.log(a[ok])  # (N, 3) log gains each pixel asks for
    lum = d.mean(1)
    hist, edges = np.histogram(lum, bins=np.arange(-3.0, 3.0 + 1e-9, 0.02))
    smooth = np.convolve(hist, np.ones(5), mode="same")
    peak = 0.5 * (edges[np.argmax(smooth)] + edges[np.argmax(smooth) + 1])
    near = np.abs(lum - peak) <= 0.1
    gains = np.exp(np.clip(np.median(d[near], axis=0), np.log(0.25), np.log(4.0)))
    out = frame.astype(np.float32) * gains.astype(np.float32)
    out[~valid] = 0
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def masked_median(frames: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel median over the frames that cover each pixel.

    Parameters
    ----------
    frames : (T, h, w, 3) uint8
    valid : (T, h, w) bool

    Returns
    -------
    median : (h, w, 3) uint8 (0 where no frame covers the pixel)
    covered : (h, w) bool
    """
    full = valid.all(0)
    med = _median_all(frames) if full.any() else np.zeros(frames.shape[1:], np.uint8)
    if full.all():  # the common case: every frame covers every pixel
        return med, full
    # the few pixels some frame misses (a shaken camera's borders): the median of those that
    # cover them, by a sort with the missing values last
    part = ~full
    x = frames[:, part].astype(np.float32)  # (T, P, 3)
    x[~valid[:, part]] = np.nan
    x.sort(axis=0)  # NaN last
    n = valid[:, part].sum(0)
    lo = np.maximum((n - 1) // 2, 0)
    hi = np.maximum(n // 2, 0)
    cols = np.arange(x.shape[1])
    a = x[lo, cols]
    b = x[hi, cols]
    med[part] = np.clip(np.where(n[:, None] > 0, 0.5 * (a + b), 0.0) + 0.5, 0, 255).astype(np.uint8)
    return med, full | (valid.sum(0) > 0)


def _median_all(frames: np.ndarray) -> np.ndarray:
    """Per-pixel median of (T, h, w, 3) uint8 frames, the middle two averaged (rounded up)
    for an even T: (h, w, 3) uint8.

    For the windows a time-lapse uses, an odd-even transposition sort of the T frames (T
    passes of element-wise minima and maxima over whole frames) is several times faster than
    ``np.partition`` along the first axis, which works pixel by pixel.
    """
    n_all = len(frames)
    if n_all > 25:
        part = np.partition(frames, (n_all // 2 - (1 - n_all % 2), n_all // 2), axis=0)
        lo, hi = part[n_all // 2 - (1 - n_all % 2)], part[n_all // 2]
    else:
        x = list(frames)
        for p in range(n_all):
            for i in range(p % 2, n_all - 1, 2):
                x[i], x[i + 1] = np.minimum(x[i], x[i + 1]), np.maximum(x[i], x[i + 1])
        lo, hi = x[(n_all - 1) // 2], x[n_all // 2]
    if n_all % 2:
        return np.array(hi)
    return ((lo.astype(np.uint16) + hi + 1) // 2).astype(np.uint8)


def sliding_median(stream: Iterable[tuple[np.ndarray, np.ndarray]], window: int, times=None,
                   window_days: float | None = None) -> Iterator[np.ndarray]:
    """The robust temporal filter: frame ``t`` becomes the per-pixel median of frames
    ``t - window // 2 .. t + window // 2`` (fewer at the ends), holding ``window`` frames.

    A step (a lasting change from frame ``t`` on) stays a step on frame ``t``: the median of
    a window holding ``half + 1`` frames after it and ``half`` before is an after value.

    Parameters
    ----------
    stream : iterable of ``(frame (h, w, 3) uint8, valid (h, w) bool)`` in time order
    window : odd int
    times : sequence of numpy datetime64, optional
        When each frame was taken; with ``window_days``, a frame's window keeps only the
        frames within that many days of it.
    window_days : float, optional

    Yields
    ------
    (h, w, 3) uint8, one per input frame, in order
    """
    half = window // 2
    near = None
    if times is not None and window_days is not None:
        t_s = np.asarray(times, "datetime64[s]").astype(np.int64)
        near = lambda a, b: abs(int(t_s[a]) - int(t_s[b])) <= window_days * 86400.0  # noqa: E731
    buf: deque = deque()
    t_in = 0   # frames read
    t_out = 0  # frames yielded
    for frame, valid in stream:
        buf.append((t_in, frame, valid))
        t_in += 1
        while buf and t_out + half < t_in:
            yield _window_median(buf, t_out, half, near)
            t_out += 1
            while buf and buf[0][0] < t_out - half:
                buf.popleft()
    while t_out < t_in:
        yield _window_median(buf, t_out, half, near)
        t_out += 1
        while buf and buf[0][0] < t_out - half:
            buf.popleft()


def _window_median(buf: deque, t: int, half: int, near=None) -> np.ndarray:
    sel = [(f, v) for k, f, v in buf if abs(k - t) <= half and (near is None or near(k, t))]
    if len(sel) == 1:
        return sel[0][0]
    med, _ = masked_median(np.stack([f for f, _ in sel]), np.stack([v for _, v in sel]))
    return med


# --- video -------------------------------------------------------------------------------------


def write_webp(frames: Iterable[np.ndarray], path, fps: float, quality: int = 80) -> int:
    """An animated WebP (plays in every current browser; Pillow's libwebp, no system binary).

    Parameters
    ----------
    frames : iterable of (h, w, 3) uint8
    path : file to write
    fps : frames per second

    Returns
    -------
    int : frames written
    """
    from PIL import Image

    it = iter(frames)
    try:
        first = next(it)
    except StopIteration:
        raise ValueError("a video needs at least one frame") from None
    n = [1]

    def rest():
        for f in it:
            n[0] += 1
            yield Image.fromarray(f)

    Image.fromarray(first).save(path, format="WEBP", save_all=True, append_images=rest(),
                                duration=max(1, round(1000.0 / fps)), loop=0, quality=quality, method=0)
    return n[0]
