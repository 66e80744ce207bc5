"""The pruned match graph (`placemine retrieve`): which image pairs are worth matching.

:func:`run_retrieve` assigns words (``feature_words``, ``postings``), computes ``idf`` and
norms, queries every image against the inverted file with spatial re-ranking, and writes
``candidate_pairs``. Two ways to turn the per-image lists into pairs:

* ``selection='budget'`` (default), a budgeted selection over the whole collection
  (:func:`select_pairs`). Each image retrieves a longer list (``list_k``, default ``2 k``),
  the lists are symmetrised, and ``floor(k * n_images)`` pairs are chosen: first every
  image's ``min_pairs_per_image`` best (so no image is starved), then by a score tiered
  by how likely matching is to verify the pair: (1) pairs the spatial re-ranking verified,
  by inliers; (2) pairs of images with common verified neighbours -- the 2-hop / "shared
  neighbour" expansion of the image graph (A~B and B~C verified -> match A~C), which is
  what a street sequence or a much-photographed place needs, ordered by how many
  neighbours they share -- including such pairs that neither list holds; (3) the rest by
  retrieval score, pairs of probability >= 0.5 first and the others only for photos short
  of connections (``connected_pairs_per_image``: a photo whose place is well connected
  costs no more pairs, one with no verified neighbour gets ten tries). The budget, not the list length, is what the matching cost depends on:
  COLMAP/hloc users know it as "pairs per image" of ``pairs_from_retrieval``, spent here
  where verification is most likely. On the benchmarks (``bench/retrieval_pruning.py``)
  it keeps 0.94 (synthetic, 310 photos) and 0.99 (226 real photos) of the exhaustively
  verified pairs at 20 pairs per image, against 0.76 / 0.87 for the plain top-20 union.
* ``selection='topk'``: the union of every image's top-k list (``score`` the best of the
  two directions, ``rank`` the best rank), optionally cut to ``max_pairs_per_image``.

``mode='exhaustive'`` writes every pair instead (scored by tf-idf cosine when a vocabulary
exists), as the reference and for small collections.

What the columns of ``candidate_pairs`` mean (one meaning each):

* ``score``: the retrieval score of the better direction, :class:`index.retrieval.Hit`'s
  ``score``: the estimated probability that the two photos show the same place
  (:func:`index.retrieval.fuse_scores`); 0 for an expansion pair (``source='expansion'``),
  which no list holds, and the tf-idf cosine for ``source='exhaustive'``;
* ``tfidf``: the tf-idf cosine of the two photos' bags of words (in [0, 1]);
* ``n_inliers``: spatially consistent word matches found by the re-rank (the better
  direction; 0 when the pair was not checked); ``>= min_spatial_inliers`` is what "spatially
  verified" means for the selection's tiers;
* ``n_shared``: spatially verified neighbours the two photos share (the 2-hop reason an
  expansion pair is there; also counted for listed pairs);
* ``rank``: the best rank of either photo in the other's list (``list_k + 1`` for expansion
  pairs, beyond every list).

``candidate_lists`` holds ``score``, ``tfidf``, ``n_inliers`` and ``rank`` of every listed pair.

The lists are merged into ``candidate_lists`` per chunk of queries with an upsert, so memory
is bounded by the chunk during the queries (the final selection reads the merged lists,
about ``list_k`` pairs per image, and writes ``candidate_pairs``). The chunk's queries go into
``candidate_queries`` in the same transaction, tagged with a hash of what their lists depend
on (settings, vocabulary) and the score of their last listed neighbour: an interrupted run
resumes with the queries not yet done, and the upsert (best score, best rank) makes a redone
query harmless. The selection runs in the transaction of the last chunk, so a graph is either
still being queried or final. Photos added later are queried against the whole collection and
enter the earlier lists where they score above that last neighbour; other settings or a new
vocabulary start over.
"""

from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from index.bow import BowConfig, read_inverted_file, run_bow
from index.config import setting
from index.hamming import missing_signatures
from index.retrieval import RetrieveConfig, Retriever, fuse_scores, store_feature_source
from index.stage import Chunks, Execution, run_chunked
from index.store import Store, config_hash

# settings that change only how the work is chunked or cached, not the lists
_NOT_STATE = {"chunk_images", "cache_images"}


@dataclass(frozen=True)
class PairsConfig:
    """Settings of the match graph (`placemine retrieve`): which pairs are worth matching.

    Parameters
    ----------
    k : int
        Size of the match graph: with ``selection='budget'`` (default) the budget, in pairs
        per image on average (``floor(k * n_images)`` pairs in all); with ``'topk'`` each
        image's top k neighbours, symmetrised.
    mode : {'retrieval', 'exhaustive'}
        ``exhaustive`` writes every pair (the reference, and fine for small collections).
    selection : {'budget', 'topk'}
        ``budget`` (default): retrieve each image's ``list_k`` best neighbours, then choose
        ``floor(k * n_images)`` pairs for the whole collection (see :func:`select_pairs`):
        every image's ``min_pairs_per_image`` best, then the spatially verified pairs, then
        pairs sharing verified neighbours (2-hop expansion), then the rest by score.
        ``topk``: the union of every image's top-k list (~12-16 pairs per image at k = 20,
        as lists overlap).
    max_pairs_per_image : float, optional
        Budget of the match graph in pairs per image (on average). With
        ``selection='budget'`` it replaces ``k`` as the budget; with ``selection='topk'`` the
        merged top-k lists are cut to the best ``max_pairs_per_image * n_images`` pairs by
        (rank, score).
    list_k : int, optional
        Neighbours retrieved per image for the budgeted selection (default ``2 * k``).
    min_pairs_per_image : int
        Each image keeps at least this many of its best pairs (no image is starved by the
        global selection); at most ``k``.
    expand : bool
        Add 2-hop pairs: two images with a common spatially verified neighbour (A~B, B~C
        verified -> A~C), ordered by how many such neighbours they share.
    min_pair_probability : float, optional
        The budgeted selection leaves out the pairs of its last tier whose score -- with the
        logistic fusion, the probability that the two photos show one place -- is below this
        (:func:`select_pairs`'s ``min_score``), instead of filling the budget with them. On a
        collection with many unrelated photos (the 226 labelled photos with Im2GPS3k's 2,997)
        most of the budget went to pairs of probability ~0.001, none of which verified;
        0.005 was chosen on that collection's labelled photos (``bench/pair_floor.py``: of
        the 591 pairs their own index verified, the graph keeps 589 with or without the
        floor, with 21,484 pairs instead of 64,460; 0.01 keeps 588, 0.02 584). On the
        validation photos (reporting only) it changes nothing: their budget is spent on pairs
        above it. None fills the budget whatever the probability. A database whose lists were
        selected before this setting existed is queried again once (the settings changed).
    connected_pairs_per_image : int, optional
        Spend what the budget has left after the pairs likely to verify (spatially verified,
        2-hop, or of probability >= 0.5, :data:`LIKELY_PROBABILITY`) where it is needed: only a
        photo with fewer such pairs than this takes its best other pairs, as many as it is
        short (:func:`select_pairs`' ``connected_pairs``); a photo whose place is already well
        connected costs no more pairs. 10 was chosen on tuning sets (``bench/pair_floor.py``):
        of the 608 pairs that verify among all 25,425 pairs of the 226 labelled photos, the
        graph keeps 586 with 2,227 pairs (9.85 per photo) instead of 589 with 4,520; of the
        19,800 same-place pairs of a 2,000-photo synthetic collection, 19,734 with 23,899
        pairs instead of 19,776 with 40,000. None fills the budget by score as before. Only
        with the logistic fusion does a score make a pair likely; with another fusion only
        verified and 2-hop pairs connect.
    chunk_images : int
        Queries per committed chunk of candidate pairs.
    bow : BowConfig
        The bag-of-words index the queries search.
    retrieval : RetrieveConfig
        How each image is queried (shortlist, spatial check); its ``k`` is not used, the
        list length is :attr:`neighbours_per_query`.
    """

    k: int = setting(20, "Match-graph budget in pairs per photo (with --selection topk: each photo's "
                         "top-k neighbours).", flags=("-k", "--k"), min=1)
    mode: str = setting("retrieval", "exhaustive: every pair (small collections, reference).",
                        choices=("retrieval", "exhaustive"))
    selection: str = setting("budget", "budget: choose k x photos pairs from longer lists (verified first, "
                                       "then 2-hop); topk: the union of every photo's top-k list.",
                             choices=("budget", "topk"))
    max_pairs_per_image: float | None = setting(
        None, "Pair budget per photo on average; replaces k as the budget (with --selection topk it cuts "
              "the merged lists).", min=0, min_open=True)
    list_k: int | None = setting(None, "Neighbours retrieved per photo for the budgeted selection.", min=1,
                                 default_help="2k")
    min_pairs_per_image: int = setting(5, "Best pairs every photo keeps, whatever the global selection "
                                          "(at most k).", min=0)
    expand: bool = setting(True, "Add 2-hop pairs (A~B, B~C verified -> A~C).")
    min_pair_probability: float | None = setting(
        0.005, "Leave out pairs below this probability of showing one place (neither spatially verified "
               "nor 2-hop), whatever room the budget has; every photo keeps its best few.", min=0, max=1,
        none_flag=("--no-min-pair-probability", "Fill the budget whatever the pairs' probability."))
    connected_pairs_per_image: int | None = setting(
        10, "Pairs that are neither verified, 2-hop nor likely (probability >= 0.5) go only to photos "
            "with fewer connections than this, each taking its best few; a well-connected photo gets no "
            "more.", min=1,
        none_flag=("--no-connected-pairs", "Fill the budget by score, on well-connected photos too."))
    chunk_images: int = setting(256, "Queries per committed chunk.", flags=("--chunk",), min=1)
    bow: BowConfig = setting(cli=False, default_factory=BowConfig)
    retrieval: RetrieveConfig = setting(cli=False, default_factory=RetrieveConfig)

    def __post_init__(self):
        if self.max_pairs_per_image is not None and self.max_pairs_per_image <= 0:
            raise ValueError("max_pairs_per_image must be positive")
        if self.mode not in ("retrieval", "exhaustive"):
            raise ValueError(f"unknown mode {self.mode!r}; choose 'retrieval' or 'exhaustive'")
        if self.k < 1:
            raise ValueError("k must be positive")
        if self.selection not in ("budget", "topk"):
            raise ValueError(f"unknown selection {self.selection!r}; choose 'budget' or 'topk'")
        if self.list_k is not None and self.list_k < 1:
            raise ValueError("list_k must be positive")
        if self.min_pairs_per_image < 0:
            raise ValueError("min_pairs_per_image must be >= 0")
        if self.chunk_images < 1:
            raise ValueError("chunk_images must be positive")

    @property
    def budget_pairs_per_image(self) -> float:
        """Pairs per image the budgeted selection keeps on average."""
        return float(self.max_pairs_per_image if self.max_pairs_per_image is not None else self.k)

    @property
    def neighbours_per_query(self) -> int:
        """Length of each image's retrieved list."""
        if self.selection == "topk":
            return self.k
        return self.list_k or 2 * self.k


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


def select_pairs(a: np.ndarray, b: np.ndarray, score: np.ndarray, rank: np.ndarray, n_images: int,
                 pairs_per_image: float, min_pairs_per_image: int = 5, min_spatial_inliers: int = 12,
                 expand: bool = True, expansion_rank: int = 0,
                 min_for: np.ndarray | None = None, n_inliers: np.ndarray | None = None,
                 min_score: float | None = None, connected_pairs: int | None = None,
                 likely_score: float | None = None,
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
    a, b : (P,) int
        Symmetrised retrieved pairs (image ids, ``a < b``), see :func:`symmetrize`.
    score : (P,) float
        Retrieval score (:func:`index.retrieval.fuse_scores`).
    rank : (P,) int
        Best rank of either image in the other's list.
    n_images : int
        Images of the collection (the budget's unit).
    pairs_per_image : float
    min_pairs_per_image : int
        Must not exceed ``pairs_per_image`` (the minimum then always fits the budget).
    min_spatial_inliers : int
        Spatial inliers of a verified pair (``RetrieveConfig.min_spatial_inliers``).
    expand : bool
    expansion_rank : int
        ``rank`` given to expansion pairs (``list_k + 1``: beyond every list).
    min_for : (M,) int, optional
        The images whose ``min_pairs_per_image`` best pairs are kept first (default every
        image). Photos added to a selected graph: only the new ones, the earlier photos
        having had their minimum already.
    n_inliers : (P,) int, optional
        Spatial inliers of each pair; by default read off the score as the ``'tiers'``
        fusion made it (``score >= min_spatial_inliers`` is inliers + similarity).
    min_score : float, optional
        Pairs of the last tier (neither spatially verified nor sharing verified neighbours)
        scoring below this are not kept, even when the budget has room: with the logistic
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
    if min_pairs_per_image > pairs_per_image:
        raise ValueError("min_pairs_per_image must not exceed the pairs per image budget")
    a = np.asarray(a, np.int64)
    b = np.asarray(b, np.int64)
    score = np.asarray(score, np.float64)
    rank = np.asarray(rank, np.int64)
    n_direct = len(a)
    ids, inv = np.unique(np.r_[a, b], return_inverse=True)
    da, db = inv[:n_direct], inv[n_direct:]
    inl = np.asarray(n_inliers, np.int64) if n_inliers is not None else np.where(
        score >= min_spatial_inliers, np.floor(score), 0).astype(np.int64)
    verified = inl >= min_spatial_inliers
    shared = np.zeros(n_direct, np.int64)
    xa = xb = xs = np.zeros(0, np.int64)
    if expand and verified.any():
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
    c_rank = np.r_[rank, np.full(len(xa), expansion_rank)]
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
    if connected_pairs is not None:
        # the pairs likely to verify first (verified, 2-hop, probable); the others only
        # where an image is short of connections
        connecting = (kind != 3) | (c_score >= (np.inf if likely_score is None else likely_score))
        strong, last = o[connecting[o]], o[~connecting[o]]
        keep[strong[:max(room, 0)]] = True
        room -= min(len(strong), max(room, 0))
        connects = keep & connecting
        o = last[_needed(ca[last], cb[last], connects, ca, cb, len(ids), connected_pairs, connected_before)]
    keep[o[:max(room, 0)]] = True
    out_a, out_b = ids[ca[keep]], ids[cb[keep]]
    o = np.lexsort((out_b, out_a))
    row = np.r_[np.arange(n_direct), np.full(len(xa), -1)]
    return {"image_id_a": out_a[o], "image_id_b": out_b[o],
            "score": c_score[keep][o].astype(np.float64),
            "rank": c_rank[keep][o].astype(np.int32), "expansion": expansion[keep][o],
            "n_shared": c_shared[keep][o].astype(np.int64), "n_inliers": c_inl[keep][o].astype(np.int64),
            "tier": tier[keep][o], "row": row[keep][o].astype(np.int64)}


def _needed(la: np.ndarray, lb: np.ndarray, connected: np.ndarray, ca: np.ndarray, cb: np.ndarray,
            n_nodes: int, target: int, before: np.ndarray | None) -> np.ndarray:
    """Which of the last tier's pairs ``la, lb`` (best first) an image short of ``target``
    connected pairs takes: its ``target - connected`` best (see :func:`select_pairs`).

    ``connected`` (bool over the candidates ``ca, cb``) marks the kept pairs that connect.
    """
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


# A pair more likely than not to show one place (logistic fusion) connects its photos like
# a spatially verified one (see PairsConfig.connected_pairs_per_image).
LIKELY_PROBABILITY = 0.5


def _scores_are_probabilities(cfg: PairsConfig) -> bool:
    """Whether the lists' scores are probabilities (the logistic fusion of the Hamming-embedding
    re-rank): a floor or a "likely" on another scale would mean nothing."""
    return cfg.retrieval.fusion == "logistic" and cfg.retrieval.hamming


def _probability_floor(cfg: PairsConfig) -> float | None:
    """``cfg.min_pair_probability`` when the scores are probabilities, else None."""
    return cfg.min_pair_probability if _scores_are_probabilities(cfg) else None


def select_from_lists(lists: dict[str, np.ndarray], cfg: PairsConfig, n_images: int,
                      min_for: np.ndarray | None = None,
                      connected_before: dict[int, int] | None = None) -> dict[str, np.ndarray]:
    """:func:`select_pairs` of merged lists (:func:`read_candidate_lists`) with ``cfg``'s budget.

    What ``placemine retrieve`` selects (``selection='budget'``); ``bench/pair_floor.py``
    replays it on stored lists. ``connected_before`` maps an image id to its connections in
    the graph selected before (photos added to a collection, :func:`graph_connections`).
    """
    before = None
    if connected_before:
        ids = np.unique(np.r_[lists["image_id_a"], lists["image_id_b"]]).astype(np.int64)
        before = np.array([connected_before.get(int(i), 0) for i in ids], np.int64)
    return select_pairs(lists["image_id_a"], lists["image_id_b"], lists["score"], lists["rank"], n_images,
                        cfg.budget_pairs_per_image, min(cfg.min_pairs_per_image, int(cfg.budget_pairs_per_image)),
                        cfg.retrieval.min_spatial_inliers, cfg.expand, cfg.neighbours_per_query + 1,
                        min_for=min_for, n_inliers=lists["n_inliers"], min_score=_probability_floor(cfg),
                        connected_pairs=cfg.connected_pairs_per_image,
                        likely_score=LIKELY_PROBABILITY if _scores_are_probabilities(cfg) else None,
                        connected_before=before)


def graph_connections(store: Store, cfg: PairsConfig) -> dict[int, int]:
    """Connections of each photo in the selected graph (``candidate_pairs``): its pairs that
    are spatially verified, share verified neighbours, or are likely (as
    :func:`select_from_lists` counts them)."""
    likely = LIKELY_PROBABILITY if _scores_are_probabilities(cfg) else np.inf
    rows = store.con.execute(
        "SELECT i, count(*) FROM (SELECT image_id_a AS i, n_inliers, n_shared, score FROM candidate_pairs "
        "UNION ALL SELECT image_id_b, n_inliers, n_shared, score FROM candidate_pairs) "
        "WHERE n_inliers >= ? OR n_shared > 0 OR score >= ? GROUP BY i",
        [cfg.retrieval.min_spatial_inliers, likely]).fetchall()
    return {int(i): int(n) for i, n in rows}


def read_candidate_lists(store: Store) -> dict[str, np.ndarray]:
    """The merged neighbour lists the match graph is selected from (``candidate_lists``).

    Returns
    -------
    dict with ``image_id_a``, ``image_id_b`` (P,) int64 (``a < b``), ``score`` (P,) float64,
    ``rank`` (P,) int32, ``tfidf`` (P,) float64, ``n_inliers`` (P,) int64, sorted by pair.
    """
    r = store.query_df("SELECT image_id_a, image_id_b, score, rank, tfidf, n_inliers FROM candidate_lists "
                       "ORDER BY image_id_a, image_id_b")
    return {"image_id_a": np.asarray(r["image_id_a"], np.int64),
            "image_id_b": np.asarray(r["image_id_b"], np.int64),
            "score": np.asarray(r["score"], np.float64), "rank": np.asarray(r["rank"], np.int32),
            "tfidf": np.nan_to_num(np.asarray(r["tfidf"], np.float64)),
            "n_inliers": np.nan_to_num(np.asarray(r["n_inliers"], np.float64)).astype(np.int64)}


def _final_graph(store: Store, cfg: PairsConfig, n_images: int, retr: Retriever) -> dict:
    """Select the final graph from the merged lists in ``candidate_lists`` (inside a transaction).

    The first time, from every list, ``budget * n_images`` pairs. When photos were added to
    a collection whose graph is selected already, the pairs selected before stay (they are
    matched) and the new photos' pairs (their lists and the earlier lists they entered) are
    selected under the budget of the new photos alone, ``budget * n_new``: the graph keeps
    ``budget`` pairs per photo and a rerun matches about ``budget`` pairs per new photo.
    """
    p = read_candidate_lists(store)
    new = np.asarray(store.query_df("SELECT image_id FROM candidate_queries WHERE NOT in_graph")["image_id"],
                     np.int64)
    incremental = store.count("candidate_queries") > len(new)
    if incremental:
        touch = np.isin(p["image_id_a"], new) | np.isin(p["image_id_b"], new)
        p = {k: v[touch] for k, v in p.items()}
        n_images = len(new)
    n_listed = len(p["image_id_a"])
    if cfg.selection == "topk":
        keep = budget_mask(p["score"], p["rank"], n_images, cfg.max_pairs_per_image)
        sel = {k: v[keep] for k, v in p.items()}
        sel["expansion"] = np.zeros(int(keep.sum()), bool)
        sel["n_shared"] = np.zeros(int(keep.sum()), np.int64)
    else:
        sel = select_from_lists(p, cfg, n_images, min_for=new if incremental else None,
                                connected_before=graph_connections(store, cfg) if incremental else None)
        direct = sel["row"] >= 0
        sel["tfidf"] = np.where(direct, p["tfidf"][np.maximum(sel["row"], 0)] if len(p["tfidf"]) else 0.0, 0.0)
        # expansion pairs are in no list: their cosine is computed now
        sel["tfidf"][~direct] = pair_cosines(retr, sel["image_id_a"][~direct], sel["image_id_b"][~direct])
    if not incremental:
        store.con.execute("DELETE FROM candidate_pairs").fetchall()
    store.insert_arrow("candidate_pairs", pa.table({
        "image_id_a": pa.array(sel["image_id_a"], pa.int32()), "image_id_b": pa.array(sel["image_id_b"], pa.int32()),
        "score": pa.array(sel["score"], pa.float64()), "rank": pa.array(sel["rank"], pa.int32()),
        "source": pa.array(np.where(sel["expansion"], "expansion", "retrieval").tolist(), pa.string()),
        "tfidf": pa.array(sel["tfidf"], pa.float64()), "n_inliers": pa.array(sel["n_inliers"], pa.int32()),
        "n_shared": pa.array(sel["n_shared"], pa.int32())}),
        on_conflict="ignore")
    store.con.execute("UPDATE candidate_queries SET in_graph = true WHERE NOT in_graph").fetchall()
    counts = {"pairs_listed": n_listed, "pairs_over_budget": n_listed - int((~sel["expansion"]).sum()),
              "pairs_expansion": int(sel["expansion"].sum()), "graph_selection": "added" if incremental else "all",
              "pairs_selected": int(len(sel["image_id_a"]))}
    if "tier" in sel:
        counts.update({f"pairs_{name}": int((sel["tier"] == t).sum())
                       for t, name in enumerate(("minimum", "verified", "shared_neighbours", "other"))})
    return counts


def pair_cosines(retr: Retriever, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """tf-idf cosine of image pairs (the expansion pairs, which no list scored), (P,) float64.

    ``retr`` is the retriever of the run (its inverted file and feature cache)."""
    out = np.zeros(len(a), np.float64)
    if len(a) == 0:
        return out
    ivf = retr.ivf
    slot = retr._slot
    for q in np.unique(a).tolist():
        sel = np.flatnonzero(a == q)
        words = retr._get([q]).get(q, (None, np.zeros(0, np.int32)))[1]
        sc = ivf.score(*retr._vector(words))
        out[sel] = [sc[slot[int(x)]] if int(x) in slot else 0.0 for x in b[sel]]
    return out


def _upsert_pairs(store: Store, a, b, score, rank, source: str, table: str = "candidate_pairs",
                  tfidf=None, n_inliers=None) -> None:
    n = len(a)
    cols = {"image_id_a": pa.array(a, pa.int32()), "image_id_b": pa.array(b, pa.int32()),
            "score": pa.array(score, pa.float64()), "rank": pa.array(rank, pa.int32())}
    if table == "candidate_pairs":
        cols["source"] = pa.array([source] * n, pa.string())
    cols["tfidf"] = pa.array(np.zeros(n) if tfidf is None else tfidf, pa.float64())
    cols["n_inliers"] = pa.array(np.zeros(n, np.int32) if n_inliers is None else np.asarray(n_inliers, np.int32),
                                 pa.int32())
    tbl = pa.table(cols)
    if tbl.num_rows == 0:
        return
    name = "_pairs_chunk"
    store.con.register(name, tbl)
    try:
        store.con.execute(f"""
            INSERT INTO {table} ({", ".join(cols)}) SELECT {", ".join(cols)} FROM {name}
            ON CONFLICT (image_id_a, image_id_b) DO UPDATE SET
                score = greatest({table}.score, excluded.score),
                rank = least({table}.rank, excluded.rank),
                tfidf = greatest({table}.tfidf, excluded.tfidf),
                n_inliers = greatest({table}.n_inliers, excluded.n_inliers)""").fetchall()
    finally:
        store.con.unregister(name)


# Bumped when what candidate_queries / candidate_lists hold changes meaning: a database
# queried under another version is queried again (v2: lists kept in candidate_lists, the
# inverted-file state no longer part of the hash, so new photos add to the lists; v3: scores
# are probabilities from the Hamming-embedding re-rank, lists hold tfidf and n_inliers).
_LISTS_VERSION = 3


def pairs_state_hash(store: Store, cfg: PairsConfig) -> str:
    """A hash of what the candidate lists depend on: the settings and the vocabulary.

    Not the inverted file: a photo added later is queried against the whole grown collection
    and enters the earlier photos' lists where it scores above their last neighbour (see
    :func:`run_retrieve`), so the earlier lists stay; their scores were computed with the idf
    of their time. A new vocabulary (or other settings) starts over.
    """
    def state(d: dict) -> dict:
        return {k: state(v) if isinstance(v, dict) else v for k, v in d.items() if k not in _NOT_STATE}

    settings = state(dataclasses.asdict(cfg))
    settings["retrieval"].pop("k")  # a single query's result count; the lists have their own length
    for name in ("min_pair_probability", "connected_pairs_per_image"):
        if settings.get(name) is None:
            settings.pop(name, None)  # off: the state of databases from before it
    vocab = store.con.execute("SELECT n_words, n_train, n_iter, seed, inertia, run_id, created_at "
                              "FROM vocabularies").fetchall()
    # lists scored without the Hamming embedding (a vocabulary from before it) are redone with it
    he = store.count("he_thresholds") > 0
    return config_hash({"settings": settings, "vocab": vocab, "version": _LISTS_VERSION, "he": he})


def _resume_queries(store: Store, state: str) -> dict[int, tuple[float, int]]:
    """Queries already done in this state (id -> (last listed score, list length)); clears
    the graph when it was built in another."""
    other = store.con.execute("SELECT count(*) FROM candidate_queries WHERE state_hash <> ?",
                              [state]).fetchall()[0][0]
    n_done = store.count("candidate_queries")
    if other or (n_done == 0 and (store.count("candidate_pairs") or store.count("candidate_lists"))):
        with store.transaction():
            for t in ("candidate_pairs", "candidate_lists", "candidate_queries"):
                store.con.execute(f"DELETE FROM {t}").fetchall()
        return {}
    r = store.query_df("SELECT image_id, coalesce(list_min_score, -1e300) AS s, coalesce(list_len, 0) AS n "
                       "FROM candidate_queries")
    return {int(i): (float(sc), int(n)) for i, sc, n in zip(r["image_id"], r["s"], r["n"], strict=True)}


def _record_queries(store: Store, queries: list[int], state: str, list_min_score=None, list_len=None) -> None:
    """Mark ``queries`` done in ``state`` (with their lists' last score and length)."""
    if not queries:
        return
    cols = {"image_id": pa.array(queries, pa.int32()), "state_hash": pa.array([state] * len(queries), pa.string())}
    if list_min_score is not None:
        cols["list_min_score"] = pa.array(list_min_score, pa.float64())
        cols["list_len"] = pa.array(list_len, pa.int32())
        cols["in_graph"] = pa.array([False] * len(queries))
    store.insert_arrow("candidate_queries", pa.table(cols))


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


# From this many queries on, `retrieve` re-ranks in worker processes (each starts in ~1-2 s
# and loads the inverted file; a query takes ~80 ms at 640 x 480): a rerun adding a few photos
# queries in the coordinator.
PARALLEL_MIN_QUERIES = 200
# Queries per worker task: their hits are small, and a task of a few keeps both cores busy
# while the coordinator commits chunks.
QUERY_BATCH = 8
_EMPTY_FEATURES = (np.zeros((0, 4), np.float32), np.zeros(0, np.int32))


def _query_one(retr: Retriever, i: int, n_hits: int) -> tuple[list, float]:
    """A collection photo's hits against the rest (itself left out), and the query's seconds."""
    kp, words = retr._get([i]).get(i, _EMPTY_FEATURES)
    t0 = time.perf_counter()
    hits = retr.query(kp, words, k=n_hits, exclude_image_id=i, signatures=retr.signatures(i))
    return hits, time.perf_counter() - t0


# one Retriever per worker process, over the arena it was last given (the coordinator's own,
# under _HERE, when the queries run in this process)
_WORKER_RETRIEVER: dict[str, Retriever] = {}
_HERE = ""


def _query_batch(item: tuple) -> list[tuple[int, list, float]]:
    """The retrieve stage's task: ``(arena folder, RetrieveConfig, n_hits, image ids)`` -> each
    id's ``(image_id, hits, seconds)``."""
    folder, rcfg, n_hits, ids = item
    retr = _WORKER_RETRIEVER.get(folder)
    if retr is None:
        import pickle

        from index.retrieval import FeatureArena

        _WORKER_RETRIEVER.clear()
        with open(os.path.join(folder, "inverted_file.pickle"), "rb") as f:
            ivf = pickle.load(f)
        retr = _WORKER_RETRIEVER[folder] = Retriever(ivf, FeatureArena(folder), rcfg)
    return [(int(i), *_query_one(retr, int(i), n_hits)) for i in ids]


def _share_with_workers(store: Store, ivf, all_ids: np.ndarray, folder: str) -> None:
    """Write what the workers' :func:`_query_batch` reads: a :class:`index.retrieval.FeatureArena`
    of the photos and the inverted file, in ``folder``."""
    import pickle

    from index.retrieval import FeatureArena

    FeatureArena.build(folder, store_feature_source(store), all_ids.tolist())
    store.release_cache()  # the coordinator only commits lists from here on
    with open(os.path.join(folder, "inverted_file.pickle"), "wb") as f:
        pickle.dump(ivf, f, protocol=pickle.HIGHEST_PROTOCOL)


def _query_items(parts: list[list[int]], folder: str | None, rcfg: RetrieveConfig, n_hits: int,
                 retr: Retriever):
    """The todo: batches of queries, part by part (a part is a committed chunk of them).

    In worker processes (``folder``) a batch holds :data:`QUERY_BATCH` queries. Here, a batch
    is one query (the bar moves per photo) and a part's photos are read in one go first.
    """
    if folder is not None:
        for p in parts:
            for s in range(0, len(p), QUERY_BATCH):
                yield folder, rcfg, n_hits, p[s:s + QUERY_BATCH]
        return
    for p in parts:
        retr.prefetch(p)
        for i in p:
            yield _HERE, rcfg, n_hits, [i]


def _list_rows(i: int, hits: list, n_list: int, done: dict, rows: dict[str, list]) -> tuple[int, int]:
    """Append query ``i``'s directed list rows (its own ``n_list`` best, then the earlier lists
    it enters, see :func:`reverse_entries`) to ``rows``; ``(spatially verified hits in its
    own list, lists entered)``."""
    own = hits[:n_list]
    picked = [(h, r) for r, h in enumerate(own, start=1)]
    n_entered = 0
    if len(hits) > n_list:
        enter = reverse_entries(np.array([h.image_id for h in hits]), np.array([h.score for h in hits]),
                                len(own), done, n_list)
        picked += [(hits[j], n_list) for j in np.nonzero(enter)[0]]  # it enters at the end of that list
        n_entered = int(enter.sum())
    for h, r in picked:
        for key, v in (("a", i), ("b", h.image_id), ("score", h.score), ("rank", r), ("tfidf", h.tfidf),
                       ("n_inliers", h.n_inliers)):
            rows[key].append(v)
    rows["min_score"].append(own[-1].score if own else -1e300)
    rows["len"].append(len(own))
    return max((h.n_inliers for h in own), default=-1), n_entered


def _retrieval_pairs(store: Store, cfg: PairsConfig, progress: bool,
                     max_chunks: int | None = None, workers: int | None = None) -> dict:
    """Query every photo not queried in this state and merge its list (chunks of
    ``cfg.chunk_images`` queries on the stage runner); the chunk that completes the queries
    also selects the graph, in its transaction."""
    import shutil
    import tempfile

    from index.executor import default_workers

    state = pairs_state_hash(store, cfg)
    done = _resume_queries(store, state)
    all_ids = np.asarray(store.query_df("SELECT image_id FROM bow_images ORDER BY image_id")["image_id"], np.int64)
    ids = [int(i) for i in all_ids if int(i) not in done]
    counts = {"queries": 0, "queries_skipped": len(done), "pairs": 0, "verified_lists": 0, "lists_entered": 0}
    if not ids:  # nothing new: the graph selected with the last chunk stands
        counts["pairs"] = store.count("candidate_pairs")
        return counts
    ivf = read_inverted_file(store, cfg.bow.tf_mode)
    retr = Retriever(ivf, store_feature_source(store), cfg.retrieval)
    # the shortlist of a new photo also tells which earlier lists it enters (reverse_entries)
    n_hits = max(cfg.neighbours_per_query, cfg.retrieval.shortlist) if done else cfg.neighbours_per_query
    parts = [ids[s:s + cfg.chunk_images] for s in range(0, len(ids), cfg.chunk_images)][:max_chunks]
    n_workers = int(workers or default_workers())
    parallel = n_workers > 1 and sum(len(p) for p in parts) >= PARALLEL_MIN_QUERIES
    counts["query_workers"] = n_workers if parallel else 1
    t_query = [0.0]

    def write(ok: list, failed: list) -> dict:
        if failed:
            raise RuntimeError(f"a retrieval query failed: {failed[0][1].message}\n{failed[0][1].detail}")
        rows: dict[str, list] = {k: [] for k in ("a", "b", "score", "rank", "tfidf", "n_inliers", "min_score", "len")}
        part, got = [], {"verified_lists": 0, "lists_entered": 0}
        for _, res in ok:
            for i, hits, sec in res:
                t_query[0] += sec
                part.append(i)
                best, entered = _list_rows(i, hits, cfg.neighbours_per_query, done, rows)
                got["verified_lists"] += int(best >= cfg.retrieval.min_spatial_inliers)
                got["lists_entered"] += entered
        a, b, sc, rk, (tf, ni) = symmetrize(np.array(rows["a"]), np.array(rows["b"]), np.array(rows["score"]),
                                            np.array(rows["rank"]), extra=(np.array(rows["tfidf"]),
                                                                           np.array(rows["n_inliers"])))
        _upsert_pairs(store, a, b, sc, rk, "retrieval", "candidate_lists", tf, ni)
        _record_queries(store, part, state, rows["min_score"], rows["len"])
        got["queries"] = len(part)
        if counts["queries"] + len(part) == len(ids):  # the last queries: select the graph
            got.update(_final_graph(store, cfg, len(all_ids), retr))
        counts["queries"] += len(part)
        return got

    folder = tempfile.mkdtemp(prefix="placemine-retrieve-") if parallel else None
    rcfg = cfg.retrieval
    _WORKER_RETRIEVER[_HERE] = retr
    try:
        if parallel:
            _share_with_workers(store, ivf, all_ids, folder)
            # the cache is shared out: each worker keeps its share of the photos (their derived
            # word groups are private memory), so the workers together hold what one process would
            rcfg = dataclasses.replace(rcfg, cache_images=max(1, rcfg.cache_images // n_workers))
        work = Chunks(_query_items(parts, folder, rcfg, n_hits, retr), _query_batch, write,
                      chunk=cfg.chunk_images, total=len(ids), desc="retrieve", unit="img",
                      weight=lambda item: len(item[3]), ordered=True)
        got = run_chunked(store, None, work, Execution(workers=counts["query_workers"], progress=progress))
    finally:
        _WORKER_RETRIEVER.pop(_HERE, None)
        if folder is not None:
            shutil.rmtree(folder, ignore_errors=True)
    counts.update({k: v for k, v in got.items() if k != "queries"})
    counts["pairs"] = store.count("candidate_pairs")
    # the queries' own time (in parallel runs summed over the workers: CPU-like, not wall)
    counts["query_ms_mean"] = round(1000 * t_query[0] / max(1, counts["queries"]), 3)
    counts["index_bytes"] = ivf.nbytes
    return counts


def _exhaustive_pairs(store: Store, cfg: PairsConfig, max_chunks: int | None = None) -> dict:
    ids = np.asarray(store.query_df("SELECT image_id FROM features ORDER BY image_id")["image_id"], np.int64)
    state = pairs_state_hash(store, cfg)
    done = _resume_queries(store, state)
    todo = np.array([i for i in ids if int(i) not in done], np.int64)
    have_ivf = len(todo) > 0 and store.count("bow_images") > 0
    ivf = read_inverted_file(store, cfg.bow.tf_mode) if have_ivf else None
    retr = Retriever(ivf, store_feature_source(store), cfg.retrieval) if have_ivf else None
    n = len(ids)
    for n_chunk, s in enumerate(range(0, len(todo), cfg.chunk_images)):
        if max_chunks is not None and n_chunk >= max_chunks:
            break
        part = todo[s:s + cfg.chunk_images]
        qa, qb, qs, qr = [], [], [], []
        for i in part:
            # every other photo, not only later ids: a photo added later pairs with the earlier ones
            others = ids[ids != i]
            if len(others) == 0:
                continue
            sc = np.zeros(len(ids))
            if retr is not None:
                kp, words = retr._get([int(i)]).get(int(i), (None, np.zeros(0, np.int32)))
                qw, qv = retr._vector(words)
                slot_sc = ivf.score(qw, qv)
                sc = np.zeros(len(ids))
                sc[np.searchsorted(ids, ivf.image_ids_)] = slot_sc
            qa.append(np.full(len(others), i))
            qb.append(others)
            qs.append(sc[ids != i])
            # rank of each other image in i's ordering by score
            order = np.argsort(-sc, kind="stable")
            rk = np.empty(n, np.int64)
            rk[order] = np.arange(1, n + 1)
            qr.append(rk[ids != i])
        cat = [np.concatenate(x) if x else np.zeros(0) for x in (qa, qb, qs, qr)]
        a, b, sc, rk = symmetrize(*cat)
        # the score of an exhaustive pair is its tf-idf cosine (0 without a vocabulary)
        with store.transaction():
            _upsert_pairs(store, a, b, sc, rk, "exhaustive", tfidf=sc)
            _record_queries(store, [int(i) for i in part], state)
    return {"queries": len(todo), "queries_skipped": len(done), "pairs": store.count("candidate_pairs")}


def run_retrieve(store: Store, cfg: PairsConfig = PairsConfig(), progress: bool = True,
                 max_chunks: int | None = None, workers: int | None = None) -> dict:
    """Bag of words + inverted file + each image's neighbours -> ``candidate_pairs``.

    In ``retrieval`` mode a vocabulary must exist (`placemine vocab`); the graph is the
    budgeted selection (``cfg.selection='budget'``: ``floor(k * n_images)`` pairs, see
    :func:`select_pairs`) or the union of the top-k lists (``'topk'``). In ``exhaustive`` mode
    the bag-of-words step runs when a vocabulary exists (to score pairs) and is skipped
    otherwise (scores 0). Resumable and incremental: queries already merged with the same
    settings and vocabulary are skipped (``max_chunks`` stops after that many chunks of
    queries, for tests), so a rerun queries only the photos added since, against the whole
    collection; each enters the earlier photos' lists where it scores above their last
    neighbour (:func:`reverse_entries`), and the graph is selected again from all the lists
    (the pairs already matched are not matched again: `match` skips them). Nothing new: the
    stored graph stands and the inverted file is not even loaded.

    Returns
    -------
    dict
        Counts: images assigned, postings, stop words, queries, pairs (and, when the graph
        was selected in this run, pairs listed, dropped, expansion pairs and pairs per tier),
        mean query ms, seconds.
    """
    from index.vocab import has_vocabulary, read_vocabulary

    t0 = time.perf_counter()
    with store.run("retrieve", cfg) as run:
        counts = run.counts
        counts["mode"] = cfg.mode
        if cfg.mode == "retrieval":
            counts["selection"] = cfg.selection
        if has_vocabulary(store):
            pending = store.con.execute("SELECT count(*) FROM features WHERE image_id NOT IN "
                                        "(SELECT image_id FROM feature_words)").fetchall()[0][0]
            # (or photos assigned before the Hamming embedding existed, which get their signatures)
            pending += missing_signatures(store) + (store.count("he_thresholds") == 0)
            # the vocabulary's assignment index is built only when there are photos to assign
            vocab = read_vocabulary(store) if pending else None
            counts.update({f"bow_{k}": v for k, v in run_bow(
                store, vocab, cfg.bow, progress).items()})
        elif cfg.mode == "retrieval":
            raise LookupError("no vocabulary in the database (run `placemine vocab` first)")
        if cfg.mode == "retrieval":
            counts.update(_retrieval_pairs(store, cfg, progress, max_chunks, workers))
        else:
            counts.update(_exhaustive_pairs(store, cfg, max_chunks))
        n = max(1, store.count("features"))
        counts["pairs_per_image"] = round(counts["pairs"] / n, 3)
        counts["seconds"] = round(time.perf_counter() - t0, 3)
    return dict(counts)


def read_candidate_pairs(store: Store) -> dict[str, np.ndarray]:
    """The pruned match graph.

    Returns
    -------
    dict with ``image_id_a`` (P,) int64, ``image_id_b`` (P,) int64 (``a < b``),
    ``score`` (P,) float64, ``rank`` (P,) int32, ``tfidf`` (P,) float64, ``n_inliers``
    (P,) int64, ``n_shared`` (P,) int64 (see the module docstring), sorted by
    ``(image_id_a, image_id_b)``. A database of an earlier release opened read-only (index
    schema v7 or older, one mixed ``score``) has the three split off its score as the v8
    migration does.
    """
    cols = {r[0] for r in store.con.execute(
        "SELECT column_name FROM information_schema.columns WHERE table_schema = 'main' "
        "AND table_name = 'candidate_pairs'").fetchall()}
    if "n_inliers" in cols:
        r = store.query_df("SELECT image_id_a, image_id_b, score, rank, tfidf, n_inliers, n_shared "
                           "FROM candidate_pairs ORDER BY image_id_a, image_id_b")
    else:
        r = store.query_df("""
            SELECT image_id_a, image_id_b, rank, source,
                   CASE WHEN source = 'expansion' THEN 0 ELSE score END AS score,
                   CASE WHEN source = 'expansion' THEN 0 WHEN score >= 1 THEN score - floor(score)
                        ELSE score END AS tfidf,
                   CASE WHEN source <> 'expansion' AND score >= 1 THEN floor(score) ELSE 0 END AS n_inliers,
                   CASE WHEN source = 'expansion' THEN score ELSE 0 END AS n_shared
            FROM candidate_pairs ORDER BY image_id_a, image_id_b""")
        # the score as the v8 migration rewrites it (a probability from the cosine and inliers)
        ret = np.asarray(r["source"]) == "retrieval"
        score = np.asarray(r["score"], np.float64).copy()
        score[ret] = fuse_scores(np.asarray(r["tfidf"], np.float64)[ret], np.asarray(r["n_inliers"])[ret],
                                 RetrieveConfig())
        r["score"] = score
    return {"image_id_a": np.asarray(r["image_id_a"], np.int64),
            "image_id_b": np.asarray(r["image_id_b"], np.int64),
            "score": np.asarray(r["score"], np.float64), "rank": np.asarray(r["rank"], np.int32),
            "tfidf": np.nan_to_num(np.asarray(r["tfidf"], np.float64)),
            "n_inliers": np.nan_to_num(np.asarray(r["n_inliers"], np.float64)).astype(np.int64),
            "n_shared": np.nan_to_num(np.asarray(r["n_shared"], np.float64)).astype(np.int64)}
