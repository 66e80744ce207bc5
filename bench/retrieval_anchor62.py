"""The issue-3 build anchor at its own scale: pycolmap ``VisualIndex.build`` with its DEFAULT
options (100 iterations, 3 rounds; 4,096 words as in the anchor) against placemine's default
vocabulary + index, on the same 62 real photos and descriptors, with mAP / P@5 of both.

The 62 photos are every photo of the six places of 8-12 photos in ``../shared/data/INDEX.csv``
(sceaux_castle, fountain-P11, Herz-Jesus-P8, sacre_coeur, object_kermit, object_ET_doll).
Their features are extracted with the current defaults into their own database.

    .venv/bin/python bench/retrieval_anchor62.py [--out bench/results/retrieval_anchor62.json]
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.features_common import BENCH, bench_db, index_rows  # noqa: E402
from bench.measure import result_path, run_finished, run_started, timed  # noqa: E402
from bench.retrieval_colmap_anchor import pycolmap_rankings  # noqa: E402
from bench.retrieval_real import evaluate, fill_images, ranking_metrics  # noqa: E402

PLACES = ("sceaux_castle", "fountain-P11", "Herz-Jesus-P8", "sacre_coeur", "object_kermit", "object_ET_doll")


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    c = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime + c.ru_utime + c.ru_stime


def main() -> None:
    from index.features import ExtractConfig, iter_features, run_extract
    from index.pairs import PairsConfig, run_retrieve
    from index.retrieval import RetrieveConfig
    from index.store import Store
    from index.vocab import run_vocab
    from index.vocab_settings import VocabConfig

    ap = argparse.ArgumentParser()
    ap.add_argument("--words", type=int, default=4096)
    ap.add_argument("--out", default=str(result_path("retrieval_anchor62")))
    args = ap.parse_args()
    rows = [r for r in index_rows() if r["place_label"] in PLACES]
    BENCH.mkdir(parents=True, exist_ok=True)
    store = Store(bench_db("anchor62"))
    labels = fill_images(store, rows)
    run_extract(store, ExtractConfig(), workers=2, progress=False)
    res: dict = {**run_started(), "photos": len(rows), "places": list(PLACES)}
    # placemine: vocabulary + inverted file, default settings at the anchor's word count
    timings: dict = {}
    with timed(timings, "placemine_build") as tb:
        c0 = _cpu()
        v = run_vocab(store, VocabConfig(n_words=args.words), progress=False)
        r = run_retrieve(store, PairsConfig(), progress=False)
        cpu = _cpu() - c0
    res["placemine_build"] = {"vocab": v, "bow_seconds": r.get("bow_seconds"),
                              "vocab_plus_index_seconds": round(v["seconds"] + r.get("bow_seconds", 0.0), 1),
                              "wall_seconds_incl_queries": round(tb["seconds"], 1),
                              "cpu_seconds_incl_queries": round(cpu, 1),
                              "loadavg_start": tb["loadavg_start"], "loadavg_end": tb["loadavg_end"]}
    res["placemine_spatial"] = evaluate(store, labels, RetrieveConfig())
    print("placemine", res["placemine_build"], res["placemine_spatial"], flush=True)
    feats = {i: (k, d) for i, k, d in iter_features(store)}
    im = store.query_df("SELECT image_id, width, height FROM images")
    sizes = {int(i): (int(w), int(h)) for i, w, h in zip(im["image_id"], im["width"], im["height"], strict=True)}
    store.close()
    res["descriptors"] = int(sum(len(k) for k, _ in feats.values()))
    # pycolmap: default BuildOptions (100 iterations, 3 rounds), the anchor's 4,096 words
    with tempfile.TemporaryDirectory() as tmp:
        rankings, info = pycolmap_rankings(feats, sizes, Path(tmp), args.words, 100, 3, 2)
    res["pycolmap_default"] = {**info, **ranking_metrics(sorted(feats), labels, rankings)}
    run_finished(res)
    a, b = res["placemine_build"], res["pycolmap_default"]
    res["ratios"] = {"build placemine/pycolmap": round(a["vocab_plus_index_seconds"] / b["build_seconds"], 4),
                     "mAP placemine/pycolmap": round(res["placemine_spatial"]["mAP"] / b["mAP"], 4)}
    text = json.dumps(res, indent=2, default=str)
    print(text)
    Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
