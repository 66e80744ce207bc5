"""End to end on a tiny synthetic collection: index it, then query a held-out photo."""

import json
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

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
    stages = ("ingest", "extract", "vanishing-points", "vocab", "retrieve", "match", "tracks", "reconstruct", "describe")
    for stage in stages:
        assert stage in report, stage
    n_photos = len(gt["photos"]) - 1  # one moved out as the query
    n_place_photos = sum(v["place"] is not None for v in gt["photos"].values()) - 1
    # a collection this small is matched exhaustively, without a vocabulary
    assert "matched exhaustively" in report["vocab"]["skipped"]
    with Store(db, read_only=True) as s:
        status = dict(s.con.execute("SELECT stage, status FROM runs").fetchall())
        assert all(status.get(st) == "ok" for st in stages if st != "vocab"), status
        assert "vocab" not in status
        # every stage wrote its table: one row per photo where the stage works per photo
        assert s.count("images") == n_photos == s.count("features")
        assert s.count("vocab_words") == 0
        assert s.count("candidate_pairs") == n_photos * (n_photos - 1) // 2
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
    # the pose's 50 % radius comes from the model's geo-registration residual (metres here)
    assert loc["uncertainty_km"] is not None and 0.01 <= loc["uncertainty_km"] < 0.1


def test_query_text_and_errors(indexed, tmp_path):
    db, query, _, _, _ = indexed
    r = subprocess.run([sys.executable, "-m", "placemine", "query", str(query), "--db", str(db)],
                       capture_output=True, text=True)
    assert r.returncode == 0 and "place: place " in r.stdout and "pose in place " in r.stdout
    assert "component" not in r.stdout and "model 1" not in r.stdout  # the place is named once
    # "#N" is a rank everywhere (summarize's list); a place is named by its id, as summarize does
    assert "#" not in r.stdout
    # every count agrees with its noun ("1 inliers" was printed)
    assert not re.search(r"\b1 (inliers|photos|features|2D-3D inliers)\b", r.stdout)
    bad = tmp_path / "bad.jpg"
    bad.write_text("not a photo")
    r = subprocess.run([sys.executable, "-m", "placemine", "query", str(bad), "--db", str(db)],
                       capture_output=True, text=True)
    assert r.returncode == 1 and "Traceback" not in r.stderr and "not an image" in r.stderr
    r = subprocess.run([sys.executable, "-m", "placemine", "query", str(tmp_path / "none.jpg"), "--db", str(db)],
                       capture_output=True, text=True)
    assert r.returncode == 1 and "no such photo" in r.stderr


def _query(db, *photos, json_out=True):
    args = [sys.executable, "-m", "placemine", "query", *map(str, photos), "--db", str(db)]
    r = subprocess.run(args + (["--json"] if json_out else []), capture_output=True, text=True)
    return r, (json.loads(r.stdout) if json_out and r.stdout.strip() else None)


def _copy_db(db, tmp_path):
    out = tmp_path / "copy.duckdb"
    shutil.copy(db, out)
    return out


def test_many_photos_load_the_index_once_and_errors_do_not_stop_the_batch(indexed, tmp_path, monkeypatch):
    db, query, truth, gt, _ = indexed
    other = db.parent / "photos" / sorted(p for p, v in gt["photos"].items() if v["place"] == "r0_p0")[0]
    bad = tmp_path / "bad.jpg"
    bad.write_text("not a photo")
    r, answers = _query(db, query, bad, other)
    assert r.returncode == 1 and r.stderr.count("placemine: error:") == 1 and "not an image" in r.stderr
    assert [a["photo"] for a in answers] == [str(query), str(bad), str(other)]
    assert "error" in answers[1] and answers[0]["place"] is not None and answers[2]["place"] is not None

    import index.features
    import sfm.readers
    from index.store import Store
    from placemine.query import QuerySession

    with Store(db, read_only=True) as s:
        session = QuerySession(s)

        def loaded_again(*a, **k):
            raise AssertionError("a second query read the collection's index again")

        for mod, name in ((sfm.readers, "read_components"), (sfm.readers, "read_poses"),
                          (index.features, "collection_extract_config")):
            monkeypatch.setattr(mod, name, loaded_again)
        a1, a2 = session.query(query), session.query(query)
    assert [s["image_id"] for s in a1["similar"]] == [s["image_id"] for s in a2["similar"]]


def test_a_photo_of_the_collection_is_said_to_be_in_it(indexed):
    db, _, _, gt, _ = indexed
    rel = sorted(p for p, v in gt["photos"].items() if v["place"] == "r0_p0")[0]
    r, ans = _query(db, db.parent / "photos" / rel)
    assert r.returncode == 0, r.stderr
    assert ans["in_collection"]["path"] == rel
    assert ans["in_collection"]["image_id"] not in [s["image_id"] for s in ans["similar"]]
    r, _ = _query(db, db.parent / "photos" / rel, json_out=False)
    assert f"this photo is in the collection as {rel}" in r.stdout


def test_paths_held_by_two_roots_are_shown_with_their_root(indexed, tmp_path):
    db, query, _, gt, _ = indexed
    _, ans = _query(db, query)
    shown = next(s["path"] for s in ans["similar"] if s["verified"])
    # another folder holds a different photo at the same relative path
    root2 = tmp_path / "other"
    (root2 / shown).parent.mkdir(parents=True)
    Image.fromarray(np.random.default_rng(5).integers(0, 255, (48, 64, 3), dtype=np.uint8)).save(root2 / shown)
    copy = _copy_db(db, tmp_path)
    r = subprocess.run([sys.executable, "-m", "placemine", "ingest", str(root2), "--db", str(copy)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    r, ans2 = _query(copy, query)
    roots = {s["image_id"]: s["path"] for s in ans2["similar"]}
    first = next(s for s in ans["similar"] if s["path"] == shown)["image_id"]
    assert roots[first] == str(db.parent / "photos" / shown)  # the root tells them apart
    unique = [s for s in ans["similar"] if s["path"] != shown and s["path"] is not None]
    assert all(roots[s["image_id"]] == s["path"] for s in unique)  # the others stay short


def test_a_place_without_gps_is_said_not_geo_registered(indexed, tmp_path):
    import duckdb

    db, query, _, _, _ = indexed
    _, ans = _query(db, query)
    place = ans["place"]
    copy = _copy_db(db, tmp_path)
    con = duckdb.connect(str(copy))
    ids = ",".join(str(r[0]) for r in con.execute(
        "SELECT image_id FROM image_components WHERE component_id = ?", [place["component_id"]]).fetchall())
    con.execute(f"UPDATE images SET lat_deg = NULL, lon_deg = NULL, gps_source = NULL WHERE image_id IN ({ids})")
    con.execute(f"UPDATE image_poses SET lat_deg = NULL, lon_deg = NULL, alt_m = NULL WHERE image_id IN ({ids})")
    con.execute("UPDATE reconstructions SET geo_scale = NULL WHERE reconstruction_id = ?", [place["reconstruction_id"]])
    con.close()
    r, ans2 = _query(copy, query)
    loc2 = ans2["location"]
    assert ans2["place"]["geo_registered"] is False and loc2["method"] in ("knn", "1nn")
    # the scene level's radius is calibrated on held-out database photos: a small synthetic
    # world of a few regions gives tens to thousands of km, never the pose's metres
    assert loc2["uncertainty_km"] is not None and loc2["uncertainty_km"] > 1.0
    # labelled by the estimator that answered, as `placemine geolocate` labels it (the default
    # is the scale vote; the label said "mean-shift")
    from geoloc.search import method_label

    assert loc2["detail"].startswith(method_label(loc2["method"]))
    if loc2["method"] == "knn":
        assert "scale vote" in loc2["detail"] and "mean-shift" not in loc2["detail"]
    r, _ = _query(copy, query, json_out=False)
    assert f"location: place {place['component_id']} is not geo-registered" in r.stdout, r.stdout
    assert "with probability 0.5" in r.stdout


def test_without_reconstructions_place_and_photos_agree(indexed, tmp_path):
    import duckdb

    db, query, _, _, _ = indexed
    copy = _copy_db(db, tmp_path)
    con = duckdb.connect(str(copy))
    for t in ("observations", "points3d", "image_poses", "cameras", "reconstructions", "unregistered",
              "image_components", "components"):
        con.execute(f"DELETE FROM {t}")
    con.close()
    r, ans = _query(copy, query)
    assert r.returncode == 0, r.stderr
    n_ver = sum(s["verified"] for s in ans["similar"])
    assert n_ver >= 4 and ans["place"]["n_images"] == n_ver and ans["pose"] is None
    # no model: the verified photos' GPS answer, with a radius (the calibration's instance
    # level, or their spread when the collection has no geolocation database)
    assert ans["location"]["method"] == "neighbours"
    assert ans["location"]["uncertainty_km"] is not None and ans["location"]["uncertainty_km"] >= 0.01
    r, _ = _query(copy, query, json_out=False)
    assert "none found" not in r.stdout
    assert f"place: shown by the {n_ver} verified photos below" in r.stdout
    assert f"photos showing it: {n_ver} verified" in r.stdout


@pytest.fixture(scope="module")
def strangers(tmp_path_factory):
    """Photos that match nothing in the collection: 640x480 uniform noise, a black frame, and a
    photo of another place (a synthetic collection of another seed)."""
    from placemine.synth import SynthConfig, generate

    d = tmp_path_factory.mktemp("strangers")
    Image.fromarray(np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)).save(d / "noise.jpg")
    Image.new("RGB", (640, 480)).save(d / "black.jpg")
    generate(d / "other", SynthConfig(places=1, per_place=1, regions=1, width=480, height=360, seed=3))
    return {"noise": d / "noise.jpg", "black": d / "black.jpg",
            "other place": next((d / "other" / "images").rglob("*.jpg"))}


def _with_vocabulary(db, tmp_path):
    """A copy of the small collection with a vocabulary and inverted file: queries retrieve."""
    from index.pairs import PairsConfig, run_retrieve
    from index.retrieval import RetrieveConfig
    from index.store import Store
    from index.vocab import VocabConfig, run_vocab

    copy = _copy_db(db, tmp_path)
    with Store(copy) as s:
        run_vocab(s, VocabConfig(n_words=256))
        run_retrieve(s, PairsConfig(k=5, retrieval=RetrieveConfig(shortlist=30)), progress=False)
    return copy


@pytest.mark.parametrize("searched", ["exhaustive", "retrieval"])
def test_photos_that_match_nothing_are_answered_beside_a_good_one(indexed, strangers, tmp_path, searched):
    """Noise, black and another place each get their answer (no place) and the good photo
    its own; none is an error, so the exit code is 0 (it was an IndexError for the batch)."""
    db, query, truth, gt, _ = indexed
    if searched == "retrieval":
        db = _with_vocabulary(db, tmp_path)
    noise, black, other = strangers.values()
    r, answers = _query(db, noise, query, black, query, other, query)
    assert r.returncode == 0 and "error" not in r.stderr, r.stderr[-2000:]
    assert [a["photo"] for a in answers] == list(map(str, (noise, query, black, query, other, query)))
    assert all(a["searched"] == searched for a in answers)
    lost, good = answers[0::2], answers[1::2]
    for a in lost:
        assert "error" not in a and a["place"] is None and a["pose"] is None, a["photo"]
        assert not any(s["verified"] for s in a["similar"])
    assert answers[2]["n_features"] == 0 and answers[2]["similar"] == []  # black: nothing to match
    for a in good:
        verified = [s for s in a["similar"] if s["verified"]]
        assert a["place"] is not None and a["pose"] is not None and len(verified) >= 4
        assert all(gt["photos"][s["path"]]["place"] == truth["place"] for s in verified)
    r, _ = _query(db, noise, black, query, json_out=False)
    assert r.returncode == 0 and r.stdout.count("\nplace: ") == 3
    assert r.stdout.count("place: none found (no collection photo verified against it)") == 2
    assert r.stdout.count("pose: not localized (no place found)") == 2
    assert "photos showing it: none (no features found in the photo: nothing to match)" in r.stdout


def test_a_small_collections_answer_scores_every_photo(indexed):
    """No vocabulary: every photo is scored by its matching features, not listed at score 0."""
    db, query, truth, gt, _ = indexed
    _, ans = _query(db, query)
    assert ans["searched"] == "exhaustive"
    scores = {s["path"]: s["score"] for s in ans["similar"]}
    same = [v for p, v in scores.items() if gt["photos"][p]["place"] == truth["place"]]
    others = [v for p, v in scores.items() if gt["photos"][p]["place"] != truth["place"]]
    assert same and others and 0 < min(same) and max(others) < min(same) <= max(same) <= 1


def test_geolocate_in_a_small_collection_has_its_instance_level(indexed):
    """The instance level retrieves the photo's scene: in a collection without a vocabulary
    every photo is checked (it answered by scene descriptors alone)."""
    db, query, truth, _, _ = indexed
    r = subprocess.run([sys.executable, "-m", "placemine", "geolocate", str(query), "--db", str(db), "--json"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    ans = json.loads(r.stdout)
    assert ans["method"] == "instance" and ans["instance"] is not None
    err_km = float(np.asarray(haversine_km(ans["lat_deg"], ans["lon_deg"], truth["lat_deg"], truth["lon_deg"])))
    assert err_km < 0.5


# Modules a query photo's answer never needs: plotting, dataframes, graphs and learning, the
# cluster, the stages that build the index, and pyarrow's compute kernels (0.35 s of a cold
# query when reading the Hamming embedding loaded them); the stage runner with its process
# pool (multiprocessing) and the registry of stage commands; threadpoolctl (its BLAS and
# OpenMP pools have one thread from the start); pyarrow (35-50 ms: the query-time arrays are
# mapped from their files, DuckDB's results fetched as numpy).
NOT_IMPORTED_BY_QUERY = ("pyarrow", "scipy", "sklearn", "networkx", "plotly", "dask", "distributed", "pandas",
                         "matplotlib", "pyarrow.compute", "summarize", "placemine.explore",
                         "placemine.pipeline", "index.ingest", "index.pairs", "sfm.match", "sfm.tracks",
                         "sfm.reconstruct", "sfm.export", "geoloc.stages", "index.stage", "index.executor",
                         "multiprocessing", "concurrent.futures.process", "placemine.registry", "threadpoolctl",
                         "tqdm")


def test_a_query_imports_only_what_it_uses(indexed, tmp_path):
    db, query, _, _, _ = indexed
    db = _with_vocabulary(db, tmp_path)  # the retrieval path: vocabulary, embedding, inverted file
    # the first query writes the query-time arrays beside the database (placemine index would
    # have): the second, measured, maps them
    first = subprocess.run([sys.executable, "-m", "placemine", "query", str(query), "--db", str(db), "--json"],
                           capture_output=True, text=True)
    assert first.returncode == 0, first.stderr[-2000:]
    assert (db.parent / f"{db.name}.query" / "meta.json").is_file()
    code = ("import sys, json\nfrom placemine.cli import main\ntry:\n    main(sys.argv[1:])\n"
            "except SystemExit:\n    pass\nprint(json.dumps(sorted(sys.modules)), file=sys.stderr)")
    r = subprocess.run([sys.executable, "-c", code, "query", str(query), "--db", str(db), "--json"],
                       capture_output=True, text=True)
    ans = json.loads(r.stdout)
    assert ans["pose"] is not None and ans["searched"] == "retrieval"  # it answered in full
    # the photo's words were assigned in the prefetch thread, beside its extraction
    assert ans["seconds"]["prefetched"] and ans["seconds"]["assign"] > 0
    loaded = set(json.loads(r.stderr.strip().splitlines()[-1]))
    assert not [m for m in NOT_IMPORTED_BY_QUERY if m in loaded or any(x.startswith(m + ".") for x in loaded)]
