"""Readers of the tables the ``index`` package owns, for the packages above it.

``placemine`` (the CLI, the explorer, ``stats``, ``query``) writes no SQL on library tables:
what it shows of the store's bookkeeping (``runs``, the row counts), of ingest and of the
features comes from here; the photos themselves from :mod:`index.images`.
"""

from __future__ import annotations

import json

from index.store import Store


def _limited(store: Store, sql: str, limit: int | None):
    """The cursor of ``sql`` with at most ``limit`` rows (all when None)."""
    return store.con.execute(sql + " LIMIT ?", [int(limit)]) if limit is not None else store.con.execute(sql)


def _count(store: Store, table: str) -> int:
    return store.count(table) if store.has_table(table) else 0


def count_images(store: Store) -> int:
    """Photos ingested (rows of ``images``; 0 before the first ingest)."""
    return _count(store, "images")


def count_features(store: Store) -> int:
    """Photos the extract stage has processed (rows of ``features``, those with no keypoint
    found included)."""
    return _count(store, "features")


def has_bag_of_words(store: Store) -> bool:
    """Whether a vocabulary is trained and photos are in the inverted file (retrieval can run)."""
    return _count(store, "vocabularies") > 0 and _count(store, "bow_images") > 0


def row_counts(store: Store, tables=None) -> dict[str, int]:
    """``{table: rows}`` of every table of the database but the store's own ``placemine_meta``
    (of those of ``tables`` that exist, when given), sorted by name."""
    want = None if tables is None else set(tables)
    return {t: store.count(t) for t in store.tables()
            if t != "placemine_meta" and (want is None or t in want)}


def read_ingest_errors(store: Store, limit: int | None = None) -> list[dict]:
    """Files ingest refused: ``{"path", "reason"}`` by path (the first ``limit`` only)."""
    if not store.has_table("ingest_errors"):
        return []
    sql = "SELECT path, reason FROM ingest_errors ORDER BY path"
    rows = _limited(store, sql, limit)
    return [{"path": p, "reason": r} for p, r in rows.fetchall()]


def read_feature_errors(store: Store, limit: int | None = None) -> list[dict]:
    """Photos extract could not process: ``{"image_id", "reason"}`` by image id."""
    if not store.has_table("feature_errors"):
        return []
    sql = "SELECT image_id, reason FROM feature_errors ORDER BY image_id"
    rows = _limited(store, sql, limit)
    return [{"image_id": int(i), "reason": r} for i, r in rows.fetchall()]


def read_runs(store: Store, limit: int | None = None, newest_first: bool = True) -> list[dict]:
    """The stage runs recorded in ``runs``.

    Parameters
    ----------
    limit : int, optional
        At most this many (the newest, or the oldest with ``newest_first=False``).
    newest_first : bool

    Returns
    -------
    list of dict
        ``run_id`` int, ``stage`` str, ``status`` ('running', 'ok', 'failed', 'interrupted'),
        ``seconds`` float or None, ``counts`` dict, ``started_at`` datetime.
    """
    sql = ("SELECT run_id, stage, status, seconds, counts_json, started_at FROM runs ORDER BY run_id "
           + ("DESC" if newest_first else "ASC"))
    rows = _limited(store, sql, limit)
    return [{"run_id": r[0], "stage": r[1], "status": r[2], "seconds": r[3],
             "counts": json.loads(r[4]) if r[4] else {}, "started_at": r[5]} for r in rows.fetchall()]
