"""pycolmap vocab-tree anchor on the real mixed collection (226 photos), next to placemine.

One run on the same stored features (``bench_db("real")``, made by ``retrieval_real.py``):

1. pycolmap: ``VisualIndex.create(128, 64)`` + ``build(BuildOptions, all descriptors)`` +
   ``write`` (offline; options reduced from the defaults so the build finishes here: they are
   printed and labelled in the output), then a COLMAP database holding the same keypoints
   and descriptors (converted to COLMAP's uint8 RootSIFT, ``round(512 * rootsift)``, the
   normalisation COLMAP's own SIFT stores), then ``VocabTreePairGenerator`` with
   ``vocab_tree_path`` set and ``num_images`` = all photos. Its pairs come out query by
   query in score order, which gives each photo's ranking;
2. placemine: the stored vocabulary / inverted file, tf-idf only and with spatial re-rank;
3. mAP, P@5 and UKBench score of both with ``bench.retrieval_real.ranking_metrics``, the
   build seconds and their ratio; the pycolmap figures are cached in ``bench/results/anchors.json``.

    .venv/bin/python bench/retrieval_colmap_anchor.py [--words 8192 --iterations 10 --rounds 1]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.features_common import bench_db  # noqa: E402
from bench.measure import cached, result_path, run_finished, run_started, timed  # noqa: E402
from bench.retrieval_real import evaluate, fill_images, ranking_metrics  # noqa: E402
from index.features import iter_features  # noqa: E402
from index.retrieval import RetrieveConfig  # noqa: E402
from index.store import Store  # noqa: E402


def pycolmap_rankings(feats: dict, sizes: dict, work: Path, words: int, iterations: int, rounds: int,
                      threads: int) -> tuple[dict[int, list[int]], dict]:
    """pycolmap's vocab-tree rankings of every photo (``sfm.colmap_retrieval.vocab_tree_rankings``), timed
    with the load average at the start and the end."""
    from sfm.colmap_retrieval import vocab_tree_rankings

    timings: dict = {}
    with timed(timings, "build_and_pairing"):
        rankings, info = vocab_tree_rankings(feats, sizes, work, (words, iterations, rounds, threads))
    info["timings"] = timings
    return rankings, info


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--db", default=bench_db("real"))
    ap.add_argument("--words", type=int, default=8192)
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=str(result_path("retrieval_colmap_anchor")))
    ap.add_argument("--no-cache", action="store_true", help="do not update bench/results/anchors.json")
    args = ap.parse_args()
    store = Store(args.db)
    labels = fill_images(store)
    feats = {i: (k, d) for i, k, d in iter_features(store)}
    imgs = store.query_df("SELECT image_id, width, height FROM images")
    sizes = {int(i): (int(w), int(h)) for i, w, h in zip(imgs["image_id"], imgs["width"], imgs["height"],
                                                         strict=True)}
    ids = sorted(feats)
    res: dict = {"photos": len(ids), **run_started()}
    r = store.query_df("SELECT stage, config_json, counts_json FROM runs WHERE status = 'ok' ORDER BY run_id")
    vocab_runs = [(c, j) for s, c, j in zip(r["stage"], r["config_json"], r["counts_json"], strict=True)
                  if s == "vocab"]
    # the vocabulary in the database was built by an earlier run (retrieval_real.py): its time is
    # shown, not divided by pycolmap's build time measured here
    res["placemine_vocab_run"] = cached({"config": json.loads(vocab_runs[-1][0]),
                                         "result": json.loads(vocab_runs[-1][1])},
                                        f"the runs table of {args.db} (the vocab stage that built it)")
    for name, rc in [("placemine_tfidf_only", RetrieveConfig(spatial=False)),
                     ("placemine_spatial", RetrieveConfig())]:
        res[name] = evaluate(store, labels, rc)
        print(name, res[name], flush=True)
    store.close()
    with tempfile.TemporaryDirectory(prefix="vt_anchor_") as tmp:
        rankings, info = pycolmap_rankings(feats, sizes, Path(tmp), args.words, args.iterations, args.rounds,
                                           args.threads)
    res["pycolmap_vocab_tree"] = {**info, **ranking_metrics(ids, labels, rankings)}
    print("pycolmap_vocab_tree", res["pycolmap_vocab_tree"], flush=True)
    pc = res["pycolmap_vocab_tree"]
    pm = res["placemine_spatial"]
    res["ratios"] = {"placemine_spatial_mAP_over_pycolmap": round(pm["mAP"] / pc["mAP"], 3),
                     "placemine_tfidf_mAP_over_pycolmap": round(res["placemine_tfidf_only"]["mAP"] / pc["mAP"], 3)}
    run_finished(res)
    text = json.dumps(res, indent=2, default=str)
    print(text)
    Path(args.out).write_text(text + "\n")
    if not args.no_cache:
        ap_path = result_path("anchors")
        anchors = json.loads(ap_path.read_text())
        anchors["visual_index_reduced_real_mixed"] = {
            "what": "pycolmap 4.2.1 VisualIndex.create(128, 64).build with REDUCED BuildOptions (below), "
                    "then VocabTreePairGenerator(vocab_tree_path, num_images=all) on a COLMAP database "
                    "holding placemine's OpenCV SIFT features as COLMAP uint8 RootSIFT; rankings = pair "
                    "order per query; measured by bench/retrieval_colmap_anchor.py on 2 shared cores",
            "photos": len(ids), **{k: pc[k] for k in ("descriptors", "build_options", "pairing_options",
                                                      "build_seconds", "pairing_seconds", "num_visual_words_built",
                                                      "queries", "mAP", "P@5", "ukbench_score")}}
        ap_path.write_text(json.dumps(anchors, indent=2) + "\n")


if __name__ == "__main__":
    main()
