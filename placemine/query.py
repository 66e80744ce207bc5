"""`placemine query PHOTO ...`: which place, which photos show it, the camera pose, where on Earth.

The answer combines every package: TF-IDF retrieval (index) shortlists collection photos,
two-view verification (sfm) keeps the ones that really show the same scene, the place is the
image-graph component most of the verified photos belong to, PnP against that place's model
gives the pose (and, in a geo-registered model, the GPS position), and scene-level kNN
(geoloc) estimates the position when no model holds the photo.

:class:`QuerySession` loads what every query needs once (vocabulary, inverted file, image
graph, models, the geolocation index) so `placemine query A.jpg B.jpg ...` pays for it once;
:func:`query_photo` is one query in a session of its own.
"""

from __future__ import annotations

import os
import time
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geoloc import RADIUS_FLOOR_KM
from index.config import setting
from index.images import ambiguous_paths, image_ids_with_hash, read_images
from index.readers import count_features
from index.store import Store, StoreError
from placemine.wording import count, distance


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
        Fall back on scene-descriptor kNN geolocation when neither a geo-registered pose
        nor the verified photos' GPS give the position.
    """

    k: int = setting(20, "Photos retrieved by TF-IDF.", flags=("-k", "--top-k"), min=1, max=1000)
    verify_top: int = setting(10, "Retrieved photos checked geometrically.", flags=("--verify",), min=0, max=1000)
    min_place_inliers: int = setting(20, "RANSAC inliers for a photo to count as showing the query's place.",
                                     flags=("--min-place-inliers", "--min-inliers"), min=5, max=10000)
    geolocate: bool = setting(True, "Scene-descriptor kNN geolocation.")


def _probe(path: Path) -> dict:
    """Size, focal length prior, EXIF GPS and content hash of the query photo (as ingest)."""
    from index.photofiles import probe_file

    r = probe_file((str(path.parent), path.name))
    if not r["ok"]:
        raise StoreError(f"{path}: {r['reason']}")
    return r


def _prepare(path: Path, extract_cfg, search=None) -> tuple:
    """Probe and extract one query photo: ``(meta, keypoints, descriptors, probe_s, extract_s,
    assigned, assign_s)``; ``assigned`` its words and signatures when ``search`` (or what it
    returns, called once the photo is extracted) assigns them
    (:meth:`index.search.VocabularySearch.assign`), else None.

    Raises
    ------
    StoreError
        A missing photo, or one that ingest would refuse or the extractor cannot use.
    """
    from index.features import extract_file

    t0 = time.perf_counter()
    if not path.is_file():
        raise StoreError(f"no such photo: {path}")
    meta = _probe(path)
    t1 = time.perf_counter()
    try:
        kp, desc = extract_file(path, extract_cfg)
    except Exception as e:  # a photo the decoder takes but the extractor cannot use
        raise StoreError(f"{path}: cannot extract features: {e}") from None
    t2 = time.perf_counter()
    # what answering imports next (pycolmap: 0.14 s), imported meanwhile by the session
    # (QuerySession) when it prefetches; here for a photo prepared without one
    import sfm.localize  # noqa: F401
    import sfm.verify  # noqa: F401
    from index.threads import single_threaded

    with single_threaded():  # finds the thread pools of the libraries now loaded, once
        pass
    assigned, t3 = None, time.perf_counter()
    if callable(search) and not hasattr(search, "assign"):
        search = search()  # the session's, once loaded (see QuerySession.prefetch)
    if getattr(search, "assign", None) is not None:
        # the next photo of a batch gets its words here, in the prefetch thread, while the
        # photo before it is verified (a tenth of its retrieval, off the answer's path)
        with single_threaded():
            assigned = search.assign(desc)
    return meta, kp, desc, t1 - t0, t2 - t1, assigned, time.perf_counter() - t3


# A camera centre in a geo-registered model is off by about the registration's residual: for
# a 2D Gaussian error whose RMS is r, half of the errors fall within sqrt(ln 2) * r.
POSE_MEDIAN_PER_RMSE = float(np.sqrt(np.log(2.0)))
# Consumer GPS is good to about 10 m: no answer is surer than the positions it comes from
# (the one floor of every radius, geolocate's included).
GPS_FLOOR_KM = RADIUS_FLOOR_KM


class _Verifier:
    """Two-view verification of one query photo against collection photos, on a thread pool.

    ``submit(ids)`` starts verifying photos (each once; reading their features and image
    rows happens in the calling thread, as the store's connection is not shared between
    threads); ``results(ids)`` waits for those photos and returns RANSAC inliers per photo
    (0: not verified) and the inlier matches ``(query feature, photo feature)`` of the
    verified ones.
    """

    def __init__(self, session: QuerySession, kp: np.ndarray, desc: np.ndarray, meta: dict):
        from sfm.colmap import CameraSpec
        from sfm.verify import MatchConfig, query_index

        self.session, self.kp = session, kp
        self.mcfg = MatchConfig(min_two_view_inliers=session.cfg.min_place_inliers)
        self.qcam = CameraSpec(meta["width"], meta["height"], meta["focal_px"])
        self.ok = len(kp) >= 2
        # the query's descriptors are indexed once for all its pairs
        self.qindex = query_index(desc, self.mcfg) if self.ok else None
        self.futures: dict[int, object] = {}
        self.pool: ThreadPoolExecutor | None = None

    def __enter__(self) -> _Verifier:
        # One pair per core, each single-threaded: a pair's 2-NN search and mutual check are
        # small (1-8k x 1-8k descriptors), and faiss' / BLAS' thread pools on them cost more
        # in start-up and spinning than they gain (profiled: 0.3 s per pair in faiss.knn under
        # load, against ~30 ms single-threaded); faiss, BLAS and pycolmap release the GIL.
        self.pool = ThreadPoolExecutor(self.session.threads)
        return self

    def __exit__(self, *exc) -> None:
        for f in self.futures.values():
            f.cancel()  # after an error: pairs not started yet are dropped
        self.pool.shutdown(wait=True)

    def submit(self, ids: list[int]) -> None:
        from sfm.colmap import CameraSpec
        from sfm.nn import prepare_descriptors
        from sfm.verify import verify_query_pair

        todo = [int(i) for i in ids if int(i) not in self.futures]
        if not todo or not self.ok:
            return
        feats = self.session._features(todo)
        info = self.session._images(todo)
        mcfg = self.mcfg

        def one(iid: int):
            f = feats.get(iid)
            if f is None or len(f.keypoints) < 2:
                return None
            if f.prepared is None:  # here, in the pool: the pairs prepare theirs in parallel
                f.prepared = prepare_descriptors(f.descriptors, mcfg.root_sift)
            w, h, fo = info[iid][2:5]
            cam = CameraSpec(w, h, float(fo) if fo is not None and np.isfinite(fo) and fo > 0 else None)
            return verify_query_pair(self.qindex, self.kp, f.prepared, f.keypoints, (self.qcam, cam), mcfg)

        for iid in todo:
            self.futures[iid] = self.pool.submit(one, iid)

    def results(self, ids: list[int]) -> tuple[dict[int, int], dict[int, np.ndarray]]:
        self.submit(ids)
        inliers: dict[int, int] = {int(i): 0 for i in ids}
        matches: dict[int, np.ndarray] = {}
        if not self.ok:
            return inliers, matches
        for iid in inliers:
            m = self.futures[iid].result()
            if m is not None and m["verified"]:
                inliers[iid] = int(m["n_inliers"])
                matches[iid] = np.asarray(m["inliers"], np.int64)
        return inliers, matches


class _Features:
    """A collection photo's features as verification uses them (``prepared``: its
    :func:`sfm.nn.prepare_descriptors`, made by the first pair that needs them)."""

    __slots__ = ("keypoints", "descriptors", "prepared")

    def __init__(self, keypoints: np.ndarray, descriptors: np.ndarray):
        self.keypoints, self.descriptors, self.prepared = keypoints, descriptors, None

    @property
    def nbytes(self) -> int:
        return int(self.keypoints.nbytes + self.descriptors.nbytes
                   + (self.descriptors.size * 4 if self.prepared is None else self.prepared.nbytes))


# Features of the photos verified by the last queries of a batch, kept for the next ones:
# queries of one place verify mostly the same photos (a photo of 2,400 features: 1.6 MB).
FEATURE_CACHE_MB = 64
# Image rows kept across a batch (a query reads about k of them).
IMAGE_ROWS_KEPT = 50_000


class QuerySession:
    """What queries of one collection share, loaded once.

    Parameters
    ----------
    store : Store
        An indexed collection (read-only is enough): features at least; a vocabulary and
        inverted file unless the collection is small enough to be searched exhaustively.
    cfg : QueryConfig

    Notes
    -----
    Loading reads the vocabulary and the inverted file into memory, the image graph and
    the models' summary, and (lazily, on the first query that needs it) fits the
    scene-descriptor index of geolocation. Collection features are read per query, for the
    photos it verifies.
    """

    def __init__(self, store: Store, cfg: QueryConfig = QueryConfig(), prefetch=()):
        from index.features import collection_extract_config
        from index.threads import default_workers

        self.store = store
        self.cfg = cfg
        self.threads = default_workers()
        self.timings: dict[str, float] = {}
        t0 = time.perf_counter()
        if count_features(store) == 0:
            raise StoreError(f"{store.path} has no features yet (run `placemine index PHOTOS`)")
        self.extract_cfg = collection_extract_config(store)
        self._prep_pool: ThreadPoolExecutor | None = None
        self._prepared: dict[str, object] = {}
        # the first photo is decoded and extracted while the index loads (DuckDB's reads and
        # OpenCV's SIFT both release the GIL): a third of a one-photo query's start
        for p in prefetch:
            self.prefetch(p)
        from index.retrieval import RetrieveConfig
        from index.search import open_search

        try:
            # the vocabulary's retrieval, or in a collection too small for one every photo scored
            self.search = open_search(store, RetrieveConfig(k=cfg.k))
        except LookupError as e:
            raise StoreError(str(e).strip("'\"")) from None
        t1 = time.perf_counter()
        self._load_graph()
        # Paths that more than one ingested root holds (two folders with 0000.jpg): shown
        # with their root, so the user can tell them apart.
        self.ambiguous = ambiguous_paths(store)
        self._geo = None
        self._geo_failed: str | None = None
        # what the queries of a batch share: image rows, component photos, verified features
        self._image_rows: dict[int, tuple] = {}
        self._place_photos: dict[int, list[tuple[str, str]]] = {}
        self._feature_cache: OrderedDict[int, _Features] = OrderedDict()
        self.timings.update(load_index_s=t1 - t0, load_graph_s=time.perf_counter() - t1)
        # what answering imports (pycolmap, faiss: ~0.15 s of CPU), here while the prefetch
        # thread extracts the first photo (OpenCV's SIFT releases the GIL): with the index
        # mapped from its files this thread would otherwise wait idle for the extraction
        import numpy.random  # noqa: F401 - the spatial re-rank's hypotheses (20 ms, loaded lazily)

        import sfm.localize  # noqa: F401
        import sfm.verify  # noqa: F401

    def prefetch(self, photo: str | os.PathLike) -> None:
        """Probe and extract ``photo`` in the background (one thread), for a later :meth:`query`.

        `placemine query A.jpg B.jpg ...` prefetches each photo while the one before it is
        answered.
        """
        key = str(photo)
        if key not in self._prepared:
            if self._prep_pool is None:
                self._prep_pool = ThreadPoolExecutor(1, thread_name_prefix="placemine-prefetch")
            # the search as it is once the photo is extracted: the first photo, prefetched
            # while the index loads (the mapped arrays: a fifth of the extraction's time), gets
            # its words here too, not in query()
            self._prepared[key] = self._prep_pool.submit(_prepare, Path(photo), self.extract_cfg,
                                                         lambda: getattr(self, "search", None))

    def close(self) -> None:
        """Stop prefetching (photos not started are dropped)."""
        if self._prep_pool is not None:
            for f in self._prepared.values():
                f.cancel()
            self._prep_pool.shutdown(wait=True)
            self._prep_pool = None
        self._prepared.clear()

    def __enter__(self) -> QuerySession:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- loading

    def _load_graph(self) -> None:
        from sfm.readers import read_components, read_geo_registered, read_poses

        comps = read_components(self.store)
        self.comp_of = dict(zip(comps["image_id"].tolist(), comps["component_id"].tolist(), strict=True))
        self.comp_members: dict[int, np.ndarray] = {}
        self.comp_is_place: dict[int, bool] = {}
        if len(comps["image_id"]):
            order = np.argsort(comps["component_id"], kind="stable")
            cid, ids, isp = comps["component_id"][order], comps["image_id"][order], comps["is_place"][order]
            u, start = np.unique(cid, return_index=True)
            for j, c in enumerate(u.tolist()):
                s, e = start[j], (start[j + 1] if j + 1 < len(start) else len(cid))
                self.comp_members[c] = ids[s:e]
                self.comp_is_place[c] = bool(isp[s])
        poses = read_poses(self.store)
        self.has_graph = bool(self.comp_of)
        # each component's model: the one registering most of its photos
        self.comp_model: dict[int, int] = {}
        self.model_size: dict[int, int] = {}
        if len(poses["image_id"]):
            comp = np.array([self.comp_of.get(int(i), -1) for i in poses["image_id"]], np.int64)
            best: dict[int, tuple[int, int]] = {}
            pairs, counts = np.unique(np.stack([comp, poses["reconstruction_id"]], 1), axis=0,
                                      return_counts=True)
            for (c, r), n in zip(pairs.tolist(), counts.tolist(), strict=True):
                self.model_size[int(r)] = self.model_size.get(int(r), 0) + int(n)
                if c >= 0 and (c not in best or n > best[c][1] or (n == best[c][1] and r < best[c][0])):
                    best[c] = (int(r), int(n))
            self.comp_model = {c: r for c, (r, _) in best.items()}
        geo = read_geo_registered(self.store)
        self.model_geo = {r: r in geo for r in self.model_size}
        self.model_geo_rmse_m = {r: e for r, e in geo.items() if e is not None and np.isfinite(e)}

    def _geolocator(self):
        """The scene-descriptor geolocation index, fitted on first use (None if unavailable)."""
        if self._geo is None and self._geo_failed is None:
            t0 = time.perf_counter()
            try:
                from geoloc.stages import GeoSearch
                from placemine.wiring import geoloc_inputs

                self._geo = GeoSearch(self.store, **geoloc_inputs(self.store))
            except (StoreError, ImportError) as e:
                self._geo_failed = str(e)
            self.timings["load_geoloc_s"] = time.perf_counter() - t0
        return self._geo

    # -- helpers

    def display_path(self, root: str, path: str) -> str:
        """``path``, or ``root/path`` when another root holds the same relative path."""
        return os.path.join(root, path) if path in self.ambiguous else path

    def _images(self, ids) -> dict[int, tuple]:
        """``{image_id: (root, path, width, height, focal_px, lat_deg, lon_deg)}`` (NaN: NULL),
        read once per session."""
        miss = sorted({int(i) for i in ids} - self._image_rows.keys())
        if miss and len(self._image_rows) > IMAGE_ROWS_KEPT:
            self._image_rows.clear()  # a batch of thousands of photos: bounded, not grown
        if miss:
            cols = ("root", "path", "width", "height", "focal_px", "lat_deg", "lon_deg")
            r = read_images(self.store, miss, cols)
            self._image_rows.update({int(i): tuple(row) for i, *row in zip(
                r["image_id"].tolist(), *(r[c].tolist() for c in cols), strict=True)})
        return {int(i): self._image_rows[int(i)] for i in ids if int(i) in self._image_rows}

    def _features(self, ids: list[int]) -> dict[int, _Features]:
        """Features of collection photos for verification, the last queries' kept (least
        recently used out past :data:`FEATURE_CACHE_MB`)."""
        from index.features import read_features

        cache = self._feature_cache
        miss = [i for i in ids if i not in cache]
        if miss:
            for i, (k, d) in read_features(self.store, miss).items():
                cache[i] = _Features(k, d)
        out = {}
        for i in ids:
            if i in cache:
                cache.move_to_end(i)
                out[i] = cache[i]
        budget, total, old = FEATURE_CACHE_MB * 2**20, 0, []
        for i in reversed(cache):  # newest first; the photos of this query always stay
            total += cache[i].nbytes
            if total > budget and i not in out:
                old.append(i)
        for i in old:
            del cache[i]
        return out

    # -- the query

    def query(self, photo: str | os.PathLike) -> dict:
        """Answer every question placemine can about one photo.

        Parameters
        ----------
        photo : path-like
            The query photo (need not be in the collection; if it is, it is left out of its
            own answer and ``in_collection`` says where it is).

        Returns
        -------
        dict
            ``photo``; ``in_collection`` (``{image_id, path}`` or None); ``similar`` (list of
            ``{image_id, path, score, n_inliers, verified}``, best first); ``place``
            (``{component_id, is_place, n_images, reconstruction_id, n_registered,
            geo_registered, photos: [paths]}``, or ``{component_id: None, ...}`` when photos
            verified but the collection has no image graph yet, or None); ``pose``
            (``{reconstruction_id, cam_from_world (qw qx qy qz tx ty tz), centre, n_inliers,
            focal_px}`` or None); ``location`` (``{lat_deg, lon_deg, method, uncertainty_km,
            detail, ...}`` or None), the strongest level of the hierarchical answer, with
            ``method`` one of ``pose`` (geo-registered model), ``neighbours`` (GPS of the
            verified photos), ``1nn`` or ``knn`` (scene descriptors) and ``uncertainty_km``
            the radius holding the truth with probability 0.5 (pose: from the model's
            geo-registration residual; neighbours and scene levels: calibrated on held-out
            database photos, or without a geolocation database the verified photos' spread);
            ``knn_location`` (the scene
            level's estimate when it was needed, else None);
            ``exif_gps`` of the query; ``seconds`` per step (``photo``: waiting for the probe
            and extraction, which took ``probe`` and ``extract`` seconds, in a prefetch thread
            when ``prefetched``; ``assign``: the words' assignment there, else 0 and part of
            ``retrieve``).
        """
        cfg, store = self.cfg, self.store
        t = {"start": time.perf_counter()}
        path = Path(photo)
        pending = self._prepared.pop(str(photo), None)
        meta, kp, desc, probe_s, extract_s, assigned, assign_s = (pending.result() if pending is not None
                                                                  else _prepare(path, self.extract_cfg))
        # "photo": the wait for the probe and extraction (all of them unless prefetched)
        t["photo"] = time.perf_counter()
        same = image_ids_with_hash(store, meta["content_hash"])
        self_id = same[0] if same else None
        from index.threads import single_threaded

        exhaustive = self.search.exhaustive
        # a small collection's every photo is scored, listed and verified
        with single_threaded():
            found = self.search.query(kp, desc, k=len(self.search) if exhaustive else cfg.k,
                                      exclude_image_id=self_id, assigned=assigned)
        hits = [(h.image_id, h.score) for h in found]
        t["retrieve"] = time.perf_counter()
        ids = [h[0] for h in hits]
        info = self._images(ids + ([self_id] if self_id is not None else []))
        top = ids if exhaustive else ids[:cfg.verify_top]
        # Not overlapped with the spatial re-rank: tried, the re-rank's many small numpy
        # calls then waited for the GIL behind the pairs' threads (0.17 -> 0.40 s) and the
        # two together took longer than one after the other.
        with single_threaded(), _Verifier(self, kp, desc, meta) as ver:
            inliers, matches = ver.results(top)
        t["verify"] = time.perf_counter()
        similar = [{"image_id": iid, "path": self.display_path(*info[iid][:2]) if iid in info else None,
                    "score": round(float(score), 4), "n_inliers": inliers.get(iid),
                    "verified": inliers.get(iid, 0) >= cfg.min_place_inliers} for iid, score in hits]
        # Verified photos first (by inliers), then the rest in retrieval order.
        similar.sort(key=lambda s: (not s["verified"], -(s["n_inliers"] or 0)))
        verified = [s for s in similar if s["verified"]]

        place = self._place_of(verified)
        pose = None
        if place is not None and place.get("reconstruction_id") is not None:
            from sfm.colmap import CameraSpec
            from sfm.localize import localize

            res = localize(store, (kp, desc), CameraSpec(meta["width"], meta["height"], meta["focal_px"]),
                           candidate_image_ids=[s["image_id"] for s in verified],
                           matches={s["image_id"]: matches[s["image_id"]] for s in verified})
            if res is not None:
                pose = res.as_dict()
        t["localize"] = time.perf_counter()

        location = None
        if pose is not None and pose.get("lat_deg") is not None:
            rmse_m = self.model_geo_rmse_m.get(place["reconstruction_id"])
            location = {"lat_deg": pose["lat_deg"], "lon_deg": pose["lon_deg"], "alt_m": pose.get("alt_m"),
                        "method": "pose", "detail": "camera centre in the geo-registered model",
                        "uncertainty_km": (None if rmse_m is None
                                           else max(GPS_FLOOR_KM, POSE_MEDIAN_PER_RMSE * rmse_m / 1000.0))}
        if location is None and verified:
            gps = [(info[s["image_id"]][5], info[s["image_id"]][6], inliers[s["image_id"]])
                   for s in verified if np.isfinite(info[s["image_id"]][5])]
            if gps:
                from geoloc.calibrate import instance_estimate

                la, lo, w = (np.array(c, float) for c in zip(*gps, strict=True))
                lat, lon, evidence = instance_estimate(la, lo, w)
                location = {"lat_deg": lat, "lon_deg": lon, "method": "neighbours",
                            "detail": f"inlier-weighted GPS of {count(len(w), 'verified photo')}",
                            "uncertainty_km": self._instance_uncertainty_km(evidence, la, lo, w, lat, lon)}
        knn = None
        # The scene level only as the fallback: describing the photo and (on the first query)
        # fitting the descriptor index was most of a query's time when the place's model knew.
        if cfg.geolocate and location is None:
            knn = location = self._knn(path)
        t["geolocate"] = time.perf_counter()
        steps = list(t)
        seconds = {k: round(t[k] - t[p], 4) for p, k in zip(steps, steps[1:], strict=False)}
        seconds["total"] = round(t[steps[-1]] - t["start"], 4)
        # where the probe and extraction ran: here, or in the prefetch thread meanwhile
        seconds.update(probe=round(probe_s, 4), extract=round(extract_s, 4), assign=round(assign_s, 4),
                       prefetched=pending is not None)
        in_coll = None
        if self_id is not None:
            in_coll = {"image_id": self_id, "path": self.display_path(*info[self_id][:2])}
        return {"photo": str(path), "width": meta["width"], "height": meta["height"],
                "n_features": int(len(kp)), "in_collection": in_coll, "similar": similar,
                "place": place, "pose": pose, "location": location, "knn_location": knn,
                "exif_gps": ({"lat_deg": meta["lat_deg"], "lon_deg": meta["lon_deg"]}
                             if meta["lat_deg"] is not None else None),
                "searched": "exhaustive" if exhaustive else "retrieval",
                "seconds": seconds}

    def _place_of(self, verified: list[dict]) -> dict | None:
        """The component (and its largest model) holding most verified inliers, or None."""
        if not verified:
            return None
        if not self.has_graph:
            # Photos verified, but no image graph yet (tracks/reconstruct not run): the place
            # is the verified photos, unnamed.
            return {"component_id": None, "is_place": None, "n_images": len(verified),
                    "reconstruction_id": None, "n_registered": 0, "geo_registered": False,
                    "photos": sorted(s["path"] for s in verified)}
        votes: dict[int, int] = {}
        for s in verified:
            c = self.comp_of.get(s["image_id"])
            if c is not None:
                votes[c] = votes.get(c, 0) + s["n_inliers"]
        if not votes:
            return None
        cid = max(votes, key=lambda c: (votes[c], -c))
        members = self.comp_members[cid]
        rec_id = self.comp_model.get(cid)
        rows = self._place_photos.get(int(cid))
        if rows is None:
            r = read_images(self.store, members.tolist(), ("root", "path"))
            rows = self._place_photos[int(cid)] = list(zip(r["root"].tolist(), r["path"].tolist(), strict=True))
        return {"component_id": int(cid), "is_place": self.comp_is_place[cid], "n_images": int(len(members)),
                "reconstruction_id": rec_id,
                "n_registered": self.model_size.get(rec_id, 0) if rec_id is not None else 0,
                "geo_registered": bool(self.model_geo.get(rec_id, False)) if rec_id is not None else False,
                "photos": sorted(self.display_path(r, p) for r, p in rows)}

    def _instance_uncertainty_km(self, evidence: float, lat_deg: np.ndarray, lon_deg: np.ndarray,
                                 inliers: np.ndarray, at_lat_deg: float, at_lon_deg: float) -> float:
        """``uncertainty_km`` of an answer from verified photos' GPS.

        The geolocation calibration's instance level when the collection has a geolocation
        database; else the inlier-weighted median distance of the verified photos from the
        answer (half of the evidence lies that close), at least GPS's own accuracy.
        """
        geo = self._geolocator()
        if geo is not None:
            return max(GPS_FLOOR_KM, float(geo.calibration().predict("instance", evidence)))
        from geoloc.geo import haversine_km

        d = np.asarray(haversine_km(at_lat_deg, at_lon_deg, lat_deg, lon_deg), np.float64).reshape(-1)
        o = np.argsort(d, kind="stable")
        cw = np.cumsum(np.asarray(inliers, np.float64)[o])
        return max(GPS_FLOOR_KM, float(d[o][np.searchsorted(cw, 0.5 * cw[-1])]))

    def _knn(self, path: Path) -> dict | None:
        """The scene level of the hierarchical answer (1-NN when it stands out, else the kNN
        mode), or None when no described photo has GPS."""
        geo = self._geolocator()
        if geo is None:
            return None
        try:
            # no instance hits: the query's own verification found none with GPS
            r = geo.locate(path, instance_hits=[])
        except StoreError:
            return None
        from geoloc.search import method_label

        # labelled as `placemine geolocate` labels it, by the estimator that answered
        detail = method_label(r["method"], geo.cfg) + " over scene descriptors"
        return {"lat_deg": r["lat_deg"], "lon_deg": r["lon_deg"], "method": r["method"],
                "uncertainty_km": r["uncertainty_km"], "confidence": r["confidence"],
                "neighbours_used": r["neighbours_used"], "detail": detail}


def query_photo(store: Store, photo: str | os.PathLike, cfg: QueryConfig = QueryConfig()) -> dict:
    """Answer one query in a session of its own (see :meth:`QuerySession.query`)."""
    return QuerySession(store, cfg).query(photo)


def _place_name(p: dict) -> str:
    # the component id, as `summarize`, `stats` and the explorer name places ("#N" is a rank)
    return f"place {p['component_id']}"


def _uncertainty(loc: dict) -> str:
    u = loc.get("uncertainty_km")
    if u is None:
        return ""
    return f"; the truth within {distance(u)} with probability 0.5"


def _place_line(p: dict | None) -> str:
    if p is None:
        return "place: none found (no collection photo verified against it)"
    if p["component_id"] is None:
        return (f"place: shown by the {count(p['n_images'], 'verified photo')} below, not named yet "
                "(the collection has no image graph: run `placemine index` to the end)")
    if p["reconstruction_id"] is None:
        kind = ("no 3D model" if p["is_place"] else "too few for a 3D model")
    else:
        kind = (f"3D model of {p['n_registered']}, "
                + ("geo-registered" if p["geo_registered"] else "not geo-registered"))
    return f"place: {_place_name(p)} ({count(p['n_images'], 'photo')}, {kind})"


def _verified_lines(a: dict) -> list[str]:
    ver = [s for s in a["similar"] if s["verified"]]
    n = len(a["similar"])
    # Say what was searched: a small collection is checked photo by photo (no retrieval), a
    # large one only at its TF-IDF shortlist, so "verified of N" means different things.
    searched = (f"verified (all {n} collection photos checked: a collection this small skips retrieval)"
                if a.get("searched") == "exhaustive" else f"verified of the {n} retrieved by TF-IDF")
    if a["n_features"] == 0:
        lines = ["photos showing it: none (no features found in the photo: nothing to match)"]
    else:
        lines = [f"photos showing it: {len(ver) or 'none'} {searched}"]
    for s in ver[:10]:
        lines.append(f"  {s['path']}  ({count(s['n_inliers'], 'inlier')}, score {s['score']:.3f})")
    if len(ver) > 10:
        lines.append(f"  ... {len(ver) - 10} more (--json lists all)")
    return lines


def _pose_line(q: dict | None, p: dict | None) -> str:
    if q is not None:
        qw, qx, qy, qz, tx, ty, tz = q["cam_from_world"]
        return (f"pose in {_place_name(p)}'s model: cam_from_world q=({qw:.4f}, {qx:.4f}, "
                f"{qy:.4f}, {qz:.4f}) t=({tx:.3f}, {ty:.3f}, {tz:.3f}), "
                f"{count(q['n_inliers'], '2D-3D inlier')}, focal {q['focal_px']:.1f} px")
    if p is not None and p.get("reconstruction_id") is not None:
        return "pose: not localized (too few 2D-3D matches with the place's model)"
    if p is None:
        return "pose: not localized (no place found)"
    return "pose: not localized (no 3D model of this place)"


def _location_line(loc: dict | None, p: dict | None) -> str:
    named = p is not None and p.get("component_id") is not None
    if named and not p["geo_registered"] and loc is not None and loc["method"] == "knn":
        # The place is known but has no GPS: say so rather than silently answering by kNN.
        return (f"location: {_place_name(p)} is not geo-registered (none of its photos has GPS); "
                f"scene-descriptor guess {loc['lat_deg']:.6f}, {loc['lon_deg']:.6f} "
                f"({loc['method']})" + _uncertainty(loc))
    if loc is not None:
        return (f"location: {loc['lat_deg']:.6f}, {loc['lon_deg']:.6f} ({loc['method']}: {loc['detail']})"
                + _uncertainty(loc))
    if named:
        return (f"location: unknown ({_place_name(p)} is not geo-registered and no described "
                "photo has GPS)")
    return "location: unknown (no GPS in the collection)"


def format_answer(a: dict) -> str:
    """The human-readable answer to a query."""
    lines = [f"photo {a['photo']} ({a['width']}x{a['height']}, {count(a['n_features'], 'feature')})"]
    if a.get("in_collection"):
        lines.append(f"  this photo is in the collection as {a['in_collection']['path']}; "
                     "it is left out of its own answer")
    p = a["place"]
    lines.append(_place_line(p))
    lines += _verified_lines(a)
    lines.append(_pose_line(a["pose"], p))
    lines.append(_location_line(a["location"], p))
    if a["exif_gps"]:
        lines.append(f"  (the photo's own EXIF GPS: {a['exif_gps']['lat_deg']:.6f}, {a['exif_gps']['lon_deg']:.6f})")
    return "\n".join(lines)
