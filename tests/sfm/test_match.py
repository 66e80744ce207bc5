"""Matching + verification on real pixels (cv2 SIFT on rendered views)."""

import cv2
import numpy as np

from sfm.colmap import CameraSpec
from sfm.match import MatchConfig, match_descriptors, match_pair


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
    res = match_pair(kp_a, d_a, kp_b, d_b, CameraSpec(480, 360), CameraSpec(480, 360), MatchConfig())
    assert res["verified"] and res["model"] == "H"
    inl = res["inliers"].astype(np.int64)
    pa = np.c_[kp_a[inl[:, 0], :2], np.ones(len(inl))] @ h_true.T
    err = np.linalg.norm(pa[:, :2] / pa[:, 2:] - kp_b[inl[:, 1], :2], axis=1)
    assert len(inl) >= 50 and np.median(err) < 1.0


def test_unrelated_images_are_not_verified():
    kp_a, d_a = _sift(_texture(seed=1))
    kp_b, d_b = _sift(_texture(seed=2))
    res = match_pair(kp_a, d_a, kp_b, d_b, CameraSpec(480, 360), CameraSpec(480, 360), MatchConfig())
    assert not res["verified"] and len(res["inliers"]) == 0


def test_ratio_and_mutual_checks():
    rng = np.random.default_rng(0)
    base = rng.integers(0, 256, (50, 128))
    a = base.astype(np.uint8)
    b = np.clip(base + rng.integers(-3, 4, base.shape), 0, 255).astype(np.uint8)
    m = match_descriptors(a, b)
    assert (m[:, 0] == m[:, 1]).all() and len(m) == 50
    # two identical candidates in b for every a: the ratio test rejects them all
    b2 = np.concatenate([b, b])
    assert len(match_descriptors(a, b2, ratio=0.8)) == 0
    # many a's close to one b: only the mutual nearest survives the mutual check
    a3 = np.clip(base[:1] + rng.integers(-6, 7, (5, 128)), 0, 255).astype(np.uint8)
    assert len(match_descriptors(a3, b, mutual=False)) == 5
    assert len(match_descriptors(a3, b, mutual=True)) == 1


def test_group_task_matches_like_match_pair_and_isolates_a_bad_pair():
    from sfm.match import _match_group_task

    a = _texture()
    b = cv2.warpPerspective(a, np.array([[0.9, 0.05, 20], [-0.04, 0.95, 10], [1e-4, -5e-5, 1]]),
                            (a.shape[1], a.shape[0]))
    (kp_a, d_a), (kp_b, d_b) = _sift(a), _sift(b)
    cam = CameraSpec(480, 360)
    feats = {1: (kp_a, d_a), 2: (kp_b, d_b), 3: (kp_b[:5], d_b[:4])}  # 3: keypoints/descriptors disagree
    out = _match_group_task(([(1, 2), (1, 3)], feats, {1: cam, 2: cam, 3: cam}, MatchConfig()))
    assert [(x[0], x[1]) for x in out] == [(1, 2), (1, 3)]
    one = match_pair(kp_a, d_a, kp_b, d_b, cam, cam, MatchConfig())
    assert out[0][2]["verified"] and np.array_equal(out[0][2]["inliers"], one["inliers"])
    # the bad pair yields either an error string or an unverified result, never a crash
    assert isinstance(out[1][2], str) or not out[1][2]["verified"]
