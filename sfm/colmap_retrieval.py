"""pycolmap's vocabulary-tree retrieval, the anchor placemine's retrieval is measured against.

Part of the pycolmap adapter (:mod:`sfm.colmap` imports pycolmap and holds the pixel
convention, :data:`~sfm.colmap.COLMAP_PX_OFFSET`); nothing in the pipeline calls it: the
retrieval benchmarks do (``bench/retrieval_colmap_anchor.py``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from sfm.colmap import COLMAP_PX_OFFSET, DEFAULT_FOCAL_FACTOR, pycolmap


def colmap_sift_uint8(descriptors: np.ndarray) -> np.ndarray:
    """COLMAP's stored SIFT of OpenCV descriptors: L1-root normalised, scaled by 512, uint8.

    ``(N, 128) uint8 -> (N, 128) uint8`` (the normalisation COLMAP's own extractor stores).
    """
    from index.features import rootsift

    return np.clip(np.rint(rootsift(descriptors) * 512.0), 0, 255).astype(np.uint8)


def vocab_tree_rankings(features: Mapping[int, tuple[np.ndarray, np.ndarray]], sizes: Mapping[int, tuple[int, int]],
                        work_dir: str | os.PathLike, build: tuple[int, int, int, int],
                        num_images: int | None = None) -> tuple[dict[int, list[int]], dict]:
    """pycolmap's vocabulary-tree retrieval of every photo against the others (a benchmark anchor).

    ``VisualIndex.create(128, 64)`` is built on the photos' own descriptors (offline: the
    default vocab-tree path downloads a file), written to ``work_dir``, then a COLMAP database
    with the same keypoints and descriptors is paired by ``VocabTreePairGenerator``, whose
    pairs come out query by query in score order.

    Parameters
    ----------
    features : {image_id: (keypoints (N, 2+) float32, descriptors (N, 128) uint8)}
        OpenCV SIFT, stored as COLMAP's uint8 RootSIFT (:func:`colmap_sift_uint8`).
    sizes : {image_id: (width_px, height_px)}
    work_dir : path
        An empty folder (the tree file and the database go there).
    build : (words, iterations, rounds, threads), int
        The vocabulary tree's build options (the threads pair the photos too).
        ``VisualIndex.BuildOptions``.
    num_images : int, optional
        Pairs per query (``VocabTreePairingOptions.num_images``; default every photo).

    Returns
    -------
    rankings : {image_id: [image_id, ...]}, best first (the query itself may be among them:
        ``num_images`` counts it)
    info : dict, the options used, seconds of the build and of the pairing
    """
    import time

    info: dict = {}
    sift = pycolmap.FeatureExtractorType.SIFT
    ids = sorted(features)
    all_desc = np.concatenate([colmap_sift_uint8(features[i][1]) for i in ids]).astype(np.float32)
    vi = pycolmap.VisualIndex.create(128, 64)
    bo = pycolmap.VisualIndex.BuildOptions()
    words, iterations, rounds, threads = build
    bo.num_visual_words, bo.num_iterations, bo.num_rounds, bo.num_threads = words, iterations, rounds, threads
    info["build_options"] = {k: getattr(bo, k) for k in ("num_visual_words", "num_iterations", "num_rounds",
                                                         "num_checks", "num_threads")}
    t0 = time.perf_counter()
    vi.build(bo, pycolmap.FeatureDescriptorsFloat(sift, all_desc))
    tree = Path(work_dir) / "vocab_tree.bin"
    vi.write(str(tree))
    info["build_seconds"] = round(time.perf_counter() - t0, 1)
    info["num_visual_words_built"] = vi.num_visual_words()
    info["descriptors"] = len(all_desc)
    del all_desc
    db_path = Path(work_dir) / "database.db"
    db = pycolmap.Database.open(str(db_path))
    to_ours = {}
    try:
        for i in ids:
            kp, d = features[i]
            w, h = sizes[i]
            cid = db.write_camera(pycolmap.Camera.create_from_model_name(
                0, "SIMPLE_RADIAL", DEFAULT_FOCAL_FACTOR * max(w, h), int(w), int(h)))
            iid = db.write_image(pycolmap.Image(name=f"{i}.jpg", camera_id=cid))
            db.write_keypoints(iid, np.ascontiguousarray(np.asarray(kp)[:, :2] + COLMAP_PX_OFFSET, np.float32))
            db.write_descriptors(iid, pycolmap.FeatureDescriptors(sift, colmap_sift_uint8(d)))
            to_ours[iid] = i
    finally:
        db.close()
    db = pycolmap.Database.open(str(db_path))
    try:
        po = pycolmap.VocabTreePairingOptions()
        po.vocab_tree_path = str(tree)
        po.num_images = int(num_images or len(ids))
        po.num_threads = threads
        info["pairing_options"] = {k: getattr(po, k) for k in ("num_images", "num_nearest_neighbors", "num_checks",
                                                               "num_images_after_verification", "max_num_features")}
        t0 = time.perf_counter()
        pairs = pycolmap.VocabTreePairGenerator(po, db).all_pairs()
        info["pairing_seconds"] = round(time.perf_counter() - t0, 1)
    finally:
        db.close()
    rankings: dict[int, list[int]] = {}
    for q, r in pairs:  # query by query, each in score order
        rankings.setdefault(to_ours[q], []).append(to_ours[r])
    info["pairs_returned"] = len(pairs)
    return rankings, info
