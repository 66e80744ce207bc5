"""Which files of a folder are photos, and what one photo file holds (no store).

* :func:`photo_name` decides from a file name alone whether it is a photo to ingest (hidden
  files and unknown extensions are passed over); :func:`walk_photos` applies it to a folder.
* :func:`probe_bytes` is the pure core of probing: a file's bytes -> its content hash, format,
  oriented size and EXIF (:mod:`index.exif`), or the reason it is refused.
  :func:`probe_file` reads one file and is the ingest stage's worker task.
"""

from __future__ import annotations

import hashlib
import io
import os
import warnings
from typing import Any

from PIL import Image, ImageFile

from index.exif import focal_px_from_exif, oriented_size, parse_exif
from index.imageio import MAX_PIXELS, bomb_message

PHOTO_EXTENSIONS = {".jpg": "JPEG", ".jpeg": "JPEG", ".jpe": "JPEG", ".png": "PNG",
                    ".tif": "TIFF", ".tiff": "TIFF", ".webp": "WEBP"}
# Below this a "photo" carries no usable structure (1x1 tracking pixels, icons).
MIN_SIDE_PX = 16
# What a photo extension may hold (MPO: the multi-picture JPEG of phones and 3D cameras).
_FORMATS = ("JPEG", "PNG", "TIFF", "WEBP", "MPO")


# --- names and folders ---------------------------------------------------------------------------


# A folder holding a file of this name is not walked (as Android's ``.nomedia``).
IGNORE_MARKER = ".placemine-ignore"


def is_hidden(name: str) -> bool:
    """A ``.name`` file or folder, passed over as every photo manager does."""
    return name.startswith(".")


def photo_name(name: str) -> tuple[bool, str | None]:
    """What the walk does with a file name.

    Returns
    -------
    is_photo : bool
        A photo extension (any case) on a file that is not hidden.
    skipped_ext : str or None
        For a non-hidden file that is not a photo: its lower-cased extension, ``(none)``
        without one (counted in the ingest summary); None for a photo or a hidden file.
    """
    if is_hidden(name):
        return False, None
    ext = os.path.splitext(name)[1].lower()
    if ext in PHOTO_EXTENSIONS:
        return True, None
    return False, ext or "(none)"


def walk_photos(root: str, follow_links: bool) -> tuple[list[str], dict[str, int], list[tuple[str, str]]]:
    """Relative paths of photo files under ``root`` (sorted), counts of skipped extensions and
    the folders that could not be read.

    Hidden folders and files (``.name``) are passed over, as every photo manager does, and so
    are folders holding a file named :data:`IGNORE_MARKER` (``placemine synth --labels`` marks
    its label images so: they are images, not photos of the collection).

    Returns
    -------
    photos : list of str
        Forward slashes whatever the OS.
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
        if IGNORE_MARKER in filenames and dirpath != root:
            dirnames[:] = []
            continue
        dirnames[:] = sorted(d for d in dirnames if not is_hidden(d))
        for name in filenames:
            is_photo, ext = photo_name(name)
            if is_photo:
                photos.append(os.path.relpath(os.path.join(dirpath, name), root).replace(os.sep, "/"))
            elif ext is not None:
                skipped[ext] = skipped.get(ext, 0) + 1
    photos.sort()
    folder_errors.sort()
    return photos, skipped, folder_errors


def has_photo(root: str, follow_links: bool) -> bool:
    """Whether :func:`walk_photos` would find at least one photo under ``root`` (stops at the
    first, so a command can refuse an empty folder before it creates anything)."""
    for _, dirnames, filenames in os.walk(root, followlinks=follow_links):
        dirnames[:] = [d for d in dirnames if not is_hidden(d)]
        if any(photo_name(name)[0] for name in filenames):
            return True
    return False


def relpath_problem(rel: str) -> str | None:
    """None when the name is storable, else why not (DuckDB text must be valid UTF-8)."""
    try:
        rel.encode("utf-8")
    except UnicodeEncodeError:
        return "file name is not valid UTF-8 (rename the file to ingest it)"
    return None


def safe_text(rel: str) -> str:
    """A UTF-8-storable spelling of a file name (undecodable bytes as \\xNN)."""
    return os.fsencode(rel).decode("utf-8", "backslashreplace")


# --- one file ------------------------------------------------------------------------------------


def probe_bytes(data: bytes) -> dict[str, Any]:
    """Hash, decode and read the EXIF of one file's content.

    Every pixel is decoded once (JPEG at 1/8 scale, which still reads the whole stream), so
    a truncated or corrupt file is refused here, not in a later stage.

    Parameters
    ----------
    data : bytes
        The whole file.

    Returns
    -------
    dict
        ``{"ok": True, "content_hash" (blake2b-160 hex), "bytes", "format", "width", "height"
        (as shown, after the EXIF orientation), "orientation", "lat_deg", "lon_deg", "alt_m",
        "taken_at", "focal_mm", "focal_35mm", "focal_px", "make", "model", "artist",
        "camera_serial"}`` or
        ``{"ok": False, "reason": str, "bytes": int}``.
    """
    size = len(data)
    if size == 0:
        return {"ok": False, "reason": "empty file (0 bytes)", "bytes": 0}
    digest = hashlib.blake2b(data, digest_size=20).hexdigest()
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
    if fmt not in _FORMATS:
        return {"ok": False, "reason": f"unsupported format {fmt} behind a photo extension", "bytes": size}
    w, h = oriented_size(w0, h0, meta["orientation"])
    focal_px = focal_px_from_exif(w, h, meta)
    return {"ok": True, "content_hash": digest, "bytes": size, "format": "JPEG" if fmt == "MPO" else fmt,
            "width": w, "height": h, "orientation": meta["orientation"],
            "lat_deg": meta["lat_deg"], "lon_deg": meta["lon_deg"], "alt_m": meta["alt_m"],
            "taken_at": meta["taken_at"], "focal_mm": meta["focal_mm"],
            "focal_35mm": meta["focal_35mm"], "focal_px": focal_px,
            "make": meta["make"], "model": meta["model"], "artist": meta["artist"],
            "camera_serial": meta["camera_serial"]}


def probe_file(item: tuple[str, str]) -> dict[str, Any]:
    """Worker task of ingest: :func:`probe_bytes` of one file, or why it cannot be read.

    Parameters
    ----------
    item : (root, relpath)
        The ingested folder and the file's path relative to it.

    Returns
    -------
    dict
        As :func:`probe_bytes`; ``bytes`` is None when the file cannot even be sized.
    """
    root, rel = item
    full = os.path.join(root, rel)
    try:
        size = os.path.getsize(full)
    except OSError as e:
        return {"ok": False, "reason": f"unreadable: {e.strerror or e}", "bytes": None}
    bad = relpath_problem(rel)
    if bad:
        return {"ok": False, "reason": bad, "bytes": size}
    if size == 0:
        return {"ok": False, "reason": "empty file (0 bytes)", "bytes": 0}
    try:
        with open(full, "rb") as fh:
            data = fh.read()
    except OSError as e:
        return {"ok": False, "reason": f"unreadable: {e.strerror or e}", "bytes": size}
    return probe_bytes(data)
