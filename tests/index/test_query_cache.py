"""The query-time arrays beside the database: the same search as the tables, rebuilt when stale."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from index.pairs import PairsConfig, run_retrieve
from index.query_cache import QueryArrays, cache_dir, index_version, open_query_arrays, query_arrays
from index.retrieval import RetrieveConfig, open_retriever
from index.search import VocabularySearch
from index.store import Store
from index.vocab import read_vocabulary, run_vocab
from index.vocab_settings import VocabConfig


@pytest.fixture()
def indexed(retrieval_db):
    return retrieval_db


def _copy(db, tmp_path):
    out = tmp_path / "copy.duckdb"
    shutil.copy(db, out)
    return out


def test_the_arrays_search_as_the_database_does(indexed, tmp_path):
    db = _copy(indexed[0], tmp_path)
    cfg = RetrieveConfig(k=5, shortlist=30)
    with Store(db, read_only=True) as s:
        arrays = query_arrays(s)
        assert arrays is not None and cache_dir(db).is_dir()
        cached = VocabularySearch(s, cfg)
        assert cached.cached
        vocab, retr = read_vocabulary(s), open_retriever(s, cfg)
        ids = retr.ivf.image_ids_.tolist()
        stored = retr.features(ids)
        n_hits = 0
        for i in ids:
            kp, words, sigs = stored[i]
            # the same arrays, the same words for the same descriptors
            kp_c, words_c, sigs_c = cached.retriever.features([i])[i]
            np.testing.assert_array_equal(kp_c, kp)
            np.testing.assert_array_equal(words_c, words)
            np.testing.assert_array_equal(sigs_c, sigs)
            a = retr.query(kp, words, k=5, exclude_image_id=i, signatures=sigs)
            b = cached.retriever.query(kp, words, k=5, exclude_image_id=i, signatures=sigs)
            assert [(h.image_id, h.n_inliers, h.score) for h in a] == [(h.image_id, h.n_inliers, h.score) for h in b]
            n_hits += sum(h.n_inliers >= 12 for h in a)
        assert n_hits > len(ids)  # the re-rank verified photos: the comparison means something
        x = np.random.default_rng(0).random((300, 128)).astype(np.float32)
        x /= np.linalg.norm(x, axis=1, keepdims=True)
        np.testing.assert_array_equal(cached.vocab.predict_fast(x), vocab.predict_fast(x))
        np.testing.assert_array_equal(cached.vocab.he_.signatures(x, vocab.predict_fast(x)),
                                      vocab.he_.signatures(x, vocab.predict_fast(x)))


def test_the_arrays_are_rebuilt_when_a_cached_stage_runs_again(indexed, tmp_path):
    db = _copy(indexed[0], tmp_path)
    with Store(db, read_only=True) as s:
        v0 = index_version(s)
        assert query_arrays(s).meta["version"] == v0
    with Store(db) as s:
        s.finish_run(s.start_run("match"))  # another stage's run: the arrays stay current
        assert index_version(s) == v0 and open_query_arrays(s) is not None
        # a new vocabulary of another size: every word changes
        run_vocab(s, VocabConfig(n_words=128))
        run_retrieve(s, PairsConfig(k=5, retrieval=RetrieveConfig(shortlist=30)), progress=False)
        v1 = index_version(s)
    assert v1 != v0
    with Store(db, read_only=True) as s:
        assert open_query_arrays(s) is None  # stale: not used
        search = VocabularySearch(s, RetrieveConfig(k=5, shortlist=30))  # rebuilds it
        assert search.cached and len(search.vocab.centroids_) == 128
        meta = json.loads((cache_dir(db) / "meta.json").read_text())
        assert meta["version"] == v1
        assert not list(tmp_path.glob("*.tmp")) and not list(tmp_path.glob("*.old"))


def test_a_query_reads_the_database_when_the_arrays_cannot_be_written(indexed, tmp_path, monkeypatch):
    db = _copy(indexed[0], tmp_path)

    def refuse(*a, **kw):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(QueryArrays, "build", classmethod(refuse))
    with Store(db, read_only=True) as s:
        search = VocabularySearch(s, RetrieveConfig(k=5, shortlist=30))
        assert not search.cached and not cache_dir(db).exists()
        i = int(search.retriever.ivf.image_ids_[0])
        assert search.query_stored(i)  # it still answers


def test_a_vocabulary_stored_without_its_assignment_index_keeps_the_exact_search(indexed, tmp_path):
    """Its photos were assigned by the exact search, which its queries keep: no arrays (their
    word lists would assign by the approximate search)."""
    db = _copy(indexed[0], tmp_path)
    with Store(db) as s:
        s.con.execute("UPDATE vocabularies SET assign_index = NULL")
    with Store(db, read_only=True) as s:
        assert query_arrays(s) is None and not cache_dir(db).exists()
        search = VocabularySearch(s, RetrieveConfig(k=5, shortlist=30))
        assert not search.cached and not search.vocab.has_graph


def test_no_arrays_are_built_while_a_cached_stage_is_running(indexed, tmp_path):
    """A reader let in while `placemine index` writes words reads the tables: arrays built then
    would be stale at once (and hold the writer up)."""
    db = _copy(indexed[0], tmp_path)
    with Store(db) as s:
        s.start_run("retrieve")  # left running, as while the stage works
    with Store(db, read_only=True) as s:
        assert query_arrays(s) is None and not cache_dir(db).exists()
