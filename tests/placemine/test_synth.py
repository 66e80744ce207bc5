"""The synthetic collection generator: determinism, ground truth, EXIF, geometry, matchability, CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from geoloc.geo import haversine_km
from placemine import synth as S
from placemine.synth import SynthConfig, generate, render, scene

TINY = dict(places=2, per_place=3, regions=2, distractors=1, width=160, height=120, seed=3)


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """2 regions (the second in the S/W quadrant), half the photos with GPS, 3 distractors."""
    out = tmp_path_factory.mktemp("synth_world2")
    cfg = SynthConfig(places=4, per_place=5, regions=2, distractors=3, width=200, height=150,
                      gps_fraction=0.5, seed=5)
    gt = generate(out, cfg, workers=1)
    return out, cfg, gt


# --------------------------------------------------------------------------- determinism


@pytest.mark.parametrize("overlap", [0.0, 0.5])
def test_same_seed_identical_bytes_whatever_the_workers(tmp_path, overlap):
    a, b = tmp_path / "a", tmp_path / "b"
    generate(a, SynthConfig(**TINY, appearance_overlap=overlap), workers=1)
    generate(b, SynthConfig(**TINY, appearance_overlap=overlap), workers=2)
    fa, fb = _files(a), _files(b)
    assert len(fa) == 2 * 3 + 1 + 2  # photos, distractor, ground_truth.json, tags.csv
    assert fa == fb


def test_different_seed_different_photos(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    generate(a, SynthConfig(**TINY), workers=1)
    generate(b, SynthConfig(**{**TINY, "seed": 4}), workers=1)
    fa, fb = _files(a), _files(b)
    assert fa.keys() == fb.keys()
    for k in fa:
        assert fa[k] != fb[k], k


def test_regenerating_replaces_and_foreign_folder_refused(tmp_path):
    out = tmp_path / "c"
    generate(out, SynthConfig(**TINY), workers=1)
    generate(out, SynthConfig(**{**TINY, "places": 1}), workers=1)  # an earlier collection: replaced
    assert sorted(p.name for p in (out / "images").iterdir()) == ["distractors", "r0_p0"]
    foreign = tmp_path / "d"
    foreign.mkdir()
    (foreign / "mine.txt").write_text("x")
    with pytest.raises(ValueError, match="not empty"):
        generate(foreign, SynthConfig(**TINY), workers=1)


@pytest.mark.parametrize("bad", [dict(regions=0), dict(gps_fraction=1.5), dict(width=10),
                                 dict(jpeg_quality=(95, 80)), dict(places=0, distractors=0),
                                 dict(appearance_overlap=1.5), dict(appearance_overlap=-0.1),
                                 dict(viewpoints=-1), dict(viewpoints=13)])
def test_bad_config_rejected(bad, tmp_path):
    with pytest.raises(ValueError):
        generate(tmp_path / "x", SynthConfig(**{**TINY, **bad}))


# --------------------------------------------------------------------------- ground truth


def test_ground_truth_structure(world):
    out, cfg, gt = world
    assert json.loads((out / "ground_truth.json").read_text()) == gt
    assert set(gt) >= {"photos", "places", "regions", "config"}
    assert gt["config"]["seed"] == 5 and gt["config"]["jpeg_quality"] == [80, 95]
    assert len(gt["photos"]) == cfg.places * cfg.per_place + cfg.distractors
    assert set(gt["places"]) == {"r0_p0", "r1_p0", "r0_p1", "r1_p1"}
    for rel, p in gt["photos"].items():
        assert (out / rel).is_file()
        with Image.open(out / rel) as im:
            assert im.size == (cfg.width, cfg.height)
        if p["place"] is None:
            assert rel.startswith("images/distractors/")
            assert p["region"] is None and p["R"] is None and not p["has_gps"]
            continue
        assert rel.startswith(f"images/{p['place']}/") and rel.endswith(".jpg")
        assert gt["places"][p["place"]]["region"] == p["region"]
        K, R, t = np.array(p["K"]), np.array(p["R"]), np.array(p["t"])
        assert K.shape == (3, 3) and R.shape == (3, 3) and t.shape == (3,)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-9) and np.linalg.det(R) == pytest.approx(1.0)
        assert 0.7 * cfg.width <= K[0, 0] <= 1.5 * cfg.width and K[0, 0] == K[1, 1]
        assert K[0, 2] == cfg.width / 2 and K[1, 2] == cfg.height / 2
        assert 0 <= p["viewpoint"] < len(gt["places"][p["place"]]["viewpoints"])
        # The ground-truth GPS is the camera centre, converted from the place's ENU frame.
        pl = gt["places"][p["place"]]
        C = S.camera_center(R, t)
        lla = S.enu_to_geodetic(C, pl["lat_deg"], pl["lon_deg"], pl["alt_m"])
        assert np.allclose(lla, [p["lat_deg"], p["lon_deg"], p["alt_m"]], atol=1e-9)
        assert C[2] > 0.3  # above the ground
    n_place_photos = cfg.places * cfg.per_place
    assert sum(p["has_gps"] for p in gt["photos"].values()) == round(cfg.gps_fraction * n_place_photos)


def test_regions_far_apart_places_near_their_centre(world):
    _, _, gt = world
    c = gt["regions"]
    assert haversine_km(c["0"]["lat_deg"], c["0"]["lon_deg"], c["1"]["lat_deg"], c["1"]["lon_deg"]) > 1000
    for pl in gt["places"].values():
        r = c[str(pl["region"])]
        d = haversine_km(r["lat_deg"], r["lon_deg"], pl["lat_deg"], pl["lon_deg"])
        assert 1 < d < 100
        assert 5 < pl["extent_m"] < 120
    big = S.region_centers(0, 20)
    d = haversine_km(big[:, None, 0], big[:, None, 1], big[None, :, 0], big[None, :, 1])
    assert (d[~np.eye(20, dtype=bool)] > 1000).all()


def test_enu_geodetic_round_trip_and_scale():
    enu = np.array([[0, 0, 0], [1000.0, 0, 0], [0, -2500.0, 30.0], [123.4, 567.8, -9.0]])
    for lat0, lon0 in [(48.8, 2.3), (-33.9, -151.2), (0.5, 179.9)]:
        lla = S.enu_to_geodetic(enu, lat0, lon0, 100.0)
        assert np.allclose(S.geodetic_to_enu(lla, lat0, lon0, 100.0), enu, atol=1e-6)
        # 1 km east is 1 km on the sphere too (to the ellipsoid's ~0.5 % difference).
        assert haversine_km(lat0, lon0, lla[1, 0], lla[1, 1]) == pytest.approx(1.0, rel=6e-3)
        # Going 1 km east along the tangent plane rises above the curved surface by d^2 / 2R.
        assert lla[1, 2] - 100.0 == pytest.approx(1000.0**2 / (2 * 6.371e6), rel=0.02)


# --------------------------------------------------------------------------- EXIF


def _gps_deg(dms, ref) -> float:
    v = float(dms[0]) + float(dms[1]) / 60 + float(dms[2]) / 3600
    return -v if ref in ("S", "W") else v


def test_exif_round_trip(world):
    out, cfg, gt = world
    refs = set()
    for rel, p in gt["photos"].items():
        with Image.open(out / rel) as im:
            ex = im.getexif()
        assert ex[0x010F] == "placemine" and ex[0x0110] == "synthcam" and ex[0x0112] == 1
        e = ex.get_ifd(0x8769)
        assert e[0x9003] == p["taken_at"]
        assert e[0xA210] == 3
        focal_px = float(e[0x920A]) * float(e[0xA20E]) / 10.0
        assert abs(focal_px - p["K"][0][0]) < 0.1
        assert float(e[0xA20F]) == float(e[0xA20E])
        assert e[0xA405] == round(p["K"][0][0] * math.hypot(36, 24) / math.hypot(cfg.width, cfg.height))
        assert (e[0xA002], e[0xA003]) == (cfg.width, cfg.height)
        g = ex.get_ifd(0x8825)
        if not p["has_gps"]:
            assert 2 not in g
            continue
        lat, lon = _gps_deg(g[2], g[1]), _gps_deg(g[4], g[3])
        refs |= {g[1], g[3]}
        alt = float(g[6]) * (-1 if g[5] in (b"\x01", 1) else 1)
        # No noise configured: EXIF equals the exact camera centre (to ~3 mm of DMS rounding).
        assert lat == pytest.approx(p["lat_deg"], abs=1e-7)
        assert lon == pytest.approx(p["lon_deg"], abs=1e-7)
        assert alt == pytest.approx(p["alt_m"], abs=1e-3)
    assert refs == {"N", "S", "E", "W"}


def test_gps_noise_only_in_exif(tmp_path):
    cfg = SynthConfig(**{**TINY, "gps_noise_m": 10.0, "per_place": 6})
    gt = generate(tmp_path / "n", cfg, workers=1)
    errs = []
    for p in gt["photos"].values():
        if not p["has_gps"]:
            continue
        pl = gt["places"][p["place"]]
        exact = S.camera_center(np.array(p["R"]), np.array(p["t"]))
        noisy = S.geodetic_to_enu(np.array([p["exif_lat_deg"], p["exif_lon_deg"], p["exif_alt_m"]]),
                                  pl["lat_deg"], pl["lon_deg"], pl["alt_m"])
        errs.append(noisy - exact)
    errs = np.array(errs)
    assert len(errs) == 12
    rms = float(np.sqrt((errs**2).mean()))
    assert 5.0 < rms < 20.0  # per-axis sigma 10 m


# --------------------------------------------------------------------------- geometry


def _ncc(a: np.ndarray, b: np.ndarray) -> float:
    a = a.astype(np.float64).ravel() - a.mean()
    b = b.astype(np.float64).ravel() - b.mean()
    return float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-9))


def _rectify(img, p, X, u, v, half_m=0.6, n=24):
    """A metric patch of the plane (u, v) centred on X, as seen in photo p."""
    m = 2 * half_m / n
    origin = np.asarray(X) - half_m * np.asarray(u) - half_m * np.asarray(v)
    H = S.plane_homography(p, (origin, u, v), m)
    return cv2.warpPerspective(img, H, (n, n), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)


def test_ground_truth_point_projects_to_same_texture_spot(synth_small):
    gt = S.read_ground_truth(synth_small)
    rng = np.random.default_rng(0)
    place = "r0_p0"
    planes = gt["places"][place]["planes"]
    photos = sorted((k, v) for k, v in gt["photos"].items() if v["place"] == place)
    (ka, a), (kb, b) = photos[0], photos[1]
    X, pi = S.sample_surface_points(planes, 4000, rng, kinds=("facade",), border_m=1.2)
    vis = S.visible_mask(planes, a, X, margin_px=25) & S.visible_mask(planes, b, X, margin_px=25)
    assert vis.sum() >= 20, "the two photos should share visible facade points"
    ia = cv2.imread(str(synth_small / ka), cv2.IMREAD_GRAYSCALE)
    ib = cv2.imread(str(synth_small / kb), cv2.IMREAD_GRAYSCALE)
    same, shifted = [], []
    for j in np.flatnonzero(vis)[:40]:
        u, v = planes[pi[j]]["u_axis"], planes[pi[j]]["v_axis"]
        pa = _rectify(ia, a, X[j], u, v)
        pb = _rectify(ib, b, X[j], u, v)
        if pa.std() < 4 or pb.std() < 4:  # a flat spot says nothing
            continue
        same.append(_ncc(pa, pb))
        shifted.append(_ncc(pa, _rectify(ib, b, X[j] + 0.8 * np.asarray(u), u, v)))
    assert len(same) >= 10
    assert np.median(same) > 0.7
    assert np.median(same) > np.median(shifted) + 0.4


def test_projection_helpers():
    R, t = S.look_at([0, -10, 2], [0, 0, 2])
    K = np.array([[500, 0, 320], [0, 500, 240], [0, 0, 1.0]])
    x = S.project_points(K, R, t, np.array([[0, 0, 2], [1, 0, 2], [0, 0, 3]]))
    assert np.allclose(x, [[320, 240], [370, 240], [320, 190]])  # east is right, up is up
    assert np.allclose(S.camera_center(R, t), [0, -10, 2])
    assert S.camera_depths(R, t, np.array([[0, 0, 2], [0, -20, 2]])).tolist() == pytest.approx([10, -10])


def test_visibility_occlusion_and_back_faces():
    style = S.region_style(0, 0)
    rng = np.random.default_rng(0)
    # A 10 x 8 x 6 m box with its front at y = 0, and a 2 m cube in front of its left half.
    planes = scene._box_faces(rng, style, (-5, 5, 0, 8, 6), detail=0.25)
    planes += scene._box_faces(rng, style, (-4, -2, -6, -4, 2), detail=0.25)
    cam = np.array([0.0, -20.0, 1.0])
    R, t = S.look_at(cam, [0, 0, 1.0])
    K = np.array([[400, 0, 320], [0, 400, 240], [0, 0, 1.0]])
    X = np.array([
        [2.0, 0.0, 1.0],    # on the front, in the open: visible
        [-3.0, 0.0, 1.0],   # on the front, behind the small cube: occluded
        [0.0, 3.0, 1.0],    # inside the box: hidden by its front face
        [0.0, -30.0, 1.0],  # behind the camera
        [-3.0, -6.0, 1.0],  # the small cube's front face: visible
        [5.0, 4.0, 1.0],    # the big box's right side, seen edge-on from (0, -20): hidden
    ])
    def cam(R, t):
        return {"K": K, "R": R, "t": t, "width": 640, "height": 480}

    m = S.visible_mask(planes, cam(R, t), X)
    assert m.tolist() == [True, False, False, False, True, False]
    # From (20, -20) the right side faces the camera.
    R2, t2 = S.look_at([20.0, -20.0, 1.0], [5.0, 4.0, 1.0])
    assert S.visible_mask(planes, cam(R2, t2), X[5:6]).tolist() == [True]
    # From inside the box, looking at the back of its front face: culled.
    R3, t3 = S.look_at([0.0, 2.0, 1.0], [2.0, 0.0, 1.0])
    assert S.visible_mask(planes, cam(R3, t3), X[:1]).tolist() == [False]


def test_no_plane_drawn_behind_the_camera():
    """A camera on a huge ground plane, looking at the horizon: the ground extends behind it.

    Without clipping in 3D, the homography would also paint the part behind the camera,
    mirrored, above the horizon. The sky must stay exactly the background.
    """
    full = S.build_scene(3, 2, 0)
    ground = [p for p in full.planes if p.kind == "ground"]
    scene = S.Scene(place=0, region=0, planes=ground, viewpoints=[], style=full.style,
                    yaw_rad=0.0, extent_m=0.0)
    K = np.array([[300, 0, 160], [0, 300, 120], [0, 0, 1.0]])
    R, t = S.look_at([0, -20, 1.6], [0, 30, 1.6])
    img = S.render_view(scene, (K, R, t), (320, 240))
    bg = render._background(full.style, K, R, 320, 240)
    assert np.array_equal(img[:110], bg[:110])  # above the horizon (row 120): nothing drawn
    assert not np.array_equal(img[140:], bg[140:])  # below it: the ground


# --------------------------------------------------------------------------- matchability


def _sift(path):
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    kp, d = cv2.SIFT_create().detectAndCompute(img, None)
    return np.float32([k.pt for k in kp]), d


def _inliers(fa, fb) -> int:
    (pa, da), (pb, db) = fa, fb
    good = [m[0] for m in cv2.BFMatcher().knnMatch(da, db, k=2)
            if len(m) == 2 and m[0].distance < 0.8 * m[1].distance]
    # One match per feature of b: many-to-one matches make a degenerate F look verified.
    good = list({g.trainIdx: g for g in sorted(good, key=lambda g: -g.distance)}.values())
    if len(good) < 8:
        return 0
    A = pa[[g.queryIdx for g in good]]
    B = pb[[g.trainIdx for g in good]]
    F, mask = cv2.findFundamentalMat(A, B, cv2.FM_RANSAC, 1.5, 0.999)
    # OpenCV 5.1 can return F = None with an uninitialised mask: count nothing then.
    return 0 if F is None or mask is None else int(np.count_nonzero(mask))


def test_sift_matches_within_a_place_not_across(synth_small):
    gt = S.read_ground_truth(synth_small)
    by_place: dict[str, list[str]] = {}
    for k, v in gt["photos"].items():
        by_place.setdefault(v["place"] or "-", []).append(k)
    # Neighbouring views: the two photos of r0_p0 with the closest camera centres.
    ph = by_place["r0_p0"]
    C = np.array([gt["photos"][k]["center_enu"] for k in ph])
    d = np.linalg.norm(C[:, None] - C[None], axis=-1) + np.eye(len(ph)) * 1e9
    i, j = np.unravel_index(np.argmin(d), d.shape)
    feats = {k: _sift(synth_small / k) for k in [ph[i], ph[j], *by_place["r0_p1"][:2], *by_place["-"][:1]]}
    same = _inliers(feats[ph[i]], feats[ph[j]])
    cross = [_inliers(feats[ph[i]], feats[k]) for k in [*by_place["r0_p1"][:2], *by_place["-"][:1]]]
    assert same >= 100, same
    assert max(cross) <= 20, cross


def test_regions_look_alike_inside_and_differ_across(tmp_path):
    """A Lab colour histogram finds the region of a place it has never seen (chance: 1/3)."""
    cfg = SynthConfig(places=6, per_place=4, regions=3, width=96, height=72, seed=0)
    gt = generate(tmp_path / "w", cfg, workers=1)
    feats, labels = [], []
    for k, v in gt["photos"].items():
        lab = cv2.cvtColor(cv2.imread(str(tmp_path / "w" / k)), cv2.COLOR_BGR2LAB)
        h = cv2.calcHist([lab], [0, 1, 2], None, [4, 6, 6], [0, 256, 0, 256, 0, 256]).ravel()
        feats.append(np.sqrt(h / h.sum()))  # Hellinger
        labels.append((v["region"], v["place"]))
    feats = np.array(feats)
    correct = 0
    for a in range(len(feats)):
        others = [b for b in range(len(feats)) if labels[b][1] != labels[a][1]]  # other places only
        nn = min(others, key=lambda b: np.linalg.norm(feats[a] - feats[b]))
        correct += labels[nn][0] == labels[a][0]
    assert correct / len(feats) >= 0.7


# --------------------------------------------------------------------------- appearance overlap


def test_place_style_borrows_whole_groups_from_one_other_region():
    keys = [k for g in S.STYLE_GROUPS.values() for k in g]
    assert sorted(keys) == sorted(S.region_style(0, 0)) and len(keys) == len(set(keys))  # a partition
    regions, n = 4, 400
    for p in range(8):
        style, borrowed = S.place_style(2, regions, p, 0.0)
        assert style == S.region_style(2, p % regions) and borrowed is None
    taken = []
    for p in range(n):
        style, b = S.place_style(2, regions, p, 0.3)
        own, other = S.region_style(2, p % regions), S.region_style(2, b["region"])
        assert b["region"] != p % regions and 0 <= b["region"] < regions
        for g, ks in S.STYLE_GROUPS.items():
            src = other if g in b["groups"] else own
            assert all(style[k] == src[k] for k in ks), (p, g)
        taken.append(len(b["groups"]) / len(S.STYLE_GROUPS))
    assert np.mean(taken) == pytest.approx(0.3, abs=0.03)       # 3,600 Bernoulli(0.3) draws
    other_of = [S.place_style(2, regions, p, 0.3)[1]["region"] for p in range(n)]
    assert np.bincount(other_of, minlength=regions).min() > n / regions * 0.7  # every region lends
    # at 1 a place is entirely the other region's style; a one-region world borrows from outside
    style, b = S.place_style(2, regions, 5, 1.0)
    assert style == S.region_style(2, b["region"]) and len(b["groups"]) == len(S.STYLE_GROUPS)
    assert S.place_style(2, 1, 3, 1.0)[0] == S.region_style(2, 1)


def test_overlap_changes_only_the_places_that_borrow(tmp_path):
    """Places that borrow nothing render the very bytes of a collection made without the option."""
    cfg = dict(places=4, per_place=2, regions=2, distractors=1, width=128, height=96, seed=1)
    groups = [S.place_style(1, 2, p, 0.1)[1]["groups"] for p in range(4)]
    assert any(groups) and not all(groups)     # both kinds of place occur for this seed
    a, b = tmp_path / "a", tmp_path / "b"
    gta = generate(a, SynthConfig(**cfg), workers=1)
    gtb = generate(b, SynthConfig(**cfg, appearance_overlap=0.1), workers=1)
    fa, fb = _files(a / "images"), _files(b / "images")
    assert fa.keys() == fb.keys()
    for rel in fa:
        place = rel.split("/")[0]
        p = None if place == S.DISTRACTOR_DIR else int(place.split("_p")[1]) * 2 + int(place[1])
        assert (fa[rel] == fb[rel]) == (p is None or not groups[p]), rel
    # the ground truth says what was borrowed; the default's ground truth has no trace of the option
    assert "appearance_overlap" not in gta["config"] and gtb["config"]["appearance_overlap"] == 0.1
    assert all("style_borrowed" not in v for v in gta["places"].values())
    assert [gtb["places"][S.place_name(p, 2)]["style_borrowed"]["groups"] for p in range(4)] == groups


def _lab_hist(path) -> np.ndarray:
    lab = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2LAB)
    h = cv2.calcHist([lab], [0, 1, 2], None, [4, 6, 6], [0, 256, 0, 256, 0, 256]).ravel()
    return np.sqrt(h / h.sum())  # Hellinger


def test_overlap_ties_appearance_to_the_style_source_not_the_region(tmp_path):
    """At overlap 1 a place's nearest other place (Lab histograms) shares its style source, not its region."""
    cfg = SynthConfig(places=8, per_place=3, regions=4, width=96, height=72, seed=0, appearance_overlap=1.0)
    gt = generate(tmp_path / "w", cfg, workers=1)
    src = {name: v["style_borrowed"]["region"] for name, v in gt["places"].items()}
    names = sorted(gt["places"])
    mean = np.array([np.mean([_lab_hist(tmp_path / "w" / k) for k, v in gt["photos"].items() if v["place"] == n], 0)
                     for n in names])
    same_src = same_region = pairs = 0
    for i, n in enumerate(names):
        cands = [j for j in range(len(names)) if j != i]
        if not any(src[names[j]] == src[n] for j in cands):
            continue           # no other place has this look: nothing to find
        j = min(cands, key=lambda j: np.linalg.norm(mean[i] - mean[j]))
        pairs += 1
        same_src += src[names[j]] == src[n]
        same_region += gt["places"][names[j]]["region"] == gt["places"][n]["region"]
    assert pairs >= 4
    print(f"\nstyle source shared {same_src}/{pairs}, region shared {same_region}/{pairs}")
    assert same_src / pairs >= 0.75 and same_region / pairs <= 0.25, (same_src, same_region, pairs)


# --------------------------------------------------------------------------- CLI


def _run(argv, capsys):
    from placemine.cli import main

    try:
        main(argv)
        code = 0
    except SystemExit as e:
        code = e.code
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_cli_json_and_summary(tmp_path, capsys):
    out = tmp_path / "c"
    code, stdout, _ = _run(["synth", str(out), "--places", "1", "--per-place", "2", "--regions", "1",
                            "--distractors", "1", "--size", "128x96", "--gps-fraction", "0.5",
                            "--seed", "1", "--workers", "1", "--json"], capsys)
    assert code == 0
    r = json.loads(stdout)
    assert r["photos"] == 3 and r["places"] == 1 and r["with_gps"] == 1 and r["seconds"] > 0
    assert (out / "images" / "r0_p0" / "0001.jpg").is_file()
    code, stdout, _ = _run(["synth", str(out), "--places", "1", "--per-place", "1", "--size", "128x96",
                            "--workers", "1"], capsys)
    assert code == 0
    assert stdout.startswith("wrote 1 photos of 1 places") and len(stdout.strip().splitlines()) == 1
    code, _, _ = _run(["synth", str(out), "--places", "2", "--per-place", "1", "--size", "128x96",
                       "--appearance-overlap", "0.4", "--workers", "1", "--json"], capsys)
    gt = json.loads((out / "ground_truth.json").read_text())
    assert code == 0 and gt["config"]["appearance_overlap"] == 0.4
    assert all("style_borrowed" in v for v in gt["places"].values())


@pytest.mark.parametrize("args", [["--size", "640"], ["--size", "10x10"], ["--places", "-1"],
                                  ["--gps-fraction", "2"], ["--jpeg-quality", "x"],
                                  ["--places", "0", "--distractors", "0"], ["--workers", "0"],
                                  ["--appearance-overlap", "1.2"], ["--viewpoints", "-1"]])
def test_cli_bad_options_one_error_line(args, tmp_path, capsys):
    code, _, err = _run(["synth", str(tmp_path / "o"), *args], capsys)
    assert code not in (0, None)
    assert err.startswith("placemine: error:") and len(err.strip().splitlines()) == 1


def test_cli_refuses_foreign_folder(tmp_path, capsys):
    (tmp_path / "keep.txt").write_text("mine")
    code, _, err = _run(["synth", str(tmp_path), "--places", "1", "--per-place", "1"], capsys)
    assert code == 1 and "not empty" in err
    assert (tmp_path / "keep.txt").read_text() == "mine"


# --------------------------------------------------------------------------- viewpoints, tags


@pytest.fixture(scope="module")
def viewpoint_world(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth_vp")
    cfg = SynthConfig(places=2, per_place=18, regions=2, distractors=4, width=160, height=120,
                      seed=2, viewpoints=3)
    return out, cfg, generate(out, cfg, workers=1)


def test_default_collection_has_no_viewpoints_key(world):
    _, _, gt = world
    assert "viewpoints" not in gt["config"] and "appearance_overlap" not in gt["config"]


def test_viewpoints_are_recorded_and_separated(viewpoint_world):
    """V clusters per place; photos of one viewpoint share far more surface than of two."""
    out, cfg, gt = viewpoint_world
    assert gt["config"]["viewpoints"] == 3
    rng = np.random.default_rng(0)
    for name, pl in gt["places"].items():
        assert len(pl["viewpoints"]) == 3
        assert sum(v["weight"] for v in pl["viewpoints"]) == pytest.approx(1.0)
        photos = [p for p in gt["photos"].values() if p["place"] == name]
        assert {p["viewpoint"] for p in photos} <= {0, 1, 2}
        X, _ = S.sample_surface_points(pl["planes"], 6000, rng, kinds=("facade",), border_m=0.3)
        vis = np.stack([S.visible_mask(pl["planes"], p, X) for p in photos]).astype(float)
        vp = np.array([p["viewpoint"] for p in photos])
        inter = vis @ vis.T
        union = vis.sum(1)[:, None] + vis.sum(1)[None, :] - inter
        iou = inter / np.maximum(union, 1)
        same = vp[:, None] == vp[None, :]
        off = ~np.eye(len(vp), dtype=bool)
        within, across = np.median(iou[same & off]), np.median(iou[~same])
        print(f"{name}: median IoU of visible facade within a viewpoint {within:.2f}, across {across:.2f}")
        assert within > 0.3 and across < 0.5 * within
        # The viewpoints look at different parts: their targets are far apart along the front.
        tg = np.array([v["target_enu"] for v in pl["viewpoints"]])
        assert np.min(np.linalg.norm(tg[:, None] - tg[None], axis=2)[~np.eye(3, dtype=bool)]) > 4.0


def test_viewpoints_do_not_change_the_places(viewpoint_world, tmp_path):
    """Same geometry, GPS and textures as without the option; only the cameras move."""
    _, cfg, gt = viewpoint_world
    plain = generate(tmp_path / "p", SynthConfig(**{**cfg.__dict__, "viewpoints": 0}), workers=1)
    for name, pl in gt["places"].items():
        assert pl["planes"] == plain["places"][name]["planes"]
        assert pl["lat_deg"] == plain["places"][name]["lat_deg"]


def _read_tags(out):
    import csv

    with open(out / S.TAGS_CSV, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {r["path"]: [t for t in r["tags"].replace(",", " ").split() if t] for r in rows}


def test_tags_csv_names_places(viewpoint_world):
    out, cfg, gt = viewpoint_world
    tags = _read_tags(out)
    assert set(tags) == set(gt["photos"])
    places = set(gt["places"])
    for name in places:
        photos = [p for p, r in gt["photos"].items() if r["place"] == name]
        share = np.mean([name in tags[p] for p in photos])
        assert 0.4 < share < 0.95  # often, not always (TAG_PLACE_P = 0.7)
    for p, r in gt["photos"].items():
        if r["place"] is None:
            assert set(tags[p]) <= set(S.GENERIC_TAGS)
        else:
            assert 1 <= len(set(tags[p]) & set(S.GENERIC_TAGS)) <= 3
    raw = (out / S.TAGS_CSV).read_text()
    assert raw.startswith("path,tags\n") and '","' not in raw


def test_tags_are_deterministic(tmp_path):
    a = generate(tmp_path / "a", SynthConfig(**TINY), workers=1)
    generate(tmp_path / "b", SynthConfig(**TINY), workers=2)
    assert (tmp_path / "a" / S.TAGS_CSV).read_bytes() == (tmp_path / "b" / S.TAGS_CSV).read_bytes()
    assert [p for p, _ in S.synth_tags(SynthConfig(**TINY), a["photos"])] == list(a["photos"])


def test_cli_viewpoints(tmp_path, capsys):
    out = tmp_path / "v"
    code, stdout, _ = _run(["synth", str(out), "--places", "1", "--per-place", "6", "--size", "128x96",
                            "--viewpoints", "2", "--workers", "1", "--json"], capsys)
    assert code == 0 and json.loads(stdout)["tags_csv"].endswith("tags.csv")
    gt = json.loads((out / "ground_truth.json").read_text())
    assert gt["config"]["viewpoints"] == 2 and len(gt["places"]["r0_p0"]["viewpoints"]) == 2


@pytest.mark.bench
def test_bench_200_photos_under_30_s(tmp_path):
    """The issue's budget: 200 photos at 640x480 in under 30 s on 2 cores."""
    import time

    t0 = time.perf_counter()
    gt = generate(tmp_path / "s200", SynthConfig(places=10, per_place=20, regions=3), workers=2)
    seconds = time.perf_counter() - t0
    print(f"synth: {len(gt['photos'])} photos at 640x480 in {seconds:.1f} s")
    assert len(gt["photos"]) == 200
    assert seconds < 30


def test_exif_focal_fraction_removes_the_focal_of_an_exact_share(tmp_path):
    from index.photofiles import probe_bytes

    a, b = tmp_path / "a", tmp_path / "b"
    generate(a, SynthConfig(**TINY), workers=1)
    gt = generate(b, SynthConfig(**TINY, exif_focal_fraction=0.5), workers=1)
    kept = {rel: p["exif_focal"] for rel, p in gt["photos"].items()}
    assert sum(kept.values()) == round(0.5 * len(kept))  # 7 photos: 4 keep it
    fa, fb = _files(a), _files(b)
    for rel, keep in kept.items():
        got = probe_bytes(fb[rel])
        assert (got["focal_px"] is not None) == keep, rel
        if keep:
            assert got["focal_px"] == pytest.approx(gt["photos"][rel]["focal_px"], rel=1e-3)
            assert fa[rel] == fb[rel]  # nothing else changes
        with Image.open(b / rel) as im:  # the pixels never change
            assert np.array_equal(np.asarray(im), np.asarray(Image.open(a / rel)))
        assert gt["photos"][rel]["K"][0][0] == gt["photos"][rel]["focal_px"]  # the truth stays
    assert gt["config"]["exif_focal_fraction"] == 0.5
    default = json.loads(fa["ground_truth.json"])
    assert "exif_focal_fraction" not in default["config"]
    assert all("exif_focal" not in p for p in default["photos"].values())
    with pytest.raises(ValueError, match="exif_focal_fraction"):
        SynthConfig(**TINY, exif_focal_fraction=1.5).validate()
