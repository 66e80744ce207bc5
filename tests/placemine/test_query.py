"""End to end on a tiny synthetic collection: index it, then query a held-out photo."""

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from geoloc.geo import haversine_km


@pytest.fixture(scope="module")
def indexed(synth_small, tmp_path_factory):
    work = tmp_path_factory.mktemp("query")
    photos = work / "photos"
    shutil.copytree(synth_small, photos)
    gt = json.loads((photos / "ground_truth.json").read_text())
    held = sorted(p for p, v in gt["photos"].items() if v["place"] == "r0_p0")[3]
    query = work / "query.jpg"
    shutil.move(photos / held, query)
    db = work / "db.duckdb"
    r = subprocess.run([sys.executable, "-m", "placemine", "index", str(photos), "--db", str(db), "--json"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    return db, query, gt["photos"][held], gt, json.loads(r.stdout)


def test_index_runs_every_stage(indexed):
    from index.store import Store

    db, _, _, gt, report = indexed
    stages = ("ingest", "extract", "vocab", "retrieve", "match", "tracks", "reconstruct", "describe")
    for stage in stages:
        assert stage in report, stage
    n_photos = len(gt["photos"]) - 1  # one moved out as the query
    n_place_photos = sum(v["place"] is not None for v in gt["photos"].values()) - 1
    with Store(db, read_only=True) as s:
        status = dict(s.con.execute("SELECT stage, status FROM runs").fetchall())
        assert all(status.get(st) == "ok" for st in stages), status
        # every stage wrote its table: one row per photo where the stage works per photo
        assert s.count("images") == n_photos == s.count("features")
        assert s.count("vocab_words") > 0 and s.count("candidate_pairs") > 0
        assert s.con.execute("SELECT count(*) FROM matches WHERE verified").fetchall()[0][0] > 0
        assert s.count("tracks") > 0
        assert s.con.execute("SELECT count(DISTINCT image_id) FROM scene_descriptors").fetchall()[0][0] == n_photos
        registered = s.con.execute("SELECT count(DISTINCT image_id) FROM image_poses").fetchall()[0][0]
    assert report["reconstruct"]["models"] >= 2  # the two places
    assert registered >= 0.8 * n_place_photos


def test_query_held_out_photo(indexed):
    db, query, truth, gt, _ = indexed
    r = subprocess.run([sys.executable, "-m", "placemine", "query", str(query), "--db", str(db), "--json"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    ans = json.loads(r.stdout)
    verified = [s for s in ans["similar"] if s["verified"]]
    assert len(verified) >= 4
    # every verified photo shows the held-out photo's place
    assert all(gt["photos"][s["path"]]["place"] == truth["place"] for s in verified)
    place_photos = ans["place"]["photos"]
    assert sum(gt["photos"][p]["place"] == truth["place"] for p in place_photos) >= 0.9 * len(place_photos)
    assert ans["pose"] is not None and ans["pose"]["n_inliers"] >= 30
    loc = ans["location"]
    assert loc["method"] == "pose"
    err_m = 1000 * haversine_km(loc["lat_deg"], loc["lon_deg"], truth["lat_deg"], truth["lon_deg"])
    assert float(np.asarray(err_m)) < 5.0


def test_query_text_and_errors(indexed, tmp_path):
    db, query, _, _, _ = indexed
    r = subprocess.run([sys.executable, "-m", "placemine", "query", str(query), "--db", str(db)],
                       capture_output=True, text=True)
    assert r.returncode == 0 and "place: component" in r.stdout and "pose in model" in r.stdout
    bad = tmp_path / "bad.jpg"
    bad.write_text("not a photo")
    r = subprocess.run([sys.executable, "-m", "placemine", "query", str(bad), "--db", str(db)],
                       capture_output=True, text=True)
    assert r.returncode == 1 and "Traceback" not in r.stderr and "not an image" in r.stderr
    r = subprocess.run([sys.executable, "-m", "placemine", "query", str(tmp_path / "none.jpg"), "--db", str(db)],
                       capture_output=True, text=True)
    assert r.returncode == 1 and "no such photo" in r.stderr
