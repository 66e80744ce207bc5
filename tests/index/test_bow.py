"""tf-idf weighting against a hand-computed example; the blocked inverted file against dense maths."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp

from index.bow import (
    BLOCK,
    BowConfig,
    InvertedFile,
    bag_of_words,
    chunk_postings,
    compute_idf,
    idf_weights,
    read_inverted_file,
    stop_words,
    tf_weight,
)
from index.store import Store

# three images over four words: A = {0: 1, 1: 4}, B = {1: 1, 2: 1}, C = {2: 2, 3: 1}
WORDS = np.array([0, 1, 1, 2, 2, 3])
SLOTS = np.array([0, 0, 1, 1, 2, 2])
TF = np.array([1, 4, 1, 1, 2, 1], np.float32)


def test_bag_of_words():
    w, c = bag_of_words(np.array([5, 3, 5, 5, 9]))
    assert list(w) == [3, 5, 9] and list(c) == [1, 3, 1]


def test_chunk_postings_match_per_image_bags():
    # the vectorised postings of a chunk equal bag_of_words image by image (an empty image too)
    rng = np.random.default_rng(1)
    counts = np.array([5, 0, 40, 1])
    words = rng.integers(0, 7, counts.sum())
    ids = np.array([3, 8, 11, 20])
    w, i, tf = chunk_postings(words, counts, ids)
    assert w.dtype == np.int32 and i.dtype == np.int32 and tf.dtype == np.float32
    parts = np.split(words, np.cumsum(counts)[:-1])
    exp = [(img, ww, c) for img, p in zip(ids, parts, strict=True) for ww, c in zip(*bag_of_words(p), strict=True)]
    assert list(zip(i.tolist(), w.tolist(), tf.tolist(), strict=True)) == [(a, b, float(c)) for a, b, c in exp]


def test_hand_computed_tfidf_sqrt():
    ivf = InvertedFile(4, "sqrt").fit(WORDS, SLOTS, TF, np.array([10, 20, 30]))
    l3, l15 = math.log(3), math.log(1.5)
    np.testing.assert_allclose(ivf.idf_, [l3, l15, l15, l3], rtol=1e-6)
    # query = image A's bag: sqrt(tf) * idf = [ln3, 2 ln1.5, 0, 0]
    qn = math.sqrt(l3 ** 2 + 4 * l15 ** 2)
    a_norm, b_norm = qn, math.sqrt(2) * l15
    c_norm = math.sqrt(2 * l15 ** 2 + l3 ** 2)
    qw, qv = ivf.weights(np.array([0, 1]), np.array([1, 4]))
    s = ivf.score(qw, qv)
    assert s[0] == pytest.approx(1.0, rel=1e-5)
    assert s[1] == pytest.approx((2 * l15 * l15) / (qn * b_norm), rel=1e-5)
    assert s[2] == 0.0
    np.testing.assert_allclose(ivf.norms_, [a_norm, b_norm, c_norm], rtol=1e-5)
    slots, scores = ivf.search(qw, qv, k=3, exclude_slot=0)
    assert list(slots) == [1]  # C shares no word with A


def test_raw_tf_changes_the_score():
    ivf = InvertedFile(4, "raw").fit(WORDS, SLOTS, TF, np.array([10, 20, 30]))
    l3, l15 = math.log(3), math.log(1.5)
    qw, qv = ivf.weights(np.array([0, 1]), np.array([1, 4]))
    s = ivf.score(qw, qv)
    assert s[1] == pytest.approx((4 * l15 * l15) / (math.sqrt(l3 ** 2 + 16 * l15 ** 2) * math.sqrt(2) * l15),
                                 rel=1e-5)


def test_tf_modes():
    t = np.array([0, 1, 4])
    np.testing.assert_allclose(tf_weight(t, "sqrt"), [0, 1, 2])
    np.testing.assert_allclose(tf_weight(t, "log"), [0, 1, 1 + math.log(4)], rtol=1e-6)
    np.testing.assert_allclose(tf_weight(t, "binary"), [0, 1, 1])
    with pytest.raises(ValueError):
        tf_weight(t, "cube")


def test_stop_list_and_idf():
    df = np.array([0, 10, 600, 5000])
    assert list(stop_words(df, 10_000, 0.05, 1000)) == [False, False, False, True]
    assert not stop_words(np.array([0, 10, 200, 226]), 226, 0.05, 1000).any()  # small collections keep every word
    idf = idf_weights(df, 10_000, stop_words(df, 10_000, 0.05, 1000))
    assert idf[0] == 0 and idf[3] == 0 and idf[1] == pytest.approx(math.log(1000))


def test_blocks_match_dense_scoring():
    # more images than one block, so slots straddle a uint16 block boundary
    rng = np.random.default_rng(0)
    n, V = BLOCK + 500, 300
    per = 6
    slots = np.repeat(np.arange(n), per)
    words = rng.integers(0, V, n * per)
    key = np.unique(slots * V + words)
    slots, words = key // V, key % V
    tf = rng.integers(1, 4, len(key)).astype(np.float32)
    ivf = InvertedFile(V, "sqrt").fit(words, slots, tf, np.arange(n) * 2)
    M = sp.csr_matrix((np.sqrt(tf) * ivf.idf_[words], (slots, words)), shape=(n, V))
    norms = np.sqrt(np.asarray(M.multiply(M).sum(axis=1)).ravel())
    q = n - 3  # a query image in the second block
    qrow = M[q].toarray().ravel()
    qw = np.flatnonzero(qrow)
    qv = (qrow[qw] / np.linalg.norm(qrow)).astype(np.float32)
    expect = (M @ qrow) / np.linalg.norm(qrow) / np.maximum(norms, 1e-12)
    got = ivf.score(qw, qv)
    np.testing.assert_allclose(got, expect, rtol=1e-4, atol=1e-6)
    assert got[q] == pytest.approx(1.0, rel=1e-5)
    assert ivf.nbytes < len(key) * 3 + 2 * (V + 1) * 8 + n * 12 + V * 4 + 64


def test_sql_idf_and_norms_match_memory(tmp_path):
    with Store(tmp_path / "db.duckdb") as s:
        s.insert_arrow("feature_words", {"image_id": np.array([10, 20, 30], np.int32),
                                         "n_features": np.array([5, 2, 3], np.int32),
                                         "words": [b"", b"", b""]})
        # rows in no particular order (the reader groups them by word itself)
        back = np.arange(len(WORDS))[::-1]
        s.insert_arrow("postings", {"word_id": WORDS.astype(np.int32)[back],
                                    "image_id": np.array([10, 10, 20, 20, 30, 30], np.int32)[back],
                                    "tf": np.asarray(TF)[back]})
        c = compute_idf(s, 4, BowConfig())
        assert c["n_images"] == 3 and c["stop_words"] == 0
        disk = read_inverted_file(s, "sqrt")
    mem = InvertedFile(4, "sqrt").fit(WORDS, SLOTS, TF, np.array([10, 20, 30]))
    np.testing.assert_allclose(disk.idf_, mem.idf_, rtol=1e-6)
    np.testing.assert_allclose(disk.norms_, mem.norms_, rtol=1e-5)
    qw, qv = mem.weights(np.array([1, 2]), np.array([1, 1]))
    np.testing.assert_allclose(disk.score(qw, qv), mem.score(qw, qv), rtol=1e-5)


def test_stored_inverted_file_is_read_back_and_ignored_once_stale(tmp_path, monkeypatch):
    from index import bow

    with Store(tmp_path / "db.duckdb") as s:
        s.insert_arrow("feature_words", {"image_id": np.array([10, 20, 30], np.int32),
                                         "n_features": np.array([5, 2, 3], np.int32),
                                         "words": [b"", b"", b""]})
        s.insert_arrow("postings", {"word_id": WORDS.astype(np.int32),
                                    "image_id": np.array([10, 10, 20, 20, 30, 30], np.int32), "tf": TF})
        compute_idf(s, 4, BowConfig())
        built = bow.build_inverted_file(s, "sqrt")
        assert bow._read_stored_inverted_file(s, "sqrt") is None  # nothing stored yet
        assert bow.store_inverted_file(s, "sqrt")["blocks"] == 1
        stored = bow._read_stored_inverted_file(s, "sqrt")
        assert stored is not None
        for a, b in zip(stored.offsets_ + stored.local_ + stored.tf_, built.offsets_ + built.local_ + built.tf_,
                        strict=True):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(stored.norms_, built.norms_)
        qw, qv = built.weights(np.array([1, 2]), np.array([1, 1]))
        np.testing.assert_array_equal(read_inverted_file(s, "sqrt").score(qw, qv), built.score(qw, qv))
        # another tf weighting, or postings that are no longer those it was built from: rebuilt
        assert bow._read_stored_inverted_file(s, "raw") is None
        s.insert_arrow("postings", {"word_id": np.array([3], np.int32), "image_id": np.array([20], np.int32),
                                    "tf": np.array([1], np.float32)})
        assert bow._read_stored_inverted_file(s, "sqrt") is None
        monkeypatch.setattr(bow, "_read_stored_inverted_file", lambda *a: None)
        assert read_inverted_file(s, "sqrt").n_images == 3  # built from the postings


def test_run_bow_stores_the_inverted_file_and_compute_idf_drops_it(tmp_path):
    from index import bow

    with Store(tmp_path / "db.duckdb") as s:
        s.insert_arrow("vocab_words", {"word_id": np.arange(4, dtype=np.int32),
                                       "centroid": [np.zeros(128, np.float32).tolist()] * 4})
        s.insert_arrow("feature_words", {"image_id": np.array([10, 20, 30], np.int32),
                                         "n_features": np.array([5, 2, 3], np.int32),
                                         "words": [b"", b"", b""]})
        s.insert_arrow("postings", {"word_id": WORDS.astype(np.int32),
                                    "image_id": np.array([10, 10, 20, 20, 30, 30], np.int32), "tf": TF})
        c = bow.run_bow(s, None)
        assert "inverted_file_seconds" in c and s.count("inverted_file") == 1
        # recomputing idf (no retrieve run is recorded here, so its settings count as changed)
        # stores it again
        bow.run_bow(s, None)
        assert bow._read_stored_inverted_file(s, "sqrt") is not None
        compute_idf(s, 4, BowConfig())
        assert s.count("inverted_file") == 0
