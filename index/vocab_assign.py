"""Word assignment: the faiss indexes over a vocabulary's words and the nearest-word search.

Every photo's words, the collection's (``placemine retrieve``) and a query's, are found through
one assignment index over the centroids: an inverted file of the words whose probed cells are
scored by matrix products (:class:`WordLists`, :func:`word_lists_index`), trained serially (so
the same index every time) and stored with the vocabulary (``vocabularies.assign_index``,
:func:`graph_from_bytes` reads it back). A vocabulary stored with an HNSW graph (before the
inverted file) keeps assigning through that graph.
"""

from __future__ import annotations

import math

import numpy as np

DIM = 128
# cells of the words' inverted file probed by approximate k-means' iterations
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


def words_ivf(n_words: int, seed: int):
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


def nearest_word(index, X: np.ndarray) -> np.ndarray:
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

    @classmethod
    def from_arrays(cls, coarse: np.ndarray, cells, centroids: np.ndarray, nprobe: int) -> WordLists:
        """The search from its arrays (:class:`index.query_cache.QueryArrays` keeps them):
        ``coarse`` (nlist, 128) float32 cell centres, ``cells`` the
        :class:`index.akm.CellMembers`, ``centroids`` (k, 128) float32 the words by id."""
        w = cls.__new__(cls)
        w.nprobe, w.coarse, w.cells, w.centroids = int(nprobe), coarse, cells, centroids
        return w

    def nearest(self, X: np.ndarray, block: int = 16_384, threads: int | None = None) -> np.ndarray:
        """(N,) int32 nearest word of each row of X (N, 128) float32 among the probed cells'.

        Blocks of ``block`` descriptors run on ``threads`` threads (default faiss' OpenMP
        threads), each with one BLAS and OpenMP thread: besides the products, the search is
        gathers and argmaxes numpy runs on one core (with a threaded BLAS the other cores sat
        idle through them).
        """
        import faiss

        from index.threads import single_threaded

        X = np.ascontiguousarray(X, np.float32)
        out = np.empty(len(X), np.int32)
        starts = range(0, len(X), block)
        n_threads = max(1, min(int(threads or faiss.omp_get_max_threads()), len(starts)))

        def one(s: int) -> None:
            from index.akm import nearest_in_cells, probe_cells

            x = X[s:s + block]
            point_of, bounds = probe_cells(x, self.coarse, self.nprobe)
            out[s:s + block] = nearest_in_cells(x, point_of, bounds, self.cells)[1]

        # one block too (a query photo's descriptors): the products are per cell, a few
        # thousand rows by ~64 words, and BLAS' pool on them cost 17x the CPU of one thread
        with single_threaded():
            if n_threads == 1:
                for s in starts:
                    one(s)
            else:
                from concurrent.futures import ThreadPoolExecutor

                with ThreadPoolExecutor(n_threads) as pool:
                    list(pool.map(one, starts))
        # no word in any probed cell (only when most cells are empty): the exact word
        lost = np.nonzero(out < 0)[0]
        if len(lost):
            out[lost] = faiss.knn(X[lost], self.centroids, 1)[1][:, 0]
        return out


def word_lists_index(centroids: np.ndarray, seed: int):
    """The words in an inverted file of ``~2 sqrt(k)`` cells (:func:`words_ivf`), probed
    :data:`ASSIGN_NPROBE` at a time: the assignment index of :meth:`Vocabulary.predict_fast`.

    Trained serially (faiss' k-means on one thread is the same every time), so a vocabulary
    read back without its stored index gets the same one.
    """
    import faiss

    ivf = words_ivf(len(centroids), seed)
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
