"""Scene votes from the collection's own visual words: does the SIFT index add to the scene
descriptors where no photo verifies? Five-fold cross-validation over the Im2GPS3k authors
that ``bench/geoloc_real.py`` never reports on (the protocol of ``bench/geoloc_cv.py``).

    .venv/bin/python bench/geoloc_words_cv.py --db FILE [--groups 1024] [--json out.json]

``--db`` is an indexed and described database (``bench/distractors.py --keep``'s, described
with every kind of ``geoloc_real.ALL_KINDS``). Each photo's words (``feature_words``, the
vocabulary of ``placemine index``) are grouped into ``--groups`` groups of the vocabulary's
centroids (faiss k-means over the centroids: a coarse vocabulary nested in the fine one) or
kept as they are (all words), weighted by sqrt(tf) x idf and L2-normalised; neighbours by
cosine. Each estimate is the scale vote (``geoloc.geo.scale_vote``) of the vote's k = N / 4
neighbours weighted as the defaults weigh them (``neighbour_weights``, tau 0.4 on ``1 - cos``
for the words):

* the default scene descriptors alone (the defaults' kNN vote);
* the words alone;
* both, fused: each list's weights normalised to sum 1, one vote over the two lists;
* the prior (the database's densest point) and the tiny-image + Lab 1-NN baseline.

Exploratory: nothing in placemine uses the words for geolocation yet. Nothing here reads a
report photo.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.geoloc_cv import author_folds, report_rows, write_report  # noqa: E402
from bench.geoloc_real import im2gps_photos  # noqa: E402
from bench.measure import run_started, timed  # noqa: E402
from geoloc.geo import haversine_km, prior_position, scale_vote  # noqa: E402
from geoloc.knn import DescriptorIndex, IndexConfig  # noqa: E402
from geoloc.locate import THRESHOLDS_KM, LocateConfig, neighbour_weights, neighbours_for  # noqa: E402
from index.store import Store  # noqa: E402


def word_vectors(store: Store, image_ids: np.ndarray, groups: int | None, seed: int = 1):
    """(N, G) scipy CSR float32: each photo's L2-normalised sqrt(tf) x idf over the word
    groups (``groups`` None: the words themselves), rows in ``image_ids`` order."""
    import faiss
    from scipy import sparse

    cents = np.stack(store.query_df("SELECT centroid FROM vocab_words ORDER BY word_id")["centroid"]).astype(np.float32)
    fw = store.query_df("SELECT image_id, words FROM feature_words")
    words = {int(i): np.frombuffer(b, np.int32) for i, b in zip(fw["image_id"], fw["words"], strict=True)}
    if groups:
        km = faiss.Kmeans(cents.shape[1], groups, niter=20, seed=seed)
        km.train(cents)
        group_of = km.index.search(cents, 1)[1][:, 0]
    else:
        group_of, groups = np.arange(len(cents)), len(cents)
    per = [group_of[words.get(int(i), np.zeros(0, np.int32))] for i in image_ids]
    rows = np.repeat(np.arange(len(per)), [len(p) for p in per])
    h = sparse.csr_matrix((np.ones(len(rows), np.float32), (rows, np.concatenate(per))), shape=(len(per), groups))
    h.sum_duplicates()
    df = np.asarray((h > 0).sum(0)).ravel()
    idf = np.log(len(per) / np.maximum(df, 1)).astype(np.float32)
    h.data = np.sqrt(h.data)  # burstiness, as the retrieval index weighs tf
    t = h @ sparse.diags(idf)
    norm = np.sqrt(np.asarray(t.multiply(t).sum(1)).ravel())
    return (sparse.diags(1 / np.maximum(norm, 1e-9)) @ t).tocsr()


def fused_vote(lists, db_lat, db_lon, loc: LocateConfig) -> tuple[float, float]:
    """One scale vote over several (distances, indices) neighbour lists, each list's weights
    normalised to sum 1."""
    lat, lon, w = [], [], []
    for d, i in lists:
        wi = neighbour_weights(d, loc)
        lat.append(db_lat[i])
        lon.append(db_lon[i])
        w.append(wi / wi.sum())
    lat, lon, w = np.concatenate(lat), np.concatenate(lon), np.concatenate(w)
    v = scale_vote(lat, lon, w, member_km=loc.bandwidth_km)
    return float(lat[v.index]), float(lon[v.index])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--db", required=True)
    ap.add_argument("--groups", type=int, default=1024, help="word groups (0: the words themselves too)")
    ap.add_argument("--seed", type=int, default=0, help="geoloc_real.py's split seed")
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--json", dest="json_out", default=None)
    args = ap.parse_args()
    head = run_started()
    timings: dict = {}
    store = Store(args.db, read_only=True)
    full, author, _ = im2gps_photos(store)
    with timed(timings, "word vectors"):
        mats = {f"words, {g} groups" if g else "words, all": word_vectors(store, full.image_ids, g or None)
                for g in dict.fromkeys((args.groups, 0))}
    store.close()
    pool, fold = author_folds(author, args.seed, args.folds)
    hits: dict[str, np.ndarray] = {}
    n_total = 0
    loc = LocateConfig()

    def add(name: str, err: np.ndarray) -> None:
        hits.setdefault(name, np.zeros(len(THRESHOLDS_KM)))
        hits[name] += np.array([(err <= t).sum() for t in THRESHOLDS_KM])

    with timed(timings, "cross-validation"):
        for f in range(args.folds):
            qm, dm = np.isin(np.arange(len(full)), pool[fold == f]), np.isin(np.arange(len(full)), pool[fold != f])
            q, db = full.subset(qm), full.subset(dm)
            n_total += len(q)
            k = neighbours_for(loc, len(db))
            base = DescriptorIndex(IndexConfig(kinds=("tiny", "lab"), weights=(1.0, 1.0))).fit(db.descriptors)
            nb = base.search({kk: q.descriptors[kk] for kk in ("tiny", "lab")}, 1)[1][:, 0]
            add("baseline tiny16+Lab 1-NN", haversine_km(q.lat_deg, q.lon_deg, db.lat_deg[nb], db.lon_deg[nb]))
            add("prior only (the database's densest point)",
                haversine_km(q.lat_deg, q.lon_deg, *prior_position(db.lat_deg, db.lon_deg)))
            lists = {"scene": DescriptorIndex(IndexConfig()).fit(db.descriptors).search(
                {kk: q.descriptors[kk] for kk in IndexConfig().kinds}, k)}
            for name, m in mats.items():
                sim = (m[qm] @ m[dm].T).toarray()
                order = np.argsort(-sim, axis=1)[:, :k]
                lists[name] = (1.0 - np.take_along_axis(sim, order, 1), order)  # distance: 1 - cosine
            variants = {"scene descriptors (the defaults' kNN vote)": ("scene",)}
            variants.update({f"{name} alone": (name,) for name in mats})
            variants.update({f"scene descriptors + {name}, fused": ("scene", name) for name in mats})
            for label, parts in variants.items():
                est = np.array([fused_vote([(lists[p][0][r], lists[p][1][r]) for p in parts],
                                           db.lat_deg, db.lon_deg, loc) for r in range(len(q))])
                add(label, haversine_km(q.lat_deg, q.lon_deg, est[:, 0], est[:, 1]))
            print(f"fold {f}: {len(q)} queries against {len(db)}", flush=True)
    write_report(head, n_total, args.folds, report_rows(hits, n_total), timings, args.json_out)

if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "2")
    main()
