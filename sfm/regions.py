"""Regions of one photo and what describes them: SLIC superpixels and the per-region colour,
texture, position and line features of Hoiem, Efros & Hebert's pop-up (SIGGRAPH 2005).

Pure functions over arrays; the classifier over these features is :mod:`sfm.popup_model`,
the cut and fold :mod:`sfm.popup`.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

# Connected pieces of a SLIC region smaller than this share of S x S join their largest
# neighbour (SLIC's own post-processing; a quarter keeps the regions near their seed size).
MIN_PIECE_FRACTION = 0.25


def slic(rgb: np.ndarray, region_px: int, compactness: float, iterations: int = 6) -> np.ndarray:
    """SLIC superpixels (Achanta et al., TPAMI 2012): k-means in (Lab, x, y), each centre
    competing for the pixels of the 3 x 3 grid cells around its seed cell only.

    Parameters
    ----------
    rgb : (H, W, 3) uint8
    region_px : int
        Seed spacing S in pixels (regions of about S x S pixels; ``PopupConfig.region_px``).
    compactness : float
        m of SLIC's distance ``d_lab**2 + (m / S)**2 d_xy**2`` (Lab units per S pixels): larger
        gives squarer regions, smaller ones that follow colour more closely
        (``PopupConfig.compactness``).
    iterations : int

    Returns
    -------
    (H, W) int32 region index, 0..R-1, every region one connected piece.
    """
    h, w = rgb.shape[:2]
    lab = cv2.cvtColor(rgb, cv2.COLOR_RGB2LAB).astype(np.float32)
    lab[..., 0] *= 100.0 / 255.0  # OpenCV's 8-bit Lab: L in 0..255, a, b offset by 128
    lab[..., 1:] -= 128.0
    S = float(region_px)
    gh, gw = max(1, round(h / S)), max(1, round(w / S))
    cy = (np.arange(gh) + 0.5) * h / gh
    cx = (np.arange(gw) + 0.5) * w / gw
    cyy, cxx = np.meshgrid(cy, cx, indexing="ij")
    iy, ix = np.clip(cyy.astype(int), 0, h - 1), np.clip(cxx.astype(int), 0, w - 1)
    centres = np.column_stack([lab[iy, ix].reshape(-1, 3), cyy.ravel(), cxx.ravel()]).astype(np.float32)
    ys, xs = np.mgrid[0:h, 0:w]
    gy = np.minimum((ys * gh) // h, gh - 1)
    gx = np.minimum((xs * gw) // w, gw - 1)
    # The 9 candidate centres of each pixel: its grid cell and the 8 around it (clipped).
    cand = np.stack([np.clip(gy + dy, 0, gh - 1) * gw + np.clip(gx + dx, 0, gw - 1)
                     for dy in (-1, 0, 1) for dx in (-1, 0, 1)])  # (9, H, W)
    wxy = np.float32((compactness / S) ** 2)
    chans = [lab[..., 0], lab[..., 1], lab[..., 2], ys.astype(np.float32), xs.astype(np.float32)]
    weights = [np.float32(1.0)] * 3 + [wxy, wxy]
    flat = [c.ravel() for c in chans]
    n = gh * gw
    for _ in range(iterations):
        d = np.zeros(cand.shape, np.float32)
        for c, ch, wk in zip(centres.T, chans, weights, strict=True):
            d += wk * (ch[None] - c[cand]) ** 2
        assign = np.take_along_axis(cand, d.argmin(0)[None], 0)[0].ravel()
        cnt = np.bincount(assign, minlength=n).astype(np.float32)
        sums = np.stack([np.bincount(assign, v, minlength=n) for v in flat], 1)
        keep = cnt > 0
        centres[keep] = (sums[keep] / cnt[keep, None]).astype(np.float32)
    return _connected_regions(assign.reshape(h, w), int(MIN_PIECE_FRACTION * S * S))


def _pixel_edges(lab: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices of 4-neighbour pixel pairs (right and down neighbours)."""
    h, w = lab.shape
    idx = np.arange(h * w).reshape(h, w)
    a = np.concatenate([idx[:, :-1].ravel(), idx[:-1, :].ravel()])
    b = np.concatenate([idx[:, 1:].ravel(), idx[1:, :].ravel()])
    return a, b


def _connected_regions(assign: np.ndarray, min_px: int) -> np.ndarray:
    """Split labels into 4-connected pieces; pieces under ``min_px`` join their largest-border
    neighbour; relabel 0..R-1. (H, W) int32."""
    h, w = assign.shape
    a, b = _pixel_edges(assign)
    fa, fb = assign.ravel()[a], assign.ravel()[b]
    same = fa == fb
    g = coo_matrix((np.ones(int(same.sum()), np.int8), (a[same], b[same])), shape=(h * w, h * w))
    _, comp = connected_components(g, directed=False)
    sizes = np.bincount(comp)
    small = sizes < max(1, min_px)
    if small.any() and not small.all():
        # Each small piece takes the neighbour it shares the longest border with (one pass:
        # a piece whose neighbours are all small may stay small, which only costs accuracy).
        ca, cb = comp[a], comp[b]
        diff = ca != cb
        ca, cb = ca[diff], cb[diff]
        src = np.concatenate([ca, cb])
        dst = np.concatenate([cb, ca])
        sel = small[src] & ~small[dst]
        if sel.any():
            pair = src[sel].astype(np.int64) * (len(sizes) + 1) + dst[sel]
            uniq, cnt = np.unique(pair, return_counts=True)
            s_of, d_of = uniq // (len(sizes) + 1), uniq % (len(sizes) + 1)
            order = np.lexsort((-cnt, s_of))
            s_of, d_of = s_of[order], d_of[order]
            first = np.r_[True, s_of[1:] != s_of[:-1]]
            target = np.arange(len(sizes))
            target[s_of[first]] = d_of[first]
            comp = target[comp]
    _, out = np.unique(comp, return_inverse=True)
    return out.reshape(h, w).astype(np.int32)


def region_adjacency(regions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairs of 4-adjacent regions ``(a, b)``, ``a < b``, each once. Two (E,) int64 arrays."""
    a, b = _pixel_edges(regions)
    ra, rb = regions.ravel()[a].astype(np.int64), regions.ravel()[b].astype(np.int64)
    d = ra != rb
    lo, hi = np.minimum(ra[d], rb[d]), np.maximum(ra[d], rb[d])
    key = np.unique(lo * (int(regions.max()) + 1) + hi)
    return key // (int(regions.max()) + 1), key % (int(regions.max()) + 1)


# Orientation bins of line segments (image angle from the horizontal, degrees): near
# horizontal, near vertical, oblique. Vertical edges are the mark of facades; ground and sky
# carry few long straight lines, and on the ground they converge to a vanishing point (oblique).
LINE_BINS_DEG = ((0.0, 15.0), (75.0, 90.0), (15.0, 75.0))


def line_maps(gray: np.ndarray, min_length_px: float = 8.0) -> np.ndarray:
    """Rasterised LSD line segments by orientation bin (:data:`LINE_BINS_DEG`).

    Parameters
    ----------
    gray : (H, W) uint8

    Returns
    -------
    (3, H, W) float32, segment pixels (1 px wide) per bin.
    """
    h, w = gray.shape
    out = np.zeros((3, h, w), np.float32)
    lsd = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD)
    lines = lsd.detect(gray)[0]
    if lines is None:
        return out
    seg = lines.reshape(-1, 4)
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    ang = np.degrees(np.arctan2(np.abs(seg[:, 3] - seg[:, 1]), np.abs(seg[:, 2] - seg[:, 0])))
    for k, (lo, hi) in enumerate(LINE_BINS_DEG):
        sel = (length >= min_length_px) & (ang >= lo) & (ang <= hi if k == 1 else ang < hi)
        for x0, y0, x1, y1 in seg[sel]:
            cv2.line(out[k], (int(round(x0)), int(round(y0))), (int(round(x1)), int(round(y1))), 1.0, 1)
    return out


def _texture_bank(gray: np.ndarray) -> list[np.ndarray]:
    """Absolute responses of oriented derivative-of-Gaussian filters (Hoiem et al.'s DOOG
    bank in spirit): first derivatives at 0/45/90/135 degrees and a Laplacian, at 2 scales."""
    g = gray.astype(np.float32) / 255.0
    out = []
    for sigma in (1.0, 2.5):
        s = cv2.GaussianBlur(g, (0, 0), sigma)
        gx = cv2.Sobel(s, cv2.CV_32F, 1, 0, ksize=3)
        gy = cv2.Sobel(s, cv2.CV_32F, 0, 1, ksize=3)
        d1 = (gx + gy) * np.float32(0.70710677)
        d2 = (gx - gy) * np.float32(0.70710677)
        out += [np.abs(gx), np.abs(d1), np.abs(gy), np.abs(d2),
                np.abs(cv2.Laplacian(s, cv2.CV_32F, ksize=3))]
    return out


FEATURE_NAMES = (
    ["r", "g", "b", "L", "a", "bb", "L_std", "hue_cos", "hue_sin", "sat", "val", "val_std"]
    + [f"tex{k}_s{s}" for s in (1, 2) for k in ("0", "45", "90", "135", "lap")]
    + ["tex_dominant_vertical_edges", "tex_dominant_horizontal_edges"]
    + ["x_mean", "y_mean", "y_p10", "y_p90", "x_p10", "x_p90", "area", "bbox_aspect"]
    + ["lines_h", "lines_v", "lines_o", "lines_total"]
    + ["d_top_L", "d_top_a", "d_top_b", "d_bottom_L", "d_bottom_a", "d_bottom_b"]
    + ["nb_L", "nb_a", "nb_b", "nb_y_mean", "nb_lines_v", "nb_tex_s2"]
    + ["above_dL", "above_dy", "below_dL", "below_dy"]
)


def region_features(rgb: np.ndarray, regions: np.ndarray) -> np.ndarray:
    """Hoiem et al.'s per-region cues: colour (RGB, Lab, HSV), texture (filter-bank
    energies), position (normalised x, y and their percentiles, area, shape), straight lines
    by orientation, the colour difference to the image's top and bottom bands (sky and ground
    tend to look like them) and the mean of the adjacent regions' cues (context).

    Parameters
    ----------
    rgb : (H, W, 3) uint8
    regions : (H, W) int32, 0..R-1

    Returns
    -------
    (R, F) float32 in the order of :data:`FEATURE_NAMES`.
    """
    h, w = regions.shape
    R = int(regions.max()) + 1
    flat = regions.ravel()
    cnt = np.bincount(flat, minlength=R).astype(np.float64)
    cnt_safe = np.maximum(cnt, 1.0)

    def mean(v: np.ndarray) -> np.ndarray:
        return np.bincount(flat, v.ravel().astype(np.float64), minlength=R) / cnt_safe

    def std(v: np.ndarray, m: np.ndarray) -> np.ndarray:
        return np.sqrt(np.maximum(mean(v.astype(np.float64) ** 2) - m ** 2, 0.0))

    f = rgb.astype(np.float32) / 255.0
    lab = cv2.cvtColor(rgb, cv2.COLOR_RGB2LAB).astype(np.float32)
    lab[..., 0] *= 100.0 / 255.0
    lab[..., 1:] -= 128.0
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV_FULL).astype(np.float32)
    hue = hsv[..., 0] * (2 * np.pi / 256.0)
    sat, val = hsv[..., 1] / 255.0, hsv[..., 2] / 255.0
    cols = [mean(f[..., 0]), mean(f[..., 1]), mean(f[..., 2])]
    L, A, B = mean(lab[..., 0]), mean(lab[..., 1]), mean(lab[..., 2])
    vm = mean(val)
    cols += [L, A, B, std(lab[..., 0], L), mean(np.cos(hue) * sat), mean(np.sin(hue) * sat), mean(sat),
             vm, std(val, vm)]
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    bank = _texture_bank(gray)
    tex = [mean(b) for b in bank]
    # Which orientation dominates per pixel (scale 1): the share of pixels whose strongest
    # derivative is horizontal (|gx|, a vertical edge) or vertical (|gy|, a horizontal edge).
    dom = np.argmax(np.stack(bank[:4]), 0)
    strong = np.max(np.stack(bank[:4]), 0) > 0.02
    tex += [mean((dom == 0) & strong), mean((dom == 2) & strong)]
    ys, xs = np.mgrid[0:h, 0:w]
    yn, xn = ys / max(h - 1, 1), xs / max(w - 1, 1)
    ym, xm = mean(yn), mean(xn)
    yq = _region_percentiles(flat, yn.ravel(), R, (0.1, 0.9))
    xq = _region_percentiles(flat, xn.ravel(), R, (0.1, 0.9))
    bh = yq[:, 1] - yq[:, 0] + 1.0 / h
    bw = xq[:, 1] - xq[:, 0] + 1.0 / w
    pos = [xm, ym, yq[:, 0], yq[:, 1], xq[:, 0], xq[:, 1], cnt / (h * w), np.log(bw * w / (bh * h))]
    lm = line_maps(gray)
    scale = np.sqrt(cnt_safe)  # segment pixels per region side: a density that ignores size
    lines = [np.bincount(flat, lm[k].ravel(), minlength=R) / scale for k in range(3)]
    lines.append(lines[0] + lines[1] + lines[2])
    band = max(1, h // 10)
    top = lab[:band].reshape(-1, 3).mean(0)
    bottom = lab[-band:].reshape(-1, 3).mean(0)
    ctx = [L - top[0], A - top[1], B - top[2], L - bottom[0], A - bottom[1], B - bottom[2]]
    own = np.column_stack(cols + tex + pos + lines + ctx)
    # Context: the mean of the adjacent regions' colour, height, vertical lines and texture.
    ea, eb = region_adjacency(regions)
    nb_cols = [np.column_stack([L, A, B, ym, lines[1], tex[5 + 2]])]
    nb_src = nb_cols[0]
    nb_sum = np.zeros_like(nb_src)
    np.add.at(nb_sum, ea, nb_src[eb])
    np.add.at(nb_sum, eb, nb_src[ea])
    deg = np.bincount(ea, minlength=R) + np.bincount(eb, minlength=R)
    nb = np.where(deg[:, None] > 0, nb_sum / np.maximum(deg, 1)[:, None], nb_src)
    # The regions just above and below (the adjacent region whose centre is highest /
    # lowest): a facade has sky or more facade above it and ground below; sky has sky above.
    src, dst = np.concatenate([ea, eb]), np.concatenate([eb, ea])
    above, below = np.arange(R), np.arange(R)
    if len(src):
        dy = ym[dst] - ym[src]
        order = np.lexsort((dy, src))
        src, dst, dy = src[order], dst[order], dy[order]
        first = np.r_[True, src[1:] != src[:-1]]
        last = np.r_[src[1:] != src[:-1], True]
        up = first & (dy < 0)
        dn = last & (dy > 0)
        above[src[up]] = dst[up]
        below[src[dn]] = dst[dn]
    rel = [L[above] - L, ym[above] - ym, L[below] - L, ym[below] - ym]
    return np.column_stack([own, nb, np.column_stack(rel)]).astype(np.float32)


def _region_percentiles(flat: np.ndarray, v: np.ndarray, R: int, qs: tuple[float, ...]) -> np.ndarray:
    """(R, len(qs)) percentiles of ``v`` within each region (one sort of all pixels)."""
    order = np.lexsort((v, flat))
    fs, vs = flat[order], v[order]
    start = np.searchsorted(fs, np.arange(R))
    end = np.searchsorted(fs, np.arange(R), side="right")
    n = np.maximum(end - start, 1)
    out = np.empty((R, len(qs)))
    for j, q in enumerate(qs):
        idx = np.minimum(start + (q * (n - 1)).astype(int), len(vs) - 1)
        out[:, j] = vs[idx]
    return out


def region_labels(labels: np.ndarray, regions: np.ndarray, n_classes: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Majority class of each region and its pixel count.

    Parameters
    ----------
    labels : (H, W) uint8 per-pixel classes
    regions : (H, W) int32

    Returns
    -------
    majority : (R,) int64; pixels : (R,) int64
    """
    R = int(regions.max()) + 1
    counts = np.bincount(regions.ravel().astype(np.int64) * n_classes + labels.ravel(),
                         minlength=R * n_classes).reshape(R, n_classes)
    return counts.argmax(1), counts.sum(1)
