"""Vocabulary + index build time vs retrieval quality on the real mixed collection (226 photos).

For each configuration of ``--configs`` (names of ``CONFIGS``), in one run on the same stored
features, it builds the vocabulary (``run_vocab``) and the bag-of-words index (``run_bow``:
every descriptor assigned to its word, ``feature_words`` / ``postings`` / ``idf`` / norms
written) and measures

* the build split: descriptor sampling, k-means, reading features, word assignment, row
  writes, idf + norms -- wall seconds, and CPU seconds of this process (all its threads:
  ``time.process_time``), which depend much less on how busy the shared machine is; the 1-min
  load average before and after;
* mAP / P@5 / UKBench (of 4) with tf-idf only and with the spatial re-rank
  (``bench.retrieval_real.evaluate``, every photo a query);
* beside them, labelled "cached, other run" and divided into nothing: the
  ``pycolmap.VisualIndex.build`` anchors of ``bench/results/anchors.json`` (default options: 2,478 s,
  mAP 0.838 on OTHER photos -- 62 photos, 603k descriptors, 4,096 words; reduced options on
  these 226 photos: 503 s, mAP 0.752, measured by ``retrieval_colmap_anchor.py`` in an earlier
  run). Ratios compare configurations of this run only; pycolmap against placemine on the same
  photos in one run is ``retrieval_anchor62.py`` / ``retrieval_colmap_anchor.py``.

The shared feature database (``bench_db("real")``, made by
``bench/retrieval_real.py``; built here if absent: ~1 min of extraction at 2 workers) is only
read: the benchmark works on a copy (``--work-db``), since every configuration rewrites the
vocabulary and the inverted file. mAP also depends on the retrieval code (``index/retrieval.py``)
at the time of the run, so compare configurations of the same run.

    .venv/bin/python bench/retrieval_vocab.py                      # old_default,default
    .venv/bin/python bench/retrieval_vocab.py --configs old_default,default,akm_ivf,default_seed1
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.features_common import bench_db  # noqa: E402
from bench.measure import cached, result_path, run_finished, run_started, timed  # noqa: E402
from bench.retrieval_real import evaluate, fill_images  # noqa: E402
from index.bow import run_bow  # noqa: E402
from index.retrieval import RetrieveConfig  # noqa: E402
from index.store import Store  # noqa: E402
from index.vocab import read_vocabulary, run_vocab, save_vocabulary  # noqa: E402
from index.vocab_settings import VocabConfig  # noqa: E402
from index.vocabulary import Vocabulary  # noqa: E402

# The previous default (before AKM): exact faiss k-means on every descriptor, 20 iterations,
# exact (flat) assignment -- 287 s and mAP 0.812 in the earlier runs.
OLD_DEFAULT = VocabConfig(points_per_word=256, n_iter=20, index_kind="flat", method="flat")
CONFIGS = {
    "old_default": OLD_DEFAULT,
    "default": VocabConfig(),  # AKM (IVF), every descriptor, 20 iterations, flat assignment
    "default_seed1": VocabConfig(seed=1),
    "default_seed2": VocabConfig(seed=2),
    "old_default_seed1": VocabConfig(points_per_word=256, n_iter=20, index_kind="flat", method="flat", seed=1),
    "akm_hnsw_all20_flat": VocabConfig(points_per_word=256, n_iter=20, method="akm", index_kind="flat"),
    "akm_hnsw_all20_hnsw": VocabConfig(points_per_word=256, n_iter=20, method="akm", index_kind="hnsw"),
    "akm_hnsw_all10_hnsw": VocabConfig(points_per_word=256, n_iter=10, method="akm", index_kind="hnsw"),
    "akm_hnsw_64x20_hnsw": VocabConfig(points_per_word=64, n_iter=20, method="akm", index_kind="hnsw"),
    "akm_ivf_all20_hnsw": VocabConfig(points_per_word=256, n_iter=20, method="akm", akm_index="ivf",
                                      index_kind="hnsw"),
    "two_level_64x10": VocabConfig(points_per_word=64, n_iter=10, method="two-level", index_kind="flat"),
}


def quality(store: Store, labels: dict) -> dict:
    out = {}
    for name, rc in [("tfidf_only", RetrieveConfig(spatial=False)), ("spatial", RetrieveConfig())]:
        out[name] = evaluate(store, labels, rc)
    return out


def ensure_features(db: Path) -> None:
    """Extract the 226 photos' features into ``db`` if it holds none (as retrieval_real.py does)."""
    from index.features import ExtractConfig, run_extract

    db.parent.mkdir(parents=True, exist_ok=True)
    with Store(db) as store:
        fill_images(store)
        if store.count("features") < store.count("images"):
            print("extracting features into", db, flush=True)
            run_extract(store, ExtractConfig(), workers=2, progress=False)


def build(store: Store, cfg: VocabConfig) -> dict:
    load0 = os.getloadavg()[0]
    timings: dict = {}
    with timed(timings, "vocab"):
        c0 = time.process_time()
        v = run_vocab(store, cfg, progress=False)
        c_vocab = time.process_time() - c0
    with timed(timings, "bow_index"):
        c0 = time.process_time()
        b = run_bow(store, read_vocabulary(store))
        c_bow = time.process_time() - c0
    t_vocab, t_bow = timings["vocab"]["seconds"], timings["bow_index"]["seconds"]
    row = {"config": repr(cfg), "n_words": v["n_words"], "n_train": v["n_train"], "method": v["method"],
           "index_kind": v["index_kind"],
           "vocab_seconds": round(t_vocab, 1), "vocab_sample_seconds": v["sample_seconds"],
           "vocab_kmeans_seconds": v["fit_seconds"],
           "bow_index_seconds": round(t_bow, 1),
           "bow_split_seconds": {k: b[k] for k in ("read_seconds", "assign_seconds", "write_seconds",
                                                   "idf_seconds")},
           "vocab_plus_index_seconds": round(t_vocab + t_bow, 1),
           "vocab_cpu_seconds": round(c_vocab, 1), "bow_index_cpu_seconds": round(c_bow, 1),
           "vocab_plus_index_cpu_seconds": round(c_vocab + c_bow, 1),
           "load_average_1min_before_after": [round(load0, 2), round(os.getloadavg()[0], 2)],
           "timings": timings}
    return row


def reassign(store: Store, index_kind: str) -> dict:
    """The stored vocabulary's centroids with another assignment index, and the index rebuilt."""
    old = read_vocabulary(store)
    load0 = os.getloadavg()[0]
    timings: dict = {}
    with timed(timings, "bow_index"):
        c0 = time.process_time()
        v = Vocabulary.from_centroids(old.centroids_, cfg=VocabConfig(index_kind=index_kind, n_iter=old.n_iter, seed=old.seed))
        v.n_train_, v.inertia_ = old.n_train_, old.inertia_
        save_vocabulary(store, v)
        b = run_bow(store, read_vocabulary(store))
        c_bow = time.process_time() - c0
    t_bow = timings["bow_index"]["seconds"]
    return {"config": f"previous centroids, index_kind={index_kind!r}", "index_kind": index_kind,
            "bow_index_seconds": round(t_bow, 1), "bow_index_cpu_seconds": round(c_bow, 1),
            "bow_split_seconds": {k: b[k] for k in ("read_seconds", "assign_seconds", "write_seconds",
                                                    "idf_seconds")},
            "load_average_1min_before_after": [round(load0, 2), round(os.getloadavg()[0], 2)],
            "timings": timings}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--db", default=bench_db("real"), help="shared features (read only)")
    ap.add_argument("--work-db", default=bench_db("vocab_bench"))
    ap.add_argument("--configs", default="old_default,default")
    ap.add_argument("--out", default=str(result_path("retrieval_vocab")))
    args = ap.parse_args()
    names = args.configs.split(",")
    # "NAME@hnsw": the centroids of the run before, assigned with an HNSW index instead
    unknown = [n for n in names if n.split("@")[0] not in CONFIGS and n.split("@")[0] != ""]
    if unknown:
        sys.exit(f"unknown configs {unknown}; choose from {', '.join(CONFIGS)}")
    anchors = json.loads(result_path("anchors").read_text())
    vi, vi_reduced = anchors["visual_index_default"], anchors["visual_index_reduced_real_mixed"]
    db, work = Path(args.db), Path(args.work_db)
    if not db.exists():
        ensure_features(db)
    shutil.copyfile(db, work)
    res: dict = {**run_started(),
                 "visualindex_anchors": [
                     cached({k: vi[k] for k in ("photos", "descriptors", "num_visual_words", "build_seconds", "mAP")},
                            "bench/results/anchors.json visual_index_default (62 other photos)"),
                     cached({k: vi_reduced[k] for k in ("photos", "descriptors", "build_seconds", "mAP")},
                            "bench/results/anchors.json visual_index_reduced_real_mixed (these photos, "
                            "reduced build options, an earlier run)")],
                 "timing_note": "wall seconds depend on the load of the shared 2 cores; CPU seconds are "
                                "of this process, all threads (faiss uses both cores)",
                 "runs": {}}
    with Store(work) as store:
        labels = fill_images(store)
        res["descriptors"] = int(store.query_df("SELECT sum(n_features) AS n FROM features")["n"][0])
        for name in names:
            if "@" in name:
                row = reassign(store, name.split("@")[1])
            else:
                row = build(store, CONFIGS[name])
            print(name, row, flush=True)
            row.update(quality(store, labels))
            print(name, {k: row[k] for k in ("tfidf_only", "spatial")}, flush=True)
            res["runs"][name] = row
            # written after every configuration: a long run stopped early keeps what it measured
            Path(args.out).write_text(json.dumps(res, indent=2, default=str) + "\n")
    run_finished(res)
    text = json.dumps(res, indent=2, default=str)
    print(text)
    Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
