"""Helpers shared by the index benchmarks: photo lists and a simple pair verification.

The pair verification here (ratio test + USAC fundamental matrix) stands in for the sfm
package's matcher, which is written elsewhere; the benchmarks only need a fixed, reasonable
yardstick for "this pair verifies" (>= 15 inliers).
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

import cv2
import numpy as np


def _find_data() -> Path:
    # ``../shared/data`` beside the checkout; a worktree sits one level deeper (wt/<name>)
    here = Path(__file__).resolve().parents[1]
    for up in (here.parent, here.parent.parent):
        if (up / "shared" / "data").is_dir():
            return up / "shared" / "data"
    return here.parent / "shared" / "data"


DATA = _find_data()
MIN_INLIERS = 15
# INDEX.csv labels that group unrelated photos (one geotagged photo each, EXIF samples): a
# model or summary entry holding several of them is not one place, so they are no place to find
NOT_PLACES = frozenset({"geotag_single", "arezzo_exif_samples"})
# the benchmarks' cached databases; PLACEMINE_BENCH_DIR puts them elsewhere (a run of other
# code that must not share, or upgrade, the default cache)
BENCH = Path(os.environ.get("PLACEMINE_BENCH_DIR", "/tmp/placemine_bench"))


def bench_db(name: str) -> str:
    """Path of a benchmark's cached database, named by the default extraction settings.

    The cache holds features; when the extractor's defaults change, the name changes too,
    so a benchmark never scores new code on features made by old settings.
    """
    from index.features import FEATURE_SETTINGS, ExtractConfig
    from index.store import config_hash

    key = config_hash({k: getattr(ExtractConfig(), k) for k in FEATURE_SETTINGS})[:8]
    return str(BENCH / f"{name}_{key}.duckdb")


def scene_images(folder: Path) -> list[Path]:
    exts = {".jpg", ".jpeg", ".png", ".tif", ".tiff"}
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in exts)


def index_rows() -> list[dict]:
    """Rows of ``../shared/data/INDEX.csv`` (the 226 photos of the mixed collection)."""
    with open(DATA / "INDEX.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def match_pair(desc_a: np.ndarray, desc_b: np.ndarray, ratio: float = 0.8) -> np.ndarray:
    """Mutual-free Lowe ratio-test matches, (M, 2) int indices into a and b."""
    if len(desc_a) < 2 or len(desc_b) < 2:
        return np.zeros((0, 2), np.int64)
    m = cv2.BFMatcher(cv2.NORM_L2)
    knn = m.knnMatch(desc_a.astype(np.float32), desc_b.astype(np.float32), k=2)
    out = [(p[0].queryIdx, p[0].trainIdx) for p in knn
           if len(p) == 2 and p[0].distance < ratio * p[1].distance]
    return np.array(out, np.int64).reshape(-1, 2)


def verify_pair(kp_a: np.ndarray, desc_a: np.ndarray, kp_b: np.ndarray, desc_b: np.ndarray,
                ratio: float = 0.8, thresh_px: float = 3.0) -> int:
    """Inliers of a USAC-MAGSAC fundamental matrix fitted to ratio-test matches (0 if < 8)."""
    mt = match_pair(desc_a, desc_b, ratio)
    if len(mt) < 8:
        return 0
    pa_, pb = kp_a[mt[:, 0], :2], kp_b[mt[:, 1], :2]
    F, mask = cv2.findFundamentalMat(pa_, pb, cv2.USAC_MAGSAC, thresh_px, 0.999, 10000)
    if F is None or mask is None:
        return 0
    return int(mask.sum())


def peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


__all__ = ["DATA", "MIN_INLIERS", "scene_images", "index_rows", "match_pair", "verify_pair",
           "peak_rss_mb", "os"]
