"""Choosing the scene estimate without the report photos: five-fold cross-validation over the
Im2GPS3k authors that ``bench/geoloc_real.py`` never reports on.

    .venv/bin/python bench/geoloc_cv.py --db FILE [--seed S] [--json bench/results/geoloc_cv.json]

``--db`` is a database ``bench/geoloc_real.py`` left (Im2GPS3k ingested and described with
every kind; its ``--db``). The photos outside the report split (``author_split`` with the same
seed: the tune queries and the rest, 2,545 photos) are split by Flickr author into five folds;
each fold is located against the other four, so every one of them is a query once and no query
shares an author with its database (an author's photos are often near-duplicates). 2,545
queries are far less noisy than the 455 tune queries alone (one query is 0.04 % here, 0.22 %
there).

Printed, % within 1 / 25 / 200 / 750 / 2,500 km summed over the folds, and the ratio to the
tiny-image + Lab 1-NN baseline of the same folds:

* the kNN estimate alone (``--method knn``): im2gps's mean-shift (the earlier default), and the
  vote (``geoloc.geo.scale_vote``) at several k and tau, with five descriptor kinds and with
  gist + tiny + Lab;
* the prior: every query answered with the database's densest point
  (``geoloc.geo.prior_position``), what the database's geography alone gets right;
* the hierarchical answer (``evaluate_split``: the 1-NN test, calibration) with the defaults,
  at several ``nn1_ratio``, and with the earlier defaults; with its share within
  ``uncertainty_km``.

Nothing here reads a report photo.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.geoloc_real import author_split, im2gps_photos  # noqa: E402
from bench.measure import run_finished, run_started, timed  # noqa: E402
from geoloc.calibrate import AutoConfig  # noqa: E402
from geoloc.geo import haversine_km  # noqa: E402
from geoloc.knn import DescriptorIndex, IndexConfig  # noqa: E402
from geoloc.locate import THRESHOLDS_KM, LocateConfig, estimate_location, neighbours_for  # noqa: E402
from geoloc.search import GeolocConfig, evaluate_split  # noqa: E402
from geoloc.stages import read_instance_links  # noqa: E402
from index.store import Store  # noqa: E402
from sfm.readers import read_match_verdicts  # noqa: E402

FIVE = ("gist_5x5", "tiny", "lab", "texton", "lines")
THREE = ("gist", "tiny", "lab")
EARLIER = GeolocConfig(index=IndexConfig(kinds=THREE, weights=(1.0, 1.0, 1.0)),
                       locate=LocateConfig(estimator="mean-shift", weighting="uniform", tau=0.15))


def scene_variants(n_db: int) -> dict[str, tuple[IndexConfig, LocateConfig]]:
    """The kNN estimates compared (k given explicitly where it is not the default's)."""
    sqrt_n = int(round(np.sqrt(n_db)))
    out = {"mean-shift, earlier defaults (gist + tiny + Lab, k = sqrt N)": (EARLIER.index, EARLIER.locate),
           "mean-shift, five kinds, k = sqrt N": (IndexConfig(), EARLIER.locate)}
    for k, tau in ((sqrt_n, 0.4), (3 * sqrt_n, 0.4), (int(round(n_db / 8)), 0.4), (None, 0.2), (None, 0.4),
                   (None, 1e9), (600, 0.4)):
        label = "N / 4 (default)" if k is None else {sqrt_n: "sqrt N", 3 * sqrt_n: "3 sqrt N (session 9's default)",
                                                       int(round(n_db / 8)): "N / 8"}.get(k, str(k))
        out[f"vote, five kinds, k = {label}, tau {tau:g}"] = (IndexConfig(), LocateConfig(k=k, tau=tau))
    out["vote, gist + tiny + Lab, k = 600, tau 0.4"] = (EARLIER.index, LocateConfig(k=600, tau=0.4))
    return out


def author_folds(author: np.ndarray, seed: int, folds: int) -> tuple[np.ndarray, np.ndarray]:
    """The photos outside the report split and their fold: ((P,) int64 rows, (P,) int fold),
    every author's photos in one fold."""
    pool = np.flatnonzero(author_split(author, seed) != 1)   # never a report photo
    authors = np.unique(author[pool])
    fold_of = dict(zip(np.random.default_rng(seed + 123).permutation(authors),
                       np.arange(len(authors)) % folds, strict=True))
    print(f"{len(pool)} photos of {len(authors)} authors outside the report split, {folds} folds by author")
    return pool, np.array([fold_of[a] for a in author[pool]])


def report_rows(hits: dict[str, np.ndarray], n_total: int, share: dict[str, float] | None = None) -> dict:
    """Print and return each row's % within the thresholds and its ratio to the baseline row
    (``hits``: name -> (thresholds,) queries within; ``share``: name -> queries within their
    ``uncertainty_km``)."""
    share = share or {}
    base = hits["baseline tiny16+Lab 1-NN"] / n_total * 100
    rows = {}
    print(f"\n{n_total} queries; % within " + " / ".join(f"{t}" for t in THRESHOLDS_KM) + " km, and / baseline")
    for name, h in hits.items():
        pct = h / n_total * 100
        ratio = [round(float(a / b), 3) if b else None for a, b in zip(pct, base, strict=True)]
        rows[name] = {"within": {str(t): float(v) for t, v in zip(THRESHOLDS_KM, pct, strict=True)},
                      "over_baseline": dict(zip(map(str, THRESHOLDS_KM), ratio, strict=True))}
        extra = ""
        if name in share:
            rows[name]["within_uncertainty"] = share[name] / n_total
            extra = f"  within uncertainty {share[name] / n_total:.3f}"
        print(f"{name:62}" + " / ".join(f"{v:5.2f}" for v in pct) + "   "
              + " ".join(f"x{r:.2f}" if r else "x-" for r in ratio) + extra)
    return rows


def write_report(head: dict, n_total: int, folds: int, rows: dict, timings: dict, json_out: str | None) -> None:
    t = timings["cross-validation"]
    print(f"{t['seconds']:.0f} s, load {t['loadavg_start'][0]} -> {t['loadavg_end'][0]}")
    if json_out:
        Path(json_out).write_text(json.dumps(run_finished({**head, "queries": n_total, "folds": folds,
                                                           "rows": rows, "timings": timings}),
                                             indent=1, default=str) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--db", required=True, help="a database bench/geoloc_real.py described (its --db)")
    ap.add_argument("--seed", type=int, default=0, help="geoloc_real.py's split seed")
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--json", dest="json_out", default=None)
    args = ap.parse_args()
    head = run_started()
    store = Store(args.db, read_only=True)
    full, author, _ = im2gps_photos(store)
    links = read_instance_links(store, AutoConfig().instance_min_inliers, read_match_verdicts(store))
    store.close()
    pool, fold = author_folds(author, args.seed, args.folds)

    hits: dict[str, np.ndarray] = {}
    share: dict[str, float] = {}
    n_total = 0
    timings: dict = {}

    def auto_cfgs(n_db: int) -> dict[str, GeolocConfig]:
        out = {f"auto, defaults, nn1_ratio {r:g}": GeolocConfig(auto=replace(AutoConfig(), nn1_ratio=r))
               for r in (0.5, 0.6, 0.7, 0.8)}
        out["auto, defaults but k = 3 sqrt N (session 9's defaults)"] = GeolocConfig(
            locate=LocateConfig(k=int(round(3 * np.sqrt(n_db)))))
        out["auto, earlier defaults"] = EARLIER
        return out

    def add(name: str, within: dict, n: int) -> None:
        hits.setdefault(name, np.zeros(len(THRESHOLDS_KM)))
        hits[name] += np.array([within[str(t)] for t in THRESHOLDS_KM]) * n / 100

    with timed(timings, "cross-validation"):
        for f in range(args.folds):
            q, db = full.subset(np.isin(np.arange(len(full)), pool[fold == f])), \
                full.subset(np.isin(np.arange(len(full)), pool[fold != f]))
            n_total += len(q)
            base, _ = evaluate_split(db, q, GeolocConfig(index=IndexConfig(kinds=("tiny", "lab"), weights=(1.0, 1.0)),
                                                         method="1nn"))
            add("baseline tiny16+Lab 1-NN", base["within_km"]["1nn"], len(q))
            # the database's geography alone (one answer for every query of the fold)
            add("prior only (the database's densest point)", base["within_km"]["prior"], len(q))
            cache: dict = {}
            for name, (icfg, loc) in scene_variants(len(db)).items():
                k = neighbours_for(loc, len(db))
                if icfg not in cache or cache[icfg][0].shape[1] < k:
                    idx = DescriptorIndex(icfg).fit(db.descriptors)
                    cache[icfg] = idx.search({kk: q.descriptors[kk] for kk in icfg.kinds}, max(k, 600))
                dist, nb = cache[icfg]
                loc_k = replace(loc, k=k)
                est = np.array([[e["lat_deg"], e["lon_deg"]] for e in (
                    estimate_location(db.lat_deg[nb[r]], db.lon_deg[nb[r]], dist[r], loc_k) for r in range(len(q)))])
                err = haversine_km(q.lat_deg, q.lon_deg, est[:, 0], est[:, 1])
                add(name, {str(t): 100 * float(np.mean(err <= t)) for t in THRESHOLDS_KM}, len(q))
            for name, cfg in auto_cfgs(len(db)).items():
                rep, _ = evaluate_split(db, q, cfg, links)
                add(name, rep["within_km"]["auto"], len(q))
                share[name] = share.get(name, 0.0) + rep["within_uncertainty"] * len(q)
            print(f"fold {f}: {len(q)} queries against {len(db)}", flush=True)
    rows = report_rows(hits, n_total, share)
    write_report(head, n_total, args.folds, rows, timings, args.json_out)

if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "2")
    main()
