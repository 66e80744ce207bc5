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
from index.feature_source import store_feature_source
from index.hamming import missing_signatures
from index.pair_select import PairRule, budget_mask, reverse_entries, select_pairs, symmetrize
from index.pair_store import (
    LISTS_VERSION,
    read_candidate_lists,
    record_queries,
    resume_queries,
    upsert_pairs,
)
from index.retrieval import RetrieveConfig, Retriever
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
        default fusion, the probability that the two photos show one place -- is below this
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
        with a probability fusion (verified, logistic) does a score make a pair likely; with another fusion only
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


# A pair more likely than not to show one place (a probability fusion) connects its photos like
# a spatially verified one (see PairsConfig.connected_pairs_per_image).
LIKELY_PROBABILITY = 0.5


def _scores_are_probabilities(cfg: PairsConfig) -> bool:
    """Whether the lists' scores are probabilities (the verified or logistic fusion of the Hamming-embedding
    re-rank): a floor or a "likely" on another scale would mean nothing."""
    return cfg.retrieval.fusion in ("verified", "verified_only", "logistic") and cfg.retrieval.hamming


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
    rule = PairRule(cfg.budget_pairs_per_image, min(cfg.min_pairs_per_image, int(cfg.budget_pairs_per_image)),
                    cfg.retrieval.min_spatial_inliers, cfg.expand, cfg.neighbours_per_query + 1,
                    min_score=_probability_floor(cfg), connected_pairs=cfg.connected_pairs_per_image,
                    likely_score=LIKELY_PROBABILITY if _scores_are_probabilities(cfg) else None)
    return select_pairs(lists, n_images, rule, min_for=min_for, connected_before=before)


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


# the retrieval settings the lists do not use (list_retrieval)
_NOT_LIST_SETTINGS = ("k", "query_expansion", "qe_top", "qe_candidates")


def list_retrieval(cfg: PairsConfig) -> RetrieveConfig:
    """How each photo's list is retrieved: ``cfg.retrieval`` without query expansion.

    The lists need a symmetric pair score (a photo added later enters an earlier list by its
    own query's score, :func:`index.pair_select.reverse_entries`, so a resumed run gives the
    graph of a fresh one); a hit verified through another is not. The graph's own 2-hop
    expansion (``PairsConfig.expand``: A~B and B~C verified -> A~C) is its query expansion.
    """
    return dataclasses.replace(cfg.retrieval, query_expansion=False)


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
    for name in _NOT_LIST_SETTINGS:  # k: a single query's count (the lists have their own length)
        settings["retrieval"].pop(name)
    for name in ("min_pair_probability", "connected_pairs_per_image"):
        if settings.get(name) is None:
            settings.pop(name, None)  # off: the state of databases from before it
    vocab = store.con.execute("SELECT n_words, n_train, n_iter, seed, inertia, run_id, created_at "
                              "FROM vocabularies").fetchall()
    # lists scored without the Hamming embedding (a vocabulary from before it) are redone with it
    he = store.count("he_thresholds") > 0
    return config_hash({"settings": settings, "vocab": vocab, "version": LISTS_VERSION, "he": he})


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

        from index.feature_source import FeatureArena

        _WORKER_RETRIEVER.clear()
        with open(os.path.join(folder, "inverted_file.pickle"), "rb") as f:
            ivf = pickle.load(f)
        retr = _WORKER_RETRIEVER[folder] = Retriever(ivf, FeatureArena(folder), rcfg)
    return [(int(i), *_query_one(retr, int(i), n_hits)) for i in ids]


def _share_with_workers(store: Store, ivf, all_ids: np.ndarray, folder: str) -> None:
    """Write what the workers' :func:`_query_batch` reads: a :class:`index.feature_source.FeatureArena`
    of the photos and the inverted file, in ``folder``."""
    import pickle

    from index.feature_source import FeatureArena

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
    done = resume_queries(store, state)
    all_ids = np.asarray(store.query_df("SELECT image_id FROM bow_images ORDER BY image_id")["image_id"], np.int64)
    ids = [int(i) for i in all_ids if int(i) not in done]
    counts = {"queries": 0, "queries_skipped": len(done), "pairs": 0, "verified_lists": 0, "lists_entered": 0}
    if not ids:  # nothing new: the graph selected with the last chunk stands
        counts["pairs"] = store.count("candidate_pairs")
        return counts
    ivf = read_inverted_file(store, cfg.bow.tf_mode)
    retr = Retriever(ivf, store_feature_source(store), list_retrieval(cfg))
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
        upsert_pairs(store, "candidate_lists", {"image_id_a": a, "image_id_b": b, "score": sc, "rank": rk,
                                                 "tfidf": tf, "n_inliers": ni})
        record_queries(store, part, state, rows["min_score"], rows["len"])
        got["queries"] = len(part)
        if counts["queries"] + len(part) == len(ids):  # the last queries: select the graph
            got.update(_final_graph(store, cfg, len(all_ids), retr))
        counts["queries"] += len(part)
        return got

    folder = tempfile.mkdtemp(prefix="placemine-retrieve-") if parallel else None
    rcfg = retr.cfg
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
    done = resume_queries(store, state)
    todo = np.array([i for i in ids if int(i) not in done], np.int64)
    have_ivf = len(todo) > 0 and store.count("bow_images") > 0
    ivf = read_inverted_file(store, cfg.bow.tf_mode) if have_ivf else None
    retr = Retriever(ivf, store_feature_source(store), list_retrieval(cfg)) if have_ivf else None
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
            upsert_pairs(store, "candidate_pairs", {"image_id_a": a, "image_id_b": b, "score": sc, "rank": rk,
                                                     "tfidf": sc}, source="exhaustive")
            record_queries(store, [int(i) for i in part], state)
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


