"""Collection and query photos get their words from one search: the vocabulary's stored
assignment index (the words' inverted file).

The descriptors are random, so the index misses the exact nearest word for some of them (each
test checks that it does): a collection assigned by the exact search, or by an index other than
the stored one, would give a photo other words than a query of it gets.
"""

from __future__ import annotations

import numpy as np

from index.bow import assign_words
from index.features import _write_chunk, rootsift
from index.retrieval import assign_query_words
from index.store import Store, decode_array
from index.vocab import read_vocabulary, save_vocabulary, use_stored_graph
from index.vocab_settings import VocabConfig
from index.vocabulary import Vocabulary

N_WORDS = 2048


def _centroids(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rootsift(rng.integers(0, 256, (N_WORDS, 128)).astype(np.uint8))


def _photos(ids, n: int = 400, seed: int = 1) -> dict[int, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {int(i): rng.integers(0, 256, (n, 128)).astype(np.uint8) for i in ids}


def _add(s: Store, photos: dict[int, np.ndarray]) -> None:
    rows = [(i, np.zeros((len(d), 4), np.float32), d, 1.0) for i, d in photos.items()]
    with s.transaction():
        _write_chunk(s, rows, [], "opencv-sift", 0)


def _stored_words(s: Store) -> dict[int, np.ndarray]:
    r = s.query_df("SELECT image_id, words FROM feature_words ORDER BY image_id")
    return {int(i): decode_array(b, np.int32) for i, b in zip(r["image_id"], r["words"], strict=True)}


def test_a_collection_photo_gets_the_words_a_query_of_it_gets(tmp_path):
    v = Vocabulary.from_centroids(_centroids())
    assert v.index_kind_ == "flat"  # the size whose collection was assigned by the exact search
    photos = _photos(range(1, 5))
    with Store(tmp_path / "db.duckdb") as s:
        _add(s, photos)
        save_vocabulary(s, v)
        c = assign_words(s, v, 256)
        assert c["images"] == 4
        stored = _stored_words(s)
        reloaded = read_vocabulary(s)
    assert reloaded.has_graph
    differs = 0
    for i, d in photos.items():
        query, _ = assign_query_words(reloaded, d)
        np.testing.assert_array_equal(stored[i], query)
        np.testing.assert_array_equal(stored[i], assign_query_words(v, d)[0])
        differs += int((v.predict(rootsift(d)) != query).sum())
    # the graph is not the exact search here: the exact one would have failed the equality
    assert differs > 0


def test_photos_added_by_a_rerun_are_assigned_with_the_stored_graph(tmp_path):
    cents = _centroids(2)
    # an index no fresh build would give (cells of another seed), stored with the words
    built = Vocabulary.from_centroids(cents, cfg=VocabConfig(seed=8))
    built.graph()
    first, later = _photos(range(1, 4), seed=3), _photos(range(4, 7), seed=4)
    x_later = {i: rootsift(d) for i, d in later.items()}
    fresh_graph = Vocabulary.from_centroids(cents)
    assert any((fresh_graph.predict_fast(x) != built.predict_fast(x)).any() for x in x_later.values())
    with Store(tmp_path / "db.duckdb") as s:
        _add(s, first)
        save_vocabulary(s, built)
        # a caller's vocabulary without the stored graph (centroids only) adopts it
        bare = Vocabulary.from_centroids(cents)
        assert not bare.has_graph
        assign_words(s, bare, 256)
        # the rerun: a new process reads the vocabulary back and assigns the new photos
        _add(s, later)
        again = read_vocabulary(s)
        assert assign_words(s, again, 256)["images"] == 3
        stored = _stored_words(s)
    for i, d in {**first, **later}.items():
        np.testing.assert_array_equal(stored[i], built.predict_fast(rootsift(d)))
        np.testing.assert_array_equal(stored[i], assign_query_words(again, d)[0])


def test_a_database_without_a_stored_graph_gets_the_one_its_photos_were_assigned_with(tmp_path):
    cents = _centroids(5)
    v = Vocabulary.from_centroids(cents)
    photos = _photos(range(1, 3), seed=6)
    with Store(tmp_path / "db.duckdb") as s:
        _add(s, photos)
        save_vocabulary(s, v)
        s.con.execute("UPDATE vocabularies SET assign_index = NULL")  # saved before schema v7
        user = Vocabulary.from_centroids(cents, cfg=VocabConfig(seed=12))
        assign_words(s, user, 256)
        assert s.con.execute("SELECT assign_index IS NOT NULL FROM vocabularies").fetchall()[0][0]
        stored = _stored_words(s)
        back = read_vocabulary(s)
        # another vocabulary than the stored one is left alone
        other = Vocabulary.from_centroids(_centroids(6))
        assert use_stored_graph(s, other) is None and not other.has_graph
    for i, d in photos.items():
        np.testing.assert_array_equal(stored[i], user.predict_fast(rootsift(d)))
        np.testing.assert_array_equal(stored[i], assign_query_words(back, d)[0])


def test_a_vocabulary_read_back_is_not_given_its_graph_a_second_time(tmp_path, monkeypatch):
    from index import vocab as vocab_mod

    v = Vocabulary.from_centroids(_centroids(7))
    with Store(tmp_path / "db.duckdb") as s:
        _add(s, _photos([1], seed=8))
        save_vocabulary(s, v)
        back = read_vocabulary(s)
        monkeypatch.setattr(vocab_mod, "graph_from_bytes", lambda data: (_ for _ in ()).throw(AssertionError("read")))
        assert use_stored_graph(s, back) == "adopted"
        monkeypatch.undo()
        # a graph set by hand is checked against the stored one again
        assert back.set_graph_bytes(v.graph_bytes()) and use_stored_graph(s, back) == "adopted"
