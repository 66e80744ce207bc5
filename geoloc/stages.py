"""Adapters between the store and the geoloc cores: describe, read, geolocate, evaluate.

The cores are pure and live apart: descriptors in :mod:`geoloc.descriptors`, the search in
:mod:`geoloc.knn`, the estimate from neighbours in :mod:`geoloc.locate`, the database as
arrays, the answer and the evaluation split in :mod:`geoloc.search`. Here they meet the store.

* :func:`run_describe` computes scene descriptors of every image that lacks them (resumable:
  a rerun skips what is stored; chunks of images are committed one transaction each).
* :func:`read_scene_descriptors` and :func:`read_geo_database` (in :mod:`geoloc.readers`,
  importable from here) are the readers other packages use. The geolocation database holds
  only photos with a position: GPS in ``images`` (EXIF or a GPS CSV) or, injected by the
  caller, camera centres of geo-registered reconstructions (``extra_positions``); the match
  stage's verdicts reach the instance level the same way (``verdicts``): geoloc never imports
  sfm nor reads its tables.
* :func:`geolocate_photo` answers for one photo file hierarchically (verified instance, 1-NN,
  kNN; :mod:`geoloc.calibrate`) with a calibrated ``uncertainty_km``; :func:`run_geoloc_eval`
  holds photos out and scores the answer, 1-NN, kNN mean-shift and chance at 1 / 25 / 200 /
  750 / 2500 km.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from geoloc.calibrate import UncertaintyModel, distinct_places
from geoloc.descriptors import DEFAULT_KINDS, KINDS, describe_image, missing_kinds, parse_kinds
from geoloc.knn import DescriptorIndex
from geoloc.readers import (
    has_scene_descriptors,
    read_geo_database,
    read_positions,
    read_scene_descriptors,
)
from geoloc.schema import GEOLOC_MIGRATIONS
from geoloc.search import (
    GeoDatabase,
    GeolocConfig,
    answer,
    calibrate_uncertainty,
    compose_answer,
    evaluate_split,
    holdout_mask,
    instance_level,
    locate_many,
    match_query_paths,
)
from index.config import setting, show_comma
from index.imageio import load_image
from index.images import (
    image_ids_by_path,
    image_ids_with_hash,
    read_image_files,
    read_image_paths,
)
from index.stage import Chunks, Execution, Progress, run_chunked
from index.store import Store, StoreError, decode_array, encode_array

# The pure cores moved to geoloc.search; their names stay importable from here.
__all__ = ["DECODE_MAX_PX", "DescribeConfig", "EvalConfig", "GeoDatabase", "GeoSearch", "GeolocConfig", "QueryPhoto",
           "describe_file", "ensure_geoloc_schema", "evaluate_split", "geolocate_photo",
           "has_scene_descriptors", "locate_many", "read_geo_database", "read_positions", "read_scene_descriptors", "run_describe",
           "run_geoloc_eval"]

# Photos are decoded at most this large for description: every descriptor works at 256 px on
# the shorter side, so decoding a 24 MP photo at full size only costs time.
DECODE_MAX_PX = 1024


def ensure_geoloc_schema(store: Store) -> None:
    """Create or upgrade the geoloc tables (a read-only store must already have them)."""
    store.ensure_schema("geoloc", GEOLOC_MIGRATIONS)


# --- describe ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class DescribeConfig:
    """Which descriptors ``placemine describe`` computes.

    Attributes
    ----------
    kinds : keys of geoloc.descriptors.KINDS
    chunk_images : images per committed chunk
    retry_errors : describe again images whose earlier attempt failed
    """

    kinds: tuple[str, ...] = setting(DEFAULT_KINDS, "Descriptors to compute: gist, gist_5x5, tiny, lab, "
                                                    "texton, lines.", parse=parse_kinds, show=show_comma,
                                     metavar="KIND,...")
    chunk_images: int = setting(128, "Photos per committed chunk.", flags=("--chunk",), min=1)
    retry_errors: bool = setting(False, "Try again photos that failed before.", flags=("--retry-errors",))

    def __post_init__(self):
        parse_kinds(self.kinds)


def describe_file(item: tuple[int, str, tuple[str, ...]]) -> dict[str, np.ndarray]:
    """Worker task: decode one photo and compute the requested descriptors.

    Parameters
    ----------
    item : (image_id, file, kinds)

    Returns
    -------
    dict kind -> (dims,) float32
    """
    _, path, kinds = item
    image, _ = load_image(path, max_size=DECODE_MAX_PX)
    return describe_image(image, kinds)


def _todo(store: Store, cfg: DescribeConfig, image_ids: Sequence[int] | None) -> list[tuple[int, str, tuple]]:
    have = store.query_df("SELECT image_id, kind FROM scene_descriptors")
    done: dict[int, set] = {}
    for iid, kind in zip(have["image_id"].tolist(), have["kind"].tolist(), strict=True):
        done.setdefault(int(iid), set()).add(kind)
    failed = set() if cfg.retry_errors else set(
        store.query_df("SELECT image_id FROM scene_descriptor_errors")["image_id"].tolist())
    files = read_image_files(store, image_ids)
    return [(iid, files[iid], missing) for iid, missing in missing_kinds(files, done, cfg.kinds, failed)]


def images_not_described(store: Store, cfg: DescribeConfig | None = None) -> np.ndarray:
    """Photos lacking a scene descriptor of ``cfg.kinds`` without a recorded describe error,
    ascending ``(N,) int64``: none once the stage has run."""
    cfg = cfg or DescribeConfig()
    if not store.has_table("scene_descriptors"):
        return np.zeros(0, np.int64)
    return np.asarray(sorted(i for i, _, _ in _todo(store, replace(cfg, retry_errors=False), None)),
                      np.int64)


def run_describe(store: Store, cfg: DescribeConfig = DescribeConfig(), workers: int | None = None,
                 dask_address: str | None = None, image_ids: Sequence[int] | None = None,
                 progress: Progress = False) -> dict:
    """Compute the scene descriptors of every image that lacks them.

    Parameters
    ----------
    store : Store (writable)
    cfg : DescribeConfig
    workers, dask_address : passed to :class:`index.executor.Executor`
    image_ids : restrict to these images (default: all)
    progress : a progress bar on stderr (True) or a callback given the images finished since
        its last call (see :class:`index.stage.ProgressBar`)

    Returns
    -------
    dict
        ``described`` (images), ``vectors`` (rows written), ``errors``, ``skipped`` (already
        done), ``seconds``, ``images_per_s``, ``run_id``, ``error_samples`` (up to 5 lines).
    """
    unknown = [k for k in cfg.kinds if k not in KINDS]
    if unknown:
        raise ValueError(f"unknown descriptor kind(s): {', '.join(unknown)} (known: {', '.join(KINDS)})")
    ensure_geoloc_schema(store)
    todo = _todo(store, cfg, image_ids)
    n_images = store.count("images") if image_ids is None else len(set(image_ids))
    samples: list[str] = []
    import time

    with store.run("describe", cfg) as run:
        counts = run.counts  # stored by store.run when the block ends (ok) or raises (failed)
        counts.update({"described": 0, "vectors": 0, "errors": 0, "skipped": max(0, n_images - len(todo))})

        def write(done: list, failed: list) -> dict:
            ids, kinds, dims, vecs = [], [], [], []
            for item, res in done:
                for k, v in res.items():
                    ids.append(item[0])
                    kinds.append(k)
                    dims.append(int(v.shape[0]))
                    vecs.append(encode_array(np.asarray(v, np.float32)[None, :], np.float32, (v.shape[0],)))
            if ids:
                store.insert_arrow("scene_descriptors", {
                    "image_id": np.asarray(ids, np.int32), "kind": kinds, "dims": np.asarray(dims, np.int32),
                    "vector": vecs, "run_id": np.full(len(ids), run.run_id, np.int32)}, on_conflict="ignore")
            if failed:
                store.insert_arrow("scene_descriptor_errors", {
                    "image_id": np.asarray([item[0] for item, _ in failed], np.int32),
                    "reason": [err.message for _, err in failed]}, on_conflict="replace")
                samples.extend(f"{item[1]}: {err.message}" for item, err in failed[:5 - len(samples)])
            if done and cfg.retry_errors:
                store.con.execute("DELETE FROM scene_descriptor_errors WHERE image_id IN "
                                  "(SELECT unnest(?::INTEGER[]))", [[int(item[0]) for item, _ in done]])
            return {"described": len(done), "errors": len(failed), "vectors": len(ids)}

        t0 = time.perf_counter()
        try:
            work = Chunks(todo, describe_file, write, chunk=cfg.chunk_images, total=len(todo), unit="img")
            run_chunked(store, run, work, Execution(workers, dask_address, progress))
        finally:
            secs = time.perf_counter() - t0
            counts["seconds"] = round(secs, 3)
            counts["images_per_s"] = (round(counts["described"] / secs, 2)
                                      if secs > 0 and counts["described"] else 0.0)
    return {**counts, "run_id": run.run_id, "error_samples": samples}


# --- geolocate -------------------------------------------------------------------------------


def instance_links(pairs: dict, judged: dict, min_inliers: int) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Verified neighbours of every photo, from the match graph and the match stage's verdicts
    (pure).

    A pair the match stage has judged counts when it verified the pair with at least
    ``min_inliers`` RANSAC inliers: its geometric check outranks the retrieval's. A candidate
    pair it has not judged (``match`` not run yet, or not for this pair) counts by the
    retrieval's spatial re-rank: at least ``min_inliers`` inliers there.

    Parameters
    ----------
    pairs : dict of the candidate pairs' columns
        ``image_id_a``, ``image_id_b`` (P,) int (``a < b``) and ``n_inliers`` (P,) int, their
        spatial inliers in the retrieval's re-rank.
    judged : dict of the columns of the pairs the match stage judged
        ``image_id_a``, ``image_id_b`` (M,) int (``a < b``), ``n_inliers`` (M,) int, RANSAC
        inliers of each, and ``verified`` (M,) bool, the match stage's verdict.

    Returns
    -------
    dict image_id -> (neighbour image_ids (m,) int64, inliers (m,) int64), both directions
    """
    def key(a, b):
        return (np.asarray(a, np.int64) << 32) | np.asarray(b, np.int64)

    pair_a, pair_b, pair_inliers = pairs["image_id_a"], pairs["image_id_b"], pairs["n_inliers"]
    judged_a, judged_b = judged["image_id_a"], judged["image_id_b"]
    judged_inliers, judged_verified = judged["n_inliers"], judged["verified"]
    unjudged = ~np.isin(key(pair_a, pair_b), key(judged_a, judged_b))
    good = np.asarray(judged_verified, bool) & (np.asarray(judged_inliers) >= min_inliers)
    keep_p = unjudged & (np.asarray(pair_inliers) >= min_inliers)
    a = np.r_[np.asarray(pair_a, np.int64)[keep_p], np.asarray(judged_a, np.int64)[good]]
    b = np.r_[np.asarray(pair_b, np.int64)[keep_p], np.asarray(judged_b, np.int64)[good]]
    n = np.r_[np.asarray(pair_inliers, np.int64)[keep_p], np.asarray(judged_inliers, np.int64)[good]]
    src, dst, cnt = np.r_[a, b], np.r_[b, a], np.r_[n, n]
    order = np.argsort(src, kind="stable")
    src, dst, cnt = src[order], dst[order], cnt[order]
    if not len(src):
        return {}
    starts = np.flatnonzero(np.r_[True, src[1:] != src[:-1]])
    ends = np.r_[starts[1:], len(src)]
    return {int(src[s]): (dst[s:e].copy(), cnt[s:e].copy()) for s, e in zip(starts, ends, strict=True)}


def read_instance_links(store: Store, min_inliers: int, verdicts: dict | None = None
                        ) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Verified neighbours of every collection photo: :func:`instance_links` over
    ``candidate_pairs`` and the match stage's verdicts.

    Parameters
    ----------
    verdicts : dict, optional
        The pairs the match stage judged: ``image_id_a``, ``image_id_b``, ``n_inliers`` (M,)
        int and ``verified`` (M,) bool, as ``sfm.readers.read_match_verdicts`` returns them
        (the CLI passes them in: geoloc does not depend on sfm). None: only the retrieval's
        spatial inliers count.

    Returns
    -------
    dict image_id -> (neighbour image_ids (m,) int64, inliers (m,) int64); empty when the
    collection has no match graph (``placemine retrieve`` not run)
    """
    try:
        from index.pair_store import read_candidate_pairs

        p = read_candidate_pairs(store)
    except Exception:  # noqa: BLE001 - no index tables: no instance evidence
        return {}
    if "n_inliers" not in p:
        return {}
    empty = np.zeros(0, np.int64)
    m = verdicts if verdicts is not None else {"image_id_a": empty, "image_id_b": empty, "n_inliers": empty,
                                               "verified": np.zeros(0, bool)}
    return instance_links(p, m, min_inliers)


# --- the stored uncertainty calibration ---------------------------------------------------------

# Part of every calibration key: bump it when calibrate_uncertainty's procedure changes, so
# calibrations stored by older code are recomputed instead of read.
CALIBRATION_PROCEDURE = 1


def calibration_key(db: GeoDatabase, cfg: GeolocConfig, links: dict | None) -> str:
    """A hash of everything :func:`~geoloc.search.calibrate_uncertainty` depends on.

    The database's rows (image ids, positions, every descriptor), the verified instance
    links it reads, the settings and :data:`CALIBRATION_PROCEDURE`: a stored calibration is
    used only where recomputing it would give the same one.

    Returns
    -------
    str, 32 hex digits
    """
    import hashlib

    from index.store import config_hash

    h = hashlib.blake2b(digest_size=16)
    h.update(f"{CALIBRATION_PROCEDURE}:{config_hash(cfg)}".encode())
    for a, dt in ((db.image_ids, "<i8"), (db.lat_deg, "<f8"), (db.lon_deg, "<f8")):
        h.update(np.ascontiguousarray(a, dt).tobytes())
    for k in sorted(db.descriptors):
        h.update(k.encode())
        h.update(np.ascontiguousarray(db.descriptors[k], "<f4").tobytes())
    for iid in sorted(links or {}):
        ids, inl = links[iid]
        h.update(np.array([iid, len(ids)], "<i8").tobytes())
        h.update(np.ascontiguousarray(ids, "<i8").tobytes())
        h.update(np.ascontiguousarray(inl, "<i8").tobytes())
    return h.hexdigest()


def read_calibration(store: Store, key: str, cfg: GeolocConfig) -> UncertaintyModel | None:
    """The stored calibration of ``key`` (:func:`calibration_key`), or None."""
    from geoloc.calibrate import METHODS

    if store.check_schema("geoloc", GEOLOC_MIGRATIONS) < 2:
        return None  # a database from before stored calibrations (opened read-only)
    rows = store.con.execute(
        "SELECT method, evidence, error_km, lat_deg, lon_deg FROM uncertainty_calibrations "
        "WHERE calibration_key = ?", [key]).fetchall()
    if not rows:
        return None
    m, ev, err, lat, lon = rows[0]
    codes = decode_array(m, np.uint8)
    if codes.size and int(codes.max()) >= len(METHODS):
        return None  # written by a placemine with more levels: recompute
    return UncertaintyModel(cfg.auto).fit(np.array(METHODS, object)[codes], decode_array(ev, np.float64),
                                          decode_array(err, np.float64), decode_array(lat, np.float64),
                                          decode_array(lon, np.float64))


def write_calibration(store: Store, key: str, cfg: GeolocConfig, model: UncertaintyModel,
                      seconds: float | None = None, run_id: int | None = None) -> None:
    """Store ``model`` under ``key``, replacing the calibration stored for the same settings
    (a database changes; the calibration of its former state is no use)."""
    from geoloc.calibrate import METHODS
    from index.store import config_hash

    ensure_geoloc_schema(store)
    smp = model.samples_
    codes = np.array([METHODS.index(m) for m in smp["method"]], np.uint8)
    settings = config_hash(cfg)
    with store.transaction():
        store.con.execute("DELETE FROM uncertainty_calibrations WHERE settings_hash = ? OR calibration_key = ?",
                          [settings, key])
        store.insert_arrow("uncertainty_calibrations", {
            "calibration_key": [key], "settings_hash": [settings], "photos": np.array([model.n_], np.int32),
            "places": np.array([model.places_], np.int32), "method": [encode_array(codes, np.uint8)],
            "evidence": [encode_array(smp["evidence"], np.float64)],
            "error_km": [encode_array(smp["errors_km"], np.float64)],
            "lat_deg": [encode_array(smp["lat_deg"], np.float64)],
            "lon_deg": [encode_array(smp["lon_deg"], np.float64)],
            "seconds": np.array([np.nan if seconds is None else seconds], np.float64),
            "run_id": np.array([-1 if run_id is None else run_id], np.int32)})


def store_calibration(store: Store, cfg: GeolocConfig = GeolocConfig(),
                      extra_positions: np.ndarray | dict | None = None, run_id: int | None = None,
                      verdicts: dict | None = None) -> dict:
    """Calibrate ``uncertainty_km`` of the database as it is now and store it (``placemine
    describe`` and ``index`` do, for the default settings), unless it is stored already.

    Returns
    -------
    dict
        ``calibration`` 'stored' (computed now), 'current' (already stored) or 'none' (no
        photo with a position and descriptors), ``calibration_photos``,
        ``calibration_seconds``.
    """
    import time

    t0 = time.perf_counter()
    try:
        search = GeoSearch(store, cfg, extra_positions, verdicts)
    except StoreError:
        return {"calibration": "none", "calibration_photos": 0, "calibration_seconds": 0.0}
    if len(search.db) < 2:
        return {"calibration": "none", "calibration_photos": 0, "calibration_seconds": 0.0}
    model = search.calibration()
    if search.calibration_source == "computed":
        write_calibration(store, search.calibration_key(), cfg, model,
                          round(time.perf_counter() - t0, 3), run_id)
    return {"calibration": "stored" if search.calibration_source == "computed" else "current",
            "calibration_photos": int(model.n_), "calibration_seconds": round(time.perf_counter() - t0, 3)}


class GeoSearch:
    """The geolocation database and its fitted descriptor index, built once for many photos.

    ``placemine query A.jpg B.jpg ...`` geolocates every photo against the same database;
    reading the descriptors and fitting the index is most of one geolocation's time.

    Parameters
    ----------
    store, cfg, extra_positions, verdicts
        As :func:`geolocate_photo`.
    """

    def __init__(self, store: Store, cfg: GeolocConfig = GeolocConfig(),
                 extra_positions: np.ndarray | dict | None = None, verdicts: dict | None = None):
        self.store, self.cfg, self.extra_positions = store, cfg, extra_positions
        self.verdicts = verdicts
        self.db = read_geo_database(store, cfg.index.kinds, extra_positions)
        self.index = DescriptorIndex(cfg.index).fit(self.db.descriptors) if len(self.db) else None
        self._links: dict | None = None
        self._model: UncertaintyModel | None = None
        self._key: str | None = None
        self.calibration_source: str | None = None  # 'stored' (read) or 'computed', once known

    def links(self) -> dict:
        """:func:`read_instance_links` of the collection, read once."""
        if self._links is None:
            self._links = read_instance_links(self.store, self.cfg.auto.instance_min_inliers, self.verdicts)
        return self._links

    def _calibration_links(self) -> dict:
        return self.links() if self.cfg.method == "auto" else {}

    def calibration_key(self) -> str:
        """:func:`calibration_key` of this database and settings."""
        if self._key is None:
            self._key = calibration_key(self.db, self.cfg, self._calibration_links())
        return self._key

    def calibration(self) -> UncertaintyModel:
        """:func:`~geoloc.search.calibrate_uncertainty` over the whole database: the stored one
        when the database still is what it was computed from (``placemine describe`` stores
        it), else computed now; once per instance."""
        if self._model is None:
            self._model = read_calibration(self.store, self.calibration_key(), self.cfg)
            self.calibration_source = "stored"
            if self._model is None:
                self._model = calibrate_uncertainty(self.index, self.db, self.cfg, self._calibration_links())
                self.calibration_source = "computed"
        return self._model

    def locate(self, photo: str | os.PathLike | QueryPhoto, exclude_same_file: bool = True,
               with_map: bool = False, map_res_deg: float = 1.0,
               instance_hits: Sequence[tuple[int, int]] | None = None) -> dict:
        """Estimate where one photo was taken, against this database.

        Parameters
        ----------
        photo : the photo file (need not be in the database), or its :class:`QueryPhoto`
        exclude_same_file : leave out database photos with the same content (so a photo that
            is itself in the database is located from the others, not from its own GPS)
        with_map : also return ``prob_map`` ((180 / res, 360 / res) float64, sums to 1)
        map_res_deg : the map's cell size
        instance_hits : (image_id, spatial inliers) of collection photos already retrieved for
            this photo (``placemine query`` passes its own); by default, with ``method='auto'``
            and an indexed collection, the photo is retrieved here (TF-IDF + spatial re-rank)

        Returns
        -------
        dict
            :func:`geoloc.search.compose_answer`'s keys: the level that answered (``method``
            'instance', '1nn' or 'knn'), ``uncertainty_km`` (50 % radius, calibrated on
            held-out database photos), the scene estimate and its neighbours (+ ``prob_map``).
        """
        cfg = self.cfg
        q = photo if isinstance(photo, QueryPhoto) else QueryPhoto.read(photo, cfg.index.kinds)
        exclude = image_ids_with_hash(self.store, q.content_hash) if exclude_same_file else []
        # The whole database, the photo's own copies left out of the search only: its stored
        # calibration is that of the whole database (leave-one-out, so the photo's own row is one
        # of the photos held out), and one photo or many get the same answer.
        db, index = self.db, self.index
        exclude_rows = np.nonzero(np.isin(db.image_ids, np.asarray(exclude, np.int64)))[0]
        if len(db) - len(exclude_rows) == 0:
            db, index = db.subset(np.zeros(len(db), bool)), None
        if len(db) == 0:
            raise StoreError(f"the geolocation database is empty: no photo with GPS has descriptors "
                             f"{','.join(cfg.index.kinds)} (ingest photos with GPS, then run "
                             f"`placemine describe --kinds {','.join(cfg.index.kinds)}`)")
        est = locate_many(index, db, q.descriptors, cfg, exclude_rows=exclude_rows)[0]
        rows = est["rows"]
        paths = read_image_paths(self.store, [int(db.image_ids[i]) for i in rows[:1]])
        inst = self._instance(q.path, db, instance_hits, set(exclude)) if cfg.method == "auto" else None
        model = self.calibration()
        res = compose_answer(est, db, nn1_path=paths.get(int(db.image_ids[rows[0]])),
                             database_size=len(db) - len(exclude_rows),
                             excluded_self=bool(exclude), levels=(answer(est, inst, cfg, model), inst, model))
        if res.get("calibration") is not None:
            res["calibration"]["source"] = self.calibration_source  # 'stored' by describe, or 'computed' now
        if with_map:
            from geoloc.geo import probability_map

            res["prob_map"] = probability_map(db.lat_deg[rows], db.lon_deg[rows], est["weights"],
                                              bandwidth_km=cfg.locate.bandwidth_km, res_deg=map_res_deg)
        return res

    def _instance(self, path, db: GeoDatabase, instance_hits, exclude: set[int]) -> tuple | None:
        """The instance level: the GPS of collection photos verified against the photo."""
        if instance_hits is None:
            instance_hits = _retrieve_instance(self.store, path)
        hits = [(int(i), int(n)) for i, n in (instance_hits or []) if n >= self.cfg.auto.instance_min_inliers]
        if not hits:
            return None
        pos = {int(i): (float(a), float(b)) for i, a, b in zip(db.image_ids, db.lat_deg, db.lon_deg, strict=True)}
        return instance_level((np.array([i for i, _ in hits], np.int64),
                               np.array([n for _, n in hits], np.int64)), pos, exclude)


@dataclass(frozen=True)
class QueryPhoto:
    """A photo to geolocate, read once: its path, content hash and scene descriptors."""

    path: str | os.PathLike
    content_hash: str
    descriptors: dict  # kind -> (1, D) float32

    @classmethod
    def read(cls, path: str | os.PathLike, kinds: Sequence[str]) -> QueryPhoto:
        """Probe, decode and describe ``path`` (StoreError when it is no usable photo).

        The same rules as ingest and `placemine query`: a photo ingest would refuse (too
        small to describe, e.g. 1x1, corrupt, a decompression bomb) gets no location either.
        """
        from index.imageio import ImageDecodeError
        from index.photofiles import probe_file

        p = os.path.abspath(os.fspath(path))
        probe = probe_file((os.path.dirname(p), os.path.basename(p)))
        if not probe["ok"]:
            raise StoreError(f"{path}: {probe['reason']}")
        try:
            image, _ = load_image(path, max_size=DECODE_MAX_PX)
        except (ImageDecodeError, OSError) as e:
            raise StoreError(f"{path}: {e}") from None
        desc = {k: v[None, :] for k, v in describe_image(image, kinds).items()}
        return cls(path, probe["content_hash"], desc)


def geolocate_photo(store: Store, path: str | os.PathLike, cfg: GeolocConfig = GeolocConfig(),
                    extra_positions: np.ndarray | dict | None = None, verdicts: dict | None = None,
                    **how) -> dict:
    """Estimate where one photo was taken: :meth:`GeoSearch.locate` against a database built
    for it (for many photos, build one :class:`GeoSearch` and call its ``locate``).

    Parameters
    ----------
    store : Store (read-only is enough)
    path : the photo file (need not be in the database)
    cfg : GeolocConfig
    extra_positions : injected positions, see :func:`read_positions`
    verdicts : the match stage's judged pairs, see :func:`read_instance_links`
    **how : :meth:`GeoSearch.locate`'s ``exclude_same_file``, ``with_map``, ``map_res_deg``,
        ``instance_hits``

    Returns
    -------
    dict, as :meth:`GeoSearch.locate`
    """
    photo = QueryPhoto.read(path, cfg.index.kinds)  # a bad photo is refused before the database is read
    return GeoSearch(store, cfg, extra_positions, verdicts).locate(photo, **how)


def _retrieve_instance(store: Store, path) -> list[tuple[int, int]]:
    """(image_id, spatial inliers) of the photo's retrieved collection photos ([] unindexed)."""
    from index.search import SimilarPhotos

    try:
        search = SimilarPhotos(store)
    except (LookupError, StoreError):
        return []
    try:
        return [(h["image_id"], h["n_inliers"]) for h in search.query(path)]
    except ValueError:
        return []


# --- evaluation ------------------------------------------------------------------------------

# Below these, geoloc-eval warns that its figures mean little: 50 queries give a share to
# about +-7 points (one standard error at 50 %); a database of fewer than 100 photos or 20
# distinct places cannot stand for the rest of the world.
MIN_EVAL_QUERIES, MIN_EVAL_DATABASE, MIN_EVAL_PLACES = 50, 100, 20


@dataclass(frozen=True)
class EvalConfig:
    """``placemine geoloc-eval``: which photos are held out, and the search settings."""

    holdout_fraction: float = setting(0.1, "Share of geotagged photos held out as queries.", min=0, max=1,
                                      min_open=True)
    seed: int = setting(0, "Seed of the hold-out draw.")
    geoloc: GeolocConfig = field(default_factory=GeolocConfig)


def run_geoloc_eval(store: Store, cfg: EvalConfig = EvalConfig(), query_paths: Sequence[str] | None = None,
                    extra_positions: np.ndarray | dict | None = None, verdicts: dict | None = None) -> dict:
    """Hold geotagged photos out, locate them from the rest, score at 1 / 25 / 200 / 750 / 2500 km.

    Parameters
    ----------
    store : Store (writable: the run is recorded in ``runs``)
    cfg : EvalConfig; ``holdout_fraction`` and ``seed`` pick queries when ``query_paths`` is None
    query_paths : ``images.path`` values (or other known paths of a photo) to hold out
    extra_positions : see :func:`read_positions`
    verdicts : the match stage's judged pairs, see :func:`read_instance_links`

    Returns
    -------
    dict
        The report of :func:`geoloc.locate.evaluation_report` plus ``database_size``,
        ``unmatched_queries`` (paths that name no positioned, described photo), ``run_id``.
    """
    full = read_geo_database(store, cfg.geoloc.index.kinds, extra_positions)
    if len(full) < 2:
        raise StoreError(f"only {len(full)} photo(s) with GPS and descriptors "
                         f"{','.join(cfg.geoloc.index.kinds)}; need at least 2 to evaluate")
    unmatched: list[str] = []
    if query_paths is not None:
        is_q, unmatched = match_query_paths(query_paths, image_ids_by_path(store), full.image_ids)
    else:
        is_q = holdout_mask(len(full), cfg.holdout_fraction, cfg.seed)
    if is_q.all():
        raise StoreError("every photo is a query: the database would be empty")
    links = (read_instance_links(store, cfg.geoloc.auto.instance_min_inliers, verdicts)
             if cfg.geoloc.method == "auto" else {})
    db = full.subset(~is_q)
    with store.run("geoloc-eval", cfg) as run:
        report, _ = evaluate_split(db, full.subset(is_q), cfg.geoloc, links)
        run.counts.update(n=report["n"], database=int((~is_q).sum()),
                          median_km_knn=report["median_km"]["knn"], median_km_auto=report["median_km"]["auto"],
                          within_uncertainty=report["within_uncertainty"])
    warnings = []
    if report["n"] < MIN_EVAL_QUERIES:
        warnings.append(f"only {report['n']} queries: a share within a radius is known to about "
                        f"+-{100 * 0.5 / max(1, report['n']) ** 0.5:.0f} points")
    places = distinct_places(db.lat_deg, db.lon_deg)
    if len(db) < MIN_EVAL_DATABASE or places < MIN_EVAL_PLACES:
        warnings.append(f"the database holds {len(db)} photos at {places} distinct places (25 km cells): "
                        "too few to say how geolocation does on photos from elsewhere")
    return {**report, "database_size": int((~is_q).sum()), "database_places": places,
            "unmatched_queries": unmatched, "warnings": warnings, "run_id": run.run_id}
