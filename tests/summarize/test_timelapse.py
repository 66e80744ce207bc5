"""The time-lapse core: warps from correspondences, colour matching, the temporal filter, video."""

from __future__ import annotations

import numpy as np
import pytest

from summarize.timelapse import (
    TimelapseConfig,
    fit_warp,
    masked_median,
    match_colours,
    sliding_median,
    warp_photo,
    write_webp,
)


def _texture(h=240, w=320, seed=0) -> np.ndarray:
    import cv2

    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (h // 8, w // 8, 3), dtype=np.uint8)
    img = cv2.resize(base, (w, h), interpolation=cv2.INTER_CUBIC)
    return cv2.GaussianBlur(img, (3, 3), 0)


def _project(H, px):
    q = np.c_[px, np.ones(len(px))] @ H.T
    return q[:, :2] / q[:, 2:3]


H_TRUE = np.array([[1.02, 0.03, 6.0], [-0.02, 0.99, -4.0], [1e-5, -2e-5, 1.0]])  # reference -> photo


def test_a_planar_scene_is_warped_by_a_homography():
    rng = np.random.default_rng(1)
    ref_px = rng.uniform([10, 10], [310, 230], (80, 2))
    photo_px = _project(H_TRUE, ref_px) + rng.normal(0, 0.3, (80, 2))
    w = fit_warp(ref_px, photo_px, TimelapseConfig())
    assert w.method == "homography" and w.n_points == 80
    assert w.residual_px < 1.0
    # the photo is the reference seen through H_TRUE: warping it back gives the reference
    ref = _texture()
    import cv2

    photo = cv2.warpPerspective(ref, H_TRUE, (320, 240))  # photo(x) = ref(H^-1 x)
    frame, valid = warp_photo(photo, w, (320, 240))
    inner = valid.copy()
    inner[:12], inner[-12:], inner[:, :12], inner[:, -12:] = False, False, False, False
    err = np.abs(frame.astype(int) - ref.astype(int))[inner].mean()
    assert err < 6, err


def test_points_off_one_plane_get_a_piecewise_affine_warp():
    # two planes at different depths seen from a camera that moved sideways: the far plane's
    # points shift less than the near plane's (parallax), no homography explains both
    rng = np.random.default_rng(2)
    ref_px = rng.uniform([10, 10], [310, 230], (200, 2))
    near = ref_px[:, 0] < 160
    photo_px = ref_px + np.where(near, 14.0, 2.0)[:, None] * np.array([1.0, 0.0])
    photo_px = photo_px + rng.normal(0, 0.2, photo_px.shape)
    cfg = TimelapseConfig()
    w = fit_warp(ref_px, photo_px, cfg)
    assert w.method == "piecewise-affine"
    # held-out points land within a couple of pixels (a homography misses one plane by ~12)
    assert w.residual_px < 3.0
    planar = fit_warp(ref_px, photo_px, cfg, planar=True)
    assert planar.method == "homography"
    # far from the boundary between the planes the warp puts each side where it belongs
    frame_px = np.array([[60.0, 120.0], [260.0, 120.0]])
    from summarize.timelapse import _piecewise_map

    got = _piecewise_map(w.ref_px, w.photo_px, frame_px)
    assert np.allclose(got, frame_px + [[14, 0], [2, 0]], atol=1.0)


def test_too_few_correspondences_are_no_warp():
    cfg = TimelapseConfig(min_points=8)
    px = np.random.default_rng(0).uniform(0, 100, (7, 2))
    assert fit_warp(px, px, cfg) is None


def test_the_temporal_median_removes_a_passer_by_and_keeps_a_lasting_change():
    bg = np.full((20, 30, 3), 100, np.uint8)
    frames = []
    for t in range(20):
        f = bg.copy()
        if t >= 10:
            f[5:10, 5:10] = 200            # lasting: from frame 10 on
        if t == 4:
            f[12:18, 20:28] = 0            # a passer-by in one frame
        frames.append((f, np.ones((20, 30), bool)))
    out = list(sliding_median(frames, 5))
    assert len(out) == 20
    assert (out[4][12:18, 20:28] == 100).all()  # the passer-by is gone
    present = [bool((o[5:10, 5:10] == 200).all()) for o in out]
    assert present == [t >= 10 for t in range(20)]  # the change appears on its frame, not before
    # window 1 is no filter
    assert all((a == f).all() for a, (f, _) in zip(sliding_median(frames, 1), frames, strict=True))


def test_a_frame_after_a_long_gap_is_filtered_with_its_neighbours_in_time_only():
    """Photos on days 0-3, one on day 200 (a stall stood that day), then days 400-401: the
    day-200 state is outvoted by photos taken months away unless the window keeps to 60 days."""
    days = [0, 1, 2, 3, 200, 400, 401]
    frames = [(np.full((4, 4, 3), 200 if d == 200 else 50, np.uint8), np.ones((4, 4), bool)) for d in days]
    frames[1][0][0, 0] = 255  # a passer-by among neighbours in time: still removed
    times = [np.datetime64("2015-01-01") + np.timedelta64(d, "D") for d in days]
    plain = list(sliding_median(frames, 5))
    assert plain[4][0, 0, 0] == 50  # outvoted by days 2, 3
    got = list(sliding_median(frames, 5, times, window_days=60))
    assert (got[4] == 200).all()
    assert got[1][0, 0, 0] == 50 and (got[5] == 50).all()


def test_the_median_ignores_pixels_a_photo_does_not_cover():
    f = np.stack([np.full((4, 4, 3), v, np.uint8) for v in (10, 20, 250)])
    valid = np.ones((3, 4, 4), bool)
    valid[2, :2] = False        # the 250 frame does not cover the top rows
    med, covered = masked_median(f, valid)
    assert covered.all()
    assert (med[:2] == 15).all() and (med[2:] == 20).all()
    # every frame covering every pixel (the fast path) gives what the masked path gives
    for k in (2, 3):
        fast, _ = masked_median(f[:k], np.ones((k, 4, 4), bool))
        junk = np.concatenate([f[:k], np.full((1, 4, 4, 3), 99, np.uint8)])  # a frame covering nothing
        slow, _ = masked_median(junk, np.concatenate([np.ones((k, 4, 4), bool), np.zeros((1, 4, 4), bool)]))
        assert (fast == slow).all() and (fast == (15 if k == 2 else 20)).all()
    med, covered = masked_median(f, np.zeros((3, 4, 4), bool))
    assert not covered.any() and (med == 0).all()


def test_colours_are_matched_to_the_reference():
    ref = _texture()
    gains = np.array([0.6, 0.7, 0.5], np.float32)  # dimmer and warmer light
    darker = np.clip(ref.astype(np.float32) * gains, 0, 255).astype(np.uint8)
    valid = np.ones(ref.shape[:2], bool)
    got = match_colours(darker, valid, ref)
    assert np.abs(got.astype(int) - ref.astype(int)).mean() < 3
    assert np.abs(darker.astype(int) - ref.astype(int)).mean() > 20


def test_a_change_of_content_does_not_tint_the_rest():
    """Snow on the lower 40 % of a frame: the light is matched on the rest, which keeps its
    colours (matching the frame's quartiles would turn the snow into the reference's ground
    and tint everything else)."""
    ref = _texture()
    frame = np.clip(ref.astype(np.float32) * np.array([0.8, 0.75, 0.7], np.float32), 0, 255).astype(np.uint8)
    rows = ref.shape[0] * 6 // 10
    frame[rows:] = (235, 238, 245)
    got = match_colours(frame, np.ones(ref.shape[:2], bool), ref)
    assert np.abs(got[:rows].astype(int) - ref[:rows].astype(int)).mean() < 3
    assert got[rows:].min() > 200  # the snow stays white


def test_config_checks_name_the_option():
    with pytest.raises(ValueError, match="window"):
        TimelapseConfig(window=4)
    with pytest.raises(ValueError, match="min_photos"):
        TimelapseConfig(min_photos=1)
    with pytest.raises(ValueError, match="fps"):
        TimelapseConfig(fps=0)


def test_the_video_is_an_animated_webp(tmp_path):
    from PIL import Image

    frames = [np.full((24, 32, 3), 20 * k, np.uint8) for k in range(6)]
    n = write_webp(iter(frames), tmp_path / "v.webp", fps=5)
    assert n == 6
    with Image.open(tmp_path / "v.webp") as im:
        assert im.format == "WEBP" and im.n_frames == 6 and im.is_animated
        im.seek(1)
        im.load()
        assert im.info.get("duration") == 200  # ms per frame at 5 fps


def test_a_photo_without_a_direct_match_is_chained_and_rematched():
    from summarize.timelapse import TimelapseConfig
    from summarize.timelapse_stage import _chained_homographies, _guided

    rng = np.random.default_rng(4)
    n = 300
    pts = rng.uniform([0, 0], [640, 480], (n, 2))
    H_ab = np.array([[1.0, 0.01, 5.0], [-0.01, 1.0, 3.0], [0, 0, 1.0]])
    H_bc = np.array([[1.01, 0.0, -4.0], [0.0, 0.99, 6.0], [1e-5, 0, 1.0]])
    kp = {1: pts, 2: _project(H_ab, pts), 3: _project(H_bc @ H_ab, pts)}
    kps = {i: np.c_[p, np.ones((n, 2))].astype(np.float32) for i, p in kp.items()}
    inl = np.c_[np.arange(n), np.arange(n)].astype(np.uint32)
    # verified matches 1-2 and 2-3 only: photo 3 reaches the reference 1 through 2
    matches = {"image_id_a": np.array([1, 2]), "image_id_b": np.array([2, 3]), "n_inliers": np.array([n, n]),
               "inliers": [inl, inl]}
    got = _chained_homographies(np.array([1, 2, 3]), 1, matches, kps, TimelapseConfig())
    assert set(got) == {2, 3}
    H = got[3][0]
    assert np.abs(_project(H, pts) - kp[3]).max() < 0.01
    # re-matched near where the chain puts them: the right keypoint among shuffled ones
    desc = rng.integers(0, 255, (n, 128)).astype(np.uint8)
    perm = rng.permutation(n)
    noisy = H @ np.diag([1.0, 1.0, 1.0])
    noisy[0, 2] += 2.5  # the chain is a few px off
    a, b = _guided(noisy, kps[1], kps[3][perm], desc, desc[perm], radius_px=8.0)
    assert len(a) > 0.9 * n and (perm[b] == a).all()
