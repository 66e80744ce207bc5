"""Readers of the tables the ``summarize`` package owns, for the packages above it.

The explorer, ``placemine summarize`` and the summary page read the summaries here, never
through their own SQL. Every reader refuses a database with a newer summarize schema
(:func:`summarize.schema.ready`) and returns an empty result where summarize has not run.
"""

from __future__ import annotations

import numpy as np

from index.store import Store, where_id
from summarize.schema import ready


def has_summaries(store: Store) -> bool:
    """Whether ``placemine summarize`` has stored canonical views."""
    return ready(store) and store.count("canonical_views") > 0


def read_canonical_views(store: Store) -> dict[str, np.ndarray]:
    """Every place's canonical views, by place then rank.

    Returns
    -------
    dict
        ``component_id``, ``rank`` (1 = largest view cluster), ``image_id``, ``cluster_size``
        (V,) int64, ``gain`` (V,) float64.
    """
    keys = ("component_id", "rank", "image_id", "cluster_size")
    if not ready(store):
        return {**{k: np.zeros(0, np.int64) for k in keys}, "gain": np.zeros(0)}
    r = store.query_df("SELECT component_id, rank, image_id, cluster_size, gain FROM canonical_views "
                       "ORDER BY component_id, rank")
    return {**{k: np.asarray(r[k], np.int64) for k in keys}, "gain": np.asarray(r["gain"], np.float64)}


_KIND_EVIDENCE = ("window_share", "window_start", "window_photos", "n_dated", "n_days", "n_photographers",
                  "window_photographers", "event_tags", "event_tag_share")


def read_kinds(store: Store, scope: str) -> dict[int, dict]:
    """Object or event of every place (``scope`` 'place') or landmark cluster ('landmark').

    Returns
    -------
    dict
        id -> ``{"kind": "object" | "event", "evidence": {window_share, window_start (ISO
        text or None), window_photos, n_dated, n_days, n_photographers, window_photographers,
        event_tags, event_tag_share}}``; empty before summarize has run with this schema.
    """
    if not ready(store) or not store.has_table("place_kinds"):
        return {}
    cur = store.con.execute(f"SELECT id, kind, {', '.join(_KIND_EVIDENCE)} FROM place_kinds WHERE scope = ? "
                            "ORDER BY id", [scope])
    out = {}
    for row in cur.fetchall():
        ev = dict(zip(_KIND_EVIDENCE, row[2:], strict=True))
        ev["window_start"] = None if ev["window_start"] is None else ev["window_start"].isoformat()
        ev["event_tags"] = list(ev["event_tags"] or [])
        out[int(row[0])] = {"kind": row[1], "evidence": ev}
    return out


def read_place_summaries(store: Store) -> list[dict]:
    """Places in rank order, each with its canonical views and kind.

    Returns
    -------
    list of dict
        The ``place_summaries`` columns (``tags`` a list) plus ``canonical_views``: a list of
        ``{"rank", "image_id", "path", "root", "cluster_size", "gain"}`` by rank, ``kind``
        (``"object"`` or ``"event"``, None before summarize ran with place kinds) and
        ``kind_evidence`` (see :func:`read_kinds`). Empty when summarize has not run.
    """
    if not ready(store) or not store.has_table("place_summaries"):
        return []
    cols = ("component_id, rank, n_photos, n_days, n_cameras, n_sessions, n_registered, n_canonical, "
            "lat_deg, lon_deg, location_source, landmark_cluster_id, city_cluster_id, tags, tag_scores")
    cur = store.con.execute(f"SELECT {cols} FROM place_summaries ORDER BY rank NULLS LAST, component_id")
    names = [d[0] for d in cur.description]
    places = [dict(zip(names, r, strict=True)) for r in cur.fetchall()]
    views = store.con.execute(
        "SELECT v.component_id, v.rank, v.image_id, i.path, i.root, v.cluster_size, v.gain "
        "FROM canonical_views v JOIN images i USING (image_id) ORDER BY v.component_id, v.rank").fetchall()
    by = {}
    for c, rk, iid, path, root, size, gain in views:
        by.setdefault(c, []).append({"rank": rk, "image_id": iid, "path": path, "root": root,
                                     "cluster_size": size, "gain": gain})
    kinds = read_kinds(store, "place")
    for p in places:
        p["tags"] = list(p["tags"] or [])
        p["tag_scores"] = list(p["tag_scores"] or [])
        p["canonical_views"] = by.get(p["component_id"], [])
        k = kinds.get(int(p["component_id"]), {})
        p["kind"], p["kind_evidence"] = k.get("kind"), k.get("evidence")
    return places


def read_geo_clusters(store: Store, scale: str | None = None) -> list[dict]:
    """Geo clusters (by scale, then size), each a dict of the ``geo_clusters`` columns plus
    ``kind`` and ``kind_evidence`` (landmark scale; None at the city scale, see :func:`read_kinds`)."""
    if not ready(store):
        return []
    sql = ("SELECT scale, cluster_id, lat_deg, lon_deg, n_photos, radius_m, bandwidth_km, tags, tag_scores "
           "FROM geo_clusters")
    params: list = []
    if scale is not None:
        sql += " WHERE scale = ?"
        params = [scale]
    cur = store.con.execute(sql + " ORDER BY scale DESC, cluster_id", params)
    names = [d[0] for d in cur.description]
    out = [dict(zip(names, r, strict=True)) for r in cur.fetchall()]
    kinds = read_kinds(store, "landmark")
    for g in out:
        g["tags"] = list(g["tags"] or [])
        g["tag_scores"] = list(g["tag_scores"] or [])
        k = kinds.get(int(g["cluster_id"]), {}) if g["scale"] == "landmark" else {}
        g["kind"], g["kind_evidence"] = k.get("kind"), k.get("evidence")
    return out


def read_view_clusters(store: Store, component_id: int | None = None) -> dict[str, np.ndarray]:
    """``image_id, component_id, canonical_image_id`` (N,) int64 and ``similarity`` (N,) float64."""
    empty = {"image_id": np.zeros(0, np.int64), "component_id": np.zeros(0, np.int64),
             "canonical_image_id": np.zeros(0, np.int64), "similarity": np.zeros(0)}
    if not ready(store):
        return empty
    sql, params = where_id("SELECT image_id, component_id, canonical_image_id, similarity FROM view_clusters",
                           "component_id", component_id)
    r = store.query_df(sql + " ORDER BY component_id, image_id", params)
    return {k: np.asarray(r[k], np.float64 if k == "similarity" else np.int64) for k in empty}


def read_timelapses(store: Store, component_id: int | None = None) -> list[dict]:
    """Stored time-lapses (``placemine timelapse``), by place then view cluster.

    Returns
    -------
    list of dict
        ``timelapse_id``, ``place`` (component id), ``view_cluster`` (its canonical view's
        rank), ``reference_image_id``, ``reference`` (photo path), ``video`` (file),
        ``frames_dir``, ``n_frames``, ``taken_from``, ``taken_to`` (datetime), ``width``,
        ``height``, ``fps``, ``median_window`` and ``frames``: a list of ``{"frame", "image_id",
        "photo", "taken" (datetime), "file", "warp", "n_points", "residual_px"}`` in date
        order. Empty before the command ran.
    """
    if not ready(store) or not store.has_table("timelapses"):
        return []
    sql, params = where_id(
        "SELECT t.timelapse_id, t.component_id, t.view_cluster, t.reference_image_id, i.path, t.video_file, "
        "t.frames_dir, t.n_frames, t.taken_from, t.taken_to, t.width, t.height, t.fps, t.median_window "
        "FROM timelapses t JOIN images i ON i.image_id = t.reference_image_id", "t.component_id", component_id)
    rows = store.con.execute(sql + " ORDER BY t.component_id, t.view_cluster", params).fetchall()
    keys = ("timelapse_id", "place", "view_cluster", "reference_image_id", "reference", "video", "frames_dir",
            "n_frames", "taken_from", "taken_to", "width", "height", "fps", "median_window")
    out = [dict(zip(keys, r, strict=True)) for r in rows]
    if not out:
        return out
    frames = store.con.execute(
        "SELECT f.timelapse_id, f.frame, f.image_id, i.path, f.taken_at, f.file, f.warp, f.n_points, f.residual_px "
        "FROM timelapse_frames f JOIN images i USING (image_id) "
        "WHERE f.timelapse_id IN (SELECT unnest(?::INTEGER[])) ORDER BY f.timelapse_id, f.frame",
        [[int(t["timelapse_id"]) for t in out]]).fetchall()
    by: dict[int, list] = {}
    fk = ("frame", "image_id", "photo", "taken", "file", "warp", "n_points", "residual_px")
    for r in frames:
        by.setdefault(int(r[0]), []).append(dict(zip(fk, r[1:], strict=True)))
    for t in out:
        t["frames"] = by.get(int(t["timelapse_id"]), [])
    return out


def read_capture_groups(store: Store, kind: str | None = None, reconstruction_id: int | None = None) -> list[dict]:
    """Orbits and panoramas (the orbits stage's ``capture_groups``), each with its members in order.

    Parameters
    ----------
    kind : 'orbit' or 'panorama', optional
    reconstruction_id : int, optional
        Only the groups of this model.

    Returns
    -------
    list of dict
        By place, kind, then group id: ``group_id``, ``kind``, ``reconstruction_id``,
        ``component_id`` (the place), ``n_photos``, ``span_deg``, ``point`` [x, y, z] (the
        orbit's point of interest or the panorama's spot, model frame), ``radius`` (orbit:
        median camera distance to the point, model units; None for a panorama),
        ``image_ids`` and ``angles_deg`` (azimuth / heading from the first) in order. Empty
        when the stage has not run.
    """
    if not ready(store) or not store.has_table("capture_groups"):
        return []
    sql = ("SELECT group_id, kind, reconstruction_id, component_id, n_photos, span_deg, x, y, z, radius "
           "FROM capture_groups WHERE true")
    params: list = []
    if kind is not None:
        sql += " AND kind = ?"
        params.append(str(kind))
    if reconstruction_id is not None:
        sql += " AND reconstruction_id = ?"
        params.append(int(reconstruction_id))
    rows = store.con.execute(sql + " ORDER BY component_id, kind, group_id", params).fetchall()
    if not rows:
        return []
    members: dict[int, tuple[list, list]] = {}
    for gid, iid, ang in store.con.execute(
            "SELECT group_id, image_id, angle_deg FROM capture_group_members WHERE group_id IN "
            "(SELECT unnest(?::INTEGER[])) ORDER BY group_id, position", [[int(r[0]) for r in rows]]).fetchall():
        m = members.setdefault(int(gid), ([], []))
        m[0].append(int(iid))
        m[1].append(float(ang))
    return [{"group_id": int(g), "kind": str(k), "reconstruction_id": int(rid), "component_id": int(c),
             "n_photos": int(n), "span_deg": float(span), "point": [float(x), float(y), float(z)],
             "radius": None if rad is None else float(rad), "image_ids": members.get(int(g), ([], []))[0],
             "angles_deg": members.get(int(g), ([], []))[1]}
            for g, k, rid, c, n, span, x, y, z, rad in rows]


def read_photo_capture_groups(store: Store, image_id: int) -> list[dict]:
    """The orbits and panoramas photo ``image_id`` is in: ``group_id``, ``kind``, ``position``
    (0-based, in the group's order), ``n_photos``. Empty when it is in none or the stage has
    not run."""
    if not ready(store) or not store.has_table("capture_groups"):
        return []
    return [{"group_id": int(g), "kind": str(k), "position": int(p), "n_photos": int(n)}
            for g, k, p, n in store.con.execute(
                "SELECT m.group_id, g.kind, m.position, g.n_photos FROM capture_group_members m "
                "JOIN capture_groups g USING (group_id) WHERE m.image_id = ? ORDER BY m.group_id",
                [int(image_id)]).fetchall()]


def count_searched_models(store: Store) -> int:
    """Models the orbits stage searched for orbits and panoramas (0: it has not run)."""
    if not ready(store) or not store.has_table("capture_group_models"):
        return 0
    return store.count("capture_group_models")
