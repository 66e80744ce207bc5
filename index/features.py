"""SIFT keypoints and descriptors for every image (`placemine extract`).

The core (:func:`extract_sift`) turns one greyscale image into keypoints and uint8 SIFT
descriptors; :func:`run_extract` runs it over the collection on all cores (or a Dask cluster)
through :class:`index.executor.Executor`, committing every ``chunk_images`` images so that an
interrupted run resumes where it stopped. Images already in ``features`` or ``feature_errors``
are skipped.

Keypoints are stored as ``(x_px, y_px, scale_px, orientation_rad)`` in the oriented
full-resolution image (``images.width`` x ``images.height``), with pixel centres at integer
coordinates (OpenCV's convention; add 0.5 to x and y for COLMAP's). ``scale_px`` is half of
OpenCV's keypoint ``size`` (the radius of the described region) and pycolmap's scale; both are
divided by the decode ``scale`` like the coordinates.

The default extractor was chosen by measurement (``bench/features_extractors.py``, figures in
``bench/results/features_extractors.json``): OpenCV's SIFT is about 5x faster than pycolmap's CPU SIFT
on these photos at the same image size and yields as many verified pairs. Run with COLMAP's
contrast threshold and unbiased upsampling (see :class:`ExtractConfig`), it also gives camera
centres as accurate as pycolmap's own pipeline on the Strecha scenes (``bench/sfm_strecha.py``).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from index.config import setting
from index.store import Store, StoreError, decode_array, encode_array

if TYPE_CHECKING:  # the stage runner (and its process pool) only for run_extract
    from index.stage import Progress

EXTRACTORS = ("opencv-sift", "pycolmap-sift")


@dataclass(frozen=True)
class ExtractConfig:
    """Settings of the feature extraction.

    Parameters
    ----------
    max_image_size : int
        Images are downscaled so their longer side is at most this many pixels before SIFT
        (1600 px keeps enough detail for matching while bounding the time per photo).
    max_features : int
        Keep at most this many keypoints per image (the strongest by detector response).
    extractor : {'opencv-sift', 'pycolmap-sift'}
        Which SIFT implementation to run.
    contrast_threshold : float
        OpenCV's ``contrastThreshold`` (divided by the 3 layers per octave inside OpenCV).
        0.02 is COLMAP's ``peak_threshold`` (0.02 / 3). OpenCV's default 0.04 kept about 4,500
        keypoints of a 1536 px Strecha photo where COLMAP keeps 8,192; at 0.02 the
        ``max_features`` cap is reached and the strongest (by DoG response) are kept. Measured
        with ``bench/sfm_strecha.py``: Herz-Jesus-P8 median camera error 18.5 -> 11.2 mm.
    precise_upscale : bool
        OpenCV's ``enable_precise_upscale``: the doubled first octave maps pixel ``x`` to
        ``2x``. Without it OpenCV's keypoints sit 0.25 px right and down of where COLMAP's SIFT
        finds the same blobs (and are 1 % larger), a bias of the upsampling (measured on
        Herz-Jesus-P8, 1,850 co-located keypoints). Together with 0.02: fountain-P11
        9.6 -> 7.0 mm, Herz-Jesus-P8 18.5 -> 10.3 mm, at the same extraction time.
    chunk_images : int
        Images per committed chunk (a crash loses at most one chunk of work).
    """

    max_image_size: int = setting(1600, "Downscale photos so the longer side is at most this many pixels.",
                                  min=16)
    max_features: int = setting(8192, "Keypoints kept per photo (strongest first).", min=1)
    extractor: str = setting("opencv-sift", "SIFT implementation.", choices=EXTRACTORS)
    contrast_threshold: float = setting(0.02, "OpenCV SIFT contrastThreshold (0.02 = COLMAP's peak "
                                              "threshold).", min=0, min_open=True)
    precise_upscale: bool = setting(True, "OpenCV's precise upscaling of the first octave (keypoints "
                                          "where COLMAP's SIFT puts them).")
    chunk_images: int = setting(64, "Photos per committed chunk.", flags=("--chunk",), min=1)

    def __post_init__(self):
        if self.extractor not in EXTRACTORS:
            raise ValueError(f"unknown extractor {self.extractor!r}; choose one of {', '.join(EXTRACTORS)}")
        if self.max_image_size < 16:
            raise ValueError("max_image_size must be at least 16 px")
        if self.max_features < 1:
            raise ValueError("max_features must be positive")
        if self.chunk_images < 1:
            raise ValueError("chunk_images must be positive")
        if not self.contrast_threshold > 0:
            raise ValueError("contrast_threshold must be positive")


# --- the pure core -----------------------------------------------------------------------------

_SIFT_CACHE: dict = {}


def _opencv_sift(grey: np.ndarray, max_features: int, contrast_threshold: float,
                 precise_upscale: bool) -> tuple[np.ndarray, np.ndarray]:
    import cv2

    key = ("cv", max_features, float(contrast_threshold), bool(precise_upscale))
    sift = _SIFT_CACHE.get(key)
    if sift is None:
        sift = _SIFT_CACHE[key] = cv2.SIFT_create(nfeatures=max_features,
                                                  contrastThreshold=float(contrast_threshold),
                                                  enable_precise_upscale=bool(precise_upscale))
    kps, desc = sift.detectAndCompute(grey, None)
    if desc is None or len(kps) == 0:
        return np.zeros((0, 4), np.float32), np.zeros((0, 128), np.uint8)
    kp = np.array([(k.pt[0], k.pt[1], k.size / 2.0, np.deg2rad(k.angle)) for k in kps], dtype=np.float32)
    # OpenCV's SIFT descriptors are already integers in 0..255 stored as float32.
    d = np.clip(np.rint(desc), 0, 255).astype(np.uint8)
    # nfeatures can be exceeded by keypoints with several orientations; cut to the limit.
    return kp[:max_features], d[:max_features]


def _pycolmap_sift(grey: np.ndarray, max_features: int) -> tuple[np.ndarray, np.ndarray]:
    from index.processes import keep_signal_handlers

    with keep_signal_handlers():  # glog's SIGTERM handler would print a C stack trace
        import pycolmap

    key = ("colmap", max_features)
    sift = _SIFT_CACHE.get(key)
    if sift is None:
        opts = pycolmap.FeatureExtractionOptions()
        opts.num_threads = 1
        opts.sift.max_num_features = max_features
        # L2-normalised descriptors convert to COLMAP's uint8 the way COLMAP does (x 512).
        opts.sift.normalization = pycolmap.Normalization.L2
        sift = _SIFT_CACHE[key] = pycolmap.Sift(opts, pycolmap.Device.cpu)
    kp, desc = sift.extract(np.ascontiguousarray(grey))
    if len(kp) == 0:
        return np.zeros((0, 4), np.float32), np.zeros((0, 128), np.uint8)
    kp = np.asarray(kp, dtype=np.float32).copy()
    kp[:, :2] -= 0.5  # COLMAP puts pixel centres at +0.5
    d = np.clip(np.rint(np.asarray(desc, np.float32) * 512.0), 0, 255).astype(np.uint8)
    return kp[:max_features], d[:max_features]


def extract_sift(grey: np.ndarray, cfg: ExtractConfig = ExtractConfig()) -> tuple[np.ndarray, np.ndarray]:
    """SIFT keypoints and descriptors of one greyscale image.

    Parameters
    ----------
    grey : (H, W) uint8
        The image (already resized by the caller: ``cfg.max_image_size`` is not read here).
    cfg : ExtractConfig
        ``max_features`` (at most this many keypoints, strongest first), ``extractor``, and
        OpenCV's detector settings ``contrast_threshold``, ``precise_upscale`` (pycolmap uses
        COLMAP's own).

    Returns
    -------
    keypoints : (N, 4) float32
        ``x_px, y_px, scale_px, orientation_rad`` in the pixels of ``grey``.
    descriptors : (N, 128) uint8
        SIFT descriptors (not RootSIFT).
    """
    if grey.ndim != 2 or grey.dtype != np.uint8:
        raise ValueError(f"extract_sift needs an (H, W) uint8 image, got {grey.shape} {grey.dtype}")
    if cfg.extractor == "opencv-sift":
        return _opencv_sift(grey, cfg.max_features, cfg.contrast_threshold, cfg.precise_upscale)
    if cfg.extractor == "pycolmap-sift":
        return _pycolmap_sift(grey, cfg.max_features)
    raise ValueError(f"unknown extractor {cfg.extractor!r}")


def to_full_resolution(keypoints: np.ndarray, scale: float) -> np.ndarray:
    """Map keypoints from processed pixels to the oriented full-resolution image.

    Parameters
    ----------
    keypoints : (N, 4) float32
    scale : float
        ``processed_px / original_px`` as returned by :func:`index.imageio.load_image`.

    Returns
    -------
    (N, 4) float32
    """
    out = keypoints.astype(np.float32, copy=True)
    # pixel centres at integers: x_full + 0.5 = (x + 0.5) / scale
    out[:, :2] = (out[:, :2] + 0.5) / scale - 0.5
    out[:, 2] /= scale
    return out


def rootsift(descriptors: np.ndarray) -> np.ndarray:
    """RootSIFT (Arandjelovic & Zisserman 2012): L1-normalise, then take the square root.

    Euclidean distance between RootSIFT vectors equals the Hellinger kernel between the
    original SIFT histograms, which retrieves better than plain SIFT.

    Parameters
    ----------
    descriptors : (N, 128) uint8 or float

    Returns
    -------
    (N, 128) float32
        Unit L2 norm rows (all-zero rows stay zero).
    """
    d = np.asarray(descriptors, dtype=np.float32)
    s = d.sum(axis=1, keepdims=True)
    return np.sqrt(d / np.maximum(s, 1e-12), dtype=np.float32)


# --- the worker task ---------------------------------------------------------------------------


def _extract_task(item: tuple) -> tuple[np.ndarray, np.ndarray, float]:
    """Executor task: ``(image_id, path, cfg)`` -> features."""
    from index.imageio import load_image

    _, path, cfg = item
    grey, scale = load_image(path, max_size=cfg.max_image_size, grey=True)
    kp, desc = extract_sift(grey, cfg)
    return to_full_resolution(kp, scale), desc, float(scale)


def extract_file(path: str | os.PathLike, cfg: ExtractConfig = ExtractConfig()
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Features of one photo file, as :func:`run_extract` would store them.

    Returns
    -------
    keypoints : (N, 4) float32 in the oriented full-resolution image
    descriptors : (N, 128) uint8
    """
    kp, desc, _ = _extract_task((0, str(path), cfg))
    return kp, desc


# --- the adapter -------------------------------------------------------------------------------


def _todo(store: Store) -> list[tuple[int, str]]:
    rows = store.query_df(
        "SELECT image_id, root, path FROM images "
        "WHERE image_id NOT IN (SELECT image_id FROM features) "
        "AND image_id NOT IN (SELECT image_id FROM feature_errors) ORDER BY image_id")
    return [(int(i), os.path.join(r, p)) for i, r, p in zip(rows["image_id"], rows["root"], rows["path"], strict=True)]


def images_not_extracted(store: Store, cfg: ExtractConfig | None = None) -> np.ndarray:
    """Ingested photos with neither features nor a recorded feature error (what a rerun of
    `extract` would do), ascending ``(N,) int64``: none once the stage has run."""
    return np.asarray([i for i, _ in _todo(store)], np.int64)


# Features per row of feature_blocks: 256 x (128 + 16) bytes = 36 KiB, so the 2,048 rows of
# a vector that DuckDB pins at once while checkpointing stay ~74 MiB, whatever the photos'
# feature counts (one ~1.1 MiB row per photo at 8,192 features failed past ~900 photos).
FEATURES_PER_BLOCK = 256
# DuckDB's memory while moving an earlier release's arrays to blocks (at most half the RAM)
LEGACY_MOVE_MEMORY_MB = 3072


def feature_block_rows(image_id: int, keypoints: np.ndarray, descriptors: np.ndarray,
                       per_block: int = FEATURES_PER_BLOCK) -> list[tuple[int, int, bytes, bytes]]:
    """One photo's arrays as ``feature_blocks`` rows (pure).

    Parameters
    ----------
    image_id : int
    keypoints : (N, 4) float32
    descriptors : (N, 128) uint8
    per_block : int
        Features per row.

    Returns
    -------
    list of (image_id, block, keypoints BLOB, descriptors BLOB), ``ceil(N / per_block)`` rows
    (none for N = 0); row ``b`` holds features ``b * per_block`` .. ``(b + 1) * per_block - 1``.
    """
    n = len(keypoints)
    if len(descriptors) != n:
        raise ValueError(f"{n} keypoints but {len(descriptors)} descriptors")
    return [(int(image_id), b // per_block, encode_array(keypoints[b:b + per_block], np.float32, (4,)),
             encode_array(descriptors[b:b + per_block], np.uint8, (128,))) for b in range(0, n, per_block)]


def _insert_blocks(store: Store, rows: list[tuple[int, int, bytes, bytes]]) -> None:
    import pyarrow as pa

    # rows of feature_block_rows, one Arrow insert
    if rows:
        i, b, k, d = zip(*rows, strict=True)
        store.insert_arrow("feature_blocks", pa.table({
            "image_id": pa.array(i, pa.int32()), "block": pa.array(b, pa.int32()),
            "keypoints": pa.array(k, pa.binary()), "descriptors": pa.array(d, pa.binary())}))


def move_arrays_to_blocks(store: Store, batch: int = 64) -> int:
    """Move the arrays of photos extracted by an earlier release (in their ``features`` row)
    to ``feature_blocks``, once, so that a later checkpoint of ``features`` never pins them.

    Per batch of photos one transaction writes their blocks (after deleting any a killed run
    left, so a rerun resumes); the last one drops the old arrays (``DROP COLUMN`` reads no
    data) and adds the columns back, NULL. Reading works throughout (:func:`read_arrays`).

    Returns
    -------
    int
        Photos moved (0 when there was nothing to move).
    """
    ids = [int(r[0]) for r in store.con.execute(
        "SELECT image_id FROM features WHERE keypoints IS NOT NULL ORDER BY image_id").fetchall()]
    if not ids:
        return 0
    # Reading those rows allocates a vector of them at once (~1 GiB for a few thousand photos
    # of ~340 KB), more than the cap allows: the move runs once under a larger one.
    cap = store.con.execute("SELECT current_setting('memory_limit')").fetchall()[0][0]
    ram_mb = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2**20
    store.con.execute(f"SET memory_limit = '{max(512, min(LEGACY_MOVE_MEMORY_MB, ram_mb // 2))}MB'")
    try:
        for s in range(0, len(ids), batch):
            part = ids[s:s + batch]
            got = read_arrays(store, part)
            rows = [r for i in part for r in feature_block_rows(i, *got[i])]
            with store.transaction():
                store.con.execute("DELETE FROM feature_blocks WHERE image_id IN (SELECT unnest(?::INTEGER[]))",
                                  [part]).fetchall()
                _insert_blocks(store, rows)
        with store.transaction():
            for col in ("keypoints", "descriptors"):
                store.con.execute(f"ALTER TABLE features DROP COLUMN {col}").fetchall()
                store.con.execute(f"ALTER TABLE features ADD COLUMN {col} BLOB").fetchall()
    finally:
        store.con.execute(f"SET memory_limit = '{cap}'")
    return len(ids)


def _write_chunk(store: Store, done: list, errors: list, extractor: str, run_id: int) -> None:
    import pyarrow as pa

    # inside the stage runner's transaction of the chunk: the features row says the photo is
    # done, its arrays go to feature_blocks (features.keypoints / descriptors stay NULL)
    if done:
        store.insert_arrow("features", pa.table({
            "image_id": pa.array([d[0] for d in done], pa.int32()),
            "n_features": pa.array([len(d[2]) for d in done], pa.int32()),
            "keypoints": pa.nulls(len(done), pa.binary()),
            "descriptors": pa.nulls(len(done), pa.binary()),
            "extract_scale": pa.array([d[3] for d in done], pa.float64()),
            "extractor": pa.array([extractor] * len(done), pa.string()),
            "run_id": pa.array([run_id] * len(done), pa.int32()),
        }))
        _insert_blocks(store, [r for d in done for r in feature_block_rows(d[0], d[1], d[2])])
    if errors:
        store.insert_arrow("feature_errors", pa.table({
            "image_id": pa.array([e[0] for e in errors], pa.int32()),
            "reason": pa.array([e[1] for e in errors], pa.string()),
        }))


# the settings that change what a feature is (not how the work is chunked)
FEATURE_SETTINGS = ("max_image_size", "max_features", "extractor", "contrast_threshold", "precise_upscale")


def collection_extract_config(store: Store) -> ExtractConfig:
    """The settings the collection's features were extracted with.

    Read from the last ``extract`` run that extracted images (a rerun that found every image
    done extracted nothing, whatever it was given). A query photo must be extracted the same
    way to match the collection.
    """
    rows = store.con.execute(
        "SELECT config_json, counts_json FROM runs WHERE stage = 'extract' AND status = 'ok' ORDER BY run_id DESC"
    ).fetchall()
    for cfg_json, counts_json in rows:
        counts = json.loads(counts_json) if counts_json else {}
        if counts.get("images", 1) == 0:
            continue
        d = json.loads(cfg_json)
        got = {k: v for k, v in d.items() if k in FEATURE_SETTINGS}
        # Databases extracted before these settings existed used OpenCV's own defaults.
        got.setdefault("contrast_threshold", 0.04)
        got.setdefault("precise_upscale", False)
        return ExtractConfig(**got)
    return ExtractConfig()


def _check_same_settings(store: Store, cfg: ExtractConfig) -> None:
    """Refuse to add features made with other settings to a collection (they would not match)."""
    if store.count("features") == 0:
        return
    have = collection_extract_config(store)
    diff = [f"{k}={getattr(have, k)!r} (asked {getattr(cfg, k)!r})" for k in FEATURE_SETTINGS
            if getattr(have, k) != getattr(cfg, k)]
    if diff:
        raise StoreError("this collection's features were extracted with " + ", ".join(diff) +
                         "; extract with the same settings, or into a new database")


def run_extract(store: Store, cfg: ExtractConfig = ExtractConfig(), workers: int | None = None,
                dask_address: str | None = None, progress: Progress = True,
                max_chunks: int | None = None) -> dict:
    """Extract features of every image not yet done and store them in ``features``.

    Parameters
    ----------
    store : Store
    cfg : ExtractConfig
    workers : int, optional
        Local worker processes (default all cores).
    dask_address : str, optional
        Run the per-image tasks on this Dask scheduler.
    progress : bool or callable
        A progress bar on stderr, or a callback given the photos finished (see
        :class:`index.stage.ProgressBar`).
    max_chunks : int, optional
        Stop after committing this many chunks (used to test resuming).

    Returns
    -------
    dict
        ``images`` (processed now), ``features`` (keypoints written), ``empty`` (images with
        no keypoint), ``errors`` (decode failures recorded), ``skipped`` (done before).
    """
    _check_same_settings(store, cfg)
    from index.stage import Chunks, Execution, run_chunked

    with store.run("extract", cfg) as run:
        moved = move_arrays_to_blocks(store)
        todo = _todo(store)
        n_total = store.count("images")
        counts = run.counts
        if moved:
            counts["photos_moved_to_blocks"] = moved
        counts.update({"images": 0, "features": 0, "empty": 0, "errors": 0, "skipped": n_total - len(todo)})
        t0 = time.perf_counter()

        def write(done: list, failed: list) -> dict:
            rows = [(item[0], *res) for item, res in done]
            _write_chunk(store, rows, [(item[0], err.message) for item, err in failed], cfg.extractor, run.run_id)
            return {"images": len(rows) + len(failed), "features": sum(len(r[2]) for r in rows),
                    "empty": sum(len(r[2]) == 0 for r in rows), "errors": len(failed)}

        work = Chunks([(i, p, cfg) for i, p in todo], _extract_task, write, chunk=cfg.chunk_images,
                      total=len(todo), unit="img")
        run_chunked(store, run, work, Execution(workers, dask_address, progress, max_chunks=max_chunks))
        counts["seconds"] = round(time.perf_counter() - t0, 3)
    return dict(counts)


# --- readers -----------------------------------------------------------------------------------


def read_arrays(store: Store, image_ids: list[int], descriptors: bool = True
                ) -> dict[int, tuple[np.ndarray, np.ndarray | None]]:
    """Keypoints (and descriptors) of the given photos: one query per table, blocks joined.

    A photo extracted before ``feature_blocks`` existed has its arrays in its ``features``
    row; a later one in its blocks (its ``features`` arrays are NULL).

    Returns
    -------
    dict of int -> (keypoints (N, 4) float32, descriptors (N, 128) uint8 or None when not
    asked for); photos without a ``features`` row are absent.
    """
    # No NULL comes back (the arrays of a photo stored in blocks are NULL in its features row):
    # a column with NULLs is a masked array, and the first one loads numpy.ma (a tenth of the
    # first query's answer on a loaded machine)
    arrays = ("coalesce(keypoints, ''::BLOB) AS keypoints, coalesce(descriptors, ''::BLOB) AS descriptors"
              if descriptors else "coalesce(keypoints, ''::BLOB) AS keypoints")
    ids = [int(i) for i in image_ids]
    rows = store.query_df(f"SELECT image_id, keypoints IS NULL AS in_blocks, {arrays} FROM features "
                          "WHERE image_id IN (SELECT unnest(?::INTEGER[]))", [ids])
    out: dict[int, tuple[np.ndarray, np.ndarray | None]] = {}
    blocked = []
    for j, (i, in_blocks, kb) in enumerate(zip(rows["image_id"], rows["in_blocks"], rows["keypoints"], strict=True)):
        if in_blocks:
            blocked.append(int(i))
        else:
            out[int(i)] = (decode_array(kb, np.float32, (4,)),
                           decode_array(rows["descriptors"][j], np.uint8, (128,)) if descriptors else None)
    if blocked:
        cols = "keypoints, descriptors" if descriptors else "keypoints"
        b = store.query_df(f"SELECT image_id, {cols} FROM feature_blocks WHERE image_id IN "
                           "(SELECT unnest(?::INTEGER[])) ORDER BY image_id, block", [blocked])
        kp: dict[int, list] = {i: [] for i in blocked}
        de: dict[int, list] = {i: [] for i in blocked}
        for j, (i, kb) in enumerate(zip(b["image_id"], b["keypoints"], strict=True)):
            kp[int(i)].append(decode_array(kb, np.float32, (4,)))
            if descriptors:
                de[int(i)].append(decode_array(b["descriptors"][j], np.uint8, (128,)))
        for i in blocked:  # a photo with no feature has no block
            out[i] = (np.concatenate(kp[i]) if kp[i] else np.zeros((0, 4), np.float32),
                      (np.concatenate(de[i]) if de[i] else np.zeros((0, 128), np.uint8)) if descriptors else None)
    return out


def iter_features(store: Store, image_ids: Iterable[int] | None = None, batch: int = 256
                  ) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
    """Stream features image by image, reading ``batch`` images per query (bounded memory).

    Parameters
    ----------
    store : Store
    image_ids : iterable of int, optional
        Which images (default every image with a ``features`` row), in this order; ids
        without a row are skipped.
    batch : int
        Images per database round trip (at most :data:`MAX_QUERY_PHOTOS`).

    Yields
    ------
    image_id : int
    keypoints : (N, 4) float32
    descriptors : (N, 128) uint8
    """
    if image_ids is None:
        ids = store.query_df("SELECT image_id FROM features ORDER BY image_id")["image_id"]
    else:
        ids = np.asarray(list(image_ids), dtype=np.int64)
    step = max(1, min(int(batch), MAX_QUERY_PHOTOS))
    since_release = 0
    for s in range(0, len(ids), step):
        part = [int(i) for i in ids[s:s + step]]
        got = read_arrays(store, part)
        since_release += len(part)
        if since_release >= RELEASE_EVERY_PHOTOS or (len(ids) > step and s + step >= len(ids)):
            # the caller holds what it keeps; DuckDB's copies of the blocks would only fill
            # its cap (a streaming read of every photo left ~0.45 GB behind for later stages).
            # Not after one read (a query's few photos): their blocks are a few MB, and
            # evicting them cost a one-photo `placemine query` 20-70 ms
            store.release_cache()
            since_release = 0
        # a writer streaming every photo (the vocabulary's sample) lets a waiting reader in
        # between two reads (a no-op otherwise, see index.dblock)
        store.let_readers_in()
        for i in part:
            if i in got:
                yield i, got[i][0], got[i][1]


# Photos per query when streaming features. Reading the ~230 photos of a match chunk of a
# 5,000-photo database 256 a query peaked 0.55 GB above the features read, 32 a query 0.25
# GB, and took 8.8 rather than 11.9 s (one run each, DuckDB's blocks handed back per chunk).
MAX_QUERY_PHOTOS = 32
# DuckDB's cached blocks are handed back after this many photos (and at the end). After every
# query of 32, reading the 5,000 photos to assign words took 32.7 s in a scale run (11.5 s in
# an earlier run that kept them); streaming a 1,000-photo database, back to back twice: 2.95
# and 2.47 s releasing every 32 photos, 1.40 and 1.58 s every 256.
RELEASE_EVERY_PHOTOS = 256


def read_features(store: Store, image_ids: Iterable[int] | None = None
                  ) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Features of the given images (default all) as ``{image_id: (keypoints, descriptors)}``
    (read as :func:`iter_features` streams them).

    Returns
    -------
    dict of int -> (keypoints (N, 4) float32, descriptors (N, 128) uint8)
    """
    return {i: (k, d) for i, k, d in iter_features(store, image_ids)}


def read_keypoints(store: Store, image_ids: Iterable[int], batch: int = 512) -> dict[int, np.ndarray]:
    """Keypoints of the given images without decoding their descriptors.

    Returns
    -------
    dict of int -> (N, 4) float32 x, y, scale, orientation (ids without features are absent)
    """
    ids = [int(i) for i in image_ids]
    out: dict[int, np.ndarray] = {}
    for s in range(0, len(ids), batch):
        out.update({i: k for i, (k, _) in read_arrays(store, ids[s:s + batch], descriptors=False).items()})
    return out


def extracted_image_ids(store: Store) -> list[int]:
    """Ids of the images with at least one feature, ascending (no BLOBs read)."""
    return [int(r[0]) for r in store.con.execute(
        "SELECT image_id FROM features WHERE n_features > 0 ORDER BY image_id").fetchall()]
