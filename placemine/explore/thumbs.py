"""Small JPEG thumbnails of the photos (pages never link to the originals)."""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

THUMB_MAX_PX = 320
THUMB_QUALITY = 82


def thumbnail_name(content_hash: str, image_id: int) -> str:
    """File name of a photo's thumbnail: by content, so a rerun reuses what is there."""
    key = "".join(ch for ch in str(content_hash) if ch.isalnum())[:24] or f"id{int(image_id)}"
    return f"{key}_{int(image_id)}.jpg"


def make_thumbnail(src: str | os.PathLike, dst: str | os.PathLike, max_px: int = THUMB_MAX_PX) -> bool:
    """Write a JPEG of ``src`` no larger than ``max_px`` on its long side (EXIF orientation
    applied; decoded reduced, :func:`index.imageio.thumbnail_jpeg`). Returns False when the
    photo cannot be read (moved, truncated)."""
    from index.imageio import ImageDecodeError, thumbnail_jpeg

    try:
        data = thumbnail_jpeg(src, max_px, THUMB_QUALITY)
        tmp = Path(str(dst) + ".part")
        tmp.write_bytes(data)
        os.replace(tmp, dst)
        return True
    except (OSError, ImageDecodeError):
        return False


def thumbnail_data_uri(path: str | os.PathLike, max_px: int = 200) -> str | None:
    """A small JPEG of a photo as a ``data:`` URI, for self-contained pages and notebook
    output (None when the photo cannot be read)."""
    import base64

    from index.imageio import ImageDecodeError, thumbnail_jpeg

    try:
        data = thumbnail_jpeg(path, max_px, 80)
    except (OSError, ImageDecodeError):
        return None
    return "data:image/jpeg;base64," + base64.b64encode(data).decode("ascii")


def make_thumbnails(photos: dict[str, np.ndarray], out_dir: str | os.PathLike, image_ids=None,
                    max_px: int = THUMB_MAX_PX, workers: int | None = None) -> dict[int, str | None]:
    """Thumbnails of the photos (those already there are kept).

    Parameters
    ----------
    photos : :func:`placemine.explore.data.read_photos` output
    out_dir : folder the JPEGs go to
    image_ids : which photos (default: all)

    Returns
    -------
    {image_id: file name inside ``out_dir``, or None when the original could not be read}
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    want = set(int(i) for i in (photos["image_id"] if image_ids is None else image_ids))
    jobs = []
    for iid, root, path, h in zip(photos["image_id"].tolist(), photos["root"], photos["path"],
                                  photos["content_hash"], strict=True):
        if iid in want:
            jobs.append((iid, Path(str(root)) / str(path), thumbnail_name(h, iid)))
    result: dict[int, str | None] = {}

    def one(job):
        iid, src, name = job
        dst = out / name
        if dst.is_file() and dst.stat().st_size > 0:
            return iid, name
        return iid, name if make_thumbnail(src, dst, max_px) else None

    # PIL releases the GIL while decoding, so threads use every core.
    with ThreadPoolExecutor(max_workers=workers or min(8, os.cpu_count() or 1)) as ex:
        for iid, name in ex.map(one, jobs):
            result[iid] = name
    return result
