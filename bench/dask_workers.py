"""`placemine index` through Dask: 1 vs 2 LocalCluster workers against the local process pool.

One synthetic collection, indexed three times from scratch in this run (back to back, same
photos, same settings): with the process pool (``--workers 2``), and through a
``dask.distributed.LocalCluster`` on 127.0.0.1 of 1 and of 2 worker processes (one thread
each). Prints each run's wall time per stage (with the load average at its start and end), the
speed-up of 2 Dask workers over 1, and each Dask run against the process pool; checks that the
three databases hold the same rows (counts per table).

    .venv/bin/python bench/dask_workers.py [--places 3 --per-place 12 --json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from measure import ratio, result_path, run_finished, run_started, timed  # noqa: E402

# the stages whose tasks run on the executor (vocab and retrieve run on the coordinator)
TASK_STAGES = ("ingest", "extract", "match", "reconstruct", "describe")


def index_once(photos: Path, db: Path, workers: int | None, dask_address: str | None) -> dict:
    from index.store import Store
    from placemine.pipeline import run_pipeline

    with Store(db) as store:
        report = run_pipeline(store, str(photos), workers=workers, dask_address=dask_address)
        counts = {t: store.count(t) for t in ("images", "features", "candidate_pairs", "matches", "tracks",
                                              "image_poses", "points3d", "scene_descriptors")}
    seconds = {k: v.get("seconds") for k, v in report.items()}
    return {"stage_seconds": seconds, "rows": counts}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--places", type=int, default=3)
    ap.add_argument("--per-place", type=int, default=12)
    ap.add_argument("--size", type=int, nargs=2, default=[640, 480])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=str(result_path(__file__)))
    args = ap.parse_args()
    import distributed

    from placemine.synth import SynthConfig, generate

    report = run_started()
    report["photos"] = {"places": args.places, "per_place": args.per_place, "size": args.size}
    runs: dict = {}
    with tempfile.TemporaryDirectory(prefix="dask-bench-") as tmp:
        photos = Path(tmp) / "photos"
        generate(photos, SynthConfig(places=args.places, per_place=args.per_place, regions=1,
                                     distractors=max(1, args.places), width=args.size[0], height=args.size[1],
                                     seed=args.seed))
        with timed(runs, "process_pool_2") as rec:
            rec.update(index_once(photos, Path(tmp) / "pool.duckdb", 2, None))
        for n in (1, 2):
            with distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                          dashboard_address=None) as cluster:
                with timed(runs, f"dask_{n}_workers") as rec:
                    rec.update(index_once(photos, Path(tmp) / f"dask{n}.duckdb", None, cluster.scheduler_address))
    report["runs"] = runs

    def task_seconds(name):
        return round(sum(runs[name]["stage_seconds"].get(s) or 0 for s in TASK_STAGES), 2)

    report["task_stage_seconds"] = {k: task_seconds(k) for k in runs}
    report["speedup_dask_2_over_1_workers"] = ratio(runs["dask_1_workers"]["seconds"],
                                                    runs["dask_2_workers"]["seconds"])
    report["dask_2_workers_over_process_pool_wall"] = ratio(runs["dask_2_workers"]["seconds"],
                                                            runs["process_pool_2"]["seconds"])
    report["dask_1_worker_over_process_pool_wall"] = ratio(runs["dask_1_workers"]["seconds"],
                                                           runs["process_pool_2"]["seconds"])
    report["same_rows"] = len({json.dumps(r["rows"], sort_keys=True) for r in runs.values()}) == 1
    run_finished(report)
    for name, r in runs.items():
        print(f"{name:16} {r['seconds']:8.1f} s  (task stages {report['task_stage_seconds'][name]:.1f} s; "
              f"load {r['loadavg_start'][0]} -> {r['loadavg_end'][0]})  "
              + ", ".join(f"{k} {v}" for k, v in r["stage_seconds"].items()))
    print(f"Dask 2 workers vs 1: {report['speedup_dask_2_over_1_workers']}x faster; "
          f"Dask 2 workers / process pool: {report['dask_2_workers_over_process_pool_wall']}x the wall time; "
          f"Dask 1 worker / process pool: {report['dask_1_worker_over_process_pool_wall']}x; "
          f"same rows in every table: {report['same_rows']}")
    Path(args.json).write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
