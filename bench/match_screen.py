"""The F/H screen's trial cap: COLMAP's safety factor 3 against smaller ones (issue 12).

A pair that fails verification runs the screen's RANSAC to its trial cap
(``sfm.verify.ransac_trial_cap`` with ``MatchConfig.screen_trials_multiplier``), and half the
candidate pairs of a synthetic collection fail. Per multiplier, in one run:

- **real**: the 200 real candidate pairs of ``sfm_match_speed.py`` (60 photos of
  ``../shared/data``, 1600 px), matched and verified in this process, one thread, CPU seconds
  per pair (``time.process_time``), verified pairs, and for every pair verified under one
  multiplier only whether its photos come from one folder (one place) of ``../shared/data``;
  skipped when ``../shared`` is absent;
- **synthetic** (``--db`` a ``scale.py`` database, ``--truth`` its ``ground_truth.json``):
  ``placemine match --redo --workers 2`` on a copy per multiplier, back to back, its wall time,
  and the verified pairs against the ground truth: same-place (of the candidate same-place
  pairs), across two places, with a distractor.

    .venv/bin/python bench/match_screen.py [--multipliers 3,1] [--db index_500.duckdb
        --truth synth_500_640x480_s0/ground_truth.json] [--json OUT]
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


def _real(multipliers: list[float]) -> dict:
    import faiss

    from bench import sfm_match_speed as sms
    from sfm.verify import MatchConfig

    faiss.omp_set_num_threads(1)
    with tempfile.TemporaryDirectory(prefix="match-screen-") as tmp:
        feats, specs, id_of = sms._features(Path(tmp) / "pm.duckdb")
    folder = {id_of[p]: p.split("/images/")[0] for p in sms.PHOTOS}
    pairs = sorted((min(p), max(p)) for p in ((id_of[sms.PHOTOS[int(i)]], id_of[sms.PHOTOS[int(j)]])
                                             for i, j in (tok.split("-") for tok in sms.PAIRS.split())))
    rows, outs = {}, {}
    for m in multipliers:
        l0 = loadavg()
        rep, out = sms._run(f"x{m:g}", pairs, feats, specs, MatchConfig(screen_trials_multiplier=m), cache=True)
        rep.update(loadavg_start=l0, loadavg_end=loadavg())
        rows[f"{m:g}"], outs[m] = rep, out
    base = multipliers[0]
    v0 = {p for p in pairs if outs[base][p]["verified"]}
    for m in multipliers[1:]:
        v = {p for p in pairs if outs[m][p]["verified"]}
        rows[f"{m:g}"].update(
            verified_only_at_base=[[*p, folder[p[0]] == folder[p[1]]] for p in sorted(v0 - v)],
            verified_only_here=[[*p, folder[p[0]] == folder[p[1]]] for p in sorted(v - v0)],
            cpu_ratio_to_base=ratio(rows[f"{m:g}"]["cpu_s_per_pair"], rows[f"{base:g}"]["cpu_s_per_pair"]))
    return {"pairs": len(pairs), "same_folder_pairs": sum(folder[a] == folder[b] for a, b in pairs),
            "runs": rows}


def _synthetic(db: Path, truth: Path, multipliers: list[float], work: Path) -> dict:
    import duckdb

    photos = json.loads(truth.read_text())["photos"]
    rows = {}
    for m in multipliers:
        copy = work / f"screen_{m:g}.duckdb"
        shutil.copy(db, copy)
        l0, t = loadavg(), time.perf_counter()
        r = subprocess.run([str(ROOT / ".venv" / "bin" / "placemine"), "match", "--redo", "--workers", "2",
                            "--db", str(copy), "--screen-trials-multiplier", f"{m:g}", "--json"],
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
        print(f"synthetic x{m:g} {rows[f'{m:g}']}", flush=True)
    base = f"{multipliers[0]:g}"
    for m in multipliers[1:]:
        rows[f"{m:g}"]["wall_ratio_to_base"] = ratio(rows[f"{m:g}"]["wall_s"], rows[base]["wall_s"])
    return {"db": str(db), "runs": rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--multipliers", default="3,1", help="comma-separated; the first is the base")
    ap.add_argument("--db", help="a scale.py database (synthetic part)")
    ap.add_argument("--truth", help="its collection's ground_truth.json")
    ap.add_argument("--json", help="write the report here too")
    args = ap.parse_args(argv)
    mults = [float(x) for x in args.multipliers.split(",")]
    report = {**run_started(), "multipliers": mults, "base": mults[0]}
    if (ROOT.parent / "shared" / "data").is_dir():
        report["real"] = _real(mults)
    else:
        print("real part skipped: ../shared/data is absent", flush=True)
    if args.db:
        if not args.truth:
            ap.error("--db needs --truth")
        with tempfile.TemporaryDirectory(prefix="match-screen-", dir=Path(args.db).parent) as work:
            report["synthetic"] = _synthetic(Path(args.db), Path(args.truth), mults, Path(work))
    print(write_report(run_finished(report), args.json))
    return 0


if __name__ == "__main__":
    sys.exit(main())
