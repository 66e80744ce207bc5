"""Vocabulary build speed vs retrieval quality on the real mixed collection (226 photos).

Evaluates, in one run on the same stored features (``/tmp/placemine_bench/real.duckdb``, made
by ``bench/retrieval_real.py``):

* ``stored``: the vocabulary already in the database (its build time read from ``runs``),
  normally the old default (all 753k descriptors, 20 iterations);
* each configuration of ``CONFIGS``: vocabulary build (``run_vocab``) + bag of words and
  inverted file (``run_bow``) seconds, then mAP / P@5 / UKBench with tf-idf only and with the
  spatial re-rank (``bench.retrieval_real.evaluate``);

and the ratio of vocabulary + index build to the cached 2,478 s ``VisualIndex.build`` anchor
(``bench/anchors.json``; that anchor's mAP 0.838 was measured on OTHER photos: 62 photos,
603k descriptors, 4,096 words).

    .venv/bin/python bench/retrieval_vocab.py [--configs default,ppc32] [--skip-stored]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.retrieval_real import evaluate, fill_images  # noqa: E402
from index.bow import run_bow  # noqa: E402
from index.retrieval import RetrieveConfig  # noqa: E402
from index.store import Store  # noqa: E402
from index.vocab import VocabConfig, read_vocabulary, run_vocab  # noqa: E402

CONFIGS = {
    "old_default": VocabConfig(points_per_word=256, n_iter=20, index_kind="flat", method="flat"),
    "flat64": VocabConfig(method="flat"),
    "default": VocabConfig(),
    "two_level_128": VocabConfig(points_per_word=128),
    "ppc32": VocabConfig(points_per_word=32),
    "hnsw": VocabConfig(index_kind="hnsw"),
    "w4096": VocabConfig(n_words=4096),
}


def quality(store: Store, labels: dict) -> dict:
    out = {}
    for name, rc in [("tfidf_only", RetrieveConfig(spatial=False)), ("spatial", RetrieveConfig())]:
        out[name] = evaluate(store, labels, rc)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--db", default="/tmp/placemine_bench/real.duckdb")
    ap.add_argument("--configs", default="default")
    ap.add_argument("--skip-stored", action="store_true")
    ap.add_argument("--out", default=str(Path(__file__).with_name("retrieval_vocab.json")))
    args = ap.parse_args()
    anchor = json.loads(Path(__file__).with_name("anchors.json").read_text())["visual_index_default"]
    store = Store(args.db)
    labels = fill_images(store)
    res: dict = {"descriptors": int(store.query_df("SELECT sum(n_features) AS n FROM features")["n"][0]),
                 "anchor_visualindex_build_seconds": anchor["build_seconds"],
                 "anchor_note": "VisualIndex anchor measured on 62 other photos (603k descriptors, "
                                "4,096 words), mAP 0.838 there", "runs": {}}
    if not args.skip_stored and store.count("bow_images"):
        r = store.query_df("SELECT stage, config_json, seconds FROM runs WHERE status = 'ok' ORDER BY run_id")
        last = {s: (c, sec) for s, c, sec in zip(r["stage"], r["config_json"], r["seconds"], strict=True)}
        v = read_vocabulary(store)
        row = {"vocab_config": last.get("vocab", (None,))[0], "n_words": len(v.centroids_),
               "n_train": v.n_train_, "vocab_seconds_recorded": last.get("vocab", (None, None))[1]}
        row.update(quality(store, labels))
        print("stored", row, flush=True)
        res["runs"]["stored"] = row
    for name in args.configs.split(","):
        cfg = CONFIGS[name]
        t0, c0 = time.perf_counter(), time.process_time()
        v = run_vocab(store, cfg, progress=False)
        t_vocab, c_vocab = time.perf_counter() - t0, time.process_time() - c0
        c0 = time.process_time()
        b = run_bow(store, read_vocabulary(store))
        c_bow = time.process_time() - c0
        # wall seconds depend on how busy the shared machine is; CPU seconds (all threads of
        # this process) much less so
        row = {"config": repr(cfg), "n_words": v["n_words"], "n_train": v["n_train"],
               "index_kind": v["index_kind"], "vocab_seconds": round(t_vocab, 1),
               "bow_index_seconds": b["seconds"], "vocab_plus_index_seconds": round(t_vocab + b["seconds"], 1),
               "vocab_cpu_seconds": round(c_vocab, 1), "bow_index_cpu_seconds": round(c_bow, 1),
               "load_average_1min": round(os.getloadavg()[0], 2)}
        row["ratio_to_visualindex_build"] = round(row["vocab_plus_index_seconds"] / anchor["build_seconds"], 4)
        print(name, row, flush=True)
        row.update(quality(store, labels))
        print(name, {k: row[k] for k in ("tfidf_only", "spatial")}, flush=True)
        res["runs"][name] = row
    store.close()
    text = json.dumps(res, indent=2, default=str)
    print(text)
    Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
