"""Real geolocation benchmark: Im2GPS3k as the database, held-out photos and OSV-5M as queries.

    .venv/bin/python bench/geoloc_real.py [--db FILE | --indexed-db FILE] [--workers N] [--seed S]

Protocol (honest tuning): Im2GPS3k photos are grouped by Flickr author (an author's photos are
often near-duplicates taken the same day, so a random photo split leaks them) and the authors
are split at random into three parts:

* **tune queries** (~15 % of photos): used only to choose descriptor weights, k, the
  neighbour weighting and the mean-shift bandwidth, against a database without either
  query part;
* **report queries** (~15 %): scored once, with the chosen settings, against every other
  Im2GPS3k photo (the tune queries included);
* the rest: database.

The 121 OSV-5M street-level photos are ingested *without* GPS (so they can never enter the
database) and scored as extra queries against the same database, GPS from their own CSV.

The hierarchical answer (``--method auto``, the default of ``geolocate``, ``query`` and
``geoloc-eval``) needs the collection's SIFT index: with ``--indexed-db`` (the database
``bench/distractors.py --keep`` leaves: Im2GPS3k and the labelled photos after ``placemine
index``; copied to ``--db`` first) its verified photos are the instance level; without it the instance level is empty and
the auto rows are the scene level alone (said in the output). The auto rows are scored with the
defaults and with the tuned scene settings, each with ``within_uncertainty``, the share of
queries whose error is within the answer's ``uncertainty_km`` (goal 0.45-0.55). The 1-NN / kNN
rule's ``nn1_ratio`` is swept on the tune split only, beside the default.

Every reported query is disjoint from every photo a setting was chosen on: the "random photos"
split (an author's other photos stay in the database) draws its queries from the report authors
only.

Printed for each query set: placemine kNN (Gist + tiny + Lab [+ options], mean-shift), its own
1-NN, the plain 16x16 tiny-image + Lab-histogram 1-NN baseline computed in the same run,
chance (a random database photo's GPS) and the prior (every query answered with the
database's densest point, ``geoloc.geo.prior_position``: what the database's geography alone
gets right), at 1 / 25 / 200 / 750 / 2500 km.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import os
import shutil
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.measure import run_finished, run_started, timed  # noqa: E402
from geoloc.calibrate import AutoConfig  # noqa: E402
from geoloc.geo import haversine_km, prior_position  # noqa: E402
from geoloc.knn import DescriptorIndex, IndexConfig  # noqa: E402
from geoloc.locate import (  # noqa: E402
    THRESHOLDS_KM,
    LocateConfig,
    chance_errors_within,
    estimate_location,
    neighbours_for,
    within_percent,
)
from geoloc.search import GeoDatabase, GeolocConfig, evaluate_split  # noqa: E402
from geoloc.stages import (  # noqa: E402
    DescribeConfig,
    read_geo_database,
    read_instance_links,
    read_scene_descriptors,
    run_describe,
)
from index.ingest import IngestConfig, run_ingest  # noqa: E402
from index.store import Store  # noqa: E402
from sfm.readers import read_match_verdicts  # noqa: E402

GEO = Path(__file__).resolve().parents[2] / "shared" / "data" / "geo"
IM2GPS = GEO / "im2gps3k"
OSV = GEO / "osv5m_sample"
ALL_KINDS = ("gist", "tiny", "lab", "texton", "lines", "gist_5x5")
# the scene level's defaults before the vote (for comparison): im2gps's mean-shift of
# min(120, sqrt N) uniform votes with a 25 km refinement
EARLIER_LOCATE = LocateConfig(estimator="mean-shift", weighting="uniform", tau=0.15)


def neighbours(db: GeoDatabase, q: dict, cfg: IndexConfig, k: int):
    idx = DescriptorIndex(cfg).fit({kk: db.descriptors[kk] for kk in cfg.kinds})
    return idx.search({kk: q[kk] for kk in cfg.kinds}, k)


def score(db: GeoDatabase, q_lat, q_lon, dist, idx, loc: LocateConfig) -> dict:
    loc = replace(loc, k=neighbours_for(loc, len(db)))  # k=None: the adaptive default
    est = np.array([[e["lat_deg"], e["lon_deg"]] for e in (
        estimate_location(db.lat_deg[idx[r]], db.lon_deg[idx[r]], dist[r], loc) for r in range(len(idx)))])
    err = haversine_km(q_lat, q_lon, est[:, 0], est[:, 1])
    return {"within": within_percent(err), "median_km": float(np.median(err))}


def nn1(db, q_lat, q_lon, idx) -> dict:
    err = haversine_km(q_lat, q_lon, db.lat_deg[idx[:, 0]], db.lon_deg[idx[:, 0]])
    return {"within": within_percent(err), "median_km": float(np.median(err))}


def nn1_at(q_lat, q_lon, lat_deg: float, lon_deg: float) -> dict:
    """The score of answering every query with one position."""
    err = haversine_km(q_lat, q_lon, lat_deg, lon_deg)
    return {"within": within_percent(err), "median_km": float(np.median(err))}


def table(title: str, rows: dict[str, dict]) -> str:
    out = [title, f"{'':38}" + "".join(f"{str(t) + ' km':>9}" for t in THRESHOLDS_KM) + f"{'median':>11}"]
    for name, r in rows.items():
        out.append(f"{name:38}" + "".join(f"{r['within'][str(t)]:8.1f}%" for t in THRESHOLDS_KM)
                   + f"{r['median_km']:9.0f} km")
    return "\n".join(out)


def is_im2gps(root: str, path: str, names: set[str]) -> bool:
    """An Im2GPS3k photo: ingested from its folder, or linked under ``im2gps3k/`` of a collection."""
    return Path(path).name in names and (root == str(IM2GPS.resolve()) or path.startswith("im2gps3k/"))


def objective(r: dict, base: dict) -> float:
    # tuning target: the mean ratio to the baseline's percentage at 25 .. 2500 km (the
    # thresholds that count), so a gain at 25 km weighs as much as one at 2500 km; +1 % keeps
    # a threshold where the baseline scores nothing from dividing by zero
    return float(np.mean([(r["within"][str(t)] + 1) / (base["within"][str(t)] + 1) for t in THRESHOLDS_KM[1:]]))


def im2gps_photos(store: Store) -> tuple[GeoDatabase, np.ndarray, dict]:
    """The Im2GPS3k photos of a described database: (their GeoDatabase with every kind of
    :data:`ALL_KINDS`, (N,) str Flickr author of each, image_id -> (root, path) of all images)."""
    full = read_geo_database(store, ALL_KINDS)
    im = store.query_df("SELECT image_id, root, path FROM images")
    root_of = {int(i): (r, p) for i, r, p in zip(im["image_id"], im["root"], im["path"], strict=True)}
    with open(IM2GPS / "gps.csv") as fh:
        names = {Path(r["file"]).name for r in csv.DictReader(fh)}
    full = full.subset(np.array([is_im2gps(*root_of[int(i)], names) for i in full.image_ids]))
    author = np.array([root_of[int(i)][1].rsplit("_", 1)[-1].removesuffix(".jpg") for i in full.image_ids])
    return full, author, root_of


def author_split(author: np.ndarray, seed: int) -> np.ndarray:
    """(N,) int part of each photo: 0 tune queries, 1 report queries, 2 the rest.

    Flickr authors are assigned at random until each query part holds ~15 % of the photos.
    """
    authors = np.unique(author)
    perm = np.random.default_rng(seed).permutation(authors)
    counts = {a: int((author == a).sum()) for a in authors}
    part = {}
    target = 0.15 * len(author)
    filled = [0, 0]
    for a in perm:
        c = counts[a]
        if filled[0] + c <= target * 1.05 and filled[0] < target:
            part[a] = 0
            filled[0] += c
        elif filled[1] + c <= target * 1.05 and filled[1] < target:
            part[a] = 1
            filled[1] += c
        else:
            part[a] = 2
    return np.array([part[a] for a in author])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--db", default="/tmp/placemine_geoloc_real.duckdb")
    ap.add_argument("--indexed-db", default=None,
                    help="a database where `placemine index` ran over Im2GPS3k (bench/distractors.py --keep): "
                         "copied to --db, which gets the OSV-5M photos and the descriptors; its verified photos "
                         "are the auto answer's instance level")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", dest="json_out", default=None, help="also write the results here")
    args = ap.parse_args()
    if not (IM2GPS / "gps.csv").is_file():
        print(f"skip: {IM2GPS} is absent")
        return

    head = run_started()
    timings: dict = {}
    if args.indexed_db:
        # work on a copy: the indexed database stays as distractors.py left it
        for suffix in ("", ".wal"):
            Path(args.db + suffix).unlink(missing_ok=True)
        shutil.copyfile(args.indexed_db, args.db)
        if Path(args.indexed_db + ".wal").exists():
            shutil.copyfile(args.indexed_db + ".wal", args.db + ".wal")
    store = Store(args.db)
    with timed(timings, "ingest"):
        if not args.indexed_db:  # an indexed database holds Im2GPS3k already (under its own root)
            run_ingest(store, IM2GPS, IngestConfig(gps_csv=str(IM2GPS / "gps.csv")), workers=args.workers)
        have_osv = (OSV / "gps.csv").is_file()
        if have_osv:
            run_ingest(store, OSV, IngestConfig(), workers=args.workers)  # no GPS: never in the database
    with timed(timings, "describe"):
        d = run_describe(store, DescribeConfig(kinds=ALL_KINDS), workers=args.workers)
    print(f"ingest {timings['ingest']['seconds']:.1f} s; describe: {d['described']} photos newly described "
          f"({d['images_per_s']} img/s, all {len(ALL_KINDS)} kinds), {d['skipped']} already done, "
          f"{d['errors']} errors, {timings['describe']['seconds']:.1f} s (load {timings['ingest']['loadavg_start'][0]}"
          f" -> {timings['describe']['loadavg_end'][0]})")

    full, author, root_of = im2gps_photos(store)
    authors = np.unique(author)
    p = author_split(author, args.seed)
    tune_q, rep_q = full.subset(p == 0), full.subset(p == 1)
    links = read_instance_links(store, AutoConfig().instance_min_inliers, read_match_verdicts(store))
    print(f"instance level: {len(links)} photos with a verified collection photo "
          f"(>= {AutoConfig().instance_min_inliers} inliers)" if links else
          "instance level: none (no SIFT index in this database; give --indexed-db): "
          "the auto rows are the scene level alone")
    tune_db, rep_db = full.subset(p == 2), full.subset(p != 1)
    print(f"Im2GPS3k: {len(full)} photos, {len(authors)} authors -> tune queries {len(tune_q)}, "
          f"report queries {len(rep_q)}; tune database {len(tune_db)}, report database {len(rep_db)}")

    # --- tuning on the tune split only
    kmax = 600  # the most neighbours any setting below uses
    kind_sets = [("gist", "tiny", "lab"), ("gist", "tiny", "lab", "texton", "lines"),
                 ("gist_5x5", "tiny", "lab", "texton", "lines")]
    weight_sets = {3: [None, (2, 1, 1), (1, 1, 2)], 5: [None, (2, 1, 1, 1, 1), (2, 1, 2, 1, 1), (1, 1, 2, 0.5, 0.5)]}
    weightings = (("uniform", 0.15), ("distance", 0.05), ("distance", 0.15), ("distance", 0.4))
    loc_grid = [LocateConfig(estimator="mean-shift", k=k, bandwidth_km=bw, weighting=w, tau=tau, refine_km=rf)
                for k, bw, (w, tau), rf in itertools.product(
                    (None, 10, 20, 40, 120), (200, 500, 1000), weightings, (None, 25.0))]
    # the vote: bandwidth and refinement play no part in its answer
    loc_grid += [LocateConfig(estimator="vote", k=k, weighting=w, tau=tau)
                 for k, (w, tau) in itertools.product((None, 45, 120, 300, 600), weightings)]
    # coordinate search: the index settings first (with a few estimators), then the estimator
    probe = [LocateConfig(estimator="mean-shift", k=120, bandwidth_km=200, weighting="uniform"),
             LocateConfig(estimator="mean-shift", k=120, bandwidth_km=500, weighting="distance", tau=0.15),
             LocateConfig()]
    base_cfg = IndexConfig(kinds=("tiny", "lab"), weights=(1.0, 1.0))  # the plain baseline: equal weights
    _, tb = neighbours(tune_db, tune_q.descriptors, base_cfg, 1)
    tune_base = nn1(tune_db, tune_q.lat_deg, tune_q.lon_deg, tb)
    best = None
    n_tried = 0
    cache = {}
    with timed(timings, "tuning"):
        for kinds in kind_sets:
            for w in weight_sets[len(kinds)]:
                icfg = IndexConfig(kinds=kinds, weights=w)
                cache[icfg] = neighbours(tune_db, tune_q.descriptors, icfg, kmax)
                for loc in probe:
                    r = score(tune_db, tune_q.lat_deg, tune_q.lon_deg, *cache[icfg], loc)
                    n_tried += 1
                    if best is None or objective(r, tune_base) > best[0]:
                        best = (objective(r, tune_base), icfg, loc, r)
        for loc in loc_grid:
            r = score(tune_db, tune_q.lat_deg, tune_q.lon_deg, *cache[best[1]], loc)
            n_tried += 1
            if objective(r, tune_base) > best[0]:
                best = (objective(r, tune_base), best[1], loc, r)
        # then the coarse-to-fine mode (a continent-scale cluster first) on the chosen estimator
        for coarse in ((1000.0, 2000.0, 3000.0, 5000.0) if best[2].estimator == "mean-shift" else ()):
            loc = replace(best[2], coarse_km=coarse)
            r = score(tune_db, tune_q.lat_deg, tune_q.lon_deg, *cache[best[1]], loc)
            n_tried += 1
            print(f"  tune split, coarse {coarse:g} km: objective {objective(r, tune_base):.3f} "
                  f"(best so far: {best[0]:.3f}); " + " / ".join(f"{r['within'][str(t)]:.1f}" for t in THRESHOLDS_KM))
            if objective(r, tune_base) > best[0]:
                best = (objective(r, tune_base), best[1], loc, r)
    _, best_icfg, best_loc, best_r = best
    d_icfg = IndexConfig()
    if d_icfg not in cache:
        cache[d_icfg] = neighbours(tune_db, tune_q.descriptors, d_icfg, kmax)
    r_def = score(tune_db, tune_q.lat_deg, tune_q.lon_deg, *cache[d_icfg], LocateConfig())
    print(f"tune split, kNN with the defaults (kinds={','.join(d_icfg.kinds)}, LocateConfig()): objective "
          f"{objective(r_def, tune_base):.3f}; with the chosen settings {best[0]:.3f}")
    tt = timings["tuning"]
    print(f"tuned {n_tried} settings in {tt['seconds']:.0f} s (load {tt['loadavg_start'][0]} -> "
          f"{tt['loadavg_end'][0]}) on the tune split; chosen: "
          f"kinds={','.join(best_icfg.kinds)} weights={best_icfg.weights} k={best_loc.k or 'adaptive'} "
          f"bandwidth={best_loc.bandwidth_km:g} km weighting={best_loc.weighting} tau={best_loc.tau:g} "
          f"refine={best_loc.refine_km} km coarse={best_loc.coarse_km} km "
          f"(tune objective {best[0]:.2f})")

    # --- the 1-NN / kNN rule of the auto answer, on the tune split only (defaults otherwise)
    sweep = {}
    for r_ in (0.0, 0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 1.01):
        cfg = GeolocConfig(auto=replace(AutoConfig(), nn1_ratio=r_))
        rep_, _ = evaluate_split(tune_db, tune_q, cfg, links)
        sweep[r_] = {"objective": objective({"within": rep_["within_km"]["auto"]}, tune_base),
                     "within": rep_["within_km"]["auto"], "within_uncertainty": rep_["within_uncertainty"],
                     "methods_used": rep_["methods_used"]}
    print("auto on the tune split, by nn1_ratio (objective: mean ratio to the baseline at 25-2500 km; "
          f"default {AutoConfig().nn1_ratio}):")
    for r_, v in sweep.items():
        print(f"  {r_:5.2f}: objective {v['objective']:.3f}, " + " / ".join(f"{v['within'][str(t)]:.1f}"
              for t in THRESHOLDS_KM) + f" %, within uncertainty {v['within_uncertainty']:.3f}, "
              f"levels {v['methods_used']}")

    # --- report: chosen settings, fresh queries
    results = {}
    query_sets = [("Im2GPS3k held-out authors", rep_q.descriptors, rep_q.lat_deg, rep_q.lon_deg, rep_q.image_ids)]
    if have_osv:
        gps = {}
        with open(OSV / "gps.csv") as fh:
            for row in csv.DictReader(fh):
                gps[row["file"]] = (float(row["lat_deg"]), float(row["lon_deg"]))
        ids, desc = read_scene_descriptors(store, ALL_KINDS)
        sel = [j for j, i in enumerate(ids) if root_of[int(i)][0] == str(OSV.resolve())
               and root_of[int(i)][1] in gps]
        ll = np.array([gps[root_of[int(ids[j])][1]] for j in sel])
        query_sets.append(("OSV-5M sample (street level)", {k: v[sel] for k, v in desc.items()}, ll[:, 0], ll[:, 1],
                           ids[sel]))
        # the rule the database obeys: photos without GPS are never in it
        assert not np.isin(ids[sel], rep_db.image_ids).any()
    # for comparison only: a random photo split, where an author's other photos (often the
    # same day and place) stay in the database -- closer to a collection's own photos
    # The queries are half of the report authors' photos (never a tuning photo); their other
    # half and every other photo form the database.
    rand_q = np.zeros(len(full), bool)
    rep_rows = np.nonzero(p == 1)[0]
    rand_q[np.random.default_rng(args.seed + 1).choice(rep_rows, size=len(rep_rows) // 2, replace=False)] = True
    rand_db = full.subset(~rand_q)
    query_sets.append(("Im2GPS3k random report photos (authors shared)", full.subset(rand_q).descriptors,
                       full.lat_deg[rand_q], full.lon_deg[rand_q], full.image_ids[rand_q]))
    for name, qd, qlat, qlon, qids in query_sets:
        db = rand_db if name.startswith("Im2GPS3k random") else rep_db
        with timed(timings, f"search {name}") as ts:
            dist, idx = neighbours(db, qd, best_icfg, kmax)
        # the default descriptors' neighbours (the defaults rows; as many as the vote uses)
        k_d = max(kmax, neighbours_for(LocateConfig(), len(db)))
        dist_d, idx_d = (dist, idx) if best_icfg == IndexConfig() and k_d == kmax else \
            neighbours(db, qd, IndexConfig(), k_d)
        t_q = ts["seconds"] / len(qlat)
        _, bidx = neighbours(db, qd, base_cfg, 1)
        ch, ch_med = chance_errors_within(qlat, qlon, db.lat_deg, db.lon_deg)
        rows = {
            "placemine kNN mean-shift (tuned)": score(db, qlat, qlon, dist, idx, best_loc),
            "placemine kNN, im2gps k=120 uniform": score(db, qlat, qlon, dist, idx,
                                                         LocateConfig(estimator="mean-shift", k=120, bandwidth_km=200,
                                                                      weighting="uniform", refine_km=None)),
            f"placemine kNN vote, defaults (k={neighbours_for(LocateConfig(), len(db))})":
                score(db, qlat, qlon, dist_d, idx_d, LocateConfig()),
            f"placemine kNN mean-shift, earlier defaults (k={neighbours_for(LocateConfig(estimator='mean-shift'), len(db))})":
                score(db, qlat, qlon, dist_d, idx_d, EARLIER_LOCATE),
            "placemine 1-NN": nn1(db, qlat, qlon, idx),
            "baseline tiny16+Lab 1-NN": nn1(db, qlat, qlon, bidx),
            "chance": {"within": ch, "median_km": ch_med},
            # the database's geography alone: one answer for every query
            "prior (the database's densest point)": nn1_at(qlat, qlon, *prior_position(db.lat_deg, db.lon_deg)),
        }
        qdb = GeoDatabase(np.asarray(qids, np.int64), np.asarray(qlat, np.float64), np.asarray(qlon, np.float64),
                          np.full(len(qlat), "csv", object), qd)
        autos = {}
        for label, cfg in (("defaults", GeolocConfig()),
                           ("tuned scene settings", GeolocConfig(index=best_icfg, locate=best_loc))):
            rep_, _ = evaluate_split(db, qdb, cfg, links)
            rows[f"placemine auto ({label})"] = {"within": rep_["within_km"]["auto"],
                                                 "median_km": rep_["median_km"]["auto"]}
            autos[label] = {"within_uncertainty": rep_["within_uncertainty"],
                            "median_uncertainty_km": rep_["median_uncertainty_km"],
                            "methods_used": rep_["methods_used"], "calibration": rep_["calibration"]}
        print()
        print(table(f"{name}: {len(qlat)} queries, database {len(db)} ({t_q * 1000:.1f} ms/query search, load "
                    f"{ts['loadavg_start'][0]} -> {ts['loadavg_end'][0]})", rows))
        kn, bl = rows["placemine kNN mean-shift (tuned)"]["within"], rows["baseline tiny16+Lab 1-NN"]["within"]
        beats = {t: kn[str(t)] > bl[str(t)] for t in THRESHOLDS_KM[1:]}
        print("kNN beats the baseline at " + ", ".join(f"{t} km: {'yes' if b else 'NO'}" for t, b in beats.items()))
        for c in ("placemine kNN mean-shift (tuned)", "baseline tiny16+Lab 1-NN"):
            print(f"  {c} / chance at 750 km: {rows[c]['within']['750'] / max(ch['750'], 1e-9):.1f}x")
        au = rows["placemine auto (defaults)"]["within"]
        goals = {"auto_at_least_baseline_every_threshold": all(au[str(t)] >= bl[str(t)] for t in THRESHOLDS_KM),
                 "auto_over_baseline": {str(t): (round(au[str(t)] / bl[str(t)], 3) if bl[str(t)] else None)
                                        for t in THRESHOLDS_KM},
                 "auto_1.5x_baseline_at_200_750_2500": all(au[str(t)] >= 1.5 * bl[str(t)] for t in (200, 750, 2500)),
                 "within_uncertainty_0.45_0.55": bool(0.45 <= (autos["defaults"]["within_uncertainty"] or 0) <= 0.55)}
        for label, a in autos.items():
            print(f"  auto ({label}): within its uncertainty_km {a['within_uncertainty']:.3f} (goal 0.45-0.55), "
                  f"median radius {a['median_uncertainty_km']:.0f} km, levels {a['methods_used']}, "
                  f"calibrated on {a['calibration']['photos']} photos at {a['calibration']['places']} places")
        print("  auto (defaults) / baseline: " + ", ".join(
            f"{t} km {v if v is not None else '-'}x" for t, v in goals["auto_over_baseline"].items())
              + f"; >= baseline everywhere: {goals['auto_at_least_baseline_every_threshold']}; "
              f">= 1.5x at 200/750/2500 km: {goals['auto_1.5x_baseline_at_200_750_2500']}")
        results[name] = {"n": len(qlat), "rows": rows, "beats_baseline_25km_up": beats, "auto": autos,
                         "goals": goals, "ms_per_query_search": round(t_q * 1000, 2)}
    if args.json_out:
        with open(args.json_out, "w") as fh:
            json.dump(run_finished({**head, "settings": {"kinds": best_icfg.kinds, "weights": best_icfg.weights,
                                                         "locate": best_loc.__dict__}, "results": results,
                                          "timings": timings}),
                      fh, indent=1, default=str)
    store.close()


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "2")
    main()
