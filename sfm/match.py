"""Descriptor matching and geometric verification of every candidate pair (`placemine match`).

The core matches two images' SIFT descriptors (nearest neighbour with Lowe's ratio test and a
mutual check; by default through a per-image faiss inverted file, as COLMAP's CPU matcher
searches approximately) and verifies the putative matches with COLMAP's two-view estimator
(F by 8-point inside LO-RANSAC, E when both photos carry an EXIF focal length, H for planar
scenes and pure rotations), after a cheap F/H screen that rejects most unrelated pairs and a
RANSAC trial cap past which a pair can no longer verify. :func:`run_match` runs it over the
``candidate_pairs`` of the index on all cores or a Dask cluster, committing every
``chunk_pairs`` pairs; pairs already in ``matches`` or ``match_errors`` are skipped, so a
rerun resumes.

Cost per pair against the previous brute-force-both-ways matcher, same 200 real candidate
pairs (``bench/sfm_match_speed.py``): nearest neighbours ~3x cheaper, verification ~1.7x,
the pair ~2x (2.3x for pairs of two large photos), with more pairs verified."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from index.config import setting
from index.executor import TaskError, chunked
from index.stage import Progress, Resolved, run_chunked
from index.store import Store, encode_array
from sfm import colmap, schema
from sfm.colmap import CameraSpec
from sfm.inputs import read_candidate_pairs, read_features, read_image_table

NN_METHODS = ("ivf", "exact")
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
    nn : {'ivf', 'exact'}
        Nearest-neighbour search. ``'exact'``: brute force (faiss, one GEMM per pair).
        ``'ivf'``: an inverted file (faiss ``IndexIVFFlat``) over each image's descriptors,
        built once per image and reused by its pairs, probing ``ivf_nprobe`` of its lists --
        approximate, as COLMAP's CPU matcher (faiss since 3.12; FLANN kd-trees before, and
        Photo Tourism's ANN kd-tree). Its cost per pair grows with Na + Nb, not Na x Nb:
        ~4x cheaper than exact at 4k features per image, with >= 99 % of the exact matches
        (``bench/sfm_match_speed.json``). The mutual check is exact either way.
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
    adaptive_trials : bool
        Also cap a pair's RANSAC trials at what COLMAP's own stopping rule would run once a
        model with ``min_two_view_inliers`` inliers is found (see :func:`ransac_trial_cap`): a pair of
        few putative matches stops as soon as it can no longer verify.
    screen : bool
        Before COLMAP's two-view estimator, run only its F and H RANSACs
        (:func:`sfm.colmap.screen_two_view`, ~10x cheaper) and reject the pair when neither
        reaches ``min_two_view_inliers`` inliers -- COLMAP's own rejection rule for an uncalibrated
        pair. Most candidate pairs fail verification (79 % at 226 real photos) and each
        failure used to cost the full estimator (E, F and H to ``max_trials``).
    screen_margin_calibrated : int
        When both photos have a focal prior COLMAP also fits E (5-point samples find a
        low-inlier-ratio model sooner than F's 7-point ones), so such a pair is screened out
        only below ``min_two_view_inliers - screen_margin_calibrated`` F/H inliers.
    chunk_pairs : int
        Pairs per committed chunk.
    group_pairs : int
        Pairs per worker task (they share one transfer of their images' features and the
        first image's nearest-neighbour index).
    seed : int
        RANSAC and k-means seed (same config + same data = same matches).
    """

    ratio: float = setting(0.8, "Lowe's ratio test (Photo Tourism used 0.6).", min=0, max=1, min_open=True)
    mutual: bool = setting(True, "Keep a match only if each feature is the other's nearest neighbour.")
    root_sift: bool = setting(True, "Compare RootSIFT (Hellinger) descriptors instead of raw SIFT.")
    nn: str = setting("ivf", "Descriptor search: a faiss inverted file per photo (the mutual check stays "
                             "exact) or brute force.", choices=NN_METHODS)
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
    adaptive_trials: bool = setting(True, "Stop a pair's RANSAC once it can no longer verify (COLMAP's "
                                          "stopping rule).")
    screen: bool = setting(True, "Reject a pair early when neither F nor H reaches the inliers.")
    screen_margin_calibrated: int = setting(2, "Screening margin of pairs with focal priors (in inliers).",
                                            min=0)
    chunk_pairs: int = setting(256, "Pairs per committed chunk.", flags=("--chunk",), min=1)
    group_pairs: int = setting(16, "Pairs per worker task (they share one transfer of features).", min=1)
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
        if self.chunk_pairs < 1 or self.group_pairs < 1:
            raise ValueError("chunk_pairs and group_pairs must be positive")


# --- the pure core -----------------------------------------------------------------------------


def _prepare(desc: np.ndarray, root_sift: bool) -> np.ndarray:
    if root_sift:
        from index.features import rootsift

        return np.ascontiguousarray(rootsift(desc))
    d = np.asarray(desc, np.float32)
    return np.ascontiguousarray(d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12))


class DescriptorIndex:
    """Two-nearest-neighbour search over one image's prepared descriptors.

    Built once per image and queried by every pair that image is the first of.

    Parameters
    ----------
    x : (N, 128) float32
        Unit-norm descriptors (from :func:`_prepare`).
    nn : {'ivf', 'exact'}
    points_per_list, nprobe, seed
        Inverted-file settings (see :class:`MatchConfig`).
    """

    def __init__(self, x: np.ndarray, nn: str = "exact", points_per_list: int = 64, nprobe: int = 8,
                 seed: int = 0):
        import faiss

        self.x = np.ascontiguousarray(x, np.float32)
        self._ivf = None
        n_lists = len(self.x) // points_per_list
        # Few lists: probing `nprobe` of them is most of the image anyway; search exactly.
        if nn == "ivf" and n_lists > 2 * nprobe:
            quantizer = faiss.IndexFlatL2(self.x.shape[1])
            ivf = faiss.IndexIVFFlat(quantizer, self.x.shape[1], n_lists, faiss.METRIC_L2)
            ivf.cp.niter = 10
            ivf.cp.seed = int(seed)
            ivf.cp.min_points_per_centroid = 1  # no warnings: lists are small by design
            ivf.train(self.x)
            ivf.add(self.x)
            ivf.nprobe = int(nprobe)
            self._ivf = (ivf, quantizer)  # the quantizer must outlive the index

    def __len__(self) -> int:
        return len(self.x)

    def search2(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Squared L2 distances (M, 2) float32 and indexes (M, 2) int64 (-1: none) of the
        two nearest descriptors of each query row."""
        import faiss

        if self._ivf is not None:
            return self._ivf[0].search(q, 2)
        return faiss.knn(q, self.x, 2)


def _match_indexed(index_a: DescriptorIndex, xb: np.ndarray, ratio: float, mutual: bool) -> np.ndarray:
    """Matches ``(ia, ib)`` of query descriptors ``xb`` against ``index_a``.

    The ratio test is on the query side (``b``'s two nearest in ``a``); the mutual check is
    exact: ``a``'s matched descriptors against all of ``b`` in one small GEMM (the
    candidates are a few percent of ``a``), so an approximate index can only lose matches
    or add ones that are still mutual nearest neighbours.
    """
    if len(index_a) < 2 or len(xb) < 2:
        return np.zeros((0, 2), np.int64)
    d2, nn = index_a.search2(xb)
    d = np.sqrt(np.maximum(d2, 0))
    keep = (nn[:, 1] >= 0) & (d[:, 0] < ratio * d[:, 1])
    ib = np.nonzero(keep)[0]
    ia = nn[ib, 0].astype(np.int64)
    if mutual and len(ib):
        # nearest = argmax(2 a.b - |b|^2) (|a|^2 is constant per row); in blocks to bound memory
        nb2 = np.einsum("ij,ij->i", xb, xb)
        back = np.concatenate([(2 * (index_a.x[ia[s:s + 1024]] @ xb.T) - nb2).argmax(axis=1)
                               for s in range(0, len(ia), 1024)])
        ok = back == ib
        ia, ib = ia[ok], ib[ok]
    order = np.lexsort((ib, ia))
    return np.stack([ia[order], ib[order]], axis=1).astype(np.int64)


def match_descriptors(desc_a: np.ndarray, desc_b: np.ndarray, ratio: float = 0.8,
                      mutual: bool = True, root_sift: bool = True, nn: str = "exact") -> np.ndarray:
    """Nearest-neighbour matches passing the ratio test (and the mutual check).

    Parameters
    ----------
    desc_a : (Na, 128) uint8 or float
    desc_b : (Nb, 128) uint8 or float
    ratio : float
        Keep ``a -> b`` when ``d1 < ratio * d2`` (Euclidean distances of ``a``'s two
        nearest in ``b``).
    mutual : bool
        Also require ``b``'s nearest neighbour in ``a`` to be ``a``.
    root_sift : bool
        Compare RootSIFT vectors (else L2-normalised SIFT).
    nn : {'exact', 'ivf'}
        Search method (see :class:`MatchConfig`).

    Returns
    -------
    (M, 2) int64
        Rows ``(index in a, index in b)``, sorted by the index in ``a``.
    """
    if len(desc_a) < 2 or len(desc_b) < 2:
        return np.zeros((0, 2), np.int64)
    if nn not in NN_METHODS:
        raise ValueError(f"unknown nn method {nn!r}")
    m = _match_indexed(DescriptorIndex(_prepare(desc_b, root_sift), nn), _prepare(desc_a, root_sift),
                       ratio, mutual)[:, ::-1]
    return np.ascontiguousarray(m[np.lexsort((m[:, 1], m[:, 0]))])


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
    from scipy.special import gammaln

    n = np.asarray(n_putative, np.float64)
    k = np.asarray(n_inliers, np.float64)
    w = np.asarray(width_px, np.float64)
    h = np.asarray(height_px, np.float64)
    alpha = np.minimum(2.0 * max_error_px * np.hypot(w, h) / (w * h), 1.0)
    s = float(sample_size)

    def log_choose(a, b):
        return gammaln(a + 1) - gammaln(b + 1) - gammaln(a - b + 1)

    with np.errstate(divide="ignore", invalid="ignore"):
        ln = (np.log(np.maximum(n - s, 1.0)) + log_choose(n, k) + log_choose(k, s)
              + (k - s) * np.log(alpha))
    out = np.where(k > s, ln / np.log(10.0), np.inf)
    return float(out) if out.ndim == 0 else out


def significant(n_putative, n_inliers, cam_a: CameraSpec, cam_b: CameraSpec, cfg: MatchConfig):
    """Whether a pair's inliers pass the ``max_nfa`` test (always True when it is off)."""
    if cfg.max_nfa is None:
        return True
    nfa = max(log10_nfa(n_putative, n_inliers, c.width, c.height, cfg.max_error_px) for c in (cam_a, cam_b))
    return bool(nfa < np.log10(cfg.max_nfa))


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
               cam_a: CameraSpec, cam_b: CameraSpec, cfg: MatchConfig = MatchConfig()) -> dict:
    """Match and verify one image pair (as :func:`run_match` does).

    Parameters
    ----------
    kp_a, kp_b : (N, 4) float32 keypoints (x_px, y_px, scale_px, orientation_rad)
    desc_a, desc_b : (N, 128) uint8 descriptors
    cam_a, cam_b : CameraSpec (size and EXIF focal prior)

    Returns
    -------
    dict
        ``n_putative``, ``n_inliers``, ``verified``, ``model``, ``config``,
        ``inliers`` (K, 2) uint32, ``geometry`` (3, 3) or None, ``cam_b_from_a`` (7,) or None,
        ``tri_angle_deg``.
    """
    return _match_verify(_index(desc_a, cfg), _prepare(desc_b, cfg.root_sift), kp_a, kp_b, cam_a, cam_b, cfg)


def _index(desc: np.ndarray, cfg: MatchConfig) -> DescriptorIndex:
    return DescriptorIndex(_prepare(desc, cfg.root_sift), cfg.nn, cfg.ivf_points_per_list,
                           cfg.ivf_nprobe, cfg.seed)


def _match_verify(index_a, xb, kp_a, kp_b, cam_a, cam_b, cfg) -> dict:
    # b queries a's index: in run_match a pair's first image repeats across its group.
    return _verify(kp_a, kp_b, _match_indexed(index_a, xb, cfg.ratio, cfg.mutual), cam_a, cam_b, cfg)


def _verify(kp_a, kp_b, putative, cam_a, cam_b, cfg) -> dict:
    out = {"n_putative": len(putative), "n_inliers": 0, "verified": False, "model": "none",
           "config": "UNDEFINED", "inliers": np.zeros((0, 2), np.uint32), "geometry": None,
           "cam_b_from_a": None, "tri_angle_deg": None}
    if len(putative) < cfg.min_two_view_inliers:
        return out
    trials = (ransac_trial_cap(len(putative), cfg.min_two_view_inliers, cfg.max_trials) if cfg.adaptive_trials
              else cfg.max_trials)
    if cfg.screen:
        calibrated = all(c.focal_px is not None and np.isfinite(c.focal_px) and c.focal_px > 0
                         for c in (cam_a, cam_b))
        need = cfg.min_two_view_inliers - (cfg.screen_margin_calibrated if calibrated else 0)
        best = colmap.screen_two_view(kp_a[:, :2], kp_b[:, :2], putative, max_error_px=cfg.max_error_px,
                                      confidence=RANSAC_CONFIDENCE, max_trials=trials, seed=cfg.seed,
                                      enough=need)
        if best < need:
            out["config"] = "DEGENERATE"  # COLMAP's name for "no model with enough inliers"
            return out
    tv = colmap.verify_two_view(kp_a[:, :2], kp_b[:, :2], putative, cam_a, cam_b,
                                min_inliers=cfg.min_two_view_inliers, max_error_px=cfg.max_error_px,
                                confidence=RANSAC_CONFIDENCE, max_trials=trials, seed=cfg.seed)
    out.update(tv)
    out["n_inliers"] = len(tv["inliers"])
    out["verified"] = (tv["model"] != "none" and out["n_inliers"] >= cfg.min_two_view_inliers
                       and significant(out["n_putative"], out["n_inliers"], cam_a, cam_b, cfg))
    if not out["verified"]:
        out["inliers"] = np.zeros((0, 2), np.uint32)
    return out


def _match_group_task(item: tuple) -> list[tuple[int, int, dict | str]]:
    """Executor task: ``(pairs (G, 2), {image_id: (kp, desc)}, {image_id: CameraSpec}, cfg)``.

    A group of pairs travels with the features of its images once; each image's descriptors
    are normalised once and each first image's index is built once (pairs come sorted by
    their first image); an error in one pair is that pair's, not the group's.

    Returns
    -------
    list of (image_id_a, image_id_b, match_pair result dict or error str)
    """
    pairs, feats, cams, cfg = item
    prepared: dict[int, np.ndarray] = {}
    indexes: dict[int, DescriptorIndex] = {}

    def prep(i):
        if i not in prepared:
            prepared[i] = _prepare(feats[i][1], cfg.root_sift)
        return prepared[i]

    def index(i):
        if i not in indexes:
            indexes[i] = DescriptorIndex(prep(i), cfg.nn, cfg.ivf_points_per_list, cfg.ivf_nprobe, cfg.seed)
        return indexes[i]

    out = []
    for a, b in pairs:
        try:
            out.append((a, b, _match_verify(index(a), prep(b), feats[a][0], feats[b][0], cams[a], cams[b], cfg)))
        except Exception as e:  # noqa: BLE001 - one bad pair must not stop its group
            out.append((a, b, (str(e).splitlines() or [type(e).__name__])[0]))
    return out


# --- the adapter -------------------------------------------------------------------------------


def _group_item(group: list[tuple[int, int]], cache: dict, specs: dict, cfg: MatchConfig) -> tuple:
    ids = {i for p in group for i in p}
    return (list(group), {i: cache[i] for i in ids}, {i: specs[i] for i in ids}, cfg)


def camera_specs(images: dict[str, np.ndarray]) -> dict[int, CameraSpec]:
    """``{image_id: CameraSpec}`` from :func:`sfm.inputs.read_image_table` columns."""
    out = {}
    for i, w, h, f in zip(images["image_id"], images["width"], images["height"], images["focal_px"],
                          strict=True):
        out[int(i)] = CameraSpec(int(w), int(h), float(f) if np.isfinite(f) and f > 0 else None)
    return out


def _todo_pairs(store: Store) -> np.ndarray:
    cand = read_candidate_pairs(store)
    pairs = np.stack([cand["image_id_a"], cand["image_id_b"]], axis=1).astype(np.int64).reshape(-1, 2)
    if not len(pairs):
        return pairs
    done = store.query_df("SELECT image_id_a, image_id_b FROM matches UNION ALL "
                          "SELECT image_id_a, image_id_b FROM match_errors")
    if len(done["image_id_a"]):
        key = pairs[:, 0] * (1 << 32) + pairs[:, 1]
        dkey = np.asarray(done["image_id_a"], np.int64) * (1 << 32) + np.asarray(done["image_id_b"], np.int64)
        pairs = pairs[~np.isin(key, dkey)]
    # Pairs of an image stay together so a chunk reads few feature rows.
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


def _blob(a, dtype, tail):
    return None if a is None else encode_array(np.asarray(a, dtype).reshape((-1, *tail)) if tail
                                               else np.asarray(a, dtype).ravel(), dtype, tail)


def _write_chunk(store: Store, rows: list[tuple[int, int, dict]], errors: list[tuple[int, int, str]],
                 run_id: int) -> None:
    # inside the stage runner's transaction of the chunk
    if rows:
        store.insert_arrow("matches", pa.table({
            "image_id_a": pa.array([r[0] for r in rows], pa.int32()),
            "image_id_b": pa.array([r[1] for r in rows], pa.int32()),
            "n_putative": pa.array([r[2]["n_putative"] for r in rows], pa.int32()),
            "n_inliers": pa.array([r[2]["n_inliers"] for r in rows], pa.int32()),
            "verified": pa.array([bool(r[2]["verified"]) for r in rows]),
            "model": pa.array([r[2]["model"] if r[2]["verified"] else "none" for r in rows]),
            "config": pa.array([r[2]["config"] for r in rows]),
            "inliers": pa.array([encode_array(r[2]["inliers"].astype(np.uint32), np.uint32, (2,))
                                 if r[2]["verified"] else None for r in rows], pa.binary()),
            "geometry": pa.array([_blob(r[2]["geometry"], np.float64, (3,)) if r[2]["verified"] else None
                                  for r in rows], pa.binary()),
            "cam_b_from_a": pa.array([_blob(r[2]["cam_b_from_a"], np.float64, ()) if r[2]["verified"]
                                      else None for r in rows], pa.binary()),
            "tri_angle_deg": pa.array([r[2]["tri_angle_deg"] for r in rows], pa.float64()),
            "run_id": pa.array([run_id] * len(rows), pa.int32()),
        }))
    if errors:
        store.insert_arrow("match_errors", {
            "image_id_a": pa.array([e[0] for e in errors], pa.int32()),
            "image_id_b": pa.array([e[1] for e in errors], pa.int32()),
            "reason": [e[2] for e in errors]})


def run_match(store: Store, cfg: MatchConfig = MatchConfig(), workers: int | None = None,
              dask_address: str | None = None, progress: Progress = False, redo: bool = False) -> dict:
    """Match and verify every candidate pair not yet matched.

    Parameters
    ----------
    store : Store
    cfg : MatchConfig
    workers, dask_address
        Where pairs run (see :class:`index.executor.Executor`).
    progress : bool or callable
        A progress bar on stderr (moving per group of pairs), or a callback given the pairs
        finished (see :class:`index.stage.ProgressBar`).
    redo : bool
        Forget earlier matches (and their errors) first.

    Returns
    -------
    dict
        ``pairs`` attempted, ``verified``, ``errors``, ``skipped`` (already done), ``seconds``.
    """
    schema.ensure(store)
    t0 = time.perf_counter()
    if redo:
        with store.transaction():
            store.con.execute("DELETE FROM matches")
            store.con.execute("DELETE FROM match_errors")
    n_cand = store.count("candidate_pairs")
    todo = _todo_pairs(store)
    specs = camera_specs(read_image_table(store))
    with store.run("match", cfg) as run:
        counts = run.counts
        counts.update({"candidate_pairs": n_cand, "pairs": 0, "verified": 0, "errors": 0,
                       "skipped": n_cand - len(todo)})

        def tasks():
            # One generator over every chunk feeds one process pool (a pool per chunk paid the
            # workers' start-up, imports included, every chunk: most of the stage's time at 500
            # photos). Groups of pairs carry their images' features once; features are read
            # per chunk of pairs, so memory follows the chunk.
            cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
            for chunk in chunked(todo, cfg.chunk_pairs):
                need = sorted(set(chunk[:, 0].tolist()) | set(chunk[:, 1].tolist()))
                cache = {i: cache[i] for i in need if i in cache}  # keep what the next chunk reuses
                cache.update(read_features(store, [i for i in need if i not in cache]))
                group = []
                for a, b in chunk.tolist():
                    if a not in cache or b not in cache or a not in specs or b not in specs:
                        yield Resolved(([(a, b)], None, None, cfg), TaskError("no features for one of the images"))
                        continue
                    group.append((a, b))
                    if len(group) == cfg.group_pairs:
                        yield _group_item(group, cache, specs, cfg)
                        group = []
                if group:
                    yield _group_item(group, cache, specs, cfg)

        def write(done: list, failed: list) -> dict:
            rows, errors = [], []
            for item, err in failed:
                errors.extend((a, b, err.message) for a, b in item[0])
            for _, res in done:
                for a, b, r in res:
                    if isinstance(r, str):
                        errors.append((a, b, r))
                    else:
                        rows.append((a, b, r))
            _write_chunk(store, rows, errors, run.run_id)
            return {"pairs": len(rows) + len(errors), "verified": sum(1 for r in rows if r[2]["verified"]),
                    "errors": len(errors)}

        run_chunked(store, run, tasks(), _match_group_task, write, chunk=cfg.chunk_pairs, workers=workers,
                    dask_address=dask_address, progress=progress, total=len(todo), desc="match", unit="pair",
                    weight=lambda item: len(item[0]))
        counts["seconds"] = round(time.perf_counter() - t0, 3)
    return dict(counts)


# --- readers -----------------------------------------------------------------------------------


def iter_matches(store: Store, verified_only: bool = True, with_inliers: bool = True, chunk_pairs: int = 4096,
                 image_ids=None):
    """:func:`read_matches` in chunks of ``chunk_pairs`` pairs (memory follows the chunk).

    Pairs come in ``(image_id_a, image_id_b)`` order, each chunk a dict like
    :func:`read_matches` returns; ``image_ids`` keeps the pairs with both images among them.
    Paged by key (the last pair seen), so each chunk is one indexed range read.
    """
    from index.store import decode_array

    schema.ensure(store)
    cols = "image_id_a, image_id_b, n_putative, n_inliers, verified, model, config"
    if with_inliers:
        cols += ", inliers, geometry"
    where = ["verified"] if verified_only else []
    params: list = []
    if image_ids is not None:
        ids = [int(i) for i in image_ids]
        where.append("image_id_a IN (SELECT unnest(?::INTEGER[])) AND image_id_b IN (SELECT unnest(?::INTEGER[]))")
        params += [ids, ids]
    last = (-1, -1)
    while True:
        cond = " AND ".join([*where, "(image_id_a > ? OR (image_id_a = ? AND image_id_b > ?))"])
        rows = store.con.execute(f"SELECT {cols} FROM matches WHERE {cond} ORDER BY image_id_a, image_id_b "
                                 f"LIMIT {int(chunk_pairs)}", [*params, last[0], last[0], last[1]]).fetchnumpy()
        n = len(rows["image_id_a"])
        if n == 0:
            return
        out = {k: np.asarray(rows[k]).astype(np.int64) for k in ("image_id_a", "image_id_b", "n_putative",
                                                                 "n_inliers")}
        out["verified"] = np.asarray(rows["verified"], bool)
        out["model"] = np.asarray(rows["model"], object)
        out["config"] = np.asarray(rows["config"], object)
        if with_inliers:
            out["inliers"] = [decode_array(b, np.uint32, (2,)) for b in rows["inliers"]]
            out["geometry"] = [None if b is None else decode_array(b, np.float64, (3,)) for b in rows["geometry"]]
        yield out
        last = (int(out["image_id_a"][-1]), int(out["image_id_b"][-1]))
        if n < chunk_pairs:
            return


def read_matches(store: Store, verified_only: bool = True, with_inliers: bool = True) -> dict:
    """The ``matches`` table as numpy columns (ordered by pair).

    Returns
    -------
    dict
        ``image_id_a``, ``image_id_b``, ``n_putative``, ``n_inliers`` (P,) int64, ``verified``
        (P,) bool, ``model``, ``config`` (P,) object and, with ``with_inliers``, ``inliers``:
        list of (K, 2) uint32 feature-index pairs, and ``geometry``: list of (3, 3) float64
        (E, F or H per ``model``) or None.
    """
    from index.store import decode_array

    schema.ensure(store)
    cols = "image_id_a, image_id_b, n_putative, n_inliers, verified, model, config"
    if with_inliers:
        cols += ", inliers, geometry"
    where = "WHERE verified" if verified_only else ""
    rows = store.con.execute(f"SELECT {cols} FROM matches {where} ORDER BY image_id_a, image_id_b"
                             ).fetchnumpy()
    out = {k: np.asarray(rows[k]).astype(np.int64) for k in ("image_id_a", "image_id_b", "n_putative", "n_inliers")}
    out["verified"] = np.asarray(rows["verified"], bool)
    out["model"] = np.asarray(rows["model"], object)
    out["config"] = np.asarray(rows["config"], object)
    if with_inliers:
        out["inliers"] = [decode_array(b, np.uint32, (2,)) for b in rows["inliers"]]
        out["geometry"] = [None if b is None else decode_array(b, np.float64, (3,)) for b in rows["geometry"]]
    return out
