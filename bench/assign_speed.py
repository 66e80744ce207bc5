"""Seconds of the collection's word assignment: the exact (flat) search, the HNSW graph and the
words' inverted file (the default since session 17).

Issue 12: at 1,000 synthetic photos (16,384 words) the exact search of every word was 751 s of
the retrieve stage's 880 s (``bench/scale.py``, run of 2a7b20a), and it grows with descriptors x words. This
times the three searches back to back on the same descriptors (RootSIFT of ``--photos`` photos
of each database, every ``n / photos``-th image id) over the vocabulary stored there (the
graph and the inverted file built from its centroids as a new vocabulary builds them), and
prints the share of descriptors given the exact word and the per-descriptor cost, so databases
of several sizes (8,192 to 32,768 words) show how each search grows with the words.

Each database is copied to a temporary folder first and opened read-only there: the original is
never opened.

    nice .venv/bin/python bench/assign_speed.py --db /work/runs/scale/index_1000.duckdb \\
        [--db /work/runs/scale/index_500.duckdb] [--photos 200] [--out bench/results/assign_speed.json]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.measure import run_started, timed, write_report  # noqa: E402


def measure(db: str, n_photos: int, tmp: Path) -> dict:
    """Both searches on the RootSIFT of ``n_photos`` photos of a copy of ``db``."""
    import faiss

    from index.features import iter_features, rootsift
    from index.store import Store
    from index.vocab import read_vocabulary
    from index.vocab_assign import WordLists, word_lists_index

    copy = tmp / Path(db).name
    for suffix in ("", ".wal"):
        if Path(db + suffix).exists():
            shutil.copyfile(db + suffix, str(copy) + suffix)
    out: dict = {"db": db}
    store = Store(str(copy), read_only=True)
    try:
        with timed(out, "read_vocabulary"):
            vocab = read_vocabulary(store)
        ids = np.asarray(store.query_df("SELECT image_id FROM features WHERE n_features > 0 ORDER BY image_id")
                         ["image_id"], np.int64)
        pick = ids[np.linspace(0, len(ids) - 1, min(n_photos, len(ids))).round().astype(int)]
        desc = [d for _, _, d in iter_features(store, [int(i) for i in pick])]
        stored = store.query_df("SELECT words FROM feature_words WHERE image_id IN (SELECT unnest(?::INTEGER[])) "
                                "ORDER BY image_id", [[int(i) for i in pick]])
    finally:
        store.close()
    x = rootsift(np.concatenate(desc))
    out.update({"photos_in_db": int(len(ids)), "photos": int(len(pick)), "descriptors": int(len(x)),
                "n_words": int(len(vocab.centroids_)), "index_kind": vocab.index_kind_,
                "graph_stored": bool(vocab.has_graph), "faiss_threads": int(faiss.omp_get_max_threads())})
    # the two assignment indexes, built here from the stored centroids as a vocabulary builds
    # them (whichever the database stored): the HNSW graph (M 32, efSearch 32) and the
    # words' inverted file (32 of ~2 sqrt(k) cells probed)
    graph = vocab._hnsw()
    ivf = word_lists_index(vocab.centroids_, int(vocab.seed))
    lists = WordLists(ivf, vocab.centroids_, ivf.nprobe)
    out["lists_cells"], out["lists_probed"] = int(ivf.nlist), int(lists.nprobe)
    # same batches as index.bow.assign_words (2^17 descriptors a call)
    batch = 1 << 17
    res = {}
    for name, fn in (("exact", vocab.predict), ("hnsw", lambda b: graph.search(b, 1)[1][:, 0]),
                     ("lists", lists.nearest)):
        with timed(out, name) as rec:
            res[name] = np.concatenate([fn(x[s:s + batch]) for s in range(0, len(x), batch)])
        rec["us_per_descriptor"] = round(1e6 * rec["seconds"] / len(x), 3)
    for name in ("hnsw", "lists"):
        out[f"same_word_share_{name}"] = round(float(np.mean(res["exact"] == res[name])), 5)
        out[f"speedup_exact_over_{name}"] = round(out["exact"]["seconds"] / out[name]["seconds"], 2)
    out["speedup_hnsw_over_lists"] = round(out["hnsw"]["seconds"] / out["lists"]["seconds"], 2)
    if len(stored):
        from index.store import decode_array

        w = np.concatenate([decode_array(b, np.int32) for b in stored["words"]])
        if len(w) == len(x):  # the words the database stored (assigned by the code that built it)
            out["stored_words_equal_exact_share"] = round(float(np.mean(w == res["exact"])), 5)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--db", action="append", required=True, help="a placemine database (repeatable)")
    ap.add_argument("--photos", type=int, default=200)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    res: dict = {**run_started(), "photos_per_db": args.photos, "dbs": []}
    with tempfile.TemporaryDirectory(prefix="assign_speed_") as tmp:
        for db in args.db:
            r = measure(db, args.photos, Path(tmp))
            print(json.dumps(r, default=str), flush=True)
            res["dbs"].append(r)
    write_report(res, args.out)


if __name__ == "__main__":
    main()
