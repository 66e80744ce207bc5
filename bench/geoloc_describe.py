"""Throughput of `placemine describe` (Gist alone, and Gist + tiny + Lab) on real photos.

    .venv/bin/python bench/geoloc_describe.py [--n 600] [--workers 1 2] [--json OUT]

Ingests the first N Im2GPS3k photos (400 px) into a fresh temporary database and describes them
with each worker count, printing images per second and the machine's load average at the
start and the end of each timing (the 2 cores are shared, so a busy machine shows up in the
numbers); ``--json`` also writes every timing with its load averages.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.measure import run_finished, run_started, timed  # noqa: E402
from geoloc.stages import DescribeConfig, run_describe  # noqa: E402
from index.ingest import run_ingest  # noqa: E402
from index.store import Store  # noqa: E402

IM2GPS = Path(__file__).resolve().parents[2] / "shared" / "data" / "geo" / "im2gps3k" / "images"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=600)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--json", dest="json_out", default=None, help="also write the timings here")
    args = ap.parse_args()
    if not IM2GPS.is_dir():
        print(f"skip: {IM2GPS} is absent")
        return
    tmp = Path(tempfile.mkdtemp(prefix="geoloc_describe_"))
    photos = tmp / "photos"
    photos.mkdir()
    for f in sorted(IM2GPS.iterdir())[: args.n]:
        os.symlink(f, photos / f.name)
    report = {**run_started(), "photos": args.n, "timings": {}}
    try:
        for kinds in (("gist",), ("gist", "tiny", "lab")):
            for w in args.workers:
                db = tmp / f"d{w}{len(kinds)}.duckdb"
                store = Store(db)
                run_ingest(store, photos, workers=1)
                key = f"{'+'.join(kinds)} workers={w}"
                with timed(report["timings"], key) as t:
                    r = run_describe(store, DescribeConfig(kinds=kinds), workers=w)
                store.close()
                t["described"] = r["described"]
                t["images_per_s"] = round(r["described"] / t["seconds"], 2) if t["seconds"] else None
                print(f"{key:26}: {r['described']} photos in {t['seconds']:.1f} s = {t['images_per_s']} img/s "
                      f"(load average {t['loadavg_start'][0]:.1f} at the start, {t['loadavg_end'][0]:.1f} at the end)")
    finally:
        shutil.rmtree(tmp)
    run_finished(report)
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
