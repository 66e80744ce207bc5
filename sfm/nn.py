"""Nearest-neighbour matching of two images' SIFT descriptors (pure core of `placemine match`).

Lowe's ratio test and a mutual check, through a per-image inverted file (approximate, as
COLMAP's CPU matcher searches) or brute force. No store, no paths: arrays in, matches out.

The inverted file's lists come from faiss k-means; ``nn="ivf"`` then scores each list against
the queries that probe it in one BLAS matrix product (:class:`DescriptorIndex`), where faiss's
own IVF scanner (``nn="ivf-faiss"``, the same lists and probes) computes one distance at a
time: on 8,192-feature photos the scanner did ~600 128-D distances per query at ~30 ns each,
a GEMM does them at ~6 ns.
"""

from __future__ import annotations

import numpy as np

NN_METHODS = ("ivf", "ivf-faiss", "exact")

# k-means of the inverted file: faiss's IVF training settings (10 iterations; lists are small by
# design, so no warning below faiss's 39 points per centroid)
KMEANS_NITER = 10
# A list's members are named by the low bits of a float32 score (see DescriptorIndex.search2):
# up to 4,096 members the ranking keeps 11 of its 23 mantissa bits (scores within ~1e-3 of each
# other may swap; distances are recomputed exactly); longer lists fall back to exact search.
MAX_KEY_BITS = 12


def prepare_descriptors(desc: np.ndarray, root_sift: bool) -> np.ndarray:
    """Unit-norm float32 descriptors ``(N, 128)``: RootSIFT (Hellinger) or L2-normalised SIFT."""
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
        Unit-norm descriptors (from :func:`prepare_descriptors`).
    nn : {'ivf', 'ivf-faiss', 'exact'}
        ``'ivf'``: an inverted file of ``N // points_per_list`` lists (faiss k-means), each
        query visiting its ``nprobe`` nearest lists, scored by matrix products (see
        :meth:`search2`). ``'ivf-faiss'``: the same inverted file as a faiss
        ``IndexIVFFlat``, searched by faiss. ``'exact'``: brute force.
    points_per_list, nprobe, seed
        Inverted-file settings: :class:`sfm.verify.MatchConfig`'s ``ivf_points_per_list``,
        ``ivf_nprobe``, ``seed`` (``sfm.verify`` builds it from one).
    """

    def __init__(self, x: np.ndarray, nn: str, points_per_list: int, nprobe: int, seed: int):
        import faiss

        if nn not in NN_METHODS:
            raise ValueError(f"unknown nn method {nn!r}")
        self.x = np.ascontiguousarray(x, np.float32)
        self._ivf = None  # faiss IndexIVFFlat (nn='ivf-faiss')
        # nn='ivf': centroids, |c|^2, list bounds, member ids, members sorted by list, |member|^2
        self._lists = None
        self.nprobe = int(nprobe)
        n_lists = len(self.x) // points_per_list
        # Few lists: probing `nprobe` of them is most of the image anyway; search exactly.
        if nn == "ivf-faiss" and n_lists > 2 * nprobe:
            quantizer = faiss.IndexFlatL2(self.x.shape[1])
            ivf = faiss.IndexIVFFlat(quantizer, self.x.shape[1], n_lists, faiss.METRIC_L2)
            ivf.cp.niter = KMEANS_NITER
            ivf.cp.seed = int(seed)
            ivf.cp.min_points_per_centroid = 1  # no warnings: lists are small by design
            ivf.train(self.x)
            ivf.add(self.x)
            ivf.nprobe = self.nprobe
            self._ivf = (ivf, quantizer)  # the quantizer must outlive the index
        elif nn == "ivf" and n_lists > 2 * nprobe:
            # the same k-means as IndexIVFFlat.train (faiss Clustering, same seed and iterations)
            km = faiss.Kmeans(self.x.shape[1], n_lists, niter=KMEANS_NITER, seed=int(seed),
                              min_points_per_centroid=1)
            km.train(self.x)
            c = np.ascontiguousarray(km.centroids, np.float32)
            c2 = np.einsum("ij,ij->i", c, c)
            label = _nearest_centroids(self.x, c, c2, 1)[:, 0]
            order = np.argsort(label, kind="stable")
            bounds = np.searchsorted(label[order], np.arange(n_lists + 1))
            xs = np.ascontiguousarray(self.x[order])
            self._lists = (c, c2, bounds, order.astype(np.int64), xs, np.einsum("ij,ij->i", xs, xs))
            self._nonnegative = bool(self.x.min() >= 0)

    def __len__(self) -> int:
        return len(self.x)

    @property
    def nbytes(self) -> int:
        """Bytes held beyond the descriptors ``x`` it was built on (kept by their owner too:
        :func:`sfm.verify.match_group` caches both), for a cache's memory bound."""
        n = 0
        if self._lists is not None:
            n += sum(a.nbytes for a in self._lists)
        if self._ivf is not None:
            n += self.x.nbytes + self._ivf[0].nlist * self.x.shape[1] * 4
        return max(n, 1)

    def search2(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Squared L2 distances (M, 2) float32 and indexes (M, 2) int64 (-1: none) of the
        two nearest descriptors of each query row ``q`` (M, 128) float32, nearest first.

        With ``nn='ivf'``: each query's ``nprobe`` nearest centroids are its lists (as faiss
        probes them); the queries are grouped by list, and each list's members are scored
        against the queries probing it in one matrix product whose row-wise top two are kept;
        the two best of a query's ``2 * nprobe`` candidates then get their exact distances.
        The ranking compares scores with their lowest bits replaced by the member's position
        in its list (one integer max per row instead of an argmax, :func:`_top2_keys`):
        candidates whose dot products differ by less than ~1e-4 may swap (a near-tie that
        Lowe's ratio test rejects anyway); the distances returned are exact.
        """
        import faiss

        q = np.ascontiguousarray(q, np.float32)
        if self._ivf is not None:
            return self._ivf[0].search(q, 2)
        if self._lists is None:
            return faiss.knn(q, self.x, 2)
        return self._search_lists(q)

    def _search_lists(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        import faiss

        c, c2, bounds, members, xs, x2 = self._lists
        nq, n_lists, p = len(q), len(c), min(self.nprobe, len(c))
        probe = _nearest_centroids(q, c, c2, p)  # (nq, p)
        # (query, probe) entries grouped by list (numpy's stable sort of int16 is a radix sort)
        flat = probe.ravel().astype(np.int16 if n_lists < 2**15 else np.int64)
        by_list = np.argsort(flat, kind="stable")
        entry_list = flat[by_list]
        qb = np.searchsorted(entry_list, np.arange(n_lists + 1))
        query_of = by_list // p
        sizes = np.diff(bounds)
        bits = max(1, int(max(1, sizes.max()) - 1).bit_length())
        if bits > MAX_KEY_BITS:  # a degenerate list (thousands of equal descriptors): exact
            return faiss.knn(q, self.x, 2)
        q2 = np.einsum("ij,ij->i", q, q)
        # Scores must be >= 0 for their float32 bits to order as integers: they are for SIFT
        # and RootSIFT (non-negative vectors); other vectors get shifted by max |q| |x|.
        shift = (np.float32(0) if q.min() >= 0 and self._nonnegative
                 else np.float32(np.sqrt(float(q2.max()) * float(x2.max()))))
        keys = np.full((len(flat), 2), -1, np.int32)  # per entry: the list's best two (keys)
        for lst in np.nonzero((qb[1:] > qb[:-1]) & (sizes >= 1))[0]:
            e0, e1, x0, x1 = qb[lst], qb[lst + 1], bounds[lst], bounds[lst + 1]
            scores = q[query_of[e0:e1]] @ xs[x0:x1].T
            keys[e0:e1] = _top2_keys(scores, shift, bits)
        # back to query order: (nq, 2p) keys, probe j's two in columns 2j, 2j + 1; a member's
        # index in the sorted lists = its list's start + the key's low bits
        pos = np.empty_like(by_list)
        pos[by_list] = np.arange(len(by_list))
        keys = keys[pos].reshape(nq, 2 * p)
        start = bounds[flat].reshape(nq, p)
        rows = np.arange(nq)
        k1 = keys.argmax(axis=1)
        best1 = keys[rows, k1]
        keys[rows, k1] = -1
        k2 = keys.argmax(axis=1)
        best2 = keys[rows, k2]
        mask = np.int32((1 << bits) - 1)
        idx = np.stack([np.where(best1 >= 0, start[rows, k1 // 2] + (best1 & mask), -1),
                        np.where(best2 >= 0, start[rows, k2 // 2] + (best2 & mask), -1)], axis=1)
        safe = np.maximum(idx, 0)
        d2 = np.maximum(q2[:, None] + x2[safe] - 2 * np.einsum("ijk,ik->ij", xs[safe], q), 0).astype(np.float32)
        d2[idx < 0] = np.inf
        swap = d2[:, 1] < d2[:, 0]  # the exact distances decide the order of a near-tie
        d2[swap] = d2[swap][:, ::-1]
        idx[swap] = idx[swap][:, ::-1]
        return d2, np.where(idx >= 0, members[safe], -1)


def _nearest_centroids(x: np.ndarray, c: np.ndarray, c2: np.ndarray, p: int) -> np.ndarray:
    """Indexes (N, p) int64 of the ``p`` nearest centroids ``c`` (L, D) of each row of ``x``
    (squared L2: ``|c|^2 - 2 x.c`` ranks them; any order within the ``p``)."""
    s = x @ c.T
    s *= -2
    s += c2
    if p == 1:
        return s.argmin(axis=1)[:, None]
    return np.argpartition(s, p - 1, axis=1)[:, :p]


def _top2_keys(scores: np.ndarray, shift: float, bits: int) -> np.ndarray:
    """Row-wise best two of ``scores`` (M, n) float32, as integer keys (M, 2) int32.

    A key is the float32 bit pattern of ``score + shift`` (non-negative, so integer order is
    score order) with its lowest ``bits`` bits replaced by the column: the row max of the keys
    is the best score and names its column (``key & (2**bits - 1)``). -1: no second column.
    ``scores`` is overwritten.
    """
    if shift:
        scores += shift
    k = scores.view(np.int32)
    mask = np.int32((1 << bits) - 1)
    k &= ~mask
    k |= np.arange(k.shape[1], dtype=np.int32)
    out = np.full((len(k), 2), -1, np.int32)
    out[:, 0] = k.max(axis=1)
    if k.shape[1] > 1:
        k[np.arange(len(k)), out[:, 0] & mask] = -1
        out[:, 1] = k.max(axis=1)
    return out


def ratio_matches(index_a: DescriptorIndex, xb: np.ndarray, ratio: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lowe's ratio test of descriptors ``xb`` (M, 128) against ``index_a``: ``ia``, ``ib``
    (K,) int64 of the kept matches and ``d2`` (K,) float32, the squared distance to the nearest."""
    d2, nn = index_a.search2(xb)
    d = np.sqrt(np.maximum(d2, 0))
    keep = (nn[:, 1] >= 0) & (d[:, 0] < ratio * d[:, 1])
    ib = np.nonzero(keep)[0]
    return nn[ib, 0].astype(np.int64), ib.astype(np.int64), d2[ib, 0]


def _match_indexed(index_a: DescriptorIndex, xb: np.ndarray, ratio: float, mutual: bool) -> np.ndarray:
    """Matches ``(ia, ib)`` of query descriptors ``xb`` against ``index_a``.

    The ratio test is on the query side (``b``'s two nearest in ``a``); the mutual check is
    exact: ``a``'s matched descriptors against all of ``b`` in one small GEMM (the
    candidates are a few percent of ``a``), so an approximate index can only lose matches
    or add ones that are still mutual nearest neighbours.
    """
    if len(index_a) < 2 or len(xb) < 2:
        return np.zeros((0, 2), np.int64)
    ia, ib, _ = ratio_matches(index_a, xb, ratio)
    if mutual and len(ib):
        # nearest = argmax(2 a.b - |b|^2) (|a|^2 is constant per row); in blocks to bound memory
        nb2 = np.einsum("ij,ij->i", xb, xb)
        back = np.concatenate([(2 * (index_a.x[ia[s:s + 1024]] @ xb.T) - nb2).argmax(axis=1)
                               for s in range(0, len(ia), 1024)])
        ok = back == ib
        ia, ib = ia[ok], ib[ok]
    order = np.lexsort((ib, ia))
    return np.stack([ia[order], ib[order]], axis=1).astype(np.int64)
