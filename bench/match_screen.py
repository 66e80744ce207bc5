"""One verification setting, value against value: cost per pair and what verifies (issue 12).

Written for the F/H screen's trial cap (``--setting screen_trials_multiplier``, the default:
COLMAP's safety factor 3 against smaller ones; a pair that fails verification runs the
screen's RANSAC to its cap, and half the candidate pairs of a synthetic collection fail), and
used for RANSAC's floor of trials (``--setting min_trials``). Any numeric ``MatchConfig`` field
works. Per value, in one run, the first value the base:

- **real** (tuning photos): the 200 real candidate pairs of ``sfm_match_speed.py`` (60 photos
  of ``../shared/data``, 1600 px), matched and verified in this process, one thread, CPU
  seconds per pair (``time.process_time``), verified pairs, their inliers, and for every pair
  verified under one value only whether its photos come from one folder (one place);
- **validation** (reporting only, ``--validation``): the same on photos of
  ``../shared/data/validation``: the first 12 photos of each of its sets (by path), every pair
  within a set and 60 pairs across sets (seed 0); both skipped when ``../shared`` is absent;
- **synthetic** (``--db`` a ``scale.py`` database, ``--truth`` its ``ground_truth.json``):
  ``placemine match --redo --workers 2`` on a copy per value, back to back, its wall time,
  and the verified pairs against the ground truth: same-place (of the candidate same-place
  pairs), across two places, with a distractor.

    .venv/bin/python bench/match_screen.py [--setting min_trials --values 100,25] [--validation]
        [--db index_500.duckdb --truth synth_500_640x480_s0/ground_truth.json] [--json OUT]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # the real part: one thread, CPU per pair
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.measure import loadavg, ratio, run_finished, run_started, write_report  # noqa: E402

VALIDATION_PER_SET = 12
VALIDATION_CROSS_PAIRS = 60


def _cfg(setting: str, value: float):
    from dataclasses import fields

    from sfm.verify import MatchConfig

    kind = {f.name: f.type for f in fields(MatchConfig)}[setting]
    return MatchConfig(**{setting: int(value) if kind in (int, "int") else float(value)})


def _pairs_real() -> tuple[list[str], Path, list[tuple[int, int]]]:
    from bench import sfm_match_speed as sms

    return sms.PHOTOS, sms.DATA, [(int(i), int(j)) for i, j in (t.split("-") for t in sms.PAIRS.split())]


def _pairs_validation() -> tuple[list[str], Path, list[tuple[int, int]]]:
    import csv

    import numpy as np

    from bench import sfm_match_speed as sms

    root = sms.DATA / "validation"
    by_set: dict[str, list[str]] = {}
    with open(root / "INDEX.csv", newline="") as f:
        for row in csv.DictReader(f):
            by_set.setdefault(row["dataset"], []).append(row["relpath"])
    photos, sets = [], []
    for name in sorted(by_set):
        chosen = sorted(by_set[name])[:VALIDATION_PER_SET]
        photos += chosen
        sets += [name] * len(chosen)
    within = [(i, j) for i in range(len(photos)) for j in range(i + 1, len(photos)) if sets[i] == sets[j]]
    across = [(i, j) for i in range(len(photos)) for j in range(i + 1, len(photos)) if sets[i] != sets[j]]
    pick = np.random.default_rng(0).choice(len(across), min(VALIDATION_CROSS_PAIRS, len(across)), replace=False)
    return photos, root, within + [across[k] for k in sorted(pick)]


def _photo_pairs(setting: str, values: list[float], photos: list[str], root: Path,
                 index_pairs: list[tuple[int, int]]) -> dict:
    import faiss

    from bench import sfm_match_speed as sms

    faiss.omp_set_num_threads(1)
    with tempfile.TemporaryDirectory(prefix="match-screen-") as tmp:
        feats, specs, id_of = sms._features(Path(tmp) / "pm.duckdb", photos, root)
    folder = {id_of[p]: p.split("/images/")[0] for p in photos}
    pairs = sorted((min(p), max(p)) for p in ((id_of[photos[i]], id_of[photos[j]]) for i, j in index_pairs))
    rows, outs = {}, {}
    for m in values:
        l0 = loadavg()
        rep, out = sms._run(f"{setting}={m:g}", pairs, feats, specs, _cfg(setting, m), cache=True)
        rep.update(loadavg_start=l0, loadavg_end=loadavg())
        rows[f"{m:g}"], outs[m] = rep, out
    base = values[0]
    v0 = {p for p in pairs if outs[base][p]["verified"]}
    for m in values[1:]:
        v = {p for p in pairs if outs[m][p]["verified"]}
        both = sorted(v & v0)
        rows[f"{m:g}"].update(
            verified_only_at_base=[[*p, folder[p[0]] == folder[p[1]]] for p in sorted(v0 - v)],
            verified_only_here=[[*p, folder[p[0]] == folder[p[1]]] for p in sorted(v - v0)],
            inliers_of_both_verified=sum(outs[m][p]["n_inliers"] for p in both),
            inliers_of_both_verified_at_base=sum(outs[base][p]["n_inliers"] for p in both),
            cpu_ratio_to_base=ratio(rows[f"{m:g}"]["cpu_s_per_pair"], rows[f"{base:g}"]["cpu_s_per_pair"]))
    return {"photos": len(photos), "pairs": len(pairs),
            "same_folder_pairs": sum(folder[a] == folder[b] for a, b in pairs), "runs": rows}


def _synthetic(db: Path, truth: Path, setting: str, multipliers: list[float], work: Path) -> dict:
    import duckdb

    photos = json.loads(truth.read_text())["photos"]
    rows = {}
    for m in multipliers:
        copy = work / f"screen_{m:g}.duckdb"
        shutil.copy(db, copy)
        l0, t = loadavg(), time.perf_counter()
        r = subprocess.run([str(ROOT / ".venv" / "bin" / "placemine"), "match", "--redo", "--workers", "2",
                            "--db", str(copy), "--" + setting.replace("_", "-"), f"{m:g}", "--json"],
                           capture_output=True, text=True, check=True)
        wall = time.perf_counter() - t
        counts = json.loads(r.stdout)
        con = duckdb.connect(str(copy), read_only=True)
        path = dict(con.execute("SELECT image_id, path FROM images").fetchall())
        got = con.execute("SELECT image_id_a, image_id_b, verified FROM matches").fetchall()
        con.close()
        copy.unlink()

        def place(i, path=path):
            return (photos.get("images/" + path[i]) or {}).get("place")

        tally = {"same_place": 0, "candidate_same_place": 0, "cross_place": 0, "with_distractor": 0}
        for a, b, ok in got:
            pa, pb = place(a), place(b)
            same = pa is not None and pa == pb
            tally["candidate_same_place"] += same
            if ok:
                tally["same_place" if same else "with_distractor" if pa is None or pb is None else "cross_place"] += 1
        rows[f"{m:g}"] = {"wall_s": round(wall, 1), "stage_s": counts["seconds"], "pairs": counts["pairs"],
                          "verified": counts["verified"], **tally, "loadavg_start": l0, "loadavg_end": loadavg()}
        print(f"synthetic {setting}={m:g} {rows[f'{m:g}']}", flush=True)
    base = f"{multipliers[0]:g}"
    for m in multipliers[1:]:
        rows[f"{m:g}"]["wall_ratio_to_base"] = ratio(rows[f"{m:g}"]["wall_s"], rows[base]["wall_s"])
    return {"db": str(db), "runs": rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--setting", default="screen_trials_multiplier", help="a numeric MatchConfig field")
    ap.add_argument("--values", "--multipliers", dest="values", default="3,1",
                    help="comma-separated; the first is the base")
    ap.add_argument("--validation", action="store_true", help="also report on ../shared/data/validation")
    ap.add_argument("--db", help="a scale.py database (synthetic part)")
    ap.add_argument("--truth", help="its collection's ground_truth.json")
    ap.add_argument("--json", help="write the report here too")
    args = ap.parse_args(argv)
    mults = [float(x) for x in args.values.split(",")]
    report = {**run_started(), "setting": args.setting, "values": mults, "base": mults[0]}
    if (ROOT.parent / "shared" / "data").is_dir():
        report["real"] = _photo_pairs(args.setting, mults, *_pairs_real())
        if args.validation:
            report["validation"] = _photo_pairs(args.setting, mults, *_pairs_validation())
    else:
        print("real part skipped: ../shared/data is absent", flush=True)
    if args.db:
        if not args.truth:
            ap.error("--db needs --truth")
        with tempfile.TemporaryDirectory(prefix="match-screen-", dir=Path(args.db).parent) as work:
            report["synthetic"] = _synthetic(Path(args.db), Path(args.truth), args.setting, mults, Path(work))
    print(write_report(run_finished(report), args.json))
    return 0


if __name__ == "__main__":
    sys.exit(main())
