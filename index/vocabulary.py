"""The visual vocabulary: faiss k-means over RootSIFT descriptors (:class:`Vocabulary`).

Large vocabularies are trained with approximate k-means (AKM, Philbin et al. 2007, "Object
retrieval with large vocabularies and fast spatial matching"): each Lloyd iteration assigns
the training points to their nearest centroid through an approximate nearest-neighbour index
(faiss HNSW or IVF, rebuilt on the centroids every iteration) instead of an exact search, which
they found to match exact k-means' retrieval quality at a fraction of its cost.

:class:`Vocabulary` follows scikit-learn's habits (``fit`` returns self, learned attributes
end in ``_``, randomness from the config's ``seed``), its settings a :class:`VocabConfig`. Photos
get their words through its assignment index (:meth:`Vocabulary.predict_fast`,
:mod:`index.vocab_assign`). The exact index (flat up to :data:`FLAT_MAX_WORDS` words, an HNSW
graph above) serves :meth:`Vocabulary.predict` and the drift test's quantization error.
Storage and the stage are :mod:`index.vocab`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from index.vocab_assign import (
    AKM_IVF_NPROBE,
    ASSIGN_NPROBE,
    DIM,
    HNSW_EF_SEARCH,
    HNSW_M,
    WordLists,
    graph_from_bytes,
    nearest_word,
    word_lists_index,
    words_ivf,
)
from index.vocab_settings import (
    AKM_MIN_WORDS,
    KMEANSPP_MAX_WORDS,
    KMEANSPP_POINTS_PER_WORD,
    VocabConfig,
    resolve_akm_index,
    resolve_init,
    resolve_kind,
    resolve_method,
)

# The AKM assignment index. IVF (nlist ~ 2 sqrt(k) cells, 16 probed; flat coarse quantizer
# trained once on the initial centroids) reaches the exact k-means objective within 0.05 %
# at a quarter of the CPU of the exact BLAS search (3 iterations on the 753k descriptors of
# the real bench set, 8,192 words: 10 vs 38 CPU s an iteration); HNSW (M=32, efSearch=16) at
# half, and its graph, rebuilt every iteration, loses centroids that k-means splits into
# near-duplicates (on tight planted clusters the objective doubled), so IVF is the default.
AKM_HNSW_M, AKM_EF_SEARCH, AKM_EF_CONSTRUCTION = 32, 16, 40
# faiss.contrib's two-level k-means (sqrt(k) coarse cells, then words within each cell): kept
# as an option; it lost ~0.03 mAP against one-level k-means (bench/retrieval_vocab.py).


def _train_with_progress(clus, X: np.ndarray, index, progress: Callable[[int], None] | None) -> None:
    """``clus.train(X, index)``, reporting finished iterations to ``progress`` as they end.

    faiss runs every iteration in one C++ call (releasing the GIL) and appends one entry per
    iteration to ``clus.iteration_stats``; a thread trains while this one polls that count.
    """
    if progress is None:
        clus.train(X, index)
        return
    import threading

    err: list[BaseException] = []

    def train():
        try:
            clus.train(X, index)
        except BaseException as e:  # noqa: BLE001 - re-raised in the caller's thread
            err.append(e)

    th = threading.Thread(target=train, name="faiss-kmeans", daemon=True)
    th.start()
    total = int(clus.niter) * max(1, int(clus.nredo))
    seen = 0
    while th.is_alive():
        th.join(0.25)
        now = min(total, max(seen, int(clus.iteration_stats.size())))
        if now > seen:
            progress(now - seen)
            seen = now
    if err:
        raise err[0]
    if total > seen:
        progress(total - seen)


class Vocabulary:
    """k-means visual words in RootSIFT space, with a faiss index for assignment.

    Parameters
    ----------
    n_words : int
        Number of visual words (k).
    cfg : VocabConfig
        ``n_iter`` (faiss ``niter``), ``seed`` (faiss' initialisation and sampling),
        ``index_kind`` (the exact index of :meth:`predict` and :meth:`quantization_error`;
        photos are assigned through :meth:`predict_fast` whatever the kind),
        ``points_per_word`` (faiss subsamples the training set to this many points per
        centroid), ``method`` and ``akm_index``; their ``auto`` values resolve in
        :mod:`index.vocab_settings`. ``method``: ``flat`` is exact faiss k-means, ``akm``
        approximate k-means, each iteration's assignment through the ``akm_index`` (Philbin et
        al. 2007), ``two-level`` faiss' two-level clustering (``sqrt(k)`` coarse cells, then
        words within each cell). ``akm_index``: IVF (``~2 sqrt(k)`` cells, 16 probed, faiss'
        scanner), the same cells and probes scored by matrix products (``lists``,
        :func:`index.akm.list_kmeans`: faiss' Python Lloyd loop, random seeding, one run) or
        HNSW (``M=32, efSearch=16``). ``n_words`` of the config is not read (``n_words`` is).
    init : {'auto', 'kmeans++', 'random'}
        Seeding: scikit-learn's k-means++ on a subsample (4 points per word, at least 256)
        for vocabularies up to 512 words, where random seeding often leaves two seeds in one
        true cluster; faiss' random seeding above (k-means++ is sequential in k).
    n_redo : int
        k-means runs from different initialisations; the best objective is kept.

    Attributes
    ----------
    centroids_ : (n_words, 128) float32
    inertia_ : float
        Sum of squared distances of the training points to their centroid (with ``akm``, to
        the centroid the approximate search found).
    n_train_ : int
    index_kind_ : str
    method_ : str
        The k-means method used.
    """

    def __init__(self, n_words: int, cfg: VocabConfig = VocabConfig(), init: str = "auto", n_redo: int = 1):
        self.n_words = n_words
        self.n_iter = cfg.n_iter
        self.seed = cfg.seed
        self.index_kind = cfg.index_kind
        self.max_points_per_centroid = cfg.points_per_word
        self.method = cfg.method
        self.akm_index = cfg.akm_index
        self.init = init
        self.n_redo = n_redo
        # the HNSW graph's degree and search breadth (the exact index of `hnsw` vocabularies,
        # and the assignment graph of one stored before the words' inverted file)
        self.hnsw_m, self.ef_search = HNSW_M, HNSW_EF_SEARCH

    def fit(self, X: np.ndarray, progress: Callable[[int], None] | None = None) -> Vocabulary:
        """Cluster descriptors.

        Parameters
        ----------
        X : (N, 128) float32
            Training descriptors (RootSIFT), ``N >= n_words``.
        progress : callable, optional
            Called with the k-means iterations finished since its last call (``n_iter``
            in all), while faiss trains.

        Returns
        -------
        self
        """
        import faiss

        X = np.ascontiguousarray(X, dtype=np.float32)
        if X.ndim != 2 or X.shape[1] != DIM:
            raise ValueError(f"descriptors must be (N, {DIM}), got {X.shape}")
        if len(X) < self.n_words:
            raise ValueError(f"{len(X)} descriptors cannot make {self.n_words} words")
        method = resolve_method(self.method, self.n_words)
        if method == "two-level":
            return self._fit_two_level(X)
        if method == "akm" and resolve_akm_index(self.akm_index, self.n_words) == "lists":
            return self._fit_lists(X, progress)
        k = int(self.n_words)
        clus = faiss.Clustering(DIM, k)
        clus.niter = int(self.n_iter)
        clus.seed = int(self.seed)
        clus.nredo = int(self.n_redo)
        clus.max_points_per_centroid = int(self.max_points_per_centroid)
        clus.min_points_per_centroid = 1
        clus.verbose = False
        if resolve_init(self.init, self.n_words) == "kmeans++":
            faiss.copy_array_to_vector(self._kmeanspp(X).ravel(), clus.centroids)
        index = faiss.IndexFlatL2(DIM) if method == "flat" else self._akm_index()
        _train_with_progress(clus, X, index, progress)
        self.centroids_ = faiss.vector_to_array(clus.centroids).astype(np.float32).reshape(k, DIM)
        stats = clus.iteration_stats
        self.inertia_ = float(stats.at(stats.size() - 1).obj) if stats.size() else float("nan")
        self.n_train_ = int(len(X))
        self.method_ = method
        self._build_index()
        return self

    def _kmeanspp(self, X: np.ndarray) -> np.ndarray:
        from sklearn.cluster import kmeans_plusplus
        from threadpoolctl import threadpool_limits

        rng = np.random.default_rng(self.seed)
        n_sub = min(len(X), max(KMEANSPP_POINTS_PER_WORD * self.n_words, 256))
        sub = X[rng.choice(len(X), n_sub, replace=False)]
        # one BLAS thread: k-means++ makes k tiny BLAS calls, where a threaded BLAS on a
        # busy machine is 5-10x slower (measured: 52 s -> 7 s for 512 words, 8k points)
        with threadpool_limits(limits=1):
            init, _ = kmeans_plusplus(sub, int(self.n_words), random_state=int(self.seed))
        return np.ascontiguousarray(init, dtype=np.float32)

    def _fit_lists(self, X: np.ndarray, progress: Callable[[int], None] | None) -> Vocabulary:
        from index.akm import list_kmeans

        if resolve_init(self.init, self.n_words) == "kmeans++":
            raise ValueError("akm_index 'lists' seeds at random: use it with init 'random' (or more than "
                             f"{KMEANSPP_MAX_WORDS} words)")
        k = int(self.n_words)
        rng = np.random.default_rng(self.seed)
        if len(X) > k * self.max_points_per_centroid:  # as faiss' Clustering subsamples
            X = X[np.sort(rng.choice(len(X), k * self.max_points_per_centroid, replace=False))]
        best = None
        for r in range(max(1, int(self.n_redo))):
            cents, obj = list_kmeans(X, k, int(self.n_iter), seed=int(self.seed) + r, nprobe=AKM_IVF_NPROBE,
                                     progress=progress)
            if best is None or obj < best[1]:
                best = (cents, obj)
        self.centroids_, self.inertia_ = best
        self.n_train_ = int(len(X))
        self.method_ = "akm"
        self._build_index()
        return self

    def _akm_index(self):
        """The approximate index faiss' Clustering resets and refills with the centroids each iteration."""
        import faiss

        if resolve_akm_index(self.akm_index, self.n_words) == "hnsw":
            index = faiss.IndexHNSWFlat(DIM, AKM_HNSW_M)
            index.hnsw.efSearch = AKM_EF_SEARCH
            index.hnsw.efConstruction = AKM_EF_CONSTRUCTION
            return index
        if resolve_akm_index(self.akm_index, self.n_words) == "ivf":
            # Clustering trains the coarse cells once, on the initial centroids (k points)
            return words_ivf(int(self.n_words), int(self.seed))
        raise ValueError(f"unknown akm_index {self.akm_index!r}")

    def _fit_two_level(self, X: np.ndarray) -> Vocabulary:
        from faiss.contrib.clustering import two_level_clustering

        k = int(self.n_words)
        rng = np.random.default_rng(self.seed)
        if len(X) > k * self.max_points_per_centroid:  # faiss would subsample each cell anyway
            X = X[np.sort(rng.choice(len(X), k * self.max_points_per_centroid, replace=False))]
        n_coarse = int(round(math.sqrt(k)))
        # the coarse level runs n_iter iterations; the cells faiss' default 25 (cheap: ~sqrt(k)
        # words each). faiss fixes both levels' niter / max_points_per_centroid itself.
        cents, _ = two_level_clustering(X, n_coarse, k, rebalance=True, clustering_niter=int(self.n_iter),
                                        seed=int(self.seed), min_points_per_centroid=1)
        self.centroids_ = np.ascontiguousarray(cents, dtype=np.float32)
        self.n_train_ = int(len(X))
        self.method_ = "two-level"
        self._build_index()
        # the objective, estimated on a subsample (a full exact pass would cost one flat
        # k-means iteration, more than the whole two-level training)
        sub = X[rng.choice(len(X), min(len(X), 20_000), replace=False)]
        d, _ = self.index_.search(sub, 1)
        self.inertia_ = float(d.sum()) * len(X) / len(sub)
        return self

    def _build_index(self) -> None:
        # both indexes are built on first use: a vocabulary read back to assign words needs
        # no exact index, one read for the drift test no assignment index
        self.index_kind_ = resolve_kind(self.index_kind, self.n_words)
        self._index = None
        self._graph = None
        self._lists = None

    @property
    def index_(self):
        """The exact word index of :meth:`predict` (flat, or an HNSW graph for the ``hnsw``
        kind), built on first use."""
        if getattr(self, "_index", None) is None:
            if not hasattr(self, "centroids_"):
                raise AttributeError("index_")  # not fitted
            g = getattr(self, "_graph", None)
            if self.index_kind_ == "hnsw" and g is not None and hasattr(g, "hnsw"):
                self._index = g  # a stored graph of an earlier vocabulary serves as both
            elif self.index_kind_ == "hnsw":
                self._index = self._hnsw()
            else:
                import faiss

                self._index = faiss.IndexFlatL2(DIM)
                self._index.add(self.centroids_)
        return self._index

    def _hnsw(self):
        """An HNSW graph over the centroids, built serially."""
        import faiss

        index = faiss.IndexHNSWFlat(DIM, int(self.hnsw_m))
        index.hnsw.efSearch = int(self.ef_search)
        # one thread: a graph built in parallel depends on thread timing; built serially it is
        # the same graph every time (and stored, see graph_bytes), so a query's words are the
        # ones its database twin got (16,384 words: ~1 s)
        n_threads = faiss.omp_get_max_threads()
        faiss.omp_set_num_threads(1)
        try:
            index.add(self.centroids_)
        finally:
            faiss.omp_set_num_threads(n_threads)
        return index

    @property
    def has_graph(self) -> bool:
        """Whether the assignment index of :meth:`predict_fast` is at hand (else it is built on
        use): the graph, or its word lists alone (:meth:`adopt_lists`)."""
        return getattr(self, "_graph", None) is not None or getattr(self, "_lists", None) is not None

    def word_lists(self):
        """The :class:`index.vocab_assign.WordLists` of the words' inverted file :meth:`graph`
        (what :meth:`predict_fast` searches), made on first use."""
        if getattr(self, "_lists", None) is None:
            g = self.graph()
            self._lists = WordLists(g, self.centroids_, g.nprobe)
        return self._lists

    def adopt_lists(self, lists) -> None:
        """Assign words through ``lists`` (:class:`index.vocab_assign.WordLists` of this
        vocabulary's stored inverted file, read back from flat files by
        :class:`index.query_cache.QueryArrays`) without the faiss index they came from: for
        queries only, which never write the vocabulary (:meth:`graph_bytes` would build a
        new index)."""
        self._lists = lists

    def graph(self):
        """The assignment index of :meth:`predict_fast`: the words' inverted file
        (:func:`word_lists_index`), built on first use or read back with the vocabulary, or
        the HNSW graph a vocabulary stored before the inverted file was read back with."""
        if not hasattr(self, "centroids_"):
            raise RuntimeError("Vocabulary is not fitted")
        if getattr(self, "_graph", None) is None:
            self._graph = word_lists_index(self.centroids_, int(self.seed))
        return self._graph

    def graph_bytes(self) -> np.ndarray:
        """:meth:`graph` serialized by faiss, ``(B,) uint8`` (what ``vocabularies.assign_index``
        stores)."""
        import faiss

        return faiss.serialize_index(self.graph())

    def set_graph_bytes(self, data) -> bool:
        """Adopt a serialized graph (:meth:`graph_bytes`) when it fits these centroids.

        Returns False (and keeps whatever index it had) for bytes this faiss cannot read or a
        graph of another vocabulary size.
        """
        return self._adopt_graph(graph_from_bytes(data))

    def _adopt_graph(self, g) -> bool:
        if g is None or g.ntotal != len(self.centroids_):
            return False
        if hasattr(g, "hnsw"):
            g.hnsw.efSearch = int(self.ef_search)
        else:
            g.nprobe = min(ASSIGN_NPROBE, g.nlist)
        self._graph = g
        self._lists = None
        self._graph_is_stored = False  # until a store says it holds this one (use_stored_graph)
        return True

    @classmethod
    def from_centroids(cls, centroids: np.ndarray, graph=None, cfg: VocabConfig = VocabConfig()) -> Vocabulary:
        """A fitted vocabulary from stored centroids ``(n_words, 128) float32`` and, optionally,
        its stored assignment index (:meth:`graph_bytes`, or the index :func:`graph_from_bytes`
        read from them); ``cfg`` the settings it was built with (``index_kind``, ``n_iter``,
        ``seed``)."""
        v = cls(len(centroids), cfg)
        v.centroids_ = np.ascontiguousarray(centroids, dtype=np.float32)
        v.inertia_ = float("nan")
        v.n_train_ = 0
        if isinstance(graph, (bytes, bytearray, memoryview, np.ndarray)):
            graph = graph_from_bytes(graph)
        v._build_index()
        if graph is not None:
            v._adopt_graph(graph)
        return v

    def quantization_error(self, X: np.ndarray) -> float:
        """Mean squared distance of descriptors to their nearest word (the k-means objective
        per point, on any descriptors).

        Parameters
        ----------
        X : (N, 128) float32
            RootSIFT descriptors.

        Returns
        -------
        float
            NaN when ``X`` is empty.
        """
        if not hasattr(self, "index_"):
            raise RuntimeError("Vocabulary is not fitted")
        X = np.ascontiguousarray(X, dtype=np.float32)
        if len(X) == 0:
            return float("nan")
        d, _ = self.index_.search(X, 1)
        return float(np.mean(d[:, 0], dtype=np.float64))

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Nearest word of each descriptor, by the exact index for up to :data:`FLAT_MAX_WORDS`
        words (the graph above). Not how photos get their words (:meth:`predict_fast`).

        Parameters
        ----------
        X : (N, 128) float32
            RootSIFT descriptors.

        Returns
        -------
        (N,) int32
        """
        if not hasattr(self, "index_"):
            raise RuntimeError("Vocabulary is not fitted")
        return nearest_word(self.index_, X)

    def predict_approx(self, X: np.ndarray, block: int = 131_072) -> np.ndarray:
        """Nearest word of each descriptor through an inverted file over the words (the index
        approximate k-means iterates with: ``~2 sqrt(k)`` cells, 16 probed), in blocks.

        For the Hamming embedding's training sample, whose words only place per-word medians:
        the exact search of 1M descriptors against 8,192 words took 164 s on one core, most
        of the vocabulary stage after k-means; this finds the same word for ~99 % of them
        (tested) at a small fraction of that. Vocabularies below :data:`AKM_MIN_WORDS` words
        search exactly (:meth:`predict`).

        Parameters
        ----------
        X : (N, 128) float32
        block : int
            Descriptors searched at a time (bounds faiss' per-query buffers).

        Returns
        -------
        (N,) int32
        """
        if not hasattr(self, "centroids_"):
            raise RuntimeError("Vocabulary is not fitted")
        k = len(self.centroids_)
        if k < AKM_MIN_WORDS:
            return self.predict(X)
        ivf = words_ivf(k, int(self.seed))
        ivf.train(self.centroids_)
        ivf.add(self.centroids_)
        out = np.empty(len(X), np.int32)
        for s in range(0, len(X), block):
            out[s:s + block] = nearest_word(ivf, X[s:s + block])
        return out

    def predict_fast(self, X: np.ndarray) -> np.ndarray:
        """Nearest word of each descriptor through the assignment index (:meth:`graph`): how
        every photo gets its words, the collection's (:func:`index.bow.assign_words`) and a
        query's (:func:`index.retrieval.assign_query_words`).

        One index for both, so a collection photo queried gets exactly its stored words; the
        index is stored with the vocabulary and read back with it, so a rerun assigns new
        photos with the same one. The words' inverted file (:class:`WordLists`,
        :data:`ASSIGN_NPROBE`) scores ``~nprobe / (2 sqrt(k))`` of the words per descriptor
        by matrix products; a vocabulary stored with an HNSW graph keeps assigning through
        it (:data:`HNSW_EF_SEARCH`), so its photos' words stay the ones they got.

        Parameters
        ----------
        X : (N, 128) float32
            RootSIFT descriptors.

        Returns
        -------
        (N,) int32
        """
        if getattr(self, "_lists", None) is None and hasattr(self.graph(), "hnsw"):
            return nearest_word(self.graph(), X)
        return self.word_lists().nearest(X)

