"""What the explorer and the notebooks show, read from the store (read-only) into arrays.

The explorer's adapter over the tables' owners: the figures (:mod:`placemine.explore.figures`)
and pages (:mod:`placemine.explore.pages`) take what these functions return, and these take
what the owners' readers return (``index.readers``, ``sfm.readers``, ``geoloc.readers``,
``summarize.readers``). No SQL here: a table is read by the package that creates it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from index.readers import read_runs, row_counts
from index.store import Store
from sfm.readers import (
    count_matches,
    count_registered_images,
    count_tracks,
    read_component_table,
    read_components,
    read_model_cameras,
    read_points3d,
    read_reconstructions,
    read_registrations,
    read_unregistered,
    read_verified_pairs,
    registered_per_component,
)
from summarize import readers as summarize_readers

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
    comps = read_components(store)
    if len(comps["image_id"]):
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
    out = []
    for m in read_reconstructions(store):
        geo = None
        if m.get("geo_scale") is not None and m.get("geo_rotation") is not None:
            geo = {"scale": float(m["geo_scale"]), "rotation": quat_to_matrix(m["geo_rotation"]),
                   "translation": np.asarray(m["geo_translation"], np.float64).reshape(3)}
        m.pop("geo_rotation", None)
        m.pop("geo_translation", None)
        m["enu_from_model"] = geo
        out.append(m)
    return out


def read_canonical_views(store: Store) -> dict[int, list[dict]]:
    """``{component_id: [{rank, image_id, cluster_size}, ...]}`` from summarize's
    ``canonical_views`` (empty when summaries were not built)."""
    r = summarize_readers.read_canonical_views(store)
    out: dict[int, list[dict]] = {}
    for c, k, i, n in zip(r["component_id"], r["rank"], r["image_id"], r["cluster_size"], strict=True):
        out.setdefault(int(c), []).append({"rank": int(k), "image_id": int(i), "cluster_size": int(n)})
    return out


def read_place_summaries(store: Store) -> dict[int, dict]:
    """``{component_id: place summary}`` (see ``summarize.readers.read_place_summaries``;
    empty when summaries were not built)."""
    return {int(p["component_id"]): p for p in summarize_readers.read_place_summaries(store)}


def read_geo_clusters(store: Store, scale: str = "landmark") -> dict[str, np.ndarray]:
    """summarize's GPS clusters at one scale: ``cluster_id``, ``n_photos`` (K,) int64,
    ``lat_deg``, ``lon_deg`` (K,) float64, ``tags`` (K,) object (lists); empty without them."""
    r = summarize_readers.read_geo_clusters(store, scale)
    return {"cluster_id": np.array([x["cluster_id"] for x in r], np.int64),
            "n_photos": np.array([x["n_photos"] for x in r], np.int64),
            "lat_deg": np.array([x["lat_deg"] for x in r], np.float64),
            "lon_deg": np.array([x["lon_deg"] for x in r], np.float64),
            "tags": np.array([list(x["tags"]) for x in r] + [None], object)[:-1]}


# The counter of a stage's run that says how much new work it did: 0 in a resume that found
# everything done (the rows it reports were made by an earlier run).
WORK_COUNTERS = {"ingest": "new_images", "extract": "images", "retrieve": "queries", "match": "pairs",
                 "summarize": "places_done", "describe": "described", "reconstruct": "registered"}


def did_work(stage: str, counts: dict) -> bool:
    """Whether a finished run of ``stage`` did work (False: a resume that skipped it all, or a
    vocabulary reused as it was)."""
    if stage == "vocab":
        return not counts.get("reused") or bool(counts.get("new_photos"))
    key = WORK_COUNTERS.get(stage)
    return key is None or key not in counts or bool(counts[key])


def last_work_runs(runs: list[tuple]) -> dict[str, tuple]:
    """Per stage, the run a person wants to see: the last one that did the work.

    Parameters
    ----------
    runs : ``(run_id, stage, status, seconds, counts)`` in run order (``counts`` a dict)

    Returns
    -------
    dict stage -> ``(status, seconds, resumed)``: the last run that did work, or failed or was
    cut short (that is news too), else the last run; ``resumed`` counts the later runs that
    found nothing to do.
    """
    out: dict[str, tuple] = {}
    for _, stage, status, sec, counts in runs:
        if status != "ok" or did_work(stage, counts or {}) or stage not in out:
            out[stage] = (status, sec, 0)
        else:
            st, s0, n = out[stage]
            out[stage] = (st, s0, n + 1)
    return out


def stage_counts(store: Store) -> list[dict]:
    """One row per pipeline stage: ``stage``, ``what``, ``rows`` (None when the table is
    absent), ``seconds`` and ``status`` of the last run that did its work (None when never
    run; :func:`last_work_runs`) and ``resumed``, the later runs that found nothing to do."""
    tables = row_counts(store)
    last = last_work_runs([(r["run_id"], r["stage"], r["status"], r["seconds"], r["counts"])
                           for r in read_runs(store, newest_first=False)])
    out = []
    for stage, table, what in STAGES:
        row = {"stage": stage, "what": what, "rows": tables.get(table), "extra": None, **_last(last, stage)}
        if table == "matches" and table in tables:
            row.update(what="pairs matched / verified", extra=count_matches(store, verified_only=True))
        elif table == "tracks" and table in tables:
            row.update(what="tracks", rows=count_tracks(store))
        elif table == "reconstructions" and table in tables:
            row.update(what="models / photos registered", extra=count_registered_images(store))
        out.append(row)
    return out


def _last(last: dict[str, tuple], stage: str) -> dict:
    st, sec, resumed = last.get(stage, (None, None, 0))
    return {"status": st, "seconds": sec, "resumed": resumed}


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
    rows = read_component_table(store, places_only=True)
    if not rows:
        return []
    photos = read_photos(store) if photos is None else photos
    models = read_models(store) if models is None else models
    canon = read_canonical_views(store)
    summ = read_place_summaries(store)
    reg = registered_per_component(store)
    by_comp: dict[int, list[dict]] = {}
    for m in models:
        by_comp.setdefault(int(m["component_id"]), []).append(m)
    places = []
    for row in rows:
        cid, n, is_place, status = row["component_id"], row["n_images"], row["is_place"], row["status"]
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
    pts = read_points3d(store, rid)
    cams = read_model_cameras(store, rid)
    ids, cfw = cams["image_id"], cams["cam_from_world"]
    camera = {k: cams[k] for k in ("width", "height", "focal_px", "cx_px", "cy_px")}
    comps = read_components(store)
    comp_ids = comps["image_id"][comps["component_id"] == int(info["component_id"])]
    reasons: dict[int, str] = {}
    missing = np.setdiff1d(comp_ids, ids)
    if len(missing):
        reg = read_registrations(store, missing.tolist())
        other: dict[int, int] = {}
        for i, r in zip(reg["image_id"].tolist(), reg["reconstruction_id"].tolist(), strict=True):
            if r != rid:
                other.setdefault(i, r)  # by photo then model: the first is the smallest id
        why = read_unregistered(store, missing.tolist())
        for i in missing.tolist():
            reasons[i] = f"in model {other[i]}" if i in other else str(why.get(i, "not registered"))
    nb = read_verified_pairs(store, comp_ids.tolist())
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
    return ModelView(rid, info, pts["xyz"], pts["rgb"], pts["error_px"], pts["n_obs"], ids, cfw, camera,
                     comp_ids, reasons, neighbours, gps_enu)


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
