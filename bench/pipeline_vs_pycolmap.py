"""`placemine index` end to end against pycolmap's own pipeline, same photos, one run (issue 12).

The set is the one issue 12 measured: the 29 photos of ``opensfm_lund`` (OpenSfM's Lund
sample, one building front along a street; 406 pairs, matched exhaustively by both: placemine
matches every pair of a collection of at most 41 photos and builds no vocabulary), at
``--max-image-size 1536``. In one run, one after the other:

1. pycolmap's pipeline (``extract_features`` + ``match_exhaustive`` + ``incremental_mapping``
   with COLMAP's defaults, :func:`colmap_reference.reference_pipeline`) in a fresh process;
2. ``placemine index PHOTOS --max-image-size 1536`` as a user runs it (the CLI in a
   subprocess, every stage, default settings);
3. with ``--before REV``: the same command from the code of git revision ``REV`` (exported
   with ``git archive`` into a temporary folder), the "before" of a change, on the same photos.

For each: every stage's wall seconds and CPU seconds (placemine: the stage's process tree --
the CLI, the forkserver and its workers -- sampled from /proc; pycolmap: its process, threads
included), the load averages at every stage's start and end (``measure.timed``), pairs
matched, verified pairs, registered photos, models, and camera accuracy: for Lund the camera
centres against the photos' EXIF GPS (east-north-up metres, altitude included) after a
least-squares similarity, for a Strecha scene (``--set fountain-P11``) against its
ground-truth cameras. Verified-pair recall of each placemine run is given against pycolmap's
verified pairs and against the other placemine run's.

    .venv/bin/python bench/pipeline_vs_pycolmap.py [--set lund] [--before 9240588] [--json OUT]

About 5 min on 2 idle cores (8 min with ``--before``). Honour /work/QUIET-style windows by
not running it in a loop: it loads both cores for minutes.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))
from colmap_reference import reference_pipeline  # noqa: E402
from measure import loadavg, ratio, result_path, run_finished, run_started, timed  # noqa: E402
from sfm_common import centre_errors, read_strecha_centres  # noqa: E402

# ../shared/data beside the checkout (a git worktree one level deeper finds it one level up)
DATA = next((d for d in (ROOT.parent / "shared" / "data", ROOT.parent.parent / "shared" / "data")
             if (d / "INDEX.csv").is_file()), ROOT.parent / "shared" / "data")
SETS = {  # name -> (photo folder, ground truth: "gps" (EXIF) or a Strecha gt_cameras folder)
    "lund": ("opensfm_lund/images", "gps"),
    "fountain-P11": ("strecha/fountain-P11/images", "strecha/fountain-P11/gt_cameras"),
    "Herz-Jesus-P8": ("strecha/Herz-Jesus-P8/images", "strecha/Herz-Jesus-P8/gt_cameras"),
}


# --- CPU of a process tree ---------------------------------------------------------------------


def _proc_table() -> dict[int, tuple[int, float]]:
    """``{pid: (ppid, CPU seconds)}`` of every process; CPU = utime + stime + cutime + cstime
    (children already waited for are in their parent's cutime, so a finished worker's CPU
    stays counted once its forkserver reaped it)."""
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                s = f.read()
        except OSError:
            continue
        rest = s[s.rfind(")") + 2:].split()  # fields after the command name
        out[int(d)] = (int(rest[1]), sum(int(x) for x in rest[11:15]) / tick)
    return out


def tree_cpu_seconds(root: int) -> float:
    """CPU seconds of ``root`` and every live descendant (with their reaped children)."""
    table = _proc_table()
    kids: dict[int, list[int]] = {}
    for pid, (ppid, _) in table.items():
        kids.setdefault(ppid, []).append(pid)
    total, todo = 0.0, [root]
    while todo:
        p = todo.pop()
        if p in table:
            total += table[p][1]
        todo.extend(kids.get(p, []))
    return total


class TreeSampler:
    """Samples :func:`tree_cpu_seconds` of a process every ``interval`` s in a thread."""

    def __init__(self, pid: int, interval: float = 0.2):
        self.pid, self.interval = pid, interval
        self.samples: list[tuple[float, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        while not self._stop.is_set():
            self.samples.append((time.perf_counter(), tree_cpu_seconds(self.pid)))
            self._stop.wait(self.interval)

    def start(self):
        self._thread.start()
        return self

    def stop(self):
        self._stop.set()
        self._thread.join()

    def at(self, t: float) -> float:
        """The tree's CPU seconds at time ``t``: the most of any sample not after it (a tree
        that has exited reads 0)."""
        best = 0.0
        for ts, cpu in self.samples:
            if ts > t:
                break
            best = max(best, cpu)
        return best


# --- placemine ---------------------------------------------------------------------------------


def run_placemine_cli(code: Path, photos: Path, db: Path, max_image_size: int) -> dict:
    """``placemine index PHOTOS`` from the code in ``code``: per-stage wall and CPU seconds.

    A stage's wall time is the gap between the CLI's stage lines (printed as each stage ends),
    its CPU the growth of the CLI's process tree's CPU over that gap (``cpu_s_total``: over the
    whole command). ``RUSAGE_CHILDREN`` cannot give it: the pool's workers are children of
    multiprocessing's forkserver, which is never waited for.
    """
    env = {**os.environ, "PYTHONPATH": str(code), "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "placemine", "index", str(photos), "--db", str(db),
           "--max-image-size", str(max_image_size)]
    timing: dict = {}
    stages: dict[str, dict] = {}
    lines = []
    with timed(timing, "index"):
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=str(db.parent), env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        sampler = TreeSampler(proc.pid).start()
        last_t, last_load = t0, loadavg()
        for line in proc.stdout:
            now = time.perf_counter()
            lines.append(line.rstrip("\n"))
            name = line.split(" ", 1)[0]
            if name and not line.startswith((" ", "done")):
                stages[name] = {"t0": last_t, "t1": now, "loadavg_start": last_load, "loadavg_end": loadavg(),
                                "line": line.strip()}
                last_t, last_load = now, stages[name]["loadavg_end"]
        err = proc.stderr.read()
        rc = proc.wait()
        sampler.stop()
        t_end = time.perf_counter()
    if rc != 0:
        raise RuntimeError(f"placemine index failed ({rc}): {err.strip().splitlines()[-1:]}")
    # the tree's CPU only grows while it lives; after the CLI exits the samples read nothing
    cpu_total = max((c for _, c in sampler.samples), default=0.0)
    out_stages = {}
    for name, s in stages.items():
        out_stages[name] = {"wall_s": round(s["t1"] - s["t0"], 2),
                            "cpu_s": round(sampler.at(s["t1"]) - sampler.at(s["t0"]), 2),
                            "loadavg_start": s["loadavg_start"], "loadavg_end": s["loadavg_end"],
                            "line": s["line"]}
    return {"command": " ".join(cmd[1:]), "wall_s": round(t_end - t0, 2), "cpu_s_total": round(cpu_total, 2),
            "loadavg_start": timing["index"]["loadavg_start"], "loadavg_end": timing["index"]["loadavg_end"],
            "stages": out_stages, "output": lines}


def placemine_results(db: Path) -> dict:
    """Pairs, verified pairs (names), models (names, centres), per-stage seconds of ``runs``."""
    import duckdb

    con = duckdb.connect(str(db), read_only=True)
    try:
        name = {i: Path(p).name for i, p in con.execute("SELECT image_id, path FROM images").fetchall()}
        rows = con.execute("SELECT image_id_a, image_id_b, verified, n_putative FROM matches").fetchall()
        verified = sorted(tuple(sorted((name[a], name[b]))) for a, b, v, _ in rows if v)
        runs = {s: (sec, json.loads(c) if c else {}) for s, sec, c in con.execute(
            "SELECT stage, seconds, counts_json FROM runs WHERE status = 'ok' ORDER BY run_id").fetchall()}
        models = []
        for rid, err in con.execute("SELECT reconstruction_id, mean_reproj_error_px FROM reconstructions "
                                    "ORDER BY n_images DESC").fetchall():
            got = con.execute("SELECT image_id, cx, cy, cz FROM image_poses WHERE reconstruction_id = ? "
                              "ORDER BY image_id", [rid]).fetchall()
            models.append({"names": [name[r[0]] for r in got], "centres": np.array([r[1:] for r in got]),
                           "mean_reproj_error_px": err})
        gps = {name[i]: (la, lo, al) for i, la, lo, al in con.execute(
            "SELECT image_id, lat_deg, lon_deg, alt_m FROM images WHERE lat_deg IS NOT NULL").fetchall()}
    finally:
        con.close()
    return {"pairs": len(rows), "verified_names": verified, "verified_pairs": len(verified),
            "putatives_mean": round(float(np.mean([r[3] for r in rows])), 1) if rows else 0.0,
            "runs": runs, "models": models, "gps": gps}


# --- camera accuracy ---------------------------------------------------------------------------


def gps_enu(gps: dict[str, tuple]) -> dict[str, np.ndarray]:
    """EXIF GPS (lat, lon, alt) -> local east-north-up metres about their mean (a tangent
    plane: the photos span a few hundred metres)."""
    if not gps:
        return {}
    arr = np.array([[la, lo, 0.0 if al is None or not np.isfinite(al) else al] for la, lo, al in gps.values()])
    lat0, lon0 = np.radians(arr[:, 0].mean()), np.radians(arr[:, 1].mean())
    r_m = 6378137.0
    e = (np.radians(arr[:, 1]) - lon0) * np.cos(lat0) * r_m
    n = (np.radians(arr[:, 0]) - lat0) * r_m
    u = arr[:, 2] - arr[:, 2].mean()
    return {k: np.array([e[i], n[i], u[i]]) for i, k in enumerate(gps)}


def accuracy(models: list[dict], truth: dict[str, np.ndarray] | None, unit_scale: float) -> dict:
    """Largest model's camera-centre errors against ``truth`` after a similarity alignment."""
    if not models or not truth:
        return {"median": None, "max": None, "n": 0}
    m = models[0]
    err = centre_errors(m["names"], m["centres"], truth)
    if err is None:
        return {"median": None, "max": None, "n": 0}
    return {"median": round(float(np.median(err)) * unit_scale, 3), "max": round(float(err.max()) * unit_scale, 3),
            "n": int(len(err))}


def recall(got: list, ref: list) -> float | None:
    ref_s = {tuple(p) for p in ref}
    return round(len(ref_s & {tuple(p) for p in got}) / len(ref_s), 4) if ref_s else None


# --- the run -----------------------------------------------------------------------------------


def _placemine_row(run: dict, res: dict, truth, unit, unit_scale) -> dict:
    reg = sum(len(m["names"]) for m in res["models"])
    st = run["stages"]
    return {
        "wall_s": run["wall_s"], "cpu_s_total": run["cpu_s_total"],
        "loadavg_start": run["loadavg_start"], "loadavg_end": run["loadavg_end"],
        "stages": {k: {kk: v[kk] for kk in ("wall_s", "cpu_s", "loadavg_start", "loadavg_end")} |
                   {"stage_s": res["runs"].get(k, (None,))[0]} for k, v in st.items()},
        "pairs_matched": res["pairs"], "verified_pairs": res["verified_pairs"],
        "putatives_per_pair_mean": res["putatives_mean"],
        "features_per_photo": _per_photo(res["runs"].get("extract", (None, {}))[1]),
        "models": len(res["models"]), "registered": reg,
        "largest_model": len(res["models"][0]["names"]) if res["models"] else 0,
        "mean_reproj_error_px": res["models"][0]["mean_reproj_error_px"] if res["models"] else None,
        f"centre_err_{unit}": accuracy(res["models"], truth, unit_scale),
        "match_counts": res["runs"].get("match", (None, {}))[1],
        "lines": run["output"],
    }


def _per_photo(extract_counts: dict) -> float | None:
    n, f = extract_counts.get("images"), extract_counts.get("features")
    return round(f / n, 1) if n and f is not None else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--set", default="lund", choices=sorted(SETS))
    ap.add_argument("--max-image-size", type=int, default=1536)
    ap.add_argument("--before", default=None, help="also run `placemine index` from this git revision")
    ap.add_argument("--no-pycolmap", action="store_true")
    ap.add_argument("--json", default=str(result_path(__file__)))
    args = ap.parse_args()
    rel, gt = SETS[args.set]
    photos = DATA / rel
    if not photos.is_dir():
        sys.exit(f"{photos} not found (../shared/data is not here)")
    report = run_started()
    report.update({"set": args.set, "photos_dir": rel, "photos": sum(1 for p in photos.iterdir() if p.is_file()),
                   "max_image_size": args.max_image_size})
    print(json.dumps({k: report[k] for k in ("set", "photos", "max_image_size", "loadavg_start")}), flush=True)
    unit, unit_scale = ("m", 1.0) if gt == "gps" else ("mm", 1000.0)
    truth = None if gt == "gps" else read_strecha_centres(DATA / gt)
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True).stdout.strip()
    dirty = bool(subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--", "sfm", "index",
                                 "placemine"], capture_output=True, text=True).stdout.strip())
    report["code"] = head + (" + uncommitted changes" if dirty else "")
    with tempfile.TemporaryDirectory(prefix="pipeline-vs-pycolmap-") as tmp:
        tmp = Path(tmp)
        timing: dict = {}
        if not args.no_pycolmap:
            with timed(timing, "pycolmap"), ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:
                ref = pool.submit(reference_pipeline, photos, tmp / "colmap", args.max_image_size).result()
            truth_ref = truth
            row = {"wall_s": round(sum(ref["seconds"].values()), 2),
                   "process_wall_s": timing["pycolmap"]["seconds"],
                   "loadavg_start": timing["pycolmap"]["loadavg_start"],
                   "loadavg_end": timing["pycolmap"]["loadavg_end"],
                   "stages": {k: {"wall_s": v["seconds"], "cpu_s": v["cpu_s"], "loadavg_start": v["loadavg_start"],
                                  "loadavg_end": v["loadavg_end"]} for k, v in ref["timings"].items()},
                   "cpu_s_total": round(sum(v["cpu_s"] for v in ref["timings"].values()), 2),
                   "pairs_matched": ref["two_view_rows"], "verified_pairs": ref["verified_pairs"],
                   "keypoints_per_image": ref["keypoints_per_image"], "configs": ref["configs"],
                   "models": len(ref["models"]), "registered": sum(len(m["names"]) for m in ref["models"]),
                   "largest_model": len(ref["models"][0]["names"]) if ref["models"] else 0,
                   "mean_reproj_error_px": ref["models"][0]["mean_reproj_error_px"] if ref["models"] else None}
            report["pycolmap"] = row
            ref_verified = ref["verified_names"]
            print("pycolmap", json.dumps({k: v for k, v in row.items() if k != "stages"}), flush=True)
            for k, v in row["stages"].items():
                print(f"  {k:12s} {v}", flush=True)
        runs = [("placemine", ROOT)]
        if args.before:
            code = tmp / "before"
            code.mkdir()
            arch = subprocess.run(["git", "-C", str(ROOT), "archive", args.before], capture_output=True, check=True)
            subprocess.run(["tar", "-x", "-C", str(code)], input=arch.stdout, check=True)
            runs.append((f"placemine_before_{args.before}", code))
        got = {}
        for name, code in runs:
            db = tmp / name / "pm.duckdb"
            db.parent.mkdir()
            run = run_placemine_cli(code, photos, db, args.max_image_size)
            res = placemine_results(db)
            if truth is None and gt == "gps":
                truth = gps_enu(res["gps"])
            row = _placemine_row(run, res, truth, unit, unit_scale)
            got[name] = res
            report[name] = row
            print(name, json.dumps({k: v for k, v in row.items() if k not in ("stages", "lines", "match_counts")}),
                  flush=True)
            for k, v in row["stages"].items():
                print(f"  {k:12s} {v}", flush=True)
        if not args.no_pycolmap:
            if gt == "gps":
                report["pycolmap"][f"centre_err_{unit}"] = accuracy(ref["models"], truth, unit_scale)
            else:
                report["pycolmap"][f"centre_err_{unit}"] = accuracy(ref["models"], truth_ref, unit_scale)
            print("pycolmap", f"centre_err_{unit}", report["pycolmap"][f"centre_err_{unit}"], flush=True)
        # verified-pair recall, each side against the others' verified pairs
        names = [n for n, _ in runs]
        rec = {}
        for n in names:
            if not args.no_pycolmap:
                rec[f"{n} vs pycolmap"] = recall(got[n]["verified_names"], ref_verified)
                rec[f"pycolmap vs {n}"] = recall(ref_verified, got[n]["verified_names"])
            for m in names:
                if m != n:
                    rec[f"{n} vs {m}"] = recall(got[n]["verified_names"], got[m]["verified_names"])
        report["verified_pair_recall"] = rec
        ratios = {}
        if not args.no_pycolmap:
            p = report["pycolmap"]
            for n in names:
                a = report[n]
                ratios[f"wall {n}/pycolmap"] = ratio(a["wall_s"], p["wall_s"])
                ratios[f"cpu {n}/pycolmap"] = ratio(a["cpu_s_total"], p["cpu_s_total"])
                if "match" in a["stages"]:
                    ratios[f"match wall {n}/pycolmap"] = ratio(a["stages"]["match"]["wall_s"],
                                                               p["stages"]["match"]["wall_s"])
                    ratios[f"match cpu {n}/pycolmap"] = ratio(a["stages"]["match"]["cpu_s"],
                                                              p["stages"]["match"]["cpu_s"])
        if args.before:
            a, b = report["placemine"], report[names[1]]
            ratios[f"wall placemine/{names[1]}"] = ratio(a["wall_s"], b["wall_s"])
            if "match" in a["stages"] and "match" in b["stages"]:
                ratios[f"match cpu placemine/{names[1]}"] = ratio(a["stages"]["match"]["cpu_s"],
                                                                  b["stages"]["match"]["cpu_s"])
        report["ratios"] = ratios
    run_finished(report)
    print(json.dumps({"verified_pair_recall": report["verified_pair_recall"], "ratios": ratios,
                      "loadavg_end": report["loadavg_end"]}, indent=1), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1, default=str) + "\n")


if __name__ == "__main__":
    main()
