"""Pruning benchmark (issue 3, benchmark 2): verified-pair recall of ``candidate_pairs``.

For one collection (``--set synth``: a synthetic collection of 310 photos; ``--set real``: the
226 photos of ``../shared/data/INDEX.csv``) this

1. ``verify`` -- matches and verifies EVERY pair with the sfm package's verifier
   (``sfm.match.match_pair``: RootSIFT mutual ratio test + pycolmap two-view geometry,
   >= 15 inliers) on each image's ``--verify-features`` largest-scale features (default
   2,048; all of them costs ~4x more), over ``index.executor.Executor`` workers. The
   result (one line per pair: a, b, n_putative, n_inliers, verified) is appended to
   ``/tmp/placemine_bench/<set>_exhaustive.tsv`` as pairs finish, so an interrupted run
   resumes where it stopped;
2. ``eval`` -- builds the vocabulary and the pruned match graph at k = 10, 20, 30 and prints
   the fraction of exhaustively verified pairs that ``candidate_pairs`` contains, against the
   number of pairs per image matched.

    .venv/bin/python bench/retrieval_pruning.py --set synth --stage all
    .venv/bin/python bench/retrieval_pruning.py --set real --stage verify   # ~30 min on 2 cores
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

from index.executor import Executor, TaskError  # noqa: E402
from index.store import Store  # noqa: E402

BENCH = Path("/tmp/placemine_bench")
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
    r = match_pair(ka, da, kb, db, ca, cb, MatchConfig())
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


def exhaustive(prefix: str, ids: list[int], tsv: Path, workers: int) -> dict:
    """Verify every pair not yet in ``tsv`` (appending), return the counts."""
    done = set()
    if tsv.exists():
        for line in tsv.read_text().splitlines():
            a, b = line.split("\t")[:2]
            done.add((int(a), int(b)))
    todo = [(prefix, a, b) for a, b in itertools.combinations(sorted(ids), 2) if (a, b) not in done]
    print(f"exhaustive: {len(done)} pairs done before, {len(todo)} to verify", flush=True)
    t0 = time.perf_counter()
    n = 0
    with open(tsv, "a") as fh:
        for (_, a, b), res in Executor(workers=workers).map(_verify_task, todo):
            if isinstance(res, TaskError):
                print(f"pair {a} {b} failed: {res.message}", flush=True)
                continue
            fh.write(f"{a}\t{b}\t{res[0]}\t{res[1]}\t{int(res[1] >= 15)}\n")
            n += 1
            if n % 2000 == 0:
                fh.flush()
                el = time.perf_counter() - t0
                print(f"  {n}/{len(todo)} pairs, {el:.0f} s ({1000 * el / n:.1f} ms/pair)", flush=True)
    return {"pairs_verified_now": n, "seconds_now": round(time.perf_counter() - t0, 1)}


def read_verified(tsv: Path) -> tuple[set[tuple[int, int]], int]:
    ver, total = set(), 0
    for line in tsv.read_text().splitlines():
        a, b, _, _, ok = line.split("\t")
        total += 1
        if ok == "1":
            ver.add((int(a), int(b)))
    return ver, total


# --- collections -------------------------------------------------------------------------------


def open_set(name: str, workers: int) -> tuple[Store, dict]:
    from index.features import ExtractConfig, run_extract

    BENCH.mkdir(parents=True, exist_ok=True)
    info: dict = {"set": name}
    if name == "real":
        from bench.retrieval_real import fill_images

        store = Store(str(BENCH / "real.duckdb"))
        fill_images(store)
    else:
        from index.ingest import run_ingest
        from placemine.synth import SynthConfig, generate

        if not (SYNTH_DIR / "ground_truth.json").exists():
            t0 = time.perf_counter()
            generate(SYNTH_DIR, SynthConfig(**SYNTH_CFG), workers=workers)
            info["generate_seconds"] = round(time.perf_counter() - t0, 1)
        store = Store(str(BENCH / "synth.duckdb"))
        if store.count("images") == 0:
            run_ingest(store, str(SYNTH_DIR))
    t0 = time.perf_counter()
    info["extract"] = run_extract(store, ExtractConfig(), workers=workers, progress=False)
    info["extract_seconds_this_run"] = round(time.perf_counter() - t0, 1)
    info["images"] = store.count("features")
    info["descriptors"] = int(store.query_df("SELECT sum(n_features) AS n FROM features")["n"][0])
    return store, info


def evaluate(store: Store, ver: set[tuple[int, int]], ks: list[int], **retr_kw) -> list[dict]:
    from index.pairs import read_candidate_pairs, run_retrieve
    from index.retrieval import RetrieveConfig

    n_img = store.count("features")
    out = []
    for k in ks:
        t0 = time.perf_counter()
        r = run_retrieve(store, RetrieveConfig(k=k, **retr_kw), progress=False)
        p = read_candidate_pairs(store)
        cand = set(zip(p["image_id_a"].tolist(), p["image_id_b"].tolist(), strict=True))
        row = {"k": k, **retr_kw, "pairs": len(cand), "pairs_per_image": round(len(cand) / n_img, 2),
               "verified_pairs": len(ver), "recall": round(len(ver & cand) / max(1, len(ver)), 4),
               "retrieve_seconds": round(time.perf_counter() - t0, 1),
               "query_ms_mean": r.get("query_ms_mean")}
        print(row, flush=True)
        out.append(row)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--set", choices=["synth", "real"], required=True)
    ap.add_argument("--stage", choices=["verify", "eval", "all"], default="all")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--ks", default="10,20,30")
    ap.add_argument("--verify-features", type=int, default=2048,
                    help="largest-scale features per image used by the exhaustive verification")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    store, info = open_set(args.set, args.workers)
    tsv = BENCH / f"{args.set}_exhaustive.tsv"
    prefix = str(BENCH / f"{args.set}_feats")
    res = {"info": info}
    if args.stage in ("verify", "all"):
        ids = dump_features(store, prefix, args.verify_features)
        res["verify_features_per_image"] = args.verify_features
        store.close()  # the workers only read the .npy files; keep the database free for others
        res["exhaustive"] = exhaustive(prefix, ids, tsv, args.workers)
        store = Store(str(BENCH / f"{args.set}.duckdb"))
    if args.stage in ("eval", "all"):
        from index.vocab import VocabConfig, run_vocab

        ver, total = read_verified(tsv)
        n_img = store.count("features")
        res["all_pairs"] = n_img * (n_img - 1) // 2
        res["exhaustive_pairs_read"] = total
        res["exhaustive_verified"] = len(ver)
        res["verified_per_image"] = round(2 * len(ver) / n_img, 2)
        print({k: res[k] for k in ("all_pairs", "exhaustive_pairs_read", "exhaustive_verified",
                                     "verified_per_image")}, flush=True)
        if total < res["all_pairs"]:
            print(f"WARNING: exhaustive verification incomplete ({total} of {res['all_pairs']} pairs)")
        res["vocab"] = run_vocab(store, VocabConfig(), progress=False)
        print("vocab", res["vocab"], flush=True)
        ks = [int(k) for k in args.ks.split(",")]
        res["recall"] = evaluate(store, ver, ks)
    store.close()
    text = json.dumps(res, indent=2, default=str)
    print(text)
    out = args.out or str(Path(__file__).with_name(f"retrieval_pruning_{args.set}.json"))
    Path(out).write_text(text + "\n")


if __name__ == "__main__":
    main()
