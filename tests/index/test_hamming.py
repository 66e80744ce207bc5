"""Hamming embedding: signatures, distances, the similarity, persistence, the v5 migration."""

from __future__ import annotations

import numpy as np
import pytest

from index.features import rootsift
from index.hamming import (
    MAX_HAMMING,
    HammingEmbedding,
    hamming,
    he_similarity,
    read_embedding,
    save_embedding,
    self_similarity,
)
from index.store import Store


def _descriptors(n, rng):
    return rootsift(rng.integers(0, 60, (n, 128)).astype(np.uint8))


def test_signatures_split_each_word_at_its_median():
    rng = np.random.default_rng(0)
    X = _descriptors(4000, rng)
    words = rng.integers(0, 8, len(X))
    he = HammingEmbedding(seed=3).fit(X, words, 10)
    assert he.projection_.shape == (64, 128) and he.thresholds_.shape == (10, 64)
    np.testing.assert_allclose(he.projection_ @ he.projection_.T, np.eye(64), atol=1e-5)
    sig = he.signatures(X, words)
    assert sig.dtype == np.uint64 and sig.shape == (len(X),)
    bits = np.unpackbits(sig.view(np.uint8).reshape(-1, 8), axis=1, bitorder="little")
    for w in range(8):  # each bit is set for about half of a word's descriptors
        share = bits[words == w].mean(axis=0)
        assert np.all(np.abs(share - 0.5) < 0.08)
    # words 8 and 9 had no training point: they take the global medians
    np.testing.assert_allclose(he.thresholds_[9], np.median(X @ he.projection_.T, axis=0), rtol=1e-5)


def test_hamming_distance_separates_near_from_unrelated_descriptors():
    rng = np.random.default_rng(1)
    X = _descriptors(2000, rng)
    words = np.zeros(len(X), np.int64)
    he = HammingEmbedding(seed=0).fit(X, words, 1)
    noisy = rootsift(np.clip(rng.integers(0, 60, (1, 128)) + 0, 0, 255).astype(np.uint8).repeat(200, 0)
                     + rng.integers(0, 3, (200, 128)).astype(np.uint8))
    s = he.signatures(noisy, np.zeros(200, np.int64))
    near = hamming(s[:-1], s[1:])
    far = hamming(he.signatures(X[:1000], words[:1000]), he.signatures(X[1000:], words[1000:]))
    assert np.median(near) < 12 and 26 < np.median(far) < 38
    assert hamming(np.array([0], np.uint64), np.array([2**64 - 1], np.uint64))[0] == 64


def test_he_similarity_is_one_for_an_image_against_itself_and_damps_bursts():
    idf = np.array([1.0, 2.0, 0.5], np.float32)
    words = np.array([0, 1, 2, 2])
    ia = np.array([0, 1, 2, 3, 2, 3])
    ib = np.array([0, 1, 2, 3, 3, 2])
    h = np.array([0, 0, 0, 0, 40, 40])  # the two features of word 2 are far from each other
    self_s = self_similarity(words, idf)
    s, keep = he_similarity(ia, ib, h, words, idf, self_s, self_s)
    assert s == pytest.approx(1.0) and keep.tolist() == [True] * 4 + [False] * 2
    # a burst: one query feature matching the same word 4 times counts like one match
    s1, _ = he_similarity(np.array([0]), np.array([0]), np.array([0]), np.array([0]), idf, 100.0, 100.0)
    s4, _ = he_similarity(np.zeros(4, int), np.arange(4), np.zeros(4, int), np.array([0]), idf, 100.0, 100.0)
    assert s4 == pytest.approx(2 * s1) and s4 < 4 * s1  # sqrt(4) = 2, not 4
    s_far, keep = he_similarity(ia, ib, np.full(6, MAX_HAMMING + 1), words, idf, self_s, self_s)
    assert s_far == 0.0 and not keep.any()


def test_embedding_round_trips_through_the_store(tmp_path):
    rng = np.random.default_rng(2)
    X = _descriptors(500, rng)
    he = HammingEmbedding(seed=5).fit(X, rng.integers(0, 16, len(X)), 16)
    with Store(tmp_path / "db.duckdb") as store:
        assert read_embedding(store) is None
        with store.transaction():
            save_embedding(store, he)
        back = read_embedding(store)
    np.testing.assert_array_equal(back.projection_, he.projection_)
    np.testing.assert_array_equal(back.thresholds_, he.thresholds_)


def _v7_database(path, monkeypatch):
    """A database as the release before the embedding wrote it (index schema v7), with
    old-style mixed scores in candidate_pairs / candidate_lists and words without signatures."""
    import index.schema
    from index.schema import INDEX_MIGRATIONS

    with monkeypatch.context() as m:
        m.setattr(index.schema, "INDEX_MIGRATIONS", INDEX_MIGRATIONS[:7])
        with Store(path) as store:
            assert store.schema_version("index") == 7
            store.con.execute(
                "INSERT INTO candidate_pairs VALUES (1, 2, 0.42, 1, 'retrieval'), (1, 3, 37.25, 2, 'retrieval'), "
                "(2, 3, 3, 41, 'expansion'), (3, 4, 0.3, 2, 'exhaustive')").fetchall()
            store.con.execute("INSERT INTO candidate_lists VALUES (1, 2, 0.42, 1), (1, 3, 37.25, 2)").fetchall()
            store.con.execute("INSERT INTO features (image_id, n_features, keypoints, descriptors, extract_scale, "
                              "extractor) VALUES (1, 3, ?, ?, 1.0, 'opencv-sift')",
                              [np.zeros((3, 4), np.float32).tobytes(), np.zeros((3, 128), np.uint8).tobytes()]
                              ).fetchall()
            store.con.execute("INSERT INTO feature_words VALUES (1, 3, ?)",
                              [np.array([0, 1, 2], np.int32).tobytes()]).fetchall()


def test_v8_migration_splits_the_old_score_and_adds_the_embedding(tmp_path, monkeypatch):
    from index.feature_source import store_feature_source
    from index.pair_store import read_candidate_lists, read_candidate_pairs
    from index.retrieval import RetrieveConfig, fuse_scores
    from index.schema import INDEX_MIGRATIONS

    path = tmp_path / "old.duckdb"
    _v7_database(path, monkeypatch)
    # a reader of the old database (read-only: not upgraded) sees the split columns already
    with Store(path, read_only=True) as store:
        assert store.schema_version("index") == 7
        old_view = read_candidate_pairs(store)
        assert store_feature_source(store)([1])[1][2] is None  # no signatures column: None
    with Store(path) as store:  # opening it for writing upgrades it
        assert store.schema_version("index") == len(INDEX_MIGRATIONS) >= 8
        assert store.has_table("he_projection") and store.has_table("he_thresholds")
        p = read_candidate_pairs(store)
        lists = read_candidate_lists(store)
        kp_words_sigs = store_feature_source(store)([1])
    got = {(int(a), int(b)): (t, n, m) for a, b, t, n, m in
           zip(p["image_id_a"], p["image_id_b"], p["tfidf"], p["n_inliers"], p["n_shared"], strict=True)}
    assert got[(1, 2)] == (pytest.approx(0.42), 0, 0)
    assert got[(1, 3)] == (pytest.approx(0.25), 37, 0)
    assert got[(2, 3)] == (0.0, 0, 3)
    assert got[(3, 4)] == (pytest.approx(0.3), 0, 0)
    # one meaning for score: the probability a query without the embedding gives, 0 for the
    # expansion pair (in no list), the cosine for the exhaustive one
    # (the migration's formula is the 'logistic' fusion of its release, index/schema.py v8;
    # `placemine retrieve` redoes the lists with the default fusion)
    want = fuse_scores(np.array([0.42, 0.25]), np.array([0, 37]), RetrieveConfig(fusion="logistic"))
    np.testing.assert_allclose(p["score"], [want[0], want[1], 0.0, 0.3], rtol=1e-9)
    assert 0 < p["score"][0] < 0.01 < 0.99 < p["score"][1] <= 1
    np.testing.assert_allclose(lists["score"], want, rtol=1e-9)
    assert lists["n_inliers"].tolist() == [0, 37]
    # the read-only reader of the v7 database said the same
    for k in ("score", "tfidf", "n_inliers", "n_shared"):
        np.testing.assert_allclose(old_view[k], p[k], rtol=1e-9)
    assert kp_words_sigs[1][2] is None  # the column exists, NULL until retrieve backfills it


def test_self_similarity_from_word_groups_matches():
    from index.spatial import self_similarity as groups_self_similarity
    from index.spatial import word_groups

    rng = np.random.default_rng(4)
    idf = rng.random(50).astype(np.float32)
    for n in (0, 7, 400):
        words = rng.integers(0, 50, n)
        assert groups_self_similarity(word_groups(words), idf, 4) == pytest.approx(self_similarity(words, idf, 4))


def test_fit_medians_equal_the_unsorted_projection_medians():
    # fit projects in word order block by block; the medians are those of each word's rows
    rng = np.random.default_rng(4)
    X = rng.random((70_000, 128)).astype(np.float32)   # more than one 65,536-row block
    words = rng.integers(0, 300, len(X))
    he = HammingEmbedding(seed=1).fit(X, words, 310)
    proj = X @ he.projection_.T
    for w in (0, 17, 299):
        np.testing.assert_allclose(he.thresholds_[w], np.median(proj[words == w], axis=0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(he.thresholds_[305], np.median(proj, axis=0), rtol=1e-5, atol=1e-6)  # no points
