"""load_image(draft=True): a JPEG decoded at a reduced size keeps placemine's pixel coordinates."""

from __future__ import annotations

import numpy as np
from PIL import Image

from index.imageio import load_image


def _centroid(a: np.ndarray) -> np.ndarray:
    ys, xs = np.nonzero(a > 128)
    w = a[ys, xs].astype(np.float64)
    return np.array([np.sum(xs * w), np.sum(ys * w)]) / w.sum()


def test_draft_decoding_reports_its_scale(tmp_path):
    img = np.zeros((1200, 1600), np.uint8)
    img[400:480, 1000:1080] = 255  # centre (1039.5, 439.5) in full-resolution pixels
    for name in ("a.jpg", "a.png"):
        Image.fromarray(img).save(tmp_path / name, quality=95)
        full, s_full = load_image(tmp_path / name, grey=True)
        small, scale = load_image(tmp_path / name, max_size=700, grey=True, draft=True)
        assert s_full == 1.0 and max(small.shape) == 700
        assert abs(scale - 700 / 1600) < 1e-9
        # the same spot, mapped back with placemine's convention: full = (p + 0.5) / scale - 0.5
        back = (_centroid(small) + 0.5) / scale - 0.5
        assert np.allclose(back, _centroid(full), atol=1.0), name
