"""Foundation figures: synth time for 200 photos, ingest throughput on real and synthetic photos.

Run: .venv/bin/python bench/run_foundation.py  (prints what it measured; nothing is cached)
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.measure import timed  # noqa: E402
from index.executor import default_workers  # noqa: E402
from index.images import read_images  # noqa: E402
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


def _load(t: dict) -> str:
    return f"load average {t['loadavg_start'][0]:.1f} -> {t['loadavg_end'][0]:.1f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--places", type=int, default=10, help="synthetic places of 20 photos (10: the 200-photo figure)")
    ap.add_argument("--no-real", action="store_true", help="skip the real sets (a quick check)")
    args = ap.parse_args()
    n_synth = 20 * args.places
    print(f"cores: {default_workers()}")
    timing: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        with timed(timing, "synth"):
            generate(tmp / "s200", SynthConfig(places=args.places, per_place=20, regions=min(3, args.places),
                                               width=640, height=480, seed=0))
        synth_s = timing["synth"]["seconds"]
        print(f"synth: {n_synth} photos at 640x480 in {synth_s:.1f} s ({n_synth / synth_s:.1f} photos/s; "
              f"goal <= 30 s for 200; {_load(timing['synth'])})")
        with Store(tmp / "s.duckdb") as s, timed(timing, "ingest_synth"):
            summ = run_ingest(s, tmp / "s200")
        print(f"ingest synthetic 640x480: {summ.new_images} photos, {summ.images_per_s:.0f} images/s "
              f"({_load(timing['ingest_synth'])})")
        if (SHARED / "INDEX.csv").exists() and not args.no_real:
            n = _mixed_collection(tmp / "mixed")
            with Store(tmp / "m.duckdb") as s:
                with timed(timing, "ingest_mixed"):
                    summ = run_ingest(s, tmp / "mixed")
                gps = read_images(s, columns=("lat_deg",), with_gps_only=True)["image_id"].size
            print(f"ingest real mixed collection: {summ.new_images}/{n} photos (240-4608 px), "
                  f"{summ.images_per_s:.0f} images/s, {gps} with GPS, {summ.errors} errors "
                  f"({_load(timing['ingest_mixed'])})")
            with Store(tmp / "g.duckdb") as s, timed(timing, "ingest_im2gps3k"):
                summ = run_ingest(s, SHARED / "geo" / "im2gps3k")
            print(f"ingest im2gps3k (320 px): {summ.new_images} photos, {summ.images_per_s:.0f} images/s "
                  f"({_load(timing['ingest_im2gps3k'])})")


if __name__ == "__main__":
    main()
