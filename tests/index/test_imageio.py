"""Decoding photos (index/imageio.py): one module decodes for every stage, page and query."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from index.imageio import ImageDecodeError, load_image, open_reduced, thumbnail_jpeg

ROOT = Path(__file__).resolve().parents[2]


def _jpeg(path, size, exif_orientation=None):
    rng = np.random.default_rng(0)
    a = np.repeat(np.repeat(rng.integers(0, 255, (size[1] // 8, size[0] // 8, 3), dtype=np.uint8), 8, 0), 8, 1)
    im = Image.fromarray(a)
    exif = Image.Exif()
    if exif_orientation:
        exif[0x0112] = exif_orientation
    im.save(path, "JPEG", quality=90, exif=exif.tobytes())
    return path


def test_large_jpeg_decodes_reduced_to_the_same_size_and_scale(tmp_path):
    p = _jpeg(tmp_path / "big.jpg", (7200, 4800))
    im, full = open_reduced(p, reduce_to=3200)
    assert full == (7200, 4800) and im.size == (3600, 2400)  # 1/2: the largest scale keeping >= 3200
    grey, scale = load_image(p, max_size=1600, grey=True)
    assert grey.shape == (1067, 1600) and scale == pytest.approx(1600 / 7200)
    # the photo below twice the size wanted decodes in full, as before
    small = _jpeg(tmp_path / "small.jpg", (3000, 2000))
    assert open_reduced(small, reduce_to=3200)[0].size == (3000, 2000)


def test_orientation_is_applied_to_the_full_size(tmp_path):
    p = _jpeg(tmp_path / "rot.jpg", (7200, 4800), exif_orientation=6)
    im, full = open_reduced(p, reduce_to=1000)
    assert full == (4800, 7200) and im.size[0] < im.size[1]
    rgb, scale = load_image(p, max_size=1600)
    assert rgb.shape == (1600, 1067, 3) and scale == pytest.approx(1600 / 7200)


def test_thumbnail_and_refusals(tmp_path):
    p = _jpeg(tmp_path / "a.jpg", (1600, 1200))
    with Image.open(__import__("io").BytesIO(thumbnail_jpeg(p, 200))) as t:
        assert max(t.size) == 200
    (tmp_path / "bad.jpg").write_text("not a photo")
    with pytest.raises(ImageDecodeError):
        open_reduced(tmp_path / "bad.jpg")


def test_108_megapixel_photo_without_warnings_or_a_full_decode(tmp_path):
    """A 108 MP photo printed Pillow's DecompressionBombWarning through `explore` and `query`
    and was decoded in full (1.1 GB peak); in a fresh process, as a command runs."""
    big = tmp_path / "big108.jpg"
    Image.new("RGB", (12000, 9000), (120, 140, 160)).save(big, "JPEG", quality=70)
    code = ("import sys, warnings\n"
            "warnings.simplefilter('always')\n"
            "from placemine.explore.thumbs import make_thumbnail\n"
            "assert make_thumbnail(sys.argv[1], sys.argv[2], 320)\n"
            "from index.imageio import load_image\n"
            "a, s = load_image(sys.argv[1], max_size=1600, grey=True)\n"
            # VmHWM, not ru_maxrss: Linux keeps ru_maxrss across exec, so a child of a large
            # pytest process reported the parent's size (1,018 MB in a full run, 362 alone)
            "from pathlib import Path\n"
            "hwm = [l for l in Path('/proc/self/status').read_text().splitlines() if l.startswith('VmHWM')][0]\n"
            "print(a.shape[0], a.shape[1], int(hwm.split()[1]) // 1024)\n")
    r = subprocess.run([sys.executable, "-c", code, str(big), str(tmp_path / "t.jpg")], capture_output=True,
                       text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "Warning" not in r.stderr, r.stderr
    h, w, peak_mb = map(int, r.stdout.split())
    assert (h, w) == (1200, 1600)
    # VmHWM measured 356 MB this way; a full decode (to grey, then resized) peaks at 558 MB
    assert peak_mb < 450, peak_mb
