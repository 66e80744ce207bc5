"""The images readers other packages use (index/images.py)."""

import hashlib
import os
import shutil

import numpy as np
import pytest

from index.images import (
    image_counts,
    image_ids_by_path,
    image_ids_with_hash,
    read_image_files,
    read_image_paths,
    read_images,
)
from index.ingest import run_ingest
from index.store import Store
from tests.index.test_ingest import _gps_exif, _jpeg


@pytest.fixture()
def store(tmp_path):
    root = tmp_path / "photos"
    (root / "sub").mkdir(parents=True)
    _jpeg(root / "a.jpg", exif=_gps_exif(48.8566, 2.3522, 35.0))
    _jpeg(root / "b.jpg", seed=1)
    _jpeg(root / "sub" / "c.jpg", exif=_gps_exif(-33.8568, 151.2153), seed=2)
    shutil.copy(root / "a.jpg", root / "sub" / "a_copy.jpg")
    with Store(tmp_path / "db.duckdb") as s:
        run_ingest(s, root, workers=1)
        yield s, root


def test_read_images_columns_nulls_and_subset(store):
    s, root = store
    every = read_images(s)
    assert every["image_id"].dtype == np.int64 and list(every["image_id"]) == sorted(every["image_id"])
    by_path = dict(zip(every["path"], range(3), strict=True))
    assert set(by_path) == {"a.jpg", "b.jpg", "sub/c.jpg"}
    b = by_path["b.jpg"]
    assert np.isnan(every["lat_deg"][b]) and every["gps_source"][b] is None
    assert every["lat_deg"][by_path["a.jpg"]] == pytest.approx(48.8566)
    assert every["width"].dtype == np.int32 and set(every["width"].tolist()) == {64}

    ids = every["image_id"][[by_path["sub/c.jpg"], by_path["a.jpg"]]]
    sub = read_images(s, ids.tolist() + [999], columns=("path", "lat_deg"))
    assert set(sub) == {"image_id", "path", "lat_deg"}
    assert list(sub["path"]) == sorted(["a.jpg", "sub/c.jpg"], key=lambda p: every["image_id"][by_path[p]])
    assert len(read_images(s, [])["image_id"]) == 0
    gps = read_images(s, with_gps_only=True, columns=("path",))
    assert sorted(gps["path"]) == ["a.jpg", "sub/c.jpg"]
    with pytest.raises(ValueError, match="no column"):
        read_images(s, columns=("path; DROP TABLE images",))


def test_paths_files_hash_and_counts(store):
    s, root = store
    paths = read_image_paths(s)
    assert sorted(paths.values()) == ["a.jpg", "b.jpg", "sub/c.jpg"]
    files = read_image_files(s)
    assert all(os.path.isfile(f) for f in files.values())
    by_path = image_ids_by_path(s)
    assert by_path["sub/a_copy.jpg"] == by_path["a.jpg"]  # a duplicate file is one image
    h = hashlib.blake2b((root / "a.jpg").read_bytes(), digest_size=20).hexdigest()
    assert image_ids_with_hash(s, h) == [by_path["a.jpg"]]
    assert image_ids_with_hash(s, "0" * 40) == []
    assert image_counts(s) == {"images": 3, "with_gps": 2, "with_focal": 0, "with_time": 0, "paths": 4}
