"""Seconds of the collection's word assignment: the exact (flat) search against the HNSW graph.

Issue 12: at 1,000 synthetic photos (16,384 words) the exact search of every word was 751 s of
the retrieve stage's 880 s (``bench/scale.json``), and it grows with descriptors x words. This
times both searches back to back on the same descriptors (RootSIFT of ``--photos`` photos of
each database, every ``n / photos``-th image id) with the vocabulary stored there (its graph
read back as ``placemine retrieve`` reads it), and prints the share of descriptors given the
same word and the per-descriptor cost, so databases of two sizes (8,192 and 16,384 words) show
how each search grows with the words.

Each database is copied to a temporary folder first and opened read-only there: the original is
never opened.

    nice .venv/bin/python bench/assign_speed.py --db /work/runs/scale/index_1000.duckdb \\
        [--db /work/runs/scale/index_500.duckdb] [--photos 200] [--out bench/assign_speed.json]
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
    # same batches as index.bow.assign_words (2^17 descriptors a faiss call)
    batch = 1 << 17
    res = {}
    for name, fn in (("exact", vocab.predict), ("hnsw", vocab.predict_fast)):
        with timed(out, name) as rec:
            res[name] = np.concatenate([fn(x[s:s + batch]) for s in range(0, len(x), batch)])
        rec["us_per_descriptor"] = round(1e6 * rec["seconds"] / len(x), 3)
    out["same_word_share"] = round(float(np.mean(res["exact"] == res["hnsw"])), 5)
    out["speedup_exact_over_hnsw"] = round(out["exact"]["seconds"] / out["hnsw"]["seconds"], 2)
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
