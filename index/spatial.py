"""Spatial verification of a retrieval hit: word correspondences, checked geometrically.

The correspondences of two photos are their features with the same visual word
(:func:`word_correspondences`); each carries position, scale and orientation, so it alone
proposes a similarity transform. :func:`spatial_inliers` keeps the hypothesis with most
consistent correspondences, then re-scores an affine fit to its inliers (local
optimisation), as Philbin et al. (2007) re-rank a shortlist. Arrays in, arrays out.
"""

from __future__ import annotations

import functools

import numpy as np

WordGroups = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def word_groups(words: np.ndarray) -> WordGroups:
    """An image's features grouped by visual word, for :func:`word_correspondences`.

    Returns
    -------
    unique_words, start, count : (U,) int32
        Each word, where its features start in ``order`` and how many there are.
    order : (N,) int32
        Feature indices sorted by word (stable).

    Notes
    -----
    32-bit: the re-rank keeps these for every cached collection photo, 16 bytes a feature
    instead of 32 (a query worker caches thousands of photos).
    """
    w = np.asarray(words, np.int32)
    order = np.argsort(w, kind="stable")
    u, start, count = np.unique(w[order], return_index=True, return_counts=True)
    return u, start.astype(np.int32), count.astype(np.int32), order.astype(np.int32)


def word_correspondences(words_a: np.ndarray, words_b: np.ndarray, max_occurrence: int = 4,
                         groups_a: WordGroups | None = None, groups_b: WordGroups | None = None
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Feature pairs that share a visual word.

    Parameters
    ----------
    words_a, words_b : (Na,), (Nb,) int
        Word of each keypoint.
    max_occurrence : int
        Words repeated more often than this in either image are skipped.
    groups_a, groups_b : optional
        :func:`word_groups` of the two images, when already computed (a query is checked
        against a whole shortlist, and collection images against many queries).

    Returns
    -------
    ia, ib : (P,) int64
        Every combination of the features of a word in a with those in b.
    """
    if len(words_a) == 0 or len(words_b) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    ua, sa, ca, oa = groups_a if groups_a is not None else word_groups(words_a)
    ub, sb, cb, ob = groups_b if groups_b is not None else word_groups(words_b)
    # the words of both, as np.intersect1d(ua, ub, assume_unique=True, return_indices=True)
    # finds them, by one binary search of b's sorted words in a's (no sort of both: a query
    # does this for each of its 100 shortlisted photos)
    pos = np.minimum(np.searchsorted(ua, ub), len(ua) - 1)
    xb = np.flatnonzero(ua[pos] == ub)
    xa = pos[xb]
    na, nb = ca[xa], cb[xb]
    keep = (na <= max_occurrence) & (nb <= max_occurrence)
    sa, sb, na, nb = sa[xa][keep], sb[xb][keep], na[keep], nb[keep]
    npair = na.astype(np.int64) * nb
    tot = int(npair.sum())
    if tot == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    grp = np.repeat(np.arange(len(npair)), npair)
    t = np.arange(tot) - np.repeat(np.cumsum(npair) - npair, npair)
    ia = oa[sa[grp] + t // nb[grp]].astype(np.int64)
    ib = ob[sb[grp] + t % nb[grp]].astype(np.int64)
    return ia, ib


def _count_unique(ia: np.ndarray, ib: np.ndarray) -> int:
    # many-to-many word matches: an inlier set counts the features it uses, not the pairs
    # (distinct feature indices, counted by bincount rather than two sorts)
    if len(ia) == 0:
        return 0
    return int(min(np.count_nonzero(np.bincount(ia)), np.count_nonzero(np.bincount(ib))))


@functools.lru_cache(maxsize=4096)
def _hypotheses(n: int, max_hypotheses: int, seed: int) -> np.ndarray:
    """The correspondences that propose transforms: all ``n``, or ``max_hypotheses`` of them
    drawn without replacement by a generator of ``seed`` (a function of ``n`` alone, so drawn
    once per ``n``: a query checks 100 photos)."""
    if n <= max_hypotheses:
        h = np.arange(n)
    else:
        h = np.random.default_rng(seed).choice(n, max_hypotheses, replace=False)
    h.flags.writeable = False
    return h


def _cells(xy: np.ndarray, cell_px: float) -> int:
    # occupied cells of a square grid (int64 cell ids: x and y in 32 bits each)
    c = np.floor(np.asarray(xy, np.float64) / cell_px).astype(np.int64)
    return len(np.unique((c[:, 0] << 32) + c[:, 1]))


def distinct_inliers(ia: np.ndarray, ib: np.ndarray, kp_a: np.ndarray, kp_b: np.ndarray, words_a: np.ndarray,
                     cells_px: tuple[float, float]) -> int:
    """Inliers counted as distinct, spread-out evidence.

    Repeated structure (a row of windows, a tiled floor) gives a transform many inliers that
    are one pattern seen again: the same visual word at several places, or many features of
    one small patch. Here an inlier set counts its distinct features, but at most once per
    visual word and once per occupied cell of a square grid in each photo (cells of
    ``cell_a_px`` / ``cell_b_px``): one window matched ten times counts once.

    Parameters
    ----------
    ia, ib : (K,) int
        The inlier correspondences (feature indices into a and b).
    kp_a, kp_b : (Na, 2+), (Nb, 2+) float32 keypoints
    words_a : (Na,) int
        Words of a's features (a correspondence shares its word).
    cells_px : (cell_a_px, cell_b_px) float
        Grid cell side in each photo, in pixels (> 0).

    Returns
    -------
    int
        ``min(distinct features of a, of b, distinct words, occupied cells of a, of b)``.
    """
    cell_a_px, cell_b_px = cells_px
    ia = np.asarray(ia, np.int64)
    ib = np.asarray(ib, np.int64)
    if len(ia) == 0:
        return 0
    n = min(_count_unique(ia, ib), len(np.unique(np.asarray(words_a)[ia])))
    return int(min(n, _cells(kp_a[ia, :2], cell_a_px), _cells(kp_b[ib, :2], cell_b_px)))


def keypoint_extent_px(keypoints: np.ndarray) -> float:
    """Diagonal of the keypoints' bounding box, (N, 4) float32 -> float (0 when empty)."""
    if len(keypoints) == 0:
        return 0.0
    ext = keypoints[:, :2].max(axis=0) - keypoints[:, :2].min(axis=0)
    return float(np.hypot(*ext))


# Above this many correspondences the hypotheses are only tested against the correspondences
# whose orientation change is within 30 degrees of theirs (the others fail the test anyway).
_WINDOW_MIN_CORRESPONDENCES = 384


_WINDOW_BLOCK = 16


def _windowed_counts(dth: np.ndarray, H: np.ndarray, consistent) -> np.ndarray:
    """Consistent correspondences of each hypothesis, testing only its orientation window.

    Exact (the same counts as testing every correspondence): correspondences are sorted by
    their orientation change, wrapped to [-pi, pi) and tiled over three turns, so the
    correspondences within 30 degrees (plus a margin for float32 rounding) of a hypothesis
    are one contiguous run; hypotheses sorted the same way are tested in blocks against the
    union of their runs, each masked to its own. On real photos, where most word matches
    are wrong and their orientation changes uniform, this tests about a third of the pairs.
    """
    w = np.mod(dth.astype(np.float64) + np.pi, 2 * np.pi) - np.pi
    o = np.argsort(w, kind="stable")
    w_ext = np.r_[w[o] - 2 * np.pi, w[o], w[o] + 2 * np.pi]
    idx_ext = np.r_[o, o, o]
    half = np.pi / 6 + 1e-3
    wh = w[H]
    lo = np.searchsorted(w_ext, wh - half, side="left")
    hi = np.searchsorted(w_ext, wh + half, side="right")
    counts = np.zeros(len(H), np.int64)
    oh = np.argsort(wh, kind="stable")
    for s in range(0, len(oh), _WINDOW_BLOCK):
        h = oh[s:s + _WINDOW_BLOCK]
        s0, s1 = int(lo[h].min()), int(hi[h].max())
        pos = np.arange(s0, s1)
        ok = consistent(h, idx_ext[s0:s1])
        ok &= (pos >= lo[h, None]) & (pos < hi[h, None])
        counts[h] = np.count_nonzero(ok, axis=1)
    return counts


def spatial_inliers(kp_a: np.ndarray, words_a: np.ndarray, kp_b: np.ndarray, words_b: np.ndarray,  # noqa: C901, PLR0913 - one RANSAC over word correspondences, its counting (distinct or not) and both photos' keypoints and words, RANSAC's settings and the caller's caches (groups, extent, correspondences)
                    max_occurrence: int, tol_frac: float, max_hypotheses: int,
                    seed: int, groups_a: WordGroups | None = None,
                    groups_b: WordGroups | None = None, extent_px_b: float | None = None,
                    correspondences: tuple[np.ndarray, np.ndarray] | None = None,
                    spread_frac: float = 0.0, extent_px_a: float | None = None) -> int:
    """Inliers of the best similarity (then affine) transform between two word-matched images.

    Parameters
    ----------
    kp_a, kp_b : (N, 4) float32
        ``x_px, y_px, scale_px, orientation_rad``.
    words_a, words_b : (N,) int
        Word of each keypoint.
    max_occurrence, tol_frac, max_hypotheses, seed
        The check's settings (``RetrieveConfig``'s ``max_word_occurrence``, ``tol_frac``,
        ``max_hypotheses``, ``seed``): words more frequent than ``max_occurrence`` in a photo
        make no correspondence; an inlier lies within ``tol_frac`` of b's keypoint extent of
        where the transform puts it; ``max_hypotheses`` similarities tried, drawn with ``seed``.
    groups_a, groups_b : optional
        Their :func:`word_groups`, when cached.
    extent_px_b : float, optional
        Diagonal of b's keypoint bounding box (:func:`keypoint_extent_px`), when cached.
    correspondences : (ia, ib), optional
        The word correspondences to check (those the Hamming embedding kept); by default
        every pair of features sharing a word (:func:`word_correspondences`).
    spread_frac : float
        0: the inliers count their distinct features. > 0: they count as
        :func:`distinct_inliers`, once per word and once per grid cell, the cells
        ``spread_frac`` times each photo's keypoint extent.
    extent_px_a : float, optional
        Diagonal of a's keypoint bounding box, when cached (used when ``spread_frac > 0``).

    Returns
    -------
    int
        Distinct features (or distinct spread-out evidence) consistent with the best
        transform (0 if fewer than 3 correspondences).
    """
    if correspondences is None:
        ia, ib = word_correspondences(words_a, words_b, max_occurrence, groups_a, groups_b)
    else:
        ia, ib = (np.asarray(c, np.int64) for c in correspondences)
    P = len(ia)
    if P < 3:
        return 0
    pa_ = kp_a[ia, :2].astype(np.float32)
    pb = kp_b[ib, :2].astype(np.float32)
    if extent_px_b is None:
        extent_px_b = keypoint_extent_px(kp_b)
    tol = max(2.0, tol_frac * extent_px_b)
    ls = np.log(np.maximum(kp_b[ib, 2], 1e-3) / np.maximum(kp_a[ia, 2], 1e-3)).astype(np.float32)
    dth = (kp_b[ib, 3] - kp_a[ia, 3]).astype(np.float32)
    cth, sth = np.cos(dth), np.sin(dth)
    H = _hypotheses(P, int(max_hypotheses), int(seed))
    s = np.exp(ls[H])
    c, si = s * cth[H], s * sth[H]
    # hypothesis h maps p -> [[c, -s], [s, c]] p + t, with t fixing its own correspondence
    tx = pb[H, 0] - (c * pa_[H, 0] - si * pa_[H, 1])
    ty = pb[H, 1] - (si * pa_[H, 0] + c * pa_[H, 1])
    cos30, ln2 = np.float32(np.cos(np.pi / 6)), np.float32(np.log(2.0))
    tol2 = tol * tol
    ls_h, cth_h, sth_h = ls[H], cth[H], sth[H]

    def consistent(h, cor):
        # hypotheses h (indices into H) x correspondences cor: transfer error within tol,
        # loose scale (x2) and orientation (30 deg, via the cosine of the difference) agreement
        px, py = pa_[cor, 0], pa_[cor, 1]
        ex = (c[h, None] * px - si[h, None] * py) + (tx[h, None] - pb[cor, 0])
        ey = (si[h, None] * px + c[h, None] * py) + (ty[h, None] - pb[cor, 1])
        ok = ex * ex + ey * ey < tol2
        ok &= np.abs(ls[cor] - ls_h[h, None]) < ln2
        ok &= (cth_h[h, None] * cth[cor] + sth_h[h, None] * sth[cor]) > cos30
        return ok

    if P <= _WINDOW_MIN_CORRESPONDENCES:
        counts = np.count_nonzero(consistent(np.arange(len(H)), np.arange(P)), axis=1)
    else:
        counts = _windowed_counts(dth, H, consistent)
    best = int(np.argmax(counts))
    inl = consistent(np.array([best]), np.arange(P))[0]
    hb = H[best]
    shape_ok = (np.abs(ls - ls[hb]) < ln2) & (cth * cth[hb] + sth * sth[hb] > cos30)
    # local optimisation: an affine fit to the inliers re-scores position (perspective bends a
    # similarity), keeping the hypothesis' scale and orientation test
    pa_h = None  # a's points in homogeneous coordinates (float64, as np.c_ made them)
    for _ in range(2):
        if inl.sum() < 4:
            break
        if pa_h is None:
            pa_h = np.ones((P, 3), np.float64)
            pa_h[:, :2] = pa_
        M, *_ = np.linalg.lstsq(pa_h[inl], pb[inl], rcond=None)
        pred = pa_h @ M
        new = (((pred - pb) ** 2).sum(axis=1) < tol * tol) & shape_ok
        if new.sum() <= inl.sum():
            break
        inl = new
    if spread_frac > 0:
        if extent_px_a is None:
            extent_px_a = keypoint_extent_px(kp_a)
        return distinct_inliers(ia[inl], ib[inl], kp_a, kp_b, words_a, (max(1.0, spread_frac * extent_px_a),
                                                                        max(1.0, spread_frac * extent_px_b)))
    return _count_unique(ia[inl], ib[inl])


def self_similarity(groups: WordGroups, idf: np.ndarray, max_occurrence: int) -> float:
    """:func:`index.hamming.self_similarity` from an image's :func:`word_groups` (no second sort)."""
    u, _, count, _ = groups
    ok = count <= max_occurrence
    return float(np.sum(count[ok] * idf[u[ok]].astype(np.float64) ** 2))
