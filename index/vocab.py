"""The visual vocabulary (`placemine vocab`): faiss k-means over RootSIFT descriptors.

Large vocabularies are trained with approximate k-means (AKM, Philbin et al. 2007, "Object
retrieval with large vocabularies and fast spatial matching"): each Lloyd iteration assigns
the training points to their nearest centroid through an approximate nearest-neighbour index
(faiss HNSW or IVF, rebuilt on the centroids every iteration) instead of an exact search, which
they found to match exact k-means' retrieval quality at a fraction of its cost.

:class:`Vocabulary` follows scikit-learn's habits (parameters in ``__init__``, ``fit`` returns
self, learned attributes end in ``_``, randomness from ``seed``). It persists to the
``vocabularies`` / ``vocab_words`` tables, never to a pickle. Every photo's words, the
collection's (``placemine retrieve``) and a query's, are found through one assignment index
over the centroids (:meth:`Vocabulary.predict_fast`): an inverted file of the words whose
probed cells are scored by matrix products, trained serially (so the same index every time)
and stored with them (``vocabularies.assign_index``): a query's words are exactly the ones its
database twin got, also after a rerun adds photos. A vocabulary stored with an HNSW graph
(before the inverted file) keeps assigning through that graph. The exact index (flat up to
:data:`FLAT_MAX_WORDS` words, an HNSW graph above) serves :meth:`Vocabulary.predict` and the
drift test's quantization error.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from index.config import setting
from index.features import iter_features, rootsift
from index.stage import Progress, ProgressBar
from index.store import Store, config_hash

DIM = 128
MIN_WORDS, MAX_WORDS = 2**12, 2**20
MIN_TRAIN_PER_WORD = 16
# Up to this many words the exact index (`predict`, the drift test's quantization error) is a
# flat search; above it the HNSW graph. Photos are never assigned by the flat search: its cost
# is descriptors x words, and the default word count grows with the collection, so assigning
# the collection grew quadratically (bench/scale.py, run of 2a7b20a: 751 of the retrieve stage's 880 s at
# 1,000 synthetic photos, 16,384 words). The graph's cost grows ~log(words); see
# docs/retrieval.md "Word assignment" for its seconds and mAP.
FLAT_MAX_WORDS = 2**14
# k-means++ seeding (scikit-learn's, on a subsample) only for small vocabularies: its cost is
# sequential in k, and above a few hundred words random seeding loses little on real
# descriptors (faiss' default; the big vocabularies of the literature are seeded so).
KMEANSPP_MAX_WORDS = 512
KMEANSPP_POINTS_PER_WORD = 4
# From this many words on, k-means is approximate (AKM): below it an exact search of a few
# hundred centroids is as cheap as any approximate index.
AKM_MIN_WORDS = 2048
# The AKM assignment index. IVF (nlist ~ 2 sqrt(k) cells, 16 probed; flat coarse quantizer
# trained once on the initial centroids) reaches the exact k-means objective within 0.05 %
# at a quarter of the CPU of the exact BLAS search (3 iterations on the 753k descriptors of
# the real bench set, 8,192 words: 10 vs 38 CPU s an iteration); HNSW (M=32, efSearch=16) at
# half, and its graph, rebuilt every iteration, loses centroids that k-means splits into
# near-duplicates (on tight planted clusters the objective doubled), so IVF is the default.
AKM_HNSW_M, AKM_EF_SEARCH, AKM_EF_CONSTRUCTION = 32, 16, 40
# From this many words on, AKM's assignment scores the same IVF cells and probes by matrix
# products (index/akm.py) instead of faiss' IVF scanner, which computes one 128-d distance at a
# time. On the 979k sampled descriptors of a 1,000-photo synthetic collection, 32,768 words:
# 14.9 s against 24.0 s wall an iteration (26 vs 46 CPU s), objective equal to 0.01 %; at
# 8,192 words the scanner is cheaper (14.6 vs 23.1 CPU s), its cells being small.
AKM_LISTS_MIN_WORDS = 2**15
AKM_IVF_NPROBE = 16
# The HNSW assignment graph (`predict_fast` of a vocabulary stored with one, before the words'
# inverted file below; still the exact index of `hnsw` vocabularies): the same graph degree as
# AKM, a wider search than training uses (word assignment is done once per descriptor). At efSearch
# 32, on 437k descriptors of 200 synthetic photos, 16,384 words, 2 cores: the exact word for
# 99.89 % of them in 18 s against the flat search's 112 s (bench/results/assign_speed.json); top-20
# mAP on tune62 0.9601 against 0.9550 with the collection assigned exactly (4,096 words).
HNSW_M, HNSW_EF_SEARCH = 32, 32
# The words' inverted file that assigns photos now (`WordLists`, predict_fast): each descriptor
# scores the words of its ASSIGN_NPROBE nearest cells (of ~2 sqrt(k)) by matrix products. On
# 161k descriptors of the 5,000-photo synthetic collection (32,768 words, 256 cells, 2 cores):
# the exact word for 99.77 % of them at 15.6 us each, where the HNSW graph found 99.79 % at
# 35-49 us (16 cells: 98.3 %; 24: 99.4 %). A vocabulary stored with an HNSW graph keeps it.
ASSIGN_NPROBE = 32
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


def default_n_words(n_descriptors: int, max_train: int | None = None) -> int:
    """A vocabulary size for a collection with this many descriptors.

    About one word per 128 descriptors (4,096 words for 0.5M descriptors, as in the anchor
    measurements), rounded to a power of two and clipped to 2^12 .. 2^20, and never more
    than k-means can train: at least :data:`MIN_TRAIN_PER_WORD` (16) training descriptors per
    word, counted in the sample k-means sees (at most ``max_train``), not in the collection.
    Philbin et al. (2007) trained their 1M words on 16.7M descriptors, ~16 a word. Without
    the sample's bound a 5,000-photo synthetic collection (11.9M descriptors) asked for
    131,072 words of a 1M-descriptor sample, 7 descriptors a word.
    Tiny collections (tests) get fewer words by the same rule.

    Parameters
    ----------
    n_descriptors : int
        Descriptors of the collection.
    max_train : int, optional
        The most descriptors k-means samples (:attr:`VocabConfig.max_train`); None: all.
    """
    if n_descriptors <= 0:
        raise ValueError("no descriptors to build a vocabulary from")
    k = 2 ** round(math.log2(max(1.0, n_descriptors / 128.0)))
    k = int(min(max(k, MIN_WORDS), MAX_WORDS))
    n_train = n_descriptors if max_train is None else min(n_descriptors, int(max_train))
    cap = 2 ** int(math.floor(math.log2(max(2, n_train // MIN_TRAIN_PER_WORD))))
    return int(max(2, min(k, cap)))


def _words_ivf(n_words: int, seed: int):
    """An empty inverted file for ``n_words`` words: ``~2 sqrt(k)`` cells (a power of two),
    :data:`AKM_IVF_NPROBE` probed. AKM's assignment index, :meth:`Vocabulary.predict_approx`'s, and
    (probed :data:`ASSIGN_NPROBE` at a time) the words' inverted file (:func:`word_lists_index`)."""
    import faiss

    nlist = int(2 ** round(math.log2(max(1.0, 2 * math.sqrt(n_words)))))
    index = faiss.IndexIVFFlat(faiss.IndexFlatL2(DIM), DIM, nlist)
    index.cp.min_points_per_centroid = 1
    index.cp.seed = int(seed)
    index.nprobe = min(AKM_IVF_NPROBE, nlist)
    return index


def _nearest(index, X: np.ndarray) -> np.ndarray:
    """(N,) int32 nearest word of each row of X (N, 128) in a faiss index of the words."""
    X = np.ascontiguousarray(X, dtype=np.float32)
    if len(X) == 0:
        return np.zeros(0, np.int32)
    _, idx = index.search(X, 1)
    return idx[:, 0].astype(np.int32)


def graph_from_bytes(data):
    """The assignment index serialized in ``data`` (:meth:`Vocabulary.graph_bytes`): the words'
    inverted file, or the HNSW graph a vocabulary stored before it; None when this faiss
    cannot read it or it is neither over 128-d vectors."""
    import faiss

    try:
        g = faiss.deserialize_index(np.frombuffer(data, np.uint8))
    except (RuntimeError, ValueError, TypeError):
        return None
    return g if g.d == DIM and (hasattr(g, "hnsw") or isinstance(g, faiss.IndexIVFFlat)) else None


def index_vectors(g) -> np.ndarray:
    """The ``(ntotal, 128) float32`` vectors a word index holds (HNSW or inverted file), by id."""
    import faiss

    if not hasattr(g, "hnsw"):
        faiss.extract_index_ivf(g).make_direct_map()
    return g.reconstruct_n(0, g.ntotal)


class WordLists:
    """Nearest-word search through the words' inverted file, scored by matrix products.

    The inverted file (a faiss ``IndexIVFFlat`` holding the words, :func:`word_lists_index`)
    gives the cells and which words each holds; a batch of descriptors finds its ``nprobe``
    nearest cells (:func:`index.akm.probe_cells`) and each cell's words are scored against all
    descriptors probing it in one BLAS product (:func:`index.akm.nearest_in_cells`), where
    faiss' HNSW search computes one distance at a time along the graph.

    Parameters
    ----------
    ivf : faiss.IndexIVFFlat
        The words' inverted file.
    centroids : (k, 128) float32
        The words, by id (those ``ivf`` holds).
    nprobe : int
    """

    def __init__(self, ivf, centroids: np.ndarray, nprobe: int):
        from faiss.contrib.inspect_tools import get_invlist

        from index.akm import CellMembers

        self.nprobe = int(min(nprobe, ivf.nlist))
        self.coarse = ivf.quantizer.reconstruct_n(0, ivf.nlist)
        lists = [get_invlist(ivf.invlists, cell)[0] for cell in range(ivf.nlist)]
        sizes = np.array([len(ids) for ids in lists], np.int64)
        order = np.concatenate(lists) if lists else np.zeros(0, np.int64)
        self.cells = CellMembers(order, np.concatenate([[0], np.cumsum(sizes)]), centroids)
        self.centroids = centroids

    def nearest(self, X: np.ndarray, block: int = 16_384, threads: int | None = None) -> np.ndarray:
        """(N,) int32 nearest word of each row of X (N, 128) float32 among the probed cells'.

        Blocks of ``block`` descriptors run on ``threads`` threads (default faiss' OpenMP
        threads), each with one BLAS and OpenMP thread: besides the products, the search is
        gathers and argmaxes numpy runs on one core (with a threaded BLAS the other cores sat
        idle through them).
        """
        import faiss
        from threadpoolctl import threadpool_limits

        X = np.ascontiguousarray(X, np.float32)
        out = np.empty(len(X), np.int32)
        starts = range(0, len(X), block)
        n_threads = max(1, min(int(threads or faiss.omp_get_max_threads()), len(starts)))

        def one(s: int) -> None:
            from index.akm import nearest_in_cells, probe_cells

            x = X[s:s + block]
            point_of, bounds = probe_cells(x, self.coarse, self.nprobe)
            out[s:s + block] = nearest_in_cells(x, point_of, bounds, self.cells)[1]

        if n_threads == 1:
            for s in starts:
                one(s)
        else:
            from concurrent.futures import ThreadPoolExecutor

            omp = faiss.omp_get_max_threads()
            faiss.omp_set_num_threads(1)
            try:
                with threadpool_limits(limits=1), ThreadPoolExecutor(n_threads) as pool:
                    list(pool.map(one, starts))
            finally:
                faiss.omp_set_num_threads(omp)
        # no word in any probed cell (only when most cells are empty): the exact word
        lost = np.nonzero(out < 0)[0]
        if len(lost):
            out[lost] = faiss.knn(X[lost], self.centroids, 1)[1][:, 0]
        return out


def word_lists_index(centroids: np.ndarray, seed: int = 0):
    """The words in an inverted file of ``~2 sqrt(k)`` cells (:func:`_words_ivf`), probed
    :data:`ASSIGN_NPROBE` at a time: the assignment index of :meth:`Vocabulary.predict_fast`.

    Trained serially (faiss' k-means on one thread is the same every time), so a vocabulary
    read back without its stored index gets the same one.
    """
    import faiss

    ivf = _words_ivf(len(centroids), seed)
    if ivf.nlist > len(centroids) // 4:
        # a vocabulary of a few words (tests, tiny collections): few cells, each of several
        # words (faiss' k-means needs a point per cell at least)
        ivf = faiss.IndexIVFFlat(faiss.IndexFlatL2(DIM), DIM, max(1, len(centroids) // 4))
        ivf.cp.min_points_per_centroid = 1
        ivf.cp.seed = int(seed)
    n_threads = faiss.omp_get_max_threads()
    faiss.omp_set_num_threads(1)
    try:
        ivf.train(centroids)
        ivf.add(centroids)
    finally:
        faiss.omp_set_num_threads(n_threads)
    ivf.nprobe = min(ASSIGN_NPROBE, ivf.nlist)
    return ivf


class Vocabulary:
    """k-means visual words in RootSIFT space, with a faiss index for assignment.

    Parameters
    ----------
    n_words : int
        Number of visual words (k).
    n_iter : int
        k-means iterations (faiss ``niter``).
    seed : int
        Seed of faiss' initialisation and sampling.
    index_kind : {'auto', 'flat', 'hnsw'}
        The exact index of :meth:`predict` and :meth:`quantization_error`; ``auto`` is flat up
        to 2^14 words, the HNSW graph above. Photos are assigned through the graph
        (:meth:`predict_fast`) whatever the kind.
    hnsw_m : int
        HNSW graph degree (the assignment graph).
    ef_search : int
        HNSW search breadth of the assignment graph (higher: closer to exact, slower).
    max_points_per_centroid : int
        faiss subsamples the training set to this many points per centroid.
    n_redo : int
        k-means runs from different initialisations; the best objective is kept.
    method : {'auto', 'flat', 'akm', 'two-level'}
        ``flat``: exact faiss k-means; ``akm``: approximate k-means, each iteration's
        assignment through the ``akm_index`` (Philbin et al. 2007); ``two-level``: faiss'
        two-level clustering (``sqrt(k)`` coarse cells, then words within each cell);
        ``auto``: ``akm`` from 2,048 words on, ``flat`` below.
    akm_index : {'auto', 'ivf', 'lists', 'hnsw'}
        Approximate index of the AKM iterations: IVF (``~2 sqrt(k)`` cells, 16 probed,
        faiss' scanner), the same cells and probes scored by matrix products (``lists``,
        :func:`index.akm.list_kmeans`: faiss' Python Lloyd loop, random seeding, one run)
        or HNSW (``M=32, efSearch=16``); ``auto``: ``lists`` from
        :data:`AKM_LISTS_MIN_WORDS` words on, ``ivf`` below.
    init : {'auto', 'kmeans++', 'random'}
        Seeding: scikit-learn's k-means++ on a subsample (4 points per word, at least 256)
        for vocabularies up to 512 words, where random seeding often leaves two seeds in one
        true cluster; faiss' random seeding above (k-means++ is sequential in k).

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

    def __init__(self, n_words: int = 4096, n_iter: int = 10, seed: int = 0,
                 index_kind: str = "auto", hnsw_m: int = HNSW_M, ef_search: int = HNSW_EF_SEARCH,
                 max_points_per_centroid: int = 64, n_redo: int = 1, init: str = "auto",
                 method: str = "auto", akm_index: str = "auto"):
        self.n_words = n_words
        self.n_iter = n_iter
        self.seed = seed
        self.index_kind = index_kind
        self.hnsw_m = hnsw_m
        self.ef_search = ef_search
        self.max_points_per_centroid = max_points_per_centroid
        self.n_redo = n_redo
        self.init = init
        self.method = method
        self.akm_index = akm_index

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
        method = self._resolve_method()
        if method == "two-level":
            return self._fit_two_level(X)
        if method == "akm" and self._resolve_akm_index() == "lists":
            return self._fit_lists(X, progress)
        k = int(self.n_words)
        clus = faiss.Clustering(DIM, k)
        clus.niter = int(self.n_iter)
        clus.seed = int(self.seed)
        clus.nredo = int(self.n_redo)
        clus.max_points_per_centroid = int(self.max_points_per_centroid)
        clus.min_points_per_centroid = 1
        clus.verbose = False
        if self._resolve_init() == "kmeans++":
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

        if self._resolve_init() == "kmeans++":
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

    def _resolve_akm_index(self) -> str:
        if self.akm_index == "auto":
            return "lists" if self.n_words >= AKM_LISTS_MIN_WORDS else "ivf"
        if self.akm_index not in ("ivf", "lists", "hnsw"):
            raise ValueError(f"unknown akm_index {self.akm_index!r}")
        return self.akm_index

    def _akm_index(self):
        """The approximate index faiss' Clustering resets and refills with the centroids each iteration."""
        import faiss

        if self._resolve_akm_index() == "hnsw":
            index = faiss.IndexHNSWFlat(DIM, AKM_HNSW_M)
            index.hnsw.efSearch = AKM_EF_SEARCH
            index.hnsw.efConstruction = AKM_EF_CONSTRUCTION
            return index
        if self._resolve_akm_index() == "ivf":
            # Clustering trains the coarse cells once, on the initial centroids (k points)
            return _words_ivf(int(self.n_words), int(self.seed))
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

    def _resolve_method(self) -> str:
        if self.method == "auto":
            return "akm" if self.n_words >= AKM_MIN_WORDS else "flat"
        if self.method not in ("flat", "akm", "two-level"):
            raise ValueError(f"unknown method {self.method!r}")
        return self.method

    def _resolve_init(self) -> str:
        if self.init == "auto":
            return "kmeans++" if self.n_words <= KMEANSPP_MAX_WORDS else "random"
        if self.init not in ("kmeans++", "random"):
            raise ValueError(f"unknown init {self.init!r}")
        return self.init

    def _resolve_kind(self) -> str:
        if self.index_kind == "auto":
            return "flat" if self.n_words <= FLAT_MAX_WORDS else "hnsw"
        if self.index_kind not in ("flat", "hnsw"):
            raise ValueError(f"unknown index_kind {self.index_kind!r}")
        return self.index_kind

    def _build_index(self) -> None:
        # both indexes are built on first use: a vocabulary read back to assign words needs
        # no exact index, one read for the drift test no assignment index
        self.index_kind_ = self._resolve_kind()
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
        use)."""
        return getattr(self, "_graph", None) is not None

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
    def from_centroids(cls, centroids: np.ndarray, graph=None, **params) -> Vocabulary:
        """A fitted vocabulary from stored centroids ``(n_words, 128) float32`` and, optionally,
        its stored assignment index (:meth:`graph_bytes`, or the index :func:`graph_from_bytes`
        read from them)."""
        v = cls(n_words=len(centroids), **params)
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
        return _nearest(self.index_, X)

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
        ivf = _words_ivf(k, int(self.seed))
        ivf.train(self.centroids_)
        ivf.add(self.centroids_)
        out = np.empty(len(X), np.int32)
        for s in range(0, len(X), block):
            out[s:s + block] = _nearest(ivf, X[s:s + block])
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
        g = self.graph()
        if hasattr(g, "hnsw"):
            return _nearest(g, X)
        if getattr(self, "_lists", None) is None:
            self._lists = WordLists(g, self.centroids_, g.nprobe)
        return self._lists.nearest(X)


@dataclass(frozen=True)
class VocabConfig:
    """Settings of `placemine vocab`.

    Parameters
    ----------
    n_words : int, optional
        Vocabulary size; default :func:`default_n_words` of the collection.
    max_train : int
        At most this many descriptors sampled (uniformly over all features) for k-means;
        bounds memory at ``512 * max_train`` bytes.
    points_per_word : int
        k-means trains on at most ``points_per_word * n_words`` sampled descriptors (also
        faiss' ``max_points_per_centroid``; 256 is faiss' own default). Fewer points (64)
        or iterations (10) cost retrieval quality on real photos (mAP 0.812 -> 0.78-0.79,
        ``bench/results/retrieval_vocab.json``); approximate k-means makes the full setting cheap.
    n_iter : int
        Lloyd iterations.
    seed : int
    index_kind : {'auto', 'flat', 'hnsw'}
        The exact word index of the drift test's quantization error (see
        :class:`Vocabulary`); photos are assigned through the HNSW graph whatever it is.
    method : {'auto', 'flat', 'akm', 'two-level'}
        k-means method (see :class:`Vocabulary`); ``auto`` is approximate k-means from
        2,048 words on.
    akm_index : {'auto', 'ivf', 'lists', 'hnsw'}
        The approximate index of AKM's iterations (see :class:`Vocabulary`). A vocabulary
        stored under ``ivf`` (the default before ``auto``) is kept under ``auto``: both are
        the same k-means up to the approximate assignment, so a changed default is no reason
        to rebuild.
    retrain_growth, retrain_drift : float
        When a vocabulary is stored already, it is kept unless the collection has grown past
        ``retrain_growth`` times the photos it was trained on, or the new photos'
        descriptors lie farther from their words than ``retrain_drift`` times held-out
        training descriptors do (:func:`vocabulary_drift`).
    rebuild : bool
        Rebuild whatever the drift test says.
    """

    n_words: int | None = setting(None, "Vocabulary size.", flags=("--words",), min=2, max=2**20,
                                  default_help="one per 128 descriptors, 2^12..2^20, at most one per 16 sampled (32,768 at the default --max-train)")
    max_train: int = setting(1_000_000, "Descriptors sampled for k-means.", min=100)
    points_per_word: int = setting(256, "k-means trains on at most this many sampled descriptors per word.",
                                   min=1)
    n_iter: int = setting(20, "k-means iterations.", flags=("--iterations",), min=1)
    seed: int = setting(0, "Sampling and k-means seed.")
    index_kind: str = setting("auto", "faiss index of the exact word search (drift test); photos are "
                                      "assigned through the HNSW graph.", flags=("--index",),
                              choices=("auto", "flat", "hnsw"))
    method: str = setting("auto", "k-means: exact (flat), approximate with an IVF/HNSW assignment index "
                                  "(akm, Philbin et al. 2007) or two-level; auto = akm from 2,048 words.",
                          choices=("auto", "flat", "akm", "two-level"))
    akm_index: str = setting("auto", "Assignment index of the approximate k-means iterations: faiss' IVF "
                                     "scanner, the same IVF cells scored by matrix products (lists) or "
                                     "HNSW; auto = lists from 32,768 words.",
                             choices=("auto", "ivf", "lists", "hnsw"))
    retrain_growth: float = setting(2.0, "Retrain the stored vocabulary when the collection has grown to more "
                                         "than this many times the photos it was trained on.", min=1)
    retrain_drift: float = setting(1.25, "Retrain when new photos' descriptors lie this many times farther "
                                         "(mean squared distance to their word) than held-out training "
                                         "descriptors.", min=1)
    rebuild: bool = setting(False, "Rebuild the vocabulary even when the stored one passes the drift test.")

    def __post_init__(self):
        if self.n_words is not None and not (2 <= self.n_words <= MAX_WORDS):
            raise ValueError(f"n_words must be in 2 .. {MAX_WORDS}")
        if self.points_per_word < 1 or self.n_iter < 1 or self.max_train < 2:
            raise ValueError("points_per_word, n_iter and max_train must be positive")
        if self.method not in ("auto", "flat", "akm", "two-level"):
            raise ValueError(f"unknown method {self.method!r}")
        if self.akm_index not in ("auto", "ivf", "lists", "hnsw"):
            raise ValueError(f"unknown akm_index {self.akm_index!r}")
        if self.index_kind not in ("auto", "flat", "hnsw"):
            raise ValueError(f"unknown index_kind {self.index_kind!r}")
        if self.retrain_growth < 1 or self.retrain_drift < 1:
            raise ValueError("retrain_growth and retrain_drift must be at least 1")

    def settings_hash(self) -> str:
        """A hash of the settings that shape the vocabulary (the drift test's left out): a
        stored vocabulary built with other settings is rebuilt."""
        d = dataclasses.asdict(self)
        for k in _REUSE_SETTINGS:
            d.pop(k)
        if d["akm_index"] == "auto":
            # hashed as the default it replaced: a vocabulary stored under 'ivf' is kept
            d["akm_index"] = "ivf"
        return config_hash(d)


# settings of when to rebuild, not of what is built
_REUSE_SETTINGS = ("retrain_growth", "retrain_drift", "rebuild")
# descriptors held out of k-means to measure the quantization error of unseen descriptors
# (5 % of the sample, at most this many), and sampled from new photos for the drift test
HOLDOUT_FRACTION, MAX_DRIFT_SAMPLE = 0.05, 50_000


def sample_descriptors(store: Store, max_train: int, seed: int = 0, batch: int = 256,
                       progress: Callable[[int], None] | None = None, image_ids=None) -> np.ndarray:
    """A uniform sample of at most ``max_train`` RootSIFT descriptors of the collection.

    Streams the features table (memory bounded by the sample and one batch of images);
    ``progress`` is called with the images read. ``image_ids`` samples these photos only.

    Returns
    -------
    (M, 128) float32
    """
    if image_ids is None:
        total = int(store.con.execute("SELECT coalesce(sum(n_features), 0) FROM features").fetchall()[0][0])
    else:
        image_ids = [int(i) for i in image_ids]
        total = int(store.con.execute(
            "SELECT coalesce(sum(n_features), 0) FROM features WHERE image_id IN (SELECT unnest(?::INTEGER[]))",
            [image_ids]).fetchall()[0][0])
    if total == 0:
        return np.zeros((0, DIM), np.float32)
    frac = min(1.0, max_train / total)
    rng = np.random.default_rng(seed)
    # The sample is gathered as raw uint8 SIFT (a quarter of float32) and turned into RootSIFT
    # in blocks straight into the one float32 array returned: at the 1M-descriptor cap the
    # float32 parts and their concatenation held ~1 GB at once, the coordinator's largest
    # allocation of `placemine index`. RootSIFT is per row, so the rows are the ones sampling
    # float32 rows would give.
    # The raw rows go into one buffer sized for the draw (its count is binomial: the mean plus
    # ten standard deviations, grown if ever exceeded), not into a list of per-photo parts
    # joined at the end: at 5,000 photos a photo gives ~200 rows (25 KB), parts small enough
    # for the C heap, and the 128 MB of them stayed resident after the join (the heap
    # fragments), through the k-means that follows.
    mean = total * frac
    cap = int(mean + 10 * math.sqrt(mean * (1 - frac)) + 1024)
    raw = np.empty((min(cap, total), DIM), np.uint8)
    n_raw = 0
    for _, _, d in iter_features(store, image_ids, batch=batch):
        if progress is not None:
            progress(1)
        if len(d) == 0:
            continue
        if frac < 1.0:
            d = d[rng.random(len(d)) < frac]
        if n_raw + len(d) > len(raw):  # pragma: no cover - ten standard deviations
            raw = np.concatenate([raw[:n_raw], np.empty((max(len(d), len(raw) // 2), DIM), np.uint8)])
        raw[n_raw:n_raw + len(d)] = d
        n_raw += len(d)
    raw = raw[:n_raw]
    rows = rng.choice(len(raw), max_train, replace=False) if len(raw) > max_train else None
    n = len(raw) if rows is None else len(rows)
    X = np.empty((n, DIM), np.float32)
    for s in range(0, n, _ROOTSIFT_BLOCK):
        block = raw[s:s + _ROOTSIFT_BLOCK] if rows is None else raw[rows[s:s + _ROOTSIFT_BLOCK]]
        X[s:s + len(block)] = rootsift(block)
    return X


# rows turned into RootSIFT at a time (32 MB of float32)
_ROOTSIFT_BLOCK = 65_536


def split_holdout(X: np.ndarray, n_words: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Split a training sample into the descriptors k-means sees and a held-out part.

    The held-out part (:data:`HOLDOUT_FRACTION` of the sample, at most
    :data:`MAX_DRIFT_SAMPLE`, none when k-means would be left with fewer than ``n_words``
    points) measures how far descriptors the words were not fitted to lie from them: the
    baseline of the drift test (:func:`vocabulary_drift`). The training points' own
    distance would be optimistic, the words having been fitted to them.

    The training part is ``X`` itself compacted in place (:func:`compact_rows`): ``X`` is
    overwritten, so callers rebind it (``X, held = split_holdout(X, k)``).

    Returns
    -------
    train : (M - H, 128) float32, a view of ``X``
    held_out : (H, 128) float32
    """
    n_hold = min(MAX_DRIFT_SAMPLE, int(len(X) * HOLDOUT_FRACTION))
    if n_hold == 0 or len(X) - n_hold < n_words:
        return X, X[:0]
    perm = np.random.default_rng(seed + 1).permutation(len(X))
    held_rows = np.sort(perm[:n_hold])
    held = X[held_rows]
    keep = np.ones(len(X), bool)
    keep[held_rows] = False
    return compact_rows(X, keep), held


def compact_rows(X: np.ndarray, keep: np.ndarray, block: int = 65_536) -> np.ndarray:
    """``X[keep]`` written over ``X`` itself, in order; returns a view of its first rows.

    The training sample is the largest array of the vocabulary stage (512 MB at 1M
    descriptors): ``X[keep]`` would copy it whole. Rows only move forward (the write position
    never passes the read position), so block by block is safe; ``X`` is overwritten.

    Parameters
    ----------
    X : (N, D) array, C-contiguous
    keep : (N,) bool

    Returns
    -------
    (K, D) view of ``X``, K = ``keep.sum()``
    """
    w = 0
    for s in range(0, len(X), block):
        rows = X[s:s + block][keep[s:s + block]]
        X[w:w + len(rows)] = rows
        w += len(rows)
    return X[:w]


def save_vocabulary(store: Store, vocab: Vocabulary, run_id: int | None = None, n_images: int | None = None,
                    n_descriptors: int | None = None, quant_error: float | None = None,
                    settings_hash: str | None = None) -> None:
    """Replace the stored vocabulary (and everything assigned with the old one).

    ``n_images``, ``n_descriptors`` (the collection it was trained on) and ``quant_error``
    (mean squared distance of held-out descriptors to their word) are the drift test's
    baseline; ``settings_hash`` is :meth:`VocabConfig.settings_hash`.
    """
    k = len(vocab.centroids_)
    flat = pa.array(vocab.centroids_.reshape(-1), pa.float32())
    cents = pa.FixedSizeListArray.from_arrays(flat, DIM)
    q = None if quant_error is None or not math.isfinite(quant_error) else float(quant_error)
    with store.transaction():
        # Word ids of the old vocabulary mean nothing in the new one.
        for t in ("vocab_words", "vocabularies", "feature_words", "postings", "idf", "bow_images", "inverted_file",
                  "he_projection", "he_thresholds"):
            store.con.execute(f"DELETE FROM {t}").fetchall()
        store.con.execute(
            "INSERT INTO vocabularies (vocab_id, n_words, dim, descriptor, index_kind, n_train, n_iter, "
            "seed, inertia, run_id, n_images, n_descriptors, quant_error, settings_hash, assign_index) "
            "VALUES (1, ?, ?, 'rootsift', ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            [k, DIM, vocab.index_kind_, vocab.n_train_, vocab.n_iter, vocab.seed,
             None if math.isnan(vocab.inertia_) else vocab.inertia_, run_id, n_images, n_descriptors, q,
             settings_hash, vocab.graph_bytes().tobytes()]).fetchall()
        store.insert_arrow("vocab_words", pa.table({
            "word_id": pa.array(np.arange(k, dtype=np.int32)), "centroid": cents}))
        if getattr(vocab, "he_", None) is not None:
            from index.hamming import save_embedding

            save_embedding(store, vocab.he_)


def has_vocabulary(store: Store) -> bool:
    return store.count("vocabularies") > 0


def _has_graph_column(store: Store) -> bool:
    return bool(store.con.execute(
        "SELECT count(*) FROM duckdb_columns() WHERE table_name = 'vocabularies' AND column_name = 'assign_index' "
        "AND database_name = current_database()").fetchall()[0][0])


def store_graph(store: Store, vocab: Vocabulary) -> bool:
    """Store the vocabulary's HNSW graph when the database has none yet (a vocabulary saved
    before schema v7); True when it was written."""
    if store.con.execute("SELECT count(*) FROM vocabularies WHERE vocab_id = 1 AND assign_index IS NULL"
                         ).fetchall()[0][0] == 0:
        return False
    with store.transaction():
        store.con.execute("UPDATE vocabularies SET assign_index = ? WHERE vocab_id = 1",
                          [vocab.graph_bytes().tobytes()]).fetchall()
    return True


def use_stored_graph(store: Store, vocab: Vocabulary) -> str | None:
    """Make ``vocab``'s assignment graph (:meth:`Vocabulary.predict_fast`) the stored one
    before it assigns collection photos, so every photo of the collection, whenever it was
    added, and every query get their words from one graph.

    The stored graph is adopted when it is a graph of ``vocab``'s own centroids; a database
    whose vocabulary has no stored graph (saved before schema v7) gets ``vocab``'s.

    Returns
    -------
    str or None
        ``'adopted'``, ``'stored'``, or None (no stored vocabulary, or another one than
        ``vocab``: nothing changed).
    """
    if not _has_graph_column(store):
        return None
    rows = store.con.execute("SELECT n_words, assign_index IS NULL FROM vocabularies WHERE vocab_id = 1"
                             ).fetchall()
    if not rows or rows[0][0] != len(vocab.centroids_):
        return None
    if rows[0][1]:
        if not store_graph(store, vocab):
            return None
        vocab._graph_is_stored = True
        return "stored"
    if getattr(vocab, "_graph_is_stored", False):
        # read back with the vocabulary (read_vocabulary): a second copy of the graph and
        # its centroids would cost ~0.8 GB at 2^20 words
        return "adopted"
    g = graph_from_bytes(store.con.execute("SELECT assign_index FROM vocabularies WHERE vocab_id = 1"
                                           ).fetchall()[0][0])
    if g is None or g.ntotal != len(vocab.centroids_) or not np.array_equal(
            index_vectors(g), vocab.centroids_):
        return None
    vocab._adopt_graph(g)
    vocab._graph_is_stored = True
    return "adopted"


def read_vocabulary(store: Store) -> Vocabulary:
    """The stored vocabulary, fitted (assignment index rebuilt).

    Raises
    ------
    LookupError
        When no vocabulary was built (run `placemine vocab`).
    """
    # a database opened read-only before schema v7 has no stored graph (built on use)
    graph_col = "assign_index" if _has_graph_column(store) else "NULL"
    rows = store.con.execute(
        f"SELECT n_words, index_kind, n_iter, seed, n_train, inertia, {graph_col} FROM vocabularies "
        "WHERE vocab_id = 1").fetchall()
    row = rows[0] if rows else None
    if row is None:
        raise LookupError("no vocabulary in the database (run `placemine vocab` first)")
    g = graph_from_bytes(row[6]) if row[6] is not None else None
    if g is not None and g.ntotal == row[0]:
        # the index stores the centroids themselves (float32, exact): no second read
        cents = index_vectors(g)
    else:
        tbl = store.con.sql("SELECT centroid FROM vocab_words ORDER BY word_id").to_arrow_table()
        col = tbl.column("centroid").combine_chunks()
        cents = np.asarray(col.flatten().to_numpy(zero_copy_only=False), np.float32).reshape(-1, DIM)
    if len(cents) != row[0]:
        raise LookupError(f"vocabulary is incomplete ({len(cents)} of {row[0]} words)")
    v = Vocabulary.from_centroids(cents, graph=g, index_kind=row[1], n_iter=row[2], seed=row[3])
    v._graph_is_stored = g is not None and getattr(v, "_graph", None) is g  # see use_stored_graph
    v.n_train_ = int(row[4])
    v.inertia_ = float("nan") if row[5] is None else float(row[5])
    from index.hamming import read_embedding

    v.he_ = read_embedding(store)  # None for a vocabulary built before the embedding existed
    return v


def _collection_size(store: Store) -> tuple[int, int]:
    """(photos with features, their descriptors)."""
    n, d = store.con.execute("SELECT count(*), coalesce(sum(n_features), 0) FROM features").fetchall()[0]
    return int(n), int(d)


def vocabulary_drift(store: Store, vocab: Vocabulary, cfg: VocabConfig = VocabConfig()) -> dict:
    """Whether the stored vocabulary still serves the collection (the drift test).

    The vocabulary is kept unless one of these holds (checked in this order):

    1. it was built with other settings (:meth:`VocabConfig.settings_hash`);
    2. the collection has more than ``cfg.retrain_growth`` times the photos it was trained
       on (the default word count grows with the collection, and a vocabulary fitted to a
       small part of it under-describes the rest);
    3. the photos not yet assigned to words (new since it was trained) have descriptors
       farther from their words than descriptors it was not fitted to but drawn from its
       own training photos: the mean squared RootSIFT distance to the nearest word of a
       sample of the new photos' descriptors (up to 50,000) over the stored
       ``quant_error`` (the same measure on descriptors held out of k-means) exceeds
       ``cfg.retrain_drift``. New photos of the places it was trained on score about 1;
       photos of a different kind of scene (new textures, another city) score higher.

    Returns
    -------
    dict
        ``retrain`` (None, or the reason as a short phrase), ``new_photos``, ``growth``
        (photos now / photos at training), ``drift`` (the distance ratio; None when no new
        photo or no baseline).
    """
    row = store.con.execute("SELECT n_images, quant_error, settings_hash FROM vocabularies WHERE vocab_id = 1"
                            ).fetchall()[0]
    n_trained, base, settings = row
    n_now, _ = _collection_size(store)
    new_ids = store.query_df("SELECT image_id FROM features WHERE n_features > 0 AND image_id NOT IN "
                             "(SELECT image_id FROM feature_words) ORDER BY image_id")["image_id"]
    out = {"retrain": None, "new_photos": int(len(new_ids)), "growth": None, "drift": None}
    if settings is not None and settings != cfg.settings_hash():
        out["retrain"] = "settings changed"
        return out
    if n_trained is None:  # a vocabulary from before schema v6: what it was trained on is unknown
        n_trained = store.count("feature_words")
    if n_trained:
        out["growth"] = round(n_now / n_trained, 3)
        if n_now > cfg.retrain_growth * n_trained:
            out["retrain"] = f"collection grew {out['growth']:g}x"
            return out
    if len(new_ids) and base:
        X = sample_descriptors(store, MAX_DRIFT_SAMPLE, cfg.seed, image_ids=new_ids)
        err = vocab.quantization_error(X)
        if math.isfinite(err):
            out["drift"] = round(err / float(base), 4)
            if out["drift"] > cfg.retrain_drift:
                out["retrain"] = f"new photos drift {out['drift']:g}x"
    return out


def run_vocab(store: Store, cfg: VocabConfig = VocabConfig(), progress: Progress = True) -> dict:
    """Build the vocabulary from a sample of the collection's descriptors and store it, or keep
    the stored one when it passes the drift test (:func:`vocabulary_drift`).

    ``progress`` (a bar on stderr, or a callback; see :class:`index.stage.ProgressBar`) moves
    per image sampled, then per k-means iteration.

    Returns
    -------
    dict
        ``n_words``, ``n_train``, ``index_kind``, ``method``, ``quant_error``, and the seconds
        spent sampling descriptors, in k-means, and in all (wall); when the stored vocabulary
        is kept, ``reused`` True, ``new_photos``, ``growth`` and ``drift`` instead of the
        training figures (``retrain_reason`` says why a stored one was rebuilt).
    """
    with store.run("vocab", cfg) as run:
        t0 = time.perf_counter()
        n_images, total = _collection_size(store)
        if total < 2:
            raise ValueError("too few descriptors for a vocabulary (run `placemine extract` first)")
        if has_vocabulary(store) and not cfg.rebuild:
            old = read_vocabulary(store)
            d = vocabulary_drift(store, old, cfg)
            if d["retrain"] is None:
                if store_graph(store, old):
                    run.counts["graph_stored"] = True
                run.counts.update({"reused": True, "n_words": len(old.centroids_), "n_train": old.n_train_,
                                   "index_kind": old.index_kind_, **{k: v for k, v in d.items() if k != "retrain"},
                                   "retrain_drift": cfg.retrain_drift, "retrain_growth": cfg.retrain_growth,
                                   "seconds": round(time.perf_counter() - t0, 3)})
                return dict(run.counts)
            run.counts["retrain_reason"] = d["retrain"]
        k = cfg.n_words or default_n_words(total, cfg.max_train)
        with ProgressBar(progress, n_images, "vocab: sample", "img") as bar:
            X = sample_descriptors(store, min(cfg.max_train, k * cfg.points_per_word), cfg.seed,
                                   progress=bar.update)
        k = min(k, len(X))
        X, held_out = split_holdout(X, k, cfg.seed)
        t1 = time.perf_counter()
        vocab = Vocabulary(n_words=k, n_iter=cfg.n_iter, seed=cfg.seed, index_kind=cfg.index_kind,
                           max_points_per_centroid=cfg.points_per_word, method=cfg.method,
                           akm_index=cfg.akm_index)
        # the two-level method trains in faiss' own helper, which reports nothing
        n_steps = cfg.n_iter if vocab._resolve_method() != "two-level" else None
        with ProgressBar(progress, n_steps, f"vocab: k-means {k} words", "iter") as bar:
            vocab.fit(X, progress=bar.update)
        # the Hamming embedding learns its per-word medians on the same training sample
        from index.hamming import HammingEmbedding

        vocab.he_ = HammingEmbedding(seed=cfg.seed).fit(X, vocab.predict_approx(X), k)
        t2 = time.perf_counter()
        quant = vocab.quantization_error(held_out) if len(held_out) else None
        save_vocabulary(store, vocab, run.run_id, n_images=n_images, n_descriptors=total, quant_error=quant,
                        settings_hash=cfg.settings_hash())
        run.counts.update({"n_words": k, "n_train": int(len(X)), "index_kind": vocab.index_kind_,
                           "method": vocab.method_, "quant_error": None if quant is None else round(quant, 6),
                           "sample_seconds": round(t1 - t0, 3),
                           "fit_seconds": round(t2 - t1, 3), "seconds": round(time.perf_counter() - t0, 3)})
    return dict(run.counts)
