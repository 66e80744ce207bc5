"""The candidate tables of ``placemine retrieve``: ``candidate_lists``, ``candidate_queries``
and ``candidate_pairs``, written and read here.

The lists are merged per chunk of queries with an upsert (best score, best rank), so a redone
query is harmless; ``candidate_queries`` records the queries done and the state (settings,
vocabulary) they were done in, so an interrupted run resumes (:mod:`index.pairs`).
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from index.retrieval import RetrieveConfig, fuse_scores
from index.store import Store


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


def upsert_pairs(store: Store, table: str, pairs: dict[str, np.ndarray], source: str | None = None) -> None:
    """Merge ``pairs`` into ``table`` (``candidate_lists``, or ``candidate_pairs`` whose rows
    say their ``source``), keeping each pair's best score, rank, tfidf and inliers.

    ``pairs`` holds ``image_id_a``, ``image_id_b`` (``a < b``), ``score``, ``rank`` and
    optionally ``tfidf`` and ``n_inliers`` (0 when absent), each ``(P,)``.
    """
    a, tfidf, n_inliers = pairs["image_id_a"], pairs.get("tfidf"), pairs.get("n_inliers")
    n = len(a)
    cols = {"image_id_a": pa.array(a, pa.int32()), "image_id_b": pa.array(pairs["image_id_b"], pa.int32()),
            "score": pa.array(pairs["score"], pa.float64()), "rank": pa.array(pairs["rank"], pa.int32())}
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
LISTS_VERSION = 3


def resume_queries(store: Store, state: str) -> dict[int, tuple[float, int]]:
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


def images_not_queried(store: Store, cfg=None) -> np.ndarray:
    """Photos with features whose candidate list was never computed (the retrieve stage's
    queries), ascending ``(N,) int64``: none once the stage has run. A photo without features
    has nothing to query with (its extract row says so). ``cfg`` (the stage's config) is
    not needed."""
    if not store.has_table("candidate_queries"):
        return np.zeros(0, np.int64)
    r = store.query_df("SELECT image_id FROM features WHERE n_features > 0 AND image_id NOT IN "
                       "(SELECT image_id FROM candidate_queries) ORDER BY image_id")
    return np.asarray(r["image_id"], np.int64)


def record_queries(store: Store, queries: list[int], state: str, list_min_score=None, list_len=None) -> None:
    """Mark ``queries`` done in ``state`` (with their lists' last score and length)."""
    if not queries:
        return
    cols = {"image_id": pa.array(queries, pa.int32()), "state_hash": pa.array([state] * len(queries), pa.string())}
    if list_min_score is not None:
        cols["list_min_score"] = pa.array(list_min_score, pa.float64())
        cols["list_len"] = pa.array(list_len, pa.int32())
        cols["in_graph"] = pa.array([False] * len(queries))
    store.insert_arrow("candidate_queries", pa.table(cols))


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
        # the score as the v8 migration rewrites it (the 'logistic' fusion of the cosine and inliers)
        ret = np.asarray(r["source"]) == "retrieval"
        score = np.asarray(r["score"], np.float64).copy()
        score[ret] = fuse_scores(np.asarray(r["tfidf"], np.float64)[ret], np.asarray(r["n_inliers"])[ret],
                                 RetrieveConfig(), fusion="logistic")
        r["score"] = score
    return {"image_id_a": np.asarray(r["image_id_a"], np.int64),
            "image_id_b": np.asarray(r["image_id_b"], np.int64),
            "score": np.asarray(r["score"], np.float64), "rank": np.asarray(r["rank"], np.int32),
            "tfidf": np.nan_to_num(np.asarray(r["tfidf"], np.float64)),
            "n_inliers": np.nan_to_num(np.asarray(r["n_inliers"], np.float64)).astype(np.int64),
            "n_shared": np.nan_to_num(np.asarray(r["n_shared"], np.float64)).astype(np.int64)}
