"""The inverted file scored by matrix products (sfm.nn, nn='ivf') against faiss and brute force."""

import numpy as np
import pytest

from sfm.nn import MAX_KEY_BITS, DescriptorIndex, prepare_descriptors, ratio_matches
from sfm.verify import MatchConfig


def index_of(x, nn: str, seed: int | None = None) -> DescriptorIndex:
    """A :class:`DescriptorIndex` with :class:`MatchConfig`'s inverted-file settings (``seed`` its own unless given)."""
    cfg = MatchConfig()
    return DescriptorIndex(x, nn, cfg.ivf_points_per_list, cfg.ivf_nprobe, cfg.seed if seed is None else seed)


def _sift_like(n, seed, n_groups=40):
    """RootSIFT-prepared vectors in ``n_groups`` loose clusters (as a photo's descriptors of
    repeated structure are), uint8 before preparation."""
    rng = np.random.default_rng(seed)
    centres = rng.gamma(0.6, 20, (n_groups, 128))
    d = centres[rng.integers(0, n_groups, n)] + rng.gamma(0.6, 12, (n, 128))
    return d.clip(0, 255).astype(np.uint8)


def _pair(n_a=4000, n_b=3000, shared=1200, seed=0):
    rng = np.random.default_rng(seed + 100)
    a = _sift_like(n_a, seed)
    b = _sift_like(n_b, seed + 1)
    src = rng.choice(n_a, shared, replace=False)
    b[:shared] = np.clip(a[src].astype(int) + rng.integers(-6, 7, (shared, 128)), 0, 255)
    return prepare_descriptors(a, True), prepare_descriptors(b, True)


@pytest.mark.parametrize("seed", [0, 1])
def test_blocked_search_finds_what_faiss_ivf_finds_with_exact_distances(seed):
    xa, xb = _pair(seed=seed)
    ours, theirs = index_of(xa, "ivf", seed=seed), index_of(xa, "ivf-faiss", seed=seed)
    assert ours._lists is not None and theirs._ivf is not None
    d, i = ours.search2(xb)
    d_f, i_f = theirs.search2(xb)
    assert d.shape == (len(xb), 2) and i.dtype == np.int64
    # same lists, same probes: the same two nearest but for near-ties
    assert (i[:, 0] == i_f[:, 0]).mean() >= 0.995
    assert (i[:, 1] == i_f[:, 1]).mean() >= 0.99
    # the distances are the exact ones of the returned descriptors, nearest first
    ok = i[:, 1] >= 0
    true = ((xb[:, None, :] - xa[np.maximum(i, 0)]) ** 2).sum(-1)
    np.testing.assert_allclose(d[ok], true[ok], rtol=2e-4, atol=1e-5)  # float32 |q|^2 + |x|^2 - 2 q.x
    assert (d[ok, 0] <= d[ok, 1]).all()
    # and never nearer than brute force can find
    d_e, _ = index_of(xa, "exact").search2(xb)
    assert (d[:, 0] >= d_e[:, 0] - 1e-5).all()


def test_ratio_test_decisions_match_exact_search():
    xa, xb = _pair(seed=3)
    exact = index_of(xa, "exact")
    ia_e, ib_e, _ = ratio_matches(exact, xb, 0.8)
    ref = set(zip(ia_e.tolist(), ib_e.tolist(), strict=True))
    for nn in ("ivf", "ivf-faiss"):
        ia, ib, _ = ratio_matches(index_of(xa, nn), xb, 0.8)
        got = set(zip(ia.tolist(), ib.tolist(), strict=True))
        assert len(ref) > 1000
        # the matches that matter are the clear ones: found by both inverted files alike
        assert len(ref & got) >= 0.97 * len(ref), nn
    ours = index_of(xa, "ivf")
    theirs = index_of(xa, "ivf-faiss")
    a = set(zip(*(x.tolist() for x in ratio_matches(ours, xb, 0.8)[:2]), strict=True))
    b = set(zip(*(x.tolist() for x in ratio_matches(theirs, xb, 0.8)[:2]), strict=True))
    assert len(a ^ b) <= 0.005 * len(b)


def test_signed_vectors_and_degenerate_lists_are_searched_correctly():
    rng = np.random.default_rng(5)
    # signed unit vectors (not SIFT): the scores are shifted before ranking
    x = rng.normal(size=(3000, 128)).astype(np.float32)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    q = np.ascontiguousarray(x[:500] + 0.05 * rng.normal(size=(500, 128)).astype(np.float32))
    d, i = index_of(x, "ivf").search2(q)
    _, i_f = index_of(x, "ivf-faiss").search2(q)
    assert (i[:, 0] == i_f[:, 0]).mean() >= 0.995 and (i[:, 0] == np.arange(500)).mean() >= 0.95
    true = ((q[:, None, :] - x[i]) ** 2).sum(-1)
    np.testing.assert_allclose(d, true, atol=1e-4)
    # thousands of identical descriptors make one list too long to name by a key's low bits:
    # exact search instead
    dup = np.repeat(x[:1], 2 ** MAX_KEY_BITS + 100, axis=0)
    xd = np.ascontiguousarray(np.concatenate([dup, x]))
    index = index_of(xd, "ivf")
    d2, i2 = index.search2(q)
    d_e, _ = index_of(xd, "exact").search2(q)
    np.testing.assert_allclose(d2, d_e, atol=1e-5)


def test_unknown_method_is_rejected_by_the_index():
    with pytest.raises(ValueError, match="unknown nn method"):
        index_of(np.zeros((10, 128), np.float32), "kdtree")
