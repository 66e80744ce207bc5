"""The geolocation database, search, answer and hold-out split over plain arrays (no store)."""

import numpy as np
import pytest

from geoloc.knn import DescriptorIndex, IndexConfig
from geoloc.locate import LocateConfig
from geoloc.search import (
    GeoDatabase,
    GeolocConfig,
    build_geo_database,
    common_image_ids,
    compose_answer,
    evaluate_split,
    holdout_mask,
    locate_many,
    match_query_paths,
    merge_positions,
)

CFG = GeolocConfig(index=IndexConfig(kinds=("tiny",)), locate=LocateConfig(k=3, refine_km=None))


def _world(seed=0):
    """Two regions 1,000 km apart, 10 photos each; a region's descriptors cluster together."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(2, 768)).astype(np.float32)
    region = np.repeat([0, 1], 10)
    desc = centres[region] + 0.05 * rng.normal(size=(20, 768)).astype(np.float32)
    lat = np.where(region == 0, 48.85, 41.9) + 0.001 * rng.normal(size=20)
    lon = np.where(region == 0, 2.35, 12.5) + 0.001 * rng.normal(size=20)
    db = GeoDatabase(np.arange(100, 120, dtype=np.int64), lat, lon, np.array(["exif"] * 20, object),
                     {"tiny": desc})
    return db, region


def test_merge_positions_gps_first_then_models():
    pos = merge_positions([1, 2, 3, 4], [48.0, np.nan, 95.0, -10.0], [2.0, 3.0, 0.0, 20.0],
                          ["csv", None, "exif", None],
                          extra_positions={"image_id": [1, 2, 3, 5], "lat_deg": [0.5, 10.0, 11.0, np.nan],
                                           "lon_deg": [0.5, 20.0, 21.0, 1.0]})
    # photo 1 keeps its own GPS; 2 (no GPS) and 3 (out of range) take the model's; 5 has nothing valid
    assert pos == {1: (48.0, 2.0, "csv"), 4: (-10.0, 20.0, "exif"), 2: (10.0, 20.0, "sfm"),
                   3: (11.0, 21.0, "sfm")}
    arr = merge_positions([], [], [], [], extra_positions=np.array([[7, 1.0, 2.0]]))
    assert arr == {7: (1.0, 2.0, "sfm")}


def test_common_ids_and_database_rows():
    assert common_image_ids([np.array([1, 2, 3, 5]), np.array([2, 3, 5, 8])]).tolist() == [2, 3, 5]
    assert common_image_ids([np.array([1, 2, 3, 5]), np.array([2, 3, 5])], [5, 1, 3]).tolist() == [3, 5]
    assert common_image_ids([]).tolist() == []
    desc = {"tiny": np.arange(8, dtype=np.float32).reshape(4, 2)}
    db = build_geo_database({2: (1.0, 2.0, "exif"), 5: (3.0, 4.0, "sfm"), 9: (0.0, 1.0, "csv")},
                            np.array([2, 3, 5, 9]), desc, exclude_image_ids=[9])
    assert db.image_ids.tolist() == [2, 5] and db.lat_deg.tolist() == [1.0, 3.0]
    assert db.source.tolist() == ["exif", "sfm"] and db.descriptors["tiny"].tolist() == [[0, 1], [4, 5]]


def test_locate_many_finds_the_region_and_never_an_excluded_row():
    db, region = _world()
    index = DescriptorIndex(CFG.index).fit(db.descriptors)
    q = {"tiny": db.descriptors["tiny"][[0, 15]]}
    plain = locate_many(index, db, q, CFG)
    assert plain[0]["rows"][0] == 0 and plain[1]["rows"][0] == 15  # themselves first
    ests = locate_many(index, db, q, CFG, exclude_rows=np.array([0, 15]))
    for e, r in zip(ests, (0, 1), strict=True):
        assert len(e["rows"]) == 3 and not np.isin(e["rows"], [0, 15]).any()
        assert (region[e["rows"]] == r).all()
        assert np.all(np.diff(e["dist"]) >= 0)
    assert ests[0]["lat_deg"] == pytest.approx(48.85, abs=0.01)
    assert ests[1]["lon_deg"] == pytest.approx(12.5, abs=0.01)


def test_compose_answer_follows_the_estimate():
    db, _ = _world()
    index = DescriptorIndex(CFG.index).fit(db.descriptors)
    est = locate_many(index, db, {"tiny": db.descriptors["tiny"][[3]]}, CFG, exclude_rows=np.array([3]))[0]
    ans = compose_answer(est, db, nn1_path="p/x.jpg", database_size=19, excluded_self=True)
    first = int(est["rows"][0])
    assert ans["nn1"] == {"image_id": 100 + first, "lat_deg": db.lat_deg[first], "lon_deg": db.lon_deg[first],
                          "path": "p/x.jpg"}
    assert ans["method"] == "knn-mean-shift" and ans["database_size"] == 19 and ans["excluded_self"]
    assert [n["image_id"] for n in ans["neighbours"]] == (100 + est["rows"]).tolist()
    assert sum(n["in_mode"] for n in ans["neighbours"]) == ans["neighbours_in_mode"]
    assert compose_answer(est, db)["database_size"] == 20


def test_holdout_mask():
    m = holdout_mask(50, 0.1, seed=3)
    assert m.sum() == 5 and (m == holdout_mask(50, 0.1, seed=3)).all()
    assert not (m == holdout_mask(50, 0.1, seed=4)).all()
    assert holdout_mask(2, 0.9, seed=0).sum() == 1  # one photo always stays in the database
    with pytest.raises(ValueError, match=r"in \(0, 1\)"):
        holdout_mask(10, 1.0, seed=0)


def test_match_query_paths():
    is_q, unmatched = match_query_paths(["a.jpg", "nogps.jpg", "missing.jpg", "c.jpg"],
                                        {"a.jpg": 1, "nogps.jpg": 2, "c.jpg": 3, "b.jpg": 4},
                                        np.array([1, 3, 4]))
    assert is_q.tolist() == [True, True, False] and unmatched == ["nogps.jpg", "missing.jpg"]


def test_evaluate_split_scores_the_regions():
    db, region = _world()
    q = np.isin(np.arange(20), [0, 1, 10, 11])
    report, errors = evaluate_split(db.subset(~q), db.subset(q), CFG)
    assert report["n"] == 4 and (errors["knn"] < 1).all() and (errors["1nn"] < 1).all()
    assert report["within_km"]["knn"]["25"] == 100.0
    assert report["within_km"]["chance"]["25"] == pytest.approx(50.0)  # half the database is each region
    # the prior answers every query with one region: right for the two queries of that region
    assert report["within_km"]["prior"]["25"] == 50.0 and len(np.unique(errors["prior"] < 1)) == 2
    with pytest.raises(ValueError, match="empty"):
        evaluate_split(db.subset(np.zeros(20, bool)), db, CFG)


def test_method_label_names_the_estimator():
    from geoloc.locate import LocateConfig
    from geoloc.search import GeolocConfig, method_label

    assert method_label("knn", GeolocConfig()).startswith("scale vote")
    assert method_label("knn", GeolocConfig(locate=LocateConfig(estimator="mean-shift"))).startswith("mean-shift")
    assert method_label("instance") == "verified instance match" and "1-NN" in method_label("1nn")
