"""Which candidate pairs the match graph keeps: the budgeted selection and its expansion.

The pure core of ``placemine retrieve``'s ``budget`` selection (:mod:`index.pairs` describes
it): the per-image lists symmetrised (:func:`symmetrize`), the budget cut
(:func:`budget_mask`), the 2-hop expansion over spatially verified pairs
(:func:`shared_neighbours`) and the tiered choice (:func:`select_pairs`), and which earlier
lists a photo added later enters (:func:`reverse_entries`). Arrays in, arrays out: no store.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def symmetrize(a: np.ndarray, b: np.ndarray, score: np.ndarray, rank: np.ndarray, extra=None):
    """Merge directed neighbour lists into undirected pairs.

    Parameters
    ----------
    a, b : (M,) int
        Query image and retrieved image.
    score : (M,) float
    rank : (M,) int
        1-based rank of ``b`` in ``a``'s list.
    extra : tuple of (M,) arrays, optional
        More per-direction values (tf-idf cosine, spatial inliers), each merged by its maximum.

    Returns
    -------
    image_id_a, image_id_b : (P,) int64 with ``a < b`` (self pairs dropped)
    score : (P,) float64, the best of both directions
    rank : (P,) int32, the best of both directions
    extra : tuple of (P,) float64, only when ``extra`` is given: each the best of both directions
    """
    a = np.asarray(a, np.int64)
    b = np.asarray(b, np.int64)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    keep = lo != hi
    lo, hi = lo[keep], hi[keep]
    score, rank = np.asarray(score, np.float64)[keep], np.asarray(rank, np.int64)[keep]
    ex = [np.asarray(e, np.float64)[keep] for e in extra] if extra is not None else None
    if len(lo) == 0:
        z = np.zeros(0, np.int64)
        out = (z, z, np.zeros(0), np.zeros(0, np.int32))
        return out if ex is None else (*out, tuple(np.zeros(0) for _ in ex))
    key = np.stack([lo, hi], axis=1)
    uk, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.ravel()
    best_score = np.full(len(uk), -np.inf)
    np.maximum.at(best_score, inv, score)
    best_rank = np.full(len(uk), np.iinfo(np.int64).max)
    np.minimum.at(best_rank, inv, rank)
    out = (uk[:, 0], uk[:, 1], best_score, best_rank.astype(np.int32))
    if ex is None:
        return out
    merged = []
    for e in ex:
        m = np.full(len(uk), -np.inf)
        np.maximum.at(m, inv, e)
        merged.append(m)
    return (*out, tuple(merged))


def budget_mask(score: np.ndarray, rank: np.ndarray, n_images: int, max_pairs_per_image: float | None
                ) -> np.ndarray:
    """Which symmetrised pairs a budget of ``max_pairs_per_image`` keeps.

    The best ``floor(max_pairs_per_image * n_images)`` pairs by rank (best rank of either
    direction), ties by score: the top-k graph for the largest k within the budget.

    Returns
    -------
    (P,) bool
    """
    keep = np.ones(len(rank), bool)
    if max_pairs_per_image is None:
        return keep
    cap = int(max_pairs_per_image * n_images)
    if len(rank) <= cap:
        return keep
    order = np.lexsort((-np.asarray(score, np.float64), np.asarray(rank, np.int64)))
    keep[:] = False
    keep[order[:cap]] = True
    return keep


def shared_neighbours(a: np.ndarray, b: np.ndarray, strong: np.ndarray, n_nodes: int
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pairs of nodes linked through common strong neighbours (2-hop expansion).

    Parameters
    ----------
    a, b : (P,) int
        Undirected edges between nodes ``0 .. n_nodes - 1``.
    strong : (P,) bool
        Which edges count (the spatially verified ones).
    n_nodes : int

    Returns
    -------
    node_a, node_b : (Q,) int64 with ``node_a < node_b``
        Every pair with at least one common strong neighbour (strong edges included).
    n_shared : (Q,) int64
        How many strong neighbours they share: the off-diagonal of ``A @ A`` for the
        strong adjacency matrix ``A`` (sparse; its size is the sum of squared degrees).
    """
    from scipy import sparse

    sa = np.asarray(a, np.int64)[strong]
    sb = np.asarray(b, np.int64)[strong]
    adj = sparse.csr_matrix((np.ones(2 * len(sa), np.int64), (np.r_[sa, sb], np.r_[sb, sa])),
                            shape=(n_nodes, n_nodes))
    adj.sum_duplicates()
    adj.data[:] = 1
    two = sparse.triu(adj @ adj, k=1).tocoo()
    o = np.lexsort((two.col, two.row))
    return two.row[o].astype(np.int64), two.col[o].astype(np.int64), two.data[o].astype(np.int64)


@dataclass(frozen=True)
class PairRule:
    """How :func:`select_pairs` spends its budget: ``PairsConfig``'s settings, as
    :func:`index.pairs.select_from_lists` reads them (see :func:`select_pairs` for each).
    ``min_pairs_per_image`` must not exceed ``pairs_per_image`` (the minimum then always
    fits the budget)."""

    pairs_per_image: float
    min_pairs_per_image: int
    min_spatial_inliers: int
    expand: bool
    expansion_rank: int
    min_score: float | None = None
    connected_pairs: int | None = None
    likely_score: float | None = None

    def __post_init__(self):
        if self.min_pairs_per_image > self.pairs_per_image:
            raise ValueError("min_pairs_per_image must not exceed the pairs per image budget")


def select_pairs(lists: dict, n_images: int, rule: PairRule, min_for: np.ndarray | None = None,
                 connected_before: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Choose the match graph under a budget of pairs per image (the pure core of ``budget``).

    At most ``floor(pairs_per_image * n_images)`` pairs are kept:

    1. each image's ``min_pairs_per_image`` best pairs by (rank, score), so that no image
       is starved (an image keeps all of its pairs when it has fewer);
    2. the rest in tiers, best first: pairs spatially verified (``n_inliers >= min_spatial_inliers``)
       by inliers, then score; pairs whose images share spatially verified neighbours (2-hop, when
       ``expand``), by the number shared, then score -- including such pairs that no list
       holds (expansion pairs); the other pairs by score. Ties go to the smaller ids.

    Parameters
    ----------
    lists : dict of (P,) arrays, the symmetrised retrieved pairs (:func:`symmetrize`)
        ``image_id_a``, ``image_id_b`` (int, ``a < b``); ``score`` (float, the retrieval's,
        :func:`index.retrieval.fuse_scores`); ``rank`` (int, the best rank of either image
        in the other's list); ``n_inliers`` (int, optional: spatial inliers of each pair; by
        default read off the score as the ``'tiers'`` fusion made it, ``score >=
        min_spatial_inliers`` being inliers + similarity).
    n_images : int
        Images of the collection (the budget's unit).
    rule : PairRule, whose fields are:
    pairs_per_image : float
    min_pairs_per_image : int
        Must not exceed ``pairs_per_image`` (the minimum then always fits the budget).
    min_spatial_inliers : int
        Spatial inliers of a verified pair (``RetrieveConfig.min_spatial_inliers``).
    expand : bool
    expansion_rank : int
        ``rank`` given to expansion pairs (``list_k + 1``: beyond every list).
    min_score : float, optional
        Pairs of the last tier (neither spatially verified nor sharing verified neighbours)
        scoring below this are not kept, even when the budget has room: with the default
        fusion the score is the probability that the two photos show one place, and a pair
        of probability 0.001 is a matching cost with nothing to gain. Each image's minimum
        (step 1) is kept whatever its score. None keeps every pair the budget allows.
    connected_pairs : int, optional
        Spend the last tier only where it is needed. A kept pair *connects* its two images
        when it is spatially verified, shares verified neighbours, or scores at least
        ``likely_score``; such pairs come first. An image with ``c`` connections fewer than
        ``connected_pairs`` then takes its ``c`` best other pairs (by score), and a pair of the
        last tier is kept only when one of its images takes it (and the budget has room): a
        photo whose place is well connected costs no more pairs, a photo with no verified
        neighbour gets ``connected_pairs`` tries. None spends the last tier on every image
        alike, by score, until the budget is full.
    likely_score : float, optional
        With ``connected_pairs``: a pair of the last tier scoring at least this is kept like
        a verified one (with probabilities, 0.5: more likely than not one place). None: no
        score makes a pair of the last tier connect.
    min_for : (M,) int, optional
        The images whose ``min_pairs_per_image`` best pairs are kept first (default every
        image). Photos added to a selected graph: only the new ones, the earlier photos
        having had their minimum already.
    connected_before : (N,) int, optional
        Connections each image of ``np.unique(r_[a, b])`` (sorted) has outside ``a, b``
        (photos added to a selected graph: the earlier photos' pairs already selected);
        default none.

    Returns
    -------
    dict of (S,) arrays sorted by ``(image_id_a, image_id_b)``: ``image_id_a``,
    ``image_id_b`` (int64), ``score`` (float64; 0 for expansion pairs, which no list holds),
    ``rank`` (int32), ``expansion`` (bool), ``n_shared`` (int64, verified neighbours the two
    share), ``n_inliers`` (int64, 0 for expansion pairs), ``tier`` (int8: 0 minimum,
    1 verified, 2 shared neighbours, 3 other), ``row`` (int64, the input pair each kept pair
    is, -1 for expansion pairs).
    """
    pairs_per_image, min_pairs_per_image = rule.pairs_per_image, rule.min_pairs_per_image
    min_spatial_inliers, min_score = rule.min_spatial_inliers, rule.min_score
    a = np.asarray(lists["image_id_a"], np.int64)
    b = np.asarray(lists["image_id_b"], np.int64)
    score = np.asarray(lists["score"], np.float64)
    rank = np.asarray(lists["rank"], np.int64)
    n_inliers = lists.get("n_inliers")
    n_direct = len(a)
    ids, inv = np.unique(np.r_[a, b], return_inverse=True)
    da, db = inv[:n_direct], inv[n_direct:]
    inl = np.asarray(n_inliers, np.int64) if n_inliers is not None else np.where(
        score >= min_spatial_inliers, np.floor(score), 0).astype(np.int64)
    verified = inl >= min_spatial_inliers
    shared = np.zeros(n_direct, np.int64)
    xa = xb = xs = np.zeros(0, np.int64)
    if rule.expand and verified.any():
        ta, tb, ts = shared_neighbours(da, db, verified, len(ids))
        key = da * len(ids) + db
        tkey = ta * len(ids) + tb
        o = np.argsort(key)
        pos = np.minimum(np.searchsorted(key[o], tkey), n_direct - 1)
        found = key[o][pos] == tkey
        shared[o[pos[found]]] = ts[found]
        xa, xb, xs = ta[~found], tb[~found], ts[~found]
    ca, cb = np.r_[da, xa], np.r_[db, xb]
    c_score = np.r_[score, np.zeros(len(xa))]
    c_shared = np.r_[shared, xs]
    c_rank = np.r_[rank, np.full(len(xa), rule.expansion_rank)]
    expansion = np.r_[np.zeros(n_direct, bool), np.ones(len(xa), bool)]
    tier = np.where(np.r_[verified, np.zeros(len(xa), bool)], 1, np.where(c_shared > 0, 2, 3)).astype(np.int8)
    kind = tier.copy()  # tier before step 1 relabels the minimum
    keep = np.zeros(len(ca), bool)
    if min_pairs_per_image > 0 and n_direct:
        # each image's pairs by (rank, -score, partner); the first few of every image stay
        img = np.r_[da, db]
        pid = np.r_[np.arange(n_direct), np.arange(n_direct)]
        o = np.lexsort((np.r_[db, da], -score[pid], rank[pid], img))
        img_o = img[o]
        within = np.arange(len(o)) - np.searchsorted(img_o, img_o, side="left")
        first = within < min_pairs_per_image
        if min_for is not None:
            first &= np.isin(ids[img_o], np.asarray(min_for, np.int64))
        keep[pid[o[first]]] = True
        tier[keep] = 0
    room = int(np.floor(pairs_per_image * n_images)) - int(keep.sum())
    c_inl = np.r_[inl, np.zeros(len(xa), np.int64)]
    # verified pairs by inliers, 2-hop pairs by neighbours shared, the rest by score
    strength = np.where(tier == 1, c_inl.astype(np.float64),
                        np.where(tier == 2, c_shared.astype(np.float64), c_score))
    o = np.lexsort((cb, ca, -c_score, -strength, tier))
    o = o[~keep[o]]
    if min_score is not None:
        o = o[(tier[o] != 3) | (c_score[o] >= min_score)]
    if rule.connected_pairs is not None:
        # the pairs likely to verify first (verified, 2-hop, probable); the others only
        # where an image is short of connections
        connecting = (kind != 3) | (c_score >= (np.inf if rule.likely_score is None else rule.likely_score))
        strong, last = o[connecting[o]], o[~connecting[o]]
        keep[strong[:max(room, 0)]] = True
        room -= min(len(strong), max(room, 0))
        connects = keep & connecting
        o = last[_needed((ca[last], cb[last]), (ca, cb, connects), len(ids), rule.connected_pairs,
                         connected_before)]
    keep[o[:max(room, 0)]] = True
    out_a, out_b = ids[ca[keep]], ids[cb[keep]]
    o = np.lexsort((out_b, out_a))
    row = np.r_[np.arange(n_direct), np.full(len(xa), -1)]
    return {"image_id_a": out_a[o], "image_id_b": out_b[o],
            "score": c_score[keep][o].astype(np.float64),
            "rank": c_rank[keep][o].astype(np.int32), "expansion": expansion[keep][o],
            "n_shared": c_shared[keep][o].astype(np.int64), "n_inliers": c_inl[keep][o].astype(np.int64),
            "tier": tier[keep][o], "row": row[keep][o].astype(np.int64)}


def _needed(last: tuple[np.ndarray, np.ndarray], kept: tuple[np.ndarray, np.ndarray, np.ndarray],
            n_nodes: int, target: int, before: np.ndarray | None) -> np.ndarray:
    """Which of the last tier's pairs ``last = (la, lb)`` (best first) an image short of
    ``target`` connected pairs takes: its ``target - connected`` best (see :func:`select_pairs`).

    ``kept = (ca, cb, connected)``: the candidates and (bool over them) the kept pairs that
    connect.
    """
    la, lb = last
    ca, cb, connected = kept
    deg = np.bincount(np.r_[ca[connected], cb[connected]], minlength=n_nodes)
    if before is not None:
        deg = deg + np.asarray(before, np.int64)
    need = np.maximum(target - deg, 0)
    n = len(la)
    end = np.r_[la, lb]
    o = np.lexsort((np.r_[np.arange(n), np.arange(n)], end))  # each image's pairs, best first
    pos = np.empty(len(end), np.int64)
    pos[o] = np.arange(len(end)) - np.searchsorted(end[o], end[o], side="left")
    return (pos[:n] < need[la]) | (pos[n:] < need[lb])


def reverse_entries(hits_image: np.ndarray, hits_score: np.ndarray, own_len: int,
                    list_min_score: dict[int, tuple[float, int]], list_k: int) -> np.ndarray:
    """Which of a new photo's hits it enters the list of (pure core of the list update).

    A photo queried earlier listed its ``list_k`` best neighbours; a photo added later that
    scores above the last of them (or any score, when the list was short) would be in that
    list had it been there, and the score is symmetric (the Hamming-embedding similarity and
    the spatial inliers of the pair), so the new photo's own query tells. Its own top ``own_len`` hits are listed
    anyway; this looks at the rest of its shortlist.

    Parameters
    ----------
    hits_image : (H,) int
        The new photo's hits, best first (its shortlist).
    hits_score : (H,) float
    own_len : int
        How many of them its own list keeps.
    list_min_score : dict
        Earlier queries: image id -> (score of its last listed neighbour, list length).
    list_k : int

    Returns
    -------
    (H,) bool
        Hits beyond ``own_len`` whose list the new photo enters.
    """
    out = np.zeros(len(hits_image), bool)
    for j in range(own_len, len(hits_image)):
        got = list_min_score.get(int(hits_image[j]))
        if got is not None and (got[1] < list_k or hits_score[j] > got[0]):
            out[j] = True
    return out
