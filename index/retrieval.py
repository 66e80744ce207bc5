"""Image retrieval: tf-idf shortlist, spatial re-ranking, optional average query expansion.

The pipeline (Philbin et al. 2007, "Object retrieval with large vocabularies and fast
spatial matching"; Chum et al. 2007, "Total recall"):

1. score the query's bag of words against the inverted file, keep a shortlist;
2. re-rank the shortlist: the word correspondences (same word in both images) are filtered
   by the features' Hamming-embedding signatures (:mod:`index.hamming`, Jegou et al. 2008),
   which give the pair's similarity, then checked geometrically: each correspondence carries
   position, scale and orientation, so it alone proposes a similarity transform; the
   hypothesis with most consistent correspondences wins, then an affine fit to its inliers is
   re-scored (local optimisation);
3. score each hit by the estimated probability that it shows the query's place, a logistic
   model of the similarity and the spatial inliers (:func:`fuse_scores`);
4. optionally expand the query with its best verified results (Chum et al. 2007): their
   tf-idf vectors averaged with the query's find photos its own shortlist missed, and a photo
   that verifies against one of those results is verified through it, which recovers views of
   the same place from another device or light that share too little with the query itself.

:func:`retrieve` does this for a photo outside the collection; :class:`Retriever` is what
:func:`index.pairs.run_retrieve` runs for every image of the collection.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from index.bow import InvertedFile, bag_of_words, collection_tf_mode, read_inverted_file
from index.config import setting
from index.feature_source import FeatureSource, store_feature_source
from index.features import ExtractConfig, collection_extract_config, extract_file, rootsift
from index.hamming import hamming, he_similarity
from index.spatial import (
    WordGroups,
    keypoint_extent_px,
    self_similarity,
    spatial_inliers,
    word_correspondences,
    word_groups,
)
from index.store import Store

FUSIONS = ("verified", "verified_only", "logistic", "tiers", "sim")


@dataclass(frozen=True)
class RetrieveConfig:
    """Settings of one query: tf-idf shortlist, spatial re-ranking, query expansion.

    The bag-of-words index has its own settings (:class:`index.bow.BowConfig`) and so has
    the match graph built from every image's list (:class:`index.pairs.PairsConfig`).

    Parameters
    ----------
    k : int
        Results of a single query (the match graph asks for its own list length).
    shortlist : int
        Images re-ranked by the spatial check (per query).
    spatial : bool
        Re-rank the shortlist geometrically.
    min_spatial_inliers : int
        Word-matched inliers of the spatial check for a shortlisted image to count as
        verified (12: fewer than the 15 of two-view verification, as the check is a cheap
        similarity fit of word correspondences, not RANSAC on descriptor matches).
    query_expansion : bool
        Query expansion with the verified results (:meth:`Retriever._expand`): average query
        expansion finds more candidates, and the best unverified ones are spatially checked
        against the verified results (verified through one of them). On by default: chosen
        by bench/retrieval_transfer.py's leave-one-set-out table (worst tuning set 0.6964 ->
        0.8352). The retrieve stage's lists leave it out (:func:`index.pairs.list_retrieval`).
    qe_top : int
        Verified results (most inliers first) the query is expanded with.
    qe_candidates : int
        Unverified candidates checked against each of them, and at most as many photos the
        expanded query finds outside the shortlist (20: a query's list; bounded so that a
        longer result list does not multiply the checks).
    max_word_occurrence : int
        Words occurring more often than this in either image make no correspondences in the
        spatial check (bursts of repeated texture match everything; the similarity damps the
        rest, :func:`index.hamming.he_similarity`). 8 ranks better
        (bench/retrieval_transfer.py: up to +0.07 AP on a set, 2 lost up to 0.30) but breaks
        the retrieve stage's resumed == fresh match graph, so 4 stays (bench/README.md).
    tol_frac : float
        Transfer error tolerance of the spatial check, as a fraction of the candidate image's
        keypoint extent.
    max_hypotheses : int
        Similarity hypotheses tried per pair.
    cache_images : int
        Keypoints and words of this many images are kept in memory for the spatial check,
        split among ``retrieve``'s query workers (each keeps its share, at least a shortlist;
        the lists do not depend on it).
    seed : int
    hamming : bool
        Re-rank with the vocabulary's Hamming embedding (:mod:`index.hamming`): word
        correspondences whose signatures differ in more than 24 of 64 bits are dropped before
        the spatial check, and the similarity is the embedding's instead of the tf-idf cosine.
        Photos (or queries) without signatures are re-ranked by cosine and spatial inliers.
    fusion : {'verified', 'verified_only', 'logistic', 'tiers', 'sim'}
        How the similarity and the spatial inliers make the score (:func:`fuse_scores`).
    inlier_spread : float
        0: a spatial check counts the distinct features of its inliers. > 0: once per visual
        word and once per cell of a grid of this fraction of each photo's keypoint extent
        (:func:`index.spatial.distinct_inliers`), so repeated structure -- one window
        matched ten times -- counts once.
    """

    k: int = setting(20, "Results of a query.", flags=("-k", "--k"), min=1)
    shortlist: int = setting(100, "Photos re-ranked by the spatial check per query.", min=1)
    spatial: bool = setting(True, "Re-rank the shortlist by a spatial check of word correspondences.")
    min_spatial_inliers: int = setting(12, "Word-matched inliers of the spatial check for a retrieved "
                                           "photo to count as verified.", min=1)
    query_expansion: bool = setting(True, "Query expansion with the verified results: an averaged query, "
                                           "and photos verified through a verified result.")
    qe_top: int = setting(5, "Verified results the query is expanded with.", min=1)
    qe_candidates: int = setting(20, "Unverified photos query expansion checks against the verified "
                                     "results (and new photos the expanded query adds).", min=1)
    max_word_occurrence: int = setting(4, "Words more frequent than this in a photo make no "
                                          "correspondences in the spatial check.", min=1)
    tol_frac: float = setting(0.02, "Spatial check tolerance, as a fraction of the photo's keypoint extent.",
                              min=0, min_open=True)
    max_hypotheses: int = setting(64, "Similarity hypotheses tried per pair in the spatial check.", min=1)
    cache_images: int = setting(1024, "Photos whose keypoints and words stay in memory for the spatial "
                                      "check (shared out among the query workers).", min=1)
    seed: int = setting(0, "Seed of the spatial check.")
    hamming: bool = setting(True, "Re-rank with the Hamming embedding of the features (similarity and "
                                  "correspondence filter).")
    fusion: str = setting("verified", "Score of a hit: verified (the probability of the same place from "
                                      "similarity and spatial inliers, verified hits first), "
                                      "verified_only (the same, inliers counted only when verified), "
                                      "logistic (the probability without the tiers), tiers (verified "
                                      "first, similarity + inliers), sim (similarity alone).", choices=FUSIONS)
    inlier_spread: float = setting(0.0, "Spatial inliers count once per word and per grid cell of this "
                                        "fraction of the photo's extent (0: once per feature).", min=0.0, max=1.0)

    def __post_init__(self):
        if self.k < 1:
            raise ValueError("k must be positive")
        if self.shortlist < 1 or self.cache_images < 1:
            raise ValueError("shortlist and cache_images must be positive")
        if self.qe_top < 1 or self.qe_candidates < 1:
            raise ValueError("qe_top and qe_candidates must be positive")
        if self.fusion not in FUSIONS:
            raise ValueError(f"unknown fusion {self.fusion!r}; choose one of {', '.join(FUSIONS)}")


@dataclass
class Hit:
    """One retrieved image.

    ``score`` orders the results (:func:`fuse_scores`; by default the estimated probability
    that the photo shows the query's place, from ``similarity`` and ``n_inliers``, every
    spatially verified photo above every unverified one);
    ``similarity`` is the Hamming-embedding similarity of the re-rank (the tf-idf cosine for
    photos it did not score that way), ``tfidf`` the tf-idf cosine (of the expanded query for
    a photo only query expansion found), ``n_inliers`` the spatially consistent word matches
    (0 when not checked); for a photo query expansion verified through a verified hit, the
    fewer of the two checks' (query -> hit, hit -> photo), and ``extra['via']`` is that hit's
    image id (``extra`` is empty otherwise). Photos the re-rank checked come first.
    """

    image_id: int
    score: float
    tfidf: float
    n_inliers: int = 0
    similarity: float = 0.0
    extra: dict = field(default_factory=dict)

    def __iter__(self):  # unpacks as (image_id, score)
        return iter((self.image_id, self.score))


# --- spatial verification (pure) ---------------------------------------------------------------


# --- the retriever -----------------------------------------------------------------------------


class Retriever:
    """Query the inverted file and re-rank spatially.

    Parameters
    ----------
    ivf : InvertedFile
    features : callable
        ``ids -> {image_id: (keypoints (N, 4) float32, words (N,) int32[, signatures (N,)
        uint64 or None])}``.
    cfg : RetrieveConfig
    """

    def __init__(self, ivf: InvertedFile, features: FeatureSource, cfg: RetrieveConfig = RetrieveConfig()):
        self.ivf = ivf
        self.features = features
        self.cfg = cfg
        self._cache: OrderedDict[int, tuple] = OrderedDict()
        self._groups: dict[int, tuple[WordGroups, float]] = {}  # of the cached images
        self._selfsim: dict[int, float] = {}
        self._slot = {int(i): s for s, i in enumerate(ivf.image_ids_)}

    def prefetch(self, ids: Iterable[int]) -> None:
        """Load keypoints, words (and signatures) of these images into the cache in one read.

        All of ``ids`` stay cached after it, even more than ``cache_images`` of them: the ones
        already cached become the most recent first, so loading the others cannot evict them.
        (Before, a cached shortlist photo could be evicted by the rest of its shortlist and
        was then left out of the spatial re-rank: the lists depended on the cache size.)
        """
        ids = [int(i) for i in ids]
        for i in ids:
            if i in self._cache:
                self._cache.move_to_end(i)
        miss = [i for i in ids if i not in self._cache]
        if miss:
            for i, v in self.features(miss).items():
                self._put(i, v, keep=len(ids))

    def _put(self, i: int, v, keep: int = 1) -> None:
        self._cache[i] = tuple(v) if len(v) == 3 else (v[0], v[1], None)
        self._cache.move_to_end(i)
        self._groups.pop(i, None)
        self._selfsim.pop(i, None)
        while len(self._cache) > max(self.cfg.cache_images, keep):
            old, _ = self._cache.popitem(last=False)
            self._groups.pop(old, None)
            self._selfsim.pop(old, None)

    def _check_cache(self, i: int, keypoints: np.ndarray, words: np.ndarray) -> tuple[WordGroups, float]:
        # what the re-rank derives from a collection image, kept while the image is cached
        g = self._groups.get(i)
        if g is None:
            g = self._groups[i] = (word_groups(words), keypoint_extent_px(keypoints))
        return g

    def _self_similarity(self, i: int, groups: WordGroups) -> float:
        # index.hamming.self_similarity from the cached word groups (only for the embedding)
        s = self._selfsim.get(i)
        if s is None:
            s = self._selfsim[i] = self_similarity(groups, self.ivf.idf_, self.cfg.max_word_occurrence)
        return s

    def _get(self, ids: list[int]) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """``{image_id: (keypoints, words)}`` of cached (or now read) images."""
        return {i: v[:2] for i, v in self._get_full(ids).items()}

    def _get_full(self, ids: list[int]) -> dict[int, tuple]:
        """``{image_id: (keypoints, words, signatures or None)}`` of cached (or now read) images."""
        self.prefetch(ids)
        out = {}
        for i in ids:
            if i in self._cache:
                self._cache.move_to_end(i)
                out[i] = self._cache[i]
        return out

    def signatures(self, image_id: int) -> np.ndarray | None:
        """Hamming signatures ``(N,) uint64`` of a collection image (None when not stored)."""
        v = self._get_full([int(image_id)]).get(int(image_id))
        return None if v is None else v[2]

    def _vector(self, words: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w, tf = bag_of_words(words)
        return self.ivf.weights(w, tf)

    def _side(self, keypoints: np.ndarray, words: np.ndarray, signatures: np.ndarray | None) -> tuple:
        # what the spatial check derives from its checking side (the query, or a verified hit
        # of query expansion) once for all the photos it is checked against
        groups = word_groups(words)
        ext = keypoint_extent_px(keypoints) if self.cfg.inlier_spread > 0 else None
        selfsim = self_similarity(groups, self.ivf.idf_, self.cfg.max_word_occurrence) if signatures is not None else 0.0
        return keypoints, words, signatures, groups, selfsim, ext

    def _verify(self, side: tuple, image_id: int) -> tuple[float | None, int]:
        """Hamming-embedding similarity (None when not scored by it) and spatial inliers of a
        cached collection image against a :meth:`_side`."""
        cfg = self.cfg
        f = self._cache.get(int(image_id))
        if f is None:
            return None, 0
        kp, words, sigs, gq, self_q, ext_q = side
        gb, ext_b = self._check_cache(int(image_id), f[0], f[1])
        corr, sim = None, None
        if sigs is not None and f[2] is not None and len(f[2]) == len(f[1]):
            ia, ib = word_correspondences(words, f[1], cfg.max_word_occurrence, gq, gb)
            sim, keep = he_similarity(ia, ib, hamming(sigs[ia], f[2][ib]), words, self.ivf.idf_, self_q,
                                      self._self_similarity(int(image_id), gb))
            corr = (ia[keep], ib[keep])
        inl = spatial_inliers(kp, words, f[0], f[1], cfg.max_word_occurrence, cfg.tol_frac, cfg.max_hypotheses,
                              cfg.seed, gq, gb, ext_b, corr, cfg.inlier_spread, ext_q)
        return sim, inl

    def query(self, keypoints: np.ndarray, words: np.ndarray, k: int | None = None,
              exclude_image_id: int | None = None, signatures: np.ndarray | None = None) -> list[Hit]:
        """Rank collection images for a query given by its keypoints and words.

        Parameters
        ----------
        keypoints : (N, 4) float32
        words : (N,) int32
        k : int, optional
            Results returned (default ``cfg.k``).
        exclude_image_id : int, optional
            Leave this image out (the query itself when it belongs to the collection).
        signatures : (N,) uint64, optional
            The query's Hamming signatures (:mod:`index.hamming`); with them (and stored
            ones) the re-rank scores by Hamming-embedding similarity and checks only the
            correspondences the embedding keeps. Without them (a database indexed before the
            embedding) the re-rank is the one before the embedding: tf-idf cosine, every word
            correspondence, and the ``'tiers'`` score (cosine plus inliers when verified).

        Returns
        -------
        list of Hit, best first (see :class:`Hit` for what ``score`` means)
        """
        cfg = self.cfg
        k = k or cfg.k
        excl = self._slot.get(int(exclude_image_id)) if exclude_image_id is not None else None
        qw, qv = self._vector(words)
        n_short = max(cfg.shortlist, k) if cfg.spatial else k
        slots, cos = self.ivf.search(qw, qv, n_short, exclude_slot=excl)
        r = _Ranked(self.ivf.image_ids_[slots].astype(np.int64), cos.astype(np.float32))
        use_he = cfg.hamming and signatures is not None and len(signatures) == len(words)
        side = None
        if cfg.spatial and len(r.ids):
            short = [int(i) for i in r.ids[:cfg.shortlist]]
            self.prefetch(short)
            # the query's words are grouped once for the whole shortlist, each collection
            # image's (and its keypoint extent) once while it stays cached: regrouping per
            # pair was a third of the check's cost
            side = self._side(keypoints, words, signatures if use_he else None)
            for j, i in enumerate(short):
                r.set_check(j, *self._verify(side, i))
        if cfg.query_expansion and side is not None and (r.inl >= cfg.min_spatial_inliers).any():
            self._expand(r, (qw, qv), side, excl, use_he)
        # the logistic is fitted on Hamming-embedding similarities; a query without them (a
        # database indexed before the embedding) is ranked and scored as before it: on tune62
        # the logistic of the cosine ranked worse than that (top-20 mAP 0.869 against 0.885)
        fusion = cfg.fusion if use_he or cfg.fusion not in ("logistic", "verified", "verified_only") else "tiers"
        score = fuse_scores(r.sim, r.inl, cfg, fusion)
        # photos the embedding scored rank above those it did not: their similarity is on
        # another scale (a tf-idf cosine, not a Hamming-embedding similarity)
        order = np.lexsort((r.ids, -score, ~r.checked))[:k]
        return [Hit(int(r.ids[j]), float(score[j]), float(r.cos[j]), int(r.inl[j]), float(r.sim[j]),
                    {"via": int(r.via[j])} if r.via[j] else {}) for j in order]

    def _expand(self, r: _Ranked, query_vec: tuple, side: tuple, excl, use_he: bool) -> None:
        """Query expansion (Chum et al. 2007) in place on the query's ranked candidates ``r``.

        The tf-idf vectors of the query and its ``qe_top`` best verified hits (most inliers)
        are averaged and searched again; up to ``qe_candidates`` photos it finds that the
        query's own shortlist missed are checked against the query. Then the ``qe_candidates``
        best unverified candidates are checked against each of those verified hits: one that verifies against
        a hit is verified through it, with the fewer inliers of the two links (query -> hit
        -> photo: a chain is as strong as its weaker check) and ``via`` the hit. Same place
        seen by another device or light often verifies against a photo between the two.
        """
        cfg = self.cfg
        verified = r.inl >= cfg.min_spatial_inliers
        top = np.argsort(-r.inl, kind="stable")[:cfg.qe_top]
        top = top[verified[top]]
        top_ids = [int(r.ids[t]) for t in top]
        self.prefetch(top_ids)
        vecs = [query_vec] + [self._vector(self._cache[i][1]) for i in top_ids]
        uw, inv = np.unique(np.concatenate([v[0] for v in vecs]), return_inverse=True)
        av = np.bincount(inv, weights=np.concatenate([v[1] for v in vecs])).astype(np.float32)
        av /= max(float(np.linalg.norm(av)), 1e-12)
        n = cfg.qe_candidates
        s2, c2 = self.ivf.search(uw, av, max(cfg.shortlist, n), exclude_slot=excl)
        known = set(r.ids.tolist())
        new = [(int(i), float(c)) for i, c in zip(self.ivf.image_ids_[s2], c2, strict=True) if int(i) not in known][:n]
        if new:
            # the expanded query's cosine: the query's own is not known for a photo outside its list
            j0 = r.extend([i for i, _ in new], [c for _, c in new])
            self.prefetch([i for i, _ in new])
            for j, (i, _) in enumerate(new, start=j0):
                r.set_check(j, *self._verify(side, i))
        verified = r.inl >= cfg.min_spatial_inliers
        cand = [int(j) for j in np.lexsort((r.ids, -r.sim, ~r.checked)) if not verified[j]][:n]
        if not cand:
            return
        self.prefetch([*top_ids, *(int(r.ids[j]) for j in cand)])
        via_inl = np.zeros(len(cand), np.int64)
        via = np.zeros(len(cand), np.int64)
        for t, e in zip(top, top_ids, strict=True):
            kp_e, w_e, sig_e = self._cache[e]
            side_e = self._side(kp_e, w_e, sig_e if use_he and sig_e is not None else None)
            for c, j in enumerate(cand):
                chain = min(self._verify(side_e, int(r.ids[j]))[1], int(r.inl[t]))
                if chain >= cfg.min_spatial_inliers and chain > via_inl[c]:
                    via_inl[c], via[c] = chain, e
        for c, j in enumerate(cand):
            if via[c]:
                r.inl[j], r.via[j] = via_inl[c], via[c]


class _Ranked:
    """A query's candidates as parallel arrays: ids, tf-idf cosine, similarity, spatial
    inliers, whether the embedding scored them, and the verified hit a photo was verified
    through (0: none)."""

    def __init__(self, ids: np.ndarray, cos: np.ndarray):
        self.ids, self.cos = ids, cos
        self.sim = cos.astype(np.float64)
        self.inl = np.zeros(len(ids), np.int64)
        self.checked = np.zeros(len(ids), bool)
        self.via = np.zeros(len(ids), np.int64)

    def set_check(self, j: int, sim: float | None, inliers: int) -> None:
        self.inl[j] = inliers
        if sim is not None:
            self.sim[j], self.checked[j] = sim, True

    def extend(self, ids: list[int], cos: list[float]) -> int:
        """Append candidates (unchecked); the index of the first."""
        j0 = len(self.ids)
        self.ids = np.r_[self.ids, np.asarray(ids, np.int64)]
        self.cos = np.r_[self.cos, np.asarray(cos, np.float32)]
        self.sim = np.r_[self.sim, np.asarray(cos, np.float64)]
        self.inl = np.r_[self.inl, np.zeros(len(ids), np.int64)]
        self.checked = np.r_[self.checked, np.zeros(len(ids), bool)]
        self.via = np.r_[self.via, np.zeros(len(ids), np.int64)]
        return j0


# The logistic model of "the two photos show the same place" given the re-rank's evidence
# (:func:`fuse_scores`): intercept, weight of ln(similarity + 1e-4), weight of ln(1 + inliers).
# Fitted on tuning photos only (never ../shared/data/validation/): the 3,782 ordered pairs of
# the 62 photos of six places of ../shared/data (bench/retrieval_unseen.py's set tune62), each
# pair's Hamming-embedding similarity and spatial inliers against "same place_label", by
# scikit-learn's LogisticRegression (C = 1e4), in bench/retrieval_fit_score.py (its output:
# bench/results/retrieval_fit_score.json; on those pairs a score in [0.5, 0.9) held 86 % same-place
# pairs, [0.9, 1] all 478 of them, [0, 0.1) 1.5 %). Refit after a change to the embedding, the
# similarity or the spatial check: `python bench/retrieval_fit_score.py --sets tune62` prints
# the three numbers to put here (and in the v8 migration's rewrite of stored scores only if
# it has not shipped).
FUSION_LOGIT = (-5.733, 0.912, 5.937)


def fuse_scores(sim: np.ndarray, inliers: np.ndarray, cfg: RetrieveConfig, fusion: str | None = None) -> np.ndarray:
    """The retrieval score of :class:`Hit`: similarity and spatial inliers on one scale.

    ``fusion='verified'`` (default): the estimated probability that the two photos show the
    same place, ``p = 1 / (1 + exp(-(b0 + b1 ln(sim + 1e-4) + b2 ln(1 + inliers))))`` with
    :data:`FUSION_LOGIT`, fitted for ``sim`` the Hamming-embedding similarity, and verified
    hits first: a hit with fewer than ``min_spatial_inliers`` inliers scores ``p`` times the
    least a verified hit can score (``sim`` 0, ``min_spatial_inliers`` inliers), so every
    verified hit ranks above every unverified one and the unverified keep their order (a
    conservative probability for them). ``'verified_only'``: the same with the inliers of an
    unverified hit counted 0 (its order is by similarity alone). ``'logistic'``: ``p`` without
    the tiers (the score before issue 38). A query without signatures is scored ``'tiers'``
    by :meth:`Retriever.query`. ``fusion='tiers'`` (the rule before the embedding):
    ``sim + inliers`` when ``inliers >= min_spatial_inliers`` (verified photos first, by
    inliers), ``sim`` otherwise. ``fusion='sim'``: the similarity alone.

    Parameters
    ----------
    sim : (H,) float
    inliers : (H,) int
    cfg : RetrieveConfig
    fusion : str, optional
        Overrides ``cfg.fusion``.

    Returns
    -------
    (H,) float64
    """
    sim = np.asarray(sim, np.float64)
    inl = np.asarray(inliers, np.float64)
    fusion = fusion or cfg.fusion
    if fusion in ("verified", "verified_only"):
        b0, b1, b2 = FUSION_LOGIT
        ok = inl >= cfg.min_spatial_inliers
        counted = inl if fusion == "verified" else np.where(ok, inl, 0.0)
        p = 1.0 / (1.0 + np.exp(-(b0 + b1 * np.log(np.maximum(sim, 0.0) + 1e-4) + b2 * np.log1p(counted))))
        # the least a verified hit can score (similarity 0, the fewest inliers): an unverified
        # hit's probability is scaled by it, so verified hits always come first and the
        # unverified keep their order
        floor = 1.0 / (1.0 + np.exp(-(b0 + b1 * np.log(1e-4) + b2 * np.log1p(cfg.min_spatial_inliers))))
        return np.where(ok, p, p * np.nextafter(floor, 0.0))
    if fusion == "logistic":
        b0, b1, b2 = FUSION_LOGIT
        z = b0 + b1 * np.log(np.maximum(sim, 0.0) + 1e-4) + b2 * np.log1p(inl)
        return 1.0 / (1.0 + np.exp(-z))
    if fusion == "tiers":
        return sim + np.where(inl >= cfg.min_spatial_inliers, inl, 0.0)
    if fusion == "sim":
        return sim
    raise ValueError(f"unknown fusion {fusion!r}")


def open_retriever(store: Store, cfg: RetrieveConfig = RetrieveConfig()) -> Retriever:
    """A :class:`Retriever` over the collection's stored inverted file.

    Term frequencies are weighted as the stored norms were (:func:`index.bow.collection_tf_mode`).
    """
    if store.count("bow_images") == 0:
        raise LookupError("no inverted file in the database (run `placemine retrieve` first)")
    return Retriever(read_inverted_file(store, collection_tf_mode(store)), store_feature_source(store), cfg)


def retrieve_features(store: Store, keypoints: np.ndarray, descriptors: np.ndarray, k: int | None = None,  # noqa: PLR0913 - the query's features, k and the optional prebuilt retriever and vocabulary
                      cfg: RetrieveConfig | None = None, retriever: Retriever | None = None,
                      vocab=None) -> list[Hit]:
    """Rank collection images for a query given as already-extracted features.

    Parameters
    ----------
    keypoints : (N, 4) float32
        In the query photo's oriented full-resolution pixels.
    descriptors : (N, 128) uint8
        SIFT descriptors.
    k : int, optional
        Hits returned (default ``cfg.k``).
    cfg : RetrieveConfig, optional
        Default: ``RetrieveConfig`` with ``k``.
    retriever, vocab : optional
        Reuse across many queries (see :func:`open_retriever`, :func:`index.vocab.read_vocabulary`).

    Returns
    -------
    list of Hit (unpacks as ``(image_id, score)``), best first
    """
    from index.vocab import read_vocabulary

    cfg = cfg or (RetrieveConfig() if k is None else RetrieveConfig(k=k))
    k = cfg.k if k is None else k
    vocab = vocab or read_vocabulary(store)
    retriever = retriever or open_retriever(store, cfg)
    words, sigs = assign_query_words(vocab, descriptors)
    return retriever.query(np.asarray(keypoints, np.float32), words, k=k, signatures=sigs)


def assign_query_words(vocab, descriptors: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Words and Hamming signatures of a query photo's descriptors.

    Parameters
    ----------
    vocab : index.vocab.Vocabulary
        With its embedding ``he_`` (None for a vocabulary built before it existed).
    descriptors : (N, 128) uint8
        SIFT descriptors.

    Returns
    -------
    words : (N,) int32
    signatures : (N,) uint64, or None without an embedding
    """
    if len(descriptors) == 0:
        return np.zeros(0, np.int32), np.zeros(0, np.uint64)
    x = rootsift(descriptors)
    # the collection's own search (index.bow.assign_words): the stored HNSW graph. A database
    # from before the graph was stored was assigned by the exact search, which a query then
    # keeps (building the graph here would cost one query more than it saves)
    words = vocab.predict_fast(x) if vocab.has_graph else vocab.predict(x)
    he = getattr(vocab, "he_", None)
    return words, (he.signatures(x, words) if he is not None else None)


def retrieve(store: Store, photo_path: str | os.PathLike, k: int | None = None, cfg: RetrieveConfig | None = None,  # noqa: PLR0913 - the photo, k, both configs and the optional prebuilt retriever and vocabulary
             extract_cfg: ExtractConfig | None = None, retriever: Retriever | None = None,
             vocab=None) -> list[Hit]:
    """Rank collection images for a photo that is not in the collection.

    The photo's features are extracted with the collection's own settings (last ``extract``
    run) unless ``extract_cfg`` is given; ``k`` hits (default ``cfg.k``) as
    :func:`retrieve_features` ranks them.

    Returns
    -------
    list of Hit (unpacks as ``(image_id, score)``), best first

    Raises
    ------
    index.imageio.ImageDecodeError
        When the photo cannot be decoded.
    LookupError
        When the collection has no vocabulary or inverted file yet.
    """
    kp, desc = extract_file(photo_path, extract_cfg or collection_extract_config(store))
    return retrieve_features(store, kp, desc, k=k, cfg=cfg, retriever=retriever, vocab=vocab)


# --- searching a collection: by vocabulary, or every photo of a small one -----------------------


