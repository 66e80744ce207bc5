"""Retrieval quality, pruning and cost on the real mixed collection (226 photos of INDEX.csv).

Prints, measured in one run on the same photos:
* mAP and precision@5 with each photo as a query (place_label as ground truth; photos
  labelled ``geotag_single`` are each their own place, so they are not queries);
* UKBench score (of 4, query included) on ukbench_first56;
* verified-pair recall of ``candidate_pairs`` (the default graph: a budget of 20 pairs per
  photo, see ``index.pairs``) against exhaustive verification
  (ratio test + USAC F, >= 15 inliers, on up to ``--verify-features`` features per photo);
* extract / vocabulary / index build seconds (each with the load average at its start and
  end), query latency, peak memory. pycolmap's ``VisualIndex`` anchor of ``bench/results/anchors.json``
  is shown beside them labelled "cached, other run" (62 other photos): no ratio divides by it.
  The same-photos comparisons are ``retrieval_colmap_anchor.py`` and ``retrieval_anchor62.py``.

    .venv/bin/python bench/retrieval_real.py [--db /tmp/placemine_bench/real_<settings>.duckdb] [--skip-verify]

It builds its database on first use: the 226 photos registered from INDEX.csv, features
(~50 s on 2 cores), an 8,192-word vocabulary (~290 s), then the index; a rerun on the same
``--db`` skips the extraction. ``--skip-verify`` leaves out the exhaustive verification
(25,425 pairs, ~20 min). ``--mAP-only`` reuses the database's vocabulary and index and
measures only the rankings (about 2 minutes).
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.features_common import DATA, MIN_INLIERS, bench_db, index_rows, peak_rss_mb, verify_pair  # noqa: E402
from bench.measure import cached, result_path, run_finished, run_started, timed  # noqa: E402
from index.executor import Executor  # noqa: E402
from index.features import ExtractConfig, read_features, run_extract  # noqa: E402
from index.pair_store import read_candidate_pairs  # noqa: E402
from index.pairs import PairsConfig, run_retrieve  # noqa: E402
from index.retrieval import RetrieveConfig, open_retriever  # noqa: E402
from index.store import Store  # noqa: E402
from index.vocab import run_vocab  # noqa: E402
from index.vocab_settings import VocabConfig  # noqa: E402

UNIQUE = {"geotag_single"}


def fill_images(store: Store, rows: list[dict] | None = None, root: Path = DATA) -> dict[int, str]:
    """Register the photos of ``rows`` (default: all of INDEX.csv; ``relpath`` from ``root``) as
    images 1..n; their labels."""
    rows = index_rows() if rows is None else rows
    if store.count("images") == 0:
        cols = {k: [] for k in ("image_id", "path", "root", "content_hash", "bytes", "width", "height")}
        for i, r in enumerate(rows, start=1):
            b = (Path(root) / r["relpath"]).read_bytes()
            cols["image_id"].append(i)
            cols["path"].append(r["relpath"])
            cols["root"].append(str(root))
            cols["content_hash"].append(hashlib.blake2b(b, digest_size=20).hexdigest() + f"-{i}")
            cols["bytes"].append(len(b))
            cols["width"].append(int(r["width"]))
            cols["height"].append(int(r["height"]))
        store.insert_arrow("images", cols)
    return {i: (r["place_label"] if r["place_label"] not in UNIQUE else f"single_{i}")
            for i, r in enumerate(rows, start=1)}


def average_precision(ranked_relevant: np.ndarray, n_relevant: int) -> float:
    hits = np.cumsum(ranked_relevant)
    prec = hits / np.arange(1, len(ranked_relevant) + 1)
    return float((prec * ranked_relevant).sum() / max(n_relevant, 1))


def ranking_metrics(ids: list[int], labels: dict[int, str], rankings: dict[int, list[int]]) -> dict:
    """mAP, P@5 and UKBench score of per-query rankings (``rankings[i]``: best first).

    The query itself is dropped from its ranking; images a ranking leaves out go last (in id
    order). Photos with no other photo of their place are not queries for mAP / P@5.
    """
    lab = np.array([labels[i] for i in ids])
    aps, p5, uk = [], [], []
    uk_ids = {i for i in ids if labels[i].startswith("ukbench_group")}
    for i in ids:
        got = [j for j in rankings.get(i, []) if j != i]
        seen = set(got)
        got += [j for j in ids if j != i and j not in seen]  # images sharing no word: last
        rel = np.array([labels[j] == labels[i] for j in got], float)
        n_rel = int((lab == labels[i]).sum()) - 1
        if n_rel > 0:
            aps.append(average_precision(rel, n_rel))
            p5.append(rel[:5].mean())
        if i in uk_ids:
            top = [j for j in got if j in uk_ids][:3]
            uk.append(1 + sum(labels[j] == labels[i] for j in top))
    return {"queries": len(aps), "mAP": round(float(np.mean(aps)), 4), "P@5": round(float(np.mean(p5)), 4),
            "ukbench_score": round(float(np.mean(uk)), 3) if uk else None}


def rank_every_photo(retr, k: int | None = None) -> tuple[list[int], dict[int, list[int]], list[float], dict]:
    """Each indexed photo as a query against the rest (itself left out).

    Returns the ids, ``{id: ranked ids}`` (top ``k``; all others when None), the per-query
    latencies in seconds and the timing of the loop (``timing["queries"]``: the per-query
    latencies are taken inside one timed loop, so its load averages are theirs).
    """
    ids = [int(i) for i in retr.ivf.image_ids_]
    retr.prefetch(ids)
    lat, rankings = [], {}
    timing: dict = {}
    with timed(timing, "queries"):
        for i in ids:
            kp, words = retr._get([i])[i]
            t0 = time.perf_counter()
            hits = retr.query(kp, words, k=len(ids) - 1 if k is None else k, exclude_image_id=i,
                              signatures=retr.signatures(i))
            lat.append(time.perf_counter() - t0)
            rankings[i] = [h.image_id for h in hits]
    return ids, rankings, lat, timing


def evaluate(store: Store, labels: dict[int, str], cfg: RetrieveConfig) -> dict:
    ids, rankings, lat, timing = rank_every_photo(open_retriever(store, cfg))
    out = ranking_metrics(ids, labels, rankings)
    out.update({"query_ms_median": round(1000 * float(np.median(lat)), 2),
                "query_ms_p95": round(1000 * float(np.percentile(lat, 95)), 2),
                "queries_loadavg_start": timing["queries"]["loadavg_start"],
                "queries_loadavg_end": timing["queries"]["loadavg_end"]})
    return out


def _verify_task(item):
    a, b, fa, fb = item
    return verify_pair(fa[0], fa[1], fb[0], fb[1])


def exhaustive_verified(store: Store, max_features: int, workers: int) -> set[tuple[int, int]]:
    rng = np.random.default_rng(0)
    feats = {}
    for i, (kp, d) in read_features(store).items():
        if len(kp) > max_features:
            sel = np.sort(rng.choice(len(kp), max_features, replace=False))
            kp, d = kp[sel], d[sel]
        feats[i] = (kp, d)
    ids = sorted(feats)
    items = ((a, b, feats[a], feats[b]) for a, b in itertools.combinations(ids, 2))
    out = set()
    for (a, b, _, _), n in Executor(workers=workers).map(_verify_task, items):
        if isinstance(n, int) and n >= MIN_INLIERS:
            out.add((a, b))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--db", default=bench_db("real"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--verify-features", type=int, default=2048)
    ap.add_argument("--skip-verify", action="store_true")
    ap.add_argument("--mAP-only", dest="map_only", action="store_true",
                    help="rankings only, on the database's existing vocabulary and index")
    ap.add_argument("--out", default=str(result_path("retrieval_real")))
    args = ap.parse_args()
    Path(args.db).parent.mkdir(parents=True, exist_ok=True)
    store = Store(args.db)
    labels = fill_images(store)
    res: dict = {"images": len(labels), **run_started()}
    timing: dict = {}
    res["timing"] = timing
    if args.map_only:
        for name, rc in [("tfidf_only", RetrieveConfig(spatial=False)), ("spatial", RetrieveConfig())]:
            res[name] = evaluate(store, labels, rc)
            print(name, res[name], flush=True)
        store.close()
        print(json.dumps(res, indent=1))
        return
    with timed(timing, "extract"):
        c = run_extract(store, ExtractConfig(), workers=args.workers, progress=False)
    res["extract"] = {k: c[k] for k in ("images", "features", "empty", "errors")}
    res["extract_seconds_this_run"] = round(timing["extract"]["seconds"], 1)
    n_desc = int(store.query_df("SELECT sum(n_features) AS n FROM features")["n"][0])
    res["descriptors"] = n_desc
    with timed(timing, "vocab"):
        v = run_vocab(store, VocabConfig())
    t_vocab = timing["vocab"]["seconds"]
    cfg = RetrieveConfig()
    with timed(timing, "retrieve"):
        r = run_retrieve(store, PairsConfig(retrieval=cfg), progress=False)
    t_retr = timing["retrieve"]["seconds"]
    res["vocab"] = v
    res["retrieve"] = r
    res["build_seconds"] = {"vocab": round(t_vocab, 1), "bow_index": r["bow_seconds"],
                            "vocab_plus_index": round(t_vocab + r["bow_seconds"], 1),
                            "retrieve_all_pairs": round(t_retr, 1)}
    for name, rc in [("tfidf_only", RetrieveConfig(spatial=False)), ("spatial", cfg),
                     ("spatial_qe", RetrieveConfig(query_expansion=True))]:
        res[name] = evaluate(store, labels, rc)
        print(name, res[name], flush=True)
    anchors = json.loads(result_path("anchors").read_text())
    vi = anchors["visual_index_default"]
    res["visual_index_default"] = cached(
        {k: vi[k] for k in ("photos", "descriptors", "num_visual_words", "build_seconds", "mAP")},
        "bench/results/anchors.json visual_index_default (62 other photos)")
    pairs = read_candidate_pairs(store)
    cand = set(zip(pairs["image_id_a"].tolist(), pairs["image_id_b"].tolist(), strict=True))
    n_img = store.count("features")
    res["candidate_pairs"] = len(cand)
    res["pairs_per_image"] = round(len(cand) / n_img, 2)
    res["all_pairs"] = n_img * (n_img - 1) // 2
    if not args.skip_verify:
        with timed(timing, "exhaustive_verify"):
            ver = exhaustive_verified(store, args.verify_features, args.workers)
        res["exhaustive_verify_seconds"] = round(timing["exhaustive_verify"]["seconds"], 1)
        res["verified_pairs"] = len(ver)
        res["verified_recall_k20"] = round(len(ver & cand) / max(1, len(ver)), 4)
        res["pairs_matched_fraction"] = round(len(cand) / res["all_pairs"], 4)
    res["peak_rss_mb"] = round(peak_rss_mb(), 1)
    run_finished(res)
    print(json.dumps(res, indent=1, default=str))
    Path(args.out).write_text(json.dumps(res, indent=2, default=str) + "\n")


if __name__ == "__main__":
    main()
