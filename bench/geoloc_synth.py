"""Geolocation on synthetic worlds: the kNN estimate (the vote) vs 1-NN vs chance, whole places held out.

    .venv/bin/python bench/geoloc_synth.py [--out DIR] [--workers N] [--json bench/results/geoloc_synth.json]

In every world place 0 of every region is held out: its photos are the queries and none of
them is in the database, so a photo can only be located by what its region's *other* places
look like. With R balanced regions chance at 750 km is ~1/R (regions are > 1,000 km apart,
places within 80 km of their region's centre), so 5x chance needs > 5/R of the queries in
the right region.

1. **Distinct regions** (``appearance_overlap = 0``): the test suite's ``synth_world`` (5
   regions x 3 places x 6 photos) and a wider one (8 x 3 x 5). Every place has exactly its
   region's style, so the single nearest neighbour is already in the right region almost
   always and voting has nothing to add.
2. **Overlapping appearance** (im2gps's setting): 10 regions x 5 places x 4 photos, each place
   borrowing each part of its look from one other region with probability
   ``appearance_overlap`` (``placemine.synth.place_style``). The value is chosen by a sweep
   over 0 .. 0.5 on three *tune* seeds (all printed: per seed and mean); the chosen value
   maximises the mean kNN - 1-NN margin at 750 km among the values where mean kNN reaches 5x
   chance. It is then scored once on three fresh *report* seeds -- the figures the goal is
   judged on (mean kNN > mean 1-NN and >= 5x chance at 750 km).
3. **The hierarchical answer on many worlds**: ``GeolocConfig()`` as ``placemine geoloc-eval``
   runs it (``--method auto``: instance level, else the 1-NN when ``d1 / median(d)`` <
   ``AutoConfig.nn1_ratio``, else the kNN mode; ``uncertainty_km`` from
   ``geoloc.calibrate.UncertaintyModel``) beside kNN, 1-NN and chance, on
   5 world shapes (``MANY_SHAPES``) x 3 fresh seeds (``MANY_SEEDS``) (none of them a tune
   seed; nothing is chosen on them), among them the issue's (10 regions, 40 places of 8
   photos, overlap 0.15, a quarter of the places held out). These worlds have no SIFT index,
   so the instance level never answers: this scores the scene level's 1-NN / kNN choice and the
   calibration (``within_uncertainty``: the share of queries within their ``uncertainty_km``;
   goal 0.45-0.55). A comparison of ``nn1_ratio`` values is printed on the tune worlds of
   section 2 only, for information: the default is kept whatever it says (the real Im2GPS3k
   tune split decides it, ``bench/geoloc_real.py``).

kNN is ``LocateConfig()``'s default: the vote (``geoloc.geo.scale_vote``) of k = N / 4
similarity-weighted neighbours (``geoloc.locate.neighbours_for``: 40 for these 160-photo
databases); fixed k are printed for comparison. Everything printed is a count of queries, so it does not depend on the machine's
load (only the seconds of the many-worlds section and of the whole run do: printed with the load averages).
Worlds are cached under ``--out`` (a rerun with the same folder only scores).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geoloc.calibrate import AutoConfig  # noqa: E402
from geoloc.descriptors import DEFAULT_KINDS  # noqa: E402
from geoloc.knn import IndexConfig  # noqa: E402
from geoloc.locate import THRESHOLDS_KM, LocateConfig, neighbours_for  # noqa: E402
from geoloc.stages import (  # noqa: E402
    DescribeConfig,
    GeolocConfig,
    evaluate_split,
    read_geo_database,
    run_describe,
)
from index.ingest import run_ingest  # noqa: E402
from index.store import Store  # noqa: E402
from placemine.synth import SynthConfig, generate  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from measure import result_path, run_finished, run_started, timed  # noqa: E402

DISTINCT = {
    "synth_world (5 regions)": SynthConfig(places=15, per_place=6, regions=5, distractors=0, width=320,
                                           height=240, gps_fraction=1.0, seed=11),
    "8 regions": SynthConfig(places=24, per_place=5, regions=8, distractors=0, width=192, height=144,
                             gps_fraction=1.0, seed=5),
}
OVERLAP_WORLD = SynthConfig(places=50, per_place=4, regions=10, distractors=0, width=192, height=144,
                            gps_fraction=1.0)
SWEEP = (0.0, 0.15, 0.25, 0.35, 0.5)
TUNE_SEEDS = (1, 2, 3)
REPORT_SEEDS = (4, 5, 6)
FIXED_K = (5, 10, 20, 40, 120)

# Section 4: the hierarchical answer on many worlds. Fresh seeds (not in TUNE_SEEDS); place 0 of
# every region held out, as everywhere above (with 4 places per region: a quarter of them).
MANY_SEEDS = (21, 22, 23)
_SMALL = {"distractors": 0, "width": 192, "height": 144, "gps_fraction": 1.0}
MANY_SHAPES = {
    "issue: 10 reg x 4 pl x 8, ov 0.15": SynthConfig(places=40, per_place=8, regions=10, appearance_overlap=0.15,
                                                     **_SMALL),
    "5 reg x 4 pl x 4, ov 0": SynthConfig(places=20, per_place=4, regions=5, **_SMALL),
    "5 reg x 4 pl x 8, ov 0.3": SynthConfig(places=20, per_place=8, regions=5, appearance_overlap=0.3, **_SMALL),
    "10 reg x 5 pl x 4, ov 0.3": SynthConfig(places=50, per_place=4, regions=10, appearance_overlap=0.3,
                                             **_SMALL),
    "20 reg x 4 pl x 4, ov 0.15": SynthConfig(places=80, per_place=4, regions=20, appearance_overlap=0.15,
                                              **_SMALL),
}
NN1_RATIOS = (0.0, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)  # compared on the tune worlds only (1.0: nearly always 1-NN)
SCENE = ("auto", "knn", "1nn", "chance")


def world_split(root: Path, cfg: SynthConfig, workers: int | None):
    """Generate (unless cached), ingest and describe a world; return (database, queries)."""
    if not (root / "w.duckdb").exists() or not (root / "ground_truth.json").exists():
        generate(root, cfg, workers=workers)
        with Store(root / "w.duckdb.tmp") as store:
            run_ingest(store, root, workers=workers)
            run_describe(store, DescribeConfig(), workers=workers)
        os.replace(root / "w.duckdb.tmp", root / "w.duckdb")  # a cached world is a complete one
    with Store(root / "w.duckdb") as store:  # a world cached before the defaults' kinds changed
        run_describe(store, DescribeConfig(), workers=workers)
    gt = json.loads((root / "ground_truth.json").read_text())
    with Store(root / "w.duckdb", read_only=True) as store:
        im = store.query_df("SELECT image_id, path FROM images")
        full = read_geo_database(store, DEFAULT_KINDS)
    place = {int(i): gt["photos"][p]["place"] for i, p in zip(im["image_id"], im["path"], strict=True)}
    is_q = np.array([place[int(i)].endswith("_p0") for i in full.image_ids])
    return full.subset(~is_q), full.subset(is_q)


def score(db, q, loc: LocateConfig) -> dict:
    """``within_km`` of knn / 1nn / chance (percent, by threshold) and the k used."""
    rep, _ = evaluate_split(db, q, GeolocConfig(IndexConfig(), loc))
    return {"k": neighbours_for(loc, len(db)), "within_km": rep["within_km"], "n": rep["n"]}


def root_of(base: Path, cfg: SynthConfig) -> Path:
    return base / (f"r{cfg.regions}_p{cfg.places}_n{cfg.per_place}_{cfg.width}x{cfg.height}"
                   f"_s{cfg.seed}_ov{cfg.appearance_overlap:g}")


def row(name: str, wk: dict, ch750: float) -> str:
    return (f"{name:34}" + "".join(f"{wk[str(t)]:7.1f}%" for t in THRESHOLDS_KM)
            + f"  {wk['750'] / max(ch750, 1e-9):5.1f}x")


HEADER = f"{'':34}" + "".join(f"{str(t) + ' km':>8}" for t in THRESHOLDS_KM) + "  vs chance @750"


def overlap_world(base: Path, overlap: float, seed: int, workers: int | None) -> dict:
    cfg = replace(OVERLAP_WORLD, seed=seed, appearance_overlap=overlap)
    db, q = world_split(root_of(base, cfg), cfg, workers)
    res = {"auto": score(db, q, LocateConfig()), "database": len(db), "queries": len(q)}
    for k in FIXED_K:
        res[f"k{k}"] = score(db, q, LocateConfig(k=k))
    return res


def mean_within(results: list[dict], est: str, method: str) -> dict:
    return {str(t): float(np.mean([r[est]["within_km"][method][str(t)] for r in results])) for t in THRESHOLDS_KM}


def auto_scores(db, q, cfg: GeolocConfig | None = None) -> dict:
    """The hierarchical answer beside kNN / 1-NN / chance on one split (``GeolocConfig()``)."""
    rep, _ = evaluate_split(db, q, cfg or GeolocConfig())
    wk = rep["within_km"]
    return {"database": len(db), "queries": rep["n"], "within_km": wk, "median_km": rep["median_km"],
            "auto_minus_best_750": wk["auto"]["750"] - max(wk["knn"]["750"], wk["1nn"]["750"]),
            "auto_minus_best_25": wk["auto"]["25"] - max(wk["knn"]["25"], wk["1nn"]["25"]),
            "within_uncertainty": rep["within_uncertainty"], "median_uncertainty_km": rep["median_uncertainty_km"],
            "methods_used": rep["methods_used"], "calibration": rep["calibration"]}


def mean_scores(rows: list[dict]) -> dict:
    """Unweighted mean over worlds of :func:`auto_scores`' figures."""
    return {"worlds": len(rows),
            "within_km": {m: {str(t): float(np.mean([r["within_km"][m][str(t)] for r in rows])) for t in THRESHOLDS_KM}
                          for m in SCENE},
            **{k: float(np.mean([r[k] for r in rows]))
               for k in ("auto_minus_best_750", "auto_minus_best_25", "within_uncertainty", "median_uncertainty_km")},
            "methods_used": {m: int(sum(r["methods_used"][m] for r in rows)) for m in ("instance", "1nn", "knn")},
            "queries": int(sum(r["queries"] for r in rows))}


MANY_HEADER = (f"{'world':40}{'db':>5}{'q':>4} | {'auto':>5}{'kNN':>6}{'1-NN':>6}{'chnc':>6} @750 | "
               f"{'auto':>5}{'kNN':>6}{'1-NN':>6}{'chnc':>6} @25 | {'a-best':>6}{'@25':>6} | "
               f"{'w/in unc':>8}{'med unc':>9} | levels inst/1nn/knn")


def many_row(name: str, r: dict) -> str:
    wk, mu = r["within_km"], r["methods_used"]
    db = f"{r['database']:5d}{r['queries']:4d}" if "database" in r else f"{'':5}{r['queries']:4d}"
    return (f"{name:40}{db} | " + "".join(f"{wk[m]['750']:{6 if i else 5}.1f}" for i, m in enumerate(SCENE))
            + "      | " + "".join(f"{wk[m]['25']:{6 if i else 5}.1f}" for i, m in enumerate(SCENE))
            + f"     | {r['auto_minus_best_750']:+6.1f}{r['auto_minus_best_25']:+6.1f} | "
            f"{r['within_uncertainty']:8.2f}{r['median_uncertainty_km']:7.0f}km | "
            f"{mu['instance']}/{mu['1nn']}/{mu['knn']}")


def many_worlds(base: Path, workers: int | None) -> dict:
    """The many-worlds section: the hierarchical answer (``GeolocConfig()``) on every shape x fresh seed."""
    assert not set(MANY_SEEDS) & set(TUNE_SEEDS)
    cfg = GeolocConfig()
    print(f"\nThe hierarchical answer (GeolocConfig() defaults: method {cfg.method}, nn1_ratio "
          f"{cfg.auto.nn1_ratio}) on {len(MANY_SHAPES)} shapes x fresh seeds {MANY_SEEDS}, place 0 of each "
          f"region held out. No SIFT index in these worlds: the instance level is empty, 'auto' is the "
          f"scene level's 1-NN / kNN choice. % of queries within 750 and 25 km; a-best = auto - max(kNN, 1-NN); "
          f"w/in unc = share within their uncertainty_km (goal 0.45-0.55); med unc = median uncertainty_km")
    print(MANY_HEADER)
    worlds, per_shape = [], {}
    for name, shape in MANY_SHAPES.items():
        rows = []
        for s in MANY_SEEDS:
            wcfg = replace(shape, seed=s)
            db, q = world_split(root_of(base, wcfg), wcfg, workers)
            r = {"shape": name, "seed": s, **auto_scores(db, q, cfg)}
            print(many_row(f"{name} s{s}", r))
            rows.append(r)
        per_shape[name] = mean_scores(rows)
        worlds += rows
    print("mean per shape (over its seeds):")
    for name, m in per_shape.items():
        print(many_row(f"{name}", m))
    mean = mean_scores(worlds)
    print(many_row(f"MEAN over {len(worlds)} worlds", mean))
    wk = mean["within_km"]
    print(f"mean over {len(worlds)} worlds at 750 km: auto {wk['auto']['750']:.1f} %, kNN {wk['knn']['750']:.1f} %, "
          f"1-NN {wk['1nn']['750']:.1f} %, chance {wk['chance']['750']:.1f} % (auto / chance "
          f"{wk['auto']['750'] / max(wk['chance']['750'], 1e-9):.1f}x); auto - max(kNN, 1-NN) per world, mean "
          f"{mean['auto_minus_best_750']:+.1f} points (at 25 km {mean['auto_minus_best_25']:+.1f}); within their "
          f"uncertainty_km {mean['within_uncertainty']:.2f} (goal 0.45-0.55); levels used "
          f"{mean['methods_used']} of {mean['queries']} queries")
    return {"config": asdict(cfg), "seeds": MANY_SEEDS, "tune_seeds_excluded": TUNE_SEEDS,
            "shapes": {n: asdict(c) for n, c in MANY_SHAPES.items()},
            "instance_level": "never answers: these worlds have no SIFT index (links=None)",
            "worlds": worlds, "mean_per_shape": per_shape, "mean": mean}


def nn1_ratio_tune(base: Path, workers: int | None) -> dict:
    """``AutoConfig.nn1_ratio`` values on section 2's tune worlds (report only: the default stays)."""
    worlds = [(ov, s) for ov in SWEEP for s in TUNE_SEEDS]
    splits = []
    for ov, s in worlds:
        cfg = replace(OVERLAP_WORLD, seed=s, appearance_overlap=ov)
        splits.append(world_split(root_of(base, cfg), cfg, workers))
    default = AutoConfig().nn1_ratio
    print(f"\nnn1_ratio on the {len(worlds)} tune worlds of section 2 (overlap {SWEEP} x tune seeds {TUNE_SEEDS}; "
          f"report only, the default {default} is kept: the Im2GPS3k tune split decides it)")
    print(MANY_HEADER)
    out = {}
    for v in NN1_RATIOS:
        rows = [auto_scores(db, q, GeolocConfig(auto=AutoConfig(nn1_ratio=v))) for db, q in splits]
        m = mean_scores(rows)
        out[f"{v:g}"] = {"mean": m, "per_world_auto_750": [r["within_km"]["auto"]["750"] for r in rows]}
        print(many_row(f"nn1_ratio {v:g}{' (default)' if v == default else ''}", m))
    best = max(out, key=lambda v: (out[v]["mean"]["within_km"]["auto"]["750"], float(v) == default))
    print(f"largest mean auto within 750 km on the tune worlds: nn1_ratio {best} "
          f"({out[best]['mean']['within_km']['auto']['750']:.1f} % vs {out[f'{default:g}']['mean']['within_km']['auto']['750']:.1f} % "
          f"at the default {default:g}); AutoConfig is not changed here")
    return {"worlds": [{"appearance_overlap": ov, "seed": s} for ov, s in worlds], "values": out,
            "best_auto_750": best, "default": default}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="cache folder for the worlds (default: a new temp folder)")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--json", dest="json_out", default=str(result_path(__file__)))
    args = ap.parse_args()
    base = Path(args.out or tempfile.mkdtemp(prefix="geoloc_synth_"))
    t_start = time.perf_counter()
    doc: dict = {"protocol": "place 0 of every region held out (queries); the other places are the database",
                 **run_started()}

    # --- 1. distinct regions
    doc["distinct"] = {}
    for name, cfg in DISTINCT.items():
        db, q = world_split(root_of(base, cfg), cfg, args.workers)
        print(f"\n{name}, appearance_overlap 0: database {len(db)} photos, {len(q)} queries from held-out places")
        print(HEADER)
        auto = score(db, q, LocateConfig())
        wk, ch = auto["within_km"], auto["within_km"]["chance"]["750"]
        print(row("1-NN", wk["1nn"], ch))
        print(row("chance", wk["chance"], ch))
        print(row(f"kNN vote k=auto ({auto['k']})", wk["knn"], ch))
        entry = {"config": asdict(cfg), "database": len(db), "queries": len(q), "auto": auto}
        for k in FIXED_K:
            r = score(db, q, LocateConfig(k=k))
            print(row(f"kNN vote k={k}", r["within_km"]["knn"], ch))
            entry[f"k{k}"] = r
        doc["distinct"][name] = entry

    # --- 2. overlap sweep on the tune seeds
    print(f"\nOverlapping appearance: {OVERLAP_WORLD.regions} regions x {OVERLAP_WORLD.places // OVERLAP_WORLD.regions}"
          f" places x {OVERLAP_WORLD.per_place} photos ({OVERLAP_WORLD.width}x{OVERLAP_WORLD.height}), "
          f"place 0 of each region held out")
    print(f"sweep on tune seeds {TUNE_SEEDS}, within 750 km (per seed -> mean):")
    sweep = {}
    for ov in SWEEP:
        per_seed = [overlap_world(base, ov, s, args.workers) for s in TUNE_SEEDS]
        m = {meth: float(np.mean([r["auto"]["within_km"][meth]["750"] for r in per_seed]))
             for meth in ("knn", "1nn", "chance")}
        fixed = {f"k{k}": float(np.mean([r[f"k{k}"]["within_km"]["knn"]["750"] for r in per_seed])) for k in FIXED_K}
        sweep[ov] = {"per_seed": per_seed, "mean_750": m, "mean_750_fixed_k": fixed}
        ps = {meth: [round(r["auto"]["within_km"][meth]["750"], 1) for r in per_seed] for meth in ("knn", "1nn")}
        print(f"  overlap {ov:<5g} kNN(auto k={per_seed[0]['auto']['k']}) {ps['knn']} -> {m['knn']:5.1f}%   "
              f"1-NN {ps['1nn']} -> {m['1nn']:5.1f}%   chance {m['chance']:4.1f}%   "
              f"kNN/chance {m['knn'] / m['chance']:4.1f}x  kNN-1NN {m['knn'] - m['1nn']:+5.1f}   | fixed k: "
              + " ".join(f"{k}:{v:.0f}" for k, v in fixed.items()))
    ok = [ov for ov in SWEEP if sweep[ov]["mean_750"]["knn"] >= 5 * sweep[ov]["mean_750"]["chance"]]
    pool = ok or list(SWEEP)
    chosen = max(pool, key=lambda ov: sweep[ov]["mean_750"]["knn"] - sweep[ov]["mean_750"]["1nn"])
    print(f"chosen appearance_overlap = {chosen:g} (largest mean kNN - 1-NN margin at 750 km "
          f"{'among values with kNN >= 5x chance' if ok else '(no value reached 5x chance)'})")
    doc["sweep"] = {"world": asdict(OVERLAP_WORLD), "tune_seeds": TUNE_SEEDS,
                    "values": {f"{ov:g}": v for ov, v in sweep.items()}, "chosen": chosen,
                    "rule": "max mean(kNN - 1NN) at 750 km among values with mean kNN >= 5x mean chance"}

    # --- 3. report on fresh seeds
    rep = [overlap_world(base, chosen, s, args.workers) for s in REPORT_SEEDS]
    print(f"\nreport: appearance_overlap {chosen:g}, fresh seeds {REPORT_SEEDS}, "
          f"database {rep[0]['database']} photos, {rep[0]['queries']} queries per seed")
    print(HEADER)
    for s, r in zip(REPORT_SEEDS, rep, strict=True):
        wk, ch = r["auto"]["within_km"], r["auto"]["within_km"]["chance"]["750"]
        for meth, label in (("knn", f"kNN k={r['auto']['k']}"), ("1nn", "1-NN"), ("chance", "chance")):
            print(row(f"seed {s} {label}", wk[meth], ch))
    means = {meth: mean_within(rep, "auto", meth) for meth in ("knn", "1nn", "chance")}
    ch = means["chance"]["750"]
    for meth, label in (("knn", "mean kNN vote (k=auto)"), ("1nn", "mean 1-NN"), ("chance", "mean chance")):
        print(row(label, means[meth], ch))
    for k in FIXED_K:
        print(row(f"mean kNN k={k}", mean_within(rep, f"k{k}", "knn"), ch))
    knn, nn1 = means["knn"]["750"], means["1nn"]["750"]
    goal = {"knn_over_chance_750": knn / ch, "knn_minus_1nn_750": knn - nn1,
            "knn_over_1nn_750": knn / max(nn1, 1e-9),
            "beats_1nn": bool(knn > nn1), "beats_chance_5x": bool(knn >= 5 * ch)}
    goal["met"] = goal["beats_1nn"] and goal["beats_chance_5x"]
    print(f"\nat 750 km (mean of {len(REPORT_SEEDS)} report seeds): kNN {knn:.1f} %, 1-NN {nn1:.1f} %, "
          f"chance {ch:.1f} % -> kNN / chance {goal['knn_over_chance_750']:.1f}x, "
          f"kNN - 1-NN {goal['knn_minus_1nn_750']:+.1f} points (kNN / 1-NN {goal['knn_over_1nn_750']:.2f}x); "
          f"goal (kNN > 1-NN and >= 5x chance) {'MET' if goal['met'] else 'NOT met'}")
    doc["report"] = {"appearance_overlap": chosen, "seeds": REPORT_SEEDS, "per_seed": rep, "mean_within_km": means,
                     "mean_within_km_fixed_k": {f"k{k}": mean_within(rep, f"k{k}", "knn") for k in FIXED_K},
                     "goal_750km": goal}

    # --- 4. the hierarchical answer on many worlds (fresh seeds), and nn1_ratio on the tune worlds
    # (docstring item 3)
    with timed(doc, "many_worlds") as rec:
        rec.update(many_worlds(base, args.workers))
    print(f"many-worlds section: {rec['seconds']:.0f} s, load average {rec['loadavg_start']} -> {rec['loadavg_end']}")
    with timed(doc, "nn1_ratio_tune") as rec:
        rec.update(nn1_ratio_tune(base, args.workers))
    doc["seconds"] = round(time.perf_counter() - t_start, 1)
    run_finished(doc)
    print(f"whole run: {doc['seconds']:.0f} s, load average {doc['loadavg_start']} -> {doc['loadavg_end']}")
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(doc, indent=1, default=str))
        print(f"wrote {args.json_out}")


if __name__ == "__main__":
    main()
