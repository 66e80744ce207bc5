"""Top-20 retrieval mAP on labelled sets, placemine vs pycolmap's vocab tree, same run, same photos.

Sets (each its own collection: its own features, vocabulary and inverted file, as a user who
runs ``placemine index`` on it would have):

* ``tune62``: the six places of 8-12 photos of ``../shared/data`` (castle, fountain,
  Herz-Jesus, Sacre Coeur, two objects) -- tuning;
* ``mixed226``: all of ``../shared/data/INDEX.csv`` -- tuning;
* ``validation``: ``../shared/data/validation/INDEX.csv`` (Reichstag tourist photos, a stone
  portal, drone park, drone building, indoor object; 104 photos) -- reporting only: no setting
  was chosen by looking at it.

Metric: each photo a query against the rest of its set, average precision of the first 20
results (``sum of precision at each relevant hit in the top 20 / min(relevant, 20)``), averaged
over queries with at least one other photo of their place (pycolmap's protocol: its
``VocabTreePairGenerator`` with ``num_images = 21`` lists 20 other photos). Per-place mAP too.

The anchor: pycolmap ``VisualIndex`` (4,096 words as in issue 13, reduced build options
``--iterations 10 --rounds 1`` so it finishes on the shared 2 cores; printed in the output),
built on the same photos' descriptors (placemine's OpenCV SIFT as COLMAP uint8 RootSIFT:
same features, so the comparison is of the retrieval method), then
``VocabTreePairGenerator``.

``--assign exact hnsw lists`` compares the collection's word assignment instead (issue 12):
one vocabulary built now with the defaults, then one copy of the database per assignment
(``exact``: the flat search of every word, as ``placemine retrieve`` assigned collections up to
16,384 words before; ``hnsw``: an HNSW graph stored with the vocabulary, as databases stored
it before the words' inverted file; ``lists``: the words' inverted file, the default now), all
scored back to back with the same retrieval settings; the seconds of each assignment and the
share of descriptors given the same word are printed too.

    nice .venv/bin/python bench/retrieval_unseen.py [--sets tune62 mixed226 validation]
        [--variants default ...] [--assign exact hnsw lists] [--no-anchor] [--out bench/results/retrieval_unseen.json]
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.features_common import BENCH, DATA, bench_db, index_rows  # noqa: E402
from bench.measure import run_started, timed, write_report  # noqa: E402
from bench.retrieval_real import fill_images  # noqa: E402

TUNE62 = ("sceaux_castle", "fountain-P11", "Herz-Jesus-P8", "sacre_coeur", "object_kermit", "object_ET_doll")
TOP = 20


def set_rows(name: str) -> list[dict]:
    """INDEX.csv rows of a set; ``relpath`` relative to ``../shared/data``."""
    if name == "tune62":
        return [r for r in index_rows() if r["place_label"] in TUNE62]
    if name == "mixed226":
        return index_rows()
    if name == "validation":
        with open(DATA / "validation" / "INDEX.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
        return [{**r, "relpath": f"validation/{r['relpath']}"} for r in rows]
    raise ValueError(f"unknown set {name!r}")


def ap_at(rel: np.ndarray, n_rel: int, top: int = TOP) -> float:
    """Average precision of the first ``top`` results, normalised by ``min(n_rel, top)``."""
    rel = np.asarray(rel[:top], float)
    if n_rel <= 0:
        return float("nan")
    prec = np.cumsum(rel) / np.arange(1, len(rel) + 1)
    return float((prec * rel).sum() / min(n_rel, top))


def top_map(ids: list[int], labels: dict[int, str], rankings: dict[int, list[int]], top: int = TOP) -> dict:
    """mAP of the top-``top`` lists, overall and per place (queries with another photo of their place)."""
    lab = {i: labels[i] for i in ids}
    count: dict[str, int] = {}
    for i in ids:
        count[lab[i]] = count.get(lab[i], 0) + 1
    per: dict[str, list[float]] = {}
    for i in ids:
        n_rel = count[lab[i]] - 1
        if n_rel <= 0:
            continue
        got = [j for j in rankings.get(i, []) if j != i][:top]
        rel = np.array([lab[j] == lab[i] for j in got], float)
        per.setdefault(lab[i], []).append(ap_at(rel, n_rel, top))
    allap = [a for v in per.values() for a in v]
    return {"queries": len(allap), f"mAP@{top}": round(float(np.mean(allap)), 4),
            "per_place": {k: round(float(np.mean(v)), 3) for k, v in sorted(per.items())}}


def prepare(name: str, workers: int) -> tuple[str, dict[int, str]]:
    """The set's database with features, vocabulary (defaults) and inverted file."""
    from index.bow import run_bow
    from index.features import ExtractConfig, run_extract
    from index.hamming import missing_signatures
    from index.store import Store
    from index.vocab import has_vocabulary, read_vocabulary, run_vocab
    from index.vocab_settings import VocabConfig

    rows = set_rows(name)
    BENCH.mkdir(parents=True, exist_ok=True)
    db = bench_db(f"unseen_{name}")
    store = Store(db)
    try:
        labels = fill_images(store, rows)
        labels = {i: (lab if not lab.startswith("single_") else f"single_{i}") for i, lab in labels.items()}
        run_extract(store, ExtractConfig(), workers=workers, progress=False)
        if not has_vocabulary(store):
            run_vocab(store, VocabConfig(), progress=False)
        # words, idf and (a cached database from before the Hamming embedding) the embedding
        # and the features' signatures; an up-to-date database costs a few counts
        if store.count("bow_images") == 0 or missing_signatures(store) or store.count("he_thresholds") == 0:
            run_bow(store, read_vocabulary(store))
    finally:
        store.close()
    return db, labels


def placemine_rankings(db: str, cfg) -> tuple[dict[int, list[int]], dict]:
    from bench.retrieval_real import rank_every_photo
    from index.retrieval import open_retriever
    from index.store import Store

    store = Store(db, read_only=True)
    try:
        _, rankings, lat, timing = rank_every_photo(open_retriever(store, cfg), TOP)
    finally:
        store.close()
    return rankings, {"query_ms_median": round(1000 * float(np.median(lat)), 1),
                      "queries_loadavg_start": timing["queries"]["loadavg_start"],
                      "queries_loadavg_end": timing["queries"]["loadavg_end"]}


def anchor_rankings(db: str, words: int, iterations: int, rounds: int, threads: int) -> tuple[dict, dict]:
    from bench.retrieval_colmap_anchor import pycolmap_rankings
    from index.features import iter_features
    from index.store import Store

    store = Store(db, read_only=True)
    try:
        feats = {i: (k, d) for i, k, d in iter_features(store)}
        im = store.query_df("SELECT image_id, width, height FROM images")
        sizes = {int(i): (int(w), int(h)) for i, w, h in zip(im["image_id"], im["width"], im["height"],
                                                             strict=True)}
    finally:
        store.close()
    with tempfile.TemporaryDirectory(prefix="vt_unseen_") as tmp:
        rankings, info = pycolmap_rankings(feats, sizes, Path(tmp), words, iterations, rounds, threads)
    info["descriptors"] = int(sum(len(k) for k, _ in feats.values()))
    return {q: r[:TOP] for q, r in rankings.items()}, info


ASSIGN = ("exact", "hnsw", "lists")


def _copy_db(src: str, dst: str) -> str:
    import shutil

    for suffix in ("", ".wal"):
        if Path(dst + suffix).exists():
            Path(dst + suffix).unlink()
        if Path(src + suffix).exists():
            shutil.copyfile(src + suffix, dst + suffix)
    return dst


def assigned_copies(db: str, name: str, kinds: list[str]) -> tuple[dict[str, str], dict]:
    """One copy of the set's database per collection word assignment, from one vocabulary.

    The vocabulary is rebuilt now with the defaults (the cached database's may be older), in
    a copy; each assignment then gets a copy of that and assigns every photo. ``exact`` makes
    the vocabulary's graph search the exact one (:meth:`Vocabulary.predict`) for this run.

    Returns
    -------
    ``{kind: database path}`` and the figures of the run (vocabulary, assignment seconds with
    load averages, same-word share between the kinds).
    """
    from index.bow import run_bow
    from index.store import Store, decode_array
    from index.vocab import read_vocabulary, run_vocab
    from index.vocab_settings import VocabConfig

    info: dict = {}
    base = _copy_db(db, bench_db(f"unseen_{name}_assign_base"))
    store = Store(base)
    try:
        with timed(info, "vocab"):
            v = run_vocab(store, VocabConfig(rebuild=True), progress=False)
        info["vocab"].update({k: v[k] for k in ("n_words", "n_train", "method", "index_kind")})
    finally:
        store.close()
    out, words = {}, {}
    for kind in kinds:
        if kind not in ASSIGN:
            raise ValueError(f"unknown assignment {kind!r}; choose from {', '.join(ASSIGN)}")
        path = _copy_db(base, bench_db(f"unseen_{name}_assign_{kind}"))
        store = Store(path)
        try:
            if kind == "hnsw":
                # the graph databases stored before the words' inverted file: stored in this
                # copy, it is the one read back and assigned with (as in such a database)
                import faiss

                graph = read_vocabulary(store)._hnsw()
                store.con.execute("UPDATE vocabularies SET assign_index = ?",
                                  [faiss.serialize_index(graph).tobytes()]).fetchall()
            vocab = read_vocabulary(store)
            if kind in ("hnsw", "lists") and hasattr(vocab.graph(), "hnsw") != (kind == "hnsw"):
                raise RuntimeError(f"{kind}: the vocabulary read back assigns through another index")
            if kind == "exact":
                vocab.predict_fast = vocab.predict  # this instance only: the flat search of every word
            with timed(info, f"assign_{kind}") as rec:
                c = run_bow(store, vocab)
            rec.update({"images": c["images"], "assign_seconds": c["assign_seconds"]})
            fw = store.query_df("SELECT image_id, words FROM feature_words ORDER BY image_id")
            words[kind] = np.concatenate([decode_array(b, np.int32) for b in fw["words"]])
        finally:
            store.close()
        out[kind] = path
    kinds_done = list(words)
    for i, ka in enumerate(kinds_done):
        for kb in kinds_done[i + 1:]:
            a, b = words[ka], words[kb]
            key = "same_word_share" if len(kinds_done) == 2 else f"same_word_share_{ka}_{kb}"
            info[key] = round(float(np.mean(a == b)), 5) if len(a) == len(b) else None
    if words:
        info["descriptors"] = int(len(next(iter(words.values()))))
    return out, info


def variants() -> dict:
    """Retrieval settings compared (``default`` is what ``placemine`` runs)."""
    from index.retrieval import RetrieveConfig

    base = RetrieveConfig()
    # "before": the re-rank as it was before the Hamming embedding (cosine, every word
    # correspondence, verified photos first by inliers), which is also what a query does on a
    # database indexed before the embedding
    return {"default": base,
            "before (no embedding, tiered inliers)": dataclasses.replace(base, hamming=False, fusion="tiers"),
            "tfidf_only": dataclasses.replace(base, spatial=False)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sets", nargs="+", default=["tune62", "mixed226", "validation"])
    ap.add_argument("--variants", nargs="+", default=None, help="names from variants() (default: all)")
    ap.add_argument("--assign", nargs="+", default=None, choices=ASSIGN,
                    help="compare the collection's word assignment (each its own copy of the database)")
    ap.add_argument("--no-anchor", action="store_true")
    ap.add_argument("--words", type=int, default=4096, help="pycolmap vocab tree words")
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    res: dict = {**run_started(), "metric": f"mAP of the top-{TOP} list", "sets": {}}
    vs = variants()
    names = args.variants or list(vs)
    for s in args.sets:
        prep: dict = {}
        with timed(prep, "prepare"):
            db, labels = prepare(s, args.workers)
        out: dict = {"photos": len(labels), "prepare_seconds": round(prep["prepare"]["seconds"], 1),
                     "prepare_loadavg_start": prep["prepare"]["loadavg_start"],
                     "prepare_loadavg_end": prep["prepare"]["loadavg_end"], "tuning": s != "validation"}
        if args.assign:
            dbs, out["assignment"] = assigned_copies(db, s, args.assign)
            print(s, "assignment", out["assignment"], flush=True)
            for kind, path in dbs.items():
                for n in names:
                    rk, info = placemine_rankings(path, vs[n])
                    out[f"placemine_{n}_assign_{kind}"] = {**top_map(sorted(labels), labels, rk), **info}
                    print(s, n, kind, out[f"placemine_{n}_assign_{kind}"], flush=True)
            db = dbs.get("lists", dbs.get("hnsw", db))  # the anchor's features are the same in every copy
            for kind in ("lists", "hnsw"):  # the default's row: the assignment placemine runs
                if f"placemine_default_assign_{kind}" in out:
                    out["placemine_default"] = out[f"placemine_default_assign_{kind}"]
                    break
        for n in names if not args.assign else []:
            rk, info = placemine_rankings(db, vs[n])
            out[f"placemine_{n}"] = {**top_map(sorted(labels), labels, rk), **info}
            print(s, n, out[f"placemine_{n}"], flush=True)
        if not args.no_anchor:
            rk, info = anchor_rankings(db, args.words, args.iterations, args.rounds, 2)
            out["pycolmap_vocab_tree"] = {**top_map(sorted(labels), labels, rk), **info}
            print(s, "pycolmap", out["pycolmap_vocab_tree"], flush=True)
            pc = out["pycolmap_vocab_tree"][f"mAP@{TOP}"]
            out["ratio_default_over_pycolmap"] = round(out.get("placemine_default", {}).get(f"mAP@{TOP}", 0) / pc, 3)
        res["sets"][s] = out
    write_report(res, args.out)


if __name__ == "__main__":
    main()
