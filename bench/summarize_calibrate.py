"""How alpha and beta of the canonical-view objective were chosen (on synthetic collections only).

For each calibration seed, generates a collection with ``--viewpoints 3`` (default: seeds 5 and 7,
3 places of 24 and 40 photos; never the seed ``bench/summarize_synth.py`` reports on), indexes it
up to reconstruct, then summarizes it for every (alpha, beta) of a grid and prints the median
and minimum ARI of the view clusters against the viewpoints, the share of places whose
viewpoints of >= 10 % of the photos all got a canonical view, and the canonical views per place.

    .venv/bin/python bench/summarize_calibrate.py [--seeds 5 7 --keep DIR --json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from summarize_common import evaluate  # noqa: E402

ALPHAS = (0.25, 0.5, 1.0, 2.0, 4.0)
BETAS = (0.0, 1.0, 2.0, 3.0, 5.0, 10.0, 20.0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[5, 7],
                    help="a kept calib<seed>/pm.duckdb that holds reconstructions is summarized as it is")
    ap.add_argument("--per-place", type=int, nargs="+", default=[24, 40])
    ap.add_argument("--places", type=int, default=3)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--keep", default=None, help="keep collection<seed>/ and their databases here")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    from index.store import Store
    from placemine.pipeline import run_pipeline
    from placemine.synth import SynthConfig, generate
    from summarize.canonical import CanonicalConfig
    from summarize.stage import SummarizeConfig, run_summarize

    load0 = os.getloadavg()
    w, h = (int(v) for v in args.size.split("x"))
    table = {}
    with tempfile.TemporaryDirectory(prefix="summ-cal-") as tmp:
        root = Path(args.keep) if args.keep else Path(tmp)
        for seed, per in zip(args.seeds, args.per_place * len(args.seeds), strict=False):
            base = root / f"calib{seed}"
            out = base / "synth"
            if not (out / "ground_truth.json").exists():
                generate(out, SynthConfig(places=args.places, per_place=per, regions=2, width=w, height=h,
                                          seed=seed, viewpoints=3), workers=args.workers)
            gt = json.loads((out / "ground_truth.json").read_text())["photos"]
            with Store(base / "pm.duckdb") as store:
                if not (store.has_table("reconstructions") and store.count("reconstructions")):
                    run_pipeline(store, str(out), until="reconstruct", workers=args.workers)
                for a in ALPHAS:
                    for b in BETAS:
                        run_summarize(store, SummarizeConfig(canonical=CanonicalConfig(alpha=a, beta=b)))
                        ev = evaluate(store, gt)
                        table[(seed, a, b)] = ev
                        print(f"seed {seed} ({args.places} x {per}) alpha {a:<4} beta {b:<4} ARI median "
                              f"{ev['ari_median']:.3f} min {ev['ari_min']:.3f} coverage {ev['coverage']:.2f} "
                              f"views {[p['canonical_views'] for p in ev['places'].values()]} "
                              f"components {[p['components'] for p in ev['places'].values()]}")
    load1 = os.getloadavg()
    print("settings where every place got a view for each viewpoint of >= 10 % on every seed:")
    for a in ALPHAS:
        for b in BETAS:
            evs = [table[(s, a, b)] for s in args.seeds if (s, a, b) in table]
            if evs and all(e["coverage"] == 1.0 for e in evs):
                print(f"  alpha {a}, beta {b}: ARI min {min(e['ari_min'] for e in evs):.3f}")
    print(f"load average at start {load0[0]:.1f}, at end {load1[0]:.1f}")
    if args.json:
        Path(args.json).write_text(json.dumps(
            [{"seed": s, "alpha": a, "beta": b, "ari_median": e["ari_median"], "ari_min": e["ari_min"],
              "coverage": e["coverage"]} for (s, a, b), e in table.items()], indent=1))


if __name__ == "__main__":
    main()
