"""Searching the collection for a photo: the session a query or ``placemine similar`` holds.

:func:`open_search` gives :class:`VocabularySearch` (the vocabulary's retrieval,
:class:`index.retrieval.Retriever`) or, for a collection too small for a vocabulary
(:func:`small_collection`), :class:`ExhaustiveSearch`, which ranks every stored photo by
ratio-test descriptor matches; :class:`SimilarPhotos` ranks the collection for photo files.
"""

from __future__ import annotations

import os

import numpy as np

from index.features import collection_extract_config, extract_file, rootsift
from index.retrieval import Hit, RetrieveConfig, assign_query_words, open_retriever
from index.spatial import spatial_inliers
from index.store import Store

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
                          cfg.max_word_occurrence, cfg.tol_frac, cfg.max_hypotheses, cfg.seed,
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
              exclude_image_id: int | None = None, assigned=None) -> list[Hit]:
        """Score every collection photo (see the class); the best ``k`` (default ``cfg.k``).
        (``assigned`` is for :class:`VocabularySearch`'s signature: there are no words here.)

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
        from index.query_cache import query_arrays
        from index.retrieval import Retriever
        from index.vocab import read_vocabulary

        self.cfg = cfg
        # the query-time arrays mapped from beside the database (built there when missing or
        # stale); the database's tables when they cannot be had
        arrays = query_arrays(store)
        self.cached = arrays is not None
        if arrays is not None:
            self.vocab = arrays.vocabulary()
            self.retriever = Retriever(arrays.inverted_file(), arrays.feature_source(), cfg)
        else:
            self.vocab = read_vocabulary(store)
            self.retriever = open_retriever(store, cfg)

    def assign(self, descriptors: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """A photo's words and Hamming signatures (:func:`index.retrieval.assign_query_words`):
        what :meth:`query` needs of its descriptors, computable ahead of it (another thread:
        the vocabulary is only read)."""
        return assign_query_words(self.vocab, descriptors)

    def query(self, keypoints: np.ndarray, descriptors: np.ndarray, k: int | None = None,
              exclude_image_id: int | None = None, assigned=None) -> list[Hit]:
        """:meth:`Retriever.query` of a photo's features (its words assigned here, unless
        ``assigned`` gives :meth:`assign` of them); no features, no hits."""
        words, sigs = assigned if assigned is not None else self.assign(descriptors)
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

    def query(self, photo: str | os.PathLike, k: int | None = None) -> list[dict]:
        """The ``k`` most similar collection photos (default ``cfg.k``), best first.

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

        k = self.cfg.k if k is None else k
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
