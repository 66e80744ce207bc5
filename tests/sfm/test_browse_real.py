"""Browsing real photos (issue 34): Strecha's Herz-Jesus-P8 (8 photos along a church front)
and fountain-P11 (11 photos walking around a fountain), ground-truth cameras, indexed at 384
px: related views against the true camera centres, a door annotated on one photo and shown on
the others, a path, the fountain's orbit in its true order. Skips where ``../shared/data`` is
absent."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image

from placemine.cli import cli

SCALE = 0.25  # 1536x1024 -> 384x256
DOOR_0003 = (503, 193, 588, 335)  # the right-hand door in 0003.jpg at 768x512 (picked by eye)


def _gt_camera(path):
    """Centre (3,) and cam_from_world rotation (3, 3) of a Strecha ``.camera`` file."""
    v = np.array(path.read_text().split(), np.float64)
    R_cw = v[12:21].reshape(3, 3)  # camera to world
    return v[21:24], R_cw.T


@pytest.fixture(scope="module")
def herz_jesus(shared_data, tmp_path_factory):
    from index.store import Store
    from placemine.pipeline import run_pipeline

    root = tmp_path_factory.mktemp("strecha")
    photos = root / "photos"
    cams = {}
    for scene in ("Herz-Jesus-P8", "fountain-P11"):
        src = shared_data / "strecha" / scene
        (photos / scene).mkdir(parents=True)
        for p in sorted((src / "images").glob("*.jpg")):
            im = Image.open(p)
            im.resize((round(im.width * SCALE), round(im.height * SCALE)), Image.LANCZOS).save(
                photos / scene / p.name, quality=92)
        cams.update({f"{scene}/{p.name.removesuffix('.camera')}": _gt_camera(p)
                     for p in sorted((src / "gt_cameras").glob("*.camera"))})
    db = root / "pm.duckdb"
    with Store(db) as store:
        run_pipeline(store, str(photos), workers=1, until="orbits")
    return str(db), cams


def _run(*args):
    r = CliRunner().invoke(cli, [*args])
    assert r.exit_code == 0, r.output
    return json.loads(r.output)


HJ = "Herz-Jesus-P8/"


def test_related_views_agree_with_the_true_cameras(herz_jesus):
    db, gt = herz_jesus
    given = right = 0
    for name, (C, R) in gt.items():
        rel = _run("related", name, "--db", db, "--json")
        for side in ("left", "right"):
            for other in rel[side]:
                d = R @ (gt[other][0] - C)
                given += 1
                right += (d[0] > 0) == (side == "right")
    assert given >= 30 and right / given >= 0.9


def test_a_door_annotated_on_one_photo_is_shown_on_the_others(herz_jesus):
    db, gt = herz_jesus
    box = ",".join(f"{v * SCALE * 2:g}" for v in DOOR_0003)  # 768 px picks -> 384 px files
    made = _run("annotate", HJ + "0003.jpg", "--box", box, "--label", "door", "--db", db, "--json")
    assert made["n_points"] >= 3
    shown = {r["photo"]: r for r in _run("annotations", "--db", db, "--json")}
    assert HJ + "0003.jpg" in shown and all(p.startswith(HJ) for p in shown) and len(shown) >= 4  # at 384 px; at 768 px all 8 (bench/README.md)
    w0 = DOOR_0003[2] - DOOR_0003[0]
    for photo, r in shown.items():
        x0, y0, x1, y1 = r["box"]
        assert 0 <= x0 < x1 <= 384 and 0 <= y0 < y1 <= 256
        # the photos stand at about the same distance from the front: the door keeps its size
        assert 0.3 < (x1 - x0) / (w0 * SCALE * 2) < 2.0, photo
    # photos-of names the same photos, the source among them
    hits = {h["photo"] for h in _run("photos-of", HJ + "0003.jpg", "--box", box, "--db", db, "--json")}
    assert HJ + "0003.jpg" in hits and len(hits & set(shown)) >= len(hits) - 1


def test_path_and_orbits_on_real_photos(herz_jesus):
    db, _ = herz_jesus
    path = _run("path", HJ + "0000.jpg", HJ + "0007.jpg", "--db", db, "--json")
    assert path["photos"][0] == HJ + "0000.jpg" and path["photos"][-1] == HJ + "0007.jpg"
    assert all(st["inliers"] >= 50 and st["angle_deg"] <= 45 for st in path["steps"])
    # the fountain's photos circle it (their true axes meet within 1.0-3.4 degrees of one
    # point, 106 degrees of arc): one orbit, in the order they were taken; the walk along
    # the church front is none
    groups = _run("orbits", "--db", db, "--json")
    assert [g["kind"] for g in groups] == ["orbit"]
    photos = groups[0]["photos"]
    assert all(p.startswith("fountain-P11/") for p in photos) and len(photos) >= 9
    assert photos in (sorted(photos), sorted(photos, reverse=True))
