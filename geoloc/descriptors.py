"""Scene descriptors for im2gps-style geolocation (pure cores: arrays in, vectors out).

im2gps (Hays & Efros, CVPR 2008) matched a photo against millions of geotagged photos with a
handful of global scene descriptors, each compared with its own distance and normalised so
that every descriptor counts equally:

* **Gist** (Oliva & Torralba 2001, the LMgist reference code): the image is resized and
  centre-cropped to 256 x 256, log-transformed and contrast-normalised ("prefiltered"), then
  filtered by a bank of Gabor filters (4 scales x 8 orientations) in the frequency domain; the
  filter-output magnitudes are averaged on a 4 x 4 grid (5 x 5 as in im2gps on request), per
  colour channel: 4 * 8 * 16 * 3 = 1,536 values.
* **Tiny image** (Torralba et al. 2008): 16 x 16 colour, zero mean, unit norm (768 values).
* **Lab colour histogram**: 4 x 14 x 14 joint bins over L*, a*, b* (784 values, sum 1).
* **Texton histogram** (option): im2gps used 512 textons of a learned filter-bank dictionary;
  placemine uses a data-free texton code instead, the 8-neighbour local binary pattern (Ojala
  et al. 2002) at radii 1 and 2 (2 x 256 bins, sum 1), so no codebook has to be learned and
  stored.
* **Line histogram** (option): straight segments from OpenCV's LSD, binned by orientation (8)
  and log length (6), weighted by length (48 values, sum 1).

Every function takes an ``(H, W, 3) uint8`` RGB array; :func:`describe_image` decodes nothing.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

#: Descriptor kinds, their length and how they are compared (see geoloc.knn).
KINDS: dict[str, dict] = {
    "gist": {"dims": 4 * 8 * 16 * 3, "metric": "l2"},
    "gist_5x5": {"dims": 4 * 8 * 25 * 3, "metric": "l2"},
    "tiny": {"dims": 16 * 16 * 3, "metric": "l2"},
    "lab": {"dims": 4 * 14 * 14, "metric": "chi2"},
    "texton": {"dims": 2 * 256, "metric": "chi2"},
    "lines": {"dims": 8 * 6, "metric": "chi2"},
}
# The kinds described and searched by default, and their weights in the combined distance
# (IndexConfig.weights = None): chosen on the Im2GPS3k tune authors (bench/geoloc_real.py,
# five-fold cross-validation over the non-report authors, 2,545 queries: gist_5x5 + tiny + lab
# + texton + lines weighted 2, 1, 2, 1, 1 put 12.69 % within 750 km with the vote estimator
# against 11.32 % for gist + tiny + lab). The extra kinds cost 23 % more describe time (46.5
# against 37.9 ms a photo).
DEFAULT_KINDS: tuple[str, ...] = ("gist_5x5", "tiny", "lab", "texton", "lines")
KIND_WEIGHTS: dict[str, float] = {"gist_5x5": 2.0, "lab": 2.0}


def parse_kinds(value: str | tuple[str, ...]) -> tuple[str, ...]:
    """``"gist, tiny"`` -> ``('gist', 'tiny')``, every kind known (``ValueError`` otherwise)."""
    kinds = tuple(k.strip() for k in value.split(",") if k.strip()) if isinstance(value, str) else tuple(value)
    bad = [k for k in kinds if k not in KINDS]
    if bad or not kinds:
        raise ValueError(f"unknown kind(s) {', '.join(bad) or '(none)'}; known: {', '.join(KINDS)}")
    return kinds

GIST_SIZE = 256
GIST_SCALES = 4
GIST_ORIENTATIONS = 8
# LMgist's prefilter cut-off, in cycles per image.
GIST_PREFILTER_FC = 4.0


# --- Gist ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Scale:
    size: int                 # side of the cropped spectrum the scale is evaluated on
    index: np.ndarray         # (size,) int: rows/cols of the full unshifted spectrum kept
    filters: np.ndarray       # (orientations, size, size, 2) float32 transfer functions, repeated
                              #   over (re, im) so the product is a plain same-shape multiply
    pool: np.ndarray          # (grid, size) float32 cell-averaging matrix


def missing_kinds(image_ids: Iterable[int], done: Mapping[int, Iterable[str]], kinds: Sequence[str],
                  failed: Iterable[int] = ()) -> list[tuple[int, tuple[str, ...]]]:
    """Which descriptors each image still lacks (the work of ``placemine describe``).

    Parameters
    ----------
    image_ids : iterable of int
        The images to describe, in the order the work is done.
    done : dict image_id -> kinds stored
    kinds : the kinds asked for
    failed : images whose earlier attempt failed; passed over (unless the caller retries
        them by leaving them out)

    Returns
    -------
    list of (image_id, kinds missing)
        Only images missing at least one kind; a kind keeps its order in ``kinds``.
    """
    failed = set(failed)
    out = []
    for iid in image_ids:
        if iid in failed:
            continue
        have = done.get(iid, ())
        missing = tuple(k for k in kinds if k not in have)
        if missing:
            out.append((iid, missing))
    return out


def _pool_matrix(size: int, grid: int) -> np.ndarray:
    """(grid, size) weights averaging ``size`` samples into ``grid`` equal cells (fractional edges)."""
    edges = np.linspace(0.0, size, grid + 1)
    lo, hi = edges[:-1, None], edges[1:, None]
    px = np.arange(size)[None, :]
    overlap = np.clip(np.minimum(hi, px + 1) - np.maximum(lo, px), 0.0, 1.0)
    return (overlap / overlap.sum(axis=1, keepdims=True)).astype(np.float32)


@lru_cache(maxsize=8)
def gabor_bank(size: int = GIST_SIZE, scales: int = GIST_SCALES,
               orientations: int = GIST_ORIENTATIONS, grid: int = 4) -> tuple[_Scale, ...]:
    """The LMgist Gabor bank as frequency-domain transfer functions, one entry per scale.

    LMgist's filter ``s, o`` is ``exp(-3.5 (f / f0 - 1)^2 - 2 pi (theta - theta_o)^2)`` with
    ``f0 = 0.3 / 1.85^s`` cycles per pixel and ``theta_o = pi o / orientations`` (one-sided,
    so the output is complex and its magnitude is the local energy envelope). A filter is
    negligible beyond ``2.2 f0`` (``exp(-5)``), so coarse scales are evaluated on a cropped
    spectrum: the inverse FFT is smaller and the output is the same envelope sampled coarser,
    which the grid averaging does not notice. That makes the bank ~2.5x cheaper than 32
    full-size inverse FFTs.
    """
    out = []
    for s in range(scales):
        f0 = 0.3 / 1.85 ** s
        m = 2 * int(np.ceil(2.2 * f0 * size))
        # an FFT-friendly even size (184 = 8 * 23 is slower than 256)
        while m < size and (cv2.getOptimalDFTSize(m) != m or m % 2):
            m += 1
        m = min(size, m)
        half = m // 2
        index = np.r_[0:half, size - half:size] if m < size else np.arange(size)
        # frequencies of the kept bins, in cycles per pixel of the full-size image
        f = np.fft.fftfreq(size)[index]
        fy, fx = np.meshgrid(f, f, indexing="ij")
        fr = np.hypot(fx, fy)
        ang = np.arctan2(fy, fx)
        filt = np.empty((orientations, m, m, 2), np.float32)
        # LMgist: param(3) = 16 n_o^2 / 32^2 (1 for 8 orientations)
        ang_k = 16.0 * orientations ** 2 / 32.0 ** 2
        for o in range(orientations):
            t = ang - np.pi * o / orientations
            t = (t + np.pi) % (2 * np.pi) - np.pi
            filt[o, :, :, :] = np.exp(-10 * 0.35 * (fr / f0 - 1) ** 2 - 2 * ang_k * np.pi * t ** 2)[:, :, None]
        out.append(_Scale(size=m, index=index, filters=filt, pool=_pool_matrix(m, grid)))
    return tuple(out)


def resize_crop_square(image: np.ndarray, size: int) -> np.ndarray:
    """Resize so the shorter side is ``size`` and centre-crop to ``size x size`` (LMgist's imresizecrop)."""
    h, w = image.shape[:2]
    s = size / min(h, w)
    nh, nw = max(size, round(h * s)), max(size, round(w * s))
    interp = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR
    r = cv2.resize(image, (nw, nh), interpolation=interp)
    y0, x0 = (nh - size) // 2, (nw - size) // 2
    return r[y0:y0 + size, x0:x0 + size]


def gist_prefilter(image: np.ndarray, fc: float = GIST_PREFILTER_FC) -> np.ndarray:
    """LMgist's prefilter: log intensities, high-pass, divide by local contrast.

    Parameters
    ----------
    image : (n, n, C) or (n, n) array, values in [0, 255]

    Returns
    -------
    (n, n, C) float32
    """
    img = np.log1p(np.asarray(image, np.float32))
    if img.ndim == 2:
        img = img[:, :, None]
    n = img.shape[0]
    gf = _prefilter_gain(n, fc)
    # LMgist's Gaussian low-pass exp(-f^2 / s1^2) in the frequency domain (periodic borders,
    # as LMgist's FFT after its 5 px symmetric pad); cheaper than a 97-tap spatial blur.
    out = np.empty_like(img)
    for c in range(img.shape[2]):
        out[:, :, c] = img[:, :, c] - _lowpass(img[:, :, c], gf)
    local = _lowpass(np.mean(out, axis=2) ** 2, gf)
    return (out / (0.2 + np.sqrt(np.abs(local)))[:, :, None]).astype(np.float32)


@lru_cache(maxsize=4)
def _prefilter_gain(n: int, fc: float) -> np.ndarray:
    s1 = fc / np.sqrt(np.log(2.0))
    f = np.fft.fftfreq(n) * n  # cycles per image
    g = np.exp(-(f[:, None] ** 2 + f[None, :] ** 2) / s1 ** 2).astype(np.float32)
    return np.ascontiguousarray(np.repeat(g[:, :, None], 2, axis=2))


def _lowpass(channel: np.ndarray, gain: np.ndarray) -> np.ndarray:
    spec = cv2.dft(np.ascontiguousarray(channel, np.float32), flags=cv2.DFT_COMPLEX_OUTPUT)
    return cv2.idft(spec * gain, flags=cv2.DFT_SCALE | cv2.DFT_REAL_OUTPUT)


def gist(image: np.ndarray, grid: int = 4, size: int = GIST_SIZE, colour: bool = True) -> np.ndarray:
    """Gist descriptor of a photo.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB (or (H, W) grey)
    grid : int
        Cells per side for averaging the filter energies (4, or 5 as in im2gps).
    size : int
        Side of the square the image is resized and cropped to.
    colour : bool
        One Gist per RGB channel (True) or of the grey image.

    Returns
    -------
    (channels * scales * orientations * grid * grid,) float32
        Ordered channel, scale, orientation, cell row, cell column.
    """
    return gist_grids(image, (grid,), size, colour)[grid]


@lru_cache(maxsize=32)
def _pool_cached(size: int, grid: int) -> np.ndarray:
    return _pool_matrix(size, grid)


def gist_grids(image: np.ndarray, grids: tuple[int, ...] = (4,), size: int = GIST_SIZE,
               colour: bool = True) -> dict[int, np.ndarray]:
    """Gist pooled on several grids from one pass of the filter bank (see :func:`gist`).

    Returns
    -------
    dict grid -> (channels * scales * orientations * grid * grid,) float32
    """
    if image.ndim == 3 and not colour:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    sq = resize_crop_square(image, size)
    pre = gist_prefilter(sq)
    bank = gabor_bank(size, GIST_SCALES, GIST_ORIENTATIONS, grids[0])
    feats: dict[int, list] = {g: [] for g in grids}
    norm = 1.0 / float(size * size)
    for c in range(pre.shape[2]):
        spec = cv2.dft(np.ascontiguousarray(pre[:, :, c]), flags=cv2.DFT_COMPLEX_OUTPUT)
        for sc in bank:
            crop = spec[np.ix_(sc.index, sc.index)] if sc.size < size else spec
            prod = crop[None] * sc.filters          # (orientations, m, m, 2), all filters at once
            for o in range(prod.shape[0]):
                cv2.idft(prod[o], dst=prod[o])      # unscaled (amplitude * m^2), in place
            mags = np.abs(prod.view(np.complex64)[..., 0])
            for g in grids:
                pool = _pool_cached(sc.size, g)
                feats[g].append(np.matmul(np.matmul(pool, mags), pool.T).reshape(-1) * norm)
    return {g: np.concatenate(f).astype(np.float32) for g, f in feats.items()}


# --- tiny image, colour, texture, lines ------------------------------------------------------


def tiny_image(image: np.ndarray, side: int = 16) -> np.ndarray:
    """16 x 16 colour thumbnail, zero mean and unit norm (the 80M tiny images normalisation).

    Returns
    -------
    (side * side * 3,) float32, ordered row, column, RGB.
    """
    t = cv2.resize(image, (side, side), interpolation=cv2.INTER_AREA).astype(np.float32)
    t = t.reshape(-1) - t.mean()
    n = float(np.linalg.norm(t))
    return (t / n if n > 1e-6 else t).astype(np.float32)


# a* and b* ranges reached by sRGB colours (OpenCV float Lab); L* is 0..100.
_LAB_RANGES = ((0.0, 100.0001), (-86.2, 98.3), (-107.9, 94.5))


def lab_histogram(image: np.ndarray, bins: tuple[int, int, int] = (4, 14, 14)) -> np.ndarray:
    """Joint L*a*b* histogram (4 x 14 x 14 bins as in im2gps), summing to 1.

    Returns
    -------
    (prod(bins),) float32
    """
    lab = cv2.cvtColor(image.astype(np.float32) / 255.0, cv2.COLOR_RGB2Lab).reshape(-1, 3)
    idx = np.zeros(len(lab), np.int64)
    for ch, ((lo, hi), nb) in enumerate(zip(_LAB_RANGES, bins, strict=True)):
        b = np.clip(((lab[:, ch] - lo) / (hi - lo) * nb).astype(np.int64), 0, nb - 1)
        idx = idx * nb + b
    h = np.bincount(idx, minlength=int(np.prod(bins))).astype(np.float32)
    return h / max(h.sum(), 1.0)


def texton_histogram(image: np.ndarray) -> np.ndarray:
    """Local-binary-pattern texton histogram at radii 1 and 2 (2 x 256 bins, sum 1).

    Returns
    -------
    (512,) float32
    """
    g = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.int16) if image.ndim == 3 else image.astype(np.int16)
    hists = []
    for r in (1, 2):
        c = g[r:-r, r:-r]
        h, w = c.shape
        code = np.zeros(c.shape, np.int64)
        offs = [(-r, -r), (-r, 0), (-r, r), (0, r), (r, r), (r, 0), (r, -r), (0, -r)]
        for bit, (dy, dx) in enumerate(offs):
            nb = g[r + dy:r + dy + h, r + dx:r + dx + w]
            code |= (nb >= c).astype(np.int64) << bit
        hists.append(np.bincount(code.ravel(), minlength=256).astype(np.float32))
    hv = np.concatenate(hists)
    return hv / max(hv.sum(), 1.0)


def line_histogram(image: np.ndarray, orientations: int = 8, length_bins: int = 6) -> np.ndarray:
    """Length-weighted histogram of LSD line segments by orientation and log length (sum 1).

    Lengths are relative to the shorter image side, binned logarithmically from 2 % to 100 %
    (longer segments go to the last bin). A photo without segments gives all zeros.

    Returns
    -------
    (orientations * length_bins,) float32
    """
    g = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
    lines = cv2.createLineSegmentDetector().detect(g)[0]
    out = np.zeros((orientations, length_bins), np.float32)
    if lines is None or len(lines) == 0:
        return out.reshape(-1)
    seg = lines.reshape(-1, 4).astype(np.float64)
    dx, dy = seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]
    length = np.hypot(dx, dy)
    theta = np.mod(np.arctan2(dy, dx), np.pi)
    ob = np.minimum((theta / np.pi * orientations).astype(np.int64), orientations - 1)
    rel = np.maximum(length / min(g.shape[:2]), 1e-6)
    lb = np.clip((np.log(rel / 0.02) / np.log(1 / 0.02) * length_bins).astype(np.int64), 0, length_bins - 1)
    np.add.at(out, (ob, lb), length.astype(np.float32))
    return (out / max(out.sum(), 1e-6)).reshape(-1)


# --- all at once -----------------------------------------------------------------------------

# Side the photo is brought to (shorter side) before the colour/texture/line descriptors, so
# they do not depend on the camera's resolution.
WORK_SIDE = 256


def describe_image(image: np.ndarray, kinds: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Every requested descriptor of one photo.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB, any size
    kinds : tuple of str
        Keys of :data:`KINDS`.

    Returns
    -------
    dict kind -> (KINDS[kind]['dims'],) float32
    """
    unknown = [k for k in kinds if k not in KINDS]
    if unknown:
        raise ValueError(f"unknown descriptor kind(s): {', '.join(unknown)} (known: {', '.join(KINDS)})")
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    h, w = image.shape[:2]
    s = WORK_SIDE / min(h, w)
    work = image if abs(s - 1) < 1e-3 else cv2.resize(
        image, (max(1, round(w * s)), max(1, round(h * s))),
        interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    out: dict[str, np.ndarray] = {}
    grids = tuple(g for g, k in ((4, "gist"), (5, "gist_5x5")) if k in kinds)
    if grids:  # both grids come from one pass of the filter bank
        g = gist_grids(work, grids)
        out.update({("gist" if n == 4 else "gist_5x5"): v for n, v in g.items()})
    for k in kinds:
        if k.startswith("gist"):
            continue
        elif k == "tiny":
            out[k] = tiny_image(work)
        elif k == "lab":
            out[k] = lab_histogram(work)
        elif k == "texton":
            out[k] = texton_histogram(work)
        elif k == "lines":
            out[k] = line_histogram(work)
    return out
