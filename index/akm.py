"""Approximate k-means whose assignment scores inverted lists by matrix products (pure core).

faiss runs the Lloyd iterations (:func:`faiss.contrib.clustering.kmeans`: random seeding,
centroid update, splitting of empty clusters as its C++ ``Clustering`` does); this module only
supplies the assignment of each iteration, through :class:`ListAssign`:

- a coarse quantizer of ``nlist`` cells, trained once on the initial centroids (as faiss'
  ``Clustering`` trains an ``IndexIVFFlat`` assignment index), gives every training point its
  ``nprobe`` nearest cells once for all iterations (the cells do not move; faiss searches
  them again every iteration);
- each iteration, the centroids are put into their nearest cell, and every cell's centroids
  are scored against all the points probing it in one BLAS product ``x . c - |c|^2 / 2``
  (the nearest centroid maximises it), the best per point kept over its probes.

The candidates are those of faiss' IVF search with the same cells and probes, so the
assignment is the same up to float rounding; faiss' IVF scanner computes them one 128-d
distance at a time (~30 ns each on this machine), a GEMM at a fraction of that: the
vocabulary stage's k-means is most of its time at large vocabularies (131,072 words on 1M
descriptors: 45 s an iteration through faiss' scanner; ``bench/README.md`` of a9ad351).

The same search of probed cells (:func:`probe_cells`, :class:`CellMembers`,
:func:`nearest_in_cells`) assigns every photo's descriptors to their words
(:class:`index.vocab_assign.WordLists`).
"""

from __future__ import annotations

import contextlib
import io
import math
from collections.abc import Callable

import numpy as np

# Rows of one cell's score block: bounds the block to BLOCK_ROWS x (centroids in the cell)
# float32 (8 MB at 16,384 x 128).
BLOCK_ROWS = 16_384


def coarse_cells(n_words: int) -> int:
    """``~2 sqrt(k)`` cells, a power of two (the IVF of faiss-based AKM, see index.vocab)."""
    return int(2 ** round(math.log2(max(1.0, 2 * math.sqrt(n_words)))))


def probe_cells(x: np.ndarray, coarse: np.ndarray, nprobe: int, block: int = 65_536
                ) -> tuple[np.ndarray, np.ndarray]:
    """Each point's ``nprobe`` nearest coarse cells, grouped by cell.

    Parameters
    ----------
    x : (N, D) float32
    coarse : (nlist, D) float32
    nprobe : int
    block : int
        Points searched at a time.

    Returns
    -------
    point_of : (N * nprobe,) int32
        Point ids, those probing cell ``l`` at ``point_of[cell_bounds[l]:cell_bounds[l + 1]]``
        (ascending within a cell).
    cell_bounds : (nlist + 1,) int64
    """
    import faiss

    n, nprobe = len(x), int(min(nprobe, len(coarse)))
    # One int64 key per probe, cell * N + point, sorted in place: the points of each cell in
    # ascending order, as a stable argsort of the cells gives them. faiss' (N, nprobe) distances
    # and ids at once, the argsort and its gathers peaked ~500 MB above the 1M-descriptor
    # training sample of the vocabulary; the keys are 128 MB, filled a block of points at a time.
    key = np.empty(n * nprobe, np.int64)
    for s in range(0, n, block):
        _, probe = faiss.knn(np.ascontiguousarray(x[s:s + block], np.float32), coarse, nprobe)
        pts = np.arange(s, s + len(probe), dtype=np.int64)
        key[s * nprobe:(s + len(probe)) * nprobe] = (probe * n + pts[:, None]).ravel()
    key.sort()
    bounds = np.searchsorted(key, np.arange(len(coarse) + 1, dtype=np.int64) * n)
    # int32 point ids: 64 MB for 1M points x 16 probes (the sample is bounded far below 2^31)
    point_of = np.empty(len(key), np.int32)
    for s in range(0, len(key), block * nprobe):
        point_of[s:s + block * nprobe] = key[s:s + block * nprobe] % max(n, 1)
    return point_of, bounds


class CellMembers:
    """Centroids grouped by their nearest coarse cell, with ``|c|^2 / 2`` (for the scores).

    Attributes
    ----------
    order : (k,) int64
        Centroid ids grouped by cell; cell ``l`` holds ``order[bounds[l]:bounds[l + 1]]``.
    bounds : (nlist + 1,) int64
    cents : (k, D) float32
        The centroids in ``order``.
    half_c2 : (k,) float32
    """

    def __init__(self, order: np.ndarray, bounds: np.ndarray, centroids: np.ndarray):
        self.order = np.asarray(order, np.int64)
        self.bounds = np.asarray(bounds, np.int64)
        self.cents = np.ascontiguousarray(centroids[self.order], np.float32)
        self.half_c2 = 0.5 * np.einsum("ij,ij->i", self.cents, self.cents)

    @classmethod
    def from_arrays(cls, order: np.ndarray, bounds: np.ndarray, cents: np.ndarray, half_c2: np.ndarray
                    ) -> CellMembers:
        """The grouping from its attributes (as kept by :class:`index.query_cache.QueryArrays`)."""
        c = cls.__new__(cls)
        c.order, c.bounds, c.cents, c.half_c2 = order, bounds, cents, half_c2
        return c

    @classmethod
    def of(cls, centroids: np.ndarray, coarse: np.ndarray) -> CellMembers:
        """Each centroid in its nearest coarse cell."""
        import faiss

        _, cell = faiss.knn(np.ascontiguousarray(centroids, np.float32), coarse, 1)
        cell = cell[:, 0]
        order = np.argsort(cell, kind="stable")
        return cls(order, np.searchsorted(cell[order], np.arange(len(coarse) + 1)), centroids)


def nearest_in_cells(x: np.ndarray, point_of: np.ndarray, cell_bounds: np.ndarray, cells: CellMembers
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Each point's nearest centroid among those of the cells it probes (:func:`probe_cells`).

    Every cell's centroids are scored against all points probing it in one BLAS product
    ``x . c - |c|^2 / 2``, which the nearest centroid maximises.

    Returns
    -------
    best : (N,) float32
        The best score (``-inf``: no centroid in the probed cells); the squared distance is
        ``|x|^2 - 2 best``.
    arg : (N,) int64
        The centroid id (-1: none).
    """
    best = np.full(len(x), -np.inf, np.float32)
    arg = np.full(len(x), -1, np.int64)
    for cl in range(len(cell_bounds) - 1):
        c0, c1 = cells.bounds[cl], cells.bounds[cl + 1]
        p0, p1 = cell_bounds[cl], cell_bounds[cl + 1]
        if c0 == c1 or p0 == p1:
            continue
        ct, hc = cells.cents[c0:c1].T.copy(), cells.half_c2[c0:c1]
        for s in range(p0, p1, BLOCK_ROWS):
            pts = point_of[s:min(p1, s + BLOCK_ROWS)]
            sc = x[pts] @ ct
            sc -= hc
            j = sc.argmax(axis=1)
            v = sc[np.arange(len(pts)), j]
            # a point probes a cell once, so `pts` has no repeats
            up = v > best[pts]
            best[pts[up]] = v[up]
            arg[pts[up]] = cells.order[c0 + j[up]]
    return best, arg


class ListAssign:
    """Nearest-centroid assignment of a fixed set of points through probed inverted lists.

    Duck-types faiss' ``DatasetAssign`` (``count``, ``dim``, ``get_subset``,
    ``perform_search``, ``assign_to``) so :func:`faiss.contrib.clustering.kmeans` runs on it.

    Parameters
    ----------
    x : (N, D) float32
        The training points.
    nlist : int
        Coarse cells.
    nprobe : int
        Cells each point searches.
    seed : int
        Seed of the coarse quantizer's k-means.
    progress : callable, optional
        Called with 1 after each assignment (one k-means iteration).
    """

    def __init__(self, x: np.ndarray, nlist: int, nprobe: int, seed: int,
                 progress: Callable[[int], None] | None = None):
        self.x = np.ascontiguousarray(x, np.float32)
        self.nlist = int(nlist)
        self.nprobe = int(min(nprobe, nlist))
        self.seed = int(seed)
        self.progress = progress
        self.x2 = np.einsum("ij,ij->i", self.x, self.x)
        self.coarse: np.ndarray | None = None
        self.point_of: np.ndarray | None = None  # (N * nprobe,) int32 point ids grouped by cell
        self.cell_bounds: np.ndarray | None = None  # (nlist + 1,) into point_of

    def count(self) -> int:
        return len(self.x)

    def dim(self) -> int:
        return self.x.shape[1]

    def get_subset(self, indices: np.ndarray) -> np.ndarray:
        return self.x[indices]

    def _train_coarse(self, centroids: np.ndarray) -> None:
        import faiss

        km = faiss.Kmeans(self.dim(), self.nlist, niter=10, seed=self.seed, min_points_per_centroid=1)
        km.train(np.ascontiguousarray(centroids, np.float32))
        self.coarse = np.ascontiguousarray(km.centroids, np.float32)
        # every point's probes, once: the cells stay fixed while the centroids move
        self.point_of, self.cell_bounds = probe_cells(self.x, self.coarse, self.nprobe)

    def perform_search(self, centroids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Squared distance (N, 1) float32 and index (N, 1) int64 of each point's nearest
        centroid among those in its probed cells (-1 / inf: none there)."""
        c = np.ascontiguousarray(centroids, np.float32)
        if self.coarse is None:
            self._train_coarse(c)
        cells = CellMembers.of(c, self.coarse)
        best, arg = nearest_in_cells(self.x, self.point_of, self.cell_bounds, cells)
        d2 = np.where(arg >= 0, np.maximum(self.x2 - 2 * best, 0), np.inf).astype(np.float32)
        return d2[:, None], arg[:, None]

    def assign_to(self, centroids: np.ndarray, weights=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """faiss' ``DatasetAssign.assign_to``: assignment (N,), distances (N,) and the sum of
        the points of each centroid (k, D) float32 (a sparse product, not ``np.add.at``)."""
        from scipy import sparse

        d2, idx = self.perform_search(centroids)
        a, d = idx[:, 0], d2[:, 0]
        # a point no probed cell holds a centroid for (rare: a cell the centroids all left)
        # goes to its nearest centroid exactly
        lost = np.nonzero(a < 0)[0]
        if len(lost):
            import faiss

            dl, il = faiss.knn(self.x[lost], np.ascontiguousarray(centroids, np.float32), 1)
            a[lost], d[lost] = il[:, 0], dl[:, 0]
        w = np.ones(len(a), np.float32) if weights is None else np.asarray(weights, np.float32)
        m = sparse.csr_matrix((w, (a, np.arange(len(a)))), shape=(len(centroids), len(a)))
        sums = np.asarray(m @ self.x, np.float32)
        if self.progress is not None:
            self.progress(1)
        return a, d, sums


def list_kmeans(x: np.ndarray, k: int, n_iter: int, seed: int, nprobe: int = 16,
                progress: Callable[[int], None] | None = None) -> tuple[np.ndarray, float]:
    """Approximate k-means of ``x`` (N, D) float32 into ``k`` centroids.

    faiss' Lloyd iterations (:func:`faiss.contrib.clustering.kmeans`) over a
    :class:`ListAssign` of :func:`coarse_cells` cells, ``nprobe`` probed.

    Returns
    -------
    centroids : (k, D) float32
    objective : float, the last iteration's sum of squared distances
    """
    from faiss.contrib.clustering import kmeans

    data = ListAssign(x, coarse_cells(k), nprobe, seed, progress)
    # faiss' Python k-means prints a line to stdout whatever `verbose` (and `--json` output
    # must stay JSON)
    with contextlib.redirect_stdout(io.StringIO()):
        cents, stats = kmeans(int(k), data, niter=int(n_iter), seed=int(seed), verbose=False, return_stats=True)
    return np.ascontiguousarray(cents, np.float32), float(stats[-1]["obj"]) if stats else float("nan")
