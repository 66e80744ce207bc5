"""The real mixed collection (the photos of ../shared/data/INDEX.csv): models, registered photos,
and whether any model mixes two places; optionally pycolmap's exhaustive pipeline on the same photos.

The photos are linked (symlinks, in a temporary folder) so both pipelines see exactly the
INDEX.csv set.

    .venv/bin/python bench/sfm_mixed.py [--with-pycolmap] [--json out.json]
"""

from __future__ import annotations

import argparse
import csv
import json
import multiprocessing as mp
import os
import sys
import tempfile
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sfm_common import run_placemine  # noqa: E402

from sfm.colmap import reference_pipeline  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def _summary(models, label_of):
    out = []
    for m in models:
        labels = Counter(label_of.get(n) for n in m["names"])
        out.append({"images": len(m["names"]), "places": dict(labels),
                    "mean_reproj_error_px": m["mean_reproj_error_px"]})
    return {"models": len(out), "registered": sum(x["images"] for x in out),
            "models_mixing_places": sum(len(x["places"]) > 1 for x in out),
            "detail": out}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--with-pycolmap", action="store_true", help="also run pycolmap (~30 min here)")
    ap.add_argument("--max-image-size", type=int, default=1600)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    rows = list(csv.DictReader(open(DATA / "INDEX.csv")))
    label_of = {r["relpath"]: r["place_label"] for r in rows}
    counts = Counter(label_of.values())
    rep = {"photos": len(rows), "places_with_5_photos": sum(c >= 5 for c in counts.values())}
    with tempfile.TemporaryDirectory(prefix="sfm-mixed-") as tmp:
        photos = Path(tmp) / "photos"
        for r in rows:
            dst = photos / r["relpath"]
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.symlink(DATA / r["relpath"], dst)
        t = time.perf_counter()
        pm = run_placemine(Path(tmp) / "pm.duckdb", photos, args.max_image_size)
        rep["placemine"] = {"seconds": round(time.perf_counter() - t, 1),
                            "stage_s": {k: round(v, 1) for k, v in pm["seconds"].items()},
                            "pairs_matched": pm["match"]["pairs"], "pairs_verified": pm["match"]["verified"],
                            **_summary(pm["models"], label_of)}
        got = {max(m["places"], key=m["places"].get) for m in rep["placemine"]["detail"]}
        rep["placemine"]["places_with_5_photos_modelled"] = sum(
            1 for p, c in counts.items() if c >= 5 and p in got)
        if args.with_pycolmap:
            t = time.perf_counter()
            with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:
                ref = pool.submit(reference_pipeline, photos, Path(tmp) / "colmap", args.max_image_size).result()
            rep["pycolmap"] = {"seconds": round(time.perf_counter() - t, 1), "stage_s": ref["seconds"],
                               "pairs": ref["pairs"], "pairs_verified": ref["verified_pairs"],
                               **_summary(ref["models"], label_of)}
            rep["ratios"] = {"time placemine/pycolmap": rep["placemine"]["seconds"] / rep["pycolmap"]["seconds"],
                             "registered placemine/pycolmap": rep["placemine"]["registered"]
                             / max(1, rep["pycolmap"]["registered"])}
    print(json.dumps(rep, indent=1, default=str))
    if args.json:
        Path(args.json).write_text(json.dumps(rep, indent=1, default=str))


if __name__ == "__main__":
    main()
