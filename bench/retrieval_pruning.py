"""Pruning benchmark (issue 3, benchmark 2): verified-pair recall of ``candidate_pairs``.

For one collection (``--set synth``: a synthetic collection of 310 photos; ``--set real``: the
226 photos of ``../shared/data/INDEX.csv``; ``--set validation``: the 104 photos of
``../shared/data/validation/INDEX.csv``, reporting only) this

1. ``verify`` -- matches and verifies EVERY pair with the sfm package's verifier
   (``sfm.match.match_pair``: RootSIFT mutual ratio test + pycolmap two-view geometry,
   >= 15 inliers) on each image's ``--verify-features`` largest-scale features (default
   2,048; all of them costs ~4x more), over ``index.executor.Executor`` workers. The
   result (one line per pair: a, b, n_putative, n_inliers, verified) is appended to
   ``/tmp/placemine_bench/<set>_<key>_exhaustive.tsv`` as pairs finish, so an interrupted
   run resumes where it stopped. ``<key>`` hashes what verification depends on (the
   extraction settings and feature counts, ``MatchConfig``, the features per image), so a
   new extractor or matcher starts a new ground truth rather than mixing two;
2. ``eval`` -- builds the vocabulary and the match graphs -- the old default (union of the
   top-20 lists), the new default (budgeted selection of 20 pairs per image from top-40
   lists with 2-hop expansion, :func:`index.pair_select.select_pairs`) and variants -- and prints
   the fraction of exhaustively verified pairs each contains, against the pairs per image
   matched, with ``run_retrieve``'s wall and CPU seconds and the load average. With
   ``--pairs stratified`` ground truth, the graphs' pairs outside the plan are verified
   first (``--no-extend`` skips it) and join the enumerated stratum.

On the synthetic set the verified pairs between photos of different places are printed
apart: ``recall_same_place_known`` is the recall of the others. (Before the verifier's
a-contrario test, 1,069 of 5,416 verified pairs were such pairs at 15-17 inliers, chance fits
on repeated texture; 206 remain.)

    .venv/bin/python bench/retrieval_pruning.py --set synth --stage all
    .venv/bin/python bench/retrieval_pruning.py --set real --stage verify   # ~30 min on 2 cores

The collection's database is ``/tmp/placemine_bench/<set>_<extraction settings>.duckdb``
(``bench.features_common.bench_db``). The ground truth (``<set>_<key>_exhaustive.tsv`` and,
when stratified, ``.plan.json``) is kept, so a rerun only verifies what is new:

    .venv/bin/python bench/retrieval_pruning.py --set synth --pairs stratified --stage eval
    .venv/bin/python bench/retrieval_pruning.py --set real --pairs stratified --stage eval
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.features_common import BENCH as _BENCH_DIR  # noqa: E402
from bench.features_common import bench_db  # noqa: E402
from bench.measure import result_path, timed  # noqa: E402
from index.executor import Executor, TaskError  # noqa: E402
from index.store import Store  # noqa: E402

BENCH = _BENCH_DIR
SYNTH_DIR = BENCH / "synth310"
SYNTH_CFG = dict(places=10, per_place=30, regions=3, distractors=10, width=640, height=480, seed=0)

# --- the worker task: features come from memory-mapped .npy files, not from the pickled item ---

_FEATS: dict = {}


def _load_cache(prefix: str):
    got = _FEATS.get(prefix)
    if got is None:
        z = {k: np.load(f"{prefix}_{k}.npy", mmap_mode="r") for k in ("ids", "off", "kp", "desc", "cam")}
        slot = {int(i): j for j, i in enumerate(z["ids"])}
        got = _FEATS[prefix] = (z, slot)
    return got


def _verify_task(item: tuple[str, int, int]) -> tuple[int, int]:
    from sfm.colmap import CameraSpec
    from sfm.match import MatchConfig, match_pair

    prefix, a, b = item
    z, slot = _load_cache(prefix)
    out = []
    for i in (a, b):
        j = slot[i]
        s, e = int(z["off"][j]), int(z["off"][j + 1])
        w, h, f = z["cam"][j]
        out.append((np.asarray(z["kp"][s:e]), np.asarray(z["desc"][s:e]),
                    CameraSpec(int(w), int(h), None if not np.isfinite(f) or f <= 0 else float(f))))
    (ka, da, ca), (kb, db, cb) = out
    r = match_pair(ka, da, kb, db, (ca, cb), MatchConfig())
    return int(r["n_putative"]), int(r["n_inliers"]) if r["verified"] else 0


def dump_features(store: Store, prefix: str, max_features: int) -> list[int]:
    """Write the collection's features and camera sizes to ``prefix_*.npy`` (for the workers).

    At most ``max_features`` per image are kept, the largest-scale ones (COLMAP's choice when
    it caps features; large-scale SIFT is the most repeatable): brute-force matching cost
    grows with the product of the two images' feature counts.
    """
    from index.features import iter_features

    imgs = store.query_df("SELECT image_id, width, height, focal_px FROM images ORDER BY image_id")
    focal = np.ma.filled(np.ma.asarray(imgs["focal_px"], np.float64), np.nan)  # NULL -> nan
    cam = {int(i): (w, h, f) for i, w, h, f in zip(imgs["image_id"], imgs["width"], imgs["height"], focal,
                                                    strict=True)}
    ids, kps, descs = [], [], []
    for i, kp, d in iter_features(store):
        if len(kp) > max_features:
            sel = np.sort(np.argsort(-kp[:, 2], kind="stable")[:max_features])
            kp, d = kp[sel], d[sel]
        ids.append(i)
        kps.append(kp)
        descs.append(d)
    off = np.zeros(len(ids) + 1, np.int64)
    np.cumsum([len(k) for k in kps], out=off[1:])
    np.save(f"{prefix}_ids.npy", np.array(ids, np.int64))
    np.save(f"{prefix}_off.npy", off)
    np.save(f"{prefix}_kp.npy", np.concatenate(kps).astype(np.float32))
    np.save(f"{prefix}_desc.npy", np.concatenate(descs).astype(np.uint8))
    np.save(f"{prefix}_cam.npy", np.array([cam[i] for i in ids], np.float64))
    return ids


def _done_pairs(tsv: Path) -> set[tuple[int, int]]:
    done = set()
    if tsv.exists():
        for line in tsv.read_text().splitlines():
            f = line.split("\t")
            if len(f) == 5:  # a line cut by an interruption is redone
                done.add((int(f[0]), int(f[1])))
    return done


def exhaustive(prefix: str, ids: list[int], tsv: Path, workers: int,
               pairs: list[tuple[int, int]] | None = None) -> dict:
    """Verify every pair (or the given ones) not yet in ``tsv`` (appending); the counts."""
    done = _done_pairs(tsv)
    if pairs is None:
        pairs = list(itertools.combinations(sorted(ids), 2))
    todo = [(prefix, a, b) for a, b in pairs if (a, b) not in done]
    print(f"verify: {len(done)} pairs done before, {len(todo)} to verify", flush=True)
    t0 = time.perf_counter()
    n = 0
    timing: dict = {}
    with timed(timing, "verify"), open(tsv, "a") as fh:
        for (_, a, b), res in Executor(workers=workers).map(_verify_task, todo):
            if isinstance(res, TaskError):
                print(f"pair {a} {b} failed: {res.message}", flush=True)
                continue
            fh.write(f"{a}\t{b}\t{res[0]}\t{res[1]}\t{int(res[1] >= 15)}\n")
            n += 1
            if n % 2000 == 0:
                fh.flush()
                el = time.perf_counter() - t0  # progress only; the figure is the timed block's
                print(f"  {n}/{len(todo)} pairs, {el:.0f} s ({1000 * el / n:.1f} ms/pair)", flush=True)
    v = timing["verify"]
    return {"pairs_verified_now": n, "seconds_now": round(v["seconds"], 1), "loadavg_start": v["loadavg_start"],
            "loadavg_end": v["loadavg_end"]}


def read_verified(tsv: Path) -> tuple[dict[tuple[int, int], int], set[tuple[int, int]]]:
    """Verified pairs ``{(a, b): n_inliers}`` and the set of pairs tried."""
    ver, tried = {}, set()
    for line in tsv.read_text().splitlines():
        f = line.split("\t")
        if len(f) != 5:
            continue
        a, b = int(f[0]), int(f[1])
        tried.add((a, b))
        if f[4] == "1":
            ver[(a, b)] = int(f[3])
    return ver, tried


def stratified_plan(store: Store, ids: list[int], tsv: Path, k_plan: int, n_sample: int, seed: int = 0) -> dict:
    """Pairs to verify when exhaustive verification costs too much here.

    Stratum E (enumerated, every pair verified): the pairs already verified in ``tsv`` plus
    every pair of the symmetrised top-``k_plan`` retrieval lists (k_plan above every k
    evaluated, so each evaluated graph lies inside E). Stratum R (the rest): a uniform random
    sample of ``n_sample`` pairs, whose verified fraction estimates the verified pairs that E
    misses. Written to ``tsv.with_suffix('.plan.json')``.
    """
    from index.pair_select import symmetrize
    from index.retrieval import RetrieveConfig, open_retriever

    retr = open_retriever(store, RetrieveConfig(k=k_plan))
    rids = [int(i) for i in retr.ivf.image_ids_]
    retr.prefetch(rids)
    qa, qb = [], []
    for i in rids:
        kp, words = retr._get([i])[i]
        for h in retr.query(kp, words, k=k_plan, exclude_image_id=i, signatures=retr.signatures(i)):
            qa.append(i)
            qb.append(h.image_id)
    a, b, _, _ = symmetrize(np.array(qa), np.array(qb), np.zeros(len(qa)), np.ones(len(qa)))
    enum = set(zip(a.tolist(), b.tolist(), strict=True)) | _done_pairs(tsv)
    rest = [p for p in itertools.combinations(sorted(ids), 2) if p not in enum]
    rng = np.random.default_rng(seed)
    sample = [rest[j] for j in sorted(rng.choice(len(rest), min(n_sample, len(rest)), replace=False))]
    plan = {"k_plan": k_plan, "enumerated": sorted(enum), "rest_size": len(rest), "sample": sample}
    tsv.with_suffix(".plan.json").write_text(json.dumps(plan))
    return plan


def oracle_recall(ver: dict[tuple[int, int], int], k: int) -> tuple[float, float]:
    """Recall and pairs/image of the best possible top-k lists (each image's k most-inlier
    verified neighbours, symmetrised): the ceiling of any top-k match graph."""
    nb: dict[int, list[tuple[int, int]]] = {}
    for (a, b), n in ver.items():
        nb.setdefault(a, []).append((n, b))
        nb.setdefault(b, []).append((n, a))
    got = set()
    for a, lst in nb.items():
        for _, b in sorted(lst, reverse=True)[:k]:
            got.add((min(a, b), max(a, b)))
    return len(got) / max(1, len(ver)), len(got)


# --- collections -------------------------------------------------------------------------------


def ground_truth_key(store: Store, verify_features: int) -> str:
    """Short hash of what the exhaustive verification depends on: the collection's features
    (extraction settings and counts), the verifier's settings and the features per image.

    The ground-truth files are named by it, so a change of extractor or matcher starts a new
    ground truth instead of mixing pairs verified by two versions.
    """
    import dataclasses

    from index.retrieval import collection_extract_config
    from index.store import config_hash
    from sfm.match import MatchConfig

    n = store.query_df("SELECT count(*) AS n, sum(n_features) AS f FROM features")
    return config_hash({"extract": dataclasses.asdict(collection_extract_config(store)),
                        "features": [int(n["n"][0]), int(n["f"][0] or 0)],
                        "match": dataclasses.asdict(MatchConfig()), "verify_features": verify_features})[:10]


def open_set(name: str, workers: int, db: str | None = None) -> tuple[Store, dict]:
    from index.features import ExtractConfig, run_extract

    BENCH.mkdir(parents=True, exist_ok=True)
    info: dict = {"set": name}
    if name == "real":
        from bench.retrieval_real import fill_images

        store = Store(db or bench_db("real"))
        fill_images(store)
    elif name == "validation":
        from bench.retrieval_real import fill_images
        from bench.retrieval_unseen import set_rows

        store = Store(db or bench_db("validation"))
        fill_images(store, set_rows("validation"))
    else:
        from index.ingest import run_ingest
        from placemine.synth import SynthConfig, generate

        if not (SYNTH_DIR / "ground_truth.json").exists():
            with timed(info, "generate"):
                generate(SYNTH_DIR, SynthConfig(**SYNTH_CFG), workers=workers)
            info["generate_seconds"] = round(info["generate"]["seconds"], 1)
        store = Store(db or bench_db("synth"))
        if store.count("images") == 0:
            run_ingest(store, str(SYNTH_DIR))
    with timed(info, "extract_timing"):
        info["extract"] = run_extract(store, ExtractConfig(), workers=workers, progress=False)
    info["extract_seconds_this_run"] = round(info["extract_timing"]["seconds"], 1)
    info["images"] = store.count("features")
    info["descriptors"] = int(store.query_df("SELECT sum(n_features) AS n FROM features")["n"][0])
    return store, info


def recall_estimate(ver: dict[tuple[int, int], int], cand: set[tuple[int, int]], strata: dict | None) -> dict:
    """Verified-pair recall of ``cand``: exact after exhaustive verification, else the
    stratified estimate (E enumerated, R sampled uniformly; see :func:`stratified_plan`) with
    a 95 % lower bound from the Clopper-Pearson upper bound of R's verified fraction."""
    if strata is None:
        hit = sum(q in cand for q in ver)
        return {"verified_pairs": len(ver), "recall": round(hit / max(1, len(ver)), 4)}
    from scipy.stats import beta

    enum, sample, rest = strata["enumerated"], strata["sample"], strata["rest_size"]
    v_e = [q for q in ver if q in enum]
    v_s = [q for q in sample if q in ver]
    w = rest / max(1, len(sample))
    hit = sum(q in cand for q in v_e) + w * sum(q in cand for q in v_s)
    v_total = len(v_e) + w * len(v_s)
    p_hi = float(beta.ppf(0.975, len(v_s) + 1, len(sample) - len(v_s))) if len(sample) > len(v_s) else 1.0
    v_hi = len(v_e) + rest * p_hi
    return {"verified_enumerated": len(v_e), "sample_pairs": len(sample), "sample_verified": len(v_s),
            "rest_pairs": rest, "verified_pairs_est": round(v_total, 1),
            "recall": round(hit / max(1e-9, v_total), 4),
            "recall_lower_95": round(sum(q in cand for q in v_e) / max(1e-9, v_hi), 4)}


def build_graphs(store: Store, ks: list[int], budgets: tuple[float, ...] = (20.0,), **retr_kw) -> list[dict]:
    """The match graphs compared, each ``{"row": settings, "cand": set of pairs}``.

    ``run_retrieve`` (the product path, timed) writes ``candidate_pairs`` twice: the old
    default (``selection='topk'``, k = 20) and the new default (budgeted selection with 2-hop
    expansion, k = 20). The other graphs come from the same per-image lists (a top-k list is
    a prefix of the top-max(k) list) through the same :func:`index.pair_select.symmetrize`,
    :func:`index.pair_select.budget_mask` and :func:`index.pair_select.select_pairs`, each checked
    against the table where the product wrote the same graph.
    """
    import resource

    from index.pair_select import PairRule, budget_mask, select_pairs, symmetrize
    from index.pair_store import read_candidate_pairs
    from index.pairs import PairsConfig, run_retrieve
    from index.retrieval import RetrieveConfig, open_retriever

    def as_set(p):
        return set(zip(p["image_id_a"].tolist(), p["image_id_b"].tolist(), strict=True))

    def cpu():
        r = resource.getrusage(resource.RUSAGE_SELF)
        return r.ru_utime + r.ru_stime

    n_img = store.count("features")
    tables, timing = {}, {}
    for name, cfg in [("topk20", PairsConfig(k=20, selection="topk", retrieval=RetrieveConfig(**retr_kw))),
                      ("budget20", PairsConfig(k=20, retrieval=RetrieveConfig(**retr_kw)))]:
        t: dict = {}
        with timed(t, "run_retrieve"):
            c0 = cpu()
            r = run_retrieve(store, cfg, progress=False)
            c1 = cpu()
        timing[name] = {"run_retrieve_seconds": round(t["run_retrieve"]["seconds"], 1),
                        "run_retrieve_cpu_seconds": round(c1 - c0, 1),
                        "loadavg_start": t["run_retrieve"]["loadavg_start"],
                        "loadavg_end": t["run_retrieve"]["loadavg_end"],
                        "query_ms_mean": r.get("query_ms_mean")}
        tables[name] = as_set(read_candidate_pairs(store))
        print(name, r, flush=True)
    max_k = max(max(ks), 40)
    retr = open_retriever(store, RetrieveConfig(k=max_k, **retr_kw))
    ids = [int(i) for i in retr.ivf.image_ids_]
    retr.prefetch(ids)
    lists = {}
    for i in ids:
        kp, words = retr._get([i])[i]
        lists[i] = retr.query(kp, words, k=max_k, exclude_image_id=i, signatures=retr.signatures(i))

    def sym(k):
        qa = [i for i in ids for _ in lists[i][:k]]
        qb = [h.image_id for i in ids for h in lists[i][:k]]
        qs = [h.score for i in ids for h in lists[i][:k]]
        qr = [r_ for i in ids for r_ in range(1, len(lists[i][:k]) + 1)]
        return symmetrize(np.array(qa), np.array(qb), np.array(qs), np.array(qr))

    out = []
    for k, budget in [(k, None) for k in ks] + [(max(ks), b) for b in budgets]:
        a, b, sc, rk = sym(k)
        keep = budget_mask(sc, rk, n_img, budget)
        cand = set(zip(a[keep].tolist(), b[keep].tolist(), strict=True))
        row = {"selection": "topk", "k": k, "max_pairs_per_image": budget, **retr_kw}
        if k == 20 and budget is None:
            row.update(timing["topk20"], old_default=True, same_as_candidate_pairs_table=cand == tables["topk20"])
        out.append({"row": row, "cand": cand})
    for list_k, budget, expand in [(40, 20.0, True), (40, 20.0, False), (20, 20.0, True), (40, 15.0, True),
                                   (40, 25.0, True)]:
        a, b, sc, rk = sym(list_k)
        rule = PairRule(budget, 5, RetrieveConfig().min_spatial_inliers, expand, list_k + 1)
        sel = select_pairs({"image_id_a": a, "image_id_b": b, "score": sc, "rank": rk}, n_img, rule)
        cand = set(zip(sel["image_id_a"].tolist(), sel["image_id_b"].tolist(), strict=True))
        row = {"selection": "budget", "list_k": list_k, "pairs_per_image_budget": budget, "expand": expand,
               "pairs_expansion": int(sel["expansion"].sum()), **retr_kw}
        if (list_k, budget, expand) == (40, 20.0, True):
            row.update(timing["budget20"], new_default=True, same_as_candidate_pairs_table=cand == tables["budget20"])
        out.append({"row": row, "cand": cand})
    return out


def score_graphs(graphs: list[dict], ver: dict[tuple[int, int], int], n_img: int, strata: dict | None = None,
                 same_place: dict[int, str] | None = None) -> list[dict]:
    """Verified-pair recall (with its 95 % lower bound when sampled) of each graph."""
    out = []
    for g in graphs:
        cand = g["cand"]
        row = {**g["row"], "pairs": len(cand), "pairs_per_image": round(len(cand) / n_img, 2),
               **recall_estimate(ver, cand, strata)}
        if same_place is not None:  # synthetic ground truth: pairs of photos of one place
            sp = [q for q in ver if same_place[q[0]] == same_place[q[1]]]
            row["verified_same_place_known"] = len(sp)
            row["recall_same_place_known"] = round(sum(q in cand for q in sp) / max(1, len(sp)), 4)
        if strata is None:
            hit = [q for q in ver if q in cand]
            row["recall_weighted_by_inliers"] = round(sum(ver[q] for q in hit) / max(1, sum(ver.values())), 4)
        if "k" in row and row["max_pairs_per_image"] is None:
            orc, orc_pairs = oracle_recall(ver, row["k"])  # over the pairs known to verify
            row.update({"oracle_topk_recall_known": round(orc, 4),
                        "oracle_pairs_per_image": round(orc_pairs / n_img, 2)})
        print(row, flush=True)
        out.append(row)
    return out


def read_strata(plan_path: Path, tried: set[tuple[int, int]]) -> dict:
    """Strata of the plan: E (enumerated, plus the pairs that extending verified), R sampled."""
    plan = json.loads(plan_path.read_text())
    extra = {tuple(p) for p in plan.get("extra_enumerated", [])}
    strata = {"enumerated": {tuple(p) for p in plan["enumerated"]} | extra,
              "sample": [tuple(p) for p in plan["sample"] if tuple(p) not in extra],
              "rest_size": plan["rest_size"] - len(extra)}
    missing = (strata["enumerated"] | set(strata["sample"])) - tried
    if missing:
        print(f"WARNING: {len(missing)} planned pairs not verified yet", flush=True)
    return strata


def extend_plan(plan_path: Path, pairs: set[tuple[int, int]]) -> None:
    """Move ``pairs`` (drawn from R by a graph, not by the sample) into E.

    A graph's pairs do not depend on the random sample, so the sample restricted to the
    rest of R is still a uniform sample of it: the estimate stays unbiased and the lower
    bound tightens as E grows.
    """
    plan = json.loads(plan_path.read_text())
    enum = {tuple(p) for p in plan["enumerated"]}
    sample = {tuple(p) for p in plan["sample"]}
    extra = {tuple(p) for p in plan.get("extra_enumerated", [])}
    extra |= {p for p in pairs if p not in enum and p not in sample}
    plan["extra_enumerated"] = sorted(extra)
    plan_path.write_text(json.dumps(plan))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--set", choices=["synth", "real", "validation"], required=True)
    ap.add_argument("--stage", choices=["verify", "eval", "all"], default="all")
    ap.add_argument("--pairs", choices=["all", "stratified"], default="all",
                    help="verify every pair, or the top-k_plan graph + a uniform sample of the rest")
    ap.add_argument("--k-plan", type=int, default=40)
    ap.add_argument("--sample", type=int, default=3000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--ks", default="10,20,30,40", help="list sizes; the largest also feeds the budgeted graphs")
    ap.add_argument("--budgets", default="20", help="max_pairs_per_image budgets applied to the largest k")
    ap.add_argument("--verify-features", type=int, default=2048,
                    help="largest-scale features per image used by the exhaustive verification")
    ap.add_argument("--rebuild-vocab", action="store_true", help="rebuild the vocabulary even if one exists")
    ap.add_argument("--db", default=None, help="database (default /tmp/placemine_bench/<set>.duckdb; "
                    "a copy keeps the shared one free for other benchmarks)")
    ap.add_argument("--no-extend", action="store_true",
                    help="do not verify the compared graphs' pairs outside the plan (sampled ground truth)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    from index.vocab import has_vocabulary, run_vocab
    from index.vocab_settings import VocabConfig

    store, info = open_set(args.set, args.workers, args.db)
    gt_key = ground_truth_key(store, args.verify_features)
    tsv = BENCH / f"{args.set}_{gt_key}_exhaustive.tsv"
    prefix = str(BENCH / f"{args.set}_{gt_key}_feats")
    info["ground_truth"] = str(tsv)
    res: dict = {"info": info, "pairs_mode": args.pairs, "verify_features_per_image": args.verify_features}
    if args.rebuild_vocab or not has_vocabulary(store):
        res["vocab"] = run_vocab(store, VocabConfig(), progress=False)
        print("vocab", res["vocab"], flush=True)
    ids = [int(i) for i in store.query_df("SELECT image_id FROM features ORDER BY image_id")["image_id"]]
    plan_path = tsv.with_suffix(".plan.json")
    if args.stage in ("verify", "all"):
        pairs = None
        if args.pairs == "stratified":
            if plan_path.exists():
                plan = json.loads(plan_path.read_text())
            else:
                if store.count("bow_images") == 0:  # the plan queries the inverted file
                    from index.bow import run_bow
                    from index.vocab import read_vocabulary

                    run_bow(store, read_vocabulary(store))
                plan = stratified_plan(store, ids, tsv, args.k_plan, args.sample)
            pairs = [tuple(p) for p in plan["enumerated"]] + [tuple(p) for p in plan["sample"]]
            print(f"plan: {len(plan['enumerated'])} enumerated, {len(plan['sample'])} sampled of "
                  f"{plan['rest_size']}", flush=True)
        dump_features(store, prefix, args.verify_features)
        store.close()  # the workers only read the .npy files; keep the database free for others
        res["exhaustive"] = exhaustive(prefix, ids, tsv, args.workers, pairs)
        store = Store(args.db or bench_db(args.set))
    if args.stage in ("eval", "all"):
        ver, tried = read_verified(tsv)
        strata = None
        n_img = len(ids)
        res["all_pairs"] = n_img * (n_img - 1) // 2
        sampled = len(tried) < res["all_pairs"]
        if sampled:
            strata = read_strata(plan_path, tried)
        ks = [int(k) for k in args.ks.split(",")]
        budgets = tuple(float(b) for b in args.budgets.split(",") if b)
        graphs = build_graphs(store, ks, budgets)
        if sampled and not args.no_extend:
            # verify the pairs of the compared graphs that neither stratum holds yet
            new = set().union(*(g["cand"] for g in graphs)) - tried
            print(f"extend: {len(new)} pairs of the graphs to verify", flush=True)
            if new:
                dump_features(store, prefix, args.verify_features)
                res["extend"] = exhaustive(prefix, ids, tsv, args.workers, sorted(new))
                extend_plan(plan_path, new)
                ver, tried = read_verified(tsv)
                strata = read_strata(plan_path, tried)
        res["pairs_tried"] = len(tried)
        res["verified_known"] = len(ver)
        print({k: res[k] for k in ("all_pairs", "pairs_tried", "verified_known")}, flush=True)
        same_place = None
        if args.set == "synth":
            im = store.query_df("SELECT image_id, path FROM images")
            same_place = {int(i): Path(p).parent.name for i, p in zip(im["image_id"], im["path"], strict=True)}
        res["recall"] = score_graphs(graphs, ver, n_img, strata, same_place)
    store.close()
    text = json.dumps(res, indent=2, default=str)
    print(text)
    out = args.out or str(result_path(f"retrieval_pruning_{args.set}"))
    Path(out).write_text(text + "\n")


if __name__ == "__main__":
    main()
