"""How long readers wait while `placemine index` writes the database.

Runs ``placemine index PHOTOS --db DB`` and, meanwhile, a reader in this process that opens
the database read-only (as `query`, `similar` and `stats` do), reads which stage is running,
closes it and opens it again after ``--every`` seconds, until the index ends. Each open's wait
is attributed to the stage running when it got in (the last stage that had started when it
asked, if none was running then). Prints the median and largest wait per stage and overall,
with the load average at the start and the end.

    python bench/reader_waits.py [--photos DIR | --synth 2x25] [--db DB] [--every 0.3]

Without ``--photos`` it makes a synthetic collection (``--synth PLACESxPER_PLACE`` at
320x240, 2 distractors; 52 photos: enough for a vocabulary) in a temporary folder.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench.measure import loadavg, result_path, run_started, write_report  # noqa: E402


def _placemine(*args: str, root: Path = ROOT, **kw) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.Popen([sys.executable, "-m", "placemine", *args], env=env, cwd=str(root), **kw)


def read_waits(db: Path, writer: subprocess.Popen, every_s: float) -> list[dict]:
    """Open ``db`` read-only again and again while ``writer`` runs: ``{stage, wait_s}`` each."""
    from index.store import Store, StoreError

    waits = []
    while writer.poll() is None:
        if not db.exists():
            time.sleep(0.05)
            continue
        t0 = time.perf_counter()
        try:
            with Store(db, read_only=True) as s:
                got = time.perf_counter() - t0
                stage = None
                if s.has_table("runs"):
                    rows = s.con.execute("SELECT stage, status FROM runs ORDER BY run_id DESC LIMIT 1").fetchall()
                    stage = rows[0][0] if rows else None
        except StoreError as e:
            waits.append({"stage": None, "wait_s": time.perf_counter() - t0, "error": str(e)})
            continue
        waits.append({"stage": stage, "wait_s": round(got, 4), "at_s": round(time.perf_counter(), 3)})
        time.sleep(every_s)
    return waits


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--photos", help="a folder of photos (default: a synthetic collection)")
    ap.add_argument("--synth", default="2x25", help="PLACESxPER_PLACE of the synthetic collection")
    ap.add_argument("--db", help="the database to build (default: in the temporary folder)")
    ap.add_argument("--every", type=float, default=0.3, help="seconds between two reads")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--root", default=str(ROOT), help="the checkout whose `placemine index` writes (the "
                    "code before a change, e.g. /work/main); the readers are this checkout's")
    ap.add_argument("--out", default=str(result_path(__file__)))
    args = ap.parse_args()
    report = run_started()
    with tempfile.TemporaryDirectory(prefix="reader-waits-") as tmp:
        photos = Path(args.photos) if args.photos else Path(tmp) / "photos"
        if not args.photos:
            places, per = map(int, args.synth.lower().split("x"))
            r = _placemine("synth", str(photos), "--places", str(places), "--per-place", str(per),
                           "--regions", "1", "--distractors", "2", "--size", "320x240", "--seed", "0",
                           stdout=subprocess.DEVNULL)
            if r.wait():
                sys.exit("synth failed")
        db = Path(args.db) if args.db else Path(tmp) / "pm.duckdb"
        if db.exists():
            sys.exit(f"{db} exists: this measures a whole index from nothing")
        t0 = time.perf_counter()
        w = _placemine("index", str(photos), "--db", str(db), "--workers", str(args.workers), root=Path(args.root),
                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        waits = read_waits(db, w, args.every)
        err = w.stderr.read()
        index_s = time.perf_counter() - t0
        if w.wait():
            sys.exit(f"placemine index failed:\n{err[-2000:]}")
    by_stage: dict[str, list[float]] = {}
    for x in waits:
        by_stage.setdefault(x["stage"] or "(before the first run)", []).append(x["wait_s"])
    every = [x["wait_s"] for x in waits]
    rows = {st: {"reads": len(v), "median_s": round(statistics.median(v), 3), "max_s": round(max(v), 3)}
            for st, v in by_stage.items()}
    errors = [x for x in waits if "error" in x]
    print(f"placemine index ({args.root}) of {photos}: {index_s:.1f} s; {len(waits)} reads, one every {args.every} s; "
          f"load average at start {report['loadavg_start'][0]:.2f}")
    for st, r in rows.items():
        print(f"  {st:24s} {r['reads']:4d} reads  wait median {r['median_s']:.3f} s  max {r['max_s']:.3f} s")
    if every:
        print(f"  {'all':24s} {len(every):4d} reads  wait median {statistics.median(every):.3f} s  "
              f"max {max(every):.3f} s; refused: {len(errors)}")
    report.update({"root": args.root, "photos": str(photos), "index_s": round(index_s, 1), "every_s": args.every, "stages": rows,
                   "all": {"reads": len(every), "median_s": statistics.median(every) if every else None,
                           "max_s": max(every) if every else None}, "refused": errors})
    print(f"load average at end {loadavg()[0]:.2f}")
    write_report(report, args.out)


if __name__ == "__main__":
    main()
