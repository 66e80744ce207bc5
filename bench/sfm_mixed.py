"""The real mixed collection (the photos of ../shared/data/INDEX.csv): models, registered photos
per place, whether any model mixes two places (by ``place_label`` majority), mean reprojection
error, wall time and pairs matched, for placemine and -- with ``--with-pycolmap`` -- for
pycolmap's exhaustive pipeline on the same photos in the same run, with their ratios.

Without ``--with-pycolmap`` no ratio is printed: pycolmap's figures from earlier runs
(``bench/results/anchors_sfm.json``: 1,807 s in issue 4; ``bench/results/sfm_mixed_pycolmap.json``: 7,375 s at
nice 19) are shown beside placemine's, labelled "cached, other run", never divided into (their
load and code differ from this run's). ``make bench`` runs it with ``--with-pycolmap`` (about
2 h on 2 shared cores).

The photos are linked (symlinks, in a temporary folder) so both pipelines see exactly the
INDEX.csv set. Every timing records the load average at its start and end.

    .venv/bin/python bench/sfm_mixed.py [--with-pycolmap | --pycolmap-only] [--json out.json]
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import multiprocessing as mp
import os
import sys
import tempfile
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from colmap_reference import reference_pipeline  # noqa: E402
from features_common import NOT_PLACES  # noqa: E402
from measure import cached, ratio, result_path, run_finished, run_started, timed  # noqa: E402
from sfm_common import run_placemine  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
ANCHORS = result_path("anchors_sfm")


def _summary(models, label_of, counts):
    out = []
    for m in models:
        labels = Counter(label_of.get(n) for n in m["names"])
        out.append({"images": len(m["names"]), "places": dict(labels),
                    "mean_reproj_error_px": m["mean_reproj_error_px"]})
    n_obs = [m.get("n_observations") for m in models]
    errs = [m["mean_reproj_error_px"] for m in models]
    if models and all(n is not None for n in n_obs):
        mean_err = float(np.average(errs, weights=n_obs))  # over all observations
    else:
        mean_err = float(np.mean(errs)) if errs else None
    per_place = {}
    for p, c in sorted(counts.items(), key=lambda x: -x[1]):
        mine = [x for x in out if max(x["places"], key=x["places"].get) == p]
        per_place[p] = {"photos": c, "models": len(mine),
                        "registered": sum(x["places"].get(p, 0) for x in mine)}
    big = [p for p, c in counts.items() if c >= 5 and p not in NOT_PLACES]
    return {"models": len(out), "registered": sum(x["images"] for x in out),
            "models_mixing_places": sum(len(x["places"]) > 1 for x in out),
            "mean_reproj_error_px": mean_err,
            "places_with_5_photos_one_model": sum(per_place[p]["models"] == 1 for p in big),
            "places_with_5_photos": len(big),
            "per_place": per_place, "detail": out}


def _components(db: Path, label_of) -> dict:
    """Components of >= 3 photos (places placemine should reconstruct) and their labels."""
    from index.store import Store

    store = Store(db, read_only=True)
    try:
        rows = store.con.execute(
            "SELECT c.component_id, c.n_images, c.status, c.n_models, i.path FROM components c "
            "JOIN image_components ic USING (component_id) JOIN images i USING (image_id) "
            "WHERE c.is_place ORDER BY c.component_id").fetchall()
    finally:
        store.close()
    comps: dict = {}
    for cid, n, status, n_models, path in rows:
        c = comps.setdefault(cid, {"images": n, "status": status, "n_models": n_models, "labels": Counter()})
        c["labels"][label_of.get(path)] += 1
    return {"components_ge3": len(comps),
            "components_ge3_with_a_model": sum(c["n_models"] > 0 for c in comps.values()),
            "detail": [{"images": c["images"], "models": c["n_models"], "status": c["status"],
                        "labels": dict(c["labels"])} for c in comps.values()]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--with-pycolmap", action="store_true",
                    help="also run pycolmap's pipeline on the same photos (the ratios need it; ~2 h here)")
    ap.add_argument("--pycolmap-only", action="store_true", help="only the pycolmap anchor")
    ap.add_argument("--anchor-json", default=None,
                    help="show this pycolmap result (an earlier --json) beside placemine's: cached, no ratios")
    ap.add_argument("--max-image-size", type=int, default=1600)
    ap.add_argument("--json", default=str(result_path(__file__)))
    ap.add_argument("--keep", default=None, help="work in this folder and keep it (photo links and "
                    "placemine's database, to look at later) instead of a temporary one")
    ap.add_argument("--labels", default=None,
                    help="only the photos of these place_labels (comma-separated): a quick check, not the benchmark")
    args = ap.parse_args()
    rows = list(csv.DictReader(open(DATA / "INDEX.csv")))
    if args.labels:
        wanted = set(args.labels.split(","))
        rows = [r for r in rows if r["place_label"] in wanted]
        if not rows:
            sys.exit(f"no photo has place_label in {sorted(wanted)}")
    label_of = {r["relpath"]: r["place_label"] for r in rows}
    counts = Counter(label_of.values())
    rep = {"photos": len(rows), "labels": args.labels or "all", **run_started()}
    with (contextlib.nullcontext(args.keep) if args.keep else tempfile.TemporaryDirectory(prefix="sfm-mixed-")) as tmp:
        if args.keep and Path(tmp, "pm.duckdb").exists():
            sys.exit(f"{tmp}/pm.duckdb exists: give an empty folder to --keep")
        photos = Path(tmp) / "photos"
        for r in rows:
            dst = photos / r["relpath"]
            dst.parent.mkdir(parents=True, exist_ok=True)
            if not dst.is_symlink():
                os.symlink(DATA / r["relpath"], dst)
        timing: dict = {}
        if not args.pycolmap_only:
            with timed(timing, "placemine"):
                pm = run_placemine(Path(tmp) / "pm.duckdb", photos, args.max_image_size)
            rep["placemine"] = {"seconds": round(timing["placemine"]["seconds"], 1),
                                "loadavg": [timing["placemine"]["loadavg_start"], timing["placemine"]["loadavg_end"]],
                                "stage_s": {k: round(v, 1) for k, v in pm["seconds"].items()},
                                "pairs_matched": pm["match"]["pairs"], "pairs_verified": pm["match"]["verified"],
                                **_summary(pm["models"], label_of, counts),
                                "components": _components(Path(tmp) / "pm.duckdb", label_of)}
        if args.with_pycolmap or args.pycolmap_only:
            with timed(timing, "pycolmap"):
                with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:
                    ref = pool.submit(reference_pipeline, photos, Path(tmp) / "colmap", args.max_image_size).result()
            rep["pycolmap"] = {"source": "measured in this run", "seconds": round(timing["pycolmap"]["seconds"], 1),
                               "loadavg": [timing["pycolmap"]["loadavg_start"], timing["pycolmap"]["loadavg_end"]],
                               "stage_s": {k: round(v, 1) for k, v in ref["seconds"].items()},
                               "pairs_matched": ref["pairs"], "pairs_verified": ref["verified_pairs"],
                               "two_view_rows": ref["two_view_rows"],
                               **_summary(ref["models"], label_of, counts)}
    if "pycolmap" not in rep:
        if args.anchor_json:
            b = json.loads(Path(args.anchor_json).read_text())["pycolmap"]
            rep["pycolmap_cached"] = [cached(b, f"{args.anchor_json} ({b.get('source', '')})")]
        else:
            a = json.loads(ANCHORS.read_text())["mixed_226_pycolmap_exhaustive"]
            rep["pycolmap_cached"] = [cached({"seconds": a["seconds"]["total"], "stage_s": a["seconds"],
                                              "pairs_matched": a["pairs"], "pairs_verified": a["pairs_verified"],
                                              "models": a["models"], "registered": a["registered"]},
                                             "bench/results/anchors_sfm.json: " + a["source"])]
            other = result_path("sfm_mixed_pycolmap")
            if other.exists():
                b = json.loads(other.read_text())["pycolmap"]
                # that run counted every two-view row as verified (fixed since): leave it out
                rep["pycolmap_cached"].append(cached(
                    {k: b[k] for k in ("seconds", "stage_s", "pairs_matched", "models", "registered",
                                       "mean_reproj_error_px") if k in b},
                    "bench/results/sfm_mixed_pycolmap.json (--pycolmap-only at nice 19)"))
    if "placemine" in rep and "pycolmap" in rep:
        a, b = rep["placemine"], rep["pycolmap"]
        rep["ratios"] = {
            "time placemine/pycolmap": ratio(a["seconds"], b["seconds"]),
            "pairs_matched placemine/pycolmap": ratio(a["pairs_matched"], b["pairs_matched"], 4),
            "registered placemine/pycolmap": ratio(a["registered"], max(1, b["registered"])),
            "reproj_error placemine/pycolmap": ratio(a["mean_reproj_error_px"], b["mean_reproj_error_px"])}
    run_finished(rep)
    print(json.dumps(rep, indent=1, default=str))
    if args.json:
        Path(args.json).write_text(json.dumps(rep, indent=1, default=str))


if __name__ == "__main__":
    main()
