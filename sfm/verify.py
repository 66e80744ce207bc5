"""Geometric verification of putative matches (pure core of `placemine match`).

COLMAP's two-view estimator (F by 8-point inside LO-RANSAC, E when both photos carry an EXIF
focal length, H for planar scenes and pure rotations, through :mod:`sfm.colmap`), after a
cheap F/H screen that rejects most unrelated pairs and a RANSAC trial cap past which a pair
can no longer verify, and an a-contrario test of the inlier count. :func:`match_group` is the
executor's task: a group of pairs with their images' features, no store.
"""

from __future__ import annotations

import functools
import math
import threading
import zlib
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from index.config import setting
from sfm import colmap_estimators
from sfm.colmap import CameraSpec
from sfm.nn import NN_METHODS, DescriptorIndex, _match_indexed, prepare_descriptors, ratio_matches

# COLMAP's RANSAC defaults (TwoViewGeometryOptions): the confidence and the safety factor its
# adaptive stopping rule multiplies the trial count by, and the trial floor.
RANSAC_CONFIDENCE = 0.999
RANSAC_TRIALS_MULTIPLIER = 3.0
RANSAC_MIN_TRIALS = 100


@dataclass(frozen=True)
class MatchConfig:
    """Settings of matching and verification.

    Parameters
    ----------
    ratio : float
        Lowe's ratio test on descriptor distances (0.8 as in Lowe 2004 and COLMAP; Photo
        Tourism used 0.6).
    mutual : bool
        Keep a match only if each feature is the other's nearest neighbour.
    root_sift : bool
        Compare RootSIFT (Hellinger) instead of raw SIFT: more correct matches at one ratio.
    nn : {'ivf', 'ivf-faiss', 'exact'}
        Nearest-neighbour search. ``'exact'``: brute force (faiss, one GEMM per pair).
        ``'ivf'``: an inverted file (faiss k-means lists) over each image's descriptors,
        built once per image and reused by its pairs, probing ``ivf_nprobe`` of its lists --
        approximate, as COLMAP's CPU matcher (faiss since 3.12; FLANN kd-trees before, and
        Photo Tourism's ANN kd-tree). Its cost per pair grows with Na + Nb, not Na x Nb, with
        >= 99 % of the exact matches (``bench/results/sfm_match_speed.json``); each list is scored
        against the queries probing it in one matrix product (:class:`sfm.nn.DescriptorIndex`).
        ``'ivf-faiss'``: the same inverted file searched by faiss's ``IndexIVFFlat`` (the
        matcher before; slower per query). The mutual check is exact either way.
    ivf_points_per_list : int
        Descriptors per inverted list (an image of N features gets N / this many lists).
    ivf_nprobe : int
        Lists visited per query (images with at most ``2 * ivf_nprobe`` lists are searched
        exactly).
    min_two_view_inliers : int
        A pair is verified when its model has at least this many RANSAC inliers (Photo
        Tourism and COLMAP use 15-16).
    max_nfa : float, optional
        A verified pair's inliers must also be more than chance would give: the a-contrario
        number of false alarms (:func:`log10_nfa`, Moisan & Stival 2004) of its inliers among
        its putative matches must stay below this (1: the classical threshold). Fifteen
        inliers among 35 putative matches is what a random epipolar geometry fits on
        unrelated photos of repeated texture (1,069 of 5,416 exhaustively verified pairs of
        a 310-photo synthetic collection, 465 of them between places in different regions,
        all 15-17 UNCALIBRATED F inliers); 15 among 15 is not. ``None`` turns the test off
        (COLMAP's rule: the inlier count alone).
    max_error_px : float
        RANSAC inlier threshold (epipolar / transfer error, pixels of the full-res image;
        COLMAP's default 4 px suits full-resolution SIFT).
    max_trials : int
        RANSAC iteration cap.
    min_trials : int
        RANSAC trials run before its stopping rule may end a pair's estimate (COLMAP's floor is
        100), in COLMAP's two-view estimator (its E, F and H RANSACs) and in the screen's first
        pass. The stopping rule alone asks for a handful of trials once a model explains most
        putative matches (3 for a 5-point sample at 97 % inliers, the median synthetic pair),
        and each trial past it only re-finds that model: on 150 verified pairs of the
        5,000-photo synthetic collection the estimator took 15.5 ms per pair at 100 and 8.9 ms
        at 25, for 0.03 % fewer inliers. Pairs with few inliers run far more trials than
        either floor (:func:`ransac_trial_cap`), so the floor only matters for good pairs.
        25 against 100 (``bench/results/match_trials.json``, one run): the match stage of a 500-photo
        synthetic collection 0.856x the wall time, the same 4,803 verified pairs; the 200
        real tuning pairs the same 64 verified pairs and 26,281 inliers; 360 validation pairs
        (reported only) the same 244 verified pairs, 0.04 % fewer inliers, 0.95x the CPU.
    adaptive_trials : bool
        Also cap a pair's RANSAC trials at what COLMAP's own stopping rule would run once a
        model with the fewest inliers that can verify (:func:`required_inliers`) is found
        (see :func:`ransac_trial_cap`): a pair of few putative matches stops as soon as it can
        no longer verify.
    screen : bool
        Before COLMAP's two-view estimator, run only its F and H RANSACs
        (:func:`sfm.colmap_estimators.screen_two_view`, ~10x cheaper) and reject the pair when neither
        reaches the inliers it needs to verify (:func:`required_inliers`:
        ``min_two_view_inliers``, or more where the a-contrario test asks for more) -- for an
        uncalibrated pair COLMAP's own outcome, as its estimator runs the same F and H RANSACs.
        Most candidate pairs fail verification (79 % at 226 real photos) and each failure used
        to cost the full estimator (E, F and H to ``max_trials``). The screen first runs
        COLMAP's minimum of 100 trials and stops there when they already find the inliers (a
        pair of good inlier ratio), else runs to the trial cap: a rejection always comes from
        the full screen.
    screen_trials_multiplier : float
        The screen's trial cap is :func:`ransac_trial_cap` with this safety factor instead of
        COLMAP's 3: the screen then misses a model of exactly the required inlier ratio with
        probability ``(1 - 0.999) ** multiplier`` (1e-3 at 1), and one of 1.2x that ratio with
        probability ~1e-11, since the chance of drawing an all-inlier 7-point sample grows as
        the ratio's seventh power. A pair that fails runs the whole cap (10,000 F trials for 44
        putatives needing 18 inliers at 3), and half the synthetic benchmark's candidate pairs
        fail; 3 gives COLMAP's outcome exactly.
    screen_margin_calibrated : int
        When both photos have a focal prior COLMAP also fits E (5-point samples find a
        low-inlier-ratio model sooner than F's 7-point ones), so such a pair is screened out
        only below ``required_inliers - screen_margin_calibrated`` F/H inliers.
    chunk_pairs : int
        Pairs per committed chunk.
    group_pairs : int
        Pairs per worker task (they share one transfer of their images' features and the
        first image's nearest-neighbour index).
    cache_mb : float
        Memory per worker process for prepared descriptors and search indexes kept across
        its tasks (least recently used first out; 0: none). A photo is in many pairs, and
        pairs of one photo fall in several groups: without it, its descriptors were prepared
        again in each group and its index rebuilt. The entries are keyed by the photo's id,
        a checksum of its descriptors and the settings they depend on, so a cached one is
        the one that would be built.
    seed : int
        RANSAC and k-means seed (same config + same data = same matches).
    """

    ratio: float = setting(0.8, "Lowe's ratio test (Photo Tourism used 0.6).", min=0, max=1, min_open=True)
    mutual: bool = setting(True, "Keep a match only if each feature is the other's nearest neighbour.")
    root_sift: bool = setting(True, "Compare RootSIFT (Hellinger) descriptors instead of raw SIFT.")
    nn: str = setting("ivf", "Descriptor search: an inverted file per photo scored by matrix products, the "
                             "same searched by faiss (ivf-faiss), or brute force; the mutual check stays "
                             "exact.", choices=NN_METHODS)
    ivf_points_per_list: int = setting(64, "Descriptors per inverted list of --nn ivf.", min=1)
    ivf_nprobe: int = setting(8, "Inverted lists visited per descriptor with --nn ivf.", min=1)
    min_two_view_inliers: int = setting(15, "RANSAC inliers a verified pair needs.",
                                        flags=("--min-two-view-inliers", "--min-inliers"), min=5)
    max_nfa: float | None = setting(
        1.0, "A verified pair's inliers must be this unlikely by chance too: a-contrario number of "
             "false alarms below this.", min=0, min_open=True,
        none_flag=("--no-nfa", "Verify on the inlier count alone (COLMAP's rule)."))
    max_error_px: float = setting(4.0, "RANSAC threshold in pixels.", flags=("--max-error", "--max-error-px"),
                                  min=0, min_open=True)
    max_trials: int = setting(10000, "RANSAC iteration cap.", min=RANSAC_MIN_TRIALS)
    min_trials: int = setting(25, "RANSAC trials before its stopping rule may end a pair's estimate "
                                  "(COLMAP: 100).", min=1)
    adaptive_trials: bool = setting(True, "Stop a pair's RANSAC once it can no longer verify (COLMAP's "
                                          "stopping rule).")
    screen: bool = setting(True, "Reject a pair early when neither F nor H reaches the inliers.")
    screen_trials_multiplier: float = setting(1.0, "Safety factor of the screen's RANSAC trial cap (COLMAP's "
                                                   "stopping rule uses 3).", min=0, min_open=True)
    screen_margin_calibrated: int = setting(2, "Screening margin of pairs with focal priors (in inliers).",
                                            min=0)
    chunk_pairs: int = setting(256, "Pairs per committed chunk.", flags=("--chunk",), min=1)
    group_pairs: int = setting(16, "Pairs per worker task (they share one transfer of features).", min=1)
    cache_mb: float = setting(128.0, "Memory per worker for descriptors and search indexes reused across "
                                     "tasks (0: none).", min=0)
    seed: int = setting(0, "RANSAC seed.")

    def __post_init__(self):
        if not 0 < self.ratio <= 1:
            raise ValueError("ratio must be in (0, 1]")
        if self.nn not in NN_METHODS:
            raise ValueError(f"unknown nn method {self.nn!r}; choose one of {', '.join(NN_METHODS)}")
        if self.ivf_points_per_list < 1 or self.ivf_nprobe < 1:
            raise ValueError("ivf_points_per_list and ivf_nprobe must be positive")
        if self.min_two_view_inliers < 5:
            raise ValueError("min_two_view_inliers must be at least 5 (the 5-point solver's sample)")
        if self.max_nfa is not None and not self.max_nfa > 0:
            raise ValueError("max_nfa must be positive (or None)")
        if self.max_trials < RANSAC_MIN_TRIALS:
            raise ValueError(f"max_trials must be at least {RANSAC_MIN_TRIALS} (COLMAP's minimum)")
        if not 1 <= self.min_trials <= self.max_trials:
            raise ValueError("min_trials must be in [1, max_trials]")
        if self.chunk_pairs < 1 or self.group_pairs < 1:
            raise ValueError("chunk_pairs and group_pairs must be positive")
        if not self.cache_mb >= 0:
            raise ValueError("cache_mb must be >= 0")


def log10_nfa(n_putative, n_inliers, width_px, height_px, max_error_px: float, sample_size: int = 7):
    """log10 of the a-contrario number of false alarms of a two-view model's inliers.

    Moisan & Stival (2004): under the background model where the ``n`` putative matches of
    image b fall uniformly and independently, a match lies within ``max_error_px`` of its
    epipolar line with probability ``alpha = 2 * max_error_px * diagonal / area``, and the
    expected number of models supported by ``k`` of ``n`` matches that well is

        NFA = (n - s) * C(n, k) * C(k, s) * alpha ** (k - s),   s = 7 (the F solver's sample).

    The epipolar constraint is the weakest of the three models (E and H inliers satisfy an
    F too), so the test is conservative for E and H pairs. NFA < 1 means the inliers are
    unlikely by chance; the fixed threshold (rather than the inliers' own residuals) makes
    it a function of the counts alone.

    Parameters
    ----------
    n_putative, n_inliers : int or (P,) int
    width_px, height_px : int or (P,) int
        Size of the image the distances are measured in (use the larger ``alpha`` of the two
        images for a symmetric test).
    max_error_px : float

    Returns
    -------
    float or (P,) float64 (``-inf`` never; ``+inf`` when ``n_inliers <= s``)
    """
    n = np.asarray(n_putative, np.float64)
    k = np.asarray(n_inliers, np.float64)
    w = np.asarray(width_px, np.float64)
    h = np.asarray(height_px, np.float64)
    alpha = np.minimum(2.0 * max_error_px * np.hypot(w, h) / (w * h), 1.0)
    s = float(sample_size)

    def log_choose(a, b):
        return _lgamma(a + 1) - _lgamma(b + 1) - _lgamma(a - b + 1)

    with np.errstate(divide="ignore", invalid="ignore"):
        ln = (np.log(np.maximum(n - s, 1.0)) + log_choose(n, k) + log_choose(k, s)
              + (k - s) * np.log(alpha))
    out = np.where(k > s, ln / np.log(10.0), np.inf)
    return float(out) if out.ndim == 0 else out


def _lgamma(x: np.ndarray) -> np.ndarray:
    """log Gamma elementwise (float64). ``math.lgamma`` per value: the arrays are a chunk of
    pairs at most, and importing scipy.special cost a cold `placemine query` 0.3-0.7 s."""
    x = np.asarray(x, np.float64)
    return np.frompyfunc(math.lgamma, 1, 1)(x).astype(np.float64) if x.ndim else np.float64(math.lgamma(x))


def significant(n_putative, n_inliers, cam_a: CameraSpec, cam_b: CameraSpec, cfg: MatchConfig):
    """Whether a pair's inliers pass the ``max_nfa`` test (always True when it is off)."""
    if cfg.max_nfa is None:
        return True
    nfa = max(log10_nfa(n_putative, n_inliers, c.width, c.height, cfg.max_error_px) for c in (cam_a, cam_b))
    return bool(nfa < np.log10(cfg.max_nfa))


def required_inliers(n_putative: int, cam_a: CameraSpec, cam_b: CameraSpec, cfg: MatchConfig) -> int:
    """The fewest RANSAC inliers with which a pair of ``n_putative`` matches can verify.

    ``min_two_view_inliers``, or more where the a-contrario test (:func:`significant`) turns
    down that many inliers among so many putative matches (15 of 46 is chance level on
    1024 x 768 photos; 17 is not). ``n_putative + 1`` when no count passes. The screen and
    the RANSAC trial cap use it: a pair whose F / H RANSAC cannot reach it would be
    estimated in full only to fail the test.
    """
    need = int(cfg.min_two_view_inliers)
    if cfg.max_nfa is None or n_putative < need:
        return need
    thr = float(np.log10(cfg.max_nfa))
    return max(need, *(_min_significant(int(n_putative), int(c.width), int(c.height), float(cfg.max_error_px), thr)
                       for c in (cam_a, cam_b)))


@functools.lru_cache(maxsize=8192)
def _min_significant(n: int, width: int, height: int, max_error_px: float, log10_max_nfa: float,
                     sample_size: int = 7) -> int:
    # log10_nfa for every k of n at once, log-factorials as one cumulative sum
    lf = np.concatenate([[0.0], np.cumsum(np.log(np.arange(1, n + 1, dtype=np.float64)))])
    s = sample_size
    k = np.arange(s + 1, n + 1)
    alpha = min(2.0 * max_error_px * math.hypot(width, height) / (width * height), 1.0)
    ln = (math.log(max(n - s, 1.0)) + (lf[n] - lf[k] - lf[n - k]) + (lf[k] - lf[s] - lf[k - s])
          + (k - s) * math.log(alpha))
    # log NFA rises with k up to about n * alpha + s and falls after it, so every count from
    # the first one below the threshold on passes too
    ok = np.nonzero(ln / math.log(10.0) < log10_max_nfa)[0]
    return int(k[ok[0]]) if len(ok) else n + 1


def ransac_trial_cap(n_putative: int, min_inliers: int, max_trials: int,
                     confidence: float = RANSAC_CONFIDENCE,
                     multiplier: float = RANSAC_TRIALS_MULTIPLIER, sample_size: int = 7) -> int:
    """RANSAC trials after which a pair can no longer verify (with COLMAP's own confidence).

    COLMAP stops RANSAC once ``multiplier * log(1 - confidence) / log(1 - w**s)`` trials
    have run, ``w`` being the best model's inlier ratio and ``s`` the sample size. A model
    good enough to verify has ``w >= min_inliers / n_putative``, so after that many trials
    (with ``s = 7``, the largest sample of the F / E / H solvers COLMAP runs) either such a
    model was found -- and COLMAP had stopped by then anyway, giving the very same result --
    or none exists with probability ``(1 - confidence) ** multiplier`` (1e-9). Pairs of
    few putative matches (the unrelated pairs retrieval proposes) stop early instead of
    running ``max_trials``.

    Returns
    -------
    int
        Between ``min(100, max_trials)`` (COLMAP's floor) and ``max_trials``.
    """
    if n_putative <= 0:
        return int(max_trials)
    w = min(1.0, min_inliers / n_putative)
    p = w ** sample_size
    if p >= 1.0:
        trials = RANSAC_MIN_TRIALS
    else:
        trials = int(np.ceil(multiplier * np.log(1.0 - confidence) / np.log1p(-p)))
    return int(min(max_trials, max(RANSAC_MIN_TRIALS, trials)))


def match_pair(kp_a: np.ndarray, desc_a: np.ndarray, kp_b: np.ndarray, desc_b: np.ndarray,
               cams: tuple[CameraSpec, CameraSpec], cfg: MatchConfig = MatchConfig()) -> dict:
    """Match and verify one image pair (as :func:`sfm.match.run_match` does).

    Parameters
    ----------
    kp_a, kp_b : (N, 4) float32 keypoints (x_px, y_px, scale_px, orientation_rad)
    desc_a, desc_b : (N, 128) uint8 descriptors
    cams : (CameraSpec, CameraSpec), a's and b's (size and EXIF focal prior)

    Returns
    -------
    dict
        ``n_putative``, ``n_inliers``, ``verified``, ``model``, ``config``,
        ``inliers`` (K, 2) uint32, ``geometry`` (3, 3) or None, ``cam_b_from_a`` (7,) or None,
        ``tri_angle_deg``.
    """
    return _match_verify(_index(desc_a, cfg), prepare_descriptors(desc_b, cfg.root_sift), kp_a, kp_b, cams, cfg)


def query_index(desc: np.ndarray, cfg: MatchConfig = MatchConfig()) -> DescriptorIndex:
    """The search index of one image's descriptors (N, 128) uint8, to match many photos
    against it with :func:`verify_query_pair` (a query photo against its shortlist)."""
    return _index(desc, cfg)


def _one_to_one_ratio_matches(index_a: DescriptorIndex, xb: np.ndarray, ratio: float) -> np.ndarray:
    """Lowe's ratio test of ``b``'s descriptors against ``a``'s index, one match per feature of a.

    Where :func:`sfm.nn._match_indexed`'s mutual check searches all of b again for every
    matched feature of a (a GEMM of matches x b: 40 % of a query pair's matching, and it
    removed 4 % of the ratio-test matches on the benchmark collection), a feature of a
    matched by several of b keeps the closest; RANSAC rejects the rest.

    Returns
    -------
    (M, 2) int64
        Rows ``(index in a, index in b)``, sorted by the index in ``a``.
    """
    if len(index_a) < 2 or len(xb) < 2:
        return np.zeros((0, 2), np.int64)
    ia, ib, d2 = ratio_matches(index_a, xb, ratio)
    order = np.lexsort((d2, ia))  # by a, closest first
    ia, ib = ia[order], ib[order]
    # the first of each run of a; no match at all (a photo of nothing in common) is no row
    first = np.ones(len(ia), bool)
    first[1:] = ia[1:] != ia[:-1]
    return np.stack([ia[first], ib[first]], axis=1).astype(np.int64, copy=False)


def verify_query_pair(index_a: DescriptorIndex, kp_a: np.ndarray, xb: np.ndarray, kp_b: np.ndarray,
                      cams: tuple[CameraSpec, CameraSpec], cfg: MatchConfig = MatchConfig()) -> dict:
    """Whether a query photo (a) sees the scene of a collection photo (b), and through which matches.

    Lowe's ratio test as :func:`match_pair` (a's index built once, :func:`query_index`; b's
    descriptors prepared, :func:`sfm.nn.prepare_descriptors`) with one match per feature of a
    instead of the mutual check (:func:`_one_to_one_ratio_matches`), then the fundamental matrix
    or homography with most LO-RANSAC inliers (:func:`sfm.colmap_estimators.fundamental_or_homography`)
    and the same inlier count and a-contrario tests as :func:`match_pair`. No essential
    matrix and no configuration: a query needs the matches its pose is computed from, not a
    relative pose, and the 5-point E estimate was three quarters of a query pair's cost
    (63 of 85 ms on the 1,000-photo benchmark collection, whose photos have focal priors).

    Returns
    -------
    dict
        ``n_putative``, ``n_inliers``, ``verified``, ``model`` ('F', 'H' or 'none') and
        ``inliers`` ((K, 2) uint32 rows (feature of a, feature of b); empty unless verified).
    """
    cam_a, cam_b = cams
    putative = _one_to_one_ratio_matches(index_a, xb, cfg.ratio)
    out = {"n_putative": len(putative), "n_inliers": 0, "verified": False, "model": "none",
           "inliers": np.zeros((0, 2), np.uint32)}
    if len(putative) < cfg.min_two_view_inliers:
        return out
    trials = (ransac_trial_cap(len(putative), cfg.min_two_view_inliers, cfg.max_trials) if cfg.adaptive_trials
              else cfg.max_trials)
    ransac = colmap_estimators.Ransac(cfg.max_error_px, trials, cfg.seed, RANSAC_CONFIDENCE)
    model, inl = colmap_estimators.fundamental_or_homography(kp_a[:, :2], kp_b[:, :2], putative, ransac,
                                                             enough=cfg.min_two_view_inliers)
    out.update(model=model, n_inliers=len(inl))
    if (model != "none" and len(inl) >= cfg.min_two_view_inliers
            and significant(len(putative), len(inl), cam_a, cam_b, cfg)):
        out.update(verified=True, inliers=inl.astype(np.uint32))
    return out


def _index(desc: np.ndarray, cfg: MatchConfig) -> DescriptorIndex:
    return DescriptorIndex(prepare_descriptors(desc, cfg.root_sift), cfg.nn, cfg.ivf_points_per_list,
                           cfg.ivf_nprobe, cfg.seed)


def match_descriptors(desc_a: np.ndarray, desc_b: np.ndarray, cfg: MatchConfig) -> np.ndarray:
    """Nearest-neighbour matches passing the ratio test (and the mutual check).

    Parameters
    ----------
    desc_a : (Na, 128) uint8 or float
    desc_b : (Nb, 128) uint8 or float
    cfg : MatchConfig
        ``ratio`` (keep ``a -> b`` when ``d1 < ratio * d2``, the Euclidean distances of
        ``a``'s two nearest in ``b``), ``mutual`` (also require ``b``'s nearest neighbour in
        ``a`` to be ``a``), ``root_sift`` (RootSIFT, else L2-normalised SIFT), ``nn`` and the
        inverted file's settings (the search method).

    Returns
    -------
    (M, 2) int64
        Rows ``(index in a, index in b)``, sorted by the index in ``a``.
    """
    if len(desc_a) < 2 or len(desc_b) < 2:
        return np.zeros((0, 2), np.int64)
    m = _match_indexed(_index(desc_b, cfg), prepare_descriptors(desc_a, cfg.root_sift), cfg.ratio,
                       cfg.mutual)[:, ::-1]
    return np.ascontiguousarray(m[np.lexsort((m[:, 1], m[:, 0]))])


def _match_verify(index_a, xb, kp_a, kp_b, cams, cfg) -> dict:
    # b queries a's index: in run_match a pair's first image repeats across its group.
    return _verify(kp_a, kp_b, _match_indexed(index_a, xb, cfg.ratio, cfg.mutual), *cams, cfg)


def _verify(kp_a, kp_b, putative, cam_a, cam_b, cfg) -> dict:
    out = {"n_putative": len(putative), "n_inliers": 0, "verified": False, "model": "none",
           "config": "UNDEFINED", "inliers": np.zeros((0, 2), np.uint32), "geometry": None,
           "cam_b_from_a": None, "tri_angle_deg": None}
    if len(putative) < cfg.min_two_view_inliers:
        return out
    # Every model that can verify has at least `required` inliers (the count and the
    # a-contrario test): RANSAC may stop once such a model would have been found, and the
    # screen rejects pairs whose F and H fall short of it.
    required = required_inliers(len(putative), cam_a, cam_b, cfg)
    if required > len(putative):
        return out
    trials = (ransac_trial_cap(len(putative), required, cfg.max_trials) if cfg.adaptive_trials
              else cfg.max_trials)
    if cfg.screen:
        calibrated = all(c.focal_px is not None and np.isfinite(c.focal_px) and c.focal_px > 0
                         for c in (cam_a, cam_b))
        need = required - (cfg.screen_margin_calibrated if calibrated else 0)
        # First the floor of trials (min_trials): a pair with a good inlier ratio finds its
        # model in them, and a pair passes either way only to be estimated in full (so the
        # second, full screen alone decides every rejection). 31 % of the screen's time on Lund.
        best = -1
        cap = (ransac_trial_cap(len(putative), required, cfg.max_trials, multiplier=cfg.screen_trials_multiplier)
               if cfg.adaptive_trials else cfg.max_trials)
        for screen_trials in sorted({min(cfg.min_trials, cap), cap}):
            ransac = colmap_estimators.Ransac(cfg.max_error_px, screen_trials, cfg.seed, RANSAC_CONFIDENCE)
            best = colmap_estimators.screen_two_view(kp_a[:, :2], kp_b[:, :2], putative, ransac, enough=need)
            if best >= need:
                break
        if best < need:
            out["config"] = "DEGENERATE"  # COLMAP's name for "no model with enough inliers"
            return out
    ransac = colmap_estimators.Ransac(cfg.max_error_px, trials, cfg.seed, RANSAC_CONFIDENCE, cfg.min_trials)
    tv = colmap_estimators.verify_two_view(kp_a[:, :2], kp_b[:, :2], putative, (cam_a, cam_b),
                                           cfg.min_two_view_inliers, ransac)
    out.update(tv)
    out["n_inliers"] = len(tv["inliers"])
    out["verified"] = (tv["model"] != "none" and out["n_inliers"] >= cfg.min_two_view_inliers
                       and significant(out["n_putative"], out["n_inliers"], cam_a, cam_b, cfg))
    if not out["verified"]:
        out["inliers"] = np.zeros((0, 2), np.uint32)
    return out


class DescriptorCache:
    """Prepared descriptors and search indexes of photos, least recently used out past a
    memory bound (one per worker process: :data:`WORKER_CACHE`).

    Keys name what the value is computed from: the photo's id, the length and CRC-32 of its
    uint8 descriptors and the settings of the preparation (and of the index), so an entry is
    found only where recomputing it would give the same arrays.
    """

    def __init__(self, max_bytes: int = 0):
        self.max_bytes = int(max_bytes)
        self._items: OrderedDict = OrderedDict()
        self._lock = threading.Lock()  # a Dask worker runs tasks on several threads
        self.nbytes = 0
        self.hits = 0
        self.misses = 0

    def get(self, key: tuple, make):
        """The value of ``key``, made by ``make()`` (and kept, within the bound) when absent."""
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                self.hits += 1
                return self._items[key][0]
            self.misses += 1
        value = make()
        size = int(value.nbytes)
        with self._lock:
            if size <= self.max_bytes and key not in self._items:
                self._items[key] = (value, size)
                self.nbytes += size
                self._evict()
        return value

    def resize(self, max_bytes: int) -> None:
        """Set the bound (bytes), dropping the least recently used entries past it."""
        with self._lock:
            self.max_bytes = int(max_bytes)
            self._evict()

    def clear(self) -> None:
        with self._lock:
            self._items.clear()
            self.nbytes = 0

    def _evict(self) -> None:
        while self.nbytes > self.max_bytes and self._items:
            _, (_, size) = self._items.popitem(last=False)
            self.nbytes -= size


# One per worker process (the executor's processes run many tasks each; Dask workers too).
WORKER_CACHE = DescriptorCache()


def match_group(item: tuple, cache: DescriptorCache | None = None) -> list[tuple[int, int, dict | str]]:
    """Executor task: ``(pairs (G, 2), {image_id: (kp, desc)}, {image_id: CameraSpec}, cfg)``.

    A group of pairs travels with the features of its images once; each image's descriptors
    are normalised once and each first image's index is built once (pairs come sorted by
    their first image), and both are kept for the process's later groups in ``cache``
    (default :data:`WORKER_CACHE`, bounded by ``cfg.cache_mb``); an error in one pair is that
    pair's, not the group's.

    Returns
    -------
    list of (image_id_a, image_id_b, match_pair result dict or error str)
    """
    pairs, feats, cams, cfg = item
    if cache is None:
        cache = WORKER_CACHE
        cache.resize(int(cfg.cache_mb * 2**20))
    keys: dict[int, tuple] = {}
    prepared: dict[int, np.ndarray] = {}  # this group's, whatever the cache keeps
    indexes: dict[int, DescriptorIndex] = {}

    def key(i):
        if i not in keys:
            d = np.ascontiguousarray(feats[i][1])
            keys[i] = (int(i), d.shape, str(d.dtype), zlib.crc32(memoryview(d).cast("B")), bool(cfg.root_sift))
        return keys[i]

    def prep(i):
        if i not in prepared:
            prepared[i] = cache.get(("prepared", *key(i)), lambda: prepare_descriptors(feats[i][1], cfg.root_sift))
        return prepared[i]

    def index(i):
        if i not in indexes:
            indexes[i] = cache.get(("index", *key(i), cfg.nn, cfg.ivf_points_per_list, cfg.ivf_nprobe, cfg.seed),
                                   lambda: DescriptorIndex(prep(i), cfg.nn, cfg.ivf_points_per_list,
                                                           cfg.ivf_nprobe, cfg.seed))
        return indexes[i]

    out = []
    for a, b in pairs:
        try:
            out.append((a, b, _match_verify(index(a), prep(b), feats[a][0], feats[b][0], (cams[a], cams[b]), cfg)))
        except Exception as e:  # noqa: BLE001 - one bad pair must not stop its group
            out.append((a, b, (str(e).splitlines() or [type(e).__name__])[0]))
    return out
