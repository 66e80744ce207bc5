"""index.akm: the AKM assignment through inverted lists scored by matrix products."""

from __future__ import annotations

import faiss
import numpy as np
import pytest

from index.akm import ListAssign, coarse_cells, list_kmeans, probe_cells
from index.vocab_settings import AKM_LISTS_MIN_WORDS, VocabConfig, resolve_akm_index
from index.vocabulary import Vocabulary


def _blobs(n_centers=300, per=40, noise=0.05, seed=0):
    rng = np.random.default_rng(seed)
    centers = rng.random((n_centers, 128)).astype(np.float32)
    centers /= np.linalg.norm(centers, axis=1, keepdims=True)
    labels = np.repeat(np.arange(n_centers), per)
    X = centers[labels] + noise * rng.standard_normal((len(labels), 128)).astype(np.float32)
    return X.astype(np.float32)


def test_list_assignment_is_faiss_ivf_search_over_the_same_cells():
    X = _blobs()
    rng = np.random.default_rng(1)
    cents = X[rng.choice(len(X), 512, replace=False)] + 0.01
    la = ListAssign(X, nlist=32, nprobe=4, seed=0)
    d2, idx = la.perform_search(cents)
    # faiss' IndexIVFFlat with la's coarse cells, the same probes, the same centroids
    quant = faiss.IndexFlatL2(128)
    quant.add(la.coarse)
    ivf = faiss.IndexIVFFlat(quant, 128, 32)
    ivf.is_trained = True
    ivf.add(np.ascontiguousarray(cents, np.float32))
    ivf.nprobe = 4
    fd, fi = ivf.search(X, 1)
    agree = np.mean(idx[:, 0] == fi[:, 0])
    assert agree > 0.995
    both = (idx[:, 0] == fi[:, 0]) & (fi[:, 0] >= 0)
    np.testing.assert_allclose(d2[both, 0], fd[both, 0], rtol=1e-3, atol=1e-4)
    # and the exact nearest centroid for most points (16 of 32 cells would be almost all)
    _, exact = faiss.knn(X, np.ascontiguousarray(cents, np.float32), 1)
    assert np.mean(idx[:, 0] == exact[:, 0]) > 0.8


@pytest.mark.parametrize("block", [4096, 100_000])
def test_probe_cells_groups_each_points_probes_by_cell(block):
    # whatever the block of points searched at a time: every point once in each of its
    # nprobe nearest cells, ascending within a cell (as a stable argsort of the cells)
    X = _blobs(n_centers=100, per=90)  # 9,000 points, three blocks of 4,096
    coarse = np.ascontiguousarray(X[::300] + 0.01, np.float32)  # 30 cells
    point_of, bounds = probe_cells(X, coarse, 5, block=block)
    _, probe = faiss.knn(X, coarse, 5)
    assert point_of.dtype == np.int32 and len(point_of) == len(X) * 5
    assert bounds[0] == 0 and bounds[-1] == len(point_of) and np.all(np.diff(bounds) >= 0)
    for cell in range(len(coarse)):
        got = point_of[bounds[cell]:bounds[cell + 1]]
        np.testing.assert_array_equal(got, np.nonzero((probe == cell).any(axis=1))[0])


def test_assign_to_sums_each_centroids_points():
    X = _blobs(n_centers=50, per=20)
    cents = X[::20][:50].copy()
    la = ListAssign(X, nlist=8, nprobe=8, seed=0)  # every cell probed: exact
    a, d, sums = la.assign_to(cents)
    _, exact = faiss.knn(X, cents, 1)
    np.testing.assert_array_equal(a, exact[:, 0])
    ref = np.zeros_like(cents)
    np.add.at(ref, a, X)
    np.testing.assert_allclose(sums, ref, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(d, ((X - cents[a]) ** 2).sum(1), rtol=1e-3, atol=1e-4)


def test_list_kmeans_objective_matches_faiss_ivf_kmeans():
    X = _blobs(n_centers=400, per=30, noise=0.08, seed=3)
    k = 512
    seen = []
    cents, obj = list_kmeans(X, k, n_iter=8, seed=0, nprobe=8, progress=seen.append)
    assert cents.shape == (k, 128) and cents.dtype == np.float32
    assert sum(seen) == 8  # one call per iteration
    # faiss' C++ Clustering over an IVF of the same shape
    clus = faiss.Clustering(128, k)
    clus.niter, clus.seed, clus.verbose = 8, 0, False
    clus.min_points_per_centroid, clus.max_points_per_centroid = 1, 10**6
    quant = faiss.IndexFlatL2(128)
    ivf = faiss.IndexIVFFlat(quant, 128, coarse_cells(k))
    ivf.nprobe = 8
    ivf.cp.min_points_per_centroid = 1
    clus.train(X, ivf)
    ref = faiss.vector_to_array(clus.centroids).reshape(k, 128)
    obj_ref = faiss.knn(X, ref, 1)[0].sum()
    obj_exact = faiss.knn(X, cents, 1)[0].sum()
    assert obj_exact < 1.02 * obj_ref
    assert abs(obj - obj_exact) / obj_exact < 0.05  # the approximate assignment's own objective


def test_vocabulary_auto_uses_lists_from_its_threshold():
    assert resolve_akm_index("auto", AKM_LISTS_MIN_WORDS) == "lists"
    assert resolve_akm_index("auto", AKM_LISTS_MIN_WORDS // 2) == "ivf"
    assert resolve_akm_index("ivf", AKM_LISTS_MIN_WORDS) == "ivf"
    with pytest.raises(ValueError):
        resolve_akm_index("bogus", 4096)


def test_vocabulary_fits_through_lists():
    X = _blobs(n_centers=600, per=12, noise=0.03, seed=4)
    v = Vocabulary(1024, VocabConfig(n_iter=6, seed=0, method="akm", akm_index="lists"), init="random").fit(X)
    assert v.method_ == "akm" and v.centroids_.shape == (1024, 128)
    ivf = Vocabulary(1024, VocabConfig(n_iter=6, seed=0, method="akm", akm_index="ivf"), init="random").fit(X)
    d_l = faiss.knn(X, v.centroids_, 1)[0].sum()
    d_i = faiss.knn(X, ivf.centroids_, 1)[0].sum()
    assert d_l < 1.05 * d_i
    with pytest.raises(ValueError, match="seeds at random"):
        Vocabulary(64, VocabConfig(method="akm", akm_index="lists"), init="kmeans++").fit(X)


def test_auto_keeps_vocabularies_stored_under_ivf():
    # the default changed from 'ivf' to 'auto': a stored vocabulary is not rebuilt for that
    assert VocabConfig().settings_hash() == VocabConfig(akm_index="ivf").settings_hash()
    assert VocabConfig(akm_index="lists").settings_hash() != VocabConfig().settings_hash()
    with pytest.raises(ValueError):
        VocabConfig(akm_index="bogus")
