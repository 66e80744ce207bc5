import numpy as np
import pytest

from geoloc.descriptors import DEFAULT_KINDS
from geoloc.geo import haversine_km
from geoloc.knn import IndexConfig
from geoloc.locate import LocateConfig
from geoloc.stages import (
    DescribeConfig,
    EvalConfig,
    GeolocConfig,
    geolocate_photo,
    read_geo_database,
    read_scene_descriptors,
    run_describe,
    run_geoloc_eval,
)

SMALL = GeolocConfig(index=IndexConfig(), locate=LocateConfig(k=5, weighting="uniform"))


def test_describe_is_resumable_and_records_errors(toy_store):
    store, _, info = toy_store
    r1 = run_describe(store, DescribeConfig(), workers=1)
    n_kinds = len(DescribeConfig().kinds)
    assert r1["described"] == 18 and r1["errors"] == 1 and r1["vectors"] == 18 * n_kinds
    assert "bad.png" in r1["error_samples"][0]
    assert store.count("scene_descriptors") == 18 * n_kinds
    r2 = run_describe(store, DescribeConfig(), workers=1)
    assert r2["described"] == 0 and r2["skipped"] == 19 and store.count("scene_descriptors") == 18 * n_kinds
    # a new kind only computes that kind
    r3 = run_describe(store, DescribeConfig(kinds=("gist", "lines", "tiny")), workers=1)
    assert r3["described"] == 18 and r3["vectors"] == 18
    ids, desc = read_scene_descriptors(store, ("gist", "lines"))
    assert len(ids) == 18 and desc["lines"].shape == (18, 48)
    runs = store.query_df("SELECT stage, status FROM runs WHERE stage = 'describe'")
    assert list(runs["status"]) == ["ok"] * 3


def test_photo_without_gps_is_never_in_the_database(toy_store):
    store, _, info = toy_store
    run_describe(store, DescribeConfig(), workers=1)
    db = read_geo_database(store, DEFAULT_KINDS)
    assert set(db.image_ids.tolist()) == set(info["gps_ids"].tolist())
    assert not np.isin(info["nogps_ids"], db.image_ids).any()
    # the no-GPS photos look like region 0; a region-0 query still never gets them as neighbours
    nogps_file = store.query_df("SELECT root || '/' || path AS f FROM images WHERE image_id = ?",
                                [int(info["nogps_ids"][0])])["f"][0]
    res = geolocate_photo(store, nogps_file, SMALL)
    assert not set(n["image_id"] for n in res["neighbours"]) & set(info["nogps_ids"].tolist())
    # injected camera centres put a photo without GPS in
    extra = np.array([[info["nogps_ids"][0], 10.0, 20.0], [info["gps_ids"][0], -5.0, -5.0]])
    db2 = read_geo_database(store, DEFAULT_KINDS, extra_positions=extra)
    assert len(db2) == len(db) + 1
    row = list(db2.image_ids).index(info["nogps_ids"][0])
    assert (db2.lat_deg[row], db2.source[row]) == (10.0, "sfm")
    # EXIF GPS wins over an injected position
    assert db2.lat_deg[list(db2.image_ids).index(info["gps_ids"][0])] != -5.0


def test_geolocate_photo_finds_its_region(toy_store):
    store, _, info = toy_store
    run_describe(store, DescribeConfig(), workers=1)
    res = geolocate_photo(store, info["query"], SMALL, with_map=True)
    assert haversine_km(res["lat_deg"], res["lon_deg"], -33.87, 151.21) < 50
    assert res["method"] in ("1nn", "knn") and 0 < res["confidence"] <= 1 and res["uncertainty_km"] > 0
    assert res["neighbours_used"] == 5 and res["database_size"] == 15 and not res["excluded_self"]
    assert res["prob_map"].shape == (180, 360)
    # a photo that is in the database is located from the others, not from itself
    f = store.query_df("SELECT root || '/' || path AS f FROM images WHERE image_id = ?",
                       [int(info["gps_ids"][0])])["f"][0]
    r2 = geolocate_photo(store, f, SMALL)
    assert r2["excluded_self"] and r2["database_size"] == 14
    assert info["gps_ids"][0] not in [n["image_id"] for n in r2["neighbours"]]


def test_geo_search_answers_many_photos_as_geolocate_photo_does(toy_store):
    from geoloc.stages import GeoSearch

    store, _, info = toy_store
    run_describe(store, DescribeConfig(), workers=1)
    search = GeoSearch(store, SMALL)
    a, b = geolocate_photo(store, info["query"], SMALL), search.locate(info["query"])
    assert (a["lat_deg"], a["lon_deg"], a["database_size"]) == (b["lat_deg"], b["lon_deg"], b["database_size"])
    assert [n["image_id"] for n in a["neighbours"]] == [n["image_id"] for n in b["neighbours"]]
    # a photo of the database: the shared index is searched without it, never refitted
    f = store.query_df("SELECT root || '/' || path AS f FROM images WHERE image_id = ?",
                       [int(info["gps_ids"][0])])["f"][0]
    index_before = search.index
    r = search.locate(f)
    assert search.index is index_before
    assert r["excluded_self"] and r["database_size"] == 14
    assert info["gps_ids"][0] not in [n["image_id"] for n in r["neighbours"]]
    assert len(r["neighbours"]) == geolocate_photo(store, f, SMALL)["neighbours_used"]


def test_geoloc_eval_holdout_and_queries(toy_store):
    store, _, info = toy_store
    run_describe(store, DescribeConfig(), workers=1)
    rep = run_geoloc_eval(store, EvalConfig(holdout_fraction=0.2, seed=1, geoloc=SMALL))
    assert rep["n"] == 3 and rep["database_size"] == 12
    assert set(rep["within_km"]) == {"auto", "knn", "1nn", "prior", "chance"}
    assert rep["warnings"] and 0 <= rep["within_uncertainty"] <= 1
    assert set(rep["within_km"]["knn"]) == {"1", "25", "200", "750", "2500"}
    assert rep["within_km"]["knn"]["750"] == 100.0   # the toy regions are unmistakable
    assert rep["within_km"]["chance"]["750"] == pytest.approx(100 / 3, abs=12)
    rep2 = run_geoloc_eval(store, EvalConfig(geoloc=SMALL), query_paths=["r0/0.png", "r1/1.png", "nogps/0.png",
                                                                           "missing.png"])
    assert rep2["n"] == 2 and rep2["database_size"] == 13
    assert rep2["unmatched_queries"] == ["nogps/0.png", "missing.png"]


def test_geoloc_imports_only_index():
    import ast
    from pathlib import Path

    import geoloc.stages

    files = list(Path(geoloc.stages.__file__).parent.glob("*.py"))
    assert len(files) >= 6
    for f in files:
        for node in ast.walk(ast.parse(f.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            for n in names:
                assert n.split(".")[0] not in ("sfm", "summarize", "placemine"), f"{f.name} imports {n}"


def test_stored_calibration_is_read_while_the_database_is_unchanged(toy_store, monkeypatch):
    import geoloc.stages as gs

    store, _, info = toy_store
    run_describe(store, DescribeConfig(), workers=1)
    before = geolocate_photo(store, info["query"], SMALL)
    assert before["calibration"]["source"] == "computed"  # nothing stored yet
    r = gs.store_calibration(store, SMALL)
    assert r["calibration"] == "stored" and r["calibration_photos"] == 15
    assert store.count("uncertainty_calibrations") == 1
    assert gs.store_calibration(store, SMALL)["calibration"] == "current"
    # from now on nothing is calibrated while answering: the stored model gives the same radius
    calls = []
    real = gs.calibrate_uncertainty
    monkeypatch.setattr(gs, "calibrate_uncertainty", lambda *a, **k: calls.append(1) or real(*a, **k))
    after = geolocate_photo(store, info["query"], SMALL)
    assert not calls and after["calibration"]["source"] == "stored"
    assert after["uncertainty_km"] == pytest.approx(before["uncertainty_km"])
    assert after["calibration"]["photos"] == before["calibration"]["photos"]
    # other settings have their own calibration (computed, not the stored one)
    other = GeolocConfig(index=IndexConfig(), locate=LocateConfig(k=3, weighting="uniform"))
    assert geolocate_photo(store, info["query"], other)["calibration"]["source"] == "computed"
    assert calls
    # a changed database (a photo's position) is calibrated again; storing replaces the old row
    calls.clear()
    store.con.execute("UPDATE images SET lat_deg = lat_deg + 1 WHERE image_id = ?", [int(info["gps_ids"][0])])
    assert geolocate_photo(store, info["query"], SMALL)["calibration"]["source"] == "computed" and calls
    assert gs.store_calibration(store, SMALL)["calibration"] == "stored"
    assert store.count("uncertainty_calibrations") == 1


def test_stored_calibration_round_trips_the_model(toy_store):
    import geoloc.stages as gs

    store, _, _ = toy_store
    run_describe(store, DescribeConfig(), workers=1)
    search = gs.GeoSearch(store, SMALL)
    model = search.calibration()
    gs.write_calibration(store, search.calibration_key(), SMALL, model)
    got = gs.read_calibration(store, search.calibration_key(), SMALL)
    assert got is not None and (got.n_, got.places_) == (model.n_, model.places_)
    for m in model.evidence_:
        assert np.array_equal(got.evidence_[m], model.evidence_[m]) and np.array_equal(got.errors_[m], model.errors_[m])
    assert gs.read_calibration(store, "0" * 32, SMALL) is None


def test_instance_links_take_the_match_stages_verdict_over_the_retrievals(tmp_path):
    from geoloc.stages import instance_links, read_instance_links
    from index.store import Store
    from sfm.readers import read_match_verdicts
    from sfm.schema import ensure as ensure_sfm_schema

    # candidate pairs with the retrieval's spatial inliers; the match stage judged three
    pairs = [(1, 2, 5), (1, 3, 30), (2, 4, 25), (3, 4, 40), (5, 6, 3)]
    judged = [(1, 2, 46, True),    # verified by RANSAC though the re-rank found 5 inliers: a link
              (1, 3, 30, False),   # RANSAC rejected it: no link, whatever the re-rank said
              (3, 4, 12, True)]    # verified, but below 20 inliers: no link
    a, b, n = (np.array(c) for c in zip(*pairs, strict=True))
    ja, jb, jn, jv = (np.array(c) for c in zip(*judged, strict=True))
    links = instance_links({"image_id_a": a, "image_id_b": b, "n_inliers": n},
                           {"image_id_a": ja, "image_id_b": jb, "n_inliers": jn, "verified": jv}, 20)
    # (2, 4) was never judged: its 25 re-rank inliers count
    assert {k: (v[0].tolist(), v[1].tolist()) for k, v in links.items()} == {
        1: ([2], [46]), 2: ([4, 1], [25, 46]), 4: ([2], [25])}

    store = Store(tmp_path / "l.duckdb")
    assert read_instance_links(store, 20) == {}  # no match graph
    for i, (x, y, k) in enumerate(pairs):
        store.con.execute("INSERT INTO candidate_pairs (image_id_a, image_id_b, score, rank, source, tfidf, "
                          "n_inliers, n_shared) VALUES (?, ?, 0.5, ?, 'retrieval', 0.1, ?, 0)", [x, y, i + 1, k])
    before_match = read_instance_links(store, 20)
    assert sorted(before_match) == [1, 2, 3, 4] and before_match[1][0].tolist() == [3]  # the re-rank alone
    ensure_sfm_schema(store)
    for x, y, k, v in judged:
        store.con.execute("INSERT INTO matches (image_id_a, image_id_b, n_putative, n_inliers, verified, model, "
                          "config) VALUES (?, ?, ?, ?, ?, 'F', 'UNCALIBRATED')", [x, y, k + 10, k, v])
    # the verdicts come from sfm's reader, passed in (geoloc never reads sfm's tables)
    def plain(links):
        return {k: (v[0].tolist(), v[1].tolist()) for k, v in links.items()}

    assert plain(read_instance_links(store, 20)) == plain(before_match)
    got = read_instance_links(store, 20, read_match_verdicts(store))
    assert {k: (v[0].tolist(), v[1].tolist()) for k, v in got.items()} == {
        k: (v[0].tolist(), v[1].tolist()) for k, v in links.items()}
    store.close()
