"""The vocabulary: planted clusters are recovered, persistence round-trips, seeds repeat."""

from __future__ import annotations

import numpy as np
import pytest

from index.store import Store
from index.vocab import read_vocabulary, run_vocab, save_vocabulary, store_graph, use_stored_graph
from index.vocab_settings import VocabConfig, default_n_words, resolve_method
from index.vocabulary import Vocabulary


def _planted(k: int = 16, per: int = 200, noise: float = 0.01, seed: int = 0):
    rng = np.random.default_rng(seed)
    centers = rng.random((k, 128)).astype(np.float32)
    centers /= np.linalg.norm(centers, axis=1, keepdims=True)
    labels = np.repeat(np.arange(k), per)
    X = centers[labels] + noise * rng.standard_normal((k * per, 128)).astype(np.float32)
    return centers, labels, X.astype(np.float32)


def _is_bijection(labels, words, k):
    # every planted cluster maps to one word and no two clusters share a word
    table = {}
    for lab, w in zip(labels, words, strict=True):
        table.setdefault(int(lab), set()).add(int(w))
    return all(len(v) == 1 for v in table.values()) and len({next(iter(v)) for v in table.values()}) == k


def test_planted_clusters_recovered():
    centers, labels, X = _planted()
    # all 200 points of a cluster train it (faiss subsamples above max_points_per_centroid)
    v = Vocabulary(16, VocabConfig(seed=1, points_per_word=256)).fit(X)
    assert v.centroids_.shape == (16, 128) and v.centroids_.dtype == np.float32
    words = v.predict(X)
    assert words.dtype == np.int32
    assert _is_bijection(labels, words, 16)
    # each learned centroid sits on a planted centre (a mean of 200 points: error ~0.008)
    d = np.linalg.norm(v.centroids_[:, None] - centers[None], axis=2).min(axis=1)
    assert d.max() < 0.01
    assert v.inertia_ > 0 and v.n_train_ == len(X)


def test_planted_clusters_recovered_from_a_subsample():
    # trained on 64 of the 200 points per word: same words, each centroid a mean of ~64
    # points (expected error 0.01 * sqrt(128 / 64) = 0.014)
    centers, labels, X = _planted(seed=2)
    v = Vocabulary(16, VocabConfig(seed=0, points_per_word=64)).fit(X)
    assert _is_bijection(labels, v.predict(X), 16)
    d = np.linalg.norm(v.centroids_[:, None] - centers[None], axis=2).min(axis=1)
    assert 0.01 < d.max() < 0.025  # coarser than from all points, as expected


def test_hnsw_assignment_agrees_with_flat():
    _, labels, X = _planted(k=32, per=50)
    flat = Vocabulary(32, VocabConfig(seed=0, index_kind="flat")).fit(X)
    hnsw = Vocabulary.from_centroids(flat.centroids_, cfg=VocabConfig(index_kind="hnsw"))
    assert hnsw.index_kind_ == "hnsw"
    assert (hnsw.predict(X) == flat.predict(X)).mean() > 0.99


def test_seeded_and_fit_returns_self():
    _, _, X = _planted(k=8, per=100)
    a = Vocabulary(8, VocabConfig(seed=3))
    assert a.fit(X) is a
    b = Vocabulary(8, VocabConfig(seed=3)).fit(X)
    np.testing.assert_array_equal(a.centroids_, b.centroids_)


def test_too_few_descriptors():
    with pytest.raises(ValueError):
        Vocabulary(100).fit(np.zeros((10, 128), np.float32))
    with pytest.raises(RuntimeError):
        Vocabulary(4096).predict(np.zeros((1, 128), np.float32))


def test_default_size():
    assert default_n_words(600_000, None) == 4096
    assert default_n_words(1_100_000, None) == 8192
    assert default_n_words(2_000 * 1_000_000, None) == 2**20
    assert default_n_words(10_000, None) == 512  # tiny collection: >= 16 points per centroid
    assert 2 <= default_n_words(40, None) <= 4


def test_default_words_are_bounded_by_the_descriptors_k_means_samples():
    # 5,000 synthetic photos: 11.9M descriptors ask for 2^17 words, but k-means samples 1M
    assert default_n_words(11_900_000, None) == 2**17
    assert default_n_words(11_900_000, max_train=1_000_000) == 2**15
    assert default_n_words(11_900_000, max_train=1_000_000) * 16 <= 1_000_000
    # a sample below the cap leaves the collection's own rule alone
    assert default_n_words(1_100_000, max_train=1_000_000) == 8192
    assert default_n_words(2_000 * 1_000_000, max_train=2**20 * 16) == 2**20


def test_store_round_trip(tmp_path):
    _, labels, X = _planted(k=16, per=40)
    v = Vocabulary(16, VocabConfig(seed=0)).fit(X)
    with Store(tmp_path / "db.duckdb") as s:
        save_vocabulary(s, v, run_id=None)
        w = read_vocabulary(s)
        np.testing.assert_array_equal(w.centroids_, v.centroids_)
        np.testing.assert_array_equal(w.predict(X), v.predict(X))
        assert w.n_train_ == len(X)
    with Store(tmp_path / "empty.duckdb") as s, pytest.raises(LookupError):
        read_vocabulary(s)


def test_two_level_close_to_flat():
    # faiss' two-level clustering: every word used, objective near the one-level k-means'
    _, labels, X = _planted(k=36, per=40, noise=0.05, seed=4)
    flat = Vocabulary(36, VocabConfig(seed=0, method="flat"), init="random").fit(X)
    two = Vocabulary(36, VocabConfig(seed=0, method="two-level")).fit(X)
    assert two.centroids_.shape == (36, 128)
    w = two.predict(X)
    assert len(np.unique(w)) >= 33
    assert two.inertia_ < 1.5 * flat.inertia_


def _recovered(labels, words) -> float:
    # fraction of planted clusters that own one word, a word no other cluster got
    owner: dict[int, set] = {}
    for lab, w in zip(labels, words, strict=True):
        owner.setdefault(int(w), set()).add(int(lab))
    pure = {w for w, labs in owner.items() if len(labs) == 1}
    per_cluster: dict[int, set] = {}
    for lab, w in zip(labels, words, strict=True):
        per_cluster.setdefault(int(lab), set()).add(int(w))
    return float(np.mean([len(ws) == 1 and next(iter(ws)) in pure for ws in per_cluster.values()]))


def test_approximate_kmeans_recovers_planted_clusters_as_flat():
    # AKM (each iteration's assignment through an IVF index probing 16 of its 32 cells,
    # Philbin et al. 2007) on 512 planted clusters: the same clusters recovered and the
    # same objective as exact k-means from the same (k-means++) seeds
    centers, labels, X = _planted(k=512, per=10, noise=0.01, seed=5)
    flat = Vocabulary(512, VocabConfig(seed=0, n_iter=20, method="flat"), init="kmeans++").fit(X)
    akm = Vocabulary(512, VocabConfig(seed=0, n_iter=20, method="akm", akm_index="ivf"), init="kmeans++").fit(X)
    assert akm.method_ == "akm" and flat.method_ == "flat"
    assert akm.centroids_.shape == (512, 128)
    r_flat, r_akm = _recovered(labels, flat.predict(X)), _recovered(labels, akm.predict(X))
    assert r_flat > 0.9  # k-means++ still leaves a few clusters split in two / merged
    assert r_akm >= r_flat - 0.02
    # the exact objective of both centroid sets on all points
    exact = Vocabulary.from_centroids(akm.centroids_, cfg=VocabConfig(index_kind="flat"))
    d_flat, d_akm = flat.index_.search(X, 1)[0].sum(), exact.index_.search(X, 1)[0].sum()
    assert d_akm < 1.02 * d_flat
    # a word sits on its planted centre: a mean of 10 points, 0.01 * sqrt(128 / 10) = 0.036 off
    d = np.linalg.norm(akm.centroids_[:, None] - centers[None], axis=2).min(axis=1)
    assert np.median(d) < 0.045


def test_default_methods_by_size():
    assert resolve_method("auto", 4096) == "akm"
    assert resolve_method("auto", 1024) == "flat"
    with pytest.raises(ValueError):
        resolve_method("bogus", 8)


def test_run_vocab_without_features_is_a_failed_run(tmp_path):

    with Store(tmp_path / "db.duckdb") as s:
        with pytest.raises(ValueError, match="too few descriptors"):
            run_vocab(s, VocabConfig(), progress=False)
        r = s.query_df("SELECT stage, status FROM runs")
        assert list(r["stage"]) == ["vocab"] and list(r["status"]) == ["failed"]


@pytest.mark.parametrize("method", ["flat", "akm"])
def test_kmeans_reports_each_iteration_and_learns_the_same(method):
    _, _, X = _planted(k=64, per=300, noise=0.05)
    ticks = []
    a = Vocabulary(64, VocabConfig(n_iter=12, seed=2, method=method)).fit(X, progress=ticks.append)
    b = Vocabulary(64, VocabConfig(n_iter=12, seed=2, method=method)).fit(X)
    assert sum(ticks) == 12 and all(t > 0 for t in ticks)
    np.testing.assert_array_equal(a.centroids_, b.centroids_)  # training in a thread changes nothing


def test_run_vocab_progress_moves_per_image_then_per_iteration(tmp_path):

    rng = np.random.default_rng(0)
    with Store(tmp_path / "v.duckdb") as s:
        from index.features import _write_chunk

        feats = [(i, np.zeros((50, 4), np.float32), rng.integers(0, 255, (50, 128)).astype(np.uint8), 1.0)
                 for i in range(1, 7)]
        with s.transaction():
            _write_chunk(s, feats, [], "opencv-sift", 0)
        ticks = []
        run_vocab(s, VocabConfig(n_words=8, n_iter=5), progress=ticks.append)
    assert sum(ticks) == 6 + 5 and ticks[:6] == [1] * 6


def test_stored_vocabulary_is_reused_until_the_drift_test_says_otherwise(tmp_path):
    from index.features import _write_chunk

    centers, _, X = _planted(k=16, per=300, noise=0.05, seed=3)
    rng = np.random.default_rng(1)

    def add(ids, desc):
        rows = [(i, np.zeros((len(d), 4), np.float32), d, 1.0) for i, d in zip(ids, desc, strict=True)]
        with s.transaction():
            _write_chunk(s, rows, [], "opencv-sift", 0)

    def sift_like(x):  # RootSIFT of these uint8 rows is close to the planted unit vectors
        return np.clip(np.rint(255 * x ** 2 / (x ** 2).max()), 0, 255).astype(np.uint8)

    with Store(tmp_path / "v.duckdb") as s:
        X8 = sift_like(np.abs(X))
        add(range(1, 7), np.array_split(X8[rng.permutation(len(X8))], 6))
        first = run_vocab(s, VocabConfig(n_words=16, n_iter=10), progress=False)
        assert "reused" not in first and first["quant_error"] > 0
        # the words are not assigned here (no retrieve run): mark the six photos assigned
        s.con.execute("INSERT INTO feature_words (image_id, n_features, words) "
                      "SELECT image_id, n_features, NULL FROM features")
        again = run_vocab(s, VocabConfig(n_words=16, n_iter=10), progress=False)
        assert again["reused"] and again["new_photos"] == 0 and again["drift"] is None
        # two photos of the same kind: kept, drift about 1
        _, _, Y = _planted(k=16, per=40, noise=0.05, seed=3)
        add([7, 8], np.array_split(sift_like(np.abs(Y)), 2))
        same = run_vocab(s, VocabConfig(n_words=16, n_iter=10), progress=False)
        assert same["reused"] and same["new_photos"] == 2 and 0.7 < same["drift"] < 1.25
        # two photos of something else: rebuilt
        s.con.execute("INSERT INTO feature_words (image_id, n_features, words) "
                      "SELECT image_id, n_features, NULL FROM features WHERE image_id IN (7, 8)")
        def peaked(n):  # a few strong bins: nothing like the planted words
            d = np.zeros((n, 128), np.uint8)
            d[np.arange(n)[:, None], rng.integers(0, 128, (n, 6))] = 255
            return d

        add([9, 10], [peaked(300), peaked(300)])
        other = run_vocab(s, VocabConfig(n_words=16, n_iter=10), progress=False)
        assert "reused" not in other, repr(other)
        assert other["retrain_reason"].startswith("new photos drift")
        # other settings: rebuilt; so is a collection grown past retrain_growth
        assert run_vocab(s, VocabConfig(n_words=8, n_iter=10), progress=False)["retrain_reason"] == "settings changed"
        assert run_vocab(s, VocabConfig(n_words=8, n_iter=10), progress=False)["reused"]
        add(range(11, 33), [rng.integers(0, 256, (50, 128)).astype(np.uint8) for _ in range(22)])
        grown = run_vocab(s, VocabConfig(n_words=8, n_iter=10), progress=False)
        assert grown["retrain_reason"].startswith("collection grew")


def test_stored_graph_gives_query_words_and_is_filled_in_for_older_databases(tmp_path):

    _, labels, X = _planted(k=64, per=40, noise=0.05)
    v = Vocabulary(64, VocabConfig(seed=0)).fit(X)
    assert v.index_kind_ == "flat"
    exact = v.predict(X)
    with Store(tmp_path / "db.duckdb") as s:
        save_vocabulary(s, v, run_id=None)
        blob = s.con.execute("SELECT assign_index FROM vocabularies").fetchall()[0][0]
        assert blob is not None and len(blob) > X.shape[1] * 4 * 64
        w = read_vocabulary(s)
        assert w.has_graph  # read back, not rebuilt
        fast = w.predict_fast(X)
        assert (fast == exact).mean() > 0.99
        np.testing.assert_array_equal(w.predict(X), exact)  # predict stays the exact search
        # a vocabulary saved before schema v7 has none: reading it still works, the graph is
        # built on use, and `vocab` (reusing the vocabulary) stores it
        s.con.execute("UPDATE vocabularies SET assign_index = NULL")
        old = read_vocabulary(s)
        assert not old.has_graph
        np.testing.assert_array_equal(old.predict_fast(X), fast)  # serial build: the same graph
        assert store_graph(s, old) and not store_graph(s, old)
        assert read_vocabulary(s).has_graph


def test_hnsw_vocabulary_read_back_assigns_without_building_its_exact_graph(tmp_path, monkeypatch):
    _, _, X = _planted(k=32, per=30)
    v = Vocabulary(32, VocabConfig(seed=0, index_kind="hnsw")).fit(X)
    with Store(tmp_path / "db.duckdb") as s:
        save_vocabulary(s, v, run_id=None)
        monkeypatch.setattr(Vocabulary, "_hnsw", lambda self: (_ for _ in ()).throw(AssertionError("built")))
        w = read_vocabulary(s)
        np.testing.assert_array_equal(w.predict_fast(X), v.predict_fast(X))
        assert w.index_kind_ == "hnsw"
    monkeypatch.undo()
    np.testing.assert_array_equal(w.predict(X), v.predict(X))  # the exact graph, built on use
    # bytes this faiss cannot read are refused, and the vocabulary keeps its own index
    assert not w.set_graph_bytes(b"not a faiss index") and w.has_graph


def test_a_vocabulary_stored_with_an_hnsw_graph_keeps_assigning_through_it(tmp_path):
    import faiss


    _, _, X = _planted(k=64, per=40, noise=0.3)
    v = Vocabulary(64, VocabConfig(seed=0)).fit(X)
    graph = v._hnsw()  # what databases stored before the words' inverted file
    with Store(tmp_path / "db.duckdb") as s:
        save_vocabulary(s, v, run_id=None)
        s.con.execute("UPDATE vocabularies SET assign_index = ?", [faiss.serialize_index(graph).tobytes()])
        w = read_vocabulary(s)
        assert hasattr(w.graph(), "hnsw") and use_stored_graph(s, w) == "adopted"
        np.testing.assert_array_equal(w.predict_fast(X), graph.search(X, 1)[1][:, 0])
        np.testing.assert_array_equal(w.centroids_, v.centroids_)


def test_word_lists_find_the_exact_word_when_every_cell_is_probed_and_nearly_always_at_the_default():
    from index.vocab_assign import ASSIGN_NPROBE, WordLists, word_lists_index

    rng = np.random.default_rng(3)
    cents = rng.normal(size=(4096, 128)).astype(np.float32)
    X = (cents[rng.integers(0, 4096, 20_000)] + rng.normal(scale=0.5, size=(20_000, 128))).astype(np.float32)
    v = Vocabulary.from_centroids(cents)
    exact = v.predict(X)
    ivf = word_lists_index(cents, 0)
    assert ivf.nlist == 128 and ivf.nprobe == ASSIGN_NPROBE
    np.testing.assert_array_equal(WordLists(ivf, cents, ivf.nlist).nearest(X, block=7_000), exact)
    assert (v.predict_fast(X) == exact).mean() > 0.99
    # trained serially: the same inverted file every time
    again = word_lists_index(cents, 0)
    np.testing.assert_array_equal(faiss_bytes(again), faiss_bytes(ivf))


@pytest.mark.parametrize("k", [2, 3, 9])
def test_a_vocabulary_of_a_few_words_assigns_exactly(k):
    from index.vocab_assign import word_lists_index

    rng = np.random.default_rng(k)
    cents = rng.normal(size=(k, 128)).astype(np.float32)
    X = rng.normal(size=(500, 128)).astype(np.float32)
    v = Vocabulary.from_centroids(cents)
    assert word_lists_index(cents, 0).nlist <= max(1, k // 4)
    np.testing.assert_array_equal(v.predict_fast(X), v.predict(X))


def faiss_bytes(index) -> np.ndarray:
    import faiss

    return faiss.serialize_index(index)


# --- the training sample's memory: the same rows, fewer copies ------------------------------------


class _FakeStore:
    """What sample_descriptors reads of a store: the feature total (features come from
    a patched iter_features)."""

    def __init__(self, total):
        self.con = self
        self._total = total

    def execute(self, *_):
        return self

    def fetchall(self):
        return [[self._total]]


def _old_sample(batches, max_train, seed):
    """sample_descriptors before the lean version: float32 parts, concatenated, subsampled."""
    from index.features import rootsift

    total = sum(len(d) for d in batches)
    frac = min(1.0, max_train / total)
    rng = np.random.default_rng(seed)
    parts = []
    for d in batches:
        if frac < 1.0:
            d = d[rng.random(len(d)) < frac]
        parts.append(rootsift(d))
    X = np.concatenate(parts)
    if len(X) > max_train:
        X = X[rng.choice(len(X), max_train, replace=False)]
    return X


def test_sample_descriptors_gives_the_rows_the_float32_sampler_gave(monkeypatch):
    import index.vocab_sample as vocab

    rng = np.random.default_rng(5)
    batches = [rng.integers(0, 256, (int(n), 128)).astype(np.uint8) for n in rng.integers(50, 400, 30)]
    monkeypatch.setattr(vocab, "iter_features", lambda *a, **k: ((i, None, d) for i, d in enumerate(batches)))
    monkeypatch.setattr(vocab, "_ROOTSIFT_BLOCK", 97)  # several blocks, one partial
    total = sum(len(d) for d in batches)
    subsampled = 0
    for seed in range(8):
        for max_train in (1000, total // 2, total * 2):
            ref = _old_sample(batches, max_train, seed)
            got = vocab.sample_descriptors(_FakeStore(total), max_train, seed)
            assert got.dtype == np.float32 and got.flags.c_contiguous
            np.testing.assert_array_equal(got, ref)
            subsampled += len(got) == max_train
    assert subsampled > 0   # the "more than max_train drawn" branch ran


def test_split_holdout_and_compact_rows_keep_the_order_without_a_copy():
    from index.vocab_sample import HOLDOUT_FRACTION, MAX_DRIFT_SAMPLE, compact_rows, split_holdout

    rng = np.random.default_rng(2)
    X = rng.random((5000, 8)).astype(np.float32)
    keep = rng.random(5000) < 0.9
    ref = X[keep]
    buf = X.copy()
    out = compact_rows(buf, keep, block=333)
    np.testing.assert_array_equal(out, ref)
    assert np.shares_memory(out, buf)
    n_hold = min(MAX_DRIFT_SAMPLE, int(len(X) * HOLDOUT_FRACTION))
    perm = np.random.default_rng(1 + 1).permutation(len(X))
    train, held = split_holdout(X.copy(), 16, seed=1)
    np.testing.assert_array_equal(train, X[np.sort(perm[n_hold:])])
    np.testing.assert_array_equal(held, X[np.sort(perm[:n_hold])])


def test_predict_approx_finds_the_exact_word_for_almost_every_descriptor():
    from index.vocab_settings import AKM_MIN_WORDS

    rng = np.random.default_rng(3)
    X = rng.random((40_000, 128)).astype(np.float32)
    X /= np.linalg.norm(X, axis=1, keepdims=True)
    v = Vocabulary(AKM_MIN_WORDS, VocabConfig(n_iter=2, seed=0)).fit(X)
    approx, exact = v.predict_approx(X, block=7_000), v.predict(X)
    assert approx.dtype == np.int32 and len(approx) == len(X)
    assert (approx == exact).mean() > 0.9
    small = Vocabulary(64, VocabConfig(n_iter=2, seed=0)).fit(X[:5000])
    np.testing.assert_array_equal(small.predict_approx(X[:3000]), small.predict(X[:3000]))  # exact below AKM
