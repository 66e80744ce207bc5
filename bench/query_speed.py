"""`placemine query` speed: one photo per process, and many photos in one process.

Measures, in one run on the same photos and database:

- **cold**: ``placemine query PHOTO --db DB`` in a process of its own for each of the first
  ``--cold`` photos (wall time: interpreter start, imports, loading the index, extraction,
  retrieval, verification, pose, geolocation) -- the goal is <= 1.5 s per photo on a 1,000-photo
  collection on 2 cores;
- **batch**: ``placemine query P1 ... Pn`` in one process: wall time, the load (wall minus the
  photos' own times), the first photo's time and the others' (goal: <= 0.5 s each after the
  first, for 20 photos);
- where a query's time goes: the mean of each step (probe, extract, retrieve, verify, localize,
  geolocate) over the batch, and a cProfile of one in-process query (top functions).

Every figure is printed with the load average at the start and end of the run.

    python bench/query_speed.py --db DB --photos DIR_OR_FILES... [--n 20] [--cold 3]
        [--reference CHECKOUT DB]   # also another checkout's code (e.g. main) on its database
    python bench/query_speed.py --build OUT    # synth 1,020 photos, hold out 20, index 1,000

``--build`` makes the goal's setting: a synthetic collection of 40 places x 25 photos + 20
distractors (640x480), 20 photos held out as queries (one of each of 20 places), the rest
indexed with ``placemine index`` (hours on a loaded 2-core machine).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench.measure import result_path  # noqa: E402


def _placemine(*args: str, root: Path = ROOT) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.run([sys.executable, "-m", "placemine", *args], capture_output=True, text=True, env=env,
                          cwd=str(root))


def measure_cli(root: Path, db: Path, photos: list[Path], n_cold: int, timings: dict, label: str) -> dict:
    """Cold (one process per photo) and batch (one process) `placemine query` of ``root``'s code."""
    from bench.measure import timed

    cold = []
    # the per-photo figures inside one timed loop: its load averages are theirs
    with timed(timings, f"{label}cold"):
        for p in photos[:n_cold]:
            t0 = time.perf_counter()
            r = _placemine("query", str(p), "--db", str(db), "--json", root=root)
            cold.append(time.perf_counter() - t0)
            if r.returncode:
                sys.exit(r.stderr)
    print(f"{label}cold (one process per photo, {len(cold)} photos): " + ", ".join(f"{c:.2f}" for c in cold)
          + f" s; mean {sum(cold) / len(cold):.2f} s per photo")
    with timed(timings, f"{label}batch"):
        r = _placemine("query", *map(str, photos), "--db", str(db), "--json", root=root)
    wall = timings[f"{label}batch"]["seconds"]
    if r.returncode:
        sys.exit(r.stderr)
    answers = json.loads(r.stdout)
    answers = answers if isinstance(answers, list) else [answers]
    per = [a["seconds"]["total"] for a in answers]
    startup = wall - sum(per)
    rest = per[1:]
    print(f"{label}batch ({len(per)} photos, one process): {wall:.2f} s wall; start-up + index load "
          f"{startup:.2f} s; first photo {per[0]:.2f} s; after the first mean "
          f"{(sum(rest) / len(rest)) if rest else float('nan'):.3f} s, max {max(rest) if rest else float('nan'):.3f} s")
    steps = [k for k, v in answers[0]["seconds"].items() if k != "total" and not isinstance(v, bool)]
    later = answers[1:] or answers
    means = {k: sum(a["seconds"][k] for a in later) / len(later) for k in steps}
    print(f"{label}steps after the first (mean s): " + ", ".join(f"{k} {v:.3f}" for k, v in means.items()))
    placed = sum(a["place"] is not None for a in answers)
    posed = sum(a["pose"] is not None for a in answers)
    print(f"{label}answers: {placed}/{len(answers)} placed, {posed} posed")
    return {"cold_s": cold, "batch_wall_s": wall, "batch_startup_s": startup, "batch_per_photo_s": per,
            "after_first_mean_s": (sum(rest) / len(rest)) if rest else None, "steps_mean_s": means,
            "answers": [{"place": (a["place"] or {}).get("component_id"),
                         "verified": sorted(s["image_id"] for s in a["similar"] if s["verified"]),
                         "posed": a["pose"] is not None} for a in answers]}


def build(out: Path, workers: int) -> tuple[Path, list[Path]]:
    photos, queries, db = out / "photos", out / "queries", out / "pm.duckdb"
    if not photos.exists():
        r = _placemine("synth", str(photos), "--places", "40", "--per-place", "25", "--regions", "4",
                       "--distractors", "20", "--size", "640x480", "--seed", "0", "--workers", str(workers))
        if r.returncode:
            sys.exit(r.stderr)
        queries.mkdir(parents=True, exist_ok=True)
        gt = json.loads((photos / "ground_truth.json").read_text())
        by_place: dict[str, list[str]] = {}
        for p, v in sorted(gt["photos"].items()):
            if v["place"] is not None:
                by_place.setdefault(v["place"], []).append(p)
        for place in sorted(by_place)[:20]:
            p = by_place[place][len(by_place[place]) // 2]
            shutil.move(photos / p, queries / p.replace("/", "_"))
    r = _placemine("index", str(photos), "--db", str(db), "--workers", str(workers))
    if r.returncode:
        sys.exit(r.stderr)
    return db, sorted(queries.glob("*.jpg"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--db")
    ap.add_argument("--photos", nargs="*", default=[])
    ap.add_argument("--build", help="make the 1,000-photo setting in this folder first")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--n", type=int, default=20, help="photos in the batch")
    ap.add_argument("--cold", type=int, default=3, help="photos queried one process each")
    ap.add_argument("--out", default=str(result_path(__file__)))
    ap.add_argument("--reference", nargs=2, metavar=("CHECKOUT", "DB"),
                    help="also measure another checkout's code on its database (same photos, this run)")
    args = ap.parse_args()
    if args.build:
        db, photos = build(Path(args.build), args.workers)
    else:
        db = Path(args.db)
        photos = []
        for p in map(Path, args.photos):
            photos += sorted(p.rglob("*.jpg")) if p.is_dir() else [p]
    photos = photos[:args.n]
    from index.images import image_counts
    from index.store import Store

    with Store(db, read_only=True) as s:
        n_coll = image_counts(s)["images"]
    load0 = os.getloadavg()
    print(f"database {db}: {n_coll} photos; {len(photos)} query photos; load average {load0[0]:.2f}")

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from bench.measure import timed

    timings: dict = {}
    here = measure_cli(ROOT, db, photos, args.cold, timings, "")
    ref = None
    if args.reference:
        # the same photos through another checkout's code (e.g. main before a change) on its
        # own database, in this run: the before/after ratio divides figures of one run
        ref_root, ref_db = Path(args.reference[0]).resolve(), Path(args.reference[1])
        ref = measure_cli(ref_root, ref_db, photos, args.cold, timings, "reference: ")
        ref["root"], ref["db"] = str(ref_root), str(ref_db)
        cm = lambda d: sum(d["cold_s"]) / len(d["cold_s"])  # noqa: E731
        same = sum(a == b for a, b in zip(here["answers"], ref["answers"], strict=True))
        same_place = sum(a["place"] == b["place"] for a, b in zip(here["answers"], ref["answers"], strict=True))
        print(f"this code / reference, same run: cold {cm(here) / cm(ref):.3f}x, after the first "
              f"{here['after_first_mean_s'] / ref['after_first_mean_s']:.3f}x; same place for {same_place}/"
              f"{len(photos)} photos, same place + verified photos + posed for {same}")
    cold, wall, startup, per, means = (here["cold_s"], here["batch_wall_s"], here["batch_startup_s"],
                                       here["batch_per_photo_s"], here["steps_mean_s"])

    # where one query's time goes, in this process
    from placemine.query import QuerySession

    with Store(db, read_only=True) as s:
        with timed(timings, "session_load"):
            session = QuerySession(s)
        load_s = timings["session_load"]["seconds"]
        session.query(photos[0])  # fits the geolocation index
        pr = cProfile.Profile()
        pr.enable()
        session.query(photos[min(1, len(photos) - 1)])
        pr.disable()
    buf = io.StringIO()
    pstats.Stats(pr, stream=buf).sort_stats("tottime").print_stats(12)
    top = [ln for ln in buf.getvalue().splitlines() if ln.strip() and ln.strip()[0].isdigit()][:12]
    print(f"in-process session load {load_s:.2f} s ({session.timings}); profile of one query (tottime):")
    print("\n".join("  " + ln for ln in top))
    load1 = os.getloadavg()
    print(f"load average at start {load0[0]:.2f}, at end {load1[0]:.2f}")
    Path(args.out).write_text(json.dumps({
        "db": str(db), "collection_photos": n_coll, "query_photos": len(photos), "cold_s": cold,
        "batch_wall_s": wall, "batch_startup_s": startup, "batch_per_photo_s": per, "steps_mean_s": means,
        "session_load_s": load_s, "session_timings": session.timings, "profile_top": top,
        "answers": here["answers"], "reference": ref,
        "load_start": load0, "load_end": load1, "timings": timings}, indent=2))


if __name__ == "__main__":
    main()
