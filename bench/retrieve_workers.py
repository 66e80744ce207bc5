"""`placemine retrieve`'s queries in the coordinator (``--workers 1``, every release before the
query workers) against 2 query worker processes, on two copies of one database, back to back.

The database must have its words assigned (any `placemine index` or `retrieve` database,
e.g. ``scale.py --keep``'s ``index_2000.duckdb``); ``candidate_queries`` is emptied in both
copies so every photo is queried again, and the match graph selected again. Prints each run's
wall seconds, peak summed PSS of the CLI's process tree and load averages, the ratio of the
two walls, and whether both copies hold the same ``candidate_lists`` and ``candidate_pairs``.

    .venv/bin/python bench/retrieve_workers.py --db DB [--work DIR] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from measure import ratio, run_finished, run_started, write_report  # noqa: E402
from scale import MemorySampler  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    import duckdb

    ap = argparse.ArgumentParser()
    ap.add_argument("--db", required=True, help="a database with its words assigned")
    ap.add_argument("--work", default=None, help="folder for the two copies (default: a temporary one)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    work = Path(args.work or tempfile.mkdtemp(prefix="placemine-retrieve-ab-"))
    work.mkdir(parents=True, exist_ok=True)
    report = {**run_started(), "db": args.db, "runs": {}}
    copies = {}
    for name in ("coordinator", "workers_2"):
        copies[name] = work / f"{name}.duckdb"
        shutil.copy(args.db, copies[name])
        con = duckdb.connect(str(copies[name]))
        con.execute("DELETE FROM candidate_queries")
        con.close()
    for name, workers in (("coordinator", 1), ("workers_2", 2)):
        l0, t0 = os.getloadavg(), time.time()
        proc = subprocess.Popen([sys.executable, "-m", "placemine", "retrieve", "--db", str(copies[name]),
                                 "--workers", str(workers), "--json"], cwd=ROOT, stdout=subprocess.PIPE)
        sampler = MemorySampler(proc.pid, 0.5)
        sampler.start()
        out, _ = proc.communicate()
        sampler.stop()
        if proc.returncode:
            raise SystemExit(f"placemine retrieve failed (exit {proc.returncode})")
        counts = json.loads(out)
        report["runs"][name] = {"workers": workers, "wall_s": round(time.time() - t0, 2),
                                "peak_pss_gb": round(max((s[1] for s in sampler.samples), default=0) / 1e9, 3),
                                "loadavg": [list(l0), list(os.getloadavg())], "counts": counts}
        r = report["runs"][name]
        print(f"{name:12s} {r['wall_s']:8.2f} s wall, peak {r['peak_pss_gb']} GB, {counts['queries']} queries, "
              f"{counts['pairs']} pairs, load {r['loadavg'][0][0]:.2f} -> {r['loadavg'][1][0]:.2f}", flush=True)
    tables = {}
    for name, path in copies.items():
        con = duckdb.connect(str(path), read_only=True)
        tables[name] = {t: con.execute(f"SELECT * FROM {t} ORDER BY ALL").fetchall()
                        for t in ("candidate_lists", "candidate_pairs")}
        con.close()
    report["same_tables"] = {t: tables["coordinator"][t] == tables["workers_2"][t] for t in tables["coordinator"]}
    report["rows"] = {t: len(v) for t, v in tables["coordinator"].items()}
    report["wall_ratio_workers_2_over_coordinator"] = ratio(report["runs"]["workers_2"]["wall_s"],
                                                            report["runs"]["coordinator"]["wall_s"])
    print(f"wall, 2 query workers / coordinator: {report['wall_ratio_workers_2_over_coordinator']}x; "
          f"same tables: {report['same_tables']} ({report['rows']})")
    if not args.work:
        shutil.rmtree(work, ignore_errors=True)
    write_report(run_finished(report), args.json)


if __name__ == "__main__":
    main()
