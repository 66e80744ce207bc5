"""Ingest: walk a folder of photos into the ``images`` table with their EXIF.

The pure parts (:func:`parse_exif`, :func:`probe_file`) work on one file and return plain
values; :func:`run_ingest` walks the folder, probes files on all cores and writes in chunks, so
a rerun skips what is stored and an interrupted job resumes. Identical files (same content
hash) are one image with several paths. A bad file becomes an ``ingest_errors`` row and the
job goes on.
"""

from __future__ import annotations

import csv
import datetime as dt
import hashlib
import math
import os
import re
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
from PIL import Image, ImageFile

from index.config import setting
from index.imageio import MAX_PIXELS, bomb_message
from index.stage import Progress, run_chunked
from index.store import Store

PHOTO_EXTENSIONS = {".jpg": "JPEG", ".jpeg": "JPEG", ".jpe": "JPEG", ".png": "PNG",
                    ".tif": "TIFF", ".tiff": "TIFF", ".webp": "WEBP"}
# Below this a "photo" carries no usable structure (1x1 tracking pixels, icons).
MIN_SIDE_PX = 16

# EXIF tag numbers (EXIF 2.32); Pillow's names move between releases, the numbers do not.
TAG_MAKE, TAG_MODEL, TAG_ORIENTATION = 0x010F, 0x0110, 0x0112
TAG_DATETIME = 0x0132
IFD_EXIF, IFD_GPS = 0x8769, 0x8825
TAG_DATETIME_ORIGINAL, TAG_OFFSET_ORIGINAL = 0x9003, 0x9011
TAG_FOCAL_LENGTH, TAG_FOCAL_35MM = 0x920A, 0xA405
TAG_FP_XRES, TAG_FP_YRES, TAG_FP_UNIT = 0xA20E, 0xA20F, 0xA210
TAG_PIXEL_X, TAG_PIXEL_Y = 0xA002, 0xA003
GPS_LAT_REF, GPS_LAT, GPS_LON_REF, GPS_LON, GPS_ALT_REF, GPS_ALT = 1, 2, 3, 4, 5, 6

FULL_FRAME_DIAGONAL_MM = math.hypot(36.0, 24.0)
# mm per FocalPlaneResolutionUnit (2 inch, 3 cm are the standard; 4 mm, 5 um seen in the wild)
_FP_UNIT_MM = {1: 25.4, 2: 25.4, 3: 10.0, 4: 1.0, 5: 0.001}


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


# --- EXIF parsing (pure) -----------------------------------------------------------------------


def _num(v: Any) -> float | None:
    """A finite float from an EXIF number or rational, else None."""
    try:
        if isinstance(v, tuple) and len(v) == 2:  # old-style (num, den)
            if v[1] == 0:
                return None
            f = float(v[0]) / float(v[1])
        else:
            f = float(v)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return f if math.isfinite(f) else None


def _dms(v: Any) -> float | None:
    """Degrees from an EXIF (deg, min, sec) triple of rationals (or a single number)."""
    if v is None:
        return None
    if isinstance(v, list | tuple) and len(v) in (1, 2, 3) and not (
            len(v) == 2 and all(isinstance(x, int) for x in v)):
        parts = [_num(x) for x in v]
        # Nikon writes minutes as a decimal and seconds as 0/0: an undefined trailing part
        # means "not used", not an unknown position.
        while len(parts) > 1 and parts[-1] is None:
            parts[-1] = 0.0 if len(parts) == 3 or parts[-2] is not None else None
            break
        if any(p is None for p in parts):
            return None
        d, m, s = (parts + [0.0, 0.0])[:3]
        if m < 0 or s < 0 or m >= 60 or s >= 60 + 1e-6:
            return None
        return math.copysign(abs(d) + m / 60.0 + s / 3600.0, d) if d != 0 else m / 60.0 + s / 3600.0
    return _num(v)


def _ascii(v: Any) -> str | None:
    if v is None:
        return None
    if isinstance(v, bytes):
        v = v.decode("utf-8", "replace")
    s = str(v).replace("\x00", "").strip()
    return s or None


def parse_gps(gps: dict) -> tuple[float | None, float | None, float | None]:
    """Latitude, longitude (degrees, WGS84, N and E positive) and altitude (m) of a GPS IFD.

    Anything missing or malformed gives None, never a wrong number: an absent hemisphere
    reference, out-of-range values and the (0, 0) that receivers write without a fix.
    """
    lat, lon = _dms(gps.get(GPS_LAT)), _dms(gps.get(GPS_LON))
    lat_ref, lon_ref = _ascii(gps.get(GPS_LAT_REF)), _ascii(gps.get(GPS_LON_REF))
    if lat is not None and lon is not None:
        lat_ref = (lat_ref or "").upper()[:1]
        lon_ref = (lon_ref or "").upper()[:1]
        # Without a hemisphere the sign is unknown; a negative value is itself a sign.
        if lat_ref not in ("N", "S") and lat >= 0:
            lat = None
        elif lat_ref == "S":
            lat = -abs(lat)
        if lon_ref not in ("E", "W") and lon is not None and lon >= 0:
            lon = None
        elif lon_ref == "W" and lon is not None:
            lon = -abs(lon)
    if lat is None or lon is None or not (-90 <= lat <= 90) or not (-180 <= lon <= 180) or (
            lat == 0 and lon == 0):
        lat = lon = None
    alt = _num(gps.get(GPS_ALT))
    if alt is not None:
        ref = gps.get(GPS_ALT_REF)
        if isinstance(ref, bytes):
            ref = ref[:1][0] if ref else 0
        if ref in (1, "1"):
            alt = -abs(alt)
        if not (-1000.0 <= alt <= 100_000.0):  # below the Dead Sea shore or above balloons
            alt = None
    if lat is None:
        alt = None
    return lat, lon, alt


def _parse_time(s: str | None) -> dt.datetime | None:
    if not s:
        return None
    for fmt in ("%Y:%m:%d %H:%M:%S", "%Y-%m-%d %H:%M:%S", "%Y:%m:%d %H:%M", "%Y-%m-%dT%H:%M:%S"):
        try:
            t = dt.datetime.strptime(s[:19].strip(), fmt)
        except ValueError:
            continue
        return t if 1900 <= t.year <= 2200 else None
    return None


def focal_px_from_exif(width: int, height: int, focal_mm: float | None, focal_35mm: float | None,
                       fp_xres: float | None, fp_unit: int | None,
                       exif_width: int | None = None, exif_height: int | None = None) -> float | None:
    """Focal length in pixels of the (oriented) image from its EXIF, or None.

    Uses the focal-plane resolution with the true focal length when the EXIF has them (exact),
    otherwise the 35 mm-equivalent focal length scaled by the image diagonal. When both exist and
    disagree by more than 25 %, the focal-plane values are taken for bogus (common on phones).
    """
    long_px = float(max(width, height))
    f35 = None
    if focal_35mm is not None and focal_35mm > 0:
        # CIPA DC-004 defines the 35 mm equivalent by the angle of view on the diagonal, so
        # scale by the diagonals (43.27 mm for the 36x24 frame); on a 3:2 sensor this equals the
        # long-side ratio, on 4:3 it is ~4 % longer and matches calibrations (Sceaux: 2,865 px
        # from EXIF vs 2,906 px calibrated; the long-side rule gives 2,753).
        f35 = focal_35mm / FULL_FRAME_DIAGONAL_MM * math.hypot(width, height)
    fpl = None
    if focal_mm and focal_mm > 0 and fp_xres and fp_xres > 0 and fp_unit in _FP_UNIT_MM:
        px_per_mm = fp_xres / _FP_UNIT_MM[fp_unit]
        f_sensor_px = focal_mm * px_per_mm
        # The resolution is given for the sensor's full pixel width; rescale if the stored image
        # was resized relative to the EXIF pixel dimensions (orientation-agnostic: long sides).
        if exif_width and exif_height and exif_width > 0 and exif_height > 0:
            f_sensor_px *= long_px / float(max(exif_width, exif_height))
        fpl = f_sensor_px
    if fpl is not None and f35 is not None and abs(fpl - f35) > 0.25 * f35:
        fpl = None
    f = fpl if fpl is not None else f35
    if f is None or not (0.1 * long_px <= f <= 50.0 * long_px):
        return None
    return float(f)


def parse_exif(im: Image.Image) -> dict[str, Any]:
    """EXIF fields placemine stores, from an opened PIL image (no pixel decoding).

    Returns
    -------
    dict
        ``orientation, lat_deg, lon_deg, alt_m, taken_at, focal_mm, focal_35mm, make, model,
        fp_xres, fp_unit, exif_width, exif_height``; absent values are None.
    """
    out: dict[str, Any] = dict(orientation=None, lat_deg=None, lon_deg=None, alt_m=None,
                               taken_at=None, focal_mm=None, focal_35mm=None, make=None,
                               model=None, fp_xres=None, fp_unit=None, exif_width=None,
                               exif_height=None)
    try:
        exif = im.getexif()
    except Exception:  # a corrupt EXIF block must not lose the photo
        return out
    if not exif:
        return out
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            sub = exif.get_ifd(IFD_EXIF) or {}
        except Exception:
            sub = {}
        try:
            gps = exif.get_ifd(IFD_GPS) or {}
        except Exception:
            gps = {}
    o = exif.get(TAG_ORIENTATION)
    out["orientation"] = int(o) if isinstance(o, int) and 1 <= o <= 8 else None
    out["make"], out["model"] = _ascii(exif.get(TAG_MAKE)), _ascii(exif.get(TAG_MODEL))
    out["taken_at"] = _parse_time(_ascii(sub.get(TAG_DATETIME_ORIGINAL)) or _ascii(exif.get(TAG_DATETIME)))
    f = _num(sub.get(TAG_FOCAL_LENGTH))
    out["focal_mm"] = f if f and f > 0 else None
    f35 = _num(sub.get(TAG_FOCAL_35MM))
    out["focal_35mm"] = f35 if f35 and f35 > 0 else None
    out["fp_xres"] = _num(sub.get(TAG_FP_XRES))
    u = sub.get(TAG_FP_UNIT)
    out["fp_unit"] = int(u) if isinstance(u, int) else None
    for key, tag in (("exif_width", TAG_PIXEL_X), ("exif_height", TAG_PIXEL_Y)):
        v = sub.get(tag)
        out[key] = int(v) if isinstance(v, int) and v > 0 else None
    if gps:
        out["lat_deg"], out["lon_deg"], out["alt_m"] = parse_gps(gps)
    return out


# --- probing one file (runs in worker processes) -----------------------------------------------


def _relpath_ok(rel: str) -> str | None:
    """None when the name is storable, else why not (DuckDB text must be valid UTF-8)."""
    try:
        rel.encode("utf-8")
    except UnicodeEncodeError:
        return "file name is not valid UTF-8 (rename the file to ingest it)"
    return None


def probe_file(item: tuple[str, str]) -> dict[str, Any]:
    """Hash, decode and read the EXIF of one file.

    Parameters
    ----------
    item : (root, relpath)
        The ingested folder and the file's path relative to it.

    Returns
    -------
    dict
        ``{"ok": True, ...columns...}`` or ``{"ok": False, "reason": str, "bytes": int|None}``.
    """
    root, rel = item
    full = os.path.join(root, rel)
    try:
        size = os.path.getsize(full)
    except OSError as e:
        return {"ok": False, "reason": f"unreadable: {e.strerror or e}", "bytes": None}
    bad = _relpath_ok(rel)
    if bad:
        return {"ok": False, "reason": bad, "bytes": size}
    if size == 0:
        return {"ok": False, "reason": "empty file (0 bytes)", "bytes": 0}
    try:
        with open(full, "rb") as fh:
            data = fh.read()
    except OSError as e:
        return {"ok": False, "reason": f"unreadable: {e.strerror or e}", "bytes": size}
    digest = hashlib.blake2b(data, digest_size=20).hexdigest()
    import io

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            im = Image.open(io.BytesIO(data))
            fmt = im.format
            w0, h0 = im.size
            if w0 * h0 > MAX_PIXELS:
                return {"ok": False, "bytes": size, "reason":
                        f"decompression bomb refused: {w0}x{h0} = {w0 * h0 / 1e6:.0f} MP > "
                        f"{MAX_PIXELS / 1e6:.0f} MP"}
            if min(w0, h0) < MIN_SIDE_PX:
                return {"ok": False, "bytes": size, "reason":
                        f"image too small: {w0}x{h0} (need at least {MIN_SIDE_PX} px per side)"}
            # Decode every pixel once so truncated or corrupt files are caught here, not in a
            # later stage; JPEG draft mode decodes at 1/8 scale but still reads the whole stream.
            # Before the EXIF: a PNG's getexif() loads the pixels itself and parse_exif
            # swallows its errors, after which load() is a no-op and a corrupt stream passed.
            if fmt == "JPEG":
                im.draft(im.mode if im.mode in ("RGB", "L") else None, (max(1, w0 // 8), max(1, h0 // 8)))
            ImageFile.LOAD_TRUNCATED_IMAGES = False
            im.load()
            meta = parse_exif(im)
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as e:
        return {"ok": False, "reason": bomb_message(e), "bytes": size}
    except Image.UnidentifiedImageError:
        return {"ok": False, "reason": "not an image (no decoder recognises its content)", "bytes": size}
    except (OSError, ValueError, SyntaxError, EOFError) as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        if "truncated" in msg.lower():
            msg = "truncated image: " + msg
        return {"ok": False, "reason": f"corrupt image: {msg}", "bytes": size}
    if fmt not in ("JPEG", "PNG", "TIFF", "WEBP", "MPO"):
        return {"ok": False, "reason": f"unsupported format {fmt} behind a photo extension", "bytes": size}
    orient = meta["orientation"] or 1
    w, h = (h0, w0) if orient in (5, 6, 7, 8) else (w0, h0)
    focal_px = focal_px_from_exif(w, h, meta["focal_mm"], meta["focal_35mm"], meta["fp_xres"],
                                  meta["fp_unit"], meta["exif_width"], meta["exif_height"])
    return {"ok": True, "content_hash": digest, "bytes": size, "format": "JPEG" if fmt == "MPO" else fmt,
            "width": w, "height": h, "orientation": meta["orientation"],
            "lat_deg": meta["lat_deg"], "lon_deg": meta["lon_deg"], "alt_m": meta["alt_m"],
            "taken_at": meta["taken_at"], "focal_mm": meta["focal_mm"],
            "focal_35mm": meta["focal_35mm"], "focal_px": focal_px,
            "make": meta["make"], "model": meta["model"]}


# --- walking -----------------------------------------------------------------------------------


def walk_photos(root: str, follow_links: bool = False
                ) -> tuple[list[str], dict[str, int], list[tuple[str, str]]]:
    """Relative paths of photo files under ``root`` (sorted), counts of skipped extensions and
    the folders that could not be read.

    Hidden folders and files (``.name``) are passed over, as every photo manager does.

    Returns
    -------
    photos : list of str
    skipped : dict extension -> count
    folder_errors : list of (relpath, reason)
        Folders ``os.walk`` could not list (no read permission, vanished mid-walk): their
        photos are not ingested, and ``run_ingest`` records each as an ``ingest_errors`` row.
    """
    photos: list[str] = []
    skipped: dict[str, int] = {}
    folder_errors: list[tuple[str, str]] = []

    def onerror(e: OSError) -> None:
        rel = os.path.relpath(e.filename or root, root).replace(os.sep, "/")
        folder_errors.append((rel, f"unreadable folder: {e.strerror or e} (its photos were not ingested)"))

    for dirpath, dirnames, filenames in os.walk(root, followlinks=follow_links, onerror=onerror):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        for name in filenames:
            if name.startswith("."):
                continue
            ext = os.path.splitext(name)[1].lower()
            rel = os.path.relpath(os.path.join(dirpath, name), root)
            if ext in PHOTO_EXTENSIONS:
                photos.append(rel.replace(os.sep, "/"))
            else:
                skipped[ext or "(none)"] = skipped.get(ext or "(none)", 0) + 1
    photos.sort()
    folder_errors.sort()
    return photos, skipped, folder_errors


def _safe_text(rel: str) -> str:
    """A UTF-8-storable spelling of a file name (undecodable bytes as \\xNN)."""
    return os.fsencode(rel).decode("utf-8", "backslashreplace")


# --- the stage ---------------------------------------------------------------------------------

_IMAGE_COLUMNS = ["image_id", "path", "root", "content_hash", "bytes", "format", "width", "height",
                  "orientation", "lat_deg", "lon_deg", "alt_m", "gps_source", "taken_at",
                  "focal_mm", "focal_35mm", "focal_px", "make", "model"]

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
    todo = [p for p in photos if _safe_text(p) not in known]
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
        run_chunked(store, run, [(root_abs, p) for p in todo], probe_file, write, chunk=cfg.chunk_files,
                    workers=workers if len(todo) > 8 else 1, dask_address=dask_address, progress=progress,
                    total=len(todo), desc="ingest", unit="img", ordered=True)
    except BaseException:
        store.finish_run(run, status="failed", found=summary.found, new_images=summary.new_images,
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
                "path": [_safe_text(rel) for rel, _ in folder_errors],
                "reason": [r for _, r in folder_errors],
                "bytes": pa.array([None] * len(folder_errors), pa.int64())}), on_conflict="replace")
    summary.unreadable_folders = len(folder_errors)
    summary.errors += len(folder_errors)


def _write_chunk(store: Store, root: str, chunk: list[tuple[str, dict]], summary: IngestSummary) -> None:
    """Write one chunk of probe results (in the stage runner's transaction of the chunk)."""
    # Sorted, so the first path of a duplicate does not depend on which worker finished first.
    ok = sorted(((rel, r) for rel, r in chunk if r["ok"]), key=lambda x: x[0])
    bad = [(rel, r) for rel, r in chunk if not r["ok"]]
    hashes = sorted({r["content_hash"] for _, r in ok})
    existing: dict[str, int] = {}
    if hashes:
        tbl = pa.table({"h": hashes})
        store.con.register("_hashes", tbl)
        try:
            existing = dict(store.con.execute(
                "SELECT content_hash, image_id FROM images JOIN _hashes ON content_hash = h").fetchall())
        finally:
            store.con.unregister("_hashes")
    new_rows: list[dict] = []
    path_rows: list[dict] = []
    new_hashes: dict[str, dict] = {}
    for rel, r in ok:
        h = r["content_hash"]
        if h not in existing and h not in new_hashes:
            new_hashes[h] = {**r, "path": rel, "root": root,
                             "gps_source": "exif" if r["lat_deg"] is not None else None}
    ids = store.next_ids("image_id_seq", len(new_hashes))
    for i, row in zip(ids, new_hashes.values(), strict=True):
        row["image_id"] = int(i)
        new_rows.append(row)
        existing[row["content_hash"]] = int(i)
    for rel, r in ok:
        path_rows.append({"image_id": existing[r["content_hash"]], "path": rel, "root": root})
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
            "root": [root] * len(bad), "path": [_safe_text(rel) for rel, _ in bad],
            "reason": [r["reason"] for _, r in bad],
            "bytes": pa.array([r.get("bytes") for _, r in bad], pa.int64())}),
            on_conflict="replace")
    summary.new_images += len(new_rows)
    summary.duplicates += len(ok) - len(new_rows)
    summary.errors += len(bad)


# --- GPS from a metadata file ------------------------------------------------------------------


class CsvError(ValueError):
    """A metadata CSV (GPS, tags) that cannot be read at all; the message names the file and
    the line."""


GpsCsvError = CsvError  # the name the GPS reader's callers know


def _csv_path(value: str | None) -> str:
    """A CSV path cell as ``images.path`` spells it: forward slashes, no leading ``./``."""
    p = (value or "").strip().replace("\\", "/")
    while p.startswith("./"):
        p = p[2:]
    return p


def _csv_text(path: str | os.PathLike, what: str) -> str:
    """The text of a metadata CSV, or a :class:`CsvError` naming the file (and line) when it
    cannot be read or is not UTF-8 (UTF-16 from Excel, Latin-1)."""
    name = os.fspath(path)
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as e:
        raise CsvError(f"{name}: cannot read the {what}: {e.strerror or e}") from None
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise CsvError(f"{name}: the {what} is UTF-16 text; save it as UTF-8")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data[:e.start].count(b"\n") + 1
        raise CsvError(f"{name}, line {line}: the {what} is not UTF-8 text "
                       f"(byte 0x{data[e.start]:02x}); save it as UTF-8") from None


def read_gps_csv(path: str | os.PathLike) -> tuple[list[tuple[str, float, float, int]], list[str]]:
    """Rows of a GPS CSV and the problems found in it.

    Paths are normalised (``\\`` -> ``/``, leading ``./`` dropped) so ``./x.jpg`` and ``x.jpg``
    are one photo. Coordinates must be finite, in range and not (0, 0): receivers without a
    fix write (0, 0), and EXIF (0, 0) is treated as no position for the same reason.

    Returns
    -------
    rows : list of (relpath, lat_deg, lon_deg, line)
        ``line`` is the 1-based line of the file (the header is line 1).
    problems : list of str
        One ``FILE, line N: ...`` entry per row that was ignored.

    Raises
    ------
    GpsCsvError
        The file is not UTF-8 text, is not CSV, or lacks the columns.
    """
    name = os.fspath(path)
    text = _csv_text(path, "GPS CSV")
    import io

    rows: list[tuple[str, float, float, int]] = []
    problems: list[str] = []
    reader = csv.DictReader(io.StringIO(text, newline=""))
    try:
        fields = reader.fieldnames
        if not fields:
            raise GpsCsvError(f"{name}, line 1: the GPS CSV is empty (it needs a header line "
                              "path,lat_deg,lon_deg)")
        cols = {c.strip().lower(): c for c in fields if c is not None}
        pcol = cols.get("path") or cols.get("file")
        lat_c, lon_c = cols.get("lat_deg"), cols.get("lon_deg")
        if not (pcol and lat_c and lon_c):
            missing = [c for c, have in (("path (or file)", pcol), ("lat_deg", lat_c),
                                         ("lon_deg", lon_c)) if not have]
            raise GpsCsvError(f"{name}, line 1: the GPS CSV lacks column {', '.join(missing)} "
                              f"(it has {', '.join(fields)})")
        for r in reader:
            i = reader.line_num
            p = _csv_path(r.get(pcol))
            if not p:
                problems.append(f"{name}, line {i}: empty path")
                continue
            try:
                lat, lon = float(r[lat_c]), float(r[lon_c])
                ok = (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90
                      and -180 <= lon <= 180)
            except (TypeError, ValueError):
                ok = False
            if not ok:
                problems.append(f"{name}, line {i}: invalid coordinates ({r.get(lat_c)!r}, "
                                f"{r.get(lon_c)!r}) for {p}")
                continue
            if lat == 0 and lon == 0:
                problems.append(f"{name}, line {i}: invalid coordinates (0, 0) for {p} (the "
                                "position of a receiver without a fix)")
                continue
            rows.append((p, lat, lon, i))
    except csv.Error as e:
        raise GpsCsvError(f"{name}, line {reader.line_num}: not a valid CSV: {e}") from None
    return rows, problems


def apply_gps_csv(store: Store, root: str, csv_path: str | os.PathLike,
                  parsed: tuple[list, list] | None = None) -> dict:
    """Set ``images.lat_deg/lon_deg`` from a CSV for the photos of ``root`` it names.

    When several rows give one photo a position (the same path twice, or two paths of one
    identical file) the **last row of the file wins**; if their positions differ, the
    conflict is reported with the path and every line.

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
    problems = list(problems)
    by_path: dict[str, list[tuple[float, float, int]]] = {}
    for p, lat, lon, line in rows:
        by_path.setdefault(p, []).append((lat, lon, line))
    n_conflicts = 0
    for p, hits in by_path.items():
        if len({(la, lo) for la, lo, _ in hits}) > 1:
            n_conflicts += 1
            problems.append(f"{name}: conflicting positions for {p} on lines "
                            f"{', '.join(str(h[2]) for h in hits)}; the last (line {hits[-1][2]}) is used")
    last = [(p, h[-1][0], h[-1][1], h[-1][2]) for p, h in by_path.items()]
    applied = n_unmatched = 0
    if last:
        tbl = pa.table({"path": [r[0] for r in last], "lat": [r[1] for r in last],
                        "lon": [r[2] for r in last], "line": pa.array([r[3] for r in last], pa.int64())})
        store.con.register("_gps_csv", tbl)
        try:
            with store.transaction():
                store.con.execute(
                    "CREATE TEMP TABLE _gps_hit AS SELECT p.image_id, g.path, g.lat, g.lon, g.line "
                    "FROM _gps_csv g JOIN image_paths p ON p.path = g.path AND p.root = ?", [root])
                # Two paths of one identical file: the later line wins, as for one path.
                for _iid, paths, lines in store.con.execute(
                        "SELECT image_id, list(path ORDER BY line), list(line ORDER BY line) FROM _gps_hit "
                        "GROUP BY image_id HAVING count(DISTINCT (lat, lon)) > 1 ORDER BY image_id").fetchall():
                    n_conflicts += 1
                    problems.append(f"{name}: conflicting positions for one photo ({', '.join(paths)}: "
                                    f"identical files) on lines {', '.join(map(str, lines))}; the last "
                                    f"(line {lines[-1]}) is used")
                store.con.execute(
                    "UPDATE images SET lat_deg = h.lat, lon_deg = h.lon, alt_m = NULL, gps_source = 'csv' "
                    "FROM (SELECT image_id, arg_max(lat, line) AS lat, arg_max(lon, line) AS lon "
                    "      FROM _gps_hit GROUP BY image_id) h WHERE h.image_id = images.image_id")
                applied = int(store.con.execute(
                    "SELECT count(DISTINCT image_id) FROM _gps_hit").fetchall()[0][0])
                unmatched = store.con.execute(
                    "SELECT g.path, g.line FROM _gps_csv g ANTI JOIN _gps_hit h USING (path) "
                    "ORDER BY g.line").fetchall()
                n_unmatched = len(unmatched)
                store.con.execute("DROP TABLE _gps_hit")
        finally:
            store.con.unregister("_gps_csv")
        problems += [f"{name}, line {line}: no photo at {p}" for p, line in unmatched[:20]]
    return {"rows": len(rows) + n_invalid, "applied": applied, "unmatched": n_unmatched,
            "invalid": n_invalid, "conflicts": n_conflicts, "problems": problems[:20],
            "more_problems": max(0, len(problems) - 20)}


# --- tags from a metadata file -----------------------------------------------------------------

_TAG_SPLIT = re.compile(r"[\s,;]+")


def parse_tags(text: str | None) -> list[str]:
    """Tags of one CSV cell: split on spaces, commas or semicolons, lower-cased, deduplicated.

    Flickr's machine tags and multi-word tags arrive already joined (``eiffeltower``), so a
    tag is a token; order of first appearance is kept.
    """
    out: list[str] = []
    for t in _TAG_SPLIT.split((text or "").strip().lower()):
        t = t.strip("\"'#")
        if t and t not in out:
            out.append(t)
    return out


def read_tags_csv(path: str | os.PathLike) -> tuple[list[tuple[str, list[str]]], list[str]]:
    """Rows of a tags CSV and the problems found in it.

    Returns
    -------
    rows : list of (relpath, tags)
        ``tags`` may be empty (the photo has no tags: its stored tags are cleared).
    problems : list of str
        One line per unusable row.
    """
    import io

    name = os.fspath(path)
    rows, problems = [], []
    reader = csv.DictReader(io.StringIO(_csv_text(path, "tags CSV"), newline=""))
    try:
        cols = {c.strip().lower(): c for c in (reader.fieldnames or []) if c is not None}
        pcol = cols.get("path") or cols.get("file")
        tcol = cols.get("tags")
        if not (pcol and tcol):
            raise CsvError(f"{name}, line 1: a tags CSV needs columns path (or file) and tags; "
                           f"it has {', '.join(reader.fieldnames or []) or 'none'}")
        for r in reader:
            i = reader.line_num
            p = _csv_path(r.get(pcol))
            if not p:
                problems.append(f"{name}, line {i}: empty path")
                continue
            rows.append((p, parse_tags(r.get(tcol))))
    except csv.Error as e:
        raise CsvError(f"{name}, line {reader.line_num}: not a valid CSV: {e}") from None
    return rows, problems


def apply_tags_csv(store: Store, root: str, csv_path: str | os.PathLike) -> dict:
    """Store the tags of the photos of ``root`` that a CSV names in ``image_tags``.

    A photo named by the CSV gets exactly the CSV's tags (a rerun gives the same table); a
    photo stored under several paths (identical files) gets the union of their rows' tags.

    Returns
    -------
    dict
        ``{"rows", "applied" (photos tagged), "tags" (rows of image_tags written),
        "unmatched", "problems": [first lines]}``.
    """
    rows, problems = read_tags_csv(csv_path)
    if not rows:
        return {"rows": len(problems), "applied": 0, "tags": 0, "unmatched": 0, "problems": problems[:10]}
    paths = pa.table({"path": [r[0] for r in rows]})
    store.con.register("_tag_paths", paths)
    try:
        ids = dict(store.con.execute(
            "SELECT p.path, p.image_id FROM _tag_paths t JOIN image_paths p "
            "ON p.path = t.path AND p.root = ?", [root]).fetchall())
    finally:
        store.con.unregister("_tag_paths")
    unmatched = [p for p, _ in rows if p not in ids]
    tagged: dict[int, list[str]] = {}
    for p, tags in rows:
        if p in ids:
            have = tagged.setdefault(int(ids[p]), [])
            have += [t for t in tags if t not in have]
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
