"""Ingest: walk a folder of photos into the ``images`` table with their EXIF (the store adapter).

The pure parts live apart: :mod:`index.photofiles` (which files are photos, probing one file:
hash, decode, size), :mod:`index.exif` (EXIF fields, GPS, focal length in pixels) and
:mod:`index.csvinput` (GPS and tags CSVs, their file-and-line problems and conflicts).
:func:`run_ingest` walks the folder, probes files on all cores through the stage runner and
writes in chunks, so a rerun skips what is stored and an interrupted job resumes. Identical
files (same content hash) are one image with several paths. A bad file becomes an
``ingest_errors`` row and the job goes on. :func:`apply_gps_csv` and :func:`apply_tags_csv`
write what the CSVs say about the stored photos.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa

from index.config import setting
from index.csvinput import (
    CsvError,
    GpsCsvError,
    parse_tags,
    read_gps_csv,
    read_tags_csv,
    resolve_gps_images,
    resolve_gps_rows,
    tags_by_image,
)
from index.exif import FULL_FRAME_DIAGONAL_MM, focal_px_from_exif, parse_exif, parse_gps
from index.photofiles import MIN_SIDE_PX, PHOTO_EXTENSIONS, probe_file, safe_text, walk_photos
from index.stage import Chunks, Execution, Progress, run_chunked
from index.store import Store, ended_status

# Names callers knew here before the pure cores moved out (index.exif, index.csvinput,
# index.photofiles); `probe_file` is also looked up here by run_ingest at call time.
__all__ = ["CsvError", "FULL_FRAME_DIAGONAL_MM", "GpsCsvError", "IngestConfig", "IngestSummary",
           "MIN_SIDE_PX", "PHOTO_EXTENSIONS", "apply_gps_csv", "apply_tags_csv",
           "focal_px_from_exif", "new_images_of_chunk", "parse_exif", "parse_gps", "parse_tags",
           "probe_file", "read_gps_csv", "read_tags_csv", "run_ingest", "walk_photos"]


@dataclass(frozen=True)
class IngestConfig:
    """Settings of an ingest run.

    Parameters
    ----------
    chunk_files : int
        Files probed per committed chunk.
    gps_csv : str, optional
        CSV with ``path`` (or ``file``), ``lat_deg``, ``lon_deg`` columns (paths relative to the
        ingested folder) that fills or overrides EXIF GPS.
    tags_csv : str, optional
        CSV with ``path`` (or ``file``) and ``tags`` columns (tags separated by spaces or
        commas, paths relative to the ingested folder): the photos' tags, stored in
        ``image_tags`` (replacing the tags of the photos it names).
    follow_links : bool
        Follow symbolic links to folders while walking.
    """

    chunk_files: int = setting(256, "Files probed per committed chunk.", flags=("--chunk",), min=1)
    gps_csv: str | None = setting(None, "CSV with path (or file), lat_deg, lon_deg: fills or overrides EXIF GPS.",
                                  metavar="CSV")
    follow_links: bool = setting(False, "Follow symbolic links to folders while walking.")
    tags_csv: str | None = setting(None, "CSV with path (or file), tags (separated by spaces or commas): the "
                                         "photos' tags.", metavar="CSV")


# --- the stage ---------------------------------------------------------------------------------

_IMAGE_COLUMNS = ["image_id", "path", "root", "content_hash", "bytes", "format", "width", "height",
                  "orientation", "lat_deg", "lon_deg", "alt_m", "gps_source", "taken_at",
                  "focal_mm", "focal_35mm", "focal_px", "make", "model", "artist", "camera_serial"]

_ARROW_TYPES = {"image_id": pa.int32(), "bytes": pa.int64(), "width": pa.int32(),
                "height": pa.int32(), "orientation": pa.int16(), "lat_deg": pa.float64(),
                "lon_deg": pa.float64(), "alt_m": pa.float64(), "taken_at": pa.timestamp("us"),
                "focal_mm": pa.float64(), "focal_35mm": pa.float64(), "focal_px": pa.float64()}


def _arrow(rows: list[dict], columns: list[str]) -> pa.Table:
    return pa.table({c: pa.array([r.get(c) for r in rows], type=_ARROW_TYPES.get(c, pa.string()))
                     for c in columns})


@dataclass
class IngestSummary:
    """What an ingest run did."""

    root: str
    found: int = 0
    new_images: int = 0
    duplicates: int = 0
    already: int = 0
    errors: int = 0
    skipped_other: int = 0
    skipped_by_ext: dict | None = None
    seconds: float = 0.0
    gps_csv: dict | None = None
    tags_csv: dict | None = None
    unreadable_folders: int = 0

    @property
    def images_per_s(self) -> float:
        done = self.new_images + self.duplicates + self.errors - self.unreadable_folders
        return done / self.seconds if self.seconds > 0 else 0.0

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        d["images_per_s"] = round(self.images_per_s, 1)
        d["seconds"] = round(self.seconds, 3)
        return d


def run_ingest(store: Store, root: str | os.PathLike, cfg: IngestConfig = IngestConfig(),
               workers: int | None = None, dask_address: str | None = None,
               progress: Progress = False) -> IngestSummary:
    """Ingest every photo under ``root`` that the store does not hold yet.

    Parameters
    ----------
    store : Store
        Open for writing.
    root : path-like
        Folder to walk recursively.
    cfg : IngestConfig
    workers, dask_address
        Where probing runs (see :class:`index.executor.Executor`).
    progress : bool or callable
        A progress bar on stderr, or a callback given the files probed (see
        :class:`index.stage.ProgressBar`).

    Returns
    -------
    IngestSummary
    """
    root_abs = str(Path(root).resolve())
    if not os.path.isdir(root_abs):
        raise FileNotFoundError(f"no such folder: {root}")
    try:
        os.listdir(root_abs)
    except OSError as e:
        raise PermissionError(f"cannot read folder {root}: {e.strerror or e}") from None
    # A bad GPS CSV is found before the folder is walked and anything is committed.
    gps_rows = read_gps_csv(cfg.gps_csv) if cfg.gps_csv else None
    if cfg.tags_csv:
        read_tags_csv(cfg.tags_csv)  # the same for a bad tags CSV (applied after the walk)
    t0 = time.perf_counter()
    summary = IngestSummary(root=root_abs)
    run = store.start_run("ingest", {**cfg.__dict__, "root": root_abs})
    photos, skipped, folder_errors = walk_photos(root_abs, cfg.follow_links)
    summary.found = len(photos)
    summary.skipped_other = sum(skipped.values())
    summary.skipped_by_ext = skipped
    _write_folder_errors(store, root_abs, folder_errors, summary)
    known = {r[0] for r in store.con.execute(
        "SELECT path FROM image_paths WHERE root = ?", [root_abs]).fetchall()}
    todo = [p for p in photos if safe_text(p) not in known]
    summary.already = len(photos) - len(todo)

    def write(done: list, failed: list) -> None:
        chunk = [(rel, res) for (_, rel), res in done]
        chunk += [(rel, {"ok": False, "reason": f"probe failed: {err.message}", "bytes": None})
                  for (_, rel), err in failed]
        _write_chunk(store, root_abs, chunk, summary)

    try:
        # Interrupted (Ctrl-C, a dead worker, a full disk): the runner still writes what was
        # probed, so a rerun resumes after it; the run is recorded as not finished. In walk
        # order, so chunks (and the image ids given per chunk) do not depend on which worker
        # finished first.
        work = Chunks([(root_abs, p) for p in todo], probe_file, write, chunk=cfg.chunk_files, total=len(todo),
                      unit="img", ordered=True)
        run_chunked(store, run, work, Execution(workers if len(todo) > 8 else 1, dask_address, progress))
    except BaseException as e:
        store.finish_run(run, status=ended_status(e), found=summary.found, new_images=summary.new_images,
                         duplicates=summary.duplicates, errors=summary.errors)
        raise
    if cfg.gps_csv:
        summary.gps_csv = apply_gps_csv(store, root_abs, cfg.gps_csv, parsed=gps_rows)
    if cfg.tags_csv:
        summary.tags_csv = apply_tags_csv(store, root_abs, cfg.tags_csv)
    summary.seconds = time.perf_counter() - t0
    store.finish_run(run, found=summary.found, new_images=summary.new_images,
                     duplicates=summary.duplicates, errors=summary.errors,
                     unreadable_folders=summary.unreadable_folders,
                     images_per_s=round(summary.images_per_s, 1))
    return summary


def _write_folder_errors(store: Store, root: str, folder_errors: list[tuple[str, str]],
                         summary: IngestSummary) -> None:
    """Record the folders that could not be read; forget those readable again."""
    with store.transaction():
        store.con.execute("DELETE FROM ingest_errors WHERE root = ? AND starts_with(reason, "
                          "'unreadable folder')", [root])
        if folder_errors:
            store.insert_arrow("ingest_errors", pa.table({
                "root": [root] * len(folder_errors),
                "path": [safe_text(rel) for rel, _ in folder_errors],
                "reason": [r for _, r in folder_errors],
                "bytes": pa.array([None] * len(folder_errors), pa.int64())}), on_conflict="replace")
    summary.unreadable_folders = len(folder_errors)
    summary.errors += len(folder_errors)


def new_images_of_chunk(chunk: Iterable[tuple[str, dict]], known_hashes: Iterable[str], root: str
                        ) -> tuple[list[tuple[str, dict]], list[tuple[str, dict]], list[dict]]:
    """Which probe results of a chunk are new photos, which are more paths of known ones (pure).

    Parameters
    ----------
    chunk : iterable of (relpath, probe result)
        :func:`index.photofiles.probe_file` results.
    known_hashes : iterable of str
        Content hashes already stored.
    root : str
        The ingested folder (stored with every row).

    Returns
    -------
    ok : list of (relpath, result)
        The readable photos, sorted by path, so the first path of a duplicate does not depend
        on which worker finished first.
    bad : list of (relpath, result)
        The refused files, in chunk order.
    new_rows : list of dict
        One ``images`` row (without ``image_id``) per content hash not stored yet, in the
        order of ``ok``: the first path of an identical file names it.
    """
    ok = sorted(((rel, r) for rel, r in chunk if r["ok"]), key=lambda x: x[0])
    bad = [(rel, r) for rel, r in chunk if not r["ok"]]
    known = set(known_hashes)
    new_hashes: dict[str, dict] = {}
    for rel, r in ok:
        h = r["content_hash"]
        if h not in known and h not in new_hashes:
            new_hashes[h] = {**r, "path": rel, "root": root,
                             "gps_source": "exif" if r["lat_deg"] is not None else None}
    return ok, bad, list(new_hashes.values())


def _write_chunk(store: Store, root: str, chunk: list[tuple[str, dict]], summary: IngestSummary) -> None:
    """Write one chunk of probe results (in the stage runner's transaction of the chunk)."""
    hashes = sorted({r["content_hash"] for _, r in chunk if r["ok"]})
    existing: dict[str, int] = {}
    if hashes:
        tbl = pa.table({"h": hashes})
        store.con.register("_hashes", tbl)
        try:
            existing = dict(store.con.execute(
                "SELECT content_hash, image_id FROM images JOIN _hashes ON content_hash = h").fetchall())
        finally:
            store.con.unregister("_hashes")
    ok, bad, new_rows = new_images_of_chunk(chunk, existing, root)
    ids = store.next_ids("image_id_seq", len(new_rows))
    for i, row in zip(ids, new_rows, strict=True):
        row["image_id"] = int(i)
        existing[row["content_hash"]] = int(i)
    path_rows = [{"image_id": existing[r["content_hash"]], "path": rel, "root": root} for rel, r in ok]
    # inside the stage runner's transaction of the chunk
    if new_rows:
        store.insert_arrow("images", _arrow(new_rows, _IMAGE_COLUMNS))
    if path_rows:
        store.insert_arrow("image_paths", pa.table({
            "image_id": pa.array([p["image_id"] for p in path_rows], pa.int32()),
            "path": [p["path"] for p in path_rows], "root": [p["root"] for p in path_rows]}),
            on_conflict="ignore")
        store.con.register("_okpaths", pa.table({"p": [p["path"] for p in path_rows]}))
        try:
            store.con.execute("DELETE FROM ingest_errors WHERE root = ? AND path IN "
                              "(SELECT p FROM _okpaths)", [root])
            # An image's path is the smallest of its paths, whichever chunk found it first.
            store.con.execute(
                "UPDATE images SET path = m.min_path FROM (SELECT image_id, min(path) AS min_path "
                "FROM image_paths WHERE root = ? AND path IN (SELECT p FROM _okpaths) "
                "GROUP BY image_id) m WHERE images.image_id = m.image_id AND images.root = ? "
                "AND m.min_path < images.path", [root, root])
        finally:
            store.con.unregister("_okpaths")
    if bad:
        store.insert_arrow("ingest_errors", pa.table({
            "root": [root] * len(bad), "path": [safe_text(rel) for rel, _ in bad],
            "reason": [r["reason"] for _, r in bad],
            "bytes": pa.array([r.get("bytes") for _, r in bad], pa.int64())}),
            on_conflict="replace")
    summary.new_images += len(new_rows)
    summary.duplicates += len(ok) - len(new_rows)
    summary.errors += len(bad)




# --- metadata CSVs: what they say about the stored photos --------------------------------------


def _image_ids_at(store: Store, root: str, paths: list[str], name: str) -> dict[str, int]:
    """``{relpath: image_id}`` of the given paths of ``root`` that hold a stored photo."""
    if not paths:
        return {}
    store.con.register(name, pa.table({"path": paths}))
    try:
        return {p: int(i) for p, i in store.con.execute(
            f"SELECT p.path, p.image_id FROM {name} t JOIN image_paths p "
            "ON p.path = t.path AND p.root = ?", [root]).fetchall()}
    finally:
        store.con.unregister(name)


def apply_gps_csv(store: Store, root: str, csv_path: str | os.PathLike,
                  parsed: tuple[list, list] | None = None) -> dict:
    """Set ``images.lat_deg/lon_deg`` from a CSV for the photos of ``root`` it names.

    When several rows give one photo a position (the same path twice, or two paths of one
    identical file) the **last row of the file wins**; if their positions differ, the
    conflict is reported with the path and every line (:func:`index.csvinput.resolve_gps_rows`,
    :func:`index.csvinput.resolve_gps_images`).

    Parameters
    ----------
    parsed : (rows, problems), optional
        :func:`read_gps_csv` of ``csv_path`` when already read.

    Returns
    -------
    dict
        ``{"rows", "applied", "unmatched", "invalid", "conflicts", "problems": [lines]}``:
        data rows read, photos located, rows that name no photo, rows ignored for their
        values, photos given different positions; ``problems`` lists the first 20 problems.
    """
    name = os.fspath(csv_path)
    rows, problems = parsed if parsed is not None else read_gps_csv(csv_path)
    n_invalid = len(problems)
    last, path_conflicts = resolve_gps_rows(rows, name)
    problems = list(problems) + path_conflicts
    n_conflicts = len(path_conflicts)
    applied = n_unmatched = 0
    if last:
        with store.transaction():
            ids = _image_ids_at(store, root, [r[0] for r in last], "_gps_csv")
            positions, image_conflicts, unmatched = resolve_gps_images(last, ids, name)
            n_conflicts += len(image_conflicts)
            problems += image_conflicts
            if positions:
                img = sorted(positions)
                store.con.register("_gps_set", pa.table({
                    "image_id": pa.array(img, pa.int32()),
                    "lat": pa.array([positions[i][0] for i in img], pa.float64()),
                    "lon": pa.array([positions[i][1] for i in img], pa.float64())}))
                try:
                    store.con.execute(
                        "UPDATE images SET lat_deg = h.lat, lon_deg = h.lon, alt_m = NULL, gps_source = 'csv' "
                        "FROM _gps_set h WHERE h.image_id = images.image_id")
                finally:
                    store.con.unregister("_gps_set")
            applied, n_unmatched = len(positions), len(unmatched)
        problems += [f"{name}, line {line}: no photo at {p}" for p, line in unmatched[:20]]
    return {"rows": len(rows) + n_invalid, "applied": applied, "unmatched": n_unmatched,
            "invalid": n_invalid, "conflicts": n_conflicts, "problems": problems[:20],
            "more_problems": max(0, len(problems) - 20)}


def apply_tags_csv(store: Store, root: str, csv_path: str | os.PathLike) -> dict:
    """Store the tags of the photos of ``root`` that a CSV names in ``image_tags``.

    A photo named by the CSV gets exactly the CSV's tags (a rerun gives the same table); a
    photo stored under several paths (identical files) gets the union of their rows' tags
    (:func:`index.csvinput.tags_by_image`).

    Returns
    -------
    dict
        ``{"rows", "applied" (photos tagged), "tags" (rows of image_tags written),
        "unmatched", "problems": [first lines]}``.
    """
    rows, problems = read_tags_csv(csv_path)
    if not rows:
        return {"rows": len(problems), "applied": 0, "tags": 0, "unmatched": 0, "problems": problems[:10]}
    ids = _image_ids_at(store, root, [r[0] for r in rows], "_tag_paths")
    tagged, unmatched = tags_by_image(rows, ids)
    img = sorted(tagged)
    flat_ids = [i for i in img for _ in tagged[i]]
    flat_tags = [t for i in img for t in tagged[i]]
    with store.transaction():
        if img:
            store.con.register("_tag_ids", pa.table({"image_id": pa.array(img, pa.int32())}))
            try:
                store.con.execute("DELETE FROM image_tags WHERE image_id IN (SELECT image_id FROM _tag_ids)")
            finally:
                store.con.unregister("_tag_ids")
        if flat_ids:
            store.insert_arrow("image_tags", pa.table({
                "image_id": pa.array(flat_ids, pa.int32()), "tag": flat_tags,
                "source": ["csv"] * len(flat_ids)}))
    problems = problems + [f"no photo at {p}" for p in unmatched[:10]]
    return {"rows": len(rows) + sum(1 for p in problems if p.startswith("line ")),
            "applied": len(img), "tags": len(flat_ids), "unmatched": len(unmatched),
            "problems": problems[:10]}
