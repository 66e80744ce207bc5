"""Nearest-neighbour matching of two images' SIFT descriptors (pure core of `placemine match`).

Lowe's ratio test and a mutual check, through a per-image faiss inverted file (approximate,
as COLMAP's CPU matcher searches) or brute force. No store, no paths: arrays in, matches out.
"""

from __future__ import annotations

import numpy as np

NN_METHODS = ("ivf", "exact")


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
    nn : {'ivf', 'exact'}
    points_per_list, nprobe, seed
        Inverted-file settings (see :class:`sfm.verify.MatchConfig`).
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
        Search method (see :class:`sfm.verify.MatchConfig`).

    Returns
    -------
    (M, 2) int64
        Rows ``(index in a, index in b)``, sorted by the index in ``a``.
    """
    if len(desc_a) < 2 or len(desc_b) < 2:
        return np.zeros((0, 2), np.int64)
    if nn not in NN_METHODS:
        raise ValueError(f"unknown nn method {nn!r}")
    m = _match_indexed(DescriptorIndex(prepare_descriptors(desc_b, root_sift), nn),
                       prepare_descriptors(desc_a, root_sift),
                       ratio, mutual)[:, ::-1]
    return np.ascontiguousarray(m[np.lexsort((m[:, 1], m[:, 0]))])
