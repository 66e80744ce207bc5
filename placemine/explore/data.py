"""What the explorer and the notebooks show, read from the store (read-only) into arrays.

The explorer's store adapter: every query of the pages lives here, the figures
(:mod:`placemine.explore.figures`) and pages (:mod:`placemine.explore.pages`) take what these
functions return. Readers of other packages are used where they exist.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from index.store import Store, decode_array

# Stages in pipeline order: (stage in ``runs``, table whose rows it produced, what a row is).
STAGES = (
    ("ingest", "images", "photos"),
    ("extract", "features", "photos with features"),
    ("vocab", "vocab_words", "visual words"),
    ("retrieve", "candidate_pairs", "candidate pairs"),
    ("match", "matches", "pairs matched"),
    ("tracks", "tracks", "track observations"),
    ("reconstruct", "reconstructions", "models"),
    ("describe", "scene_descriptors", "scene descriptors"),
    ("summarize", "place_summaries", "place summaries"),
)

SUMMARY_TABLES = ("canonical_views", "place_summaries", "view_clusters")


def _table(store: Store, name: str) -> bool:
    return store.has_table(name)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices of unit quaternions.

    Parameters
    ----------
    q : (..., 4) float, qw, qx, qy, qz

    Returns
    -------
    (..., 3, 3) float64
    """
    q = np.asarray(q, np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def _timestamp_text(t: np.datetime64) -> str:
    """A timestamp as DuckDB prints it (``2024-05-01 10:20:30``, fractions trimmed), '' for NaT."""
    if np.isnat(t):
        return ""
    text = np.datetime_as_string(t, unit="us").replace("T", " ")
    return text[:-7] if text.endswith(".000000") else text.rstrip("0")


def read_photos(store: Store) -> dict[str, np.ndarray]:
    """Every photo with what the pages show of it (NULL text as '', NULL numbers as NaN).

    Returns
    -------
    dict of (N,) arrays: ``image_id`` int64, ``path``, ``root``, ``content_hash``, ``gps_source``,
    ``make``, ``model``, ``taken_at`` (str), ``lat_deg``, ``lon_deg`` float64, ``width``,
    ``height`` int64, ``component_id`` int64 (-1 when none).
    """
    from index.images import read_images

    r = read_images(store, columns=("path", "root", "content_hash", "gps_source", "make", "model", "taken_at",
                                    "lat_deg", "lon_deg", "width", "height"))
    out = {k: np.asarray(v) for k, v in r.items()}
    for k in ("image_id", "width", "height"):
        out[k] = out[k].astype(np.int64)
    out["taken_at"] = np.array([_timestamp_text(t) for t in out["taken_at"]], dtype=object)
    for k in ("path", "root", "content_hash", "gps_source", "make", "model"):
        out[k] = np.array([str(v) if v is not None else "" for v in out[k]], dtype=object)
    out["component_id"] = np.full(len(out["image_id"]), -1, np.int64)
    if _table(store, "image_components"):
        from sfm.readers import read_components

        comps = read_components(store)
        pos = np.searchsorted(out["image_id"], comps["image_id"])
        ok = (pos < len(out["image_id"])) & (out["image_id"][np.minimum(pos, len(out["image_id"]) - 1)]
                                            == comps["image_id"])
        out["component_id"][pos[ok]] = comps["component_id"][ok]
    return out


def read_pose_positions(store: Store) -> dict[str, np.ndarray]:
    """Geo-registered camera centres (one per photo, from its largest model); see
    :func:`sfm.readers.read_camera_geopositions`."""
    from sfm.readers import read_camera_geopositions

    return read_camera_geopositions(store)


def read_models(store: Store) -> list[dict]:
    """Every stored model (``reconstructions`` row), largest first, geo transform decoded.

    Each dict has the table's columns plus ``enu_from_model`` (``scale``, ``rotation`` (3, 3),
    ``translation`` (3,)) or None when the model is not geo-registered.
    """
    if not _table(store, "reconstructions"):
        return []
    cur = store.con.execute("SELECT * FROM reconstructions ORDER BY n_images DESC, reconstruction_id")
    cols = [d[0] for d in cur.description]
    out = []
    for row in cur.fetchall():
        m = dict(zip(cols, row, strict=True))
        geo = None
        if m.get("geo_scale") is not None and m.get("geo_rotation") is not None:
            geo = {"scale": float(m["geo_scale"]),
                   "rotation": quat_to_matrix(decode_array(m["geo_rotation"], np.float64)),
                   "translation": decode_array(m["geo_translation"], np.float64).reshape(3)}
        m.pop("geo_rotation", None)
        m.pop("geo_translation", None)
        m["enu_from_model"] = geo
        out.append(m)
    return out


def read_canonical_views(store: Store) -> dict[int, list[dict]]:
    """``{component_id: [{rank, image_id, cluster_size}, ...]}`` from summarize's
    ``canonical_views`` (empty when summaries were not built)."""
    if not _table(store, "canonical_views"):
        return {}
    r = store.query_df("SELECT component_id, rank, image_id, cluster_size FROM canonical_views "
                       "ORDER BY component_id, rank")
    out: dict[int, list[dict]] = {}
    for c, k, i, n in zip(r["component_id"], r["rank"], r["image_id"], r["cluster_size"], strict=True):
        out.setdefault(int(c), []).append({"rank": int(k), "image_id": int(i), "cluster_size": int(n)})
    return out


def read_place_summaries(store: Store) -> dict[int, dict]:
    """``{component_id: place_summaries row}`` (empty when summaries were not built)."""
    if not _table(store, "place_summaries"):
        return {}
    cur = store.con.execute("SELECT * FROM place_summaries")
    cols = [d[0] for d in cur.description]
    out = {}
    for row in cur.fetchall():
        d = dict(zip(cols, row, strict=True))
        tags = d.get("tags")
        if isinstance(tags, str):
            try:
                tags = json.loads(tags)
            except ValueError:
                tags = [t for t in tags.replace(",", " ").split() if t]
        d["tags"] = [str(t) for t in tags] if tags else []
        out[int(d["component_id"])] = d
    return out


def read_geo_clusters(store: Store, scale: str = "landmark") -> dict[str, np.ndarray]:
    """summarize's GPS clusters at one scale: ``cluster_id``, ``n_photos`` (K,) int64,
    ``lat_deg``, ``lon_deg`` (K,) float64, ``tags`` (K,) object (lists); empty without them."""
    if not _table(store, "geo_clusters"):
        return {"cluster_id": np.zeros(0, np.int64), "n_photos": np.zeros(0, np.int64),
                "lat_deg": np.zeros(0), "lon_deg": np.zeros(0), "tags": np.zeros(0, object)}
    cols = {c[0] for c in store.con.execute("DESCRIBE geo_clusters").fetchall()}
    tags = "tags" if "tags" in cols else "NULL AS tags"
    r = store.con.execute(f"SELECT cluster_id, n_photos, lat_deg, lon_deg, {tags} FROM geo_clusters "
                          "WHERE scale = ? ORDER BY cluster_id", [scale]).fetchall()
    return {"cluster_id": np.array([x[0] for x in r], np.int64), "n_photos": np.array([x[1] for x in r], np.int64),
            "lat_deg": np.array([x[2] for x in r], np.float64), "lon_deg": np.array([x[3] for x in r], np.float64),
            "tags": np.array([list(x[4] or []) for x in r] + [None], object)[:-1]}


def stage_counts(store: Store) -> list[dict]:
    """One row per pipeline stage: ``stage``, ``what``, ``rows`` (None when the table is
    absent), ``seconds`` and ``status`` of its last run (None when never run)."""
    tables = set(store.tables())
    last: dict[str, tuple] = {}
    if "runs" in tables:
        for stage, status, sec in store.con.execute(
                "SELECT stage, status, seconds FROM runs ORDER BY run_id").fetchall():
            last[stage] = (status, sec)
    out = []
    for stage, table, what in STAGES:
        if table == "features" and "features" in tables:
            rows = int(store.con.execute("SELECT count(*) FROM features").fetchall()[0][0])
        elif table == "matches" and "matches" in tables:
            n, v = store.con.execute("SELECT count(*), count(*) FILTER (WHERE verified) FROM matches").fetchall()[0]
            out.append({"stage": stage, "what": "pairs matched / verified", "rows": int(n), "extra": int(v),
                        "status": last.get(stage, (None, None))[0], "seconds": last.get(stage, (None, None))[1]})
            continue
        elif table == "tracks" and "tracks" in tables:
            rows = int(store.con.execute("SELECT count(DISTINCT track_id) FROM tracks").fetchall()[0][0])
            what = "tracks"
        elif table == "reconstructions" and table in tables:
            rows = store.count(table)
            reg = int(store.con.execute("SELECT count(DISTINCT image_id) FROM image_poses").fetchall()[0][0])
            out.append({"stage": stage, "what": "models / photos registered", "rows": rows, "extra": reg,
                        "status": last.get(stage, (None, None))[0], "seconds": last.get(stage, (None, None))[1]})
            continue
        else:
            rows = store.count(table) if table in tables else None
        st, sec = last.get(stage, (None, None))
        out.append({"stage": stage, "what": what, "rows": rows, "extra": None, "status": st, "seconds": sec})
    return out


@dataclass
class Place:
    """One component of the image graph, as the collection page lists it."""

    component_id: int
    n_images: int
    is_place: bool
    status: str
    image_ids: np.ndarray                       # (n,) int64
    models: list[dict] = field(default_factory=list)
    n_registered: int = 0
    lat_deg: float | None = None
    lon_deg: float | None = None
    canonical: list[dict] = field(default_factory=list)
    summary: dict | None = None


def read_places(store: Store, photos: dict | None = None, models: list[dict] | None = None) -> list[Place]:
    """Places (components of >= 3 photos), ranked: by summarize's ``place_summaries.rank`` when
    summaries exist (distinct photographers, Crandall et al. 2009), else by photo count.

    Location: the geo-registered centre of the largest model, else the median GPS of its photos.
    """
    if not _table(store, "components"):
        return []
    photos = read_photos(store) if photos is None else photos
    models = read_models(store) if models is None else models
    canon = read_canonical_views(store)
    summ = read_place_summaries(store)
    reg = {}
    if _table(store, "image_poses"):
        for c, n in store.con.execute(
                "SELECT r.component_id, count(DISTINCT p.image_id) FROM image_poses p "
                "JOIN reconstructions r USING (reconstruction_id) GROUP BY r.component_id").fetchall():
            reg[int(c)] = int(n)
    rows = store.con.execute("SELECT component_id, n_images, is_place, status FROM components "
                             "WHERE is_place ORDER BY component_id").fetchall()
    by_comp: dict[int, list[dict]] = {}
    for m in models:
        by_comp.setdefault(int(m["component_id"]), []).append(m)
    places = []
    for cid, n, is_place, status in rows:
        ids = photos["image_id"][photos["component_id"] == cid]
        p = Place(int(cid), int(n), bool(is_place), str(status), ids, by_comp.get(int(cid), []),
                  reg.get(int(cid), 0), canonical=canon.get(int(cid), []), summary=summ.get(int(cid)))
        geo = [m for m in p.models if m.get("ref_lat_deg") is not None and m["enu_from_model"] is not None]
        if p.summary and p.summary.get("lat_deg") is not None:
            p.lat_deg, p.lon_deg = float(p.summary["lat_deg"]), float(p.summary["lon_deg"])
        elif geo:
            p.lat_deg, p.lon_deg = float(geo[0]["ref_lat_deg"]), float(geo[0]["ref_lon_deg"])
        else:
            sel = np.isin(photos["image_id"], ids) & np.isfinite(photos["lat_deg"])
            if sel.any():
                p.lat_deg = float(np.median(photos["lat_deg"][sel]))
                p.lon_deg = float(np.median(photos["lon_deg"][sel]))
        places.append(p)

    def key(p: Place):
        s = p.summary or {}
        if s.get("rank") is not None:   # summarize's ranking (distinct photographers first)
            return (0, int(s["rank"]), p.component_id)
        return (1, -(s.get("n_photos") or p.n_images), -(s.get("n_days") or 0), -(s.get("n_cameras") or 0),
                p.component_id)

    return sorted(places, key=key)


# --- one model -------------------------------------------------------------------------------


@dataclass
class ModelView:
    """One model's contents for its page (arrays in the model's own frame)."""

    reconstruction_id: int
    info: dict                                  # the reconstructions row (see read_models)
    xyz: np.ndarray                             # (P, 3) float64 points
    rgb: np.ndarray                             # (P, 3) uint8
    error_px: np.ndarray                        # (P,) float64 mean reprojection error
    track_length: np.ndarray                    # (P,) int64 observations per point
    image_ids: np.ndarray                       # (R,) int64 registered photos
    cam_from_world: np.ndarray                  # (R, 7) float64 qw qx qy qz tx ty tz
    camera: dict[str, np.ndarray]               # (R,) width, height, focal_px, cx_px, cy_px
    component_image_ids: np.ndarray             # (C,) int64 every photo of the component
    unregistered_reason: dict[int, str]         # component photo -> why it is not in this model
    neighbours: dict[int, list[tuple[int, int]]]  # photo -> [(neighbour, inliers)], most first
    gps_enu: dict[int, np.ndarray] = field(default_factory=dict)  # photo -> (3,) GPS in ENU metres

    @property
    def centres(self) -> np.ndarray:
        """(R, 3) camera centres, C = -R^T t."""
        r = quat_to_matrix(self.cam_from_world[:, :4])
        return -np.einsum("nji,nj->ni", r, self.cam_from_world[:, 4:])


def read_model_view(store: Store, reconstruction_id: int, max_neighbours: int = 12) -> ModelView:
    """Read one model with everything its page shows.

    Raises
    ------
    KeyError
        When there is no such model.
    """
    rid = int(reconstruction_id)
    info = next((m for m in read_models(store) if int(m["reconstruction_id"]) == rid), None)
    if info is None:
        raise KeyError(f"no reconstruction {rid}")
    pts = store.query_df("SELECT x, y, z, r, g, b, error_px, n_obs FROM points3d WHERE reconstruction_id = ? "
                         "ORDER BY point3d_id", [rid])
    xyz = np.stack([pts["x"], pts["y"], pts["z"]], 1).astype(np.float64).reshape(-1, 3)
    rgb = np.stack([pts["r"], pts["g"], pts["b"]], 1).astype(np.uint8).reshape(-1, 3)
    cams = store.query_df(
        "SELECT p.image_id, p.qw, p.qx, p.qy, p.qz, p.tx, p.ty, p.tz, c.width, c.height, c.focal_px, "
        "c.cx_px, c.cy_px FROM image_poses p JOIN cameras c USING (reconstruction_id, image_id) "
        "WHERE p.reconstruction_id = ? ORDER BY p.image_id", [rid])
    ids = np.asarray(cams["image_id"], np.int64)
    cfw = np.stack([cams[k] for k in ("qw", "qx", "qy", "qz", "tx", "ty", "tz")], 1).astype(np.float64).reshape(-1, 7)
    camera = {k: np.asarray(cams[k], np.float64) for k in ("width", "height", "focal_px", "cx_px", "cy_px")}
    comp_ids = np.asarray(store.query_df("SELECT image_id FROM image_components WHERE component_id = ? "
                                         "ORDER BY image_id", [int(info["component_id"])])["image_id"], np.int64)
    reasons: dict[int, str] = {}
    missing = np.setdiff1d(comp_ids, ids)
    if len(missing):
        other = dict(store.con.execute(
            "SELECT image_id, min(reconstruction_id) FROM image_poses WHERE reconstruction_id <> ? AND "
            "image_id IN (SELECT unnest(?::INTEGER[])) GROUP BY image_id", [rid, missing.tolist()]).fetchall())
        why = dict(store.con.execute("SELECT image_id, reason FROM unregistered WHERE image_id IN "
                                     "(SELECT unnest(?::INTEGER[]))", [missing.tolist()]).fetchall())
        for i in missing.tolist():
            reasons[i] = f"in model {other[i]}" if i in other else str(why.get(i, "not registered"))
    nb = store.query_df(
        "SELECT image_id_a, image_id_b, n_inliers FROM matches WHERE verified AND "
        "image_id_a IN (SELECT unnest(?::INTEGER[])) AND image_id_b IN (SELECT unnest(?::INTEGER[]))",
        [comp_ids.tolist(), comp_ids.tolist()])
    neighbours: dict[int, list[tuple[int, int]]] = {}
    for a, b, n in zip(nb["image_id_a"].tolist(), nb["image_id_b"].tolist(), nb["n_inliers"].tolist(), strict=True):
        neighbours.setdefault(int(a), []).append((int(b), int(n)))
        neighbours.setdefault(int(b), []).append((int(a), int(n)))
    for k in neighbours:
        neighbours[k] = sorted(neighbours[k], key=lambda t: (-t[1], t[0]))[:max_neighbours]
    gps_enu: dict[int, np.ndarray] = {}
    if info["enu_from_model"] is not None and len(ids):
        from index.images import read_images
        from sfm.colmap import geodetic_to_enu

        g = read_images(store, ids.tolist(), ("lat_deg", "lon_deg", "alt_m"), with_gps_only=True)
        g["alt_m"] = np.where(np.isnan(g["alt_m"]), float(info.get("ref_alt_m") or 0.0), g["alt_m"])
        if len(g["image_id"]):
            enu = geodetic_to_enu(np.asarray(g["lat_deg"], np.float64), np.asarray(g["lon_deg"], np.float64),
                                  np.asarray(g["alt_m"], np.float64),
                                  (info["ref_lat_deg"], info["ref_lon_deg"], info["ref_alt_m"] or 0.0))
            gps_enu = {int(i): e for i, e in zip(g["image_id"], np.asarray(enu), strict=True)}
    return ModelView(rid, info, xyz, rgb, np.asarray(pts["error_px"], np.float64),
                     np.asarray(pts["n_obs"], np.int64), ids, cfw, camera, comp_ids, reasons, neighbours, gps_enu)


def to_enu(view: ModelView) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """A geo-registered model in local east-north-up metres (z up).

    Returns
    -------
    (xyz (P, 3), centres (R, 3), world_from_cam rotations (R, 3, 3)) in ENU, or None when the
    model is not geo-registered.
    """
    g = view.info["enu_from_model"]
    if g is None:
        return None
    s, r, t = g["scale"], g["rotation"], g["translation"]
    rot = quat_to_matrix(view.cam_from_world[:, :4])
    return s * view.xyz @ r.T + t, s * view.centres @ r.T + t, r @ np.transpose(rot, (0, 2, 1))
