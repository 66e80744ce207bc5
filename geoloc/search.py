"""The geolocation database as arrays, the search over it and the answers (pure cores).

:class:`GeoDatabase` holds the photos geolocation searches (descriptors and positions, rows
aligned); :func:`locate_many` finds each query's scene neighbours with a fitted
:class:`~geoloc.knn.DescriptorIndex` and reads a position off them
(:func:`geoloc.locate.estimate_location`); :func:`compose_answer` turns one estimate into the
answer ``placemine geolocate`` prints; :func:`evaluate_split` scores held-out photos. The
choices around them are pure too: which positions count (:func:`merge_positions`), which rows
every descriptor kind has (:func:`common_image_ids`), which photos are held out
(:func:`holdout_mask`, :func:`match_query_paths`). The store adapters are in
:mod:`geoloc.stages`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from geoloc.calibrate import AutoConfig, UncertaintyModel, choose_scene, instance_estimate
from geoloc.geo import haversine_km, prior_position
from geoloc.knn import DescriptorIndex, IndexConfig
from geoloc.locate import (
    LocateConfig,
    chance_errors_within,
    estimate_location,
    evaluation_report,
    neighbours_for,
    sqrt_neighbours,
)

GEOLOC_METHODS = ("auto", "knn", "1nn")


@dataclass(frozen=True)
class GeolocConfig:
    """Search and estimation settings of ``placemine geolocate`` and ``geoloc-eval``.

    Attributes
    ----------
    index, locate : the scene-descriptor search and the kNN mean-shift
    method : 'auto' (default): the hierarchical answer (verified instance, else 1-NN when it
        stands out, else the kNN mode; :mod:`geoloc.calibrate`); 'knn' or '1nn': that scene
        estimate alone
    auto : the level choice and the uncertainty calibration
    """

    index: IndexConfig = field(default_factory=IndexConfig)
    locate: LocateConfig = field(default_factory=LocateConfig)
    method: str = "auto"
    auto: AutoConfig = field(default_factory=AutoConfig)

    def __post_init__(self):
        if self.method not in GEOLOC_METHODS:
            raise ValueError(f"unknown method {self.method!r}; choose one of {', '.join(GEOLOC_METHODS)}")


def method_label(method: str, cfg: GeolocConfig = GeolocConfig()) -> str:
    """What answered, in words, the same in `placemine geolocate` and `placemine query`.

    Parameters
    ----------
    method : 'instance', '1nn' or 'knn' (an answer's ``method``)
    cfg : the settings that answered (the kNN level is named by its estimator)
    """
    if method == "knn":
        how = "scale vote" if cfg.locate.estimator == "vote" else "mean-shift mode"
        return f"{how} of the k nearest scenes (kNN)"
    return {"instance": "verified instance match", "1nn": "nearest scene (1-NN)"}.get(method, method)


@dataclass
class GeoDatabase:
    """The photos geolocation searches: descriptors and positions, rows aligned.

    Attributes
    ----------
    image_ids : (N,) int64
    lat_deg, lon_deg : (N,) float64
    source : (N,) object, 'exif' / 'csv' (from ``images.gps_source``) or 'sfm' (injected)
    descriptors : dict kind -> (N, d) float32
    """

    image_ids: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    source: np.ndarray
    descriptors: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.image_ids)

    def subset(self, mask: np.ndarray) -> GeoDatabase:
        return GeoDatabase(self.image_ids[mask], self.lat_deg[mask], self.lon_deg[mask], self.source[mask],
                           {k: v[mask] for k, v in self.descriptors.items()})


def _valid(lat: float, lon: float) -> bool:
    return bool(np.isfinite(lat) and np.isfinite(lon) and abs(lat) <= 90 and abs(lon) <= 180)


def merge_positions(image_ids: Sequence[int], lat_deg: Sequence[float], lon_deg: Sequence[float],
                    gps_source: Sequence[object],
                    extra_positions: np.ndarray | Mapping[str, Sequence] | None = None) -> dict[int, tuple]:
    """Every known photo position: ``image_id -> (lat_deg, lon_deg, source)``.

    Photos' own GPS (valid coordinates only) comes first; ``extra_positions`` (camera centres
    of geo-registered reconstructions) fill in photos without GPS. A photo with neither is
    absent.

    Parameters
    ----------
    image_ids, lat_deg, lon_deg : (N,) int / float
        The photos' GPS (NaN where unknown).
    gps_source : (N,) object
        ``images.gps_source`` ('exif', 'csv'); anything else counts as 'exif'.
    extra_positions : (M, 3) float array of (image_id, lat_deg, lon_deg), or a dict of such
        columns, optional

    Returns
    -------
    dict int -> (float, float, str)
    """
    pos: dict[int, tuple] = {}
    for iid, la, lo, src in zip(list(image_ids), list(lat_deg), list(lon_deg), list(gps_source), strict=True):
        if _valid(la, lo):
            pos[int(iid)] = (float(la), float(lo), src if isinstance(src, str) else "exif")
    if extra_positions is not None:
        ex = extra_positions
        if isinstance(ex, Mapping):
            ex = np.column_stack([np.asarray(ex["image_id"], np.float64), np.asarray(ex["lat_deg"], np.float64),
                                  np.asarray(ex["lon_deg"], np.float64)])
        for iid, la, lo in np.asarray(ex, np.float64).reshape(-1, 3):
            if int(iid) not in pos and _valid(la, lo):
                pos[int(iid)] = (float(la), float(lo), "sfm")
    return pos


def common_image_ids(ids_per_kind: Iterable[np.ndarray], image_ids: Iterable[int] | None = None) -> np.ndarray:
    """The images that have every descriptor kind (and are among ``image_ids`` when given).

    Parameters
    ----------
    ids_per_kind : iterable of (M_k,) int
        The described images of each kind.
    image_ids : iterable of int, optional

    Returns
    -------
    (N,) int64, ascending
    """
    common = None
    for ids in ids_per_kind:
        ids = np.asarray(ids, np.int64)
        common = ids if common is None else np.intersect1d(common, ids)
    if common is None:
        common = np.zeros(0, np.int64)
    if image_ids is not None:
        common = np.intersect1d(common, np.asarray(list(image_ids), np.int64))
    return common


def build_geo_database(positions: Mapping[int, tuple], image_ids: np.ndarray, descriptors: dict[str, np.ndarray],
                       exclude_image_ids: Iterable[int] | None = None) -> GeoDatabase:
    """The described photos that have a position, minus ``exclude_image_ids``.

    Parameters
    ----------
    positions : dict image_id -> (lat_deg, lon_deg, source), see :func:`merge_positions`
    image_ids : (N,) int64, the described photos
    descriptors : dict kind -> (N, d) float32, rows aligned with ``image_ids``
    exclude_image_ids : photos left out (held-out queries, the query photo itself)
    """
    ids = np.asarray(image_ids, np.int64)
    keep = np.array([int(i) in positions for i in ids], bool) if len(ids) else np.zeros(0, bool)
    if exclude_image_ids is not None and len(ids):
        keep &= ~np.isin(ids, np.asarray(list(exclude_image_ids), np.int64))
    ids = ids[keep]
    lat = np.array([positions[int(i)][0] for i in ids], np.float64)
    lon = np.array([positions[int(i)][1] for i in ids], np.float64)
    src = np.array([positions[int(i)][2] for i in ids], object)
    return GeoDatabase(ids, lat, lon, src, {k: v[keep] for k, v in descriptors.items()})


def locate_many(index: DescriptorIndex, db: GeoDatabase, queries: dict[str, np.ndarray],
                cfg: GeolocConfig, chunk: int = 256, exclude_rows: np.ndarray | None = None) -> list[dict]:
    """Estimates (see :func:`geoloc.locate.estimate_location`) plus neighbour rows, per query.

    ``cfg.locate.k`` = None uses :func:`geoloc.locate.neighbours_for` of the database size.
    ``exclude_rows`` (database rows, e.g. the query photo itself) are never neighbours: the
    search asks for that many more and drops them, so the fitted index is reused as is.

    Parameters
    ----------
    index : DescriptorIndex fitted on ``db.descriptors``
    db : GeoDatabase
    queries : dict kind -> (Q, d) float32
    cfg : GeolocConfig
    chunk : queries searched at once
    exclude_rows : (E,) int, optional

    Returns
    -------
    list of Q dicts
        :func:`~geoloc.locate.estimate_location`'s keys plus ``rows`` ((k,) int64 database
        rows, nearest first) and ``dist`` ((k,) float32).
    """
    out = []
    n = len(next(iter(queries.values())))
    excl = np.unique(np.asarray(exclude_rows if exclude_rows is not None else [], np.int64))
    k = neighbours_for(cfg.locate, len(db) - len(excl))
    loc = dataclasses.replace(cfg.locate, k=k)
    window = min(k, sqrt_neighbours(len(db) - len(excl)))
    for s in range(0, n, chunk):
        q = {kk: v[s:s + chunk] for kk, v in queries.items()}
        dist, idx = index.search(q, k + len(excl))
        if len(excl):
            keep = ~np.isin(idx, excl)
            dist = np.stack([dr[kr][:k] for dr, kr in zip(dist, keep, strict=True)])
            idx = np.stack([ir[kr][:k] for ir, kr in zip(idx, keep, strict=True)])
        for r in range(len(dist)):
            ok = idx[r] >= 0
            est = estimate_location(db.lat_deg[idx[r][ok]], db.lon_deg[idx[r][ok]], dist[r][ok], loc)
            est["rows"] = idx[r][ok]
            est["dist"] = dist[r][ok]
            est["nn1_window"] = window
            out.append(est)
    return out


# --- the hierarchical answer ------------------------------------------------------------------

# Two photos at the same coordinates to 1e-5 degrees (~1 m) are one author's batch geotag (a
# Flickr upload placed on the map at once): a calibration photo never learns from its batch.
SAME_SPOT_DEG = 1e-5
# The calibration photos are one fixed sample of the database (the same model on a rerun).
CALIBRATION_SEED = 0


def _same_spot(lat_a, lon_a, lat_b, lon_b) -> np.ndarray:
    return (np.abs(np.asarray(lat_a) - np.asarray(lat_b)) < SAME_SPOT_DEG) & (
        np.abs(np.asarray(lon_a) - np.asarray(lon_b)) < SAME_SPOT_DEG)


def instance_level(links_of, pos: dict[int, tuple], exclude_ids=(), spot=None) -> tuple | None:
    """The instance level: (lat_deg, lon_deg, evidence) from verified neighbours with a
    position, or None.

    Parameters
    ----------
    links_of : (neighbour image_ids (m,) int64, inliers (m,) int64), or None
    pos : dict image_id -> (lat_deg, lon_deg)
    exclude_ids : image ids that may not answer (the photo itself)
    spot : (lat_deg, lon_deg) whose batch (photos at those exact coordinates) may not answer
    """
    if links_of is None:
        return None
    nb, inl = links_of
    sel = [j for j, i in enumerate(nb.tolist()) if i in pos and i not in exclude_ids]
    if spot is not None:
        sel = [j for j in sel if not _same_spot(pos[int(nb[j])][0], pos[int(nb[j])][1], *spot)]
    if not sel:
        return None
    lat = np.array([pos[int(nb[j])][0] for j in sel])
    lon = np.array([pos[int(nb[j])][1] for j in sel])
    return instance_estimate(lat, lon, inl[sel].astype(np.float64))


def scene_level(est: dict, cfg: GeolocConfig) -> tuple[str, float, float, float]:
    """(method, evidence, lat_deg, lon_deg) of the scene level for one estimate."""
    # the 1-NN test compares d_1 with the first sqrt(N) neighbours' distances, however many
    # vote: the neighbours nn1_ratio was chosen with
    near = est["dist"][:est.get("nn1_window", len(est["dist"]))]
    if cfg.method == "knn":
        m = "knn"
    elif cfg.method == "1nn":
        m = "1nn"
    else:
        m, _ = choose_scene(near, cfg.auto)
    if m == "1nn":
        _, ratio = choose_scene(near, cfg.auto)
        return "1nn", ratio, est["nn1_lat_deg"], est["nn1_lon_deg"]
    return "knn", float(est["confidence"]), est["lat_deg"], est["lon_deg"]


def answer(est: dict | None, inst: tuple | None, cfg: GeolocConfig, model: UncertaintyModel | None) -> dict:
    """The location answer for one query: level, position, evidence, ``uncertainty_km``.

    Parameters
    ----------
    est : scene estimate of :func:`locate_many` (None without scene descriptors)
    inst : (lat_deg, lon_deg, inliers) of the instance level, or None
    cfg : GeolocConfig (``method`` 'knn' / '1nn' ignore the instance level)
    model : the calibration (None: ``uncertainty_km`` is None)
    """
    if inst is not None and cfg.method == "auto":
        m, ev, lat, lon = "instance", inst[2], inst[0], inst[1]
    elif est is not None:
        m, ev, lat, lon = scene_level(est, cfg)
    else:
        raise ValueError("no evidence to locate the photo from")
    unc = model.predict(m, ev) if model is not None else None
    return {"lat_deg": float(lat), "lon_deg": float(lon), "method": m, "evidence": float(ev),
            "uncertainty_km": None if unc is None else float(unc)}


def calibrate_uncertainty(index: DescriptorIndex | None, db: GeoDatabase, cfg: GeolocConfig,
                          links: dict | None = None) -> UncertaintyModel:
    """Learn ``uncertainty_km`` from held-out database photos (see :mod:`geoloc.calibrate`).

    Each calibration photo (a sample of ``cfg.auto.calibration_photos``, seeded by
    :data:`CALIBRATION_SEED`) is located
    from the rest of ``db`` -- without itself and without photos at its exact coordinates
    (its batch) -- by the level ``cfg`` would answer it with, and its error recorded.

    Parameters
    ----------
    index : the scene index over ``db`` (None: instance level only)
    db : GeoDatabase
    links : dict image_id -> (neighbour ids, inliers), as
        :func:`geoloc.stages.read_instance_links` reads them (None or empty: no instance level)
    """
    n = len(db)
    rng = np.random.default_rng(CALIBRATION_SEED)
    rows = np.sort(rng.choice(n, size=min(n, cfg.auto.calibration_photos), replace=False)) if n else np.zeros(0, int)
    pos = {int(i): (float(a), float(b)) for i, a, b in zip(db.image_ids, db.lat_deg, db.lon_deg, strict=True)}
    k = neighbours_for(cfg.locate, max(1, n - 1))
    loc = dataclasses.replace(cfg.locate, k=k)
    extra = 32
    dist = idx = None
    if index is not None and len(rows) and n > 1:
        dist, idx = index.search({kk: v[rows] for kk, v in db.descriptors.items()}, k + extra)
    meth, ev, err, clat, clon = [], [], [], [], []
    for r, row in enumerate(rows.tolist()):
        la, lo = db.lat_deg[row], db.lon_deg[row]
        iid = int(db.image_ids[row])
        inst = instance_level((links or {}).get(iid), pos, {iid}, (la, lo)) if cfg.method == "auto" else None
        est = None
        if dist is not None:
            ok = (idx[r] >= 0) & (idx[r] != row)
            ok &= ~_same_spot(db.lat_deg[np.maximum(idx[r], 0)], db.lon_deg[np.maximum(idx[r], 0)], la, lo)
            sel = idx[r][ok][:k]
            if len(sel):
                est = estimate_location(db.lat_deg[sel], db.lon_deg[sel], dist[r][ok][:k], loc)
                est["dist"] = dist[r][ok][:k]
                est["nn1_window"] = min(k, sqrt_neighbours(max(1, n - 1)))
        if inst is None and est is None:
            continue
        a = answer(est, inst, cfg, None)
        meth.append(a["method"])
        ev.append(a["evidence"])
        err.append(float(haversine_km(la, lo, a["lat_deg"], a["lon_deg"])))
        clat.append(la)
        clon.append(lo)
    return UncertaintyModel(cfg.auto).fit(np.array(meth, object), np.array(ev), np.array(err),
                                          np.array(clat), np.array(clon))


def compose_answer(est: dict, db: GeoDatabase, nn1_path: str | None = None, database_size: int | None = None,
                   excluded_self: bool = False, levels: tuple | None = None) -> dict:
    """The answer of ``placemine geolocate`` from one :func:`locate_many` estimate.

    Parameters
    ----------
    est : dict, one element of :func:`locate_many`
    db : GeoDatabase the estimate's rows index
    nn1_path : str, optional
        ``images.path`` of the nearest neighbour.
    database_size : int, optional
        Photos searched (default ``len(db)``; fewer when rows were excluded).
    excluded_self : bool
        Database photos with the query's content were left out.
    levels : (level, inst, model), optional
        The hierarchical answer (:func:`answer`), the instance level (:func:`instance_level`)
        it saw (or None) and the calibration behind its ``uncertainty_km``; without them the
        answer is the kNN mode alone.

    Returns
    -------
    dict
        ``lat_deg, lon_deg`` (the answer), ``method`` ('instance', '1nn' or 'knn': the level
        that answered; 'knn-mean-shift' without ``level``), ``uncertainty_km`` (50 % radius),
        ``evidence``, ``calibration {photos, places}``, ``instance`` ({lat_deg, lon_deg,
        inliers} or None), ``knn`` {lat_deg, lon_deg, confidence}, ``confidence``,
        ``neighbours_used``, ``neighbours_in_mode``, ``modes``, ``nn1 {image_id, lat_deg,
        lon_deg, path}``, ``database_size``, ``excluded_self``, ``neighbours [{image_id,
        lat_deg, lon_deg, dist, in_mode}]``.
    """
    rows = est["rows"]
    nn1 = int(db.image_ids[rows[0]])
    level, inst, model = levels if levels is not None else (None, None, None)
    if level is None:
        level = {"lat_deg": est["lat_deg"], "lon_deg": est["lon_deg"], "method": "knn-mean-shift",
                 "uncertainty_km": None, "evidence": float(est["confidence"])}
    return {"lat_deg": level["lat_deg"], "lon_deg": level["lon_deg"], "method": level["method"],
            "uncertainty_km": level["uncertainty_km"], "evidence": level["evidence"],
            "calibration": None if model is None else {"photos": model.n_, "places": model.places_},
            "instance": None if inst is None else {"lat_deg": inst[0], "lon_deg": inst[1], "inliers": inst[2]},
            "knn": {"lat_deg": est["lat_deg"], "lon_deg": est["lon_deg"], "confidence": est["confidence"]},
            "confidence": est["confidence"], "neighbours_used": est["neighbours_used"],
            "neighbours_in_mode": est["neighbours_in_mode"], "modes": est["modes"],
            "nn1": {"image_id": nn1, "lat_deg": est["nn1_lat_deg"], "lon_deg": est["nn1_lon_deg"],
                    "path": nn1_path},
            "database_size": len(db) if database_size is None else int(database_size),
            "excluded_self": bool(excluded_self),
            "neighbours": [{"image_id": int(db.image_ids[i]), "lat_deg": float(db.lat_deg[i]),
                            "lon_deg": float(db.lon_deg[i]), "dist": float(d), "in_mode": bool(m)}
                           for i, d, m in zip(rows, est["dist"], est["members"], strict=True)]}


# --- evaluation ------------------------------------------------------------------------------


def holdout_mask(n: int, fraction: float, seed: int) -> np.ndarray:
    """(n,) bool: the photos held out as queries, a seeded random ``fraction`` of them.

    At least one photo is held out and at least one stays in the database (n >= 2).
    """
    if not 0 < fraction < 1:
        raise ValueError(f"holdout fraction must be in (0, 1), got {fraction}")
    rng = np.random.default_rng(seed)
    nq = max(1, round(fraction * n))
    is_q = np.zeros(n, bool)
    is_q[rng.choice(n, size=min(nq, n - 1), replace=False)] = True
    return is_q


def match_query_paths(query_paths: Iterable[str], image_of_path: Mapping[str, int],
                      database_ids: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Which database rows the given paths name.

    Parameters
    ----------
    query_paths : paths as ``images.path`` (or ``image_paths``) spells them
    image_of_path : dict path -> image_id
    database_ids : (N,) int64, the database's image ids

    Returns
    -------
    is_query : (N,) bool
    unmatched : list of str
        Paths that name no photo of the database (unknown, or without position or
        descriptors), in the given order.
    """
    known = set(np.asarray(database_ids, np.int64).tolist())
    wanted, unmatched = set(), []
    for p in query_paths:
        iid = image_of_path.get(p)
        if iid is None or iid not in known:
            unmatched.append(p)
        else:
            wanted.add(iid)
    return np.isin(database_ids, np.asarray(sorted(wanted), np.int64)), unmatched


def evaluate_split(db: GeoDatabase, query: GeoDatabase, cfg: GeolocConfig, links: dict | None = None,
                   ) -> tuple[dict, dict]:
    """Score the answer of ``cfg.method``, 1-NN, kNN mean-shift and chance (pure).

    Parameters
    ----------
    db, query : GeoDatabase (disjoint)
    cfg : GeolocConfig
    links : :func:`geoloc.stages.read_instance_links` of the collection (the instance level of ``auto``;
        only links into ``db`` count)

    Returns
    -------
    report : dict, see :func:`geoloc.locate.evaluation_report` (with ``within_km.auto``, the
        hierarchical answer; ``within_uncertainty``, the share of the ``cfg.method`` answers
        within their ``uncertainty_km``; ``methods_used`` by those answers; ``calibration``)
    errors_km : {'auto', 'knn', '1nn', 'prior'} -> (Q,) float64 (``prior``: the database's
        :func:`geoloc.geo.prior_position` for every query, the photo's evidence ignored)
    """
    if len(db) == 0:
        raise ValueError("the geolocation database is empty")
    index = DescriptorIndex(cfg.index).fit(db.descriptors)
    ests = locate_many(index, db, query.descriptors, cfg) if len(query) else []
    knn = np.array([[e["lat_deg"], e["lon_deg"]] for e in ests]).reshape(-1, 2)
    nn1 = np.array([[e["nn1_lat_deg"], e["nn1_lon_deg"]] for e in ests]).reshape(-1, 2)
    pos = {int(i): (float(a), float(b)) for i, a, b in zip(db.image_ids, db.lat_deg, db.lon_deg, strict=True)}
    per: dict[str, tuple] = {}
    for m in dict.fromkeys(("auto", cfg.method)):  # the hierarchical answer, and the one asked for
        c = dataclasses.replace(cfg, method=m)
        model = calibrate_uncertainty(index, db, c, links)
        ans = [answer(e, instance_level((links or {}).get(int(q)), pos), c, model)
               for e, q in zip(ests, query.image_ids, strict=True)]
        ll = np.array([[a["lat_deg"], a["lon_deg"]] for a in ans]).reshape(-1, 2)
        per[m] = (ans, haversine_km(query.lat_deg, query.lon_deg, ll[:, 0], ll[:, 1]), model)
    answers, err_sel, model = per[cfg.method]
    errors = {"auto": per["auto"][1],
              "knn": haversine_km(query.lat_deg, query.lon_deg, knn[:, 0], knn[:, 1]),
              "1nn": haversine_km(query.lat_deg, query.lon_deg, nn1[:, 0], nn1[:, 1]),
              "prior": haversine_km(query.lat_deg, query.lon_deg, *prior_position(db.lat_deg, db.lon_deg))}
    chance = chance_errors_within(query.lat_deg, query.lon_deg, db.lat_deg, db.lon_deg)
    rep = evaluation_report(errors, chance)
    unc = np.array([a["uncertainty_km"] for a in answers], np.float64)
    rep["within_uncertainty"] = float(np.mean(err_sel <= unc)) if len(unc) else None
    rep["median_uncertainty_km"] = float(np.median(unc)) if len(unc) else None
    rep["method"] = cfg.method
    rep["methods_used"] = {m: int(sum(a["method"] == m for a in answers)) for m in ("instance", "1nn", "knn")}
    rep["calibration"] = {"photos": model.n_, "places": model.places_}
    return rep, errors
