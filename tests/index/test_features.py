"""Features: RootSIFT, coordinate frames, run_extract (empty images, decode errors, resuming)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from index.features import (
    ExtractConfig,
    extract_file,
    extract_sift,
    iter_features,
    read_features,
    read_keypoints,
    rootsift,
    run_extract,
    to_full_resolution,
)
from index.store import Store


def _texture(seed: int, w: int = 400, h: int = 300) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.resize(rng.integers(0, 255, (h // 8, w // 8), dtype=np.uint8), (w, h),
                     interpolation=cv2.INTER_CUBIC)
    for _ in range(40):
        c = tuple(int(v) for v in rng.integers(0, [w, h]))
        cv2.circle(img, c, int(rng.integers(3, 20)), int(rng.integers(0, 255)), -1)
    return img


def _add_images(store: Store, root: Path, files: list[str]) -> None:
    rows = {"image_id": [], "path": [], "root": [], "content_hash": [], "bytes": [], "width": [], "height": []}
    for i, f in enumerate(files, start=1):
        p = root / f
        b = p.read_bytes()
        rows["image_id"].append(i)
        rows["path"].append(f)
        rows["root"].append(str(root))
        rows["content_hash"].append(hashlib.blake2b(b, digest_size=20).hexdigest())
        rows["bytes"].append(len(b))
        rows["width"].append(400)
        rows["height"].append(300)
    store.insert_arrow("images", rows)


@pytest.fixture()
def photo_store(tmp_path):
    root = tmp_path / "photos"
    root.mkdir()
    files = []
    for i in range(5):
        cv2.imwrite(str(root / f"t{i}.png"), _texture(i))
        files.append(f"t{i}.png")
    cv2.imwrite(str(root / "blank.png"), np.full((300, 400), 128, np.uint8))
    files.append("blank.png")
    (root / "broken.jpg").write_bytes(b"\xff\xd8\xff\xe0 not really a jpeg")
    files.append("broken.jpg")
    store = Store(tmp_path / "db.duckdb")
    _add_images(store, root, files)
    yield store
    store.close()


def test_rootsift_is_hellinger():
    rng = np.random.default_rng(0)
    d = rng.integers(0, 255, (50, 128)).astype(np.uint8)
    r = rootsift(d)
    assert r.dtype == np.float32 and r.shape == (50, 128)
    np.testing.assert_allclose(np.linalg.norm(r, axis=1), 1.0, atol=1e-5)
    p = d.astype(np.float64) / d.sum(axis=1, keepdims=True)
    hell = np.sqrt(p[0] * p[1]).sum()
    assert np.dot(r[0], r[1]) == pytest.approx(hell, rel=1e-5)
    assert not np.isnan(rootsift(np.zeros((1, 128), np.uint8))).any()


def test_full_resolution_mapping():
    kp = np.array([[9.5, 19.5, 2.0, 0.3]], np.float32)
    out = to_full_resolution(kp, 0.5)
    np.testing.assert_allclose(out[0], [19.5, 39.5, 4.0, 0.3], rtol=1e-6)


@pytest.mark.parametrize("extractor", ["opencv-sift", "pycolmap-sift"])
def test_extract_sift_shapes_and_limit(extractor):
    kp, d = extract_sift(_texture(1), ExtractConfig(max_features=200, extractor=extractor))
    assert kp.dtype == np.float32 and kp.shape[1] == 4
    assert d.dtype == np.uint8 and d.shape == (len(kp), 128)
    assert 20 < len(kp) <= 200


def _blobs(centres, h=200, w=240, sigma_px=4.0) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    img = np.full((h, w), 40.0)
    for cx, cy in centres:
        img += 180 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * sigma_px ** 2))
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("extractor", ["opencv-sift", "pycolmap-sift"])
def test_keypoints_sit_on_blob_centres(extractor):
    # pixel centres at integers: a blob drawn around (x, y) is found at (x, y), whichever
    # extractor ran (OpenCV's default upsampling would put it 0.25 px right and down)
    centres = [(60.3, 50.6), (150.0, 120.0), (100.7, 160.2)]
    kp, _ = extract_sift(_blobs(centres), ExtractConfig(max_features=100, extractor=extractor))
    for cx, cy in centres:
        d = np.hypot(kp[:, 0] - cx, kp[:, 1] - cy)
        assert d.min() < 0.06, (extractor, cx, cy, d.min())


def test_opencv_upsampling_bias_is_what_precise_upscale_removes():
    centres = [(60.3, 50.6), (150.0, 120.0), (100.7, 160.2)]
    kp, _ = extract_sift(_blobs(centres), ExtractConfig(max_features=100, precise_upscale=False))
    off = np.array([kp[np.argmin(np.hypot(kp[:, 0] - cx, kp[:, 1] - cy)), :2] - (cx, cy) for cx, cy in centres])
    assert np.all((off > 0.15) & (off < 0.35))


def test_lower_contrast_threshold_keeps_more_keypoints():
    img = (_texture(2).astype(np.float32) * 0.25 + 96).astype(np.uint8)  # a faint texture
    n_cv, _ = extract_sift(img, ExtractConfig(max_features=5000, contrast_threshold=0.04))
    n_colmap, _ = extract_sift(img, ExtractConfig(max_features=5000, contrast_threshold=0.02))
    assert len(n_colmap) > 1.3 * len(n_cv)


def test_downscaled_keypoints_land_in_full_resolution_frame(tmp_path):
    img = _texture(3, 800, 600)
    p = tmp_path / "big.png"
    cv2.imwrite(str(p), img)
    full, _ = extract_file(p, ExtractConfig(max_image_size=800, max_features=4000))
    half, _ = extract_file(p, ExtractConfig(max_image_size=400, max_features=4000))
    assert half[:, 0].max() > 500  # coordinates are of the 800 px image, not the 400 px one
    # most half-resolution keypoints sit on a full-resolution keypoint
    d = np.linalg.norm(half[:, None, :2] - full[None, :, :2], axis=2).min(axis=1)
    assert np.median(d) < 2.0


def test_run_extract_records_empty_and_errors(photo_store):
    counts = run_extract(photo_store, ExtractConfig(max_features=500), workers=1, progress=False)
    assert counts["images"] == 7 and counts["errors"] == 1 and counts["empty"] == 1
    err = photo_store.query_df("SELECT image_id, reason FROM feature_errors")
    assert list(err["image_id"]) == [7] and "decode" in err["reason"][0]
    feats = read_features(photo_store)
    assert sorted(feats) == [1, 2, 3, 4, 5, 6]
    assert len(feats[6][0]) == 0 and feats[6][1].shape == (0, 128)
    assert all(len(feats[i][0]) > 20 for i in range(1, 6))
    n = photo_store.query_df("SELECT n_features FROM features ORDER BY image_id")["n_features"]
    assert list(n) == [len(feats[i][0]) for i in range(1, 7)]
    kps = read_keypoints(photo_store, [5, 7, 2])  # 7 failed: no features row
    assert sorted(kps) == [2, 5] and all(np.array_equal(kps[i], feats[i][0]) for i in kps)
    # a second run has nothing left to do
    again = run_extract(photo_store, ExtractConfig(max_features=500), workers=1, progress=False)
    assert again["images"] == 0 and again["skipped"] == 7
    run = photo_store.query_df("SELECT status FROM runs WHERE stage = 'extract'")
    assert list(run["status"]) == ["ok", "ok"]


def test_extract_resumes_after_interruption(photo_store, tmp_path):
    cfg = ExtractConfig(max_features=300, chunk_images=2)
    first = run_extract(photo_store, cfg, workers=1, progress=False, max_chunks=1)
    assert first["images"] == 2
    assert photo_store.count("features") + photo_store.count("feature_errors") == 2
    run_extract(photo_store, cfg, workers=1, progress=False)
    assert photo_store.count("features") + photo_store.count("feature_errors") == 7
    dup = photo_store.con.execute(
        "SELECT count(*) FROM (SELECT image_id FROM features GROUP BY image_id HAVING count(*) > 1)").fetchone()[0]
    assert dup == 0
    resumed = read_features(photo_store)
    # same rows as an uninterrupted run
    other = Store(tmp_path / "other.duckdb")
    root = Path(photo_store.query_df("SELECT root FROM images LIMIT 1")["root"][0])
    _add_images(other, root, [f"t{i}.png" for i in range(5)] + ["blank.png", "broken.jpg"])
    run_extract(other, cfg, workers=1, progress=False)
    once = read_features(other)
    assert sorted(once) == sorted(resumed)
    for i in once:
        np.testing.assert_array_equal(once[i][0], resumed[i][0])
        np.testing.assert_array_equal(once[i][1], resumed[i][1])
    other.close()


def test_other_settings_are_refused_and_the_collection_config_is_the_one_used(photo_store):
    from index.features import collection_extract_config
    from index.store import StoreError

    cfg = ExtractConfig(max_features=200, contrast_threshold=0.04, precise_upscale=False, chunk_images=2)
    run_extract(photo_store, cfg, workers=1, progress=False, max_chunks=1)
    assert collection_extract_config(photo_store) == ExtractConfig(
        max_features=200, contrast_threshold=0.04, precise_upscale=False)
    # finishing with other settings would mix two kinds of features in one collection
    with pytest.raises(StoreError, match="contrast_threshold=0.04"):
        run_extract(photo_store, ExtractConfig(max_features=200), workers=1, progress=False)
    assert photo_store.count("features") + photo_store.count("feature_errors") < 7
    run_extract(photo_store, cfg, workers=1, progress=False)
    # a rerun that extracts nothing does not change what the collection was extracted with
    run_extract(photo_store, cfg, workers=1, progress=False)
    assert collection_extract_config(photo_store).contrast_threshold == 0.04
    assert collection_extract_config(photo_store).chunk_images == ExtractConfig().chunk_images


def test_iter_features_batches_and_order(photo_store):
    run_extract(photo_store, ExtractConfig(max_features=100), workers=1, progress=False)
    got = [i for i, _, _ in iter_features(photo_store, [5, 1, 3, 99], batch=2)]
    assert got == [5, 1, 3]


def test_config_validation():
    with pytest.raises(ValueError):
        ExtractConfig(extractor="surf")
    with pytest.raises(ValueError):
        ExtractConfig(max_features=0)
    with pytest.raises(ValueError):
        ExtractConfig(contrast_threshold=0)


def test_failed_extract_is_recorded_as_failed(photo_store, monkeypatch):
    import index.features as features

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(features, "_write_chunk", boom)
    with pytest.raises(RuntimeError):
        run_extract(photo_store, ExtractConfig(max_features=100), workers=1, progress=False)
    run = photo_store.query_df("SELECT status FROM runs WHERE stage = 'extract'")
    assert list(run["status"]) == ["failed"]


def test_feature_block_rows_split_a_photo_into_bounded_rows():
    from index.features import feature_block_rows

    rng = np.random.default_rng(0)
    kp = rng.random((600, 4), dtype=np.float32)
    de = rng.integers(0, 255, (600, 128), dtype=np.uint8)
    rows = feature_block_rows(7, kp, de, per_block=256)
    assert [(r[0], r[1]) for r in rows] == [(7, 0), (7, 1), (7, 2)]
    assert [len(r[3]) // 128 for r in rows] == [256, 256, 88]
    assert feature_block_rows(7, kp[:0], de[:0]) == []
    with pytest.raises(ValueError, match="600 keypoints but 599"):
        feature_block_rows(7, kp, de[:-1])


def _old_row(s, image_id, kp, de):
    from index.store import encode_array

    s.con.execute("INSERT INTO features (image_id, n_features, keypoints, descriptors, extract_scale, extractor, "
                  "run_id) VALUES (?, ?, ?, ?, 1.0, 'opencv-sift', 1)",
                  [image_id, len(kp), encode_array(kp, np.float32, (4,)), encode_array(de, np.uint8, (128,))])


def _images(s, n):
    s.insert_arrow("images", {"image_id": list(range(n)), "path": [str(i) for i in range(n)],
                              "root": [str(i) for i in range(n)], "content_hash": [str(i) for i in range(n)],
                              "bytes": [1] * n, "width": [9] * n, "height": [9] * n})


def _random_arrays(rng, counts):
    """{image_id: (keypoints (n, 4) float32, descriptors (n, 128) uint8)} for (image_id, n) pairs."""
    return {i: (rng.random((n, 4), dtype=np.float32), rng.integers(0, 255, (n, 128), dtype=np.uint8))
            for i, n in counts}


def test_features_round_trip_through_blocks_and_rows_of_earlier_releases(tmp_path):
    from index.features import _write_chunk, read_arrays

    rng = np.random.default_rng(1)
    arrays = _random_arrays(rng, ((1, 600), (2, 0), (3, 256)))
    with Store(tmp_path / "f.duckdb") as s:
        _images(s, 5)
        with s.transaction():
            _write_chunk(s, [(i, k, d, 1.0) for i, (k, d) in arrays.items()], [], "opencv-sift", 1)
        # a photo extracted by a release before the blocks: its arrays in its features row
        k4, d4 = rng.random((5, 4), dtype=np.float32), rng.integers(0, 255, (5, 128), dtype=np.uint8)
        _old_row(s, 4, k4, d4)
        arrays[4] = (k4, d4)
        assert s.count("feature_blocks") == 3 + 0 + 1
        got = dict((i, (k, d)) for i, k, d in iter_features(s, batch=2))
        assert sorted(got) == [1, 2, 3, 4]
        for i, (k, d) in arrays.items():
            assert np.array_equal(got[i][0], k) and np.array_equal(got[i][1], d)
            assert got[i][0].dtype == np.float32 and got[i][1].shape == (len(k), 128)
        kp = read_arrays(s, [4, 1, 9], descriptors=False)
        assert sorted(kp) == [1, 4] and kp[1][1] is None and np.array_equal(kp[1][0], arrays[1][0])


def test_a_few_photos_blocks_are_read_through_the_index_also_after_migrating(tmp_path):
    # without the index every read scanned feature_blocks whole (its pinned blocks grew with
    # the collection); a database of schema v9 gets the index when it is opened
    from index.features import _write_chunk, read_arrays
    from index.schema import INDEX_MIGRATIONS

    rng = np.random.default_rng(2)
    arrays = _random_arrays(rng, [(i, 300) for i in range(1, 41)])
    path = tmp_path / "f.duckdb"
    with Store(path) as s:
        _images(s, 40)
        with s.transaction():
            _write_chunk(s, [(i, k, d, 1.0) for i, (k, d) in arrays.items()], [], "opencv-sift", 1)
        s.con.execute("DROP INDEX feature_blocks_image")
        # back to v9: every later version's row goes (their migrations run again on opening)
        s.con.execute("DELETE FROM schema_versions WHERE component = 'index' AND version >= 10")
        assert s.schema_version("index") == 9
    with Store(path) as s:
        assert s.schema_version("index") == len(INDEX_MIGRATIONS) >= 10
        plan = s.con.execute("EXPLAIN ANALYZE SELECT image_id, keypoints FROM feature_blocks WHERE image_id IN "
                             "(SELECT unnest(?::INTEGER[]))", [[3, 17]]).fetchall()[0][1]
        assert "Index Scan" in plan
        got = read_arrays(s, [17, 3])
        assert sorted(got) == [3, 17]
        assert all(np.array_equal(got[i][1], arrays[i][1]) for i in (3, 17))


def test_features_of_many_large_photos_checkpoint_under_a_small_memory_cap(tmp_path, monkeypatch):
    from index.features import _write_chunk

    # 120 photos of 8,192 features (~1.1 MiB each, 138 MiB in all) under a 96 MiB cap: as one
    # row per photo the checkpoint had to pin more than the cap and invalidated the database
    rng = np.random.default_rng(2)
    kp = rng.random((8192, 4), dtype=np.float32)
    de = rng.integers(0, 255, (8192, 128), dtype=np.uint8)
    monkeypatch.setenv("PLACEMINE_DUCKDB_MEMORY", "96MB")
    with Store(tmp_path / "big.duckdb") as s:
        n = 120
        _images(s, n)
        for c in range(0, n, 20):
            with s.transaction():
                _write_chunk(s, [(i, kp, de, 1.0) for i in range(c, c + 20)], [], "opencv-sift", 1)
            s.con.execute("CHECKPOINT")
        assert s.count("features") == n
        (i, k, d), = iter_features(s, [n - 1])
        assert np.array_equal(d, de)


def test_arrays_of_an_earlier_release_move_to_blocks_once_and_a_killed_move_resumes(tmp_path):
    from index.features import feature_block_rows, move_arrays_to_blocks, read_arrays

    rng = np.random.default_rng(3)
    arrays = _random_arrays(rng, ((0, 300), (1, 0), (2, 513)))
    with Store(tmp_path / "old.duckdb") as s:
        _images(s, 3)
        for i, (k, d) in arrays.items():
            _old_row(s, i, k, d)
        # a move killed after photo 2's blocks were written: they are not duplicated
        i2, b2, k2, d2 = zip(*feature_block_rows(2, *arrays[2]), strict=True)
        s.insert_arrow("feature_blocks", {"image_id": list(i2), "block": list(b2), "keypoints": list(k2),
                                          "descriptors": list(d2)})
        assert move_arrays_to_blocks(s, batch=2) == 3
        assert s.con.execute("SELECT count(*) FROM features WHERE keypoints IS NOT NULL "
                             "OR descriptors IS NOT NULL").fetchall()[0][0] == 0
        assert s.count("feature_blocks") == 2 + 0 + 3
        got = read_arrays(s, [0, 1, 2])
        for i, (k, d) in arrays.items():
            assert np.array_equal(got[i][0], k) and np.array_equal(got[i][1], d)
        assert move_arrays_to_blocks(s) == 0


def test_a_few_photos_read_keep_duckdbs_blocks_and_a_stream_hands_them_back(retrieval_db, tmp_path, monkeypatch):
    """A query's read of a few photos' features does not evict DuckDB's cached blocks (20-70 ms
    of a one-photo query); a stream of several reads still hands them back at its end."""
    import shutil

    from index.features import iter_features, read_features
    from index.store import Store

    db = tmp_path / "copy.duckdb"
    shutil.copy(retrieval_db[0], db)
    with Store(db, read_only=True) as s:
        released = []
        monkeypatch.setattr(s, "release_cache", lambda: released.append(1))
        ids = [int(i) for i in s.query_df("SELECT image_id FROM features ORDER BY image_id")["image_id"]]
        assert len(read_features(s, ids[:3])) == 3 and released == []
        assert len(list(iter_features(s, ids, batch=4))) == len(ids) and released == [1]
