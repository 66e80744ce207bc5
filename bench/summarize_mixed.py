"""Summarize the real mixed collection (the 226 photos of ../shared/data/INDEX.csv).

Works on a copy of the database ``bench/sfm_mixed.py --keep`` built (default
``/work/cache/mixed/pm.duckdb``, never written), runs ``placemine summarize`` on it and prints:
summarize's time (wall and CPU, load averages) beside that build's ``placemine index`` time
(from its ``report.json``: another run, so labelled "cached, other run" and never divided into;
summarize's share of the index time in one run is ``summarize_synth.py``'s); for every place label of >= 5 photos how many
summary entries hold it (the goal: exactly one each) and whether any entry mixes labels; each
entry's photos, canonical views with their cluster sizes, days, cameras and location; and
writes the HTML page (``--html``) to look at.

    .venv/bin/python bench/summarize_mixed.py [--db /work/cache/mixed/pm.duckdb --html out.html --json out.json]
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

# ../shared/data beside the checkout (a worktree under /work/wt/NAME has it two levels up)
sys.path.insert(0, str(Path(__file__).resolve().parent))
from features_common import NOT_PLACES  # noqa: E402
from measure import CACHED_LABEL, run_finished, run_started, timed  # noqa: E402

DATA = next((p / "shared" / "data" for p in Path(__file__).resolve().parents[1:4]
             if (p / "shared" / "data" / "INDEX.csv").is_file()), Path(__file__).resolve().parents[2] / "shared" / "data")


def _index_seconds(report: dict) -> float | None:
    """The placemine index wall time recorded by sfm_mixed.py (its layout varies by version)."""
    for path in (("placemine", "seconds", "total"), ("placemine", "wall_s"), ("placemine", "seconds"),
                 ("seconds", "total"), ("wall_s",)):
        v = report
        for k in path:
            v = v.get(k) if isinstance(v, dict) else None
        if isinstance(v, int | float):
            return float(v)
    return None


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--db", default="/work/cache/mixed/pm.duckdb")
    ap.add_argument("--report", default=None, help="report.json of the build (default: beside --db)")
    ap.add_argument("--html", default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    from index.store import Store
    from placemine.summary_page import render_summary_page
    from summarize.readers import read_geo_clusters, read_place_summaries
    from summarize.stage import run_summarize

    src = Path(args.db)
    if not src.exists():
        print(f"no database at {src}: build one with bench/sfm_mixed.py --keep DIR --json DIR/report.json")
        return 0
    report_path = Path(args.report) if args.report else src.parent / "report.json"
    report = json.loads(report_path.read_text()) if report_path.exists() else {}
    label_of = {r["relpath"]: r["place_label"] for r in csv.DictReader(open(DATA / "INDEX.csv"))}
    with tempfile.TemporaryDirectory(prefix="summ-mixed-") as tmp:
        db = Path(tmp) / "pm.duckdb"
        shutil.copy(src, db)
        if Path(str(src) + ".wal").exists():
            shutil.copy(str(src) + ".wal", str(db) + ".wal")
        with Store(db) as store:
            started = time.strftime("%Y-%m-%d %H:%M:%S")
            timings: dict = {}
            with timed(timings, "summarize"):
                c = time.process_time()
                s = run_summarize(store)
                cpu = time.process_time() - c
            with timed(timings, "rerun"):
                again = run_summarize(store)
            wall, rerun = timings["summarize"]["seconds"], timings["rerun"]["seconds"]
            load0, load1 = timings["summarize"]["loadavg_start"], timings["summarize"]["loadavg_end"]
            places = read_place_summaries(store)
            geo = read_geo_clusters(store)
            members = {}
            for c_id, path in store.con.execute(
                    "SELECT v.component_id, i.path FROM view_clusters v JOIN images i USING (image_id)").fetchall():
                members.setdefault(c_id, []).append(path)
            n_photos = store.count("images")
            if args.html:
                Path(args.html).write_text(render_summary_page(places, geo, "mixed collection (226 photos)"))
    counts = Counter(label_of.get(p) for p in label_of)
    big = sorted(lab for lab, n in counts.items() if n >= 5 and lab not in NOT_PLACES)
    entries = {lab: [] for lab in big}
    mixing = []
    print(f"{len(places)} place summaries of {n_photos} photos; summarize {wall:.2f} s wall, {cpu:.2f} s CPU "
          f"(load {load0[0]:.1f} -> {load1[0]:.1f}); rerun {rerun:.2f} s ({again['places_done']} places redone, load "
          f"{timings['rerun']['loadavg_start'][0]:.1f} -> {timings['rerun']['loadavg_end'][0]:.1f})")
    for p in places:
        labs = Counter(label_of.get(x, "?") for x in members.get(p["component_id"], []))
        real = {k: v for k, v in labs.items() if k not in NOT_PLACES}
        if len(real) > 1:
            mixing.append(p["component_id"])
        major = labs.most_common(1)[0][0]
        if major in entries:
            entries[major].append(p["component_id"])
        loc = "no location" if p["lat_deg"] is None else f"{p['lat_deg']:.4f},{p['lon_deg']:.4f} ({p['location_source']})"
        print(f"#{p['rank']:<3} comp {p['component_id']:<3} {p['n_photos']:3d} photos {dict(labs)} "
              f"days {p['n_days']} cameras {p['n_cameras']} sessions {p['n_sessions']} {loc} "
              f"views {[v['cluster_size'] for v in p['canonical_views']]}")
    one_each = {lab: len(v) for lab, v in entries.items()}
    print(f"places of >= 5 photos: {len(big)}; summary entries per place {one_each}; "
          f"entries mixing places: {len(mixing)} {mixing}")
    idx = _index_seconds(report)
    if idx:
        # another run's time (the build of the kept database): shown, never divided into; the
        # same-run share of summarize in placemine index is summarize_synth.py's
        print(f"placemine index on these photos took {idx:.1f} s ({CACHED_LABEL}: {report_path}); "
              f"summarize {wall:.2f} s in this run (no share: not the same run)")
    else:
        print(f"no index time found in {report_path}")
    gc = Counter(g["scale"] for g in geo)
    print(f"GPS clusters: {dict(gc)}")
    if args.json:
        rep = run_started()
        rep["started"] = started
        rep["loadavg_start"] = load0
        Path(args.json).write_text(json.dumps(run_finished(rep) | {
            "summarize_seconds": wall, "summarize_cpu_seconds": cpu, "load_start": load0, "load_end": load1,
            "rerun_seconds": rerun, "index_seconds": idx, "index_report": str(report_path),
            "index_label": CACHED_LABEL, "entries_per_place": one_each, "mixing": mixing,
            "places": [{k: v for k, v in p.items() if k != "canonical_views"} |
                       {"views": [v["cluster_size"] for v in p["canonical_views"]]} for p in places],
            "run": s, "timings": timings}, indent=1, default=str))


if __name__ == "__main__":
    sys.exit(main())
