"""pycolmap's own pipeline on a folder of photos: the anchor the sfm benchmarks compare against.

SIFT extraction, exhaustive matching with COLMAP's two-view verification, incremental mapping,
all with COLMAP's defaults except ``max_image_size``. It calls pycolmap directly because it *is*
pycolmap's pipeline: placemine's own code reaches pycolmap only through :mod:`sfm.colmap`.
"""

from __future__ import annotations

import os
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pycolmap

from sfm.colmap_estimators import two_view_config_name

try:  # as the other benchmarks import it (bench/ first on sys.path), or as bench.colmap_reference
    from measure import timed
except ImportError:  # pragma: no cover
    from bench.measure import timed

# Two-view configurations COLMAP's mapper builds on. UNDEFINED, DEGENERATE (fewer inliers than
# TwoViewGeometryOptions.min_num_inliers, 15) and WATERMARK rows are pairs that failed.
VERIFIED_CONFIGS = ("CALIBRATED", "UNCALIBRATED", "PLANAR", "PANORAMIC", "PLANAR_OR_PANORAMIC",
                    "CALIBRATED_RIG", "MULTIPLE")


@contextmanager
def _timed_cpu(into: dict, key: str):
    """:func:`measure.timed` plus ``cpu_s``: this process' CPU seconds (pycolmap's threads too)."""
    c0 = time.process_time()
    with timed(into, key) as rec:
        try:
            yield rec
        finally:
            rec["cpu_s"] = round(time.process_time() - c0, 3)


def count_pairs(database_path: str | os.PathLike) -> dict:
    """Pairs of a COLMAP database after matching.

    ``Database.num_verified_image_pairs`` counts every ``two_view_geometries`` row, failed
    verifications included (25,425 "verified" of 25,425 pairs on the mixed collection; 28 of
    28 on 4 + 4 photos of two unrelated objects, 12 of which verify); here a pair is verified
    when its configuration is one the mapper uses and it kept inliers.

    Returns
    -------
    dict
        ``images``, ``pairs`` (n (n - 1) / 2), ``two_view_rows`` (pairs COLMAP tried to verify,
        failed ones included), ``verified_pairs``, ``configs`` {name: pairs} of the verified,
        ``verified_names``: sorted (name_a, name_b) of the verified pairs (name_a < name_b),
        ``keypoints_per_image``: mean keypoints per image.
    """
    db = pycolmap.Database.open(str(database_path))
    try:
        n_img = db.num_images()
        n_rows = db.num_verified_image_pairs()
        names = {im.image_id: im.name for im in db.read_all_images()}
        n_kp = [db.num_keypoints_for_image(i) for i in names]
        pair_ids, tvgs = db.read_two_view_geometries()  # the rows with inliers only
        configs: dict[str, int] = {}
        verified = []
        for pid, g in zip(pair_ids, tvgs, strict=True):
            name = two_view_config_name(g.config)
            configs[name] = configs.get(name, 0) + 1
            if name in VERIFIED_CONFIGS and len(np.asarray(g.inlier_matches).reshape(-1, 2)) > 0:
                a, b = pycolmap.pair_id_to_image_pair(pid)
                verified.append(tuple(sorted((names.get(a, str(a)), names.get(b, str(b))))))
    finally:
        db.close()
    return {"images": int(n_img), "pairs": n_img * (n_img - 1) // 2, "two_view_rows": int(n_rows),
            "verified_pairs": len(verified), "configs": dict(sorted(configs.items())),
            "verified_names": sorted(verified),
            "keypoints_per_image": round(float(np.mean(n_kp)), 1) if n_kp else 0.0}


def reference_pipeline(image_dir: str | os.PathLike, work_dir: str | os.PathLike,
                       max_image_size: int = 1600, min_model_size: int | None = None,
                       image_names: list[str] | None = None, camera_mode: str = "auto") -> dict:
    """pycolmap's own pipeline (the benchmark anchor) with COLMAP's defaults but ``max_image_size``.

    Parameters
    ----------
    camera_mode : {'auto', 'per-image', 'single'}
        COLMAP's camera mode ('auto' is its default).
    min_model_size : int, optional
        The mapper's ``min_model_size`` (COLMAP's 10 by default).

    Returns
    -------
    dict
        ``seconds`` {extract, match, map}; ``loadavg`` {start, end} (1, 5, 15 min) of the
        whole pipeline; ``timings`` {extract, match, map}: each step's seconds with its load
        averages at the start and the end (:func:`measure.timed`) and ``cpu_s``, the CPU
        seconds of the step (pycolmap's threads included);
        ``models``: list of dicts with ``names`` (R,), ``centres`` (R, 3), ``focal_px`` (R,),
        ``n_cameras`` (distinct cameras of its photos),
        ``mean_reproj_error_px``, ``n_observations``, largest first; ``pairs``,
        ``verified_pairs`` and the rest of :func:`count_pairs`.
    """
    pycolmap.logging.minloglevel = 2
    load0 = os.getloadavg()
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    db = work / "database.db"
    timings: dict = {}
    with _timed_cpu(timings, "extract"):
        ex = pycolmap.FeatureExtractionOptions()
        ex.max_image_size = int(max_image_size)
        reader = pycolmap.ImageReaderOptions()
        kw = {"image_names": image_names} if image_names else {}
        pycolmap.extract_features(str(db), str(image_dir), extraction_options=ex, reader_options=reader,
                                  camera_mode={"auto": pycolmap.CameraMode.AUTO,
                                               "per-image": pycolmap.CameraMode.PER_IMAGE,
                                               "single": pycolmap.CameraMode.SINGLE}[camera_mode], **kw)
    with _timed_cpu(timings, "match"):
        pycolmap.match_exhaustive(str(db))
    counts = count_pairs(db)
    with _timed_cpu(timings, "map"):
        models = map_database(db, image_dir, work / "sparse", min_model_size)
    t = {k: v["seconds"] for k, v in timings.items()}
    return {"seconds": t, "loadavg": {"start": load0, "end": os.getloadavg()}, "timings": timings,
            "models": models, **counts}


def map_database(database_path: str | os.PathLike, image_dir: str | os.PathLike, out_dir: str | os.PathLike,
                 min_model_size: int | None = None) -> list[dict]:
    """pycolmap's incremental mapping of a matched database (COLMAP's defaults but
    ``min_model_size``): the ``models`` of :func:`reference_pipeline`, largest first. A second
    call on one database maps it again with other options (extraction and matching reused)."""
    pycolmap.logging.minloglevel = 2
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    opts = pycolmap.IncrementalPipelineOptions()
    if min_model_size is not None:
        opts.min_model_size = int(min_model_size)
    recs = pycolmap.incremental_mapping(str(database_path), str(image_dir), str(out_dir), opts)
    models = []
    for rec in recs.values():
        ids = sorted(rec.reg_image_ids())
        models.append({"names": [rec.images[i].name for i in ids],
                       "centres": np.array([rec.images[i].projection_center() for i in ids]).reshape(-1, 3),
                       "focal_px": np.array([rec.cameras[rec.images[i].camera_id].mean_focal_length()
                                             for i in ids], np.float64),
                       "n_cameras": len({rec.images[i].camera_id for i in ids}),
                       "mean_reproj_error_px": float(rec.compute_mean_reprojection_error()),
                       "n_observations": int(rec.compute_num_observations())})
    models.sort(key=lambda m: -len(m["names"]))
    return models


if __name__ == "__main__":  # a quick look: python bench/colmap_reference.py PHOTOS [MAX_SIZE]
    import json
    import sys
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        r = reference_pipeline(sys.argv[1], tmp, int(sys.argv[2]) if len(sys.argv) > 2 else 1600)
    r["models"] = [{"images": len(m["names"]), "mean_reproj_error_px": m["mean_reproj_error_px"]}
                   for m in r["models"]]
    print(json.dumps(r, indent=1, default=str))
