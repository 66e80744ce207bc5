"""Readers of the ``images`` and ``image_paths`` tables (written by :mod:`index.ingest`).

Every other package reads photos through these functions, never through its own SQL, so the
table layout can change in one place. Image ids go to DuckDB as a list parameter, never
joined into an ``IN (...)`` string.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence

import numpy as np

from index.store import Store, StoreError

# Every column of ``images`` (index/schema.py), in table order.
IMAGE_COLUMNS = ("image_id", "path", "root", "content_hash", "bytes", "format", "width", "height",
                 "orientation", "lat_deg", "lon_deg", "alt_m", "gps_source", "taken_at", "focal_mm",
                 "focal_35mm", "focal_px", "make", "model", "ingested_at", "artist", "camera_serial")
_FLOAT = {"lat_deg", "lon_deg", "alt_m", "focal_mm", "focal_35mm", "focal_px"}
_INT = {"image_id": np.int64, "bytes": np.int64, "width": np.int32, "height": np.int32}


def _ids_param(image_ids: Iterable[int]) -> list[int]:
    return [int(i) for i in image_ids]


def read_images(store: Store, image_ids: Iterable[int] | None = None,
                columns: Sequence[str] | None = None, with_gps_only: bool = False
                ) -> dict[str, np.ndarray]:
    """Columns of ``images`` as numpy arrays, ordered by ``image_id``.

    Parameters
    ----------
    image_ids : iterable of int, optional
        Only these images (ids not in the table are absent from the result); all by default.
    columns : sequence of str, optional
        Names from :data:`IMAGE_COLUMNS` (``image_id`` is always included); all by default.
    with_gps_only : bool
        Only photos with both ``lat_deg`` and ``lon_deg``.

    Returns
    -------
    dict
        ``image_id`` (N,) int64; ``width``, ``height`` (N,) int32; ``bytes`` (N,) int64;
        ``lat_deg``, ``lon_deg``, ``alt_m``, ``focal_mm``, ``focal_35mm``, ``focal_px`` (N,)
        float64, NaN where NULL; ``orientation`` (N,) int16, 0 where NULL; text columns (N,)
        object, None where NULL; ``taken_at``, ``ingested_at`` (N,) datetime64, NaT where NULL.
    """
    cols = list(IMAGE_COLUMNS) if columns is None else ["image_id"] + [c for c in columns if c != "image_id"]
    bad = [c for c in cols if c not in IMAGE_COLUMNS]
    if bad:
        raise ValueError(f"images has no column(s) {', '.join(bad)}; columns: {', '.join(IMAGE_COLUMNS)}")
    where, params = [], []
    if image_ids is not None:
        where.append("image_id IN (SELECT unnest(?::INTEGER[]))")
        params.append(_ids_param(image_ids))
    if with_gps_only:
        where.append("lat_deg IS NOT NULL AND lon_deg IS NOT NULL")
    sql = f"SELECT {', '.join(cols)} FROM images"
    if where:
        sql += " WHERE " + " AND ".join(where)
    rows = store.con.execute(sql + " ORDER BY image_id", params).fetchnumpy()
    return {c: _column(c, rows[c]) for c in cols}


def _column(c: str, v: np.ndarray) -> np.ndarray:
    """One fetched column of ``images`` with its NULLs filled (NaN, 0, NaT or None)."""
    # a column with NULLs comes back masked; one without, plain (and numpy.ma, which a query
    # would load for nothing, stays unloaded: 20-90 ms)
    mask = np.ma.getmaskarray(v) if hasattr(v, "mask") else None
    data = np.asarray(v.data if mask is not None else v)
    if c in _FLOAT:
        a, fill = data.astype(np.float64), np.nan
    elif c in _INT or c == "orientation":
        a, fill = np.asarray(data, _INT.get(c, np.int16)), 0
    elif c in ("taken_at", "ingested_at"):
        a, fill = data.astype("datetime64[us]"), np.datetime64("NaT")
    else:
        a, fill = np.asarray(data, dtype=object), None
    if mask is not None:
        a[mask] = fill
    return a


def image_file(root: str, path: str) -> str:
    """The absolute file of an image row."""
    return os.path.join(root, path)


def read_image_paths(store: Store, image_ids: Iterable[int] | None = None) -> dict[int, str]:
    """``{image_id: path}`` (the first path seen, relative to its root) of the given images."""
    r = read_images(store, image_ids, ("path",))
    return dict(zip(r["image_id"].tolist(), r["path"].tolist(), strict=True))


def read_image_files(store: Store, image_ids: Iterable[int] | None = None) -> dict[int, str]:
    """``{image_id: absolute file}`` of the given images (all when None), by image_id."""
    r = read_images(store, image_ids, ("root", "path"))
    return {int(i): image_file(root, p) for i, root, p in zip(r["image_id"], r["root"], r["path"], strict=True)}


def image_ids_by_path(store: Store) -> dict[str, int]:
    """``{path: image_id}`` over every path a photo was seen at (``image_paths`` included).

    A path seen under two roots names the image of its first row (by image_id).
    """
    rows = store.con.execute(
        "SELECT path, image_id FROM (SELECT path, image_id FROM images UNION "
        "SELECT path, image_id FROM image_paths) ORDER BY image_id, path").fetchall()
    out: dict[str, int] = {}
    for p, iid in rows:
        out.setdefault(p, int(iid))
    return out


def image_ids_with_hash(store: Store, content_hash: str) -> list[int]:
    """Images whose file bytes hash to ``content_hash`` (blake2b-160 hex; at most one)."""
    return [int(r[0]) for r in store.con.execute(
        "SELECT image_id FROM images WHERE content_hash = ?", [str(content_hash)]).fetchall()]


def image_counts(store: Store) -> dict[str, int]:
    """``images``, ``with_gps``, ``with_focal``, ``with_time`` and ``paths`` (every path seen)."""
    if not store.has_table("images"):
        raise StoreError("the database has no images table (run `placemine ingest PHOTOS`)")
    n, gps, focal, taken = store.con.execute(
        "SELECT count(*), count(lat_deg), count(focal_px), count(taken_at) FROM images").fetchall()[0]
    paths = store.count("image_paths")
    return {"images": int(n), "with_gps": int(gps), "with_focal": int(focal), "with_time": int(taken),
            "paths": int(paths)}


def read_image_tags(store: Store, image_ids: Iterable[int] | None = None) -> dict[str, np.ndarray]:
    """The ``image_tags`` table (written by ``ingest --tags-csv``) as columns.

    Returns
    -------
    dict
        ``image_id`` (T,) int64 and ``tag`` (T,) object, ordered by image_id then tag; empty
        when the table is absent (a database read-only from before index schema v5).
    """
    empty = {"image_id": np.zeros(0, np.int64), "tag": np.zeros(0, object)}
    if not store.has_table("image_tags"):
        return empty
    sql, params = "SELECT image_id, tag FROM image_tags", []
    if image_ids is not None:
        sql += " WHERE image_id IN (SELECT unnest(?::INTEGER[]))"
        params.append(_ids_param(image_ids))
    rows = store.con.execute(sql + " ORDER BY image_id, tag", params).fetchnumpy()
    return {"image_id": np.asarray(rows["image_id"], np.int64), "tag": np.asarray(rows["tag"], object)}


def ambiguous_paths(store: Store) -> set[str]:
    """Relative paths that more than one ingested root holds (two folders with ``0000.jpg``):
    a path alone does not name a photo there, its root must be shown too."""
    return {r[0] for r in store.con.execute(
        "SELECT path FROM image_paths GROUP BY path HAVING count(DISTINCT root) > 1").fetchall()}
