"""Foundation figures: synth time for 200 photos, ingest throughput on real and synthetic photos.

Run: .venv/bin/python bench/run_foundation.py  (prints what it measured; nothing is cached)
"""

from __future__ import annotations

import csv
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from index.executor import default_workers  # noqa: E402
from index.ingest import run_ingest  # noqa: E402
from index.store import Store  # noqa: E402
from placemine.synth import SynthConfig, generate  # noqa: E402

SHARED = ROOT.parent / "shared" / "data"


def _mixed_collection(dst: Path) -> int:
    """Symlink the photos of INDEX.csv into ``dst`` (same relative paths); their count."""
    n = 0
    for r in csv.DictReader(open(SHARED / "INDEX.csv")):
        p = dst / r["relpath"]
        p.parent.mkdir(parents=True, exist_ok=True)
        os.symlink(SHARED / r["relpath"], p)
        n += 1
    return n


def main() -> None:
    print(f"cores: {default_workers()}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        generate(tmp / "s200", SynthConfig(places=10, per_place=20, regions=3, width=640, height=480, seed=0))
        synth_s = time.perf_counter() - t0
        print(f"synth: 200 photos at 640x480 in {synth_s:.1f} s ({200 / synth_s:.1f} photos/s; goal <= 30 s)")
        with Store(tmp / "s.duckdb") as s:
            summ = run_ingest(s, tmp / "s200")
        print(f"ingest synthetic 640x480: {summ.new_images} photos, {summ.images_per_s:.0f} images/s")
        if (SHARED / "INDEX.csv").exists():
            n = _mixed_collection(tmp / "mixed")
            with Store(tmp / "m.duckdb") as s:
                summ = run_ingest(s, tmp / "mixed")
                gps = s.con.execute("SELECT count(lat_deg) FROM images").fetchall()[0][0]
            print(f"ingest real mixed collection: {summ.new_images}/{n} photos (240-4608 px), "
                  f"{summ.images_per_s:.0f} images/s, {gps} with GPS, {summ.errors} errors")
            with Store(tmp / "g.duckdb") as s:
                summ = run_ingest(s, SHARED / "geo" / "im2gps3k")
            print(f"ingest im2gps3k (320 px): {summ.new_images} photos, {summ.images_per_s:.0f} images/s")


if __name__ == "__main__":
    main()
