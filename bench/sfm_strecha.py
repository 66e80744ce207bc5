"""Strecha fountain-P11 and Herz-Jesus-P8: placemine vs pycolmap's own pipeline.

Both run on the same photos (1536 px, as stored) with exhaustive pairs (these scenes are tiny);
camera centres are compared with the ground truth after a similarity alignment. A scene
without ground-truth cameras (``--scenes sceaux_castle``, a folder of ``../shared/data``) gets
the rest: models, registered photos, reprojection error, time.

    .venv/bin/python bench/sfm_strecha.py [--scenes fountain-P11 sceaux_castle] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from colmap_reference import reference_pipeline  # noqa: E402
from measure import ratio, result_path, run_finished, run_started, timed  # noqa: E402
from sfm_common import centre_errors, read_strecha_centres, run_placemine  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "strecha"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", nargs="*", default=["fountain-P11", "Herz-Jesus-P8"])
    ap.add_argument("--max-image-size", type=int, default=1536)
    ap.add_argument("--camera-sharing", default="auto", choices=["auto", "per-image", "single"],
                    help="placemine's camera sharing; pycolmap gets the same camera mode")
    ap.add_argument("--extractor", default=None, help="placemine's ExtractConfig.extractor")
    ap.add_argument("--max-features", type=int, default=None, help="placemine's ExtractConfig.max_features")
    ap.add_argument("--extract", default="{}", help="more ExtractConfig overrides as JSON, e.g. "
                    "'{\"contrast_threshold\": 0.04}'")
    ap.add_argument("--match", default="{}", help="MatchConfig overrides as JSON, e.g. '{\"max_error_px\": 2}'")
    ap.add_argument("--recon", default="{}", help="ReconstructConfig overrides as JSON")
    ap.add_argument("--no-pycolmap", action="store_true", help="placemine only (no pycolmap figures, no ratios)")
    ap.add_argument("--json", default=str(result_path(__file__)))
    args = ap.parse_args()
    report = run_started()
    extract_kw = {k: v for k, v in (("extractor", args.extractor), ("max_features", args.max_features)) if v}
    extract_kw.update(json.loads(args.extract))
    match_kw = json.loads(args.match)
    recon_kw = {"camera_sharing": args.camera_sharing, **json.loads(args.recon)}
    report["_settings"] = {"extract": extract_kw, "match": match_kw, "reconstruct": recon_kw}
    print(json.dumps(report["_settings"]), flush=True)
    for scene in args.scenes:
        d = DATA / scene if (DATA / scene).is_dir() else DATA.parent / scene
        gt = read_strecha_centres(d / "gt_cameras") if (d / "gt_cameras").is_dir() else None
        n = len(gt) if gt is not None else sum(1 for p in (d / "images").iterdir() if p.is_file())
        timing: dict = {}
        with tempfile.TemporaryDirectory(prefix="sfm-bench-") as tmp:
            # Each pipeline in a fresh spawned process: forking worker pools in a process where
            # pycolmap's mapper threads already ran deadlocks (seen here on the second scene).
            with timed(timing, "placemine"), ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:
                pm = pool.submit(run_placemine, Path(tmp) / "pm.duckdb", d / "images", args.max_image_size,
                                 True, None, None, extract_kw, match_kw, **recon_kw).result()
            results = [("placemine", pm)]
            if not args.no_pycolmap:
                with timed(timing, "pycolmap"), ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:
                    ref = pool.submit(reference_pipeline, d / "images", Path(tmp) / "colmap",
                                      args.max_image_size, None, None, args.camera_sharing).result()
                results.append(("pycolmap", ref))
        row = {"photos": n, "camera_sharing": args.camera_sharing}
        for name, res in results:
            m = res["models"][0] if res["models"] else None
            err = centre_errors(m["names"], m["centres"], gt) if m and gt is not None else None
            row[name] = {"models": len(res["models"]), "registered": len(m["names"]) if m else 0,
                         "median_centre_err_mm": None if err is None else float(np.median(err) * 1000),
                         "max_centre_err_mm": None if err is None else float(np.max(err) * 1000),
                         "mean_reproj_error_px": m["mean_reproj_error_px"] if m else None,
                         "seconds": round(timing[name]["seconds"], 1),
                         "loadavg": [timing[name]["loadavg_start"], timing[name]["loadavg_end"]]}
        if "pycolmap" in row:  # ratios of figures measured here, on these photos
            a, b = row["placemine"], row["pycolmap"]
            row["ratios"] = {
                "median_err placemine/pycolmap": ratio(a["median_centre_err_mm"], b["median_centre_err_mm"]),
                "time placemine/pycolmap": ratio(a["seconds"], b["seconds"]),
            }
        report[scene] = row
        print(json.dumps({scene: row}, indent=1), flush=True)
    run_finished(report)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
