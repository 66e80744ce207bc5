"""`placemine index` on synthetic collections of growing size: each stage's time and peak
memory per size, the time growth exponent, and whether every place was reconstructed without
mixing (issue 12, "One machine, thousands of photos").

For each size ``N`` a collection is generated with ``placemine synth`` (``--per-place`` photos
per place, one distractor per five place photos, ``--size`` pixels, about ten places per
region). ``placemine index PHOTOS --workers W`` then runs in a child process; this process
samples the memory of the child and all its worker processes every ``--sample-s`` seconds:

- ``pss_gb``: the sum of the processes' proportional set size (shared pages counted once,
  split between the processes sharing them): what the job costs the machine;
- ``rss_largest_gb``: the largest single process's resident set.

Samples are attributed to the stage running when they were taken (the child reports each
stage's end). It prints, per size, every stage's seconds and peak memory, the models against
the ground truth (a model *mixes* when its photos come from two places; a place is
*reconstructed* when one model holds at least half of its photos), and across sizes the time
growth exponent ``log(t2 / t1) / log(n2 / n1)`` and the peak-memory growth.

Usage::

    python bench/scale.py --sizes 500,1000,2000 [--size 640x480] [--workers 2] [--keep DIR]
    python bench/scale.py --sizes 500,5000            # the issue's goal (hours on 2 cores)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.incremental import places  # noqa: E402
from bench.measure import close_report, loadavg, run_started, timed  # noqa: E402

GB = 1024 ** 3


def collection_shape(n_photos: int, per_place: int = 25) -> dict:
    """Places, distractors and regions for an ``n_photos`` collection (one distractor per five
    place photos, about ten places per region, at most 60 regions)."""
    n_distract = max(1, n_photos // 6)
    places = max(1, (n_photos - n_distract) // per_place)
    return {"places": places, "per_place": per_place, "distractors": n_photos - places * per_place,
            "regions": int(min(60, max(2, round(places / 10))))}


def make_collection(out: Path, n_photos: int, per_place: int, size: str, seed: int,
                    workers: int | None) -> Path:
    """Generate the collection into ``out`` (kept when its ground truth is already there)."""
    from placemine.synth.generate import SynthConfig, generate

    if not (out / "ground_truth.json").exists():
        w, h = (int(v) for v in size.split("x"))
        generate(out, SynthConfig(**collection_shape(n_photos, per_place), width=w, height=h, seed=seed),
                 workers=workers)
    return out


def model_quality(models: dict[int, list[str]], place_of: dict[str, str | None]) -> dict:
    """Models against the ground truth (pure).

    Parameters
    ----------
    models : reconstruction_id -> photo paths (as in ``ground_truth.json``'s keys)
    place_of : photo path -> its place, None for a distractor

    Returns
    -------
    dict
        ``models``, ``mixing`` (models with photos of two places), ``with_distractors``,
        ``places``, ``reconstructed`` (places with one model holding at least half of their
        photos), ``registered_share`` (place photos in their place's largest model / place
        photos) and ``missing`` (places not reconstructed).
    """
    n_place = Counter(p for p in place_of.values() if p is not None)
    best: dict[str, int] = {}
    mixing = with_distract = 0
    for names in models.values():
        labels = Counter(place_of.get(n) for n in names)
        n_distract = labels.pop(None, 0)
        with_distract += n_distract > 0
        mixing += len(labels) > 1
        for p, c in labels.items():
            best[p] = max(best.get(p, 0), c)
    done = [p for p, c in n_place.items() if 2 * best.get(p, 0) >= c]
    return {"models": len(models), "mixing": mixing, "with_distractors": with_distract,
            "places": len(n_place), "reconstructed": len(done),
            "registered_share": round(sum(best.values()) / max(1, sum(n_place.values())), 4),
            "missing": sorted(set(n_place) - set(done))}


def growth_exponent(n1: int, t1: float, n2: int, t2: float) -> float | None:
    """``log(t2 / t1) / log(n2 / n1)``: 1 is linear."""
    if min(n1, n2, t1, t2) <= 0 or n1 == n2:
        return None
    return round(math.log(t2 / t1) / math.log(n2 / n1), 3)


class MemorySampler(threading.Thread):
    """Samples a process tree's summed PSS and largest RSS until :meth:`stop`."""

    def __init__(self, pid: int, every_s: float) -> None:
        super().__init__(daemon=True)
        import psutil

        self.root, self.every_s = psutil.Process(pid), every_s
        self.samples: list[tuple[float, int, int]] = []   # (time, pss bytes, largest rss bytes)
        self._halt = threading.Event()

    def _one(self) -> tuple[int, int]:
        import psutil

        pss = largest = 0
        try:
            procs = [self.root, *self.root.children(recursive=True)]
        except psutil.Error:
            return 0, 0
        for p in procs:
            try:
                m = p.memory_full_info()
            except psutil.Error:
                continue
            pss += getattr(m, "pss", m.rss)
            largest = max(largest, m.rss)
        return pss, largest

    def run(self) -> None:
        while not self._halt.is_set():
            pss, largest = self._one()
            if pss:
                self.samples.append((time.time(), pss, largest))
            self._halt.wait(self.every_s)

    def stop(self) -> None:
        self._halt.set()
        self.join()


def per_stage_memory(samples: list[tuple[float, int, int]], stage_ends: list[tuple[str, float]],
                     t_start: float) -> dict[str, dict]:
    """Peak memory of each stage from timed samples and the stages' end times (pure)."""
    out: dict[str, dict] = {}
    lo = t_start
    for name, t_end in stage_ends:
        inside = [s for s in samples if lo <= s[0] <= t_end]
        # a stage shorter than the sampling interval may hold no sample: None, not 0
        out[name] = {"peak_pss_gb": round(max(s[1] for s in inside) / GB, 3) if inside else None,
                     "peak_rss_largest_gb": round(max(s[2] for s in inside) / GB, 3) if inside else None}
        lo = t_end
    return out


def child(db: str, photos: str, workers: int, events: str) -> int:
    """Run `placemine index` here, appending one JSON line per finished stage to ``events``."""
    from index.store import Store
    from placemine.pipeline import run_pipeline

    with open(events, "a") as fh:
        def on_stage(name: str, counts: dict) -> None:
            fh.write(json.dumps({"stage": name, "t_end": time.time(), "counts": counts}, default=str) + "\n")
            fh.flush()

        with Store(db) as store:
            run_pipeline(store, photos, workers=workers, on_stage=on_stage, isolate=True)  # as `placemine index`
    return 0


def index_measured(db: Path, photos: Path, workers: int, every_s: float) -> dict:
    """`placemine index` in a child process with its memory sampled; stage times and peaks."""
    events = db.with_suffix(".events.jsonl")
    events.unlink(missing_ok=True)
    t0 = time.time()
    proc = subprocess.Popen([sys.executable, "-u", __file__, "--child", str(db), str(photos), str(workers),
                             str(events)], env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    sampler = MemorySampler(proc.pid, every_s)
    sampler.start()
    rc = proc.wait()
    sampler.stop()
    wall = time.time() - t0
    lines = [json.loads(x) for x in events.read_text().splitlines()] if events.exists() else []
    mem = per_stage_memory(sampler.samples, [(e["stage"], e["t_end"]) for e in lines], t0)
    stages, prev = {}, t0
    for e in lines:
        c = e["counts"]
        stages[e["stage"]] = {"seconds": c.get("seconds", round(e["t_end"] - prev, 2)), **mem[e["stage"]],
                              **{k: c[k] for k in ("pairs", "verified", "models", "registered") if k in c}}
        prev = e["t_end"]
    return {"returncode": rc, "seconds": round(wall, 2), "stages": stages,
            "peak_pss_gb": round(max((s[1] for s in sampler.samples), default=0) / GB, 3),
            "peak_rss_largest_gb": round(max((s[2] for s in sampler.samples), default=0) / GB, 3),
            "samples": len(sampler.samples)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="500,1000,2000", help="comma-separated photo counts")
    ap.add_argument("--per-place", type=int, default=25)
    ap.add_argument("--size", default="640x480", help="photo size WxH")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sample-s", type=float, default=0.5, help="seconds between memory samples")
    ap.add_argument("--keep", help="work in this folder and keep it (collections are reused)")
    ap.add_argument("--out", help="write the JSON report here too")
    args = ap.parse_args(argv)

    sizes = sorted({int(s) for s in args.sizes.split(",") if s.strip()})
    report = run_started()
    report["settings"] = vars(args)
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="pm-scale-"))
    work.mkdir(parents=True, exist_ok=True)
    runs: dict[str, dict] = {}
    try:
        for n in sizes:
            rec: dict = {"shape": collection_shape(n, args.per_place)}
            gen = work / f"synth_{n}_{args.size}_s{args.seed}"
            with timed(rec, "synth"):
                make_collection(gen, n, args.per_place, args.size, args.seed, args.workers)
            db = work / f"index_{n}.duckdb"
            for f in (db, db.with_suffix(".duckdb.wal")):
                f.unlink(missing_ok=True)
            with timed(rec, "index") as r:
                r.update(index_measured(db, gen / "images", args.workers, args.sample_s))
            if rec["index"]["returncode"] != 0:  # no figures of a run that did not finish
                runs[str(n)] = rec
                raise SystemExit(f"placemine index of {n} photos failed (exit {rec['index']['returncode']})")
            gt = json.loads((gen / "ground_truth.json").read_text())["photos"]
            place_of = {k.removeprefix("images/"): v["place"] for k, v in gt.items()}
            rec["quality"] = model_quality(places(db)["models"], place_of)
            runs[str(n)] = rec
            print(json.dumps({"photos": n, "seconds": rec["index"]["seconds"],
                              "peak_pss_gb": rec["index"]["peak_pss_gb"], "quality": rec["quality"]}),
                  file=sys.stderr)
            if not args.keep:
                shutil.rmtree(gen, ignore_errors=True)
            if args.out:  # what is measured so far survives an interrupted run
                Path(args.out).write_text(json.dumps({**report, "runs": runs}, indent=2, default=str) + "\n")
        report["runs"] = runs
        ns = [int(k) for k in runs]
        t = {n: runs[str(n)]["index"]["seconds"] for n in ns}
        mem = {n: runs[str(n)]["index"]["peak_pss_gb"] for n in ns}
        report["growth"] = {
            "time_exponent": {f"{a}->{b}": growth_exponent(a, t[a], b, t[b]) for a, b in zip(ns, ns[1:], strict=False)},
            "time_exponent_first_last": growth_exponent(ns[0], t[ns[0]], ns[-1], t[ns[-1]]) if len(ns) > 1 else None,
            "peak_pss_ratio": {f"{a}->{b}": round(mem[b] / mem[a], 3) if mem[a] else None
                               for a, b in zip(ns, ns[1:], strict=False)},
            "stage_exponent": {f"{ns[0]}->{ns[-1]}": {
                s: growth_exponent(ns[0], runs[str(ns[0])]["index"]["stages"][s]["seconds"], ns[-1],
                                   runs[str(ns[-1])]["index"]["stages"][s]["seconds"])
                for s in runs[str(ns[-1])]["index"]["stages"] if s in runs[str(ns[0])]["index"]["stages"]}}
            if len(ns) > 1 else {},
        }
    finally:
        report.setdefault("runs", runs)
        close_report(report, args.out, work, bool(args.keep))
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        sys.exit(child(sys.argv[2], sys.argv[3], int(sys.argv[4]), sys.argv[5]))
    os.environ.setdefault("OMP_NUM_THREADS", "2")
    t0 = time.time()
    rc = main()
    print(f"# {time.time() - t0:.0f} s, load {loadavg()}", file=sys.stderr)
    sys.exit(rc)
