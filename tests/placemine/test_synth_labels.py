"""`placemine synth --labels`: per-pixel ground / vertical / sky from the scene's geometry."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from index.photofiles import walk_photos
from placemine.synth import SynthConfig, build_scene, generate, texture_detail
from placemine.synth.cameras import camera_center
from placemine.synth.render import PLANE_LABELS, _skyline_deg

CFG = SynthConfig(places=2, per_place=3, regions=2, distractors=1, width=160, height=120, seed=4, labels=True)


@pytest.fixture(scope="module")
def labelled(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth_labels")
    return out, generate(out, CFG, workers=1)


def _ray_cast_label(scene, K, R, t, x: float, y: float) -> int:
    """The class of pixel (x, y) by casting its ray against every plane (no depth buffer)."""
    C = camera_center(np.asarray(R), np.asarray(t))
    d = np.asarray(R).T @ np.linalg.inv(np.asarray(K)) @ np.array([x, y, 1.0])
    best, label = np.inf, None
    for pl in scene.planes:
        den = float(d @ pl.normal)
        if den >= 0 or float((C - pl.origin) @ pl.normal) <= 0:  # parallel, or seen from behind
            continue
        s = float((pl.origin - C) @ pl.normal) / den
        hit = C + s * d
        a, b = float((hit - pl.origin) @ pl.u_axis), float((hit - pl.origin) @ pl.v_axis)
        if s > 0 and 0 <= a <= pl.size_m[0] and 0 <= b <= pl.size_m[1] and s < best:
            best, label = s, PLANE_LABELS[pl.kind]
    if label is not None:
        return label
    el = np.degrees(np.arctan2(d[2], np.hypot(d[0], d[1])))
    if el < 0:
        return 0
    return 1 if el < float(_skyline_deg(scene.style, np.array([np.arctan2(d[0], d[1])]))[0]) else 2


def test_labels_match_ray_casting_the_scene(labelled):
    out, gt = labelled
    rng = np.random.default_rng(0)
    agree = n = 0
    seen = set()
    for rel, rec in gt["photos"].items():
        if rec["place"] is None:
            continue
        lab = np.array(Image.open(out / rec["labels"]))
        assert lab.shape == (CFG.height, CFG.width) and lab.dtype == np.uint8
        assert rec["labels"] == "labels/" + rel[len("images/"):-4] + ".png"
        place = int(rec["place"].split("_p")[1]) * CFG.regions + int(rec["place"][1:].split("_")[0])
        sc = build_scene(CFG.seed, CFG.regions, place, texture_detail(CFG.width))
        for x, y in zip(rng.integers(0, CFG.width, 150), rng.integers(0, CFG.height, 150), strict=True):
            want = _ray_cast_label(sc, rec["K"], rec["R"], rec["t"], float(x), float(y))
            agree += int(lab[y, x] == want)
            n += 1
            seen.add(want)
    # Pixels whose centre lies within a fraction of a pixel of an edge may go either way.
    assert agree / n >= 0.98, agree / n
    assert seen == {0, 1, 2}


def test_a_pixel_above_everything_is_sky_and_below_the_horizon_ground(labelled):
    out, gt = labelled
    n_above = 0
    for rec in gt["photos"].values():
        if rec["place"] is None:
            continue
        K, R = np.asarray(rec["K"]), np.asarray(rec["R"])
        lab = np.array(Image.open(out / rec["labels"]))
        place = int(rec["place"].split("_p")[1]) * CFG.regions + int(rec["place"][1:].split("_")[0])
        sc = build_scene(CFG.seed, CFG.regions, place, texture_detail(CFG.width))
        C = camera_center(R, np.asarray(rec["t"]))
        tops = np.array([c for p in sc.planes if p.kind != "ground" for c in p.corners()])
        el_top = np.degrees(np.arctan2(tops[:, 2] - C[2], np.hypot(tops[:, 0] - C[0], tops[:, 1] - C[1]))).max()
        ys, xs = np.mgrid[0:CFG.height, 0:CFG.width]
        d = np.stack([xs, ys, np.ones_like(xs)], -1).reshape(-1, 3) @ (R.T @ np.linalg.inv(K)).T
        el = np.degrees(np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1]))).reshape(CFG.height, CFG.width)
        # Rays above the highest building corner and the skyline see sky, whatever the pixel.
        above = el > max(el_top, sc.style["skyline_deg"]) + 0.5
        assert (lab[above] == 2).all()
        n_above += int(above.sum())
        assert (lab[el < -0.5] != 2).all()  # no sky below the horizon
        assert (lab[el > 0.5] != 0).all()  # no ground above it (the ground is a plane at z = 0)
    assert n_above > 0


def test_labels_off_by_default_same_photos(labelled, tmp_path):
    out, gt = labelled
    gt2 = generate(tmp_path, SynthConfig(**{**CFG.__dict__, "labels": False}), workers=1)
    assert not (tmp_path / "labels").exists()
    assert "labels" not in gt2["config"] and all("labels" not in r for r in gt2["photos"].values())
    for rel in gt2["photos"]:
        assert (tmp_path / rel).read_bytes() == (out / rel).read_bytes()


def test_distractor_is_all_vertical_and_ingest_skips_labels(labelled):
    out, gt = labelled
    rec = gt["photos"]["images/distractors/0000.jpg"]
    assert (np.array(Image.open(out / rec["labels"])) == 1).all()
    photos, _, _ = walk_photos(str(out), follow_links=False)
    assert photos and all(p.startswith("images/") for p in photos)
    assert json.loads((out / "ground_truth.json").read_text())["config"]["labels"] is True
