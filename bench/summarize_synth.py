"""Scene summarization on a synthetic collection with known viewpoints (issue 10's goals).

Generates >= 8 places x >= 40 photos with ``--viewpoints 3`` (well-separated viewpoint clusters
per place) and their tags CSV, runs ``placemine index`` on it (every stage up to summarize;
describe skipped), then prints per place: photos, components, adjusted Rand index of its view
clusters against the ground-truth viewpoints, and whether every viewpoint holding >= 10 % of
its photos got its own canonical view; then the median ARI, the share of places whose big
viewpoints are all covered, the purity of the landmark-scale (100 m) GPS clusters against the
places and of the city-scale (50 km) ones against the regions, components mixing places, the
places named by their top tag, and summarize's share of the index time.

The settings (alpha, beta) are the defaults, calibrated on other seeds
(``bench/summarize_calibrate.py``); this script never tunes anything.

    .venv/bin/python bench/summarize_synth.py [--places 8 --per-place 40 --seed 11 --keep DIR --json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from measure import run_finished, run_started, timed  # noqa: E402
from summarize_common import evaluate  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--places", type=int, default=8)
    ap.add_argument("--per-place", type=int, default=40)
    ap.add_argument("--regions", type=int, default=2)
    ap.add_argument("--viewpoints", type=int, default=3)
    ap.add_argument("--distractors", type=int, default=5)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--keep", default=None, help="generate into / keep the collection and database here")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    from index.store import Store
    from placemine.pipeline import run_pipeline
    from placemine.synth import TAGS_CSV, SynthConfig, generate

    rep = run_started()
    load0 = os.getloadavg()
    w, h = (int(v) for v in args.size.split("x"))
    with tempfile.TemporaryDirectory(prefix="summ-synth-") as tmp:
        base = Path(args.keep) if args.keep else Path(tmp)
        base.mkdir(parents=True, exist_ok=True)
        out = base / "synth"
        cfg = SynthConfig(places=args.places, per_place=args.per_place, regions=args.regions,
                          distractors=args.distractors, width=w, height=h, seed=args.seed,
                          viewpoints=args.viewpoints)
        if not (out / "ground_truth.json").exists():
            generate(out, cfg, workers=args.workers)
        gt = json.loads((out / "ground_truth.json").read_text())
        db = base / "pm.duckdb"
        timings: dict = {}
        with timed(timings, "index"), Store(db) as store:
            report = run_pipeline(store, str(out), tags_csv=str(out / TAGS_CSV), skip={"describe"},
                                  workers=args.workers)
        wall = timings["index"]["seconds"]
        with Store(db, read_only=True) as store:
            ev = evaluate(store, gt["photos"])
    load1 = os.getloadavg()
    stage_s = {k: v.get("seconds") for k, v in report.items() if isinstance(v, dict)}
    index_s = sum(v for v in stage_s.values() if v)
    print(f"synthetic: {args.places} places x {args.per_place} photos, --viewpoints {args.viewpoints}, "
          f"{args.distractors} distractors, {args.size}, seed {args.seed}")
    print(f"{'place':8} {'photos':>6} {'comps':>5} {'ARI':>6} {'big vps':>7} {'covered':>7}  viewpoint sizes")
    for name, p in ev["places"].items():
        print(f"{name:8} {p['photos']:6d} {p['components']:5d} {p['ari']:6.3f} {p['big_viewpoints']:7d} "
              f"{p['covered']:7d}  {p['viewpoints']}")
    lm, city = ev["geo_purity"]["landmark"], ev["geo_purity"]["city"]
    print(f"ARI median {ev['ari_median']:.3f} (min {ev['ari_min']:.3f}; goal >= 0.8)")
    print(f"viewpoints >= 10 % with their own canonical view: all of them in {ev['coverage']:.1%} of places "
          f"(goal >= 90 %)")
    print(f"landmark-scale GPS clusters: purity {lm['purity']:.3f} over {lm['photos']} photos in "
          f"{lm['clusters']} clusters (goal >= 0.95); city-scale vs regions {city['purity']:.3f} "
          f"({city['clusters']} clusters)")
    print(f"place summaries {ev['summaries']}, components mixing places {ev['mixing_components']}, "
          f"named by their top tag {ev['named_by_top_tag']}/{ev['summaries']}")
    summ_s = stage_s.get("summarize") or 0.0
    print(f"placemine index {index_s:.1f} s (wall {wall:.1f} s, load {timings['index']['loadavg_start'][0]:.1f} -> "
          f"{timings['index']['loadavg_end'][0]:.1f}), summarize {summ_s:.2f} s = "
          f"{summ_s / index_s:.2%} of it; per stage {stage_s}")
    print(f"load average at start {load0[0]:.1f}, at end {load1[0]:.1f}")
    if args.json:
        Path(args.json).write_text(json.dumps(run_finished(rep) | {"config": vars(args), "eval": ev, "stage_seconds": stage_s,
                                               "index_seconds": index_s, "load_start": load0,
                                               "load_end": load1, "timings": timings}, indent=1, default=str))


if __name__ == "__main__":
    main()
