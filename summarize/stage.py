"""`placemine summarize`: the store adapter around the pure cores.

Reads the places (image-graph components of >= 3 photos) with what their photos see (3D points
of the place's models, tracks of verified matches for photos outside a model), the photos'
EXIF time, camera, GPS and tags, and writes ``view_clusters``, ``canonical_views``,
``place_summaries``, ``geo_clusters`` and ``image_geo_clusters``.

Places go through the one stage runner (:func:`index.stage.run_chunked`): a place's inputs
are read a chunk of places at a time, the pure :func:`summarize_place_work` summarizes it, and
every chunk of places commits in one transaction with the state it was computed from (``place_summaries.state_hash``: settings, the photos of the place and their
poses), so an interrupted run resumes with the places not done,
a rerun on unchanged inputs writes nothing, and a place whose inputs changed is redone. The
collection-wide parts (tag frequencies, ranks, links to geo clusters) are recomputed in a last
transaction; everything is deterministic, so a rerun gives the same tables.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import pyarrow as pa

from index.config import setting
from index.stage import Chunks, Execution, Progress, run_chunked
from index.store import Store, config_hash
from summarize import schema
from summarize.canonical import CanonicalConfig, summarize_place, visibility_matrix
from summarize.geo import CITY_KM, LANDMARK_KM, mean_shift_gps, median_position
from summarize.kinds import KindConfig, cluster_kinds
from summarize.places import RANK_KEYS, place_counts, rank_places
from summarize.tags import TagConfig, distinctive_tags

SCALES = ("landmark", "city")
_POINT_SHIFT = np.int64(1) << np.int64(40)  # (reconstruction_id, point3d_id) -> one int64


@dataclass(frozen=True)
class SummarizeConfig:
    """Settings of ``placemine summarize``.

    Parameters
    ----------
    canonical : CanonicalConfig
        ``alpha``, ``beta`` of the canonical-view objective.
    tags : TagConfig
    kinds : KindConfig
        Object or event of each place and landmark cluster (Quack et al. 2008).
    landmark_km, city_km : float
        Mean-shift bandwidths of the two geo-cluster scales (Crandall et al.: 100 m, 50 km).
    rank_by : str
        ``sessions`` (distinct (day, camera), the default), ``photos``, ``days`` or ``cameras``.
    chunk_photos : int
        Photos of places summarized per committed chunk.
    """

    canonical: CanonicalConfig = field(default_factory=CanonicalConfig)
    tags: TagConfig = field(default_factory=TagConfig)
    kinds: KindConfig = field(default_factory=KindConfig)
    landmark_km: float = setting(LANDMARK_KM, "Mean-shift bandwidth of landmark-scale GPS clusters.", min=0,
                                 min_open=True)
    city_km: float = setting(CITY_KM, "Mean-shift bandwidth of city-scale GPS clusters.", min=0, min_open=True)
    rank_by: str = setting("sessions", "Rank places by distinct (day, camera) sessions, photos, days or cameras.",
                           choices=RANK_KEYS)
    chunk_photos: int = setting(4000, "Photos of places summarized per committed chunk.", flags=("--chunk",), min=1)

    def validate(self) -> None:
        self.canonical.validate()
        self.kinds.validate()
        if not (self.landmark_km > 0 and self.city_km > 0):
            raise ValueError("geo-cluster bandwidths must be > 0")
        if self.rank_by not in RANK_KEYS:
            raise ValueError(f"rank by one of {', '.join(RANK_KEYS)}, not {self.rank_by!r}")
        if self.tags.top_k < 0 or self.tags.min_photos < 1:
            raise ValueError("top_k must be >= 0 and min_photos >= 1")


def _digest(*parts) -> str:
    h = hashlib.blake2b(digest_size=10)
    for p in parts:
        h.update(p.tobytes() if isinstance(p, np.ndarray) else json.dumps(p, sort_keys=True, default=str).encode())
        h.update(b"|")
    return h.hexdigest()


def _place_states(cfg: SummarizeConfig, comp_ids, starts, ends, p_img: np.ndarray, poses: dict) -> dict:
    """State of every place: settings, its photos and their poses (model id + pose).

    A place is redone when any of these change (a new reconstruction moves every pose, a new
    photo joins it); the collection-wide columns are recomputed on every run anyway.
    """
    base = config_hash(asdict(cfg.canonical))
    order = np.argsort(poses["image_id"], kind="stable")
    pimg = poses["image_id"][order]
    prec = np.column_stack([poses["reconstruction_id"][order].astype(np.float64),
                            np.round(poses["cam_from_world"][order], 9)]) if len(pimg) else np.zeros((0, 8))
    out = {}
    for c, s, e in zip(comp_ids, starts, ends, strict=True):
        ids = p_img[s:e]
        lo, hi = np.searchsorted(pimg, ids[0]), np.searchsorted(pimg, ids[-1], side="right")
        sel = lo + np.flatnonzero(np.isin(pimg[lo:hi], ids))
        out[int(c)] = _digest(base, ids, pimg[sel], prec[sel])
    return out


# --- inputs ------------------------------------------------------------------------------------


@dataclass
class _Photos:
    image_id: np.ndarray      # (N,) int64, sorted
    path: np.ndarray          # (N,) object
    lat_deg: np.ndarray       # (N,) float64, NaN without GPS
    lon_deg: np.ndarray
    day: np.ndarray           # (N,) int64 days since 1970, -1 unknown
    camera: np.ndarray        # (N,) int64 index of (make, model), -1 unknown
    t_days: np.ndarray        # (N,) float64 days since 1970 of the EXIF time, NaN unknown
    photographer: np.ndarray  # (N,) int64 index of the photographer (Artist, serial, camera), -1 unknown

    def rows(self, image_ids: np.ndarray) -> np.ndarray:
        return np.searchsorted(self.image_id, image_ids)


def _read_photos(store: Store) -> _Photos:
    from index.images import read_images

    im = read_images(store, columns=["path", "lat_deg", "lon_deg", "taken_at", "make", "model", "artist",
                                     "camera_serial"])
    taken = np.asarray(im["taken_at"]).astype("datetime64[us]")
    day = np.where(np.isnat(taken), -1, taken.astype("datetime64[D]").astype(np.int64))
    t_days = np.where(np.isnat(taken), np.nan, taken.astype(np.int64) / 86400e6)
    cams = [None if (a is None and b is None) else f"{a or ''}\x1f{b or ''}" for a, b in
            zip(im["make"].tolist(), im["model"].tolist(), strict=True)]
    names = sorted({c for c in cams if c is not None})
    cam_idx = {c: i for i, c in enumerate(names)}
    camera = np.array([-1 if c is None else cam_idx[c] for c in cams], np.int64)
    # A photographer is the EXIF Artist where written, else the camera body's serial number,
    # else the camera model (the weakest proxy: many people own one model).
    who = [f"a\x1f{a}" if a else (f"s\x1f{m}\x1f{s}" if s else (None if c is None else f"c\x1f{c}"))
           for a, s, m, c in zip(im["artist"].tolist(), im["camera_serial"].tolist(), im["make"].tolist(), cams,
                                 strict=True)]
    who_idx = {k: i for i, k in enumerate(sorted({k for k in who if k is not None}))}
    photographer = np.array([-1 if k is None else who_idx[k] for k in who], np.int64)
    return _Photos(image_id=np.asarray(im["image_id"], np.int64), path=im["path"],
                   lat_deg=np.asarray(im["lat_deg"], np.float64), lon_deg=np.asarray(im["lon_deg"], np.float64),
                   day=day.astype(np.int64), camera=camera, t_days=t_days.astype(np.float64),
                   photographer=photographer)


def _place_visibility(image_ids: np.ndarray, obs: dict, trk: dict, track_point: tuple) -> tuple:
    """Visibility matrix of one place's photos (sorted ``image_ids``) and which are in a model.

    Registered photos see the 3D points they observe; a photo outside every model sees its
    tracks, a track that became a 3D point counting as that point, so both kinds of photos
    share one space. ``track_point`` is ``(sorted track ids, their point keys)``.
    """
    n = len(image_ids)
    pos_obs = np.searchsorted(image_ids, obs["image_id"])
    in_model = np.zeros(n, bool)
    in_model[pos_obs] = True
    pkey = obs["reconstruction_id"] * _POINT_SHIFT + obs["point3d_id"]
    pos_t = np.searchsorted(image_ids, trk["image_id"])
    t_id = trk["track_id"]
    tr_sorted, tr_key = track_point
    if len(tr_sorted) and len(t_id):
        j = np.minimum(np.searchsorted(tr_sorted, t_id), len(tr_sorted) - 1)
        tkey = np.where(tr_sorted[j] == t_id, tr_key[j], -(t_id + 1))
    else:
        tkey = -(t_id + 1)
    rows = np.concatenate([pos_obs, pos_t])
    _, cols = np.unique(np.concatenate([pkey, tkey]), return_inverse=True)
    return visibility_matrix(rows, cols.reshape(-1), n), in_model


def _fallback(image_ids: np.ndarray, matches: dict) -> np.ndarray:
    """Each photo's strongest verified match inside the place (index into image_ids), else -1."""
    n = len(image_ids)
    out = np.full(n, -1, np.int64)
    if len(matches["image_id_a"]) == 0 or n == 0:
        return out
    a, b, w = matches["image_id_a"], matches["image_id_b"], matches["n_inliers"]
    ia = np.minimum(np.searchsorted(image_ids, a), n - 1)
    ib = np.minimum(np.searchsorted(image_ids, b), n - 1)
    ok = (image_ids[ia] == a) & (image_ids[ib] == b)
    ia, ib, w = ia[ok], ib[ok], w[ok]
    src = np.concatenate([ia, ib])
    dst = np.concatenate([ib, ia])
    ww = np.concatenate([w, w])
    order = np.lexsort((dst, -ww, src))
    src, dst = src[order], dst[order]
    first = np.unique(src, return_index=True)[1]
    out[src[first]] = dst[first]
    return out


# --- the stage ---------------------------------------------------------------------------------


@dataclass
class PlaceWork:
    """What summarizing one place needs, as arrays (the stage runner's work item).

    Attributes
    ----------
    component_id : int
    image_ids : (n,) int64, sorted, the place's photos
    obs : dict ``image_id, reconstruction_id, point3d_id`` (M,) int64, observations of the
        photos in a model
    trk : dict ``image_id, track_id`` (T,) int64, tracks of the photos outside every model
    track_point : (sorted track ids, their point keys), tracks that became 3D points
    matches : dict ``image_id_a, image_id_b, n_inliers`` of verified matches, or None when
        every photo sees something (only a photo that sees nothing falls back to its strongest
        verified match)
    day, camera : (n,) int64, the photos' day (days since 1970, -1 unknown) and camera index
    canonical : CanonicalConfig
    """

    component_id: int
    image_ids: np.ndarray
    obs: dict
    trk: dict
    track_point: tuple
    matches: dict | None
    day: np.ndarray
    camera: np.ndarray
    canonical: CanonicalConfig


def summarize_place_work(work: PlaceWork) -> dict:
    """The stage's task (pure): view clusters, canonical views and counts of one place.

    Returns
    -------
    dict
        ``component_id, image_ids, vc`` (:class:`summarize.canonical.ViewClusters`),
        ``n_photos, n_days, n_cameras, n_sessions, n_registered``.
    """
    image_ids = work.image_ids
    vis, registered = _place_visibility(image_ids, work.obs, work.trk, work.track_point)
    seen = np.diff(vis.indptr) > 0
    fallback = None if seen.all() else _fallback(image_ids, work.matches)
    vc = summarize_place(vis, work.canonical, fallback=fallback)
    pc = place_counts(np.zeros(len(image_ids), np.int64), work.day, work.camera, 1)
    return {"component_id": work.component_id, "image_ids": image_ids, "vc": vc,
            "n_photos": int(pc.n_photos[0]), "n_days": int(pc.n_days[0]),
            "n_cameras": int(pc.n_cameras[0]), "n_sessions": int(pc.n_sessions[0]),
            "n_registered": int(registered.sum())}


class SummarizeError(RuntimeError):
    """Places that could not be summarized (the others are stored; a rerun retries these)."""


def run_summarize(store: Store, cfg: SummarizeConfig = SummarizeConfig(), progress: Progress = False) -> dict:
    """Summarize every place of the collection and cluster the photos' GPS.

    Places go through the stage runner (:func:`index.stage.run_chunked`): their inputs are
    read from the store a chunk of places at a time, each place is summarized by the pure
    :func:`summarize_place_work`, and every ``cfg.chunk_photos`` photos the finished places
    are committed in one transaction, so an interrupted run resumes with the places not done.

    Parameters
    ----------
    store : Store
        Open for writing; ``reconstruct`` has run (places without models are summarized
        from their tracks; without components there are only geo clusters).
    cfg : SummarizeConfig
    progress : bool or callable
        A progress bar on stderr, or a callback given the photos summarized (see
        :class:`index.stage.ProgressBar`).

    Returns
    -------
    dict
        ``places``, ``places_done`` (this run), ``places_kept`` (unchanged since the last run),
        ``canonical_views``, ``photos_in_places``, ``geo_clusters`` {scale: clusters},
        ``seconds``.

    Raises
    ------
    SummarizeError
        A place's summary failed; the other places are stored and the run is recorded as
        failed.
    """
    from sfm import read_camera_geopositions, read_components, read_poses

    cfg.validate()
    schema.ensure(store)
    t0 = time.perf_counter()
    with store.run("summarize", asdict(cfg)) as run:
        counts = run.counts  # stored by store.run when the block ends (ok) or raises (failed)
        counts.update({"places": 0, "places_done": 0, "places_kept": 0, "canonical_views": 0,
                       "photos_in_places": 0})
        photos = _read_photos(store)
        counts["geo_clusters"] = _geo_clusters(store, photos, cfg)
        comp = read_components(store)
        place = comp["is_place"]
        p_img, p_comp = comp["image_id"][place], comp["component_id"][place]
        order = np.lexsort((p_img, p_comp))
        p_img, p_comp = p_img[order], p_comp[order]
        comp_ids, starts = np.unique(p_comp, return_index=True)
        ends = np.append(starts[1:], len(p_comp)) if len(starts) else np.zeros(0, np.int64)
        poses = read_poses(store)
        states = _place_states(cfg, comp_ids, starts, ends, p_img, poses)
        counts["places"] = len(comp_ids)
        counts["photos_in_places"] = int(len(p_img))
        # Drop summaries of places that are gone or whose inputs changed.
        have = dict(store.con.execute("SELECT component_id, state_hash FROM place_summaries").fetchall())
        stale = [c for c, h in have.items() if states.get(int(c)) != h]
        if stale:
            _delete_places(store, stale)
        todo = [i for i, c in enumerate(comp_ids) if int(c) not in have or int(c) in stale]
        counts["places_kept"] = len(comp_ids) - len(todo)
        posed = np.unique(poses["image_id"])
        matches: dict = {}

        def get_matches() -> dict:
            if not matches:  # only when a photo sees nothing: its strongest verified match
                from sfm.match import read_matches

                matches.update(read_matches(store, verified_only=True, with_inliers=False))
            return matches

        def work():
            # inputs are read a chunk of places at a time, so memory follows the chunk
            for chunk in _chunks(todo, ends - starts, cfg.chunk_photos):
                for (i, ids), obs, trk, tp in _chunk_inputs(store, chunk, starts, ends, p_img, posed):
                    # a photo sees something iff it has an observation or a track (its row of the
                    # visibility matrix is not empty)
                    sees = np.isin(ids, np.concatenate([obs["image_id"], trk["image_id"]]))
                    rows = photos.rows(ids)
                    yield PlaceWork(int(comp_ids[i]), ids, obs, trk, tp, None if sees.all() else get_matches(),
                                    photos.day[rows], photos.camera[rows], cfg.canonical)

        errors: list[str] = []

        def write(done: list, failed: list) -> dict:
            if done:
                _write_places(store, [r for _, r in done], states)
            errors.extend(f"place {w.component_id}: {err.message}" for w, err in failed)
            return {"places_done": len(done), "places_failed": len(failed)}

        # In this process (one worker): a place's inputs are large arrays read from the store
        # and its summary takes ~1 s per 1,000 photos (bench/summarize_speed.py), so shipping
        # them to worker processes would cost about what it saves.
        places = Chunks(work(), summarize_place_work, write, chunk=cfg.chunk_photos,
                        total=int(sum(ends[i] - starts[i] for i in todo)), unit="photo",
                        weight=lambda w: len(w.image_ids))
        run_chunked(store, run, places, Execution(workers=1, progress=progress))
        if errors:
            raise SummarizeError(f"{len(errors)} place(s) could not be summarized (rerun to retry them): "
                                 + "; ".join(errors[:3]))
        counts.pop("places_failed", None)
        geo = read_camera_geopositions(store)
        counts["events"] = _finalize(store, photos, geo, cfg)
        counts["canonical_views"] = int(store.con.execute("SELECT count(*) FROM canonical_views").fetchall()[0][0])
        counts["seconds"] = round(time.perf_counter() - t0, 3)
    return dict(counts)


def _chunks(todo: list[int], sizes: np.ndarray, max_photos: int):
    chunk, n = [], 0
    for i in todo:
        if chunk and n + int(sizes[i]) > max_photos:
            yield chunk
            chunk, n = [], 0
        chunk.append(i)
        n += int(sizes[i])
    if chunk:
        yield chunk


def _split_by_place(d: dict, place_of_image: tuple, n_places: int) -> list[dict]:
    """Rows of a reader's columns split by the place of their image_id."""
    img_sorted, place = place_of_image
    if len(d["image_id"]) == 0:
        return [d] * n_places
    if n_places == 1:
        return [d]
    k = place[np.searchsorted(img_sorted, d["image_id"])]
    order = np.argsort(k, kind="stable")
    bounds = np.searchsorted(k[order], np.arange(n_places + 1))
    return [{c: v[order[bounds[j]:bounds[j + 1]]] for c, v in d.items()} for j in range(n_places)]


def _chunk_inputs(store: Store, chunk: list[int], starts, ends, p_img: np.ndarray, posed: np.ndarray):
    """Per place of the chunk: ``((index, image ids), observations, tracks, track_point)``.

    Observations are read for the photos in a model, tracks only for the photos outside
    every model (most photos of a place are in its model, and their tracks are not needed).
    """
    from sfm import read_observations, read_point_tracks
    from sfm.tracks import read_tracks

    ids = [p_img[starts[i]:ends[i]] for i in chunk]
    all_ids = np.concatenate(ids)
    place = np.concatenate([np.full(len(x), j) for j, x in enumerate(ids)])
    order = np.argsort(all_ids)
    key = (all_ids[order], place[order])
    reg = np.isin(all_ids, posed)
    obs = read_observations(store, all_ids[reg].tolist())
    trk = read_tracks(store, all_ids[~reg].tolist()) if (~reg).any() else {
        "track_id": np.zeros(0, np.int64), "image_id": np.zeros(0, np.int64)}
    if len(trk["track_id"]):
        pt = read_point_tracks(store, np.unique(trk["track_id"]).tolist())
        tr, first = np.unique(pt["track_id"], return_index=True)
        track_point = (tr, pt["reconstruction_id"][first] * _POINT_SHIFT + pt["point3d_id"][first])
    else:
        track_point = (np.zeros(0, np.int64), np.zeros(0, np.int64))
    obs_by = _split_by_place(obs, key, len(chunk))
    trk_by = _split_by_place({"image_id": trk["image_id"], "track_id": trk["track_id"]}, key, len(chunk))
    for j, i in enumerate(chunk):
        yield (i, ids[j]), obs_by[j], trk_by[j], track_point


def _delete_places(store: Store, component_ids: list[int]) -> None:
    ids = pa.table({"c": pa.array([int(c) for c in component_ids], pa.int32())})
    store.con.register("_stale", ids)
    try:
        with store.transaction():
            for t in ("view_clusters", "canonical_views", "place_summaries"):
                store.con.execute(f"DELETE FROM {t} WHERE component_id IN (SELECT c FROM _stale)")
    finally:
        store.con.unregister("_stale")


def _write_places(store: Store, rows: list[dict], states: dict) -> None:
    """One chunk of places, inside the stage runner's transaction of the chunk (location,
    tags and rank follow in _finalize)."""
    vc_img, vc_comp, vc_can, vc_sim = [], [], [], []
    cv_comp, cv_rank, cv_img, cv_size, cv_gain = [], [], [], [], []
    for r in rows:
        ids, vc, c = r["image_ids"], r["vc"], r["component_id"]
        vc_img.append(ids)
        vc_comp.append(np.full(len(ids), c))
        vc_can.append(ids[vc.canonical])
        vc_sim.append(vc.similarity)
        k = len(vc.ranked_views)
        cv_comp.append(np.full(k, c))
        cv_rank.append(np.arange(1, k + 1))
        cv_img.append(ids[vc.ranked_views])
        cv_size.append(vc.cluster_size)
        cv_gain.append(vc.gains)

    def i32(parts):
        return pa.array(np.concatenate(parts).astype(np.int32))

    store.insert_arrow("view_clusters", {
        "image_id": i32(vc_img), "component_id": i32(vc_comp),
        "canonical_image_id": i32(vc_can), "similarity": np.concatenate(vc_sim).astype(np.float64)})
    store.insert_arrow("canonical_views", {
        "component_id": i32(cv_comp), "rank": i32(cv_rank), "image_id": i32(cv_img),
        "cluster_size": i32(cv_size), "gain": np.concatenate(cv_gain).astype(np.float64)})
    store.insert_arrow("place_summaries", {
        "component_id": pa.array([r["component_id"] for r in rows], pa.int32()),
        "rank": pa.array([None] * len(rows), pa.int32()),
        **{k: pa.array([r[k] for r in rows], pa.int32())
           for k in ("n_photos", "n_days", "n_cameras", "n_sessions", "n_registered")},
        "n_canonical": pa.array([len(r["vc"].ranked_views) for r in rows], pa.int32()),
        "lat_deg": pa.array([None] * len(rows), pa.float64()),
        "lon_deg": pa.array([None] * len(rows), pa.float64()),
        "location_source": pa.array([None] * len(rows), pa.string()),
        "landmark_cluster_id": pa.array([None] * len(rows), pa.int32()),
        "city_cluster_id": pa.array([None] * len(rows), pa.int32()),
        "tags": pa.array([None] * len(rows), pa.list_(pa.string())),
        "tag_scores": pa.array([None] * len(rows), pa.list_(pa.float64())),
        "state_hash": [states[r["component_id"]] for r in rows]})


def _tag_arrays(store: Store, photos: _Photos) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(photo row, tag index) pairs and the tag vocabulary (sorted)."""
    from index.images import read_image_tags

    t = read_image_tags(store)
    if len(t["tag"]) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, object)
    vocab, tag_idx = np.unique(t["tag"].astype(str), return_inverse=True)
    rows = photos.rows(t["image_id"])
    ok = (rows < len(photos.image_id)) & (photos.image_id[np.minimum(rows, len(photos.image_id) - 1)] == t["image_id"])
    return rows[ok], tag_idx.reshape(-1)[ok], vocab.astype(object)


def _geo_clusters(store: Store, photos: _Photos, cfg: SummarizeConfig) -> dict:
    """Mean-shift of the photos' GPS at both scales (recomputed only when GPS or settings change)."""
    gps = np.isfinite(photos.lat_deg) & np.isfinite(photos.lon_deg)
    ids = photos.image_id[gps]
    lat, lon = photos.lat_deg[gps], photos.lon_deg[gps]
    state = _digest([cfg.landmark_km, cfg.city_km], ids, lat, lon)
    old = store.con.execute("SELECT state_hash FROM summarize_state WHERE key = 'geo'").fetchall()
    if old and old[0][0] == state:
        return dict(store.con.execute("SELECT scale, count(*) FROM geo_clusters GROUP BY scale "
                                      "ORDER BY scale").fetchall())
    out = {}
    tables = []
    for scale, bw in (("landmark", cfg.landmark_km), ("city", cfg.city_km)):
        gc = mean_shift_gps(lat, lon, bw)
        k = len(gc.n_photos)
        out[scale] = k
        tables.append((scale, bw, gc))
    with store.transaction():
        store.con.execute("DELETE FROM geo_clusters")
        store.con.execute("DELETE FROM image_geo_clusters")
        for scale, bw, gc in tables:
            k = len(gc.n_photos)
            store.insert_arrow("geo_clusters", {
                "scale": [scale] * k, "cluster_id": pa.array(np.arange(k, dtype=np.int32)),
                "lat_deg": gc.lat_deg, "lon_deg": gc.lon_deg,
                "n_photos": pa.array(gc.n_photos.astype(np.int32)), "radius_m": gc.radius_m,
                "bandwidth_km": np.full(k, bw), "tags": pa.array([None] * k, pa.list_(pa.string())),
                "tag_scores": pa.array([None] * k, pa.list_(pa.float64()))})
            store.insert_arrow("image_geo_clusters", {
                "image_id": pa.array(ids.astype(np.int32)), "scale": [scale] * len(ids),
                "cluster_id": pa.array(gc.labels.astype(np.int32))})
        store.con.execute("INSERT OR REPLACE INTO summarize_state VALUES ('geo', ?)", [state])
    return out


def _majority(labels_of_photo: np.ndarray) -> int | None:
    v = labels_of_photo[labels_of_photo >= 0]
    if len(v) == 0:
        return None
    u, c = np.unique(v, return_counts=True)
    return int(u[np.lexsort((u, -c))[0]])


def kind_inputs(store: Store) -> dict:
    """What :func:`summarize.kinds.cluster_kinds` reads of every photo, as the stage reads it.

    Returns
    -------
    dict
        ``image_id``, ``path`` (N,), ``t_days`` (N,) float64 (NaN undated), ``photographer``
        (N,) int64 (-1 unknown), ``tag_photo``, ``tag_id`` (M,) int64 (rows into the photos)
        and ``vocab`` (T,) object.
    """
    photos = _read_photos(store)
    t_rows, t_idx, vocab = _tag_arrays(store, photos)
    return {"image_id": photos.image_id, "path": photos.path, "t_days": photos.t_days,
            "photographer": photos.photographer, "tag_photo": t_rows, "tag_id": t_idx, "vocab": vocab}


def _kinds_table(scope: str, ids: np.ndarray, kinds) -> pa.Table:
    """``place_kinds`` rows of one scope ('place' or 'landmark')."""
    start = np.asarray(kinds.window_start_days) * 86400e6
    return pa.table({
        "scope": [scope] * len(ids), "id": pa.array(np.asarray(ids).astype(np.int32)),
        "kind": pa.array(list(kinds.kind), pa.string()), "n_photos": pa.array(kinds.n_photos.astype(np.int32)),
        "n_dated": pa.array(kinds.n_dated.astype(np.int32)),
        "window_share": pa.array(kinds.window_share, pa.float64(), from_pandas=True),
        "window_start": pa.array([None if np.isnan(s) else int(s) for s in start], pa.timestamp("us")),
        "window_photos": pa.array(kinds.window_photos.astype(np.int32)),
        "n_days": pa.array(kinds.n_days.astype(np.int32)),
        "n_photographers": pa.array(kinds.n_photographers.astype(np.int32)),
        "window_photographers": pa.array(kinds.window_photographers.astype(np.int32)),
        "event_tags": pa.array(kinds.event_tags, pa.list_(pa.string())),
        "event_tag_share": pa.array(kinds.event_tag_share, pa.float64())})


def _finalize(store: Store, photos: _Photos, geo: dict, cfg: SummarizeConfig) -> int:
    """Collection-wide columns: location, geo-cluster links, distinctive tags, ranks, and the
    kind (object or event) of every place and landmark cluster. Returns the places that are events."""
    vc = store.query_df("SELECT image_id, component_id FROM view_clusters ORDER BY component_id, image_id")
    ps = store.query_df("SELECT component_id, n_photos, n_days, n_cameras, n_sessions "
                        "FROM place_summaries ORDER BY component_id")
    comp_ids = np.asarray(ps["component_id"], np.int64)
    n_places = len(comp_ids)
    n = len(photos.image_id)
    place_of = np.full(n, -1, np.int64)
    rows = photos.rows(np.asarray(vc["image_id"], np.int64))
    place_of[rows] = np.searchsorted(comp_ids, np.asarray(vc["component_id"], np.int64))
    # geo-cluster label of every photo, per scale
    glab = {}
    for scale in SCALES:
        g = store.query_df("SELECT image_id, cluster_id FROM image_geo_clusters WHERE scale = ?", [scale])
        lab = np.full(n, -1, np.int64)
        lab[photos.rows(np.asarray(g["image_id"], np.int64))] = np.asarray(g["cluster_id"], np.int64)
        glab[scale] = lab
    # location: geo-registered camera centres, else the photos' GPS
    geo_lat = np.full(n, np.nan)
    geo_lon = np.full(n, np.nan)
    if len(geo["image_id"]):
        r = photos.rows(geo["image_id"])
        geo_lat[r], geo_lon[r] = geo["lat_deg"], geo["lon_deg"]
    t_rows, t_idx, vocab = _tag_arrays(store, photos)
    place_tags = distinctive_tags(place_of, t_rows, t_idx, vocab, n_places, cfg.tags)
    by_place = np.argsort(place_of, kind="stable")
    bounds = np.searchsorted(place_of[by_place], np.arange(n_places + 1))
    out = {k: [] for k in ("lat", "lon", "src", "lm", "city")}
    for k in range(n_places):
        members = by_place[bounds[k]:bounds[k + 1]]
        la, lo = median_position(geo_lat[members], geo_lon[members])
        src = "model"
        if not np.isfinite(la):
            la, lo = median_position(photos.lat_deg[members], photos.lon_deg[members])
            src = "gps" if np.isfinite(la) else None
        out["lat"].append(la if np.isfinite(la) else None)
        out["lon"].append(lo if np.isfinite(lo) else None)
        out["src"].append(src)
        out["lm"].append(_majority(glab["landmark"][members]))
        out["city"].append(_majority(glab["city"][members]))
    from summarize.places import PlaceCounts

    pc = PlaceCounts(*(np.asarray(ps[k], np.int64) for k in ("n_photos", "n_days", "n_cameras", "n_sessions")))
    rank = rank_places(pc, comp_ids, cfg.rank_by) if n_places else np.zeros(0, np.int64)
    upd = pa.table({
        "component_id": pa.array(comp_ids.astype(np.int32)), "rank": pa.array(rank.astype(np.int32)),
        "lat_deg": pa.array(out["lat"], pa.float64()), "lon_deg": pa.array(out["lon"], pa.float64()),
        "location_source": pa.array(out["src"], pa.string()),
        "landmark_cluster_id": pa.array(out["lm"], pa.int32()),
        "city_cluster_id": pa.array(out["city"], pa.int32()),
        "tags": pa.array([[t for t, _ in tt] for tt in place_tags], pa.list_(pa.string())),
        "tag_scores": pa.array([[round(s, 6) for _, s in tt] for tt in place_tags], pa.list_(pa.float64()))})
    geo_tags = {}
    for scale in SCALES:
        k = int(glab[scale].max(initial=-1)) + 1
        geo_tags[scale] = distinctive_tags(glab[scale], t_rows, t_idx, vocab, k, cfg.tags)
    gtab = pa.table({
        "scale": [s for s in SCALES for _ in geo_tags[s]],
        "cluster_id": pa.array([i for s in SCALES for i in range(len(geo_tags[s]))], pa.int32()),
        "tags": pa.array([[t for t, _ in tt] for s in SCALES for tt in geo_tags[s]], pa.list_(pa.string())),
        "tag_scores": pa.array([[round(x, 6) for _, x in tt] for s in SCALES for tt in geo_tags[s]],
                               pa.list_(pa.float64()))})
    kinds = cluster_kinds(place_of, photos.t_days, photos.photographer, (t_rows, t_idx, vocab), n_places, cfg.kinds)
    n_lm = int(glab["landmark"].max(initial=-1)) + 1
    lm_kinds = cluster_kinds(glab["landmark"], photos.t_days, photos.photographer, (t_rows, t_idx, vocab), n_lm,
                             cfg.kinds)
    store.con.register("_ps_upd", upd)
    store.con.register("_gc_upd", gtab)
    try:
        with store.transaction():
            store.con.execute("DELETE FROM place_kinds")
            store.insert_arrow("place_kinds", _kinds_table("place", comp_ids, kinds))
            store.insert_arrow("place_kinds", _kinds_table("landmark", np.arange(n_lm), lm_kinds))
            store.con.execute(
                "UPDATE place_summaries SET rank = u.rank, lat_deg = u.lat_deg, lon_deg = u.lon_deg, "
                "location_source = u.location_source, landmark_cluster_id = u.landmark_cluster_id, "
                "city_cluster_id = u.city_cluster_id, tags = u.tags, tag_scores = u.tag_scores "
                "FROM _ps_upd u WHERE place_summaries.component_id = u.component_id")
            store.con.execute(
                "UPDATE geo_clusters SET tags = u.tags, tag_scores = u.tag_scores FROM _gc_upd u "
                "WHERE geo_clusters.scale = u.scale AND geo_clusters.cluster_id = u.cluster_id")
    finally:
        store.con.unregister("_ps_upd")
        store.con.unregister("_gc_upd")
    return int(np.sum(kinds.kind == "event"))
