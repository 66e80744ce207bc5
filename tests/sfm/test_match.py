"""Matching + verification on real pixels (cv2 SIFT on rendered views)."""

import dataclasses

import cv2
import numpy as np
import pytest

from sfm.colmap import CameraSpec
from sfm.verify import MatchConfig, match_descriptors, match_pair

EXACT = MatchConfig(nn="exact")  # what match_descriptors searched by default before it took a MatchConfig


def _texture(h=360, w=480, seed=0):
    rng = np.random.default_rng(seed)
    img = np.full((h, w), 128, np.uint8)
    for _ in range(400):  # random blobs and boxes: corners and blobs for SIFT
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        r = int(rng.integers(2, 14))
        c = int(rng.integers(0, 256))
        if rng.random() < 0.5:
            cv2.circle(img, (x, y), r, c, -1)
        else:
            cv2.rectangle(img, (x, y), (x + r, y + int(rng.integers(2, 14))), c, -1)
    return cv2.GaussianBlur(img, (3, 3), 0.8)


def _sift(img):
    kps, desc = cv2.SIFT_create(2000).detectAndCompute(img, None)
    kp = np.array([[k.pt[0], k.pt[1], k.size / 2, np.radians(k.angle)] for k in kps], np.float32)
    return kp, desc.astype(np.uint8)


def test_planar_pair_is_verified_by_a_homography():
    a = _texture()
    h_true = np.array([[0.9, 0.05, 20], [-0.04, 0.95, 10], [1e-4, -5e-5, 1]])
    b = cv2.warpPerspective(a, h_true, (a.shape[1], a.shape[0]))
    kp_a, d_a = _sift(a)
    kp_b, d_b = _sift(b)
    res = match_pair(kp_a, d_a, kp_b, d_b, (CameraSpec(480, 360), CameraSpec(480, 360)), MatchConfig())
    assert res["verified"] and res["model"] == "H"
    inl = res["inliers"].astype(np.int64)
    pa = np.c_[kp_a[inl[:, 0], :2], np.ones(len(inl))] @ h_true.T
    err = np.linalg.norm(pa[:, :2] / pa[:, 2:] - kp_b[inl[:, 1], :2], axis=1)
    assert len(inl) >= 50 and np.median(err) < 1.0


def test_unrelated_images_are_not_verified():
    kp_a, d_a = _sift(_texture(seed=1))
    kp_b, d_b = _sift(_texture(seed=2))
    res = match_pair(kp_a, d_a, kp_b, d_b, (CameraSpec(480, 360), CameraSpec(480, 360)), MatchConfig())
    assert not res["verified"] and len(res["inliers"]) == 0


def test_ratio_and_mutual_checks():
    rng = np.random.default_rng(0)
    base = rng.integers(0, 256, (50, 128))
    a = base.astype(np.uint8)
    b = np.clip(base + rng.integers(-3, 4, base.shape), 0, 255).astype(np.uint8)
    m = match_descriptors(a, b, EXACT)
    assert (m[:, 0] == m[:, 1]).all() and len(m) == 50
    # two identical candidates in b for every a: the ratio test rejects them all
    b2 = np.concatenate([b, b])
    assert len(match_descriptors(a, b2, dataclasses.replace(EXACT, ratio=0.8))) == 0
    # many a's close to one b: only the mutual nearest survives the mutual check
    a3 = np.clip(base[:1] + rng.integers(-6, 7, (5, 128)), 0, 255).astype(np.uint8)
    assert len(match_descriptors(a3, b, dataclasses.replace(EXACT, mutual=False))) == 5
    assert len(match_descriptors(a3, b, EXACT)) == 1


def test_group_task_matches_like_match_pair_and_isolates_a_bad_pair():
    from sfm.verify import match_group as _match_group_task

    a = _texture()
    b = cv2.warpPerspective(a, np.array([[0.9, 0.05, 20], [-0.04, 0.95, 10], [1e-4, -5e-5, 1]]),
                            (a.shape[1], a.shape[0]))
    (kp_a, d_a), (kp_b, d_b) = _sift(a), _sift(b)
    cam = CameraSpec(480, 360)
    feats = {1: (kp_a, d_a), 2: (kp_b, d_b), 3: (kp_b[:5], d_b[:4])}  # 3: keypoints/descriptors disagree
    out = _match_group_task(([(1, 2), (1, 3)], feats, {1: cam, 2: cam, 3: cam}, MatchConfig()))
    assert [(x[0], x[1]) for x in out] == [(1, 2), (1, 3)]
    one = match_pair(kp_a, d_a, kp_b, d_b, (cam, cam), MatchConfig())
    assert out[0][2]["verified"] and np.array_equal(out[0][2]["inliers"], one["inliers"])
    # the bad pair yields either an error string or an unverified result, never a crash
    assert isinstance(out[1][2], str) or not out[1][2]["verified"]


def test_worker_cache_gives_the_results_of_no_cache_and_keys_on_the_descriptors():
    from sfm.verify import DescriptorCache, match_group

    base = _texture()
    views = [base] + [cv2.warpPerspective(base, np.array([[1 - 0.03 * k, 0.02 * k, 8 * k], [-0.02 * k, 1, 5 * k],
                                                            [1e-5 * k, 0, 1]]), (480, 360)) for k in (1, 2, 3)]
    feats = {i + 1: _sift(v) for i, v in enumerate(views)}
    cams = dict.fromkeys(feats, CameraSpec(480, 360))
    cfg = MatchConfig(group_pairs=2)
    groups = [[(1, 2), (1, 3)], [(1, 4), (2, 3)], [(2, 4), (3, 4)], [(1, 2), (3, 4)]]
    big, none = DescriptorCache(2**30), DescriptorCache(0)
    for g in groups:
        with_cache = match_group((g, feats, cams, cfg), big)
        without = match_group((g, feats, cams, cfg), none)
        for (a, b, r), (a2, b2, r2) in zip(with_cache, without, strict=True):
            assert (a, b) == (a2, b2) and r["verified"] and r["n_putative"] == r2["n_putative"]
            assert np.array_equal(r["inliers"], r2["inliers"]) and r["model"] == r2["model"]
    assert big.hits > 0 and none.hits == 0 and none.nbytes == 0
    # each photo's descriptors prepared once (4) and each first image's index built once (1, 2, 3)
    assert big.misses == 7
    # same image id, other descriptors (another database, same worker): not the cached ones
    other = {1: feats[3], 2: feats[2]}
    r_new = match_group(([(1, 2)], other, cams, cfg), big)[0][2]
    r_ref = match_group(([(1, 2)], other, cams, cfg), DescriptorCache(0))[0][2]
    assert np.array_equal(r_new["inliers"], r_ref["inliers"])
    # the memory bound holds: a cache that fits about one photo keeps at most that
    one = len(feats[1][1]) * 128 * 4
    small = DescriptorCache(int(1.5 * one))
    for g in groups:
        match_group((g, feats, cams, cfg), small)
    assert 0 < small.nbytes <= small.max_bytes


# --- the nearest-neighbour methods against a brute-force numpy reference ------------------------


def _reference_matches(a, b, ratio=0.8, mutual=True):
    """Brute force in numpy: a's two nearest in b (ratio test), b's nearest in a (mutual)."""
    from index.features import rootsift

    xa, xb = rootsift(a).astype(np.float64), rootsift(b).astype(np.float64)
    d = np.sqrt(np.maximum((xa ** 2).sum(1)[:, None] + (xb ** 2).sum(1)[None] - 2 * xa @ xb.T, 0))
    order = np.argsort(d, axis=1)
    d1, d2 = d[np.arange(len(a)), order[:, 0]], d[np.arange(len(a)), order[:, 1]]
    ia = np.nonzero(d1 < ratio * d2)[0]
    ib = order[ia, 0]
    if mutual:
        ok = d.argmin(axis=0)[ib] == ia
        ia, ib = ia[ok], ib[ok]
    return {(int(i), int(j)) for i, j in zip(ia, ib, strict=True)}


def _descriptor_pair(n_a, n_b, n_shared, seed):
    """SIFT-like uint8 descriptors; ``n_shared`` of b are noisy copies of a's (true matches)."""
    rng = np.random.default_rng(seed)
    a = rng.gamma(0.6, 20, (n_a, 128)).clip(0, 255).astype(np.uint8)
    b = rng.gamma(0.6, 20, (n_b, 128)).clip(0, 255).astype(np.uint8)
    src = rng.choice(n_a, n_shared, replace=False)
    b[:n_shared] = np.clip(a[src].astype(int) + rng.integers(-8, 9, (n_shared, 128)), 0, 255)
    return a, b


def test_exact_nn_equals_brute_force_reference():
    for seed, (n_a, n_b, shared) in enumerate([(300, 250, 120), (40, 500, 30), (700, 90, 60)]):
        a, b = _descriptor_pair(n_a, n_b, shared, seed)
        for mutual in (True, False):
            got = {tuple(r) for r in match_descriptors(a, b, dataclasses.replace(EXACT, mutual=mutual)).tolist()}
            assert got == _reference_matches(a, b, mutual=mutual)
        assert len(got) > 0.8 * shared  # the noisy copies are found


def test_ivf_nn_finds_most_exact_matches_and_builds_lists():
    from sfm.nn import prepare_descriptors as _prepare
    from tests.sfm.test_nn import index_of

    a, b = _descriptor_pair(3000, 2500, 800, 7)
    ref = _reference_matches(a, b)
    for nn in ("ivf", "ivf-faiss"):
        got = {tuple(r) for r in match_descriptors(a, b, MatchConfig(nn=nn)).tolist()}
        assert len(ref & got) >= 0.95 * len(ref), nn
        # what it adds must still be mutual nearest neighbours passing the ratio test
        # approximately: few, because the mutual check is exact
        assert len(got - ref) <= 0.05 * len(ref), nn
    # 2500 points / 64 per list: an inverted file really is used (not the exact fallback)
    assert index_of(_prepare(b, True), "ivf")._lists is not None
    assert index_of(_prepare(b, True), "ivf-faiss")._ivf is not None
    small = index_of(_prepare(b[:500], True), "ivf")  # too few lists: exact
    assert small._lists is None and small._ivf is None


def test_unknown_nn_method_is_rejected():
    import pytest

    with pytest.raises(ValueError, match="nn"):
        MatchConfig(nn="kdtree")


def test_ransac_trial_cap_follows_colmaps_stopping_rule():
    from sfm.verify import ransac_trial_cap

    # 15 inliers of 20 putatives: 0.75^7 = 0.1335 -> 3 * log(0.001) / log(1 - 0.1335) = 144.6
    assert ransac_trial_cap(20, 15, 10000) == 145
    assert ransac_trial_cap(15, 15, 10000) == 100  # every putative an inlier: COLMAP's floor
    assert ransac_trial_cap(200, 15, 10000) == 10000  # low ratio: the configured cap
    caps = [ransac_trial_cap(n, 15, 10000) for n in range(15, 80)]
    assert caps == sorted(caps)  # more putatives, more trials


def test_synthetic_pair_verifies_with_every_method_and_the_screen_rejects_unrelated(monkeypatch):
    a = _texture()
    h_true = np.array([[0.9, 0.05, 20], [-0.04, 0.95, 10], [1e-4, -5e-5, 1]])
    b = cv2.warpPerspective(a, h_true, (a.shape[1], a.shape[0]))
    (kp_a, d_a), (kp_b, d_b) = _sift(a), _sift(b)
    cam = CameraSpec(480, 360)
    n_inl = {}
    for nn in ("exact", "ivf", "ivf-faiss"):
        for screen in (True, False):
            res = match_pair(kp_a, d_a, kp_b, d_b, (cam, cam), MatchConfig(nn=nn, screen=screen))
            assert res["verified"] and res["model"] == "H"
            n_inl[nn, screen] = len(res["inliers"])
    assert min(n_inl.values()) >= 50
    assert n_inl["exact", True] == n_inl["exact", False]  # the screen never changes a verified pair
    # unrelated textures (42 putatives pass the ratio test by chance; F and H reach 14
    # inliers at most): screened out without COLMAP's full estimator
    kp_c, d_c = _sift(_texture(seed=1))
    from sfm import colmap_estimators

    def no_full_estimate(*args, **kw):
        raise AssertionError("the screen should have rejected this pair")

    monkeypatch.setattr(colmap_estimators, "verify_two_view", no_full_estimate)
    res = match_pair(kp_a, d_a, kp_c, d_c, (cam, cam), MatchConfig())
    assert res["n_putative"] >= 15 and res["config"] == "DEGENERATE"
    assert not res["verified"] and res["model"] == "none" and len(res["inliers"]) == 0


def _trials_spy(monkeypatch, module, name: str) -> list[int]:
    """Wrap ``module.name`` so each call's ``max_trials`` (of its Ransac options) is appended
    to the returned list."""
    from sfm.colmap_estimators import Ransac

    calls, real = [], getattr(module, name)

    def spy(*args, **kw):
        calls.append(next(a for a in (*args, *kw.values()) if isinstance(a, Ransac)).max_trials)
        return real(*args, **kw)

    monkeypatch.setattr(module, name, spy)
    return calls


def test_screen_runs_a_short_pass_first_and_rejects_only_after_the_full_one(monkeypatch):
    from sfm import colmap_estimators

    floor = MatchConfig().min_trials
    a = _texture()
    b = cv2.warpPerspective(a, np.array([[0.9, 0.05, 20], [-0.04, 0.95, 10], [1e-4, -5e-5, 1]]), (480, 360))
    (kp_a, d_a), (kp_b, d_b), (kp_c, d_c) = _sift(a), _sift(b), _sift(_texture(seed=1))
    cam = CameraSpec(480, 360)
    calls = _trials_spy(monkeypatch, colmap_estimators, "screen_two_view")
    good = match_pair(kp_a, d_a, kp_b, d_b, (cam, cam), MatchConfig())
    assert good["verified"] and calls == [floor]  # found in the short pass
    calls.clear()
    bad = match_pair(kp_a, d_a, kp_c, d_c, (cam, cam), MatchConfig())
    assert bad["config"] == "DEGENERATE" and len(calls) == 2
    assert calls[0] == floor and calls[1] > 100  # rejected by the full one


def test_ransac_floor_of_trials_reaches_colmaps_estimator_and_keeps_a_good_pairs_inliers(monkeypatch):
    import pycolmap

    from sfm import colmap_estimators

    a = _texture()
    b = cv2.warpPerspective(a, np.array([[0.9, 0.05, 20], [-0.04, 0.95, 10], [1e-4, -5e-5, 1]]), (480, 360))
    (kp_a, d_a), (kp_b, d_b) = _sift(a), _sift(b)
    cam = CameraSpec(480, 360, 500.0)
    floors = []
    real = pycolmap.estimate_two_view_geometry

    def spy(*args):
        floors.append(args[-1].ransac.min_num_trials)
        return real(*args)

    monkeypatch.setattr(pycolmap, "estimate_two_view_geometry", spy)
    res = {t: match_pair(kp_a, d_a, kp_b, d_b, (cam, cam), MatchConfig(min_trials=t)) for t in (100, 25)}
    assert floors == [100, 25]
    assert res[100]["verified"] and res[25]["verified"]
    # a pair of high inlier ratio: the shorter floor finds (nearly) the same consensus
    assert abs(res[25]["n_inliers"] - res[100]["n_inliers"]) <= 0.02 * res[100]["n_inliers"]
    with pytest.raises(ValueError, match="min_trials"):
        MatchConfig(min_trials=0)
    with pytest.raises(ValueError, match="min_trials"):
        MatchConfig(min_trials=20000)
    # outside the stage (no min_trials given) the floor is COLMAP's own
    ro = pycolmap.TwoViewGeometryOptions().ransac
    colmap_estimators.Ransac(4.0, 10000, 0).set_on(ro)
    assert ro.min_num_trials == 100


def test_the_screen_rejects_after_its_own_trial_cap_and_the_full_estimate_keeps_colmaps(monkeypatch):
    from sfm import colmap_estimators
    from sfm.verify import _verify, ransac_trial_cap, required_inliers

    a, c = _texture(), _texture(seed=1)
    (kp_a, d_a), (kp_c, d_c) = _sift(a), _sift(c)
    cam = CameraSpec(480, 360)
    calls = _trials_spy(monkeypatch, colmap_estimators, "screen_two_view")
    put = match_pair(kp_a, d_a, kp_c, d_c, (cam, cam), MatchConfig(screen=False))["n_putative"]
    need = required_inliers(put, cam, cam, MatchConfig())
    caps = {}
    for mult in (3.0, 1.0, 0.5):
        calls.clear()
        res = match_pair(kp_a, d_a, kp_c, d_c, (cam, cam), MatchConfig(screen_trials_multiplier=mult))
        assert res["config"] == "DEGENERATE" and not res["verified"]
        caps[mult] = calls[-1]
        assert caps[mult] == ransac_trial_cap(put, need, 10000, multiplier=mult)
    # COLMAP's factor 3 is the old cap; the default 1 stops sooner
    assert caps[3.0] == ransac_trial_cap(put, need, 10000)
    assert caps[3.0] > caps[1.0] > caps[0.5]
    # a pair that passes the screen is estimated with COLMAP's own cap, whatever the screen's
    full = _trials_spy(monkeypatch, colmap_estimators, "verify_two_view")
    b = cv2.warpPerspective(a, np.array([[0.9, 0.05, 20], [-0.04, 0.95, 10], [1e-4, -5e-5, 1]]), (480, 360))
    kp_b, d_b = _sift(b)
    pa = _verify(kp_a, kp_b, np.stack([np.arange(10)] * 2, 1), cam, cam, MatchConfig())  # too few to try
    assert not pa["verified"] and full == []
    good = match_pair(kp_a, d_a, kp_b, d_b, (cam, cam), MatchConfig(screen_trials_multiplier=0.5))
    n = good["n_putative"]
    assert good["verified"] and full == [ransac_trial_cap(n, required_inliers(n, cam, cam, MatchConfig()), 10000)]


def test_nfa_separates_chance_inliers_from_real_ones():
    from sfm.verify import log10_nfa

    # what a random epipolar geometry fits on unrelated photos of repeated texture
    assert log10_nfa(35, 15, 640, 480, 4.0) > 0
    # the same 15 inliers alone, or 15 % of many matches at 100 inliers, are no accident
    assert log10_nfa(15, 15, 640, 480, 4.0) < 0
    assert log10_nfa(662, 100, 640, 480, 4.0) < -10
    # more putative matches for the same inliers -> more likely by chance; larger photos
    # (relative to the pixel threshold) -> less
    assert log10_nfa(60, 15, 640, 480, 4.0) > log10_nfa(35, 15, 640, 480, 4.0)
    assert log10_nfa(35, 15, 1600, 1200, 4.0) < log10_nfa(35, 15, 640, 480, 4.0)
    v = log10_nfa(np.array([35, 15]), np.array([15, 15]), 640, 480, 4.0)
    assert v.shape == (2,) and v[0] > 0 > v[1]
    assert np.isinf(log10_nfa(10, 7, 640, 480, 4.0))


def _two_views(n_true, n_random, seed=0):
    """Correspondences of n_true 3D points seen by two cameras, plus n_random random pairs."""
    rng = np.random.default_rng(seed)
    pts = np.c_[rng.uniform(-2, 2, (n_true, 2)), rng.uniform(4, 8, n_true)]
    k = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    r, _ = cv2.Rodrigues(np.array([0.0, 0.15, 0.02]))
    xa = pts @ k.T
    xb = (pts @ r.T + np.array([0.8, 0.0, 0.1])) @ k.T
    xa, xb = xa[:, :2] / xa[:, 2:], xb[:, :2] / xb[:, 2:]
    ra = rng.uniform([0, 0], [640, 480], (n_random, 2))
    rb = rng.uniform([0, 0], [640, 480], (n_random, 2))
    kp_a = np.zeros((n_true + n_random, 4), np.float32)
    kp_b = np.zeros_like(kp_a)
    kp_a[:, :2] = np.r_[xa, ra]
    kp_b[:, :2] = np.r_[xb, rb]
    putative = np.c_[np.arange(len(kp_a)), np.arange(len(kp_a))].astype(np.uint32)
    return kp_a, kp_b, putative


def test_verification_rejects_few_inliers_among_many_matches():
    from sfm.verify import _verify

    cam = CameraSpec(640, 480)
    # 12 geometric matches among 30 random ones: RANSAC reaches 15 inliers with a few
    # random ones, which COLMAP's count alone accepts; so few among so many is chance level
    kp_a, kp_b, put = _two_views(12, 30)
    off = _verify(kp_a, kp_b, put, cam, cam, MatchConfig(max_nfa=None, screen=False))
    assert off["verified"] and off["n_inliers"] >= 15
    on = _verify(kp_a, kp_b, put, cam, cam, MatchConfig(screen=False))
    assert not on["verified"] and len(on["inliers"]) == 0
    # the same 16 matches with few others, or many geometric matches, pass the test
    kp_a, kp_b, put = _two_views(16, 2)
    assert _verify(kp_a, kp_b, put, cam, cam, MatchConfig(screen=False))["verified"]
    kp_a, kp_b, put = _two_views(80, 40)
    assert _verify(kp_a, kp_b, put, cam, cam, MatchConfig())["verified"]


def test_query_pair_verification_agrees_with_match_pair_without_the_e_estimate(monkeypatch):
    from sfm import colmap_estimators
    from sfm.nn import prepare_descriptors
    from sfm.verify import query_index, verify_query_pair

    a = _texture()
    h_true = np.array([[0.9, 0.05, 20], [-0.04, 0.95, 10], [1e-4, -5e-5, 1]])
    b = cv2.warpPerspective(a, h_true, (a.shape[1], a.shape[0]))
    (kp_a, d_a), (kp_b, d_b), (kp_c, d_c) = _sift(a), _sift(b), _sift(_texture(seed=1))
    cam = CameraSpec(480, 360, 400.0)  # focal priors: COLMAP's estimator would try E
    cfg = MatchConfig()
    full = match_pair(kp_a, d_a, kp_b, d_b, (cam, cam), cfg)

    def no_full_estimate(*args, **kw):
        raise AssertionError("a query pair needs no essential matrix")

    monkeypatch.setattr(colmap_estimators, "verify_two_view", no_full_estimate)
    qi = query_index(d_a, cfg)
    res = verify_query_pair(qi, kp_a, prepare_descriptors(d_b, cfg.root_sift), kp_b, (cam, cam), cfg)
    assert res["verified"] and full["verified"]
    # one match per query feature instead of the mutual check: the same ratio test, a few more
    assert full["n_putative"] <= res["n_putative"] <= 1.1 * full["n_putative"]
    assert abs(res["n_inliers"] - full["n_inliers"]) <= 0.05 * full["n_inliers"]
    inl = res["inliers"].astype(np.int64)
    pa = np.c_[kp_a[inl[:, 0], :2], np.ones(len(inl))] @ h_true.T
    assert np.median(np.linalg.norm(pa[:, :2] / pa[:, 2:] - kp_b[inl[:, 1], :2], axis=1)) < 1.0
    # unrelated: refused, no inliers handed on to localization
    res = verify_query_pair(qi, kp_a, prepare_descriptors(d_c, cfg.root_sift), kp_c, (cam, cam), cfg)
    assert not res["verified"] and len(res["inliers"]) == 0


def test_fundamental_or_homography_returns_the_consistent_matches():
    from sfm.colmap_estimators import Ransac, fundamental_or_homography, screen_two_view
    from sfm.verify import MatchConfig

    cfg = MatchConfig()
    ransac = Ransac(cfg.max_error_px, cfg.max_trials, cfg.seed, 0.999)

    kp_a, kp_b, put = _two_views(80, 40)
    model, inl = fundamental_or_homography(kp_a[:, :2], kp_b[:, :2], put, ransac)
    assert model == "F" and 75 <= len(inl) <= 90
    # the true correspondences (rows 0..79) are the inliers, most random ones are not
    assert np.isin(np.arange(80), inl[:, 0]).mean() > 0.95
    assert screen_two_view(kp_a[:, :2], kp_b[:, :2], put, ransac) == len(inl)
    assert fundamental_or_homography(kp_a[:, :2], kp_b[:, :2], put[:5], ransac)[0] == "none"


def test_required_inliers_is_the_first_count_the_a_contrario_test_accepts():
    from sfm.verify import log10_nfa, required_inliers

    cam = CameraSpec(1024, 768)
    cfg = MatchConfig()
    # 46 putative matches on 1024 x 768 photos: 16 inliers are chance level, 17 are not
    assert required_inliers(46, cam, cam, cfg) == 17
    assert log10_nfa(46, 16, 1024, 768, 4.0) >= 0 > log10_nfa(46, 17, 1024, 768, 4.0)
    for n in (15, 20, 35, 60, 100, 400, 2000):
        k = required_inliers(n, cam, cam, cfg)
        assert k >= cfg.min_two_view_inliers
        ks = np.arange(k, n + 1)
        assert (log10_nfa(n, ks, 1024, 768, 4.0) < 0).all()  # every count from k on passes
        if k > cfg.min_two_view_inliers:
            assert log10_nfa(n, k - 1, 1024, 768, 4.0) >= 0
    # the smaller photo of a pair sets the bar (its alpha is larger), as in significant()
    small = CameraSpec(640, 480)
    assert required_inliers(60, cam, small, cfg) == required_inliers(60, small, small, cfg) > \
        required_inliers(60, cam, cam, cfg)
    assert required_inliers(60, cam, cam, MatchConfig(max_nfa=None)) == 15  # the count alone


def test_screen_rejects_pairs_whose_inliers_could_only_be_chance(monkeypatch):
    from sfm import colmap_estimators
    from sfm.verify import _verify

    cam = CameraSpec(640, 480)
    # 12 geometric matches among 30 random ones: F reaches 15 inliers, fewer than the 18
    # the a-contrario test needs among 42 putatives, so the full estimator is not run
    kp_a, kp_b, put = _two_views(12, 30)
    assert _verify(kp_a, kp_b, put, cam, cam, MatchConfig(max_nfa=None, screen=False))["verified"]

    def no_full_estimate(*args, **kw):
        raise AssertionError("the screen should have rejected this pair")

    monkeypatch.setattr(colmap_estimators, "verify_two_view", no_full_estimate)
    res = _verify(kp_a, kp_b, put, cam, cam, MatchConfig())
    assert res["config"] == "DEGENERATE" and not res["verified"] and len(res["inliers"]) == 0


def test_read_chunks_bound_the_images_a_read_names_and_keep_every_pair_once():
    from sfm.match import read_chunks

    rng = np.random.default_rng(0)
    a = np.sort(rng.integers(0, 400, 3000))
    pairs = np.stack([a, rng.integers(0, 4000, 3000)], axis=1)
    chunks = list(read_chunks(pairs, max_pairs=256, max_images=50))
    np.testing.assert_array_equal(np.concatenate(chunks), pairs)
    assert max(len(c) for c in chunks) <= 256
    assert max(len(np.unique(c)) for c in chunks) <= 50
    # a chunk stops only where the next pair would name too many images
    for c, nxt in zip(chunks, chunks[1:], strict=False):
        if len(c) < 256:
            assert len(np.unique(np.concatenate([c.ravel(), nxt[0]]))) > 50
    # a pair is never split, even when its two images alone exceed the bound
    assert [len(c) for c in read_chunks(pairs[:3], 10, max_images=1)] == [1, 1, 1]


def test_query_pair_verification_takes_empty_inputs_as_no_match():
    """A query photo of noise, of black or of another place: no features, no putative match
    or too few; each is "not verified", never an error (it was an IndexError)."""
    from sfm.nn import prepare_descriptors
    from sfm.verify import query_index, verify_query_pair

    kp, d = _sift(_texture())
    cam = CameraSpec(480, 360, None)
    cfg = MatchConfig()
    empty_kp, empty_d = np.zeros((0, 4), np.float32), np.zeros((0, 128), np.uint8)
    # the query's every descriptor twice: each collection feature's two nearest are equally
    # near, so Lowe's ratio test keeps no match at all
    twice_kp, twice_d = np.repeat(kp, 2, axis=0), np.repeat(d, 2, axis=0)
    cases = [((twice_kp, twice_d), (kp, d)),      # features, no putative match
             ((empty_kp, empty_d), (kp, d)),     # a query without features
             ((kp, d), (empty_kp, empty_d)),     # a collection photo without features
             ((kp[:1], d[:1]), (kp[:1], d[:1])),  # one feature each
             ((kp[:10], d[:10]), (kp[:10], d[:10]))]  # a few putative matches, fewer than needed
    for (kp_a, d_a), (kp_b, d_b) in cases:
        res = verify_query_pair(query_index(d_a, cfg), kp_a, prepare_descriptors(d_b, cfg.root_sift), kp_b,
                                (cam, cam), cfg)
        assert not res["verified"] and res["n_inliers"] == 0, (len(d_a), len(d_b))
        assert res["inliers"].shape == (0, 2) and res["inliers"].dtype == np.uint32
    assert verify_query_pair(query_index(twice_d, cfg), twice_kp, prepare_descriptors(d, True), kp,
                             (cam, cam), cfg)["n_putative"] == 0
    # the same pair matched with itself verifies: the cases above fail for want of matches only
    assert verify_query_pair(query_index(d, cfg), kp, prepare_descriptors(d, True), kp, (cam, cam), cfg)["verified"]
