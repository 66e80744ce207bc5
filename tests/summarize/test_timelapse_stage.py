"""`placemine timelapse` on an indexed collection: a synthetic webcam (one fixed spot, no
model) and a synthetic place photographed from around one viewpoint (a model)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest


@pytest.fixture(scope="module")
def indexed(tmp_path_factory):
    from index.store import Store
    from placemine.pipeline import run_pipeline
    from placemine.synth import SynthConfig, generate
    from placemine.synth.fixed_spot import FixedSpotConfig, generate_fixed_spot

    base = tmp_path_factory.mktemp("timelapse")
    cam = generate_fixed_spot(base / "cam", FixedSpotConfig(photos=8, width=320, height=240, seed=3))
    place = generate(base / "place", SynthConfig(places=1, per_place=10, regions=1, width=320, height=240,
                                                 seed=5, viewpoints=1), workers=1)
    photos = base / "photos"
    shutil.copytree(base / "cam" / "images", photos)
    shutil.copytree(base / "place" / "images", photos, dirs_exist_ok=True)
    db = base / "pm.duckdb"
    with Store(db) as store:
        run_pipeline(store, str(photos), skip={"describe", "vanishing-points", "related"}, workers=1)
    return db, cam, place, base


def _place_of(store, prefix: str) -> int:
    from index.images import read_images
    from summarize.readers import read_view_clusters

    vc = read_view_clusters(store)
    im = read_images(store, vc["image_id"].tolist(), ["path"])
    comp = dict(zip(vc["image_id"].tolist(), vc["component_id"].tolist(), strict=True))
    got = {comp[int(i)] for i, p in zip(im["image_id"], im["path"], strict=True) if str(p).startswith(prefix)}
    assert len(got) == 1, got
    return got.pop()


def test_a_fixed_spot_is_one_cluster_aligned_by_homographies(indexed):
    from index.images import read_images
    from index.store import Store
    from sfm.readers import read_registrations
    from summarize.timelapse import TimelapseConfig
    from summarize.timelapse_stage import plan_clusters

    db, cam, _, _ = indexed
    with Store(db, read_only=True) as store:
        c = _place_of(store, "webcam/")
        plans = plan_clusters(store, TimelapseConfig(), [c])
        paths = dict(zip(*(lambda r: (r["image_id"].tolist(), r["path"].tolist()))(read_images(store, None, ["path"])),
                         strict=True))
        regs = read_registrations(store)
    # no model (a fixed spot has no parallax), yet every photo is a frame
    assert not set(regs["image_id"].tolist()) & {i for i, p in paths.items() if p.startswith("webcam/")}
    assert len(plans) == 1 and plans[0].fixed_spot
    plan = plans[0]
    assert len(plan.frames) == 8 and plan.skipped == {"undated": 0, "unaligned": 0}
    taken = [t for _, t, _ in plan.frames]
    assert taken == sorted(taken)
    # each warp is the true homography reference -> photo (view_to_photo of both), to a pixel
    truth = {p: np.array(v["view_to_photo"]) for p, v in cam["photos"].items()}
    M_ref = truth["images/" + paths[plan.reference]]
    corners = np.array([[20.0, 20.0], [300.0, 20.0], [300.0, 220.0], [20.0, 220.0], [160.0, 120.0]])
    for image_id, _, warp in plan.frames:
        assert warp.method in ("identity", "homography")
        H_true = truth["images/" + paths[image_id]] @ np.linalg.inv(M_ref)
        q = np.c_[corners, np.ones(5)]
        a, b = q @ warp.H.T, q @ H_true.T
        err = np.linalg.norm(a[:, :2] / a[:, 2:] - b[:, :2] / b[:, 2:], axis=1)
        assert err.max() < 1.0, (image_id, err)
        assert warp.residual_px < 1.0


def test_the_command_writes_frames_video_tables_and_json(indexed, tmp_path, capsys):
    from PIL import Image

    from index.store import Store
    from placemine.cli import main
    from summarize.readers import read_timelapses

    db, _, _, _ = indexed
    out = tmp_path / "tl"
    main(["timelapse", "--db", str(db), "--out", str(out), "--min-photos", "5", "--fps", "6", "--json"])
    cap = capsys.readouterr()
    got = json.loads(cap.out)
    with Store(db, read_only=True) as store:
        cam = _place_of(store, "webcam/")
        stored = read_timelapses(store)
    assert [t["place"] for t in got] == [t["place"] for t in stored] and cam in [t["place"] for t in got]
    for t in got:
        assert set(t) >= {"place", "view_cluster", "reference", "video", "frames"}
        assert len(t["frames"]) >= 5
        taken = [f["taken"] for f in t["frames"]]
        assert taken == sorted(taken)
        for f in t["frames"]:
            assert set(f) >= {"photo", "taken", "file", "residual_px"}
            assert Image.open(f["file"]).size == Image.open(t["frames"][0]["file"]).size
        with Image.open(t["video"]) as v:
            # libwebp shows a frame equal to the one before as a longer frame (filtered
            # frames with the same window are equal): it lasts as long as the frames do
            ms = []
            for k in range(v.n_frames):
                v.seek(k)
                v.load()
                ms.append(v.info["duration"])
            assert v.format == "WEBP" and sum(ms) == len(t["frames"]) * round(1000 / 6.0)
    webcam = next(t for t in got if t["place"] == cam)
    assert len(webcam["frames"]) == 8 and max(f["residual_px"] for f in webcam["frames"]) < 1.0
    # the place with a model: its frames warped through the points they share with the reference
    modelled = [t for t in stored if t["place"] != cam]
    for t in modelled:
        assert {f["warp"] for f in t["frames"]} <= {"identity", "homography", "piecewise-affine"}
        assert np.median([f["residual_px"] for f in t["frames"] if f["warp"] != "identity"]) < 3.0
    # a rerun replaces the time-lapses, it does not add to them
    main(["timelapse", "--db", str(db), "--out", str(out), "--min-photos", "5", "--json"])
    capsys.readouterr()
    with Store(db, read_only=True) as store:
        again = read_timelapses(store)
        assert store.count("timelapse_frames") == sum(len(t["frames"]) for t in again)
    assert [(t["place"], t["view_cluster"], t["n_frames"]) for t in again] == \
        [(t["place"], t["view_cluster"], t["n_frames"]) for t in stored]


def test_too_few_dated_photos_are_said_plainly(indexed, tmp_path, capsys):
    from placemine.cli import main

    db, _, _, _ = indexed
    main(["timelapse", "--db", str(db), "--out", str(tmp_path / "x"), "--min-photos", "50"])
    text = capsys.readouterr()
    assert "too few dated registered photos" in text.out and "at least 50 needed" in text.out
    main(["timelapse", "--db", str(db), "--out", str(tmp_path / "x"), "--min-photos", "50", "--json"])
    cap = capsys.readouterr()
    assert json.loads(cap.out) == [] and "too few dated registered photos" in cap.err
    from index.store import Store

    with Store(db, read_only=True) as store:
        cam = _place_of(store, "webcam/")
    with pytest.raises(SystemExit) as e:
        main(["timelapse", "--db", str(db), "--out", str(tmp_path / "x"), "--place", str(cam), "--min-photos", "50"])
    cap = capsys.readouterr()
    assert e.value.code != 0
    assert f"place {cam}" in cap.err and "too few dated registered photos" in cap.err and "at least 50" in cap.err
