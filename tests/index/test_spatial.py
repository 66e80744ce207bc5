"""index.spatial: word correspondences and the spatial check's counts, against brute force."""

import numpy as np

from index.retrieval import RetrieveConfig
from index.spatial import (
    _count_unique,
    _hypotheses,
    spatial_inliers,
    word_correspondences,
    word_groups,
)


def spatial_check(kp_a, words_a, kp_b, words_b, cfg: RetrieveConfig = RetrieveConfig()) -> int:
    """:func:`spatial_inliers` with the retrieval's settings (as :class:`index.retrieval.Retriever` runs it)."""
    return spatial_inliers(kp_a, words_a, kp_b, words_b, cfg.max_word_occurrence, cfg.tol_frac,
                           cfg.max_hypotheses, cfg.seed)


def _brute_correspondences(wa, wb, max_occurrence):
    ca = {w: int((wa == w).sum()) for w in set(wa.tolist())}
    cb = {w: int((wb == w).sum()) for w in set(wb.tolist())}
    return sorted((i, j) for i, x in enumerate(wa.tolist()) for j, y in enumerate(wb.tolist())
                  if x == y and ca[x] <= max_occurrence and cb[y] <= max_occurrence)


def test_word_correspondences_are_every_pair_of_a_shared_word():
    rng = np.random.default_rng(0)
    for n_words, na, nb in ((50, 300, 200), (1000, 40, 60), (5, 3, 0), (8, 1, 30)):
        wa = rng.integers(0, n_words, na).astype(np.int32)
        wb = rng.integers(0, n_words, nb).astype(np.int32)
        for m in (1, 4):
            ia, ib = word_correspondences(wa, wb, m, word_groups(wa), word_groups(wb))
            assert ia.dtype == ib.dtype == np.int64
            assert sorted(zip(ia.tolist(), ib.tolist(), strict=True)) == _brute_correspondences(wa, wb, m)


def test_inliers_count_distinct_features_and_hypotheses_are_the_seeded_draw():
    ia, ib = np.array([3, 3, 5, 9]), np.array([1, 2, 2, 2])
    assert _count_unique(ia, ib) == 2 and _count_unique(ia[:0], ib[:0]) == 0
    np.testing.assert_array_equal(_hypotheses(500, 64, 7), np.random.default_rng(7).choice(500, 64, replace=False))
    np.testing.assert_array_equal(_hypotheses(40, 64, 7), np.arange(40))


def test_spatial_inliers_find_a_planted_similarity():
    # 60 features of a mapped by a similarity (scale 1.5, 20 degrees, a shift) into b, with
    # their words; 40 random features in b with the same words are outliers
    rng = np.random.default_rng(1)
    n = 60
    kp_a = np.zeros((n, 4), np.float32)
    kp_a[:, :2] = rng.uniform(0, 600, (n, 2))
    kp_a[:, 2] = rng.uniform(2, 6, n)
    kp_a[:, 3] = rng.uniform(-np.pi, np.pi, n)
    th, s = np.deg2rad(20), 1.5
    R = s * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    kp_b = np.zeros((n + 40, 4), np.float32)
    kp_b[:n, :2] = kp_a[:, :2] @ R.T + [30, -12]
    kp_b[:n, 2] = kp_a[:, 2] * s
    kp_b[:n, 3] = kp_a[:, 3] + th
    kp_b[n:, :2] = rng.uniform(0, 900, (40, 2))
    kp_b[n:, 2] = rng.uniform(2, 6, 40)
    kp_b[n:, 3] = rng.uniform(-np.pi, np.pi, 40)
    words_a = np.arange(n, dtype=np.int32)
    words_b = np.concatenate([words_a, rng.integers(0, n, 40).astype(np.int32)])
    assert spatial_check(kp_a, words_a, kp_b, words_b) == n
    assert spatial_check(kp_a, words_a, kp_b[n:], words_b[n:]) < 5  # the outliers alone
