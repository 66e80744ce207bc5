"""Retrieval settings that transfer: leave-one-set-out top-20 mAP, placemine vs pycolmap, same run.

Issue 38 item 1. Every labelled set of ``../shared/data`` and a synthetic collection, each
scored per set, with pycolmap's vocabulary tree on the same features, words and neighbours:

* ``labelled``: one collection of every photo of ``../shared/data/INDEX.csv`` (226); a *set*
  is a ``dataset`` of it (sceaux_castle, strecha_mvs, ukbench_first56, ...), scored by its
  own photos' queries against the whole collection (the other sets are its distractors);
* ``synthetic``: a collection from :mod:`placemine.synth` (two regions, appearance shared
  between them half the time, varied light), one set; ``synthetic_alike``: eight places of
  one region (one facade style, palette and light: look-alikes), one set;
* ``validation``: ``../shared/data/validation/`` (104 photos, its own collection), a set per
  dataset: **reported beside, never used to choose** (the choice below reads only the sets
  above).

Each collection is indexed as a user's would be, with photos downscaled
(``--max-image-size``, ``--max-features``) so the run fits 2 shared cores: features, a
4,096-word vocabulary and the inverted file are cached in ``--work``
(``/tmp/retrieval-transfer``). Rankings are not: placemine's (every variant) and pycolmap's
are computed by this invocation, so the table's two columns come from one run.

Metric: each photo a query against the rest of its collection, AP of its first 20 results
(:func:`bench.retrieval_unseen.ap_at`: pycolmap's ``VocabTreePairGenerator`` at
``num_images = 21`` lists 20 others), averaged over the set's queries that have another photo
of their place; per set, then the mean over sets and the worst set. Labels that group
unrelated photos (:data:`bench.features_common.NOT_PLACES`: ``geotag_single``, one geotagged
photo each, and ``arezzo_exif_samples``, nine street views of one town, no two of one scene)
are each photo's own place: they are distractors, not queries. ``geotagged_misc`` is made of
them only, so it has no query and is no set of the table (it was the "worst set" at 0.007
when its nine Arezzo views counted as one place: the metric was ill-defined there); its 57
photos stay in the collection as distractors of every other set.

The choice (:func:`choose`): for each tuning set S, the variant best on the *other* tuning
sets (leximin: the highest worst set, then the next worst, ...) is scored on S: the
leave-one-set-out figure. The default is the variant that is leximin-best over all tuning
sets among those that hurt no set by more than 0.05 AP against ``--baseline`` (a variant
that helps the mean and hurts one set by more than that is a regression).

    nice .venv/bin/python bench/retrieval_transfer.py [--variants NAME ... | all] [--no-anchor]
        [--out bench/results/retrieval_transfer.json]
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import multiprocessing
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.features_common import DATA, NOT_PLACES, index_rows  # noqa: E402
from bench.measure import result_path, run_started, timed, write_report  # noqa: E402
from bench.retrieval_real import fill_images  # noqa: E402
from bench.retrieval_unseen import TOP, ap_at, placemine_rankings  # noqa: E402

COLLECTIONS = ("labelled", "synthetic", "synthetic_alike", "validation")
REPORT_ONLY = {"validation"}
MAX_REGRESSION_AP = 0.05
# the variants of the reported run (bench/README.md); the others were measured without the anchor
DEFAULT_RUN = ("verified", "verified_burst8", "verified_qe", "verified_qe_burst8")
SYNTH = {"synthetic": dict(places=6, per_place=8, regions=2, appearance_overlap=0.5, distractors=6, seed=38),
         # every place in one region: facades of one style, palette and lighting (look-alikes)
         "synthetic_alike": dict(places=8, per_place=6, regions=1, distractors=6, seed=39)}


def collection_rows(name: str, work: Path) -> tuple[list[dict], Path]:
    """Rows (``relpath`` from the returned root, ``place_label``, ``dataset``, ``width``, ``height``)."""
    if name == "labelled":
        return index_rows(), DATA
    if name == "validation":
        with open(DATA / "validation" / "INDEX.csv", newline="") as fh:
            return list(csv.DictReader(fh)), DATA / "validation"
    if name in SYNTH:
        from placemine.synth import SynthConfig, generate, read_ground_truth

        out = work / ("synth" if name == "synthetic" else name)
        cfg = SynthConfig(**SYNTH[name])
        if not (out / "ground_truth.json").exists():
            generate(out, cfg, workers=2)
        gt = read_ground_truth(out)
        rows = [{"relpath": p, "place_label": rec["place"] or "geotag_single", "dataset": name,
                 "width": cfg.width, "height": cfg.height} for p, rec in gt["photos"].items()]
        return rows, out
    raise ValueError(f"unknown collection {name!r}")


def prepare(name: str, work: Path, extract, words: int, workers: int) -> tuple[str, dict[int, str], dict[int, str]]:
    """The collection's database (features, vocabulary, inverted file); labels and sets by image id."""
    from index.bow import run_bow
    from index.features import run_extract
    from index.store import Store
    from index.vocab import has_vocabulary, read_vocabulary, run_vocab
    from index.vocab_settings import VocabConfig

    rows, root = collection_rows(name, work)
    db = str(work / f"{name}_{extract.max_image_size}_{extract.max_features}_{words}.duckdb")
    store = Store(db)
    try:
        fill_images(store, rows, root)
        run_extract(store, extract, workers=workers, progress=False)
        if not has_vocabulary(store):
            run_vocab(store, VocabConfig(n_words=words), progress=False)
        if store.count("bow_images") == 0:
            run_bow(store, read_vocabulary(store))
    finally:
        store.close()
    labels = place_labels(rows)
    sets = {i: r["dataset"] for i, r in enumerate(rows, start=1)}
    return db, labels, sets


def place_labels(rows: list[dict]) -> dict[int, str]:
    """Place label of each image id (1..n in ``rows`` order); a label of
    :data:`~bench.features_common.NOT_PLACES` (unrelated photos under one name) becomes the
    photo's own (``single_<id>``), so it is a distractor and not a query."""
    return {i: (r["place_label"] if r["place_label"] not in NOT_PLACES else f"single_{i}")
            for i, r in enumerate(rows, start=1)}


def sets_without_queries(labels: dict[int, str], sets: dict[int, str]) -> list[str]:
    """Sets none of whose photos has another photo of its place (no AP is defined for them)."""
    count: dict[str, int] = {}
    for lab in labels.values():
        count[lab] = count.get(lab, 0) + 1
    with_queries = {sets[i] for i, lab in labels.items() if count[lab] >= 2}
    return sorted(set(sets.values()) - with_queries)


def per_set_ap(labels: dict[int, str], sets: dict[int, str], rankings: dict[int, list[int]]) -> dict[str, float]:
    """Top-20 mAP of each set's queries (those with another photo of their place)."""
    count: dict[str, int] = {}
    for lab in labels.values():
        count[lab] = count.get(lab, 0) + 1
    aps: dict[str, list[float]] = {}
    for i, lab in labels.items():
        if count[lab] < 2:
            continue
        got = [j for j in rankings.get(i, []) if j != i][:TOP]
        rel = np.array([labels[j] == lab for j in got], float)
        aps.setdefault(sets[i], []).append(ap_at(rel, count[lab] - 1, TOP))
    return {s: round(float(np.mean(v)), 4) for s, v in sorted(aps.items())}


def anchor_rankings(db: str, words: int, iterations: int, rounds: int) -> tuple[dict, dict]:
    """pycolmap's rankings on the collection's features, computed now (never read from a file)."""
    from bench.retrieval_unseen import anchor_rankings as ranked

    return ranked(db, words, iterations, rounds, 2)


def variants() -> dict:
    """The candidate retrieval settings; ``before`` is the re-rank before issue 38.

    Each pins every option it is about (not the current defaults), so a change of default
    leaves the variants' meaning alone. Measured on the labelled collection and left out of
    the default run (bench/README.md): 8 verified inliers instead of 12 (with
    ``verified_only``: within 0.005 AP of 12 on every set), grid cells of 0.02 and 0.05 of the
    extent (0.02: 0.074 below ``before`` on the lightglue set, a regression) and
    ``verified_only`` (0.072 below on bundler_ET).
    """
    from index.retrieval import RetrieveConfig

    base = dataclasses.replace(RetrieveConfig(), fusion="logistic", inlier_spread=0.0, query_expansion=False,
                               qe_top=5, max_word_occurrence=4)
    verified = dataclasses.replace(base, fusion="verified")
    qe = dataclasses.replace(verified, query_expansion=True)
    return {"before": base,
            "verified": verified,
            "verified_spread0.005": dataclasses.replace(verified, inlier_spread=0.005),
            "verified_spread0.01": dataclasses.replace(verified, inlier_spread=0.01),
            "verified_burst2": dataclasses.replace(verified, max_word_occurrence=2),
            "verified_burst8": dataclasses.replace(verified, max_word_occurrence=8),
            "verified_qe": qe,
            "verified_qe3": dataclasses.replace(qe, qe_top=3),
            "verified_qe_spread0.005": dataclasses.replace(qe, inlier_spread=0.005),
            "verified_burst16": dataclasses.replace(verified, max_word_occurrence=16),
            "verified_qe_burst8": dataclasses.replace(qe, max_word_occurrence=8),
            "verified_qe_burst16": dataclasses.replace(qe, max_word_occurrence=16)}


def leximin_key(per_set: dict[str, float], sets: list[str]) -> tuple:
    """Sort key, larger is better: the worst set's AP, then the next worst's, ..."""
    return tuple(sorted(per_set[s] for s in sets))


# variants that may not become the default whatever their AP, and why (not a tuning choice)
INELIGIBLE = {
    name: "max_word_occurrence 8 breaks the retrieve stage's resumed == fresh match graph "
          "(tests/index/test_retrieval.py::test_retrieve_resumes_without_duplicates: one pair "
          "of 60 differs; the spatial check's inliers are not symmetric in the two photos, which "
          "the lists' reverse entries assume)"
    for name in ("verified_burst8", "verified_qe_burst8", "verified_burst16", "verified_qe_burst16")}


def meets_requirements(name: str, cfg) -> bool:
    """Issue 38's rule, not a tuning choice: every verified hit ranks above every unverified
    one (the ``verified`` fusions); only such variants, and none of :data:`INELIGIBLE`, may
    become the default."""
    return cfg.fusion in ("verified", "verified_only") and name not in INELIGIBLE


def choose(table: dict[str, dict[str, float]], tuning: list[str], baseline: str,
           eligible: list[str] | None = None) -> dict:
    """Leave-one-set-out choice and the default, from ``table[variant][set]`` (tuning sets only).

    Ties go to the variant listed first (the simpler setting).

    Returns
    -------
    dict
        ``loso``: per held-out set the variant chosen on the others and its AP there, with
        their mean and worst; ``default``: the leximin-best of ``eligible`` (default every
        variant) over every tuning set among those within :data:`MAX_REGRESSION_AP` of
        ``baseline`` on each set; ``regressions``: variants that beat the baseline's mean but
        lose more than that on some set.
    """
    names = list(table)
    eligible = [n for n in names if eligible is None or n in eligible]
    order = {n: -k for k, n in enumerate(names)}
    loso = {}
    for s in tuning:
        others = [t for t in tuning if t != s]
        best = max(eligible, key=lambda n: (leximin_key(table[n], others), order[n]))
        loso[s] = {"chosen": best, "AP": table[best][s]}
    b = table[baseline]
    mean = {n: float(np.mean([table[n][s] for s in tuning])) for n in names}
    ok = [n for n in names if all(table[n][s] >= b[s] - MAX_REGRESSION_AP for s in tuning)]
    regressions = {n: {s: round(table[n][s] - b[s], 4) for s in tuning if table[n][s] < b[s] - MAX_REGRESSION_AP}
                   for n in names if n not in ok and mean[n] > mean[baseline]}
    worse = {n: {s: round(table[n][s] - b[s], 4) for s in tuning if table[n][s] < b[s] - MAX_REGRESSION_AP}
             for n in names if n not in ok}
    default = max([n for n in ok if n in eligible] or eligible,
                  key=lambda n: (leximin_key(table[n], tuning), order[n]))
    aps = [v["AP"] for v in loso.values()]
    return {"loso": loso, "loso_mean": round(float(np.mean(aps)), 4), "loso_worst": round(float(min(aps)), 4),
            "default": default, "eligible": eligible, "regressions": regressions,
            "losing_over_0.05_on_a_set": worse,
            "mean_by_variant": {n: round(m, 4) for n, m in mean.items()},
            "worst_by_variant": {n: round(min(table[n][s] for s in tuning), 4) for n in names}}


def main() -> None:
    from index.features import ExtractConfig

    ap = argparse.ArgumentParser()
    ap.add_argument("--collections", nargs="+", default=list(COLLECTIONS), choices=COLLECTIONS)
    ap.add_argument("--variants", nargs="+", default=list(DEFAULT_RUN),
                    help="names from variants() (default: the last reported run's; 'all' for every one)")
    ap.add_argument("--baseline", default="verified", help="the variant regressions are measured against "
                                                           "(default: the defaults before issue 38)")
    ap.add_argument("--no-anchor", action="store_true")
    ap.add_argument("--words", type=int, default=4096, help="words of both vocabularies")
    ap.add_argument("--iterations", type=int, default=10, help="pycolmap VisualIndex build iterations")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--max-image-size", type=int, default=1024)
    ap.add_argument("--max-features", type=int, default=4096)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--work", default="/tmp/retrieval-transfer")
    ap.add_argument("--out", default=str(result_path("retrieval_transfer")))
    ap.add_argument("--rechoose", default=None, metavar="RESULT_JSON",
                    help="recompute the choice from a result's figures (no measuring) and write it to --out")
    args = ap.parse_args()
    if args.rechoose:
        return rechoose(args.rechoose, args.baseline, args.out)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    extract = ExtractConfig(max_image_size=args.max_image_size, max_features=args.max_features)
    vs = variants()
    names = list(vs) if args.variants == ["all"] else args.variants
    if args.baseline not in names:
        names = [args.baseline, *names]
    res: dict = {**run_started(), "metric": f"mAP of the top-{TOP} list, per set",
                 "features": {"max_image_size": extract.max_image_size, "max_features": extract.max_features},
                 "words": args.words, "collections": {}}
    table: dict[str, dict[str, float]] = {n: {} for n in names}
    anchor: dict[str, float] = {}
    report_only: dict[str, dict[str, float]] = {n: {} for n in [*names, "pycolmap"]}
    outs: dict[str, dict] = {}
    dbs: dict[str, tuple] = {}
    for c in args.collections:
        outs[c] = res["collections"][c] = {}
        with timed(outs[c], "prepare"):
            dbs[c] = prepare(c, work, extract, args.words, args.workers)
        outs[c]["photos"] = len(dbs[c][1])
        outs[c]["sets_without_queries"] = sets_without_queries(dbs[c][1], dbs[c][2])
    # pycolmap's vocabulary trees are built in a second process while placemine's variants
    # are ranked here: one invocation, both read the databases' features (read-only)
    pool = None if args.no_anchor else ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))
    pending = {} if pool is None else {c: pool.submit(anchor_rankings, dbs[c][0], args.words, args.iterations,
                                                      args.rounds) for c in args.collections}
    for c in args.collections:
        db, labels, sets = dbs[c]
        for n in names:
            rk, info = placemine_rankings(db, vs[n])
            outs[c][n] = {"per_set": per_set_ap(labels, sets, rk), **info}
            (report_only if c in REPORT_ONLY else table)[n].update(outs[c][n]["per_set"])
            print(c, n, outs[c][n], flush=True)
    for c, fut in pending.items():
        db, labels, sets = dbs[c]
        rk, info = fut.result()
        outs[c]["pycolmap"] = {"per_set": per_set_ap(labels, sets, rk), "measured": "this run", **info}
        (report_only["pycolmap"] if c in REPORT_ONLY else anchor).update(outs[c]["pycolmap"]["per_set"])
        print(c, "pycolmap", outs[c]["pycolmap"]["per_set"], flush=True)
    if pool is not None:
        pool.shutdown()
    conclude(res, table, anchor, report_only, names, args.baseline)
    write_report(res, args.out)


def conclude(res: dict, table: dict, anchor: dict, report_only: dict, names: list[str], baseline: str) -> None:
    """The choice, the summary and the per-set table of a run's figures, into ``res``."""
    from index.retrieval import RetrieveConfig

    vs = variants()
    tuning = sorted(table[baseline])
    res["retrieve_config_default_is"] = [n for n in names if vs[n] == RetrieveConfig()]
    if tuning:
        res["tuning_sets"] = tuning
        res["choice"] = choose(table, tuning, baseline, [n for n in names if meets_requirements(n, vs[n])])
        res["choice"]["ineligible"] = {n: INELIGIBLE[n] for n in names if n in INELIGIBLE}
        d = res["choice"]["default"]
        res["summary"] = {"placemine_" + n: {"mean": round(float(np.mean([table[n][s] for s in tuning])), 4),
                                             "worst": round(min(table[n][s] for s in tuning), 4),
                                             "worst_set": min(tuning, key=lambda s: table[n][s])}
                          for n in dict.fromkeys([baseline, d])}
        res["summary"]["placemine_leave_one_set_out"] = {
            "mean": res["choice"]["loso_mean"], "worst": res["choice"]["loso_worst"],
            "worst_set": min(tuning, key=lambda s: res["choice"]["loso"][s]["AP"])}
        if anchor:
            res["summary"]["pycolmap"] = {"mean": round(float(np.mean([anchor[s] for s in tuning])), 4),
                                          "worst": round(min(anchor[s] for s in tuning), 4),
                                          "worst_set": min(tuning, key=lambda s: anchor[s])}
        res["per_set"] = {s: {**{n: table[n][s] for n in names}, **({"pycolmap": anchor[s]} if anchor else {})}
                          for s in tuning}
    if any(report_only[baseline].values()):
        res["validation_report_only"] = {n: {"per_set": v, "mean": round(float(np.mean(list(v.values()))), 4),
                                             "worst": round(min(v.values()), 4)}
                                         for n, v in report_only.items() if v}


def rechoose(path: str, baseline: str, out: str) -> None:
    """The choice again from a run's stored per-set figures (nothing re-measured), after a
    change of eligibility (:data:`INELIGIBLE`) or of the code's defaults; says so in the file."""
    import json
    import time

    res = json.loads(Path(path).read_text())
    table: dict = {}
    anchor: dict = {}
    report_only: dict = {}
    for c, o in res["collections"].items():
        for n, v in o.items():
            if isinstance(v, dict) and "per_set" in v:
                if c in REPORT_ONLY:
                    report_only.setdefault(n, {}).update(v["per_set"])
                else:
                    (anchor if n == "pycolmap" else table.setdefault(n, {})).update(v["per_set"])
    conclude(res, table, anchor, report_only, list(table), baseline)
    res["rechosen"] = {"at": time.strftime("%Y-%m-%d %H:%M:%S"), "from": str(path),
                       "note": "choice, summary and default recomputed from this run's figures"}
    Path(out).write_text(json.dumps(res, indent=2, default=str))
    print(json.dumps({k: res[k] for k in ("summary", "rechosen")}, indent=2))


if __name__ == "__main__":
    main()
