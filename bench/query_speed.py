"""`placemine query` speed: one photo per process, many photos in one process, where the time goes.

For each collection (a database and its photos), in one run:

- **one query**: ``placemine query PHOTO --db DB --json`` in a process of its own, ``--runs``
  times after one warm-up (whole-process wall time: interpreter start, imports, loading the
  index, extraction, retrieval, verification, pose, geolocation), and its CPU (user + system);
  medians. Goal (issue 33): <= 0.8 s on the 200-photo collection, <= 1.2 s at 5,000 photos;
- **batch**: ``placemine query P1 ... Pn`` (``--n`` photos, 20) in one process, ``--runs``
  times; median wall, and per photo after the first ``(batch - one query) / (n - 1)`` (goal
  <= 0.2 s), with the mean of the answers' own ``seconds.total`` after the first;
- **where a query's time goes**: a fresh process per run times one query's steps one after
  the other (no prefetch thread): interpreter start, imports, opening the database, loading
  the index (vocabulary, inverted file, graph), extraction (probe + SIFT), the answer
  (retrieval, verification, pose, geolocation); medians of wall and CPU seconds;
- **answers**: against the collection's ``ground_truth.json`` when there is one (a synthetic
  collection): places right (the place's photos are mostly of the photo's place; none for a
  distractor), photos posed, location error of the located ones.

With several collections it ends with the growth table (photos -> one query, batch per
photo). Every figure is printed with the load average at its start and end.

    python bench/query_speed.py --collection DB PHOTOS [--collection DB2 PHOTOS2 ...]
        [--n 20] [--runs 5] [--reference CHECKOUT]
    python bench/query_speed.py --db DB --photos DIR_OR_FILES...     # one collection
    python bench/query_speed.py --build OUT    # synth 1,020 photos, hold out 20, index 1,000
    python bench/query_speed.py --build-goal OUT [--collection DB PHOTOS ...]   # + the goal's 200

``--build-goal OUT`` makes (or reuses) the goal's collection, ``synth --places 4 --per-place 45
--regions 2 --distractors 20`` at 640x480 indexed by ``placemine index``, and measures it first.
Before a collection is measured its query-time arrays (``DB.query/``, :mod:`index.query_cache`)
are made current with this checkout's code and the time it took printed, so that no measured
run builds them (``placemine index`` leaves them current; a database indexed by older code
gets them here, written beside it).

The query photos are ``--n`` of the collection's photos at an even stride (a 640x480
collection photo is the goal's query; it is left out of its own answer). ``--reference
CHECKOUT`` measures another checkout's code (e.g. main before a change) on the same
databases and photos in the same run, its runs alternating with this checkout's (A B A B ...),
and counts the answers that differ.

Bytecode: the measured processes keep their compiled modules in a folder of their own per
checkout (``PYTHONPYCACHEPREFIX`` under the temporary directory, written by the warm-up run),
as an installed placemine has them; with ``PYTHONDONTWRITEBYTECODE`` set and no
``__pycache__`` beside the sources every run would compile the project's modules again. The
checkouts themselves are not written to.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench.measure import loadavg, result_path, run_started, write_report  # noqa: E402

_PYCACHE = Path(tempfile.gettempdir()) / "placemine-query-speed-pycache"


def _env(root: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(root),
           "PYTHONPYCACHEPREFIX": str(_PYCACHE / hashlib.sha1(str(root).encode()).hexdigest()[:12])}
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def _placemine(*args: str, root: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "placemine", *args], capture_output=True, text=True,
                          env=_env(root), cwd=str(root))


def _timed_run(cmd: list[str], root: Path) -> tuple[float, float, subprocess.CompletedProcess]:
    """Wall and CPU (user + system of the child) seconds of one process."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=_env(root), cwd=str(root))
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode:
        sys.exit(f"{' '.join(cmd[:4])} ... failed:\n{r.stderr[-3000:]}")
    return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime), r


def _median(xs: list[float]) -> float:
    return round(statistics.median(xs), 4)


# --- one query's steps, in a process of its own -------------------------------------------------


def split_one(db: str, photo: str, launched: float) -> dict:
    """Time one query's steps one after the other in this (fresh) process: wall and CPU."""
    steps: dict[str, dict] = {"start": {"wall_s": time.time() - launched, "cpu_s": time.process_time()}}
    marks = [(time.perf_counter(), time.process_time())]

    def mark(name: str) -> None:
        t, c = time.perf_counter(), time.process_time()
        steps[name] = {"wall_s": t - marks[-1][0], "cpu_s": c - marks[-1][1]}
        marks.append((t, c))

    from concurrent.futures import Future
    from pathlib import Path as P

    import placemine.cli  # noqa: F401 - what `placemine query` imports, in its order
    import placemine.commands.query  # noqa: F401
    from index.store import Store
    from placemine.query import QuerySession, _prepare

    # and what answering imports on the way (SIFT, search, verification, pose; faiss, which
    # a checkout imports while loading the index or only for the first search)
    for m in ("index.photofiles", "index.features", "index.search", "index.vocab", "sfm.verify", "sfm.localize",
              "faiss", "numpy.random"):
        __import__(m)

    mark("imports")
    store = Store(db, read_only=True)
    mark("open")
    session = QuerySession(store)
    mark("index_load")
    prepared = _prepare(P(photo), session.extract_cfg)
    mark("extract")
    fut: Future = Future()
    fut.set_result(prepared)
    session._prepared[photo] = fut  # the answer alone, from the features just extracted
    ans = session.query(photo)
    mark("answer")
    store.close()
    steps["answer_steps_s"] = {k: v for k, v in ans["seconds"].items() if not isinstance(v, bool)}
    return steps


# --- answers against the ground truth ----------------------------------------------------------


def _ground_truth(photos_dir: Path) -> tuple[Path, dict] | None:
    for d in (photos_dir, *list(photos_dir.parents)[:2]):
        f = d / "ground_truth.json"
        if f.is_file():
            return d, json.loads(f.read_text())["photos"]
    return None


def score_answers(answers: list[dict], photos_dir: Path) -> dict | None:
    """Places right, photos posed and location errors of a batch's answers (synthetic collections)."""
    from geoloc.geo import haversine_km

    found = _ground_truth(photos_dir)
    if found is None:
        return None
    base, gt = found
    # the answers name photos relative to the folder the collection was ingested from, which
    # may be below the ground truth's: look them up by their trailing path components
    by_tail: dict[str, str | None] = {}
    for key in gt:
        parts = key.split("/")
        for i in range(len(parts)):
            tail = "/".join(parts[i:])
            by_tail[tail] = key if tail not in by_tail else None
    right, posed, err_m, methods = 0, 0, [], {}
    for a in answers:
        truth = gt.get(os.path.relpath(a["photo"], base))
        if truth is None:
            continue
        place = a["place"]
        if truth["place"] is None:
            right += place is None
        elif place is not None and place.get("photos"):
            labels = [gt[by_tail[p]]["place"] if by_tail.get(p) else None for p in place["photos"]]
            right += labels.count(truth["place"]) > len(labels) / 2
        posed += a["pose"] is not None
        loc = a["location"]
        if loc is not None and truth.get("lat_deg") is not None:
            methods[loc["method"]] = methods.get(loc["method"], 0) + 1
            err_m.append(1000 * float(haversine_km(loc["lat_deg"], loc["lon_deg"], truth["lat_deg"],
                                                   truth["lon_deg"])))
    return {"photos": len(answers), "places_right": right, "posed": posed, "located": len(err_m),
            "location_methods": methods,
            "location_error_median_m": round(statistics.median(err_m), 3) if err_m else None,
            "location_error_max_m": round(max(err_m), 3) if err_m else None}


def _strip(a: dict) -> dict:
    return {k: v for k, v in a.items() if k != "seconds"}


# --- one collection -----------------------------------------------------------------------------


def pick_photos(spec: list[str], n: int) -> list[Path]:
    photos: list[Path] = []
    for p in map(Path, spec):
        photos += sorted(p.rglob("*.jpg")) if p.is_dir() else [p]
    step = max(1, len(photos) // n)
    return photos[::step][:n]


def measure(roots: list[Path], db: Path, photos: list[Path], photos_dir: Path | None, runs: int) -> list[dict]:
    """One query, the batch, the split and the answers of each checkout's code on one collection.

    With several checkouts (this one and a reference) each run goes through every checkout in
    turn (A B A B ...), so a machine whose load drifts slows both alike: their ratio compares
    figures taken side by side.
    """
    py = sys.executable
    labels = ["" if i == 0 else "reference: " for i in range(len(roots))]
    gt = _ground_truth(photos_dir) if photos_dir else None
    one = photos[0]
    if gt is not None:  # the first photo of a place (a distractor answers with less work)
        base, truth = gt
        one = next((p for p in photos if (truth.get(os.path.relpath(p, base)) or {}).get("place")), one)
    outs: list[dict] = [{"one_photo": str(one)} for _ in roots]

    cmd1 = [py, "-m", "placemine", "query", str(one), "--db", str(db), "--json"]
    la0 = loadavg()
    for root in roots:
        _timed_run(cmd1, root)  # warm-up: the page cache, the bytecode
    one_runs: list[list] = [[] for _ in roots]
    for _ in range(runs):
        for i, root in enumerate(roots):
            one_runs[i].append(_timed_run(cmd1, root)[:2])
    la1 = loadavg()
    for out, rs, label in zip(outs, one_runs, labels, strict=True):
        out["one_query"] = {"wall_s": [round(w, 4) for w, _ in rs], "cpu_s": [round(c, 4) for _, c in rs],
                            "wall_median_s": _median([w for w, _ in rs]),
                            "cpu_median_s": _median([c for _, c in rs]), "loadavg": [la0, la1]}
        o = out["one_query"]
        print(f"{label}one query ({one.name}, {runs} runs): wall median {o['wall_median_s']:.3f} s "
              f"(min {min(o['wall_s']):.3f}, max {max(o['wall_s']):.3f}), CPU median {o['cpu_median_s']:.3f} s; "
              f"load {la0[0]:.2f} -> {la1[0]:.2f}")

    cmdn = [py, "-m", "placemine", "query", *map(str, photos), "--db", str(db), "--json"]
    la0 = loadavg()
    batch_runs: list[list] = [[] for _ in roots]
    answers: list = [None for _ in roots]
    for _ in range(runs):
        for i, root in enumerate(roots):
            w, c, r = _timed_run(cmdn, root)
            batch_runs[i].append((w, c))
            answers[i] = json.loads(r.stdout)
    la1 = loadavg()
    n = len(photos)
    for i, (out, rs, label) in enumerate(zip(outs, batch_runs, labels, strict=True)):
        ans = answers[i] if isinstance(answers[i], list) else [answers[i]]
        wall = _median([w for w, _ in rs])
        after = (wall - out["one_query"]["wall_median_s"]) / (n - 1) if n > 1 else None
        own = [a["seconds"]["total"] for a in ans[1:]] or [ans[0]["seconds"]["total"]]
        out["batch"] = {"photos": n, "wall_s": [round(w, 4) for w, _ in rs],
                        "cpu_s": [round(c, 4) for _, c in rs], "wall_median_s": wall,
                        "cpu_median_s": _median([c for _, c in rs]),
                        "per_photo_after_first_s": round(after, 4) if after is not None else None,
                        "answer_total_after_first_mean_s": round(sum(own) / len(own), 4), "loadavg": [la0, la1]}
        b = out["batch"]
        print(f"{label}batch of {n} ({runs} runs): wall median {wall:.3f} s, CPU median {b['cpu_median_s']:.3f} s; "
              f"per photo after the first {after:.3f} s (batch - one query) / {n - 1}; the answers' own "
              f"seconds after the first: mean {b['answer_total_after_first_mean_s']:.3f} s; "
              f"load {la0[0]:.2f} -> {la1[0]:.2f}")
        out["answers"] = ans

    la0 = loadavg()
    splits: list[list] = [[] for _ in roots]
    for _ in range(runs):
        for i, root in enumerate(roots):
            r = subprocess.run([py, str(Path(__file__).resolve()), "--split", str(db), str(one), repr(time.time())],
                               capture_output=True, text=True, env=_env(root), cwd=str(root))
            if r.returncode:
                sys.exit(f"--split failed:\n{r.stderr[-3000:]}")
            splits[i].append(json.loads(r.stdout.strip().splitlines()[-1]))
    la1 = loadavg()
    for out, sps, label in zip(outs, splits, labels, strict=True):
        names = [k for k in sps[0] if k != "answer_steps_s"]
        out["split"] = {k: {"wall_median_s": _median([s[k]["wall_s"] for s in sps]),
                            "cpu_median_s": _median([s[k]["cpu_s"] for s in sps])} for k in names}
        out["split"]["answer_steps_median_s"] = {k: _median([s["answer_steps_s"][k] for s in sps])
                                                 for k in sps[0]["answer_steps_s"]}
        out["split"]["loadavg"] = [la0, la1]
        sp = out["split"]
        print(f"{label}one query's steps one after the other ({runs} fresh processes, medians; wall / CPU s): "
              + ", ".join(f"{k} {sp[k]['wall_median_s']:.3f} / {sp[k]['cpu_median_s']:.3f}" for k in names)
              + f"; total {sum(sp[k]['wall_median_s'] for k in names):.3f} / "
              f"{sum(sp[k]['cpu_median_s'] for k in names):.3f}; load {la0[0]:.2f} -> {la1[0]:.2f}")
        print(f"{label}  the answer's steps (s): "
              + ", ".join(f"{k} {v:.3f}" for k, v in sp["answer_steps_median_s"].items()))
        score = score_answers(out["answers"], photos_dir) if photos_dir else None
        out["score"] = score
        if score:
            print(f"{label}answers: {score['places_right']}/{score['photos']} places right, {score['posed']} posed, "
                  f"{score['located']} located ({score['location_methods']}), location error median "
                  f"{score['location_error_median_m']} m, max {score['location_error_max_m']} m")
    return outs


def build_goal(out: Path, workers: int) -> tuple[Path, Path]:
    """The goal's collection (issue 33): ``synth --places 4 --per-place 45 --regions 2
    --distractors 20`` at 640x480 in ``out/photos``, indexed into ``out/pm.duckdb`` (each step
    skipped when done)."""
    photos, db = out / "photos", out / "pm.duckdb"
    if not (photos / "ground_truth.json").is_file():
        r = _placemine("synth", str(photos), "--places", "4", "--per-place", "45", "--regions", "2",
                       "--distractors", "20", "--size", "640x480", "--seed", "0", "--workers", str(workers))
        if r.returncode:
            sys.exit(r.stderr)
    r = _placemine("index", str(photos / "images"), "--db", str(db), "--workers", str(workers))
    if r.returncode:
        sys.exit(r.stderr)
    return db, photos / "images"


def prepare_arrays(db: Path, root: Path) -> dict:
    """Make the query-time arrays beside ``db`` current with ``root``'s code (a checkout
    without them: nothing to do), timed, so that no measured run builds them."""
    code = ("import json, sys, time\nfrom index.store import Store\n"
            "try:\n    from index.query_cache import open_query_arrays, query_arrays\n"
            "except ImportError:\n    print(json.dumps(None)); sys.exit()\n"
            "with Store(sys.argv[1], read_only=True) as s:\n    fresh = open_query_arrays(s) is not None\n"
            "    t0 = time.perf_counter(); ok = query_arrays(s) is not None\n"
            "    print(json.dumps({'current_before': fresh, 'available': ok,"
            " 'seconds': round(time.perf_counter() - t0, 3)}))")
    r = subprocess.run([sys.executable, "-c", code, str(db)], capture_output=True, text=True, env=_env(root),
                       cwd=str(root))
    if r.returncode:
        sys.exit(f"query arrays of {db}:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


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
    if len(sys.argv) == 5 and sys.argv[1] == "--split":
        # the code measured is PYTHONPATH's checkout (this one, or the reference), not ours
        sys.path.remove(str(ROOT))  # our insert (the first one): PYTHONPATH's entry stays
        print(json.dumps(split_one(sys.argv[2], sys.argv[3], float(sys.argv[4]))))
        return
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--collection", nargs=2, action="append", default=[], metavar=("DB", "PHOTOS"),
                    help="a database and its photos (a folder); repeat for the growth table")
    ap.add_argument("--db")
    ap.add_argument("--photos", nargs="*", default=[])
    ap.add_argument("--build", help="make the 1,000-photo setting in this folder first")
    ap.add_argument("--build-goal", metavar="OUT",
                    help="make (or reuse) the goal's 200-photo collection in this folder and measure it first")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--n", type=int, default=20, help="photos in the batch")
    ap.add_argument("--runs", type=int, default=5, help="runs of each measurement (medians)")
    ap.add_argument("--out", default=str(result_path(__file__)))
    ap.add_argument("--reference", metavar="CHECKOUT",
                    help="also measure another checkout's code on the same databases and photos (this run)")
    args = ap.parse_args()
    collections: list[tuple[Path, list[Path], Path | None]] = []
    if args.build_goal:
        db, images = build_goal(Path(args.build_goal), args.workers)
        collections.append((db, pick_photos([str(images)], args.n), images))
    if args.build:
        db, photos = build(Path(args.build), args.workers)
        collections.append((db, photos[:args.n], None))
    if args.db:
        collections.append((Path(args.db), pick_photos(args.photos, args.n),
                            Path(args.photos[0]) if len(args.photos) == 1 and Path(args.photos[0]).is_dir() else None))
    for db, photos_dir in args.collection:
        collections.append((Path(db), pick_photos([photos_dir], args.n), Path(photos_dir)))
    if not collections:
        ap.error("give --collection DB PHOTOS, --db DB --photos ..., or --build OUT")
    roots = [ROOT] + ([Path(args.reference).resolve()] if args.reference else [])
    from index.images import image_counts
    from index.store import Store

    report = run_started()
    report.update({"runs": args.runs, "collections": []})
    print(f"load average at start {report['loadavg_start']}")
    for db, photos, photos_dir in collections:
        with Store(db, read_only=True) as s:
            n_coll = image_counts(s)["images"]
        print(f"\n== {db}: {n_coll} photos; {len(photos)} query photos from {photos_dir or 'the list given'}")
        arrays = prepare_arrays(db, ROOT)
        if arrays is not None:
            print(f"query arrays ({db}.query): " + ("current" if arrays["current_before"] else
                  f"built in {arrays['seconds']:.2f} s" if arrays["available"] else "none (the tables are read)"))
        got = measure(roots, db, photos, photos_dir, args.runs)
        row = {"db": str(db), "collection_photos": n_coll, "query_photos": [str(p) for p in photos],
               "query_arrays": arrays, "here": got[0]}
        if args.reference:
            h, f = got
            same = sum(_strip(a) == _strip(b) for a, b in zip(h["answers"], f["answers"], strict=True))
            print(f"this code / reference, same run, runs alternating: one query "
                  f"{h['one_query']['wall_median_s'] / f['one_query']['wall_median_s']:.3f}x wall, "
                  f"{h['one_query']['cpu_median_s'] / f['one_query']['cpu_median_s']:.3f}x CPU; batch "
                  f"{h['batch']['wall_median_s'] / f['batch']['wall_median_s']:.3f}x wall, "
                  f"{h['batch']['cpu_median_s'] / f['batch']['cpu_median_s']:.3f}x CPU; "
                  f"same answers (all but seconds) for {same}/{len(photos)} photos")
            row["reference"] = {"root": str(roots[1]), **f, "same_answers": same}
        report["collections"].append(row)
    print(f"\ngrowth (medians of {args.runs} runs; wall s):")
    print(f"  {'photos':>7}  {'one query':>9}  {'batch per photo after the first':>32}")
    for row in report["collections"]:
        h = row["here"]
        print(f"  {row['collection_photos']:>7}  {h['one_query']['wall_median_s']:>9.3f}  "
              f"{h['batch']['per_photo_after_first_s']:>32.3f}")
    # the first collection's figures under the keys bench/summary.py reads
    first = report["collections"][0]
    report.update({"collection_photos": first["collection_photos"],
                   "one_query_wall_median_s": first["here"]["one_query"]["wall_median_s"],
                   "batch_per_photo_after_first_s": first["here"]["batch"]["per_photo_after_first_s"]})
    print(f"load average at end {loadavg()}")
    for row in report["collections"]:  # the answers themselves stay out of the printed report
        for side in ("here", "reference"):
            if side in row:
                row[side]["answers"] = [{"photo": a["photo"], "place": (a["place"] or {}).get("component_id"),
                                         "posed": a["pose"] is not None,
                                         "verified": sorted(s["image_id"] for s in a["similar"] if s["verified"])}
                                        for a in row[side]["answers"]]
    write_report(report, args.out)


if __name__ == "__main__":
    main()
