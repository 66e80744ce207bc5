"""Retrieval: word correspondences, the spatial check, and same-place photos ranked first."""

from __future__ import annotations

import dataclasses
import shutil

import cv2
import numpy as np
import pytest

from index.features import rootsift
from index.pairs import PairsConfig, run_retrieve
from index.retrieval import Hit, RetrieveConfig, open_retriever, retrieve
from index.search import feature_overlap, ratio_correspondences
from index.spatial import word_correspondences
from index.store import Store
from tests.index.test_spatial import spatial_check


def test_word_correspondences():
    a = np.array([5, 1, 5, 9, 7])
    b = np.array([5, 9, 9, 3, 1, 1, 1, 1, 1])
    ia, ib = word_correspondences(a, b, max_occurrence=4)
    pairs = sorted(zip(ia.tolist(), ib.tolist(), strict=True))
    # word 5: a{0,2} x b{0}; word 9: a{3} x b{1,2}; word 1 occurs 5 times in b: skipped
    assert pairs == [(0, 0), (2, 0), (3, 1), (3, 2)]
    assert len(word_correspondences(a, np.zeros(0, int))[0]) == 0


def _similar_pair(n_in: int, n_out: int, seed: int = 0, th: float = 0.4):
    rng = np.random.default_rng(seed)
    n = n_in + n_out
    kp_a = np.c_[rng.uniform(0, 1000, (n, 2)), rng.uniform(2, 8, n), rng.uniform(-np.pi, np.pi, n)]
    s, t = 0.7, np.array([120.0, -40.0])
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    kp_b = kp_a.copy()
    kp_b[:, :2] = s * kp_a[:, :2] @ R.T + t
    kp_b[:, 2] *= s
    kp_b[:, 3] += th
    kp_b[n_in:] = np.c_[rng.uniform(0, 1000, (n_out, 2)), rng.uniform(2, 8, n_out),
                        rng.uniform(-np.pi, np.pi, n_out)]
    words = rng.permutation(5000)[:n]
    return kp_a.astype(np.float32), words, kp_b.astype(np.float32), words.copy()


def test_spatial_inliers_windowed_equals_dense(monkeypatch):
    import index.spatial as spatial

    # many correspondences (the orientation-window path), rotations near +-pi (its wrap-around)
    cases = [_similar_pair(80, 900, seed=s, th=th) for s, th in [(0, 0.4), (1, 3.1), (2, -3.1), (3, 0.0)]]
    windowed = [spatial_check(*c) for c in cases]
    assert all(len(c[1]) > spatial._WINDOW_MIN_CORRESPONDENCES for c in cases)
    monkeypatch.setattr(spatial, "_WINDOW_MIN_CORRESPONDENCES", 10**9)
    dense = [spatial_check(*c) for c in cases]
    assert windowed == dense
    assert all(70 <= n <= 95 for n in dense)


def test_spatial_inliers_find_planted_transform():
    kp_a, wa, kp_b, wb = _similar_pair(60, 300)
    n = spatial_check(kp_a, wa, kp_b, wb)
    assert 55 <= n <= 70
    # the same words at unrelated positions: few inliers
    rng = np.random.default_rng(1)
    kp_r = kp_b.copy()
    kp_r[:, :2] = rng.uniform(0, 1000, (len(kp_b), 2))
    assert spatial_check(kp_a, wa, kp_r, wb) < 12
    assert spatial_check(kp_a[:2], wa[:2], kp_b[:2], wb[:2]) == 0


def _repeated_structure_collection():
    """A query, its true match and a distractor that shares only a row of repeated windows.

    The query shows 30 distinct features (words 100-129) and four identical windows (each
    four features of words 10-13). The true match (image 1) sees 14 of the distinct features,
    shifted; the distractor (image 2, another place) has the same row of windows one window
    along, so the shift by one window period aligns 16 correspondences. Images 3-5 are noise.
    """
    from index.bow import InvertedFile, bag_of_words

    rng = np.random.default_rng(38)

    def kp(xy):
        xy = np.asarray(xy, np.float32).reshape(-1, 2)
        return np.c_[xy, np.full(len(xy), 3.0), np.zeros(len(xy))].astype(np.float32)

    corners = np.array([[0, 0], [20, 0], [0, 30], [20, 30]], np.float32)
    windows = np.concatenate([corners + [x, 800] for x in (100, 300, 500, 700)])
    wwin = np.tile(np.arange(10, 14), 4)
    true_xy = rng.uniform(50, 950, (30, 2))
    q = (kp(np.r_[true_xy, windows]), np.r_[np.arange(100, 130), wwin].astype(np.int32))
    noise = [(kp(rng.uniform(0, 1000, (40, 2))), (500 + 40 * i + np.arange(40)).astype(np.int32)) for i in range(5)]
    t = (kp(np.r_[true_xy[:14] + [50, 20], noise[0][0][:, :2]]), np.r_[np.arange(100, 114), noise[0][1]].astype(np.int32))
    d = (kp(np.r_[windows + [200, 0], noise[1][0][:, :2]]), np.r_[wwin, noise[1][1]].astype(np.int32))
    imgs = {1: t, 2: d, 3: noise[2], 4: noise[3], 5: noise[4]}
    w_all, s_all, tf_all = [], [], []
    for slot, i in enumerate(sorted(imgs)):
        w, tf = bag_of_words(imgs[i][1])
        w_all.append(w)
        s_all.append(np.full(len(w), slot))
        tf_all.append(tf)
    ivf = InvertedFile(1000, "sqrt").fit(np.concatenate(w_all), np.concatenate(s_all), np.concatenate(tf_all),
                                         np.array(sorted(imgs)))

    def features(ids):
        return {i: (*imgs[i], np.zeros(len(imgs[i][1]), np.uint64)) for i in ids if i in imgs}

    return q, ivf, features


def test_repeated_structure_counts_once_and_the_true_match_ranks_first():
    from index.retrieval import Retriever
    from index.spatial import distinct_inliers

    (kq, wq), ivf, features = _repeated_structure_collection()
    sig = np.zeros(len(wq), np.uint64)
    feats = features([1, 2])
    # the shift by one window period: 16 distinct features agree, but they are four words
    # repeated four times, inside four small windows
    assert spatial_check(kq, wq, feats[2][0], feats[2][1]) == 16
    ia = np.arange(30, 46)
    ib = np.r_[np.arange(4, 16), np.arange(0, 4)]  # query window k -> distractor window k - 1
    assert distinct_inliers(ia, ib, kq, feats[2][0], wq, (50.0, 50.0)) == 4
    cfg = RetrieveConfig(inlier_spread=0.02)
    hits = Retriever(ivf, features, cfg).query(kq, wq, k=5, signatures=sig)
    assert [h.image_id for h in hits[:2]] == [1, 2], [(h.image_id, h.n_inliers, h.score) for h in hits]
    assert hits[0].n_inliers >= cfg.min_spatial_inliers > hits[1].n_inliers
    # counted per feature (the count before issue 38) the distractor verified and came first
    old = Retriever(ivf, features, dataclasses.replace(cfg, inlier_spread=0.0, fusion="logistic"))
    assert old.query(kq, wq, k=5, signatures=sig)[0].image_id == 2


def _chain_collection():
    """A query, a photo it verifies (1) and a photo of the same place that shares no word with
    the query but 20 placed features with photo 1 (2: another device or light); 3-5 share a
    few of the query's words at random places (unverified look-alikes)."""
    from index.bow import InvertedFile, bag_of_words

    rng = np.random.default_rng(7)

    def kp(xy):
        xy = np.asarray(xy, np.float32).reshape(-1, 2)
        return np.c_[xy, np.full(len(xy), 3.0), np.zeros(len(xy))].astype(np.float32)

    q_xy, p_xy = rng.uniform(50, 950, (30, 2)), rng.uniform(50, 950, (20, 2))
    q = (kp(q_xy), np.arange(100, 130, dtype=np.int32))
    imgs = {1: (kp(np.r_[q_xy[:20] + [40, 10], p_xy]), np.r_[np.arange(100, 120), np.arange(200, 220)]),
            2: (kp(np.r_[p_xy + [-30, 25], rng.uniform(0, 1000, (20, 2))]),
                np.r_[np.arange(200, 220), np.arange(300, 320)])}
    for i in (3, 4, 5):
        imgs[i] = (kp(rng.uniform(0, 1000, (30, 2))), np.r_[100 + 3 * i + np.arange(3), 400 + 30 * i + np.arange(27)])
    imgs = {i: (k_, w.astype(np.int32)) for i, (k_, w) in imgs.items()}
    parts = [(bag_of_words(imgs[i][1]), slot) for slot, i in enumerate(sorted(imgs))]
    ivf = InvertedFile(1000, "sqrt").fit(np.concatenate([w for (w, _), _ in parts]),
                                         np.concatenate([np.full(len(w), s) for (w, _), s in parts]),
                                         np.concatenate([tf for (_, tf), _ in parts]), np.array(sorted(imgs)))
    return q, ivf, lambda ids: {i: (*imgs[i], np.zeros(len(imgs[i][1]), np.uint64)) for i in ids if i in imgs}


def test_query_expansion_verifies_a_photo_through_a_verified_hit():
    from index.retrieval import Retriever

    (kq, wq), ivf, features = _chain_collection()
    sig = np.zeros(len(wq), np.uint64)
    plain = Retriever(ivf, features, RetrieveConfig(query_expansion=False)).query(kq, wq, k=5, signatures=sig)
    assert plain[0].image_id == 1 and 2 not in [h.image_id for h in plain]  # no word in common
    hits = Retriever(ivf, features, RetrieveConfig()).query(kq, wq, k=5, signatures=sig)  # expansion: the default
    assert [h.image_id for h in hits[:2]] == [1, 2], [(h.image_id, h.n_inliers, h.score) for h in hits]
    # verified through photo 1, with the fewer inliers of the two links, above every unverified hit
    assert hits[1].extra == {"via": 1} and 12 <= hits[1].n_inliers <= 20 and hits[0].extra == {}
    assert min(h.score for h in hits[:2]) > max(h.score for h in hits[2:])
    assert all(h.n_inliers < 12 for h in hits[2:])


def test_verified_hits_rank_above_unverified_ones():
    from index.retrieval import fuse_scores

    cfg = RetrieveConfig()
    n = cfg.min_spatial_inliers
    sim = np.array([1e-3, 0.9, 1.0, 0.0])
    inl = np.array([n, n - 1, 0, n])
    score = fuse_scores(sim, inl, cfg)
    assert min(score[[0, 3]]) > max(score[[1, 2]])
    assert np.all((score >= 0) & (score <= 1))
    # within a tier the score grows with the similarity and with verified inliers
    assert fuse_scores(np.array([0.1, 0.2]), np.array([n, n]), cfg)[1] > fuse_scores(np.array([0.1]),
                                                                                      np.array([n]), cfg)[0]
    assert fuse_scores(np.array([0.1]), np.array([n + 5]), cfg)[0] > fuse_scores(np.array([0.1]),
                                                                                  np.array([n]), cfg)[0]
    # the logistic of every inlier (the score before issue 38) let an unverified hit first
    old = fuse_scores(sim, inl, cfg, "logistic")
    assert old[1] > old[0]


@pytest.fixture(scope="module")
def collection(retrieval_db, tmp_path_factory):
    """synth_small minus one held-out photo per place, indexed end to end (a copy)."""
    db, held = retrieval_db
    copy = tmp_path_factory.mktemp("coll") / "db.duckdb"
    shutil.copy(db, copy)
    store = Store(copy)
    im = store.query_df("SELECT image_id, path FROM images")
    labels = {int(i): p.split("/")[0] for i, p in zip(im["image_id"], im["path"], strict=True)}
    yield store, labels, held
    store.close()


def test_collection_queries_rank_same_place_first(collection):
    store, labels, _ = collection
    retr = open_retriever(store, RetrieveConfig(k=5, shortlist=30))
    n_ok = n_q = 0
    for i, lab in labels.items():
        if lab == "distractors":
            continue
        kp, words = retr._get([i])[i]
        sigs = retr.signatures(i)
        assert sigs is not None and sigs.dtype == np.uint64 and len(sigs) == len(words)
        hits = retr.query(kp, words, k=3, exclude_image_id=i, signatures=sigs)
        assert i not in [h.image_id for h in hits]
        n_q += 1
        n_ok += all(labels[h.image_id] == lab for h in hits)
        # same-place hits come first; the score is a probability, high with many inliers
        assert hits[0].n_inliers >= 12 and 0.9 < hits[0].score <= 1.0
        assert all(0 <= h.score <= 1 and 0 <= h.similarity <= 1 for h in hits)
        assert hits[0].similarity != hits[0].tfidf  # the Hamming-embedding similarity, not the cosine
        # without signatures (a database indexed before the embedding): the re-rank before it,
        # cosine similarity and verified photos first with their inliers in the score
        plain = retr.query(kp, words, k=3, exclude_image_id=i)
        assert plain[0].similarity == plain[0].tfidf and plain[0].score >= plain[0].n_inliers >= 12
        assert all(labels[h.image_id] == lab for h in plain)
    assert n_ok == n_q


def test_query_results_do_not_depend_on_the_cache_size(collection):
    """A cache smaller than the shortlist still re-ranks every shortlisted photo.

    Before, a cached photo could be evicted by loading the rest of its query's shortlist and
    then was left out of the spatial check, so the lists changed with ``cache_images``.
    """
    store, labels, _ = collection
    big = open_retriever(store, RetrieveConfig(k=5, shortlist=30, cache_images=4096))
    small = open_retriever(store, RetrieveConfig(k=5, shortlist=30, cache_images=3))
    n_checked = 0
    for i in list(labels)[:12]:
        got = []
        for retr in (big, small):
            kp, words = retr._get([i])[i]
            hits = retr.query(kp, words, k=10, exclude_image_id=i, signatures=retr.signatures(i))
            got.append([(h.image_id, h.n_inliers, h.score) for h in hits])
        assert got[0] == got[1]
        n_checked += sum(n > 0 for _, n, _ in got[0])
    assert n_checked > 12  # the re-rank ran (photos with inliers), so the comparison means something
    assert len(small._cache) <= 30  # bounded by the shortlist, not the collection


def test_retrieve_photo_not_in_collection(collection):
    store, labels, held = collection
    for place, photo in held.items():
        hits = retrieve(store, photo, k=4)
        assert all(isinstance(h, Hit) for h in hits)
        assert [labels[h.image_id] for h in hits[:4]] == [place] * 4
        image_id, score = hits[0]  # unpacks as (image_id, score)
        assert score == hits[0].score
        assert [h.score for h in hits] == sorted((h.score for h in hits), reverse=True)


def test_query_expansion_and_no_spatial(collection):
    store, labels, held = collection
    photo = next(iter(held.values()))
    place = next(iter(held))
    for cfg in (RetrieveConfig(query_expansion=True, shortlist=30), RetrieveConfig(spatial=False)):
        hits = retrieve(store, photo, k=3, cfg=cfg)
        assert [labels[h.image_id] for h in hits] == [place] * 3
    plain = retrieve(store, photo, k=3, cfg=RetrieveConfig(spatial=False))
    assert all(h.n_inliers == 0 for h in plain)


def test_retrieve_resumes_without_duplicates(collection):
    from index.pair_store import read_candidate_pairs

    store, labels, _ = collection
    n = len(labels)
    cfg = PairsConfig(k=4, chunk_images=4, retrieval=RetrieveConfig(shortlist=30))
    first = run_retrieve(store, cfg, progress=False, max_chunks=1)  # "interrupted" after a chunk
    assert first["queries"] == 4 and store.count("candidate_queries") == 4
    second = run_retrieve(store, cfg, progress=False)
    assert second["queries_skipped"] == 4 and second["queries"] == n - 4
    resumed = read_candidate_pairs(store)
    assert run_retrieve(store, cfg, progress=False)["queries"] == 0  # all done: nothing redone
    store.con.execute("DELETE FROM candidate_queries").fetchall()  # forces a fresh full run
    full = run_retrieve(store, PairsConfig(k=4, retrieval=RetrieveConfig(shortlist=30)), progress=False)
    assert full["queries"] == n and full["queries_skipped"] == 0
    again = read_candidate_pairs(store)
    for key in ("image_id_a", "image_id_b", "rank"):
        np.testing.assert_array_equal(resumed[key], again[key])
    assert store.query_df("SELECT status FROM runs WHERE stage = 'retrieve' ORDER BY run_id")["status"][-1] == "ok"
    np.testing.assert_allclose(resumed["score"], again["score"])
    # the budgeted default: at most the budget (pairs of next to no chance are left out),
    # every photo its 4 best, the same graph whether resumed or not
    assert len(again["image_id_a"]) <= 4 * n
    assert np.bincount(np.r_[again["image_id_a"], again["image_id_b"]])[1:].min() >= 4
    # other settings (top-k lists cut to one pair per image): old lists dropped, best ranks kept
    topk = PairsConfig(k=4, selection="topk", retrieval=RetrieveConfig(shortlist=30))
    run_retrieve(store, topk, progress=False)
    lists = read_candidate_pairs(store)
    c = run_retrieve(store, PairsConfig(k=4, selection="topk", max_pairs_per_image=1.0,
                                         retrieval=RetrieveConfig(shortlist=30)), progress=False)
    kept = read_candidate_pairs(store)
    assert c["queries"] == n and len(kept["image_id_a"]) == n < len(lists["image_id_a"])
    full_pairs = set(zip(lists["image_id_a"].tolist(), lists["image_id_b"].tolist(), strict=True))
    assert set(zip(kept["image_id_a"].tolist(), kept["image_id_b"].tolist(), strict=True)) <= full_pairs
    assert kept["rank"].max() <= np.sort(lists["rank"])[n - 1]


def test_candidate_pairs_columns_have_one_meaning_each(collection):
    from index.pair_store import read_candidate_lists, read_candidate_pairs

    store, labels, _ = collection
    run_retrieve(store, PairsConfig(k=5, retrieval=RetrieveConfig(shortlist=30)), progress=False)
    p = read_candidate_pairs(store)
    src = store.query_df("SELECT source FROM candidate_pairs ORDER BY image_id_a, image_id_b")["source"]
    ret, exp = src == "retrieval", src == "expansion"
    assert ret.any()
    assert ((p["score"][ret] >= 0) & (p["score"][ret] <= 1)).all()  # a probability
    assert ((p["tfidf"] >= 0) & (p["tfidf"] <= 1 + 1e-6)).all() and (p["tfidf"][ret] > 0).all()
    assert (p["n_inliers"] >= 0).all() and (p["n_inliers"][ret] >= 12).any()
    assert (p["score"][exp] == 0).all() and (p["n_shared"][exp] >= 1).all() and (p["n_inliers"][exp] == 0).all()
    # many spatial inliers: a high probability; a same-place pair scores above a cross-place one
    strong = ret & (p["n_inliers"] >= 30)
    assert strong.any() and (p["score"][strong] > 0.9).all()
    same = np.array([labels[int(a)] == labels[int(b)] for a, b in zip(p["image_id_a"], p["image_id_b"], strict=True)])
    if (ret & ~same).any():
        assert np.median(p["score"][ret & same]) > np.median(p["score"][ret & ~same])
    # the lists keep the split columns too, and the graph's pairs are taken from them
    lists = read_candidate_lists(store)
    key = dict(zip(zip(lists["image_id_a"].tolist(), lists["image_id_b"].tolist(), strict=True),
                   zip(lists["score"].tolist(), lists["n_inliers"].tolist(), strict=True), strict=True))
    for a, b, sc, n in zip(p["image_id_a"][ret], p["image_id_b"][ret], p["score"][ret], p["n_inliers"][ret],
                           strict=True):
        assert key[(int(a), int(b))] == (pytest.approx(sc), n)


def test_retrieve_gives_an_older_database_its_embedding(collection, tmp_path):
    """A database indexed before the Hamming embedding (no embedding, no signatures): retrieve
    fits the embedding, backfills the signatures and redoes the lists with them; a query
    before that re-ranks without it."""
    import shutil

    from index.hamming import missing_signatures, read_embedding
    from index.pair_store import read_candidate_pairs

    store, labels, _ = collection
    store.con.execute("CHECKPOINT").fetchall()
    db = tmp_path / "copy.duckdb"
    shutil.copy(store.path, db)
    cfg = PairsConfig(k=5, retrieval=RetrieveConfig(shortlist=30))
    with Store(db) as s:
        with s.transaction():
            s.con.execute("DELETE FROM he_projection").fetchall()
            s.con.execute("DELETE FROM he_thresholds").fetchall()
            s.con.execute("UPDATE feature_words SET signatures = NULL").fetchall()
            s.con.execute("UPDATE candidate_queries SET state_hash = 'lists of v6'").fetchall()
        assert read_embedding(s) is None and missing_signatures(s) == len(labels)
        retr = open_retriever(s, RetrieveConfig(k=3, shortlist=30))
        i = next(j for j, lab in labels.items() if lab != "distractors")
        assert retr.signatures(i) is None
        kp, words = retr._get([i])[i]
        plain = retr.query(kp, words, k=3, exclude_image_id=i)  # the cosine re-rank, still ranked
        assert all(h.similarity == h.tfidf for h in plain) and plain[0].n_inliers >= 12
        c = run_retrieve(s, cfg, progress=False)
        assert c["bow_embedding_fitted"] is True and c["bow_signatures_backfilled"] == len(labels)
        assert c["queries"] == len(labels) and c["queries_skipped"] == 0  # the lists were redone
        assert missing_signatures(s) == 0 and read_embedding(s) is not None
        again = run_retrieve(s, cfg, progress=False)
        assert again["queries"] == 0 and "bow_embedding_fitted" not in again  # nothing left to do
        p = read_candidate_pairs(s)
        assert len(p["image_id_a"]) <= 5 * len(labels) and (p["n_inliers"] >= 12).any()


@pytest.mark.bench
def test_bench_scale_100k_images():
    """Scale simulation (bench/retrieval_scale.py) at 100k images: query <= 50 ms."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    from bench.retrieval_scale import simulate

    r = simulate(100_000, 2**20, 2000, 1.0, queries=10, seed=0)
    assert r["query_ms_median"] <= 50


def _sift(img):
    kps, desc = cv2.SIFT_create(1500).detectAndCompute(img, None)
    kp = np.array([[k.pt[0], k.pt[1], k.size / 2, np.radians(k.angle)] for k in kps], np.float32).reshape(-1, 4)
    return kp, rootsift(desc.reshape(-1, 128).astype(np.uint8))


def _texture(seed, h=360, w=480):
    rng = np.random.default_rng(seed)
    img = np.full((h, w), 128, np.uint8)
    for _ in range(400):
        x, y, r = int(rng.integers(0, w)), int(rng.integers(0, h)), int(rng.integers(2, 14))
        cv2.circle(img, (x, y), r, int(rng.integers(0, 256)), -1)
    return cv2.GaussianBlur(img, (3, 3), 0.8)


def test_feature_overlap_finds_a_shifted_view_and_nothing_in_empty_inputs():
    a = _texture(0)
    b = np.roll(a, 25, axis=1)
    (kp_a, x_a), (kp_b, x_b), (kp_c, x_c) = _sift(a), _sift(b), _sift(_texture(1))
    n, inl = feature_overlap(kp_a, x_a, kp_b, x_b)
    assert inl >= 0.5 * n > 50  # a translated view: most matches agree on the shift
    iq, ib = ratio_correspondences(x_a, x_b)
    assert len(np.unique(ib)) == len(ib) and np.all(np.diff(iq) > 0)  # one match per feature
    shift = kp_b[ib, 0] - kp_a[iq, 0]
    assert abs(np.median(shift) - 25) < 1
    assert feature_overlap(kp_a, x_a, kp_c, x_c)[1] < 10  # another texture
    none_kp, none_x = np.zeros((0, 4), np.float32), np.zeros((0, 128), np.float32)
    for q, b_ in (((none_kp, none_x), (kp_b, x_b)), ((kp_a, x_a), (none_kp, none_x)),
                  ((kp_a[:1], x_a[:1]), (kp_b[:1], x_b[:1]))):
        assert feature_overlap(*q, *b_) == (0, 0)
    # every feature twice: the two nearest are equally near, Lowe's ratio test keeps nothing
    assert feature_overlap(kp_a, x_a, np.repeat(kp_a, 2, 0), np.repeat(x_a, 2, 0)) == (0, 0)
