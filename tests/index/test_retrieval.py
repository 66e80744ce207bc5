"""Retrieval: word correspondences, the spatial check, and same-place photos ranked first."""

from __future__ import annotations

import numpy as np
import pytest

from index.features import ExtractConfig, run_extract
from index.ingest import run_ingest
from index.pairs import PairsConfig, run_retrieve
from index.retrieval import (
    Hit,
    RetrieveConfig,
    open_retriever,
    retrieve,
    spatial_inliers,
    word_correspondences,
)
from index.store import Store
from index.vocab import VocabConfig, run_vocab
from tests.conftest import hold_out_one_per_place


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
    import index.retrieval as retrieval

    # many correspondences (the orientation-window path), rotations near +-pi (its wrap-around)
    cases = [_similar_pair(80, 900, seed=s, th=th) for s, th in [(0, 0.4), (1, 3.1), (2, -3.1), (3, 0.0)]]
    windowed = [spatial_inliers(*c) for c in cases]
    assert all(len(c[1]) > retrieval._WINDOW_MIN_CORRESPONDENCES for c in cases)
    monkeypatch.setattr(retrieval, "_WINDOW_MIN_CORRESPONDENCES", 10**9)
    dense = [spatial_inliers(*c) for c in cases]
    assert windowed == dense
    assert all(70 <= n <= 95 for n in dense)


def test_spatial_inliers_find_planted_transform():
    kp_a, wa, kp_b, wb = _similar_pair(60, 300)
    n = spatial_inliers(kp_a, wa, kp_b, wb)
    assert 55 <= n <= 70
    # the same words at unrelated positions: few inliers
    rng = np.random.default_rng(1)
    kp_r = kp_b.copy()
    kp_r[:, :2] = rng.uniform(0, 1000, (len(kp_b), 2))
    assert spatial_inliers(kp_a, wa, kp_r, wb) < 12
    assert spatial_inliers(kp_a[:2], wa[:2], kp_b[:2], wb[:2]) == 0


@pytest.fixture(scope="module")
def collection(synth_small, tmp_path_factory):
    """synth_small minus one held-out photo per place, indexed end to end."""
    src = synth_small / "images"
    root = tmp_path_factory.mktemp("coll") / "images"
    held = hold_out_one_per_place(src, root)
    store = Store(root.parent / "db.duckdb")
    run_ingest(store, root)
    run_extract(store, ExtractConfig(max_image_size=480, max_features=1500), workers=1, progress=False)
    run_vocab(store, VocabConfig(n_words=256))
    run_retrieve(store, PairsConfig(k=5, retrieval=RetrieveConfig(shortlist=30)), progress=False)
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
        hits = retr.query(kp, words, k=3, exclude_image_id=i)
        assert i not in [h.image_id for h in hits]
        n_q += 1
        n_ok += all(labels[h.image_id] == lab for h in hits)
        # verified same-place hits come first, with their inliers in the score
        assert hits[0].n_inliers >= 12 and hits[0].score >= hits[0].n_inliers
    assert n_ok == n_q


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
    from index.pairs import read_candidate_pairs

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
    # the budgeted default: exactly the budget, the same graph whether resumed or not
    assert len(again["image_id_a"]) == 4 * n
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


@pytest.mark.bench
def test_bench_scale_100k_images():
    """Scale simulation (bench/retrieval_scale.py) at 100k images: query <= 50 ms."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    from bench.retrieval_scale import simulate

    r = simulate(100_000, 2**20, 2000, 1.0, queries=10, seed=0)
    assert r["query_ms_median"] <= 50
