"""Geolocation on synthetic worlds: kNN mean-shift vs 1-NN vs chance, whole places held out.

    .venv/bin/python bench/geoloc_synth.py [--out DIR] [--workers N]

Two worlds from ``placemine.synth``: the test suite's ``synth_world`` (5 regions x 3 places x 6
photos) and a wider one (8 regions x 3 places x 5 photos). Place 0 of every region is held out
(its photos are the queries, none of them in the database), so a photo can only be located by
what its region's other places look like. With R balanced regions chance at 750 km is ~1/R,
so 5x chance needs > 5/R of the queries in the right region (100 % for R = 5).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geoloc.knn import IndexConfig  # noqa: E402
from geoloc.locate import LocateConfig  # noqa: E402
from geoloc.stages import (  # noqa: E402
    DescribeConfig,
    GeolocConfig,
    evaluate_split,
    read_geo_database,
    run_describe,
)
from index.ingest import run_ingest  # noqa: E402
from index.store import Store  # noqa: E402
from placemine.synth import SynthConfig, generate  # noqa: E402

WORLDS = {
    "synth_world (5 regions)": SynthConfig(places=15, per_place=6, regions=5, distractors=0, width=320,
                                           height=240, gps_fraction=1.0, seed=11),
    "8 regions": SynthConfig(places=24, per_place=5, regions=8, distractors=0, width=192, height=144,
                             gps_fraction=1.0, seed=5),
}


def world_split(root: Path, workers: int | None):
    store = Store(root / "w.duckdb")
    run_ingest(store, root, workers=workers)
    run_describe(store, DescribeConfig(kinds=("gist", "tiny", "lab")), workers=workers)
    gt = json.loads((root / "ground_truth.json").read_text())
    im = store.query_df("SELECT image_id, path FROM images")
    place = {int(i): gt["photos"][p]["place"] for i, p in zip(im["image_id"], im["path"], strict=True)}
    full = read_geo_database(store)
    store.close()
    is_q = np.array([place[int(i)].endswith("_p0") for i in full.image_ids])
    return full.subset(~is_q), full.subset(is_q)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=None)
    ap.add_argument("--workers", type=int, default=None)
    args = ap.parse_args()
    base = Path(args.out or tempfile.mkdtemp(prefix="geoloc_synth_"))
    for name, cfg in WORLDS.items():
        root = base / name.split()[0]
        t0 = time.perf_counter()
        if not (root / "ground_truth.json").exists():
            generate(root, cfg)
        db, q = world_split(root, args.workers)
        print(f"\n{name}: database {len(db)} photos, {len(q)} queries from held-out places "
              f"({time.perf_counter() - t0:.0f} s to build)")
        print(f"{'estimator':36}{'1 km':>8}{'25 km':>8}{'200 km':>8}{'750 km':>8}{'2500 km':>8}  vs chance @750")
        for k, w in ((5, "uniform"), (10, "uniform"), (20, "uniform"), (120, "uniform"), (10, "distance")):
            rep, _ = evaluate_split(db, q, GeolocConfig(IndexConfig(), LocateConfig(k=k, weighting=w, tau=0.3)))
            wk, ch = rep["within_km"], rep["within_km"]["chance"]["750"]
            if k == 5:
                for m in ("1nn", "chance"):
                    print(f"{m:36}" + "".join(f"{wk[m][t]:7.1f}%" for t in wk[m]) + f"  {wk[m]['750'] / ch:5.1f}x")
            print(f"{f'kNN mean-shift k={k} {w}':36}" + "".join(f"{wk['knn'][t]:7.1f}%" for t in wk["knn"])
                  + f"  {wk['knn']['750'] / ch:5.1f}x")


if __name__ == "__main__":
    main()
