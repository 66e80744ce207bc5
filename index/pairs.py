"""The pruned match graph (`placemine retrieve`): each image's top-k neighbours as candidate pairs.

:func:`run_retrieve` assigns words (``feature_words``, ``postings``), computes ``idf`` and
norms, queries every image against the inverted file with spatial re-ranking, and writes
``candidate_pairs``: the union of every image's top-k list, symmetrised (``a < b``), ``score``
the best of the two directions, ``rank`` the best rank of either image in the other's list.
``mode='exhaustive'`` writes every pair instead (scored by tf-idf cosine when a vocabulary
exists), as the reference and for small collections.

Candidate pairs are written per chunk of queries with an upsert, so memory is bounded by the
chunk, not by the collection. The chunk's queries go into ``candidate_queries`` in the same
transaction, tagged with a hash of everything their lists depend on (settings, vocabulary,
inverted-file state): an interrupted run resumes with the queries not yet done, and the
upsert (best score, best rank) makes a redone query harmless. A different state starts over.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pyarrow as pa

from index.bow import read_inverted_file, run_bow
from index.retrieval import RetrieveConfig, Retriever, store_feature_source
from index.store import Store, config_hash

# settings that change only how the work is chunked or cached, not the lists
_NOT_STATE = {"chunk_images", "cache_images"}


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


def _apply_budget(store: Store, cfg: RetrieveConfig, n_images: int) -> int:
    """Trim ``candidate_pairs`` to the budget (one transaction; a rerun trims nothing more)."""
    if cfg.max_pairs_per_image is None:
        return 0
    p = read_candidate_pairs(store)
    keep = budget_mask(p["score"], p["rank"], n_images, cfg.max_pairs_per_image)
    if keep.all():
        return 0
    tbl = pa.table({"image_id_a": pa.array(p["image_id_a"][~keep], pa.int32()),
                    "image_id_b": pa.array(p["image_id_b"][~keep], pa.int32())})
    store.con.register("_pairs_drop", tbl)
    try:
        with store.transaction():
            store.con.execute("DELETE FROM candidate_pairs c USING _pairs_drop d "
                              "WHERE c.image_id_a = d.image_id_a AND c.image_id_b = d.image_id_b").fetchall()
    finally:
        store.con.unregister("_pairs_drop")
    return int((~keep).sum())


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


def pairs_state_hash(store: Store, cfg: RetrieveConfig) -> str:
    """A hash of what the candidate lists depend on: settings, vocabulary, inverted file.

    The inverted-file part is the images with a bag of words and their norms (which change
    with the idf whenever images are added).
    """
    settings = {k: v for k, v in dataclasses.asdict(cfg).items() if k not in _NOT_STATE}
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


def _commit_queries(store: Store, a, b, score, rank, source: str, queries: list[int], state: str) -> None:
    with store.transaction():
        _upsert_pairs(store, a, b, score, rank, source)
        if queries:
            store.insert_arrow("candidate_queries", pa.table({
                "image_id": pa.array(queries, pa.int32()),
                "state_hash": pa.array([state] * len(queries), pa.string())}))


def _retrieval_pairs(store: Store, cfg: RetrieveConfig, progress: bool,
                     max_chunks: int | None = None) -> dict:
    ivf = read_inverted_file(store, cfg.tf_mode)
    retr = Retriever(ivf, store_feature_source(store), cfg)
    state = pairs_state_hash(store, cfg)
    done = _resume_queries(store, state)
    ids = np.array([i for i in ivf.image_ids_ if int(i) not in done], np.int64)
    counts = {"queries": 0, "queries_skipped": len(done), "pairs": 0, "verified_lists": 0}
    bar = None
    if progress and len(ids):
        from tqdm import tqdm

        bar = tqdm(total=len(ids), desc="retrieve", unit="img", leave=False)
    t_query = 0.0
    for n_chunk, s in enumerate(range(0, len(ids), cfg.chunk_images)):
        if max_chunks is not None and n_chunk >= max_chunks:
            break
        part = [int(i) for i in ids[s:s + cfg.chunk_images]]
        retr.prefetch(part)
        qa, qb, qs, qr = [], [], [], []
        for i in part:
            kp, words = retr._get([i]).get(i, (np.zeros((0, 4), np.float32), np.zeros(0, np.int32)))
            t0 = time.perf_counter()
            hits = retr.query(kp, words, k=cfg.k, exclude_image_id=i)
            t_query += time.perf_counter() - t0
            counts["verified_lists"] += int(any(h.n_inliers >= cfg.min_inliers for h in hits))
            for r, h in enumerate(hits, start=1):
                qa.append(i)
                qb.append(h.image_id)
                qs.append(h.score)
                qr.append(r)
            if bar is not None:
                bar.update(1)
        a, b, sc, rk = symmetrize(np.array(qa), np.array(qb), np.array(qs), np.array(qr))
        _commit_queries(store, a, b, sc, rk, "retrieval", part, state)
        counts["queries"] += len(part)
    if bar is not None:
        bar.close()
    counts["pairs_over_budget"] = _apply_budget(store, cfg, len(ivf.image_ids_))
    counts["pairs"] = store.count("candidate_pairs")
    counts["query_ms_mean"] = round(1000 * t_query / max(1, counts["queries"]), 3)
    counts["index_bytes"] = ivf.nbytes
    return counts


def _exhaustive_pairs(store: Store, cfg: RetrieveConfig, max_chunks: int | None = None) -> dict:
    ids = np.asarray(store.query_df("SELECT image_id FROM features ORDER BY image_id")["image_id"], np.int64)
    have_ivf = store.count("bow_images") > 0
    ivf = read_inverted_file(store, cfg.tf_mode) if have_ivf else None
    retr = Retriever(ivf, store_feature_source(store), cfg) if have_ivf else None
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


def run_retrieve(store: Store, cfg: RetrieveConfig = RetrieveConfig(), progress: bool = True,
                 max_chunks: int | None = None) -> dict:
    """Bag of words + inverted file + top-k per image -> ``candidate_pairs``.

    In ``retrieval`` mode a vocabulary must exist (`placemine vocab`). In ``exhaustive`` mode
    the bag-of-words step runs when a vocabulary exists (to score pairs) and is skipped
    otherwise (scores 0). Resumable: queries already merged with the same settings and index
    state are skipped (``max_chunks`` stops after that many chunks of queries, for tests).

    Returns
    -------
    dict
        Counts: images assigned, postings, stop words, queries, pairs, mean query ms, seconds.
    """
    from index.vocab import has_vocabulary, read_vocabulary

    run = store.start_run("retrieve", cfg)
    t0 = time.perf_counter()
    counts: dict = {"mode": cfg.mode}
    try:
        if has_vocabulary(store):
            vocab = read_vocabulary(store)
            counts.update({f"bow_{k}": v for k, v in run_bow(
                store, vocab, cfg.tf_mode, cfg.max_df_fraction, cfg.min_df_images,
                cfg.chunk_images, progress).items()})
        elif cfg.mode == "retrieval":
            raise LookupError("no vocabulary in the database (run `placemine vocab` first)")
        if cfg.mode == "retrieval":
            counts.update(_retrieval_pairs(store, cfg, progress, max_chunks))
        else:
            counts.update(_exhaustive_pairs(store, cfg, max_chunks))
        n = max(1, store.count("features"))
        counts["pairs_per_image"] = round(counts["pairs"] / n, 3)
    except BaseException:
        store.finish_run(run, status="failed", **counts)
        raise
    counts["seconds"] = round(time.perf_counter() - t0, 3)
    store.finish_run(run, **counts)
    return counts


run_pairs = run_retrieve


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
