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
  retrieval score. The budget, not the list length, is what the matching cost depends on:
  COLMAP/hloc users know it as "pairs per image" of ``pairs_from_retrieval``, spent here
  where verification is most likely. On the benchmarks (``bench/retrieval_pruning.py``)
  it keeps 0.94 (synthetic, 310 photos) and 0.99 (226 real photos) of the exhaustively
  verified pairs at 20 pairs per image, against 0.76 / 0.87 for the plain top-20 union.
* ``selection='topk'``: the union of every image's top-k list (``score`` the best of the
  two directions, ``rank`` the best rank), optionally cut to ``max_pairs_per_image``.

``mode='exhaustive'`` writes every pair instead (scored by tf-idf cosine when a vocabulary
exists), as the reference and for small collections.

What the columns mean: for a retrieved pair (``source='retrieval'``) ``score`` is the
retrieval score of the better direction (tf-idf cosine, plus the spatial inliers when the
pair was spatially verified, so ``score >= min_spatial_inliers`` means verified) and ``rank`` the
best rank of either image in the other's list. For an expansion pair (``source='expansion'``,
in neither list) ``score`` is the number of spatially verified neighbours the two images
share and ``rank`` is ``list_k + 1`` (beyond every list).

The lists are written per chunk of queries with an upsert, so memory is bounded by the
chunk during the queries (the final selection reads the collection's candidate pairs, about
``list_k`` per image). The chunk's queries go into ``candidate_queries`` in the same
transaction, tagged with a hash of everything their lists depend on (settings, vocabulary,
inverted-file state): an interrupted run resumes with the queries not yet done, and the
upsert (best score, best rank) makes a redone query harmless. The selection runs in the
transaction of the last chunk, so a graph is either still being queried or final. A
different state starts over.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from index.bow import BowConfig, read_inverted_file, run_bow
from index.config import setting
from index.retrieval import RetrieveConfig, Retriever, store_feature_source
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


def symmetrize(a: np.ndarray, b: np.ndarray, score: np.ndarray, rank: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Merge directed neighbour lists into undirected pairs.

    Parameters
    ----------
    a, b : (M,) int
        Query image and retrieved image.
    score : (M,) float
    rank : (M,) int
        1-based rank of ``b`` in ``a``'s list.

    Returns
    -------
    image_id_a, image_id_b : (P,) int64 with ``a < b`` (self pairs dropped)
    score : (P,) float64, the best of both directions
    rank : (P,) int32, the best of both directions
    """
    a = np.asarray(a, np.int64)
    b = np.asarray(b, np.int64)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    keep = lo != hi
    lo, hi = lo[keep], hi[keep]
    score, rank = np.asarray(score, np.float64)[keep], np.asarray(rank, np.int64)[keep]
    if len(lo) == 0:
        z = np.zeros(0, np.int64)
        return z, z, np.zeros(0), np.zeros(0, np.int32)
    key = np.stack([lo, hi], axis=1)
    uk, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.ravel()
    best_score = np.full(len(uk), -np.inf)
    np.maximum.at(best_score, inv, score)
    best_rank = np.full(len(uk), np.iinfo(np.int64).max)
    np.minimum.at(best_rank, inv, rank)
    return uk[:, 0], uk[:, 1], best_score, best_rank.astype(np.int32)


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
                 expand: bool = True, expansion_rank: int = 0) -> dict[str, np.ndarray]:
    """Choose the match graph under a budget of pairs per image (the pure core of ``budget``).

    At most ``floor(pairs_per_image * n_images)`` pairs are kept:

    1. each image's ``min_pairs_per_image`` best pairs by (rank, score), so that no image
       is starved (an image keeps all of its pairs when it has fewer);
    2. the rest in tiers, best first: pairs spatially verified (``score >= min_spatial_inliers``)
       by score; pairs whose images share spatially verified neighbours (2-hop, when
       ``expand``), by the number shared, then score -- including such pairs that no list
       holds (expansion pairs); the other pairs by score. Ties go to the smaller ids.

    Parameters
    ----------
    a, b : (P,) int
        Symmetrised retrieved pairs (image ids, ``a < b``), see :func:`symmetrize`.
    score : (P,) float
        Retrieval score: cosine, plus inliers when spatially verified.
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

    Returns
    -------
    dict of (S,) arrays sorted by ``(image_id_a, image_id_b)``: ``image_id_a``,
    ``image_id_b`` (int64), ``score`` (float64; for expansion pairs the number of shared
    verified neighbours), ``rank`` (int32), ``expansion`` (bool), ``tier`` (int8: 0 minimum,
    1 verified, 2 shared neighbours, 3 other).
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
    verified = score >= min_spatial_inliers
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
    keep = np.zeros(len(ca), bool)
    if min_pairs_per_image > 0 and n_direct:
        # each image's pairs by (rank, -score, partner); the first few of every image stay
        img = np.r_[da, db]
        pid = np.r_[np.arange(n_direct), np.arange(n_direct)]
        o = np.lexsort((np.r_[db, da], -score[pid], rank[pid], img))
        img_o = img[o]
        within = np.arange(len(o)) - np.searchsorted(img_o, img_o, side="left")
        keep[pid[o[within < min_pairs_per_image]]] = True
        tier[keep] = 0
    room = int(np.floor(pairs_per_image * n_images)) - int(keep.sum())
    strength = np.where(tier == 2, c_shared.astype(np.float64), c_score)
    o = np.lexsort((cb, ca, -c_score, -strength, tier))
    o = o[~keep[o]]
    keep[o[:max(room, 0)]] = True
    out_a, out_b = ids[ca[keep]], ids[cb[keep]]
    o = np.lexsort((out_b, out_a))
    return {"image_id_a": out_a[o], "image_id_b": out_b[o],
            "score": np.where(expansion, c_shared, c_score)[keep][o].astype(np.float64),
            "rank": c_rank[keep][o].astype(np.int32), "expansion": expansion[keep][o],
            "tier": tier[keep][o]}


def _final_graph(store: Store, cfg: PairsConfig, n_images: int) -> dict:
    """Turn the merged lists in ``candidate_pairs`` into the final graph (inside a transaction)."""
    p = read_candidate_pairs(store)
    n_listed = len(p["image_id_a"])
    if cfg.selection == "topk":
        keep = budget_mask(p["score"], p["rank"], n_images, cfg.max_pairs_per_image)
        sel = {k: v[keep] for k, v in p.items()}
        sel["expansion"] = np.zeros(int(keep.sum()), bool)
    else:
        sel = select_pairs(p["image_id_a"], p["image_id_b"], p["score"], p["rank"], n_images,
                           cfg.budget_pairs_per_image, min(cfg.min_pairs_per_image, int(cfg.budget_pairs_per_image)),
                           cfg.retrieval.min_spatial_inliers, cfg.expand, cfg.neighbours_per_query + 1)
    store.con.execute("DELETE FROM candidate_pairs").fetchall()
    store.insert_arrow("candidate_pairs", pa.table({
        "image_id_a": pa.array(sel["image_id_a"], pa.int32()), "image_id_b": pa.array(sel["image_id_b"], pa.int32()),
        "score": pa.array(sel["score"], pa.float64()), "rank": pa.array(sel["rank"], pa.int32()),
        "source": pa.array(np.where(sel["expansion"], "expansion", "retrieval").tolist(), pa.string())}))
    counts = {"pairs_listed": n_listed, "pairs_over_budget": n_listed - int((~sel["expansion"]).sum()),
              "pairs_expansion": int(sel["expansion"].sum())}
    if "tier" in sel:
        counts.update({f"pairs_{name}": int((sel["tier"] == t).sum())
                       for t, name in enumerate(("minimum", "verified", "shared_neighbours", "other"))})
    return counts


def _upsert_pairs(store: Store, a, b, score, rank, source: str) -> None:
    tbl = pa.table({"image_id_a": pa.array(a, pa.int32()), "image_id_b": pa.array(b, pa.int32()),
                    "score": pa.array(score, pa.float64()), "rank": pa.array(rank, pa.int32()),
                    "source": pa.array([source] * len(a), pa.string())})
    if tbl.num_rows == 0:
        return
    name = "_pairs_chunk"
    store.con.register(name, tbl)
    try:
        store.con.execute(f"""
            INSERT INTO candidate_pairs SELECT image_id_a, image_id_b, score, rank, source FROM {name}
            ON CONFLICT (image_id_a, image_id_b) DO UPDATE SET
                score = greatest(candidate_pairs.score, excluded.score),
                rank = least(candidate_pairs.rank, excluded.rank)""").fetchall()
    finally:
        store.con.unregister(name)


def pairs_state_hash(store: Store, cfg: PairsConfig) -> str:
    """A hash of what the candidate lists depend on: settings, vocabulary, inverted file.

    The inverted-file part is the images with a bag of words and their norms (which change
    with the idf whenever images are added).
    """
    def state(d: dict) -> dict:
        return {k: state(v) if isinstance(v, dict) else v for k, v in d.items() if k not in _NOT_STATE}

    settings = state(dataclasses.asdict(cfg))
    settings["retrieval"].pop("k")  # a single query's result count; the lists have their own length
    vocab = store.con.execute("SELECT n_words, n_train, n_iter, seed, inertia, run_id, created_at "
                              "FROM vocabularies").fetchall()
    bow = store.con.execute("SELECT count(*), coalesce(sum(image_id), 0), coalesce(round(sum(norm), 3), 0) "
                            "FROM bow_images").fetchall()
    feats = store.con.execute("SELECT count(*), coalesce(sum(image_id), 0), coalesce(sum(n_features), 0) "
                              "FROM features").fetchall()
    return config_hash({"settings": settings, "vocab": vocab, "bow": bow, "features": feats})


def _resume_queries(store: Store, state: str) -> set[int]:
    """Queries already done in this state; clears the graph when it was built in another."""
    other = store.con.execute("SELECT count(*) FROM candidate_queries WHERE state_hash <> ?",
                              [state]).fetchall()[0][0]
    n_done = store.count("candidate_queries")
    if other or (n_done == 0 and store.count("candidate_pairs")):
        with store.transaction():
            store.con.execute("DELETE FROM candidate_pairs").fetchall()
            store.con.execute("DELETE FROM candidate_queries").fetchall()
        return set()
    return {int(i) for i in store.query_df("SELECT image_id FROM candidate_queries")["image_id"]}


def _commit_queries(store: Store, a, b, score, rank, source: str, queries: list[int], state: str,
                    final=None) -> dict:
    """One chunk in one transaction: its pairs, its queries done, and (``final``) the selection."""
    with store.transaction():
        _upsert_pairs(store, a, b, score, rank, source)
        if queries:
            store.insert_arrow("candidate_queries", pa.table({
                "image_id": pa.array(queries, pa.int32()),
                "state_hash": pa.array([state] * len(queries), pa.string())}))
        return final() if final is not None else {}


def _retrieval_pairs(store: Store, cfg: PairsConfig, progress: bool,
                     max_chunks: int | None = None) -> dict:
    ivf = read_inverted_file(store, cfg.bow.tf_mode)
    retr = Retriever(ivf, store_feature_source(store), cfg.retrieval)
    state = pairs_state_hash(store, cfg)
    done = _resume_queries(store, state)
    ids = np.array([i for i in ivf.image_ids_ if int(i) not in done], np.int64)
    n_images = len(ivf.image_ids_)
    n_list = cfg.neighbours_per_query
    counts = {"queries": 0, "queries_skipped": len(done), "pairs": 0, "verified_lists": 0}
    bar = None
    if progress and len(ids):
        from tqdm import tqdm

        bar = tqdm(total=len(ids), desc="retrieve", unit="img", leave=False)
    t_query = 0.0
    starts = list(range(0, len(ids), cfg.chunk_images))
    for n_chunk, s in enumerate(starts):
        if max_chunks is not None and n_chunk >= max_chunks:
            break
        part = [int(i) for i in ids[s:s + cfg.chunk_images]]
        retr.prefetch(part)
        qa, qb, qs, qr = [], [], [], []
        for i in part:
            kp, words = retr._get([i]).get(i, (np.zeros((0, 4), np.float32), np.zeros(0, np.int32)))
            t0 = time.perf_counter()
            hits = retr.query(kp, words, k=n_list, exclude_image_id=i)
            t_query += time.perf_counter() - t0
            counts["verified_lists"] += int(any(h.n_inliers >= cfg.retrieval.min_spatial_inliers for h in hits))
            for r, h in enumerate(hits, start=1):
                qa.append(i)
                qb.append(h.image_id)
                qs.append(h.score)
                qr.append(r)
            if bar is not None:
                bar.update(1)
        a, b, sc, rk = symmetrize(np.array(qa), np.array(qb), np.array(qs), np.array(qr))
        last = n_chunk == len(starts) - 1
        counts.update(_commit_queries(store, a, b, sc, rk, "retrieval", part, state,
                                      (lambda: _final_graph(store, cfg, n_images)) if last else None))
        counts["queries"] += len(part)
    if bar is not None:
        bar.close()
    counts["pairs"] = store.count("candidate_pairs")
    counts["query_ms_mean"] = round(1000 * t_query / max(1, counts["queries"]), 3)
    counts["index_bytes"] = ivf.nbytes
    return counts


def _exhaustive_pairs(store: Store, cfg: PairsConfig, max_chunks: int | None = None) -> dict:
    ids = np.asarray(store.query_df("SELECT image_id FROM features ORDER BY image_id")["image_id"], np.int64)
    have_ivf = store.count("bow_images") > 0
    ivf = read_inverted_file(store, cfg.bow.tf_mode) if have_ivf else None
    retr = Retriever(ivf, store_feature_source(store), cfg.retrieval) if have_ivf else None
    state = pairs_state_hash(store, cfg)
    done = _resume_queries(store, state)
    todo = np.array([i for i in ids if int(i) not in done], np.int64)
    n = len(ids)
    for n_chunk, s in enumerate(range(0, len(todo), cfg.chunk_images)):
        if max_chunks is not None and n_chunk >= max_chunks:
            break
        part = todo[s:s + cfg.chunk_images]
        qa, qb, qs, qr = [], [], [], []
        for i in part:
            others = ids[ids > i]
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
            qs.append(sc[ids > i])
            # rank of each other image in i's ordering by score
            order = np.argsort(-sc, kind="stable")
            rk = np.empty(n, np.int64)
            rk[order] = np.arange(1, n + 1)
            qr.append(rk[ids > i])
        cat = [np.concatenate(x) if x else np.zeros(0) for x in (qa, qb, qs, qr)]
        _commit_queries(store, *cat, "exhaustive", [int(i) for i in part], state)
    return {"queries": len(todo), "queries_skipped": len(done), "pairs": store.count("candidate_pairs")}


def run_retrieve(store: Store, cfg: PairsConfig = PairsConfig(), progress: bool = True,
                 max_chunks: int | None = None) -> dict:
    """Bag of words + inverted file + each image's neighbours -> ``candidate_pairs``.

    In ``retrieval`` mode a vocabulary must exist (`placemine vocab`); the graph is the
    budgeted selection (``cfg.selection='budget'``: ``floor(k * n_images)`` pairs, see
    :func:`select_pairs`) or the union of the top-k lists (``'topk'``). In ``exhaustive`` mode
    the bag-of-words step runs when a vocabulary exists (to score pairs) and is skipped
    otherwise (scores 0). Resumable: queries already merged with the same settings and index
    state are skipped (``max_chunks`` stops after that many chunks of queries, for tests).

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
            vocab = read_vocabulary(store)
            counts.update({f"bow_{k}": v for k, v in run_bow(
                store, vocab, cfg.bow, progress).items()})
        elif cfg.mode == "retrieval":
            raise LookupError("no vocabulary in the database (run `placemine vocab` first)")
        if cfg.mode == "retrieval":
            counts.update(_retrieval_pairs(store, cfg, progress, max_chunks))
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
    ``score`` (P,) float64, ``rank`` (P,) int32, sorted by ``(image_id_a, image_id_b)``.
    """
    r = store.query_df("SELECT image_id_a, image_id_b, score, rank FROM candidate_pairs "
                       "ORDER BY image_id_a, image_id_b")
    return {"image_id_a": np.asarray(r["image_id_a"], np.int64),
            "image_id_b": np.asarray(r["image_id_b"], np.int64),
            "score": np.asarray(r["score"], np.float64), "rank": np.asarray(r["rank"], np.int32)}
