"""CPU seconds per pair of `placemine match`'s task, this code against a git revision (issue 12).

``sfm.verify.match_group`` -- the executor's task, as the match stage runs it on a worker --
over ``--pairs`` candidate pairs of an existing database (read only), in groups of 16 pairs
sorted by first image as ``run_match`` makes them, one process per measurement, one thread,
``time.process_time`` (CPU, not wall). The runs alternate (before, now, before, now, ...) so a
change of load on the machine falls on both alike; each records its load averages. Prints and
writes the CPU seconds per pair of every run, the ratio before / now of their means, and the
verified pairs, inliers and putative matches, which must be the same for a change that only
makes matching cheaper.

    .venv/bin/python bench/match_group_ab.py --db index_500.duckdb --before 47b9ae6 \\
        [--pairs 320 --offset 0 --repeat 2 --json OUT]

``--offset`` skips that many pairs of the sorted candidate list (the first pairs of a synthetic
collection can all be pairs of distractors).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from measure import run_started, write_report  # noqa: E402

CHILD = r"""
import json, os, sys, time
import numpy as np
import faiss
faiss.omp_set_num_threads(1)
from index.store import Store
from sfm.inputs import read_candidate_pairs, read_features, read_image_table
from sfm.match import camera_specs
from sfm.verify import MatchConfig, match_group
db, n, off = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
st = Store(db, read_only=True)
cand = read_candidate_pairs(st)
pairs = np.stack([cand["image_id_a"], cand["image_id_b"]], 1).astype(np.int64)
pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))][off:off + n]
ids = sorted(set(pairs.ravel().tolist()))
feats = read_features(st, ids)
specs = camera_specs(read_image_table(st))
cfg = MatchConfig()
groups = [[tuple(p) for p in pairs[s:s + 16].tolist()] for s in range(0, len(pairs), 16)]
l0 = [round(x, 2) for x in os.getloadavg()]
t = time.process_time()
res = [match_group((g, feats, specs, cfg)) for g in groups]
dt = time.process_time() - t
rs = [r[2] for g in res for r in g if not isinstance(r[2], str)]
print(json.dumps({"pairs": len(pairs), "features_per_photo": round(float(np.mean([len(feats[i][0]) for i in ids])), 1),
                  "cpu_s_per_pair": round(dt / max(1, len(pairs)), 4), "verified": int(sum(r["verified"] for r in rs)),
                  "inliers_of_verified": int(sum(len(r["inliers"]) for r in rs if r["verified"])),
                  "putatives": int(sum(r["n_putative"] for r in rs)), "errors": len(pairs) - len(rs),
                  "loadavg_start": l0, "loadavg_end": [round(x, 2) for x in os.getloadavg()]}))
"""


def _measure(code_root: Path, db: str, pairs: int, offset: int) -> dict:
    env = {**os.environ, "PYTHONPATH": str(code_root), "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", CHILD, db, str(pairs), str(offset)], env=env, check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--db", required=True, help="a database with features and candidate_pairs (read only)")
    ap.add_argument("--before", required=True, help="git revision to compare against")
    ap.add_argument("--pairs", type=int, default=320)
    ap.add_argument("--offset", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    report = run_started()
    report.update({"db": args.db, "pairs": args.pairs, "offset": args.offset, "before": args.before,
                   "code": subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                                          capture_output=True, text=True).stdout.strip(),
                   "measure": "CPU seconds (time.process_time) of sfm.verify.match_group, one process, one thread"})
    runs: dict[str, list] = {"before": [], "now": []}
    with tempfile.TemporaryDirectory(prefix="match-ab-") as tmp:
        old = Path(tmp) / "before"
        old.mkdir()
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.before], check=True, capture_output=True)
        subprocess.run(["tar", "-x", "-C", str(old)], input=archive.stdout, check=True)
        for _ in range(args.repeat):
            for name, root in (("before", old), ("now", ROOT)):
                r = _measure(root, args.db, args.pairs, args.offset)
                runs[name].append(r)
                print(name, json.dumps(r), flush=True)
    mean = {k: sum(r["cpu_s_per_pair"] for r in v) / len(v) for k, v in runs.items()}
    report.update({"runs": runs, "cpu_s_per_pair_mean": {k: round(v, 4) for k, v in mean.items()},
                   "ratio cpu per pair before/now": round(mean["before"] / mean["now"], 3),
                   "same_results": all(a[k] == b[k] for a, b in zip(runs["before"], runs["now"], strict=True)
                                       for k in ("verified", "inliers_of_verified", "putatives")),
                   })
    write_report(report, args.json)


if __name__ == "__main__":
    main()
