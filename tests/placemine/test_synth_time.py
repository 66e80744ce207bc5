"""Synthetic time (placemine.synth.time): dates over a span, daylight and seasons, lasting
changes, events, transients -- and the collections made without them left as they were."""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from placemine.synth import SynthConfig, generate, render, scene
from placemine.synth import time as st
from tests.placemine.test_synth import _run

TINY = dict(places=2, per_place=3, regions=2, distractors=1, width=160, height=120, seed=3)
SPAN = "2015-01-01:2016-12-31"
TIMED = dict(places=2, per_place=10, regions=2, distractors=1, width=160, height=120, seed=11,
             time_span=SPAN, lasting_changes=2, events=1, transients=0.4, transient_truth=True)


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def timed_world(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth_time")
    cfg = SynthConfig(**TIMED)
    return out, cfg, generate(out, cfg, workers=1)


def test_without_the_options_the_time_module_is_never_called(tmp_path, monkeypatch):
    """The default collection's bytes cannot depend on the time code: it is not run."""
    a = tmp_path / "a"
    generate(a, SynthConfig(**TINY), workers=1)

    def boom(*args, **kwargs):
        raise AssertionError("time code called without a time option")

    for name in ("render_timed", "place_time", "finish_both", "add_event_tags", "distractor_moment"):
        monkeypatch.setattr(st, name, boom)
    b = tmp_path / "b"
    generate(b, SynthConfig(**TINY, time_span="", lasting_changes=0, events=0, transients=0.0), workers=1)
    assert _files(a) == _files(b)
    gt = json.loads((b / "ground_truth.json").read_text())
    assert not {"time_span", "events", "transients"} & set(gt["config"])
    assert all("kind" not in p and "changes" not in p for p in gt["places"].values())
    assert all("transients" not in p and "photographer" not in p for p in gt["photos"].values())


def test_dates_follow_the_span_and_reach_exif_and_ingest(timed_world, tmp_path):
    from index.images import read_images
    from index.ingest import run_ingest
    from index.store import Store

    out, cfg, gt = timed_world
    lo, hi = st.span_dates(SPAN)
    for rec in gt["photos"].values():
        when = dt.datetime.strptime(rec["taken_at"], "%Y:%m:%d %H:%M:%S")
        assert lo <= when.date() <= hi
    with Store(tmp_path / "db.duckdb") as s:
        run_ingest(s, out, workers=1)
        imgs = read_images(s)
        models = dict(s.con.execute("SELECT path, model FROM images").fetchall())
    stored = {p: t for p, t in zip(imgs["path"], imgs["taken_at"], strict=True)}
    assert len(stored) == len(gt["photos"])  # clean twins and masks are not ingested
    for rel, rec in gt["photos"].items():
        assert str(stored[rel])[:19] == dt.datetime.strptime(rec["taken_at"], "%Y:%m:%d %H:%M:%S").isoformat()
        if rec["place"] is not None:
            assert models[rel] == rec["camera_model"] == st.camera_model(rec["photographer"])


def test_places_kind_event_window_and_changes(timed_world):
    _, cfg, gt = timed_world
    kinds = {n: p["kind"] for n, p in gt["places"].items()}
    assert sorted(kinds.values()) == ["event", "object"]
    lo, hi = st.span_dates(SPAN)
    for name, place in gt["places"].items():
        photos = [r for r in gt["photos"].values() if r["place"] == name]
        days = [dt.datetime.strptime(r["taken_at"], "%Y:%m:%d %H:%M:%S").date() for r in photos]
        assert len(place["changes"]) == cfg.lasting_changes
        for i, ch in enumerate(place["changes"]):
            date = dt.date.fromisoformat(ch["date"])
            assert lo < date < hi and ch["kind"] in ("added", "repainted")
            assert np.asarray(ch["corners_enu"]).shape == ((8, 3) if ch["kind"] == "added" else (4, 3))
            for r, d in zip(photos, days, strict=True):
                assert (i in r["changes_shown"]) == (d >= date)
        if place["kind"] == "event":
            ev = place["event"]
            start, end = dt.date.fromisoformat(ev["start"]), dt.date.fromisoformat(ev["end"])
            assert 1 <= ev["days"] == (end - start).days + 1 <= 3
            inside = [start <= d <= end for d in days]
            assert [r["event_objects"] for r in photos] == inside
            assert np.mean(inside) >= 0.6  # 80-95 % drawn, 10 photos
            assert ev["word"] in st.EVENT_WORDS and ev["objects"]
        else:
            assert "event" not in place and all("event_objects" not in r for r in photos)
            assert len(set(days)) >= 2


def test_event_photos_carry_the_event_word_in_tags(timed_world):
    import csv

    out, _, gt = timed_world
    rows = {r["path"]: r["tags"] for r in csv.DictReader(open(out / "tags.csv", encoding="utf-8"))}
    ev = next(p for p in gt["places"].values() if p["kind"] == "event")
    during = [rel for rel, r in gt["photos"].items() if r.get("event_objects")]
    tagged = [rel for rel in rows if ev["event"]["word"] in rows[rel]]
    assert tagged and set(tagged) <= set(during)


def test_transients_exact_share_masks_and_clean_twins(timed_world):
    out, cfg, gt = timed_world
    place_photos = {rel: r for rel, r in gt["photos"].items() if r["place"] is not None}
    occluded = [rel for rel, r in place_photos.items() if r["transients"]]
    assert len(occluded) == round(cfg.transients * len(place_photos))
    for rel in occluded:
        rec = gt["photos"][rel]
        mask = np.asarray(Image.open(out / rec["transient_mask"])) > 0
        photo = np.asarray(Image.open(out / rel), np.float32)
        clean = np.asarray(Image.open(out / rec["clean"]), np.float32)
        assert mask.any()
        ys, xs = np.nonzero(mask)
        boxes = np.array([o["bbox_px"] for o in rec["transients"]])
        assert xs.min() == boxes[:, 0].min() and ys.max() == boxes[:, 3].max()
        diff = np.abs(photo - clean).mean(2)
        # outside the occluders only JPEG noise separates the photo from its twin
        assert diff[mask].mean() > 3 * diff[~mask].mean()
    assert all("clean" not in r for rel, r in place_photos.items() if rel not in occluded)


def _camera(sc):
    from placemine.synth.cameras import look_at

    vp = sc.viewpoints[0]
    R, t = look_at(vp["center"], vp["target"])
    K = np.array([[120.0, 0, 80], [0, 120.0, 60], [0, 0, 1]])
    return K, R, t


@pytest.mark.parametrize("kind", ["added", "repainted"])
def test_a_lasting_change_shows_only_from_its_date_and_where_it_is(kind):
    from placemine.synth.cameras import project_points

    cfg = SynthConfig(places=6, per_place=4, width=160, height=120, seed=2, time_span=SPAN, lasting_changes=2)
    for p in range(cfg.places):
        sc = scene.build_scene(cfg.seed, cfg.regions, p, 0.5)
        pt = st.place_time(cfg, sc, 45.0)
        hits = [c for c in pt.changes if c.kind == kind]
        if hits:
            break
    ch = hits[0]
    K, R, t = _camera(sc)
    day = dt.timedelta(days=1)
    before, shown_b, _ = st.scene_at(sc, pt, ch.date - day)
    after, shown_a, _ = st.scene_at(sc, pt, ch.date)
    assert pt.changes.index(ch) in shown_a and pt.changes.index(ch) not in shown_b
    a = render.render_view(before, (K, R, t), (160, 120))
    b = render.render_view(after, (K, R, t), (160, 120))
    changed = np.abs(a - b).mean(2) > 10
    assert changed.sum() > 100
    import cv2

    region = np.zeros((120, 160), np.uint8)
    uv = project_points(K, R, t, np.asarray(ch.corners_enu))
    cv2.fillConvexPoly(region, cv2.convexHull(np.round(uv).astype(np.int32)), 1)
    # every changed pixel lies in the change's projected region (later changes aside)
    others = [c for c in pt.changes[pt.changes.index(ch) + 1:] if c.date == ch.date]
    if not others:
        assert changed[region == 0].sum() <= 0.02 * changed.sum()


def test_sun_and_seasons():
    assert st.sun_elevation_deg(0.0, 80, 12.0) == pytest.approx(90.0, abs=2.0)  # equinox, equator, noon
    assert st.sun_elevation_deg(50.0, 172, 12.0) == pytest.approx(63.4, abs=1.0)  # June solstice
    assert st.sun_elevation_deg(50.0, 172, 0.0) < 0
    rise, sset = st.daylight_hours(50.0, 172)
    assert 3.5 < rise < 4.5 and sset == pytest.approx(24 - rise)
    veg_jul, snow_jul = st.season_look(55.0, 196)
    veg_jan, snow_jan = st.season_look(55.0, 20)
    assert snow_jul == 0 and snow_jan == pytest.approx(1.0)
    assert veg_jul[1] > veg_jul[0] and veg_jan[1] < veg_jul[1]  # green in July, not in January
    assert st.season_look(-55.0, 20)[1] == 0  # southern summer
    assert st.season_look(10.0, 20)[1] == 0  # no snow near the equator


def test_dusk_is_darker_and_warmer_than_noon():
    sc = scene.build_scene(3, 2, 0, 0.5)
    K, R, t = _camera(sc)
    labels = np.empty((120, 160), np.uint8)
    planes = np.empty((120, 160), np.int16)
    img = render.render_view(sc, (K, R, t), (160, 120), labels_out=labels, planes_out=planes)
    assert (planes >= 0).any() and (planes[labels == render.LABEL_SKY] == -1).all()
    noon, look_n = st.apply_time_look(img, labels, planes, sc, 40.0, dt.datetime(2015, 6, 21, 12, 0))
    dusk, look_d = st.apply_time_look(img, labels, planes, sc, 40.0, dt.datetime(2015, 6, 21, 19, 40))
    assert look_n["sun_elevation_deg"] > 60 and look_d["sun_elevation_deg"] < 5
    scene_px = labels != render.LABEL_SKY
    assert dusk[scene_px].mean() < 0.8 * noon[scene_px].mean()
    rn, gn, bn = noon[scene_px].mean(0)
    rd, gd, bd = dusk[scene_px].mean(0)
    assert rd / bd > 1.15 * rn / bn


@pytest.mark.parametrize("bad, msg", [
    (dict(time_span="2015-13-01:2016-01-01"), "time_span"),
    (dict(time_span="2016-01-01:2015-01-01"), "end after"),
    (dict(events=1), "need a time_span"),
    (dict(lasting_changes=1), "need a time_span"),
    (dict(events=5, time_span=SPAN), "events must be"),
    (dict(transients=1.5), "transients"),
    (dict(transient_truth=True), "transient_truth needs"),
    (dict(events=1, time_span="2015-01-01:2015-01-03"), "at least 7 days"),
])
def test_bad_time_options_rejected(bad, msg):
    with pytest.raises(ValueError, match=msg):
        SynthConfig(**{**TINY, **bad}).validate()


def test_cli_time_options(tmp_path, capsys):
    out = tmp_path / "c"
    code, _, _ = _run(["synth", str(out), "--places", "2", "--per-place", "4", "--size", "96x64", "--workers",
                       "1", "--time-span", SPAN, "--events", "1", "--lasting-changes", "1", "--transients", "0.5",
                       "--json"], capsys)
    assert code == 0
    gt = json.loads((out / "ground_truth.json").read_text())
    assert gt["config"]["time_span"] == SPAN and gt["config"]["events"] == 1
    assert sum(p["kind"] == "event" for p in gt["places"].values()) == 1
    for args in (["--events", "1"], ["--time-span", "2015"]):
        code, _, err = _run(["synth", str(tmp_path / "d"), *args], capsys)
        assert code not in (0, None) and "time_span" in err
        assert err.startswith("placemine: error:") and len(err.strip().splitlines()) == 1


def test_a_second_repaint_of_a_facade_keeps_the_first():
    """Two repaints of one facade: after both, the first's texels outside the second's
    rectangle stay repainted (the second's texture was made from the unpainted facade)."""
    from placemine.synth.changes import repainted_facade

    sc = scene.build_scene(2, 1, 0, 0.1)
    made = []
    for k in range(200):
        i, pyr, corners = repainted_facade(np.random.default_rng([7, k]), sc)
        if not made or i == made[0][0]:
            made.append((i, pyr, corners))
        if len(made) == 2 and (made[0][1][0] != made[1][1][0]).any():
            break
    assert len(made) == 2
    first, second = (st.Change(dt.date(2015, m, 1), "repainted", c, plane_index=i, pyramid=p)
                     for m, (i, p, c) in zip((3, 6), made, strict=True))
    pt = st.PlaceTime("object", (), (), (first, second))
    tex = st._variant(sc, pt, (0, 1), False).planes[first.plane_index].pyramid[0]
    orig = sc.planes[first.plane_index].pyramid[0]
    by_second = np.any(second.pyramid[0] != orig, axis=-1)
    only_first = np.any(first.pyramid[0] != orig, axis=-1) & ~by_second
    assert only_first.sum() > 100
    assert (tex[only_first] == first.pyramid[0][only_first]).all()
    assert (tex[by_second] == second.pyramid[0][by_second]).all()
