"""Canonical views and view clusters (Simon, Snavely & Seitz, "Scene Summarization for Online
Image Collections", ICCV 2007): the pure core, over arrays.

A place's photos are described by what they see: photo i's *visibility vector* ``V_i`` has a 1
for every scene point (a 3D point of the place's model, or a track of verified matches where
no model holds the photo) that it observes. Two photos are similar when they see the same
points: ``w_ij = V_i . V_j / (|V_i| |V_j|)``, the cosine of the two vectors (the paper's
measure). Canonical views are the set C maximizing

    E(C) = sum_i max_{c in C} w_ic  -  alpha |C|  -  beta sum_{c < c' in C} w_cc'

(coverage of every photo by its most similar canonical view, a cost per view, and a penalty
for canonical views that see the same thing), found greedily as the paper does: add the view
of largest gain while that gain is positive. Every photo then joins the canonical view it is
most similar to (its *view cluster*); canonical views are ranked by the size of their cluster.

Choice of ``alpha`` and ``beta`` (see :class:`CanonicalConfig`): the paper's objective is in
units of "similarity summed over photos"; with cosine similarities in [0, 1] a view cluster of
``s`` photos of mean similarity ``rho`` to its centre gains about ``s * rho``. They were set on
synthetic collections (``bench/summarize_calibrate.py``, seeds never used for the reported
figures), not on any reported figure.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from index.config import setting


@dataclass(frozen=True)
class CanonicalConfig:
    """Settings of the canonical-view selection.

    Parameters
    ----------
    alpha : float
        Cost of one more canonical view, in units of summed cosine similarity: a group of
        photos must add more than this much coverage to earn its own view. Ceres' port of the
        paper uses 5.75 for its own similarity scale. With cosines of visibility vectors, 0.5
        (calibrated on synthetic collections, ``bench/summarize_calibrate.py``: 0.5 to 1 with
        ``beta`` 2 to 5 recovered every viewpoint; 2 and above merged small viewpoints).
    beta : float
        Weight of the similarity between canonical views (redundancy penalty). Ceres' port uses
        100 for its scale. With cosines, 3: two views of one viewpoint (cosine 0.2-0.6) pay
        0.6-1.8 on top of alpha, two neighbouring viewpoints sharing an edge strip (cosine
        0.05-0.2) little; at 10 and above neighbouring viewpoints merged.
    max_views : int
        Upper bound on canonical views per place (the greedy stops earlier when gains run out).
    """

    alpha: float = setting(0.5, "Cost of each canonical view in E(C) (summed cosine similarity).", min=0)
    beta: float = setting(3.0, "Penalty on the similarity between canonical views in E(C).", min=0)
    max_views: int = setting(50, "Canonical views per place at most.", min=1)

    def validate(self) -> None:
        if not (self.alpha >= 0 and self.beta >= 0):
            raise ValueError("alpha and beta must be >= 0")
        if self.max_views < 1:
            raise ValueError("max_views must be >= 1")


def visibility_matrix(photo_idx: np.ndarray, point_idx: np.ndarray, n_photos: int,
                      n_points: int | None = None) -> sp.csr_matrix:
    """Binary photo x point visibility matrix.

    Parameters
    ----------
    photo_idx, point_idx : (M,) int
        One (photo, point) observation per entry, photo in ``[0, n_photos)``; duplicates are
        counted once.
    n_photos : int
    n_points : int, optional
        Defaults to ``point_idx.max() + 1``.

    Returns
    -------
    (n_photos, n_points) scipy.sparse.csr_matrix of float64 ones.
    """
    photo_idx = np.asarray(photo_idx, np.int64)
    point_idx = np.asarray(point_idx, np.int64)
    if n_points is None:
        n_points = int(point_idx.max()) + 1 if len(point_idx) else 0
    # Sorted and deduplicated here, then handed to scipy as finished CSR arrays: scipy's COO
    # route (sum_duplicates + sort_indices) costs twice as much on a million observations.
    # (np.unique would hash here: numpy 2.3+ picks a hash table when no inverse is asked for,
    # 10x slower than a sort on a million int64 keys.)
    key = np.sort(photo_idx * max(n_points, 1) + point_idx)
    key = key[np.concatenate([[True], key[1:] != key[:-1]])] if len(key) else key
    rows, cols = key // max(n_points, 1), key % max(n_points, 1)
    indptr = np.zeros(n_photos + 1, np.int64)
    np.cumsum(np.bincount(rows, minlength=n_photos), out=indptr[1:])
    return sp.csr_matrix((np.ones(len(cols)), cols, indptr), shape=(n_photos, n_points))


def view_similarity(vis: sp.spmatrix) -> sp.csr_matrix:
    """Cosine similarity of the rows of a visibility matrix.

    Parameters
    ----------
    vis : (N, P) sparse, non-negative

    Returns
    -------
    (N, N) scipy.sparse.csr_matrix of float64, symmetric, ``w_ii = 1`` for a photo that sees
    anything and 0 for one that sees nothing (it is similar to no photo, not even itself).
    Sparse because in a large place most pairs of photos share no point (a 10,000-photo place
    would need 800 MB dense).
    """
    vis = sp.csr_matrix(vis, dtype=np.float64)
    norm = np.sqrt(np.asarray(vis.multiply(vis).sum(axis=1)).ravel())
    inv = np.divide(1.0, norm, out=np.zeros_like(norm), where=norm > 0)
    vn = sp.diags(inv) @ vis
    w = sp.csr_matrix(vn @ vn.T)
    w.data = np.minimum(w.data, 1.0)  # rounding: a photo with itself is 1, not 1 + 2e-16
    w.eliminate_zeros()
    return w


def _dense(w) -> np.ndarray:
    return w.toarray() if sp.issparse(w) else np.asarray(w, np.float64)


def objective(w, views, alpha: float, beta: float) -> float:
    """``E(C)`` of the paper for the set ``views`` (indices into ``w``).

    Parameters
    ----------
    w : (N, N) float similarity, dense or sparse
    views : sequence of int
    """
    c = np.asarray(list(views), np.int64)
    if len(c) == 0:
        return 0.0
    cols = _dense(w[:, c] if sp.issparse(w) else np.asarray(w)[:, c])
    cover = float(cols.max(axis=1).sum())
    sub = cols[c]
    redundancy = float(np.triu(sub, 1).sum())
    return cover - alpha * len(c) - beta * redundancy


@dataclass
class Selection:
    """Result of :func:`select_canonical_views`.

    Attributes
    ----------
    views : (K,) int64
        Canonical views in the order the greedy chose them.
    gains : (K,) float64
        ``E`` gained by each when it was added.
    energy : float
        ``E(views)``.
    """

    views: np.ndarray
    gains: np.ndarray
    energy: float


def select_canonical_views(w: np.ndarray, cfg: CanonicalConfig = CanonicalConfig()) -> Selection:
    """Greedy maximization of ``E(C)`` (Simon et al. 2007, section 3.2).

    Starts from the empty set and adds the photo of largest gain
    ``sum_i max(0, w_ic - m_i) - alpha - beta sum_{c' in C} w_cc'`` (``m_i`` the coverage of
    photo i so far) until no gain is positive or ``max_views`` is reached. Ties go to the
    lowest index, so the result is deterministic.

    Parameters
    ----------
    w : (N, N) float, dense or scipy.sparse
        Symmetric similarity with values in [0, 1].
    cfg : CanonicalConfig

    Returns
    -------
    Selection
    """
    cfg.validate()
    w = sp.csr_matrix(w, dtype=np.float64)
    n = w.shape[0]
    if n == 0:
        return Selection(np.zeros(0, np.int64), np.zeros(0), 0.0)
    # Sparse: each gain is a sum over the nonzeros of a row (w is symmetric, so row c holds
    # w_ic for every photo i), so an iteration costs O(nnz), not O(N^2).
    row_of = np.repeat(np.arange(n), np.diff(w.indptr))
    cover = np.zeros(n)
    redundancy = np.zeros(n)  # sum over chosen c' of w_c,c' for every candidate c
    chosen = np.zeros(n, bool)
    views, gains = [], []
    energy = 0.0
    for _ in range(min(cfg.max_views, n)):
        contrib = np.maximum(w.data - cover[w.indices], 0.0)
        g = np.bincount(row_of, weights=contrib, minlength=n) - cfg.alpha - cfg.beta * redundancy
        g[chosen] = -np.inf
        c = int(np.argmax(g))
        if not g[c] > 0:
            break
        views.append(c)
        gains.append(float(g[c]))
        energy += float(g[c])
        chosen[c] = True
        lo, hi = w.indptr[c], w.indptr[c + 1]
        idx, val = w.indices[lo:hi], w.data[lo:hi]
        cover[idx] = np.maximum(cover[idx], val)
        redundancy[idx] += val
    return Selection(np.asarray(views, np.int64), np.asarray(gains, np.float64), energy)


def brute_force_canonical_views(w: np.ndarray, alpha: float, beta: float,
                                max_views: int | None = None) -> tuple[tuple[int, ...], float]:
    """The set maximizing ``E`` by enumeration (for tests on small matrices).

    Returns
    -------
    (views, energy)
        The best subset (sorted) and its ``E``; the empty set scores 0.
    """
    from itertools import combinations

    w = _dense(w)
    n = w.shape[0]
    best, best_e = (), 0.0
    for k in range(1, (max_views or n) + 1):
        for c in combinations(range(n), k):
            e = objective(w, c, alpha, beta)
            if e > best_e + 1e-12:
                best, best_e = c, e
    return best, best_e


@dataclass
class ViewClusters:
    """Every photo's canonical view and the ranked canonical views of a place.

    Attributes
    ----------
    canonical : (N,) int64
        Index (into the place's photos) of each photo's canonical view.
    similarity : (N,) float64
        Its similarity to that view (1 for the view itself; 0 for a photo that shares no
        point with any canonical view).
    ranked_views : (K,) int64
        Canonical views by decreasing cluster size (ties: the earlier greedy choice).
    cluster_size : (K,) int64
        Photos in each ranked view's cluster.
    gains : (K,) float64
        Greedy gain of each ranked view when it was chosen.
    """

    canonical: np.ndarray
    similarity: np.ndarray
    ranked_views: np.ndarray
    cluster_size: np.ndarray
    gains: np.ndarray


def assign_view_clusters(w: np.ndarray, sel: Selection, fallback: np.ndarray | None = None) -> ViewClusters:
    """Assign every photo to its most similar canonical view and rank the views.

    Parameters
    ----------
    w : (N, N) float similarity, dense or sparse
    sel : Selection
        At least one view when N > 0 (see :func:`summarize_place`).
    fallback : (N,) int, optional
        For photos similar to no canonical view (similarity 0): the index of a photo whose
        view they should share (e.g. their strongest verified match), or -1. Without one
        they join the largest cluster.

    Returns
    -------
    ViewClusters
    """
    n = w.shape[0]
    views = np.asarray(sel.views, np.int64)
    if n == 0:
        z = np.zeros(0, np.int64)
        return ViewClusters(z, np.zeros(0), z, z, np.zeros(0))
    if len(views) == 0:
        raise ValueError("a place needs at least one canonical view")
    sims = _dense(sp.csr_matrix(w)[:, views]) if sp.issparse(w) else np.asarray(w, np.float64)[:, views]
    best = np.argmax(sims, axis=1)
    sim = sims[np.arange(n), best]
    diag = w.diagonal() if sp.issparse(w) else np.diag(w)
    best[views] = np.arange(len(views))  # a view is its own cluster's centre (ties with twins)
    sim[views] = diag[views]
    lost = sim <= 0
    if lost.any():
        sizes = np.bincount(best[~lost], minlength=len(views))
        default = int(np.argmax(sizes)) if sizes.any() else 0
        for i in np.flatnonzero(lost):
            j = -1 if fallback is None else int(fallback[i])
            best[i] = best[j] if j >= 0 and not lost[j] else default
    sizes = np.bincount(best, minlength=len(views))
    order = np.lexsort((np.arange(len(views)), -sizes))
    return ViewClusters(canonical=views[best], similarity=np.clip(sim, 0.0, 1.0),
                        ranked_views=views[order], cluster_size=sizes[order].astype(np.int64),
                        gains=np.asarray(sel.gains)[order])


def summarize_place(vis: sp.spmatrix, cfg: CanonicalConfig = CanonicalConfig(),
                    fallback: np.ndarray | None = None) -> ViewClusters:
    """Canonical views and view clusters of one place from its visibility matrix.

    Parameters
    ----------
    vis : (N, P) sparse visibility (photos x scene points)
    cfg : CanonicalConfig
    fallback : (N,) int, optional
        See :func:`assign_view_clusters`.

    Returns
    -------
    ViewClusters
        A place whose photos see no common point still gets one canonical view (the photo
        seeing most points), so every place is shown.
    """
    w = view_similarity(vis)
    sel = select_canonical_views(w, cfg)
    if len(sel.views) == 0 and w.shape[0] > 0:
        n_seen = np.asarray((vis != 0).sum(axis=1)).ravel()
        sel = Selection(np.array([int(np.argmax(n_seen))], np.int64), np.zeros(1), 0.0)
    return assign_view_clusters(w, sel, fallback)
