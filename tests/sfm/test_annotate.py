"""Related views, photos-of and annotations on a reconstructed synthetic store, through the
library and the CLI (`placemine related`, `photos-of`, `annotate`, `annotations`)."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from placemine.cli import cli
from sfm.views import RELATIONS


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    from sfm.match import MatchConfig, run_match
    from sfm.reconstruct import ReconstructConfig, run_reconstruct
    from sfm.tracks import run_tracks
    from sfm.views import run_related
    from tests.sfm.conftest import build_store

    path = tmp_path_factory.mktemp("browse") / "browse.duckdb"
    store, gt = build_store(path, n_places=1, n_images=7, n_points=250, seed=3)
    # a photo that no model can register (no features, no pairs)
    store.insert_arrow("images", {"image_id": [99], "path": ["lonely.jpg"], "root": [str(path) + "_photos"],
                                  "content_hash": ["h99"], "bytes": [0], "width": [640], "height": [480],
                                  "lat_deg": [None], "lon_deg": [None], "alt_m": [None], "focal_px": [None]})
    run_match(store, MatchConfig(), workers=1)
    run_tracks(store)
    run_reconstruct(store, ReconstructConfig(camera_sharing="single"), workers=1)
    counts = run_related(store)
    store.close()
    return str(path), gt, counts


def _run(*args):
    return CliRunner().invoke(cli, list(args))


def test_related_json_contract(db):
    path, gt, counts = db
    assert counts["models"] == 1 and counts["relations"] > 0
    r = _run("related", "place0/img000.jpg", "--db", path, "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    assert list(out) == ["photo", *RELATIONS] and out["photo"] == "place0/img000.jpg"
    named = [p for rel in RELATIONS for p in out[rel]]
    assert named and all(p.startswith("place0/img") and p != out["photo"] for p in named)


def test_related_directions_agree_with_true_cameras(db):
    """Every left/right/up/down relation stored has the other true centre on that side."""
    path, gt, _ = db
    from index.store import Store
    from sfm.views import quat_to_rotations, read_related

    with Store(path, read_only=True) as store:
        checked = 0
        for iid, g in gt.items():
            rel = read_related(store, iid)
            R = quat_to_rotations(g["cam_from_world"][:4])[0]
            for name, axis, sign in (("right", 0, 1), ("left", 0, -1), ("down", 1, 1), ("up", 1, -1)):
                for o in rel[name]:
                    # the true centres in the source's true frame (the model's frame may be any
                    # similarity of it: directions within a camera's frame do not change)
                    c_o = -quat_to_rotations(gt[o]["cam_from_world"][:4])[0].T @ gt[o]["cam_from_world"][4:]
                    c_s = -R.T @ g["cam_from_world"][4:]
                    assert sign * (R @ (c_o - c_s))[axis] > 0, (iid, name, o)
                    checked += 1
    assert checked > 0


def test_photos_of_and_annotations(db):
    path, _, _ = db
    r = _run("photos-of", "place0/img000.jpg", "--box", "0,0,640,480", "--db", path, "--json")
    assert r.exit_code == 0, r.output
    hits = json.loads(r.output)
    assert hits and all(set(h) == {"photo", "score", "box", "n_points"} for h in hits)
    assert [h["score"] for h in hits] == sorted((h["score"] for h in hits), reverse=True)
    assert all(0 <= h["box"][0] < h["box"][2] <= 640 and 0 <= h["box"][1] < h["box"][3] <= 480 for h in hits)
    # half the photo holds fewer points than all of it, in every photo that sees them
    half = json.loads(_run("photos-of", "place0/img000.jpg", "--box", "0,0,320,480", "--db", path,
                           "--json").output)
    own_full = next(h for h in hits if h["photo"] == "place0/img000.jpg")
    own_half = next(h for h in half if h["photo"] == "place0/img000.jpg")
    assert own_half["n_points"] < own_full["n_points"] and own_half["box"][2] <= 320.01

    r = _run("annotate", "place0/img000.jpg", "--box", "0,0,320,480", "--label", "left half", "--db", path, "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["n_points"] == own_half["n_points"]
    rows = json.loads(_run("annotations", "--db", path, "--json").output)
    assert rows and all({"photo", "label", "box", "n_points", "source"} <= set(r) for r in rows)
    assert all(r["label"] == "left half" and r["source"] == "place0/img000.jpg" for r in rows)
    assert {r["photo"] for r in rows} == {h["photo"] for h in half}
    one = json.loads(_run("annotations", "--photo", "place0/img003.jpg", "--db", path, "--json").output)
    assert all(r["photo"] == "place0/img003.jpg" for r in one)


def test_annotation_reattaches_after_renumbering_and_says_when_lost(db, tmp_path):
    """A rebuilt model numbers its points anew: the label follows the source's features; when
    they are in no model any more, it says it cannot be placed."""
    import shutil

    from index.store import Store
    from sfm.annotate import annotate, transfers

    path = str(tmp_path / "copy.duckdb")
    shutil.copy(db[0], path)
    with Store(path) as store:
        annotate(store, 1, (0, 0, 640, 240), "top")
        before = {r["image_id"]: r["n_points"] for r in transfers(store) if r["label"] == "top"}
        store.con.execute("UPDATE points3d SET point3d_id = point3d_id + 100000")
        store.con.execute("UPDATE observations SET point3d_id = point3d_id + 100000")
        after = {r["image_id"]: r["n_points"] for r in transfers(store) if r["label"] == "top"}
        assert after == before and len(after) > 1
        store.con.execute("DELETE FROM observations WHERE image_id = 1")
        store.con.execute("DELETE FROM image_poses WHERE image_id = 1")
        store.con.execute("DELETE FROM tracks WHERE image_id = 1")
        lost = [r for r in transfers(store) if r["label"] == "top"]
        assert len(lost) == 1 and lost[0]["image_id"] is None and lost[0]["status"].startswith("cannot be placed")


def test_unregistered_photo_is_one_error_line(db):
    path, _, _ = db
    for args in (("related", "lonely.jpg"), ("photos-of", "lonely.jpg", "--box", "0,0,10,10"),
                 ("annotate", "lonely.jpg", "--box", "0,0,10,10", "--label", "x")):
        r = _run(*args, "--db", path)
        lines = r.output.strip().splitlines()
        assert r.exit_code != 0 and len(lines) == 1 and "not registered" in lines[0], r.output
    r = _run("photos-of", "place0/img000.jpg", "--box", "700,0,800,10", "--db", path)
    assert r.exit_code != 0 and "outside the photo" in r.output
    r = _run("related", "nosuch.jpg", "--db", path)
    assert r.exit_code != 0 and "not a photo of this database" in r.output


def test_path_json_contract(db):
    path, _, _ = db
    r = _run("path", "place0/img000.jpg", "place0/img005.jpg", "--db", path, "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    assert out["photos"][0] == "place0/img000.jpg" and out["photos"][-1] == "place0/img005.jpg"
    assert len(out["steps"]) == len(out["photos"]) - 1
    assert all(s["inliers"] >= 50 and 0 <= s["angle_deg"] <= 45 for s in out["steps"])
    r = _run("path", "place0/img000.jpg", "lonely.jpg", "--db", path)
    assert r.exit_code != 0 and "not registered" in r.output
