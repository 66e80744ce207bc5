"""``placemine export --geojson FILE``: every known photo position and every model's footprint.

RFC 7946 GeoJSON (WGS 84 longitude, latitude): one Point feature per photo and position source
(``exif`` / ``csv`` GPS, ``pose``: the camera centre of a geo-registered model, ``knn``: the
im2gps scene-descriptor estimate with its ``confidence``, given for photos that have neither
GPS nor a geo-registered pose), and one Polygon per geo-registered model (the convex hull of its
cameras and points). Lives in ``placemine`` because it joins sfm and geoloc.
"""

from __future__ import annotations

import json
import os

import numpy as np

from index.store import Store
from placemine.explore import data as D


def _round(v: float, nd: int = 7) -> float:
    return float(round(float(v), nd))


def _point(lon: float, lat: float, props: dict) -> dict:
    return {"type": "Feature", "geometry": {"type": "Point", "coordinates": [_round(lon), _round(lat)]},
            "properties": props}


def footprint_lonlat(enu_xy: np.ndarray, ref: tuple[float, float, float], trim_fraction: float = 0.01
                     ) -> np.ndarray | None:
    """Convex hull of ENU positions as a closed, counter-clockwise lon/lat ring.

    Parameters
    ----------
    enu_xy : (N, 2) float, east and north metres
    ref : (lat_deg, lon_deg, alt_m) of the ENU origin
    trim_fraction : share of the points farthest from the median left out (stray points)

    Returns
    -------
    (K + 1, 2) float64 lon, lat (first vertex repeated), or None for fewer than 3 distinct points.
    """
    from scipy.spatial import ConvexHull, QhullError

    from sfm.colmap import enu_to_geodetic

    xy = np.asarray(enu_xy, np.float64).reshape(-1, 2)
    xy = xy[np.isfinite(xy).all(1)]
    if len(xy) > 20 and trim_fraction > 0:
        d = np.linalg.norm(xy - np.median(xy, 0), axis=1)
        xy = xy[d <= np.quantile(d, 1 - trim_fraction)]
    if len(np.unique(xy.round(6), axis=0)) < 3:
        return None
    try:
        hull = ConvexHull(xy)
    except QhullError:
        return None
    ring = xy[hull.vertices]                       # counter-clockwise in east-north = lon-lat
    enu = np.column_stack([ring, np.zeros(len(ring))])
    lla = np.asarray(enu_to_geodetic(enu, ref), np.float64)
    lonlat = np.column_stack([lla[:, 1], lla[:, 0]])
    return np.concatenate([lonlat, lonlat[:1]])


def knn_estimates(store: Store, image_ids: np.ndarray, extra_positions: dict | None = None) -> dict[int, dict]:
    """im2gps kNN estimates (``lat_deg``, ``lon_deg``, ``confidence``, ``neighbours_used``) of
    photos from their scene descriptors, against every positioned photo; {} without descriptors."""
    from geoloc.knn import DescriptorIndex
    from geoloc.readers import has_scene_descriptors, read_geo_database, read_scene_descriptors
    from geoloc.search import GeolocConfig, locate_many

    if not len(image_ids) or not has_scene_descriptors(store):
        return {}
    cfg = GeolocConfig()
    db = read_geo_database(store, cfg.index.kinds, extra_positions)
    if len(db) < 2:
        return {}
    ids, desc = read_scene_descriptors(store, cfg.index.kinds, image_ids.tolist())
    if not len(ids):
        return {}
    index = DescriptorIndex(cfg.index).fit(db.descriptors)
    ests = locate_many(index, db, desc, cfg)
    return {int(i): {"lat_deg": float(e["lat_deg"]), "lon_deg": float(e["lon_deg"]),
                     "confidence": float(e["confidence"]), "neighbours_used": int(e["neighbours_used"])}
            for i, e in zip(ids.tolist(), ests, strict=True)}


def collection_geojson(store: Store, knn: bool = True) -> dict:
    """The FeatureCollection (see the module docstring).

    Properties of photo features: ``image_id``, ``path``, ``source`` (exif, csv, pose, knn),
    ``place`` (component id of its place, or null), ``reconstruction_id`` (pose), ``confidence``
    (knn). Of model features: ``kind`` = 'model footprint', ``reconstruction_id``, ``place``,
    ``n_images``, ``n_points3d``, ``geo_rmse_m``.
    """
    photos = D.read_photos(store)
    from sfm.readers import read_components

    comps = read_components(store)
    place_of = {int(i): int(c) for i, c, p in zip(comps["image_id"], comps["component_id"], comps["is_place"],
                                                  strict=True) if p}
    feats = []
    has_gps = np.isfinite(photos["lat_deg"]) & np.isfinite(photos["lon_deg"])
    for k in np.flatnonzero(has_gps):
        iid = int(photos["image_id"][k])
        feats.append(_point(photos["lon_deg"][k], photos["lat_deg"][k],
                            {"image_id": iid, "path": str(photos["path"][k]),
                             "source": str(photos["gps_source"][k] or "exif"), "place": place_of.get(iid)}))
    pose = D.read_pose_positions(store)
    row_of = {int(i): k for k, i in enumerate(photos["image_id"].tolist())}
    for iid, lat, lon, rid in zip(pose["image_id"].tolist(), pose["lat_deg"].tolist(), pose["lon_deg"].tolist(),
                                  pose["reconstruction_id"].tolist(), strict=True):
        feats.append(_point(lon, lat, {"image_id": int(iid), "path": str(photos["path"][row_of[int(iid)]]),
                                       "source": "pose", "place": place_of.get(int(iid)),
                                       "reconstruction_id": int(rid)}))
    if knn:
        known = set(photos["image_id"][has_gps].tolist()) | set(pose["image_id"].tolist())
        todo = np.array([i for i in photos["image_id"].tolist() if i not in known], np.int64)
        for iid, e in knn_estimates(store, todo, pose if len(pose["image_id"]) else None).items():
            feats.append(_point(e["lon_deg"], e["lat_deg"],
                                {"image_id": iid, "path": str(photos["path"][row_of[iid]]), "source": "knn",
                                 "place": place_of.get(iid), "confidence": _round(e["confidence"], 4),
                                 "neighbours_used": e["neighbours_used"]}))
    for m in D.read_models(store):
        if m["enu_from_model"] is None or m.get("ref_lat_deg") is None:
            continue
        view = D.read_model_view(store, m["reconstruction_id"])
        enu = D.to_enu(view)
        xy = np.concatenate([enu[0][:, :2], enu[1][:, :2]])
        ring = footprint_lonlat(xy, (m["ref_lat_deg"], m["ref_lon_deg"], m["ref_alt_m"] or 0.0))
        if ring is None:
            continue
        feats.append({"type": "Feature",
                      "geometry": {"type": "Polygon", "coordinates": [[[_round(a), _round(b)] for a, b in ring]]},
                      "properties": {"kind": "model footprint", "reconstruction_id": int(m["reconstruction_id"]),
                                     "place": int(m["component_id"]), "n_images": int(m["n_images"]),
                                     "n_points3d": int(m["n_points3d"]),
                                     "geo_rmse_m": None if m.get("geo_rmse_m") is None else float(m["geo_rmse_m"])}})
    return {"type": "FeatureCollection", "features": feats}


def export_geojson(store: Store, path: str | os.PathLike, knn: bool = True) -> dict:
    """Write :func:`collection_geojson` to ``path``; returns counts by source."""
    fc = collection_geojson(store, knn)
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(fc, fh, ensure_ascii=False, separators=(",", ":"))
    counts: dict[str, int] = {}
    for f in fc["features"]:
        key = f["properties"].get("source") or "model_footprints"
        counts[key] = counts.get(key, 0) + 1
    return counts
