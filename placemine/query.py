"""`placemine query PHOTO`: which place, which photos show it, the camera pose, where on Earth.

The answer combines every package: TF-IDF retrieval (index) shortlists collection photos,
two-view verification (sfm) keeps the ones that really show the same scene, the place is the
image-graph component most of the verified photos belong to, PnP against that place's model
gives the pose (and, in a geo-registered model, the GPS position), and scene-level kNN
(geoloc) estimates the position when no model holds the photo.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from index.config import setting
from index.store import Store, StoreError


@dataclass(frozen=True)
class QueryConfig:
    """Settings of a query.

    Parameters
    ----------
    k : int
        Photos retrieved by TF-IDF.
    verify_top : int
        Of those, how many are geometrically verified (ratio test + RANSAC).
    min_place_inliers : int
        Verified matches for a photo to count as showing the same place. Photo Tourism's bar
        (20) rather than COLMAP's pair threshold (15): the answer lists the photos that show
        the place, and repeated facades of a neighbouring building give 15-16 inlier F fits.
    geolocate : bool
        Fall back on (and report) scene-descriptor kNN geolocation.
    """

    k: int = setting(20, "Photos retrieved by TF-IDF.", flags=("-k", "--top-k"), min=1, max=1000)
    verify_top: int = setting(10, "Retrieved photos checked geometrically.", flags=("--verify",), min=0, max=1000)
    min_place_inliers: int = setting(20, "RANSAC inliers for a photo to count as showing the query's place.",
                                     flags=("--min-place-inliers", "--min-inliers"), min=5, max=10000)
    geolocate: bool = setting(True, "Scene-descriptor kNN geolocation.")


def _probe(path: Path) -> dict:
    """Size, focal length prior and EXIF GPS of the query photo (same rules as ingest)."""
    from index.ingest import probe_file

    r = probe_file((str(path.parent), path.name))
    if not r["ok"]:
        raise StoreError(f"{path}: {r['reason']}")
    return r


def _weighted_mean_position(lat_deg: np.ndarray, lon_deg: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    """Weighted mean on the sphere (through unit vectors, so it works across the date line)."""
    la, lo = np.radians(lat_deg), np.radians(lon_deg)
    v = np.stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)], 1)
    m = (v * w[:, None]).sum(0)
    m /= np.linalg.norm(m)
    return float(np.degrees(np.arcsin(m[2]))), float(np.degrees(np.arctan2(m[1], m[0])))


def query_photo(store: Store, photo: str | os.PathLike, cfg: QueryConfig = QueryConfig()) -> dict:
    """Answer every question placemine can about one photo.

    Parameters
    ----------
    store : Store
        An indexed collection (features, vocabulary and inverted file at least).
    photo : path-like
        The query photo (need not be in the collection).
    cfg : QueryConfig

    Returns
    -------
    dict
        ``photo``; ``similar`` (list of ``{image_id, path, score, n_inliers, verified}``, best
        first); ``place`` (``{component_id, n_images, reconstruction_id, photos: [paths]}`` or
        None); ``pose`` (``{reconstruction_id, cam_from_world (qw qx qy qz tx ty tz),
        centre, n_inliers, focal_px}`` or None); ``location`` (``{lat_deg, lon_deg, method,
        ...}`` or None) with ``method`` one of ``pose`` (geo-registered model), ``neighbours``
        (GPS of the verified photos), ``knn`` (scene descriptors); ``exif_gps`` of the query.
    """
    from index.features import extract_file, read_features
    from index.images import read_image_paths, read_images
    from index.retrieval import collection_extract_config, retrieve_features
    from sfm.colmap import CameraSpec
    from sfm.match import MatchConfig, match_pair

    path = Path(photo)
    if not path.is_file():
        raise StoreError(f"no such photo: {photo}")
    meta = _probe(path)
    try:
        kp, desc = extract_file(path, collection_extract_config(store))
    except Exception as e:  # a photo the decoder takes but the extractor cannot use
        raise StoreError(f"{path}: cannot extract features: {e}") from None
    try:
        hits = retrieve_features(store, kp, desc, k=cfg.k)
    except LookupError as e:
        raise StoreError(str(e)) from None

    ids = [int(h.image_id) for h in hits]
    paths = read_image_paths(store, ids)
    top = ids[:cfg.verify_top]
    feats = read_features(store, top)
    im = read_images(store, top, ("width", "height", "focal_px"))
    sizes = {int(i): (int(w), int(h), float(f)) for i, w, h, f in zip(
        im["image_id"], im["width"], im["height"], im["focal_px"], strict=True)}
    qcam = CameraSpec(meta["width"], meta["height"], meta["focal_px"])
    mcfg = MatchConfig(min_two_view_inliers=cfg.min_place_inliers)
    inliers: dict[int, int] = {}
    for iid in top:
        kb, db = feats.get(iid, (None, None))
        if kb is None or len(kb) == 0 or len(kp) == 0:
            inliers[iid] = 0
            continue
        w, h, f = sizes[iid]
        cam = CameraSpec(w, h, float(f) if f is not None and np.isfinite(f) and f > 0 else None)
        m = match_pair(kp, desc, kb, db, qcam, cam, mcfg)
        inliers[iid] = int(m["n_inliers"]) if m["verified"] else 0
    similar = [{"image_id": int(h.image_id), "path": paths.get(int(h.image_id)),
                "score": round(float(h.score), 4), "n_inliers": inliers.get(int(h.image_id)),
                "verified": inliers.get(int(h.image_id), 0) >= cfg.min_place_inliers} for h in hits]
    # Verified photos first (by inliers), then the rest in retrieval order.
    similar.sort(key=lambda s: (not s["verified"], -(s["n_inliers"] or 0)))
    verified = [s for s in similar if s["verified"]]

    place = _place_of(store, verified)
    pose = None
    if place is not None and place.get("reconstruction_id") is not None:
        from sfm.localize import localize

        res = localize(store, kp, desc, meta["width"], meta["height"], focal_px=meta["focal_px"],
                       candidate_image_ids=[s["image_id"] for s in verified])
        if res is not None:
            pose = res.as_dict()

    location = None
    if pose is not None and pose.get("lat_deg") is not None:
        location = {"lat_deg": pose["lat_deg"], "lon_deg": pose["lon_deg"], "alt_m": pose.get("alt_m"),
                    "method": "pose", "detail": "camera centre in the geo-registered model"}
    if location is None and verified:
        gps = read_images(store, [s["image_id"] for s in verified], ("lat_deg", "lon_deg"),
                          with_gps_only=True)
        if len(gps["image_id"]):
            w = np.array([inliers[int(i)] for i in gps["image_id"]], float)
            lat, lon = _weighted_mean_position(np.asarray(gps["lat_deg"]), np.asarray(gps["lon_deg"]), w)
            location = {"lat_deg": lat, "lon_deg": lon, "method": "neighbours",
                        "detail": f"inlier-weighted GPS of {len(w)} verified photos"}
    knn = None
    if cfg.geolocate:
        knn = _knn_location(store, path)
        if location is None and knn is not None:
            location = knn
    return {"photo": str(path), "width": meta["width"], "height": meta["height"],
            "n_features": int(len(kp)), "similar": similar, "place": place, "pose": pose,
            "location": location, "knn_location": knn,
            "exif_gps": ({"lat_deg": meta["lat_deg"], "lon_deg": meta["lon_deg"]}
                         if meta["lat_deg"] is not None else None)}


def _place_of(store: Store, verified: list[dict]) -> dict | None:
    """The component (and its largest model) holding most verified inliers, or None."""
    if not verified:
        return None
    from index.images import read_image_paths
    from sfm.readers import read_components, read_poses

    comps = read_components(store)
    comp_of = dict(zip(comps["image_id"].tolist(), comps["component_id"].tolist(), strict=True))
    votes: dict[int, int] = {}
    for s in verified:
        c = comp_of.get(s["image_id"])
        if c is not None:
            votes[c] = votes.get(c, 0) + s["n_inliers"]
    if not votes:
        return None
    cid = max(votes, key=votes.get)
    members = comps["image_id"][comps["component_id"] == cid]
    is_place = bool(comps["is_place"][comps["component_id"] == cid][0])
    poses = read_poses(store)
    in_comp = np.isin(poses["image_id"], members)
    rec_id = None
    if in_comp.any():
        recs, counts = np.unique(poses["reconstruction_id"][in_comp], return_counts=True)
        rec_id = int(recs[np.argmax(counts)])
    photos = sorted(read_image_paths(store, members.tolist()).values())
    return {"component_id": int(cid), "is_place": is_place, "n_images": int(len(members)),
            "reconstruction_id": rec_id, "photos": photos}


def _knn_location(store: Store, path: Path) -> dict | None:
    """Scene-descriptor kNN geolocation, or None when no described photo has GPS."""
    from geoloc.stages import geolocate_photo
    from sfm import read_camera_geopositions

    extra = read_camera_geopositions(store)
    try:
        r = geolocate_photo(store, path, extra_positions=extra)
    except StoreError:
        return None
    return {"lat_deg": r["lat_deg"], "lon_deg": r["lon_deg"], "method": "knn",
            "confidence": r["confidence"], "neighbours_used": r["neighbours_used"],
            "detail": "im2gps-style kNN mean-shift over scene descriptors"}


def format_answer(a: dict) -> str:
    """The human-readable answer to a query."""
    lines = [f"photo {a['photo']} ({a['width']}x{a['height']}, {a['n_features']} features)"]
    p = a["place"]
    if p is None:
        lines.append("place: none found (no collection photo verified against it)")
    else:
        kind = "place" if p["is_place"] else "small group (not reconstructed)"
        lines.append(f"place: component {p['component_id']} ({kind}, {p['n_images']} photos"
                     + (f", model {p['reconstruction_id']}" if p["reconstruction_id"] is not None else "")
                     + ")")
    ver = [s for s in a["similar"] if s["verified"]]
    lines.append(f"photos showing it: {len(ver)} verified of {len(a['similar'])} retrieved")
    for s in ver[:10]:
        lines.append(f"  {s['path']}  ({s['n_inliers']} inliers, score {s['score']:.3f})")
    if a["pose"] is not None:
        q = a["pose"]
        qw, qx, qy, qz, tx, ty, tz = q["cam_from_world"]
        lines.append(f"pose in model {q['reconstruction_id']}: cam_from_world q=({qw:.4f}, {qx:.4f}, "
                     f"{qy:.4f}, {qz:.4f}) t=({tx:.3f}, {ty:.3f}, {tz:.3f}), {q['n_inliers']} 2D-3D inliers, "
                     f"focal {q['focal_px']:.1f} px")
    else:
        lines.append("pose: not localized")
    loc = a["location"]
    if loc is not None:
        lines.append(f"location: {loc['lat_deg']:.6f}, {loc['lon_deg']:.6f} ({loc['method']}: {loc['detail']})")
    else:
        lines.append("location: unknown (no GPS in the collection)")
    if a["exif_gps"]:
        lines.append(f"  (the photo's own EXIF GPS: {a['exif_gps']['lat_deg']:.6f}, {a['exif_gps']['lon_deg']:.6f})")
    return "\n".join(lines)
