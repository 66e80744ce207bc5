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
4. optionally average the tf-idf vectors of the query and its best verified results and
   query again (average query expansion), which recovers views the query alone misses.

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

FUSIONS = ("logistic", "tiers", "sim")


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
        Average query expansion with the verified results.
    qe_top : int
        Verified results averaged into the expanded query.
    max_word_occurrence : int
        Words occurring more often than this in either image make no correspondences in the
        spatial check (bursts of repeated texture match everything).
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
    fusion : {'logistic', 'tiers', 'sim'}
        How the similarity and the spatial inliers make the score (:func:`fuse_scores`).
    """

    k: int = setting(20, "Results of a query.", flags=("-k", "--k"), min=1)
    shortlist: int = setting(100, "Photos re-ranked by the spatial check per query.", min=1)
    spatial: bool = setting(True, "Re-rank the shortlist by a spatial check of word correspondences.")
    min_spatial_inliers: int = setting(12, "Word-matched inliers of the spatial check for a retrieved "
                                           "photo to count as verified.", min=1)
    query_expansion: bool = setting(False, "Average query expansion with the verified results.")
    qe_top: int = setting(5, "Verified results averaged into the expanded query.", min=1)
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
    fusion: str = setting("logistic", "Score of a hit: logistic (probability of the same place, from "
                                      "similarity and spatial inliers), tiers (verified first, "
                                      "similarity + inliers), sim (similarity alone).", choices=FUSIONS)

    def __post_init__(self):
        if self.k < 1:
            raise ValueError("k must be positive")
        if self.shortlist < 1 or self.cache_images < 1:
            raise ValueError("shortlist and cache_images must be positive")
        if self.fusion not in FUSIONS:
            raise ValueError(f"unknown fusion {self.fusion!r}; choose one of {', '.join(FUSIONS)}")


@dataclass
class Hit:
    """One retrieved image.

    ``score`` orders the results (:func:`fuse_scores`; by default the estimated probability
    that the photo shows the query's place, from ``similarity`` and ``n_inliers``);
    ``similarity`` is the Hamming-embedding similarity of the re-rank (the tf-idf cosine for
    photos it did not score that way), ``tfidf`` the tf-idf cosine, ``n_inliers`` the
    spatially consistent word matches (0 when not checked). Photos the re-rank checked come
    first.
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
        ids = self.ivf.image_ids_[slots].astype(np.int64)
        inl = np.zeros(len(ids), np.int64)
        sim = cos.astype(np.float64).copy()
        use_he = cfg.hamming and signatures is not None and len(signatures) == len(words)
        checked = np.zeros(len(ids), bool)  # scored by the embedding's similarity
        if cfg.spatial and len(ids):
            feats = self._get_full([int(i) for i in ids[:cfg.shortlist]])
            # the query's words are grouped once for the whole shortlist, each collection
            # image's (and its keypoint extent) once while it stays cached: regrouping per
            # pair was a third of the check's cost
            gq = word_groups(words)
            self_q = self_similarity(gq, self.ivf.idf_, cfg.max_word_occurrence) if use_he else 0.0
            for j, i in enumerate(ids[:cfg.shortlist]):
                f = feats.get(int(i))
                if f is None:
                    continue
                gb, ext_b = self._check_cache(int(i), f[0], f[1])
                corr = None
                if use_he and f[2] is not None and len(f[2]) == len(f[1]):
                    ia, ib = word_correspondences(words, f[1], cfg.max_word_occurrence, gq, gb)
                    sim[j], keep = he_similarity(ia, ib, hamming(signatures[ia], f[2][ib]), words,
                                                 self.ivf.idf_, self_q, self._self_similarity(int(i), gb))
                    corr = (ia[keep], ib[keep])
                    checked[j] = True
                inl[j] = spatial_inliers(keypoints, words, f[0], f[1], cfg.max_word_occurrence,
                                         cfg.tol_frac, cfg.max_hypotheses, cfg.seed, gq, gb, ext_b, corr)
        verified = inl >= cfg.min_spatial_inliers
        if cfg.query_expansion and verified.any():
            top = np.argsort(-inl, kind="stable")[:cfg.qe_top]
            top = top[verified[top]]
            vecs = [(qw, qv)] + [self._vector(self._get([int(ids[t])])[int(ids[t])][1]) for t in top]
            allw = np.concatenate([v[0] for v in vecs])
            allv = np.concatenate([v[1] for v in vecs])
            uw, inv = np.unique(allw, return_inverse=True)
            av = np.bincount(inv, weights=allv).astype(np.float32)
            av /= max(float(np.linalg.norm(av)), 1e-12)
            s2, c2 = self.ivf.search(uw, av, n_short, exclude_slot=excl)
            # expanded scores rank everything not verified; verified keep their inliers
            known = {int(i): j for j, i in enumerate(ids)}
            new_ids, new_cos, new_inl, new_sim = list(ids), list(cos), list(inl), list(sim)
            new_chk = list(checked)
            qe_cos = {int(self.ivf.image_ids_[s]): float(c) for s, c in zip(s2, c2, strict=True)}
            for j, i in enumerate(new_ids):
                if not verified[j]:
                    new_cos[j] = max(float(new_cos[j]), qe_cos.get(int(i), 0.0))
                    if not new_chk[j]:
                        new_sim[j] = new_cos[j]
            for i, c in qe_cos.items():
                if i not in known:
                    new_ids.append(i)
                    new_cos.append(c)
                    new_inl.append(0)
                    new_sim.append(c)
                    new_chk.append(False)
            ids = np.array(new_ids, np.int64)
            cos = np.array(new_cos, np.float32)
            inl = np.array(new_inl, np.int64)
            sim = np.array(new_sim, np.float64)
            checked = np.array(new_chk, bool)
        # the logistic is fitted on Hamming-embedding similarities; a query without them (a
        # database indexed before the embedding) is ranked and scored as before it: on tune62
        # the logistic of the cosine ranked worse than that (top-20 mAP 0.869 against 0.885)
        fusion = cfg.fusion if use_he or cfg.fusion != "logistic" else "tiers"
        score = fuse_scores(sim, inl, cfg, fusion)
        # photos the embedding scored rank above those it did not: their similarity is on
        # another scale (a tf-idf cosine, not a Hamming-embedding similarity)
        order = np.lexsort((ids, -score, ~checked))[:k]
        return [Hit(int(ids[j]), float(score[j]), float(cos[j]), int(inl[j]), float(sim[j])) for j in order]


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

    ``fusion='logistic'`` (default): the estimated probability that the two photos show the
    same place, ``1 / (1 + exp(-(b0 + b1 ln(sim + 1e-4) + b2 ln(1 + inliers))))`` with
    :data:`FUSION_LOGIT`, fitted for ``sim`` the Hamming-embedding similarity (a query
    without signatures is scored ``'tiers'`` by :meth:`Retriever.query`). ``fusion='tiers'``
    (the rule before the embedding): ``sim + inliers`` when ``inliers >= min_spatial_inliers``
    (verified photos first, by inliers), ``sim`` otherwise. ``fusion='sim'``: the similarity
    alone.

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


def retrieve_features(store: Store, keypoints: np.ndarray, descriptors: np.ndarray, k: int = 20,
                      cfg: RetrieveConfig | None = None, retriever: Retriever | None = None,
                      vocab=None) -> list[Hit]:
    """Rank collection images for a query given as already-extracted features.

    Parameters
    ----------
    keypoints : (N, 4) float32
        In the query photo's oriented full-resolution pixels.
    descriptors : (N, 128) uint8
        SIFT descriptors.
    k : int
    cfg : RetrieveConfig, optional
    retriever, vocab : optional
        Reuse across many queries (see :func:`open_retriever`, :func:`index.vocab.read_vocabulary`).

    Returns
    -------
    list of Hit (unpacks as ``(image_id, score)``), best first
    """
    from index.vocab import read_vocabulary

    cfg = cfg or RetrieveConfig(k=k)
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


def retrieve(store: Store, photo_path: str | os.PathLike, k: int = 20, cfg: RetrieveConfig | None = None,
             extract_cfg: ExtractConfig | None = None, retriever: Retriever | None = None,
             vocab=None) -> list[Hit]:
    """Rank collection images for a photo that is not in the collection.

    The photo's features are extracted with the collection's own settings (last ``extract``
    run) unless ``extract_cfg`` is given.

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

# Collections of at most this many photos are matched exhaustively and get no vocabulary
# until they grow past it. At the default k = 20 pairs per photo the retrieval budget
# floor(k * n) covers all n (n - 1) / 2 pairs up to n = 2k + 1 = 41, so retrieval cannot prune
# there at all, and the vocabulary costs more than the pairs it would save a little above
# (bench/small_collections.py measures both sides; bench/README.md has the figures). Their
# queries compare the photo with every collection photo instead (:class:`ExhaustiveSearch`).
SMALL_COLLECTION_PHOTOS = 41


def small_collection(store: Store) -> int | None:
    """The number of photos with features when the collection is small enough to match
    exhaustively without a vocabulary (see ``SMALL_COLLECTION_PHOTOS``), else None."""
    from index.readers import count_features

    n = count_features(store)
    return n if n <= SMALL_COLLECTION_PHOTOS else None


def ratio_correspondences(xq: np.ndarray, xb: np.ndarray, ratio: float = 0.8) -> tuple[np.ndarray, np.ndarray]:
    """Lowe's ratio test of a query's descriptors against one photo's, one match per photo feature.

    Each query feature's two nearest features of the photo (exact search); it matches the
    nearest when that is nearer than ``ratio`` times the second (Lowe 2004, COLMAP's 0.8).
    A photo feature matched by several query features keeps the nearest.

    Parameters
    ----------
    xq : (N, 128) float32
        The query's RootSIFT descriptors (:func:`index.features.rootsift`).
    xb : (M, 128) float32
        The photo's.
    ratio : float

    Returns
    -------
    iq, ib : (K,) int64
        Matched query and photo features, by query feature; empty when either photo has fewer
        than two features or nothing passes.
    """
    import faiss

    empty = np.zeros(0, np.int64), np.zeros(0, np.int64)
    if len(xq) == 0 or len(xb) < 2:
        return empty
    d2, nn = faiss.knn(np.ascontiguousarray(xq, np.float32), np.ascontiguousarray(xb, np.float32), 2)
    d = np.sqrt(np.maximum(d2, 0.0))
    iq = np.nonzero((nn[:, 1] >= 0) & (d[:, 0] < ratio * d[:, 1]))[0]
    if len(iq) == 0:
        return empty
    ib = nn[iq, 0].astype(np.int64)
    order = np.lexsort((d2[iq, 0], ib))  # by photo feature, nearest first
    keep = np.ones(len(order), bool)
    keep[1:] = ib[order][1:] != ib[order][:-1]
    sel = np.sort(order[keep])
    return iq[sel].astype(np.int64), ib[sel]


def feature_overlap(kp_q: np.ndarray, xq: np.ndarray, kp_b: np.ndarray, xb: np.ndarray,
                    cfg: RetrieveConfig = RetrieveConfig(), ratio: float = 0.8) -> tuple[int, int]:
    """Ratio-test matches of a query and a photo, and how many of them the spatial check keeps.

    The exhaustive search's evidence (:class:`ExhaustiveSearch`): descriptor matches
    (:func:`ratio_correspondences`) take the place of word correspondences, and the spatial
    re-rank's similarity-then-affine check (:func:`spatial_inliers`, ``cfg``'s tolerance,
    hypotheses and seed) counts the consistent ones.

    Parameters
    ----------
    kp_q, kp_b : (N, 4), (M, 4) float32 keypoints
    xq, xb : (N, 128), (M, 128) float32 RootSIFT descriptors

    Returns
    -------
    (n_matches, n_inliers) : int
        Both 0 when nothing matches (no features, noise, another place).
    """
    iq, ib = ratio_correspondences(xq, xb, ratio)
    if len(iq) == 0:
        return 0, 0
    inl = spatial_inliers(kp_q, np.zeros(len(kp_q), np.int32), kp_b, np.zeros(len(kp_b), np.int32),
                          tol_frac=cfg.tol_frac, max_hypotheses=cfg.max_hypotheses, seed=cfg.seed,
                          correspondences=(iq, ib))
    return int(len(iq)), int(inl)


class ExhaustiveSearch:
    """Every photo of a collection too small for a vocabulary, scored against a query.

    No vocabulary and no inverted file (``placemine index`` builds none up to
    :data:`SMALL_COLLECTION_PHOTOS` photos): the query's descriptors are matched with each
    photo's (:func:`feature_overlap`). A hit's ``n_inliers`` are the spatially consistent
    ratio-test matches, its ``similarity`` the ratio-test matches and its ``score`` the
    consistent ones, each divided by ``sqrt(N_query * N_photo)`` (their features): the
    cosine of the two photos' feature sets when two features are "the same word" exactly when
    they match -- 1 for a photo against itself, 0 for photos with nothing in common. A
    score, like retrieval's, that orders photos; not retrieval's probability. ``tfidf`` is 0.

    Parameters
    ----------
    store : Store
    cfg : RetrieveConfig
        The spatial check's settings (``tol_frac``, ``max_hypotheses``, ``seed``) and ``k``.
    """

    exhaustive = True

    def __init__(self, store: Store, cfg: RetrieveConfig = RetrieveConfig()):
        from index.features import read_features

        self.cfg = cfg
        feats = read_features(store)
        self.image_ids = sorted(feats)
        self._kp = {i: np.asarray(feats[i][0], np.float32) for i in self.image_ids}
        self._x = {i: rootsift(feats[i][1]) for i in self.image_ids}

    def __len__(self) -> int:
        return len(self.image_ids)

    def query(self, keypoints: np.ndarray, descriptors: np.ndarray, k: int | None = None,
              exclude_image_id: int | None = None) -> list[Hit]:
        """Score every collection photo (see the class); the best ``k`` (default ``cfg.k``).

        Parameters
        ----------
        keypoints : (N, 4) float32
        descriptors : (N, 128) uint8 (N may be 0: every photo then scores 0)

        Returns
        -------
        list of Hit, best first (ties by image id); photos without a single ratio-test match
        are left out (none at all for a photo of noise or without features)
        """
        xq = rootsift(descriptors) if len(descriptors) else np.zeros((0, 128), np.float32)
        return self._rank(np.asarray(keypoints, np.float32), xq, k, exclude_image_id)

    def query_stored(self, image_id: int, k: int | None = None) -> list[Hit] | None:
        """:meth:`query` of a collection photo from its stored features (itself left out);
        None when it has none."""
        i = int(image_id)
        if i not in self._kp:
            return None
        return self._rank(self._kp[i], self._x[i], k, i)

    def _rank(self, kp: np.ndarray, xq: np.ndarray, k: int | None, exclude: int | None) -> list[Hit]:
        hits = []
        for i in self.image_ids:
            if i == exclude:
                continue
            n_match, n_inl = feature_overlap(kp, xq, self._kp[i], self._x[i], self.cfg)
            if n_match == 0:
                continue  # nothing in common: not a hit (as retrieval lists no photo of cosine 0)
            norm = float(np.sqrt(max(len(xq), 1) * max(len(self._x[i]), 1)))
            hits.append(Hit(i, n_inl / norm, 0.0, n_inl, n_match / norm))
        hits.sort(key=lambda h: (-h.score, h.image_id))
        return hits[:k or self.cfg.k]


class VocabularySearch:
    """:class:`Retriever` over the stored vocabulary and inverted file, from a query's features.

    Raises
    ------
    LookupError
        When the collection has no vocabulary or inverted file.
    """

    exhaustive = False

    def __init__(self, store: Store, cfg: RetrieveConfig = RetrieveConfig()):
        from index.vocab import read_vocabulary

        self.cfg = cfg
        self.vocab = read_vocabulary(store)
        self.retriever = open_retriever(store, cfg)

    def query(self, keypoints: np.ndarray, descriptors: np.ndarray, k: int | None = None,
              exclude_image_id: int | None = None) -> list[Hit]:
        """:meth:`Retriever.query` of a photo's features (its words assigned here); no features,
        no hits."""
        words, sigs = assign_query_words(self.vocab, descriptors)
        if len(words) == 0:
            return []
        return self.retriever.query(np.asarray(keypoints, np.float32), words, k=k,
                                    exclude_image_id=exclude_image_id, signatures=sigs)

    def query_stored(self, image_id: int, k: int | None = None) -> list[Hit] | None:
        """:meth:`query` of a collection photo from its stored keypoints and words (itself left
        out); None when it has none."""
        stored = self.retriever._get_full([int(image_id)]).get(int(image_id))
        if stored is None:
            return None
        kp, words, sigs = stored
        return self.retriever.query(np.asarray(kp, np.float32), words, k=k, exclude_image_id=int(image_id),
                                    signatures=sigs)


def open_search(store: Store, cfg: RetrieveConfig = RetrieveConfig()) -> VocabularySearch | ExhaustiveSearch:
    """How queries search this collection: its vocabulary, or every photo of a small collection.

    Raises
    ------
    LookupError
        A collection larger than :data:`SMALL_COLLECTION_PHOTOS` photos without a vocabulary
        and inverted file (not indexed yet), or one without features.
    """
    from index.readers import count_features, has_bag_of_words

    if has_bag_of_words(store):
        return VocabularySearch(store, cfg)
    n = count_features(store)
    if n == 0:
        raise LookupError("no features in the database (run `placemine index PHOTOS` first)")
    if n > SMALL_COLLECTION_PHOTOS:
        raise LookupError("no vocabulary in the database (run `placemine index` or `placemine vocab` "
                          "and `placemine retrieve`)")
    return ExhaustiveSearch(store, cfg)


class SimilarPhotos:
    """``placemine similar``: rank the collection for photos, the index loaded once.

    TF-IDF shortlist and spatial re-rank (:class:`Retriever`), no RANSAC; in a collection too
    small for a vocabulary every photo is scored (:class:`ExhaustiveSearch`). A photo that is
    in the collection (same content hash as an ``images`` row) is ranked from its stored
    features and left out of its own list; any other photo is extracted with the
    collection's settings.

    Parameters
    ----------
    store : Store
        An indexed collection (vocabulary and inverted file, or a small one's features).
    cfg : RetrieveConfig, optional

    Raises
    ------
    LookupError
        When the collection has no features, or no vocabulary and inverted file above
        :data:`SMALL_COLLECTION_PHOTOS` photos.
    """

    def __init__(self, store: Store, cfg: RetrieveConfig | None = None):
        self.store = store
        self.cfg = cfg or RetrieveConfig()
        self.search = open_search(store, self.cfg)
        self.extract_cfg = collection_extract_config(store)
        self._by_hash: dict[str, int] | None = None
        self._paths: dict[int, str] | None = None

    @property
    def exhaustive(self) -> bool:
        """Whether every collection photo is scored (no vocabulary), see :class:`ExhaustiveSearch`."""
        return self.search.exhaustive

    def _tables(self) -> None:
        if self._paths is None:
            r = self.store.query_df("SELECT image_id, path, content_hash FROM images")
            self._paths = dict(zip(r["image_id"].astype(int).tolist(), r["path"].tolist(), strict=True))
            self._by_hash = dict(zip(r["content_hash"].tolist(), r["image_id"].astype(int).tolist(), strict=True))

    def query(self, photo: str | os.PathLike, k: int = 20) -> list[dict]:
        """The ``k`` most similar collection photos, best first.

        Returns
        -------
        list of dict
            ``{"image_id": int, "path": str (images.path), "score": float (Hit.score),
            "n_inliers": int}``; empty when nothing matches (a photo without features).

        Raises
        ------
        ValueError
            When the photo is unreadable or ingest would refuse it (too small, corrupt, ...).
        """
        from index.ingest import probe_file

        self._tables()
        p = os.path.abspath(os.fspath(photo))
        probe = probe_file((os.path.dirname(p), os.path.basename(p)))
        if not probe["ok"]:
            raise ValueError(f"{photo}: {probe['reason']}")
        own = self._by_hash.get(probe["content_hash"])
        hits = self.search.query_stored(own, k=k) if own is not None else None
        if hits is None:
            try:
                kp, desc = extract_file(p, self.extract_cfg)
            except Exception as e:  # noqa: BLE001 - one line per bad photo, the batch goes on
                raise ValueError(f"{photo}: cannot extract features: {e}") from None
            hits = self.search.query(kp, desc, k=k, exclude_image_id=own)
        return [{"image_id": h.image_id, "path": self._paths.get(h.image_id), "score": round(h.score, 6),
                 "n_inliers": h.n_inliers} for h in hits if h.image_id != own]
