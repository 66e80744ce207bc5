"""Canonical views: greedy selection against brute force, similarity, view clusters."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from summarize.canonical import (
    CanonicalConfig,
    assign_view_clusters,
    brute_force_canonical_views,
    objective,
    select_canonical_views,
    summarize_place,
    view_similarity,
    visibility_matrix,
)


def _blocks(sizes, within, across, rng, noise=0.05):
    """A similarity matrix of planted view clusters (symmetric, unit diagonal)."""
    lab = np.repeat(np.arange(len(sizes)), sizes)
    n = len(lab)
    w = np.where(lab[:, None] == lab[None, :], within, across) + rng.uniform(-noise, noise, (n, n))
    w = np.clip((w + w.T) / 2, 0, 1)
    np.fill_diagonal(w, 1.0)
    return w, lab


def test_objective_by_hand():
    w = np.array([[1.0, 0.5, 0.0], [0.5, 1.0, 0.2], [0.0, 0.2, 1.0]])
    assert objective(w, [], 1.0, 1.0) == 0.0
    # C = {0}: coverage 1 + 0.5 + 0 = 1.5, minus alpha
    assert objective(w, [0], 1.0, 1.0) == pytest.approx(0.5)
    # C = {0, 2}: coverage 1 + 0.5 + 1 = 2.5, minus 2 alpha, minus beta * w_02 = 0
    assert objective(w, [0, 2], 1.0, 1.0) == pytest.approx(0.5)
    assert objective(w, [1, 2], 0.5, 2.0) == pytest.approx(0.5 + 1 + 1 - 1.0 - 0.4)


@pytest.mark.parametrize("seed", range(15))
def test_greedy_against_brute_force_on_planted_clusters(seed):
    """Planted view clusters: the greedy represents exactly the clusters the optimum does,
    with an energy within 15 % of it (it may pick another member of a cluster)."""
    rng = np.random.default_rng(seed)
    sizes = rng.integers(2, 5, size=rng.integers(2, 4))
    w, lab = _blocks(sizes, within=0.6, across=0.03, rng=rng)
    sel = select_canonical_views(w, CanonicalConfig(alpha=0.5, beta=5.0))
    best, best_e = brute_force_canonical_views(w, 0.5, 5.0)
    assert sel.energy == pytest.approx(objective(w, sel.views, 0.5, 5.0))
    assert best_e * 0.85 - 1e-9 <= sel.energy <= best_e + 1e-9
    assert sorted(lab[sel.views]) == sorted(lab[list(best)]) == list(range(len(sizes)))


def test_greedy_against_brute_force_on_random_matrices():
    """Unstructured similarities, random alpha and beta: never above the optimum, at least
    0.6 of it on every matrix and 0.9 on average (measured: min 0.76, mean 0.97)."""
    ratios, exact = [], 0
    for seed in range(60):
        rng = np.random.default_rng(seed)
        n = int(rng.integers(4, 9))
        w = rng.random((n, n)) ** 3
        w = (w + w.T) / 2
        np.fill_diagonal(w, 1.0)
        a, b = float(rng.uniform(0.1, 1.5)), float(rng.uniform(0, 4))
        sel = select_canonical_views(w, CanonicalConfig(alpha=a, beta=b))
        best, e = brute_force_canonical_views(w, a, b)
        assert sel.energy <= e + 1e-9
        ratios.append(sel.energy / e if e > 0 else 1.0)
        exact += set(sel.views.tolist()) == set(best)
    assert min(ratios) >= 0.6 and np.mean(ratios) >= 0.9 and exact >= 20


def test_greedy_can_miss_the_optimum_but_stays_close():
    """A hand-made case where one central view beats two: greedy and brute force agree on E."""
    w = np.array([[1.0, 0.6, 0.6, 0.1],
                  [0.6, 1.0, 0.9, 0.0],
                  [0.6, 0.9, 1.0, 0.0],
                  [0.1, 0.0, 0.0, 1.0]])
    sel = select_canonical_views(w, CanonicalConfig(alpha=0.5, beta=2.0))
    best, e = brute_force_canonical_views(w, 0.5, 2.0)
    assert sel.energy == pytest.approx(e)
    assert set(sel.views) == set(best) == {1, 3} or set(sel.views) == set(best)


def test_gain_stops_and_alpha_beta_monotone():
    rng = np.random.default_rng(3)
    w, lab = _blocks([6, 5, 4, 2], within=0.5, across=0.02, rng=rng)
    n_views = [len(select_canonical_views(w, CanonicalConfig(alpha=a, beta=10)).views)
               for a in (0.1, 1.0, 3.0, 50.0)]
    assert n_views == sorted(n_views, reverse=True)
    assert n_views[-1] == 0  # nothing is worth 50
    sel = select_canonical_views(w, CanonicalConfig(alpha=1.0, beta=10.0))
    assert len(sel.views) == 4 and sorted(lab[sel.views]) == [0, 1, 2, 3]
    assert np.all(sel.gains > 0)
    # no redundancy penalty and no view cost: every photo adds something, up to max_views
    assert len(select_canonical_views(w, CanonicalConfig(alpha=0.0, beta=0.0, max_views=7)).views) == 7


def test_visibility_and_cosine():
    vis = visibility_matrix(np.array([0, 0, 1, 1, 1, 2, 0]), np.array([0, 1, 1, 2, 2, 3, 0]), 4)
    assert vis.shape == (4, 4) and vis.nnz == 5  # duplicates count once
    w = view_similarity(vis).toarray()
    assert w[0, 1] == pytest.approx(1 / 2)  # {0,1} vs {1,2}
    assert w[0, 2] == 0 and w[2, 2] == 1 and w[3, 3] == 0  # photo 3 sees nothing
    # against dense cosine
    rng = np.random.default_rng(0)
    d = (rng.random((30, 80)) < 0.2).astype(float)
    d[5] = 0
    got = view_similarity(sp.csr_matrix(d)).toarray()
    nrm = np.linalg.norm(d, axis=1)
    ref = d @ d.T / np.maximum(np.outer(nrm, nrm), 1e-12)
    assert np.allclose(got, ref)


def test_view_clusters_assign_and_rank():
    rng = np.random.default_rng(1)
    w, lab = _blocks([3, 7, 5], within=0.6, across=0.01, rng=rng)
    sel = select_canonical_views(w, CanonicalConfig(alpha=1.0, beta=10.0))
    vc = assign_view_clusters(w, sel)
    assert list(vc.cluster_size) == [7, 5, 3]
    assert [lab[v] for v in vc.ranked_views] == [1, 2, 0]
    assert np.array_equal(lab[vc.canonical], lab)  # everyone joins its own cluster's view
    for v in vc.ranked_views:
        assert vc.canonical[v] == v and vc.similarity[v] == 1.0


def test_photo_seeing_nothing_uses_its_match_then_the_largest_cluster():
    # photos 0-2 see points 0-4, photos 3-5 see points 10-14, photo 6 nothing, photo 7 nothing
    rows = np.repeat(np.arange(6), 5)
    cols = np.concatenate([np.arange(5)] * 3 + [np.arange(10, 15)] * 3)
    extra_r = np.array([3, 4, 5, 4, 5])
    extra_c = np.array([20, 21, 21, 22, 22])
    vis = visibility_matrix(np.concatenate([rows, extra_r]), np.concatenate([cols, extra_c]), 8)
    fb = np.array([-1, -1, -1, -1, -1, -1, 1, -1])
    vc = summarize_place(vis, CanonicalConfig(alpha=0.5, beta=10.0), fallback=fb)
    assert len(vc.ranked_views) == 2
    assert vc.canonical[6] == vc.canonical[1]  # its verified match's view
    assert vc.similarity[6] == 0 and vc.similarity[7] == 0
    largest = vc.ranked_views[0]
    assert vc.canonical[7] == largest


def test_place_without_shared_points_still_gets_a_view():
    vis = visibility_matrix(np.array([0, 1, 2]), np.array([0, 1, 2]), 3)
    vc = summarize_place(vis, CanonicalConfig(alpha=5.0, beta=10.0))
    assert len(vc.ranked_views) == 1 and len(vc.canonical) == 3


def test_sparse_and_dense_similarity_select_the_same_views():
    rng = np.random.default_rng(5)
    w, _ = _blocks([8, 6, 3], within=0.5, across=0.0, rng=rng, noise=0.1)
    w[w < 0.45] = 0.0  # a sparse matrix
    np.fill_diagonal(w, 1.0)
    cfg = CanonicalConfig(alpha=0.5, beta=3.0)
    dense, sparse = select_canonical_views(w, cfg), select_canonical_views(sp.csr_matrix(w), cfg)
    assert np.array_equal(dense.views, sparse.views) and np.allclose(dense.gains, sparse.gains)
    a, b = assign_view_clusters(w, dense), assign_view_clusters(sp.csr_matrix(w), sparse)
    assert np.array_equal(a.canonical, b.canonical) and np.allclose(a.similarity, b.similarity)
