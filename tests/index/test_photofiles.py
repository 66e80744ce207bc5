"""Which files are photos, and probing one photo's bytes (no store)."""

import hashlib
import io
import os

import numpy as np
import pytest
from PIL import Image

from index.exif import TAG_ORIENTATION
from index.photofiles import (
    MIN_SIDE_PX,
    photo_name,
    probe_bytes,
    probe_file,
    relpath_problem,
    walk_photos,
)


def _encode(fmt, w=64, h=48, exif=None, seed=0):
    a = np.random.default_rng(seed).integers(0, 255, (h, w, 3), dtype=np.uint8)
    buf = io.BytesIO()
    kw = {"exif": exif} if exif is not None else {}
    Image.fromarray(a).save(buf, fmt, **kw)
    return buf.getvalue()


@pytest.mark.parametrize("name, expect", [
    ("a.jpg", (True, None)), ("B.JPEG", (True, None)), ("c.Tif", (True, None)), ("d.webp", (True, None)),
    (".hidden.jpg", (False, None)), ("notes.txt", (False, ".txt")), ("README", (False, "(none)")),
    ("movie.MOV", (False, ".mov")), ("x.gif", (False, ".gif"))])
def test_photo_name(name, expect):
    assert photo_name(name) == expect


def test_walk_passes_over_hidden_and_counts_skipped(tmp_path):
    for rel in ("b/2.jpg", "a/1.PNG", ".cache/x.jpg", "b/.thumb.jpg", "b/notes.txt", "c.jpeg", "d/README"):
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"x")
    photos, skipped, errors = walk_photos(str(tmp_path), follow_links=False)
    assert photos == ["a/1.PNG", "b/2.jpg", "c.jpeg"]
    assert skipped == {".txt": 1, "(none)": 1} and errors == []


def test_probe_bytes_of_a_photo():
    ex = Image.Exif()
    ex[TAG_ORIENTATION] = 6
    data = _encode("JPEG", 64, 48, exif=ex)
    r = probe_bytes(data)
    assert r["ok"] and r["format"] == "JPEG" and r["bytes"] == len(data)
    assert (r["width"], r["height"], r["orientation"]) == (48, 64, 6)  # turned by EXIF orientation 6
    assert r["content_hash"] == hashlib.blake2b(data, digest_size=20).hexdigest()
    assert r["lat_deg"] is None and r["focal_px"] is None
    png = probe_bytes(_encode("PNG", 40, 30))
    assert png["ok"] and (png["format"], png["width"], png["height"]) == ("PNG", 40, 30)


@pytest.mark.parametrize("make, reason", [
    (lambda: b"", "empty file (0 bytes)"),
    (lambda: b"hello, not a photo" * 10, "not an image"),
    (lambda: _encode("PNG", MIN_SIDE_PX - 1, 40), "image too small: 15x40"),
    (lambda: _encode("JPEG", 64, 64)[:400], "corrupt image: truncated image"),
    (lambda: _encode("GIF", 32, 32), "unsupported format GIF behind a photo extension")])
def test_probe_bytes_refusals(make, reason):
    r = probe_bytes(make())
    assert not r["ok"] and r["reason"].startswith(reason), r["reason"]


def test_probe_file_reads_and_refuses_names(tmp_path):
    (tmp_path / "a.png").write_bytes(_encode("PNG"))
    r = probe_file((str(tmp_path), "a.png"))
    assert r["ok"] and r["width"] == 64
    gone = probe_file((str(tmp_path), "gone.jpg"))
    assert not gone["ok"] and gone["reason"].startswith("unreadable") and gone["bytes"] is None
    bad = os.fsdecode(b"caf\xe9.jpg")  # a Latin-1 name on a UTF-8 file system
    assert relpath_problem(bad).startswith("file name is not valid UTF-8")
    assert relpath_problem("café.jpg") is None
