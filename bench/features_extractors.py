"""Pick the SIFT implementation by measurement: OpenCV vs pycolmap (CPU) on real scenes.

For each scene (Strecha fountain-P11, Herz-Jesus-P8, Sceaux castle) and extractor, at the same
``max_image_size``, measure seconds per image (CPU seconds of this process, one thread, so
the figure does not depend on the machine's load; wall seconds beside it), keypoints per
image, and over every pair of the scene the number of pairs that verify (>= 15 F-inliers) and
the total inliers. ``opencv-sift`` is placemine's default (contrast threshold 0.02, precise
upscaling); ``opencv-sift-cv-defaults`` is OpenCV's own settings (0.04, biased upscaling), the
default before issue 4. Writes ``bench/results/features_extractors.json``.

    .venv/bin/python bench/features_extractors.py [--max-size 1600] [--no-pycolmap]
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

import cv2

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.features_common import DATA, MIN_INLIERS, scene_images, verify_pair  # noqa: E402
from bench.measure import result_path, run_finished, run_started, timed  # noqa: E402
from index.features import ExtractConfig, extract_sift, to_full_resolution  # noqa: E402
from index.imageio import load_image  # noqa: E402

# extractor name -> (ExtractConfig.extractor, other ExtractConfig settings)
VARIANTS = {
    "opencv-sift": ("opencv-sift", {}),
    "opencv-sift-cv-defaults": ("opencv-sift", {"contrast_threshold": 0.04, "precise_upscale": False}),
    "pycolmap-sift": ("pycolmap-sift", {}),
}

SCENES = {
    "fountain-P11": DATA / "strecha" / "fountain-P11" / "images",
    "Herz-Jesus-P8": DATA / "strecha" / "Herz-Jesus-P8" / "images",
    "sceaux_castle": DATA / "sceaux_castle" / "images",
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--max-size", type=int, default=1600)
    ap.add_argument("--max-features", type=int, default=8192)
    ap.add_argument("--no-pycolmap", action="store_true", help="OpenCV variants only (fast)")
    ap.add_argument("--out", default=str(result_path(__file__)))
    args = ap.parse_args()
    names = [v for v in VARIANTS if not (args.no_pycolmap and v == "pycolmap-sift")]
    cv2.setNumThreads(1)
    results = {**run_started(), "max_image_size": args.max_size, "max_features": args.max_features,
               "threads": 1, "min_inliers": MIN_INLIERS, "scenes": {}}
    for scene, folder in SCENES.items():
        paths = scene_images(folder)
        grey = [load_image(p, max_size=args.max_size, grey=True) for p in paths]
        res = {}
        for ex in names:
            impl, kw = VARIANTS[ex]
            cfg = ExtractConfig(max_image_size=args.max_size, max_features=args.max_features, extractor=impl, **kw)
            extract_sift(grey[0][0][:64, :64].copy(), cfg)  # warm up
            feats, t = [], 0.0
            timing: dict = {}
            with timed(timing, "extract"):
                for g, s in grey:
                    t0 = time.process_time()
                    kp, d = extract_sift(g, cfg)
                    t += time.process_time() - t0
                    feats.append((to_full_resolution(kp, s), d))
            wall = timing["extract"]["seconds"]
            inl = [verify_pair(feats[i][0], feats[i][1], feats[j][0], feats[j][1])
                   for i, j in itertools.combinations(range(len(feats)), 2)]
            res[ex] = {"images": len(paths), "sec_per_image": round(t / len(paths), 3),
                       "wall_sec_per_image": round(wall / len(paths), 3),
                       "loadavg_start": timing["extract"]["loadavg_start"],
                       "loadavg_end": timing["extract"]["loadavg_end"],
                       "keypoints_per_image": round(sum(len(f[1]) for f in feats) / len(feats)),
                       "pairs": len(inl), "verified_pairs": int(sum(v >= MIN_INLIERS for v in inl)),
                       "inliers_total": int(sum(inl))}
            print(scene, ex, res[ex], flush=True)
        results["scenes"][scene] = res
    tot = {ex: {k: sum(results["scenes"][s][ex][k] for s in SCENES)
                for k in ("verified_pairs", "inliers_total", "pairs", "images")} for ex in names}
    for ex in tot:
        tot[ex]["sec_per_image"] = round(sum(results["scenes"][s][ex]["sec_per_image"] * results["scenes"][s][ex]["images"]
                                             for s in SCENES) / tot[ex]["images"], 3)
    results["total"] = tot
    run_finished(results)
    ref = tot.get("pycolmap-sift")
    if ref:
        results["ratios_over_pycolmap"] = {ex: {
            "sec_per_image": round(tot[ex]["sec_per_image"] / ref["sec_per_image"], 3),
            "verified_pairs": round(tot[ex]["verified_pairs"] / max(1, ref["verified_pairs"]), 3),
            "inliers_total": round(tot[ex]["inliers_total"] / max(1, ref["inliers_total"]), 3)}
            for ex in names if ex != "pycolmap-sift"}
    print(json.dumps(results["total"]), json.dumps(results.get("ratios_over_pycolmap")))
    Path(args.out).write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
