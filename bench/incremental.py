"""Incremental reruns of `placemine index`: an unchanged rerun, and a rerun after adding photos,
against indexing everything from scratch (issue 12, "Incremental, stable reruns").

A synthetic collection (`placemine synth`) of ``N * (1 + added)`` photos is generated; a random
``added`` share of them (seeded, across places and distractors) is held back. Then, each
timing with the load average at its start and end (:func:`bench.measure.timed`):

1. ``scratch_base``: index the ``N`` photos into a new database;
2. ``unchanged``: index the same folder again;
3. ``added``: put the held-back photos into the folder and index again;
4. ``scratch_all``: index all photos into another new database.

It prints every stage's seconds of each run, the places (sets of photos of each model) of run
3 and run 4 and whether they agree, which photos are in two models (none should be), whether
the places that got no new photo kept their reconstruction ids from run 1, and the ratios
``added / scratch_all`` (goal <= 0.10 at 5 % more photos) and ``unchanged / scratch_base``.

Usage::

    python bench/incremental.py --photos 240 [--added 0.05] [--size 320x240] [--keep DIR]
    python bench/incremental.py --photos 1000          # the issue's size (hours on 2 cores)
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.measure import close_report, loadavg, run_started, timed  # noqa: E402


def make_collection(out: Path, n_photos: int, added: float, per_place: int = 20, size: str = "320x240",
                    seed: int = 0, workers: int | None = None) -> tuple[Path, Path, int]:
    """Generate ``n_photos * (1 + added)`` photos under ``out/photos`` and move a random
    ``added`` share (of the base size) to ``out/held``. Returns (photos, held, n_held)."""
    from placemine.synth.generate import SynthConfig, generate

    total = int(round(n_photos * (1 + added)))
    n_distract = max(1, total // 6)
    places = max(1, (total - n_distract) // per_place)
    n_distract = total - places * per_place
    w, h = (int(v) for v in size.split("x"))
    gen = out / "gen"
    generate(gen, SynthConfig(places=places, per_place=per_place, distractors=n_distract, width=w, height=h,
                              seed=seed), workers=workers)
    photos, held = out / "photos", out / "held"
    shutil.move(str(gen / "images"), str(photos))
    files = sorted(p.relative_to(photos) for p in photos.rglob("*.jpg"))
    rng = np.random.default_rng(seed)
    n_held = total - n_photos
    for rel in (files[i] for i in sorted(rng.choice(len(files), n_held, replace=False))):
        (held / rel.parent).mkdir(parents=True, exist_ok=True)
        shutil.move(str(photos / rel), str(held / rel))
    return photos, held, n_held


def add_held(photos: Path, held: Path) -> None:
    for p in sorted(held.rglob("*.jpg")):
        dst = photos / p.relative_to(held)
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(p), str(dst))


def index(db: Path, photos: Path, workers: int | None, configs: dict | None = None) -> dict:
    """`placemine index PHOTOS` in this process; stage name -> counts (with ``seconds``)."""
    from index.store import Store
    from placemine.pipeline import run_pipeline

    with Store(db) as store:
        return run_pipeline(store, str(photos), workers=workers, configs=configs)


def places(db: Path) -> dict:
    """The models of a database: ``{reconstruction_id: sorted photo paths}`` and per photo its
    models (to find photos in two)."""
    import duckdb

    con = duckdb.connect(str(db), read_only=True)
    try:
        rows = con.execute("SELECT p.reconstruction_id, i.path FROM image_poses p JOIN images i USING (image_id) "
                           "ORDER BY 1, 2").fetchall()
        comps = con.execute("SELECT c.component_id, i.path FROM image_components c JOIN components k "
                            "USING (component_id) JOIN images i USING (image_id) WHERE k.is_place "
                            "ORDER BY 1, 2").fetchall()
    finally:
        con.close()
    models: dict[int, list[str]] = {}
    for rid, path in rows:
        models.setdefault(int(rid), []).append(path)
    comp: dict[int, list[str]] = {}
    for cid, path in comps:
        comp.setdefault(int(cid), []).append(path)
    return {"models": models, "components": comp}


def compare(a: dict, b: dict) -> dict:
    """Whether two databases found the same places (models as sets of photos)."""
    sa = {frozenset(v) for v in a["models"].values()}
    sb = {frozenset(v) for v in b["models"].values()}
    ca = {frozenset(v) for v in a["components"].values()}
    cb = {frozenset(v) for v in b["components"].values()}

    def twice(p: dict) -> list[str]:
        seen: dict[str, int] = {}
        for v in p["models"].values():
            for x in v:
                seen[x] = seen.get(x, 0) + 1
        return sorted(k for k, n in seen.items() if n > 1)

    return {"models_a": len(sa), "models_b": len(sb), "same_models": sa == sb,
            "models_only_a": len(sa - sb), "models_only_b": len(sb - sa),
            "places_a": len(ca), "places_b": len(cb), "same_places": ca == cb,
            "photos_in_two_models_a": twice(a), "photos_in_two_models_b": twice(b)}


def stage_seconds(report: dict) -> dict:
    return {k: v.get("seconds") for k, v in report.items() if isinstance(v, dict)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--photos", type=int, default=240, help="photos indexed first (the issue's goal: 1000)")
    ap.add_argument("--added", type=float, default=0.05, help="share of photos added before the rerun")
    ap.add_argument("--per-place", type=int, default=20)
    ap.add_argument("--size", default="320x240")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--keep", help="work in this folder and keep it (default: a temporary one)")
    ap.add_argument("--out", help="write the JSON report here too")
    args = ap.parse_args(argv)

    report = run_started()
    report["settings"] = vars(args)
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="pm-incr-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        with timed(report, "synth"):
            photos, held, n_held = make_collection(work, args.photos, args.added, args.per_place, args.size,
                                                   args.seed, args.workers)
        report["photos_base"] = args.photos
        report["photos_added"] = n_held
        db, db_all = work / "incr.duckdb", work / "scratch.duckdb"
        runs: dict = {}
        with timed(runs, "scratch_base") as rec:
            rec["stages"] = stage_seconds(index(db, photos, args.workers))
        first = places(db)
        with timed(runs, "unchanged") as rec:
            rec["stages"] = stage_seconds(index(db, photos, args.workers))
        add_held(photos, held)
        with timed(runs, "added") as rec:
            rep = index(db, photos, args.workers)
            rec["stages"] = stage_seconds(rep)
            rec["pairs_matched"] = rep.get("match", {}).get("pairs")
            rec["vocab"] = {k: rep.get("vocab", {}).get(k) for k in ("reused", "drift", "growth", "retrain_reason")}
            rec["components_changed"] = rep.get("reconstruct", {}).get("components_changed")
            rec["places_continued"] = rep.get("reconstruct", {}).get("extended")
            rec["places_mapped"] = rep.get("reconstruct", {}).get("models")
        with timed(runs, "scratch_all") as rec:
            rep_all = index(db_all, photos, args.workers)
            rec["stages"] = stage_seconds(rep_all)
            rec["pairs_matched"] = rep_all.get("match", {}).get("pairs")
        report["runs"] = runs
        inc, scr = places(db), places(db_all)
        report["agreement"] = compare(inc, scr)
        # models whose photos got no new photo: same reconstruction id as after the first run
        kept = {frozenset(v): rid for rid, v in first["models"].items()}
        now = {frozenset(v): rid for rid, v in inc["models"].items()}
        same = [s for s in kept if s in now]
        report["untouched_models"] = {"count": len(same),
                                      "kept_reconstruction_id": sum(kept[s] == now[s] for s in same)}
        t = {k: runs[k]["seconds"] for k in runs}
        report["ratios"] = {"added_over_scratch_all": round(t["added"] / t["scratch_all"], 4),
                            "unchanged_over_scratch_base": round(t["unchanged"] / t["scratch_base"], 4),
                            "pairs_matched_added_over_scratch_all":
                                round((runs["added"]["pairs_matched"] or 0) / max(1, runs["scratch_all"]["pairs_matched"] or 0), 4)}
        report["goal_added_le_0.10"] = report["ratios"]["added_over_scratch_all"] <= 0.10
    finally:
        close_report(report, args.out, work, bool(args.keep))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "2")
    t0 = time.time()
    rc = main()
    print(f"# {time.time() - t0:.0f} s, load {loadavg()}", file=sys.stderr)
    sys.exit(rc)
