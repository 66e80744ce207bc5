"""Throughput of `placemine describe` (Gist alone, and Gist + tiny + Lab) on real photos.

    .venv/bin/python bench/geoloc_describe.py [--n 600] [--workers 1 2]

Ingests the first N Im2GPS3k photos (400 px) into a fresh temporary database and describes them
with each worker count, printing images per second and the machine's load average (the 2
cores are shared, so a busy machine shows up in the numbers).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geoloc.stages import DescribeConfig, run_describe  # noqa: E402
from index.ingest import run_ingest  # noqa: E402
from index.store import Store  # noqa: E402

IM2GPS = Path(__file__).resolve().parents[2] / "shared" / "data" / "geo" / "im2gps3k" / "images"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=600)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args()
    if not IM2GPS.is_dir():
        print(f"skip: {IM2GPS} is absent")
        return
    tmp = Path(tempfile.mkdtemp(prefix="geoloc_describe_"))
    photos = tmp / "photos"
    photos.mkdir()
    for f in sorted(IM2GPS.iterdir())[: args.n]:
        os.symlink(f, photos / f.name)
    try:
        for kinds in (("gist",), ("gist", "tiny", "lab")):
            for w in args.workers:
                db = tmp / f"d{w}{len(kinds)}.duckdb"
                store = Store(db)
                run_ingest(store, photos, workers=1)
                t0 = time.perf_counter()
                r = run_describe(store, DescribeConfig(kinds=kinds), workers=w)
                dt = time.perf_counter() - t0
                store.close()
                print(f"{'+'.join(kinds):16} workers={w}: {r['described']} photos in {dt:.1f} s = "
                      f"{r['described'] / dt:.1f} img/s (load average {os.getloadavg()[0]:.1f})")
    finally:
        shutil.rmtree(tmp)


if __name__ == "__main__":
    main()
