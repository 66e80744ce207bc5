"""Readers of the sfm tables for other packages (re-exported by :mod:`sfm`)."""

from __future__ import annotations

import numpy as np

from index.store import Store, where_id, where_in


def _ready(store: Store) -> bool:
    from sfm import schema

    have = store.check_schema("sfm", schema.SFM_MIGRATIONS)
    if have < len(schema.SFM_MIGRATIONS):
        if store.read_only:
            return have >= 2  # v3 added a column only the writers use
        schema.ensure(store)
    return True


def read_camera_geopositions(store: Store) -> dict[str, np.ndarray]:
    """Geo-registered camera centres, one per photo (from its largest model).

    Returns
    -------
    dict
        ``image_id`` (N,) int64, ``lat_deg``, ``lon_deg``, ``alt_m`` (N,) float64,
        ``reconstruction_id`` (N,) int64.
    """
    empty = {"image_id": np.zeros(0, np.int64), "lat_deg": np.zeros(0), "lon_deg": np.zeros(0),
             "alt_m": np.zeros(0), "reconstruction_id": np.zeros(0, np.int64)}
    if not _ready(store):
        return empty
    rows = store.con.execute(
        "SELECT image_id, lat_deg, lon_deg, alt_m, reconstruction_id FROM ("
        "  SELECT p.*, row_number() OVER (PARTITION BY p.image_id ORDER BY r.n_images DESC, "
        "    p.reconstruction_id) AS k FROM image_poses p JOIN reconstructions r USING (reconstruction_id)"
        "  WHERE p.lat_deg IS NOT NULL) WHERE k = 1 ORDER BY image_id").fetchnumpy()
    return {"image_id": np.asarray(rows["image_id"], np.int64),
            "lat_deg": np.asarray(rows["lat_deg"], np.float64),
            "lon_deg": np.asarray(rows["lon_deg"], np.float64),
            "alt_m": np.asarray(rows["alt_m"], np.float64),
            "reconstruction_id": np.asarray(rows["reconstruction_id"], np.int64)}


def read_poses(store: Store) -> dict[str, np.ndarray]:
    """Every stored pose: ``reconstruction_id``, ``image_id`` (N,) int64, ``cam_from_world``
    (N, 7) float64 qw, qx, qy, qz, tx, ty, tz, ``centre`` (N, 3) in the model frame."""
    if not _ready(store):
        return {"reconstruction_id": np.zeros(0, np.int64), "image_id": np.zeros(0, np.int64),
                "cam_from_world": np.zeros((0, 7)), "centre": np.zeros((0, 3))}
    r = store.query_df("SELECT * FROM image_poses ORDER BY reconstruction_id, image_id")
    return {"reconstruction_id": np.asarray(r["reconstruction_id"], np.int64),
            "image_id": np.asarray(r["image_id"], np.int64),
            "cam_from_world": np.stack([r[k] for k in ("qw", "qx", "qy", "qz", "tx", "ty", "tz")], 1
                                       ).astype(np.float64).reshape(-1, 7),
            "centre": np.stack([r["cx"], r["cy"], r["cz"]], 1).astype(np.float64).reshape(-1, 3)}


def read_components(store: Store) -> dict[str, np.ndarray]:
    """``image_id``, ``component_id`` (N,) int64 and ``is_place`` (N,) bool of every image."""
    if not _ready(store):
        return {"image_id": np.zeros(0, np.int64), "component_id": np.zeros(0, np.int64),
                "is_place": np.zeros(0, bool)}
    r = store.query_df("SELECT i.image_id, i.component_id, c.is_place FROM image_components i "
                       "JOIN components c USING (component_id) ORDER BY i.image_id")
    return {"image_id": np.asarray(r["image_id"], np.int64),
            "component_id": np.asarray(r["component_id"], np.int64),
            "is_place": np.asarray(r["is_place"], bool)}


def read_observations(store: Store, image_ids=None, with_track_ids: bool = False,
                      with_feature_idx: bool = False) -> dict[str, np.ndarray]:
    """The 3D points each photo observes (optionally of some photos only).

    Parameters
    ----------
    image_ids : iterable of int, optional
    with_track_ids : bool
        Also return each point's ``points3d.track_id`` (a join: slower).
    with_feature_idx : bool
        Also return the photo's keypoint of each observation (``features.keypoints`` row).

    Returns
    -------
    dict
        ``reconstruction_id``, ``point3d_id``, ``image_id`` (M,) int64 (in no particular order)
        and, with ``with_track_ids``, ``track_id`` (M,) int64 (-1 where NULL), with
        ``with_feature_idx``, ``feature_idx`` (M,) int64.
    """
    keys = (["reconstruction_id", "point3d_id", "image_id"] + (["track_id"] if with_track_ids else [])
            + (["feature_idx"] if with_feature_idx else []))
    empty = {k: np.zeros(0, np.int64) for k in keys}
    if not _ready(store):
        return empty
    extra = ", o.feature_idx" if with_feature_idx else ""
    if with_track_ids:
        sql = (f"SELECT o.reconstruction_id, o.point3d_id, o.image_id, coalesce(p.track_id, -1) AS track_id{extra} "
               "FROM observations o JOIN points3d p USING (reconstruction_id, point3d_id)")
    else:
        sql = f"SELECT o.reconstruction_id, o.point3d_id, o.image_id{extra} FROM observations o"
    sql, params = where_in(sql, "o.image_id", image_ids)
    rows = store.con.execute(sql, params).fetchnumpy()
    return {k: np.asarray(rows[k], np.int64) for k in keys}


def read_point_tracks(store: Store, track_ids) -> dict[str, np.ndarray]:
    """The 3D points made from the given tracks: ``track_id``, ``reconstruction_id``,
    ``point3d_id`` (K,) int64."""
    keys = ["track_id", "reconstruction_id", "point3d_id"]
    if not _ready(store):
        return {k: np.zeros(0, np.int64) for k in keys}
    rows = store.con.execute(
        "SELECT track_id, reconstruction_id, point3d_id FROM points3d WHERE track_id IN "
        "(SELECT unnest(?::INTEGER[])) ORDER BY track_id, reconstruction_id, point3d_id",
        [[int(t) for t in track_ids]]).fetchnumpy()
    return {k: np.asarray(rows[k], np.int64) for k in keys}


def stats(store: Store) -> dict:
    """The sfm counts `placemine stats` shows.

    Returns
    -------
    dict
        ``pairs_matched``, ``pairs_verified``, ``match_errors``, ``models`` by type,
        ``tracks``, ``track_length_histogram`` {length: count}, ``tracks_length_2_fraction``,
        ``components``, ``places``, ``reconstructions``, ``registered_images``,
        ``unregistered`` {reason: count}, ``points3d``, ``geo_registered_models``,
        ``mean_reproj_error_px`` (over models, weighted by observations); ``vanishing_analysed``,
        ``vanishing_with_focal``, ``vanishing_with_vertical`` (photos of the vanishing point stage).
    """
    if not _ready(store):
        return {}
    c = store.con

    def one(sql):
        return c.execute(sql).fetchall()[0][0]

    from sfm.tracks import track_length_histogram

    hist = track_length_histogram(store)
    n_tracks = sum(hist.values())
    return {
        "pairs_matched": int(one("SELECT count(*) FROM matches")),
        "pairs_verified": int(one("SELECT count(*) FROM matches WHERE verified")),
        "match_errors": int(one("SELECT count(*) FROM match_errors")),
        "verified_by_model": dict(c.execute(
            "SELECT model, count(*) FROM matches WHERE verified GROUP BY model ORDER BY model").fetchall()),
        "tracks": n_tracks,
        "track_length_histogram": hist,
        "tracks_length_2_fraction": (hist.get(2, 0) / n_tracks) if n_tracks else None,
        "components": int(one("SELECT count(*) FROM components")),
        "places": int(one("SELECT count(*) FROM components WHERE is_place")),
        "reconstructions": int(one("SELECT count(*) FROM reconstructions")),
        "registered_images": int(one("SELECT count(DISTINCT image_id) FROM image_poses")),
        "unregistered": dict(c.execute("SELECT reason, count(*) FROM unregistered GROUP BY reason "
                                       "ORDER BY reason").fetchall()),
        "points3d": int(one("SELECT count(*) FROM points3d")),
        "geo_registered_models": int(one("SELECT count(*) FROM reconstructions WHERE geo_scale IS NOT NULL")),
        "mean_reproj_error_px": one("SELECT sum(mean_reproj_error_px * n_observations) / "
                                    "nullif(sum(n_observations), 0) FROM reconstructions"),
        **({"vanishing_analysed": int(one("SELECT count(*) FROM vanishing_points")),
            "vanishing_with_focal": int(one("SELECT count(focal_px) FROM vanishing_points")),
            "vanishing_with_vertical": int(one("SELECT count(up_x) FROM vanishing_points"))}
           if store.has_table("vanishing_points") else {}),
    }


def read_geo_registered(store: Store) -> dict[int, float | None]:
    """The geo-registered reconstructions (those with a model -> ENU transform).

    Returns
    -------
    dict reconstruction_id -> ``geo_rmse_m`` (camera centres against their GPS over the
    registration's inliers, metres; None when not recorded)
    """
    if not _ready(store):
        return {}
    return {int(r): (float(e) if e is not None else None) for r, e in store.con.execute(
        "SELECT reconstruction_id, geo_rmse_m FROM reconstructions WHERE geo_scale IS NOT NULL").fetchall()}


def read_photo_model(store: Store, image_id: int) -> dict | None:
    """The photo's pose, camera and observed points in its largest geo-registered model.

    Returns
    -------
    dict or None
        ``reconstruction_id`` int; ``cam_from_world`` (7,) float64 qw..qz, tx..tz;
        ``camera_model`` str, ``camera_params`` (P,) float64 (COLMAP's); ``geo_scale`` float
        (metres per model unit), ``geo_quat`` (4,) float64 qw..qz (model -> ENU);
        ``points_xyz`` (M, 3) float64 model points the photo observes, ``points_px`` (M, 2)
        float64 its keypoints of them. None when the photo is in no geo-registered model.
    """
    from index.store import decode_array
    from sfm.inputs import read_keypoints

    if not _ready(store):
        return None
    row = store.con.execute(
        "SELECT p.reconstruction_id, p.qw, p.qx, p.qy, p.qz, p.tx, p.ty, p.tz, c.model, c.params, "
        "r.geo_scale, r.geo_rotation FROM image_poses p JOIN cameras c USING (reconstruction_id, image_id) "
        "JOIN reconstructions r USING (reconstruction_id) WHERE p.image_id = ? AND r.geo_scale IS NOT NULL "
        "ORDER BY r.n_images DESC, p.reconstruction_id LIMIT 1", [int(image_id)]).fetchall()
    if not row:
        return None
    rid, *pose, model, params, scale, rot = row[0]
    obs = store.con.execute(
        "SELECT o.feature_idx, p.x, p.y, p.z FROM observations o JOIN points3d p USING "
        "(reconstruction_id, point3d_id) WHERE o.reconstruction_id = ? AND o.image_id = ? ORDER BY o.feature_idx",
        [int(rid), int(image_id)]).fetchnumpy()
    kp = read_keypoints(store, [int(image_id)]).get(int(image_id), np.zeros((0, 4), np.float32))
    feat = np.asarray(obs["feature_idx"], np.int64)
    ok = feat < len(kp)
    return {"reconstruction_id": int(rid), "cam_from_world": np.asarray(pose, np.float64),
            "camera_model": str(model), "camera_params": decode_array(params, np.float64),
            "geo_scale": float(scale), "geo_quat": decode_array(rot, np.float64),
            "points_xyz": np.column_stack([obs["x"], obs["y"], obs["z"]]).astype(np.float64)[ok],
            "points_px": np.asarray(kp[feat[ok], :2], np.float64)}


# --- counts, models and their contents (the CLI's checks, the explorer's pages) ----------------


def count_matches(store: Store, verified_only: bool = False) -> int:
    """Pairs the match stage judged (``verified_only``: those it verified); 0 before it ran."""
    if not _ready(store):
        return 0
    sql = "SELECT count(*) FROM matches" + (" WHERE verified" if verified_only else "")
    return int(store.con.execute(sql).fetchall()[0][0])


def count_tracks(store: Store) -> int:
    """Tracks stored by the tracks stage (distinct ``track_id``); 0 before it ran."""
    if not _ready(store):
        return 0
    return int(store.con.execute("SELECT count(DISTINCT track_id) FROM tracks").fetchall()[0][0])


def read_track_lengths(store: Store) -> np.ndarray:
    """(T,) int64: the photos observing each track (Photo Tourism's track-length figure)."""
    if not _ready(store):
        return np.zeros(0, np.int64)
    return np.asarray(store.query_df("SELECT count(*) AS n FROM tracks GROUP BY track_id")["n"], np.int64)


def count_registered_images(store: Store) -> int:
    """Photos with a pose in at least one model."""
    if not _ready(store):
        return 0
    return int(store.con.execute("SELECT count(DISTINCT image_id) FROM image_poses").fetchall()[0][0])


def read_match_verdicts(store: Store) -> dict[str, np.ndarray]:
    """Every pair the match stage judged, verified or not (geolocation's instance level reads
    them, passed in by the CLI: geoloc does not depend on sfm).

    Returns
    -------
    dict
        ``image_id_a``, ``image_id_b`` (M,) int64 (a < b), ``n_inliers`` (M,) int64,
        ``verified`` (M,) bool; empty before the match stage ran.
    """
    keys = ("image_id_a", "image_id_b", "n_inliers")
    if not _ready(store):
        return {**{k: np.zeros(0, np.int64) for k in keys}, "verified": np.zeros(0, bool)}
    r = store.query_df("SELECT image_id_a, image_id_b, n_inliers, verified FROM matches "
                       "ORDER BY image_id_a, image_id_b")
    return {**{k: np.asarray(r[k], np.int64) for k in keys}, "verified": np.asarray(r["verified"], bool)}


def read_verified_pairs(store: Store, image_ids=None) -> dict[str, np.ndarray]:
    """The verified pairs (optionally those with both photos among ``image_ids``).

    Returns
    -------
    dict
        ``image_id_a``, ``image_id_b``, ``n_inliers`` (M,) int64, by pair.
    """
    keys = ("image_id_a", "image_id_b", "n_inliers")
    if not _ready(store):
        return {k: np.zeros(0, np.int64) for k in keys}
    sql = "SELECT image_id_a, image_id_b, n_inliers FROM matches WHERE verified"
    params: list = []
    if image_ids is not None:
        ids = [int(i) for i in image_ids]
        sql += (" AND image_id_a IN (SELECT unnest(?::INTEGER[])) "
                "AND image_id_b IN (SELECT unnest(?::INTEGER[]))")
        params = [ids, ids]
    r = store.query_df(sql + " ORDER BY image_id_a, image_id_b", params)
    return {k: np.asarray(r[k], np.int64) for k in keys}


def read_component_table(store: Store, places_only: bool = False) -> list[dict]:
    """The ``components`` rows by id: ``component_id``, ``n_images``, ``n_edges`` int,
    ``is_place`` bool, ``status`` str ('pending', 'done', 'skipped', 'failed: ...'),
    ``n_models`` int (``places_only``: the components of >= min_component_images photos)."""
    if not _ready(store):
        return []
    cur = store.con.execute(
        "SELECT component_id, n_images, n_edges, is_place, status, n_models FROM components"
        + (" WHERE is_place" if places_only else "") + " ORDER BY component_id")
    return [{"component_id": int(c), "n_images": int(n), "n_edges": int(e), "is_place": bool(p),
             "status": str(s), "n_models": int(m)} for c, n, e, p, s, m in cur.fetchall()]


def read_reconstructions(store: Store) -> list[dict]:
    """Every stored model (a ``reconstructions`` row), largest first.

    Returns
    -------
    list of dict
        The table's columns; ``geo_rotation`` decoded to (4,) float64 qw, qx, qy, qz and
        ``geo_translation`` to (3,) float64 metres (None when not geo-registered).
    """
    if not _ready(store):
        return []
    from index.store import decode_array

    cur = store.con.execute("SELECT * FROM reconstructions ORDER BY n_images DESC, reconstruction_id")
    cols = [d[0] for d in cur.description]
    out = []
    for row in cur.fetchall():
        m = dict(zip(cols, row, strict=True))
        for k, n in (("geo_rotation", 4), ("geo_translation", 3)):
            if m.get(k) is not None:
                m[k] = decode_array(m[k], np.float64).reshape(n)
        out.append(m)
    return out


def registered_per_component(store: Store) -> dict[int, int]:
    """``{component_id: photos with a pose in one of its models}``."""
    if not _ready(store):
        return {}
    return {int(c): int(n) for c, n in store.con.execute(
        "SELECT r.component_id, count(DISTINCT p.image_id) FROM image_poses p "
        "JOIN reconstructions r USING (reconstruction_id) GROUP BY r.component_id").fetchall()}


def read_points3d(store: Store, reconstruction_id: int | None = None) -> dict[str, np.ndarray]:
    """The 3D points of one model (all models when None), by point id.

    Returns
    -------
    dict
        ``reconstruction_id``, ``point3d_id`` (P,) int64, ``xyz`` (P, 3) float64 in the model
        frame, ``rgb`` (P, 3) uint8, ``error_px`` (P,) float64 mean reprojection error,
        ``n_obs`` (P,) int64 observations.
    """
    if not _ready(store):
        return {"reconstruction_id": np.zeros(0, np.int64), "point3d_id": np.zeros(0, np.int64),
                "xyz": np.zeros((0, 3)), "rgb": np.zeros((0, 3), np.uint8), "error_px": np.zeros(0),
                "n_obs": np.zeros(0, np.int64)}
    sql, params = where_id("SELECT reconstruction_id, point3d_id, x, y, z, r, g, b, error_px, n_obs "
                           "FROM points3d", "reconstruction_id", reconstruction_id)
    p = store.query_df(sql + " ORDER BY reconstruction_id, point3d_id", params)
    return {"reconstruction_id": np.asarray(p["reconstruction_id"], np.int64),
            "point3d_id": np.asarray(p["point3d_id"], np.int64),
            "xyz": np.stack([p["x"], p["y"], p["z"]], 1).astype(np.float64).reshape(-1, 3),
            "rgb": np.stack([p["r"], p["g"], p["b"]], 1).astype(np.uint8).reshape(-1, 3),
            "error_px": np.asarray(p["error_px"], np.float64), "n_obs": np.asarray(p["n_obs"], np.int64)}


def read_model_cameras(store: Store, reconstruction_id: int) -> dict[str, np.ndarray]:
    """The registered photos of one model with their poses and cameras, by image id.

    Returns
    -------
    dict
        ``image_id`` (R,) int64, ``cam_from_world`` (R, 7) float64 qw, qx, qy, qz, tx, ty, tz,
        ``width``, ``height``, ``focal_px``, ``cx_px``, ``cy_px`` (R,) float64.
    """
    cols = ("width", "height", "focal_px", "cx_px", "cy_px")
    if not _ready(store):
        return {"image_id": np.zeros(0, np.int64), "cam_from_world": np.zeros((0, 7)),
                **{k: np.zeros(0) for k in cols}}
    c = store.query_df(
        "SELECT p.image_id, p.qw, p.qx, p.qy, p.qz, p.tx, p.ty, p.tz, c.width, c.height, c.focal_px, "
        "c.cx_px, c.cy_px FROM image_poses p JOIN cameras c USING (reconstruction_id, image_id) "
        "WHERE p.reconstruction_id = ? ORDER BY p.image_id", [int(reconstruction_id)])
    return {"image_id": np.asarray(c["image_id"], np.int64),
            "cam_from_world": np.stack([c[k] for k in ("qw", "qx", "qy", "qz", "tx", "ty", "tz")], 1
                                       ).astype(np.float64).reshape(-1, 7),
            **{k: np.asarray(c[k], np.float64) for k in cols}}


def read_registrations(store: Store, image_ids=None) -> dict[str, np.ndarray]:
    """Which model registered which photo: ``image_id``, ``reconstruction_id`` (N,) int64 (a
    photo in several models appears once per model), by photo then model."""
    keys = ("image_id", "reconstruction_id")
    if not _ready(store):
        return {k: np.zeros(0, np.int64) for k in keys}
    sql, params = where_in("SELECT image_id, reconstruction_id FROM image_poses", "image_id", image_ids)
    r = store.query_df(sql + " ORDER BY image_id, reconstruction_id", params)
    return {k: np.asarray(r[k], np.int64) for k in keys}


def read_unregistered(store: Store, image_ids=None) -> dict[int, str]:
    """``{image_id: reason}`` of photos no model registered ('no verified match', 'small
    component', 'not registered'), optionally of some photos only."""
    if not _ready(store):
        return {}
    sql, params = where_in("SELECT image_id, reason FROM unregistered", "image_id", image_ids)
    return {int(i): str(r) for i, r in store.con.execute(sql, params).fetchall()}


def read_pose_geopositions(store: Store) -> dict[str, np.ndarray]:
    """Every geo-registered pose (a photo in two models appears twice), by model then photo.

    Returns
    -------
    dict
        ``reconstruction_id``, ``image_id`` (N,) int64, ``lat_deg``, ``lon_deg``, ``alt_m``
        (N,) float64 of the camera centre.
    """
    if not _ready(store):
        return {"reconstruction_id": np.zeros(0, np.int64), "image_id": np.zeros(0, np.int64),
                "lat_deg": np.zeros(0), "lon_deg": np.zeros(0), "alt_m": np.zeros(0)}
    r = store.query_df("SELECT reconstruction_id, image_id, lat_deg, lon_deg, alt_m FROM image_poses "
                       "WHERE lat_deg IS NOT NULL ORDER BY reconstruction_id, image_id")
    return {"reconstruction_id": np.asarray(r["reconstruction_id"], np.int64),
            "image_id": np.asarray(r["image_id"], np.int64),
            **{k: np.ma.asarray(r[k]).astype(np.float64).filled(np.nan) for k in ("lat_deg", "lon_deg", "alt_m")}}
