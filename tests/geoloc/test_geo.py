import json

import numpy as np
import pytest

from geoloc.geo import (
    EARTH_RADIUS_KM,
    MapMarks,
    MeanShift,
    haversine_km,
    map_geojson,
    map_png,
    mean_shift,
    mean_shift_sphere,
    prior_position,
    probability_map,
    scale_vote,
)

CITIES = {"paris": (48.8566, 2.3522), "london": (51.5074, -0.1278), "new_york": (40.7128, -74.0060),
          "los_angeles": (34.0522, -118.2437), "sydney": (-33.8688, 151.2093), "tokyo": (35.6762, 139.6503)}


@pytest.mark.parametrize("a, b, km", [
    ("paris", "london", 343.6),           # published great-circle distances (spherical Earth)
    ("new_york", "los_angeles", 3935.7),
    ("sydney", "tokyo", 7823.3),
    ("london", "new_york", 5570.2),
])
def test_haversine_known_city_distances(a, b, km):
    d = haversine_km(*CITIES[a], *CITIES[b])
    assert d == pytest.approx(km, rel=3e-3)
    assert haversine_km(*CITIES[b], *CITIES[a]) == pytest.approx(d)


def test_haversine_edge_cases_and_broadcasting():
    assert haversine_km(10, 20, 10, 20) == 0
    assert haversine_km(0, 0, 0, 180) == pytest.approx(np.pi * EARTH_RADIUS_KM)
    assert haversine_km(0, 179.9, 0, -179.9) == pytest.approx(22.24, rel=1e-2)  # across the date line
    d = haversine_km(np.zeros((3, 1)), np.zeros((3, 1)), np.zeros((1, 4)), np.arange(4.0)[None])
    assert d.shape == (3, 4)


def planted(rng, centre, n, sigma_km):
    lat = centre[0] + rng.normal(0, sigma_km / 111.2, n)
    lon = centre[1] + rng.normal(0, sigma_km / 111.2 / np.cos(np.radians(centre[0])), n)
    return lat, (lon + 180) % 360 - 180


def test_mean_shift_finds_biggest_planted_cluster():
    rng = np.random.default_rng(0)
    parts = [planted(rng, CITIES["tokyo"], 20, 30), planted(rng, (-17.7, 179.95), 45, 30),  # Fiji, date line
             planted(rng, CITIES["paris"], 30, 30), (rng.uniform(-60, 60, 25), rng.uniform(-180, 180, 25))]
    lat = np.concatenate([p[0] for p in parts])
    lon = np.concatenate([p[1] for p in parts])
    perm = rng.permutation(len(lat))
    mode = mean_shift_sphere(lat[perm], lon[perm], bandwidth_km=200)
    assert haversine_km(mode.lat_deg, mode.lon_deg, -17.7, 179.95) < 25
    assert 40 <= mode.members.sum() <= 50
    assert mode.weight_share == pytest.approx(mode.members.sum() / len(lat))
    # weights can overturn it: make the Paris points heavy
    w = np.ones(len(lat))
    w[65:95] = 5.0
    mode_w = mean_shift_sphere(lat, lon, w, bandwidth_km=200)
    assert haversine_km(mode_w.lat_deg, mode_w.lon_deg, *CITIES["paris"]) < 25


def test_probability_map_png_geojson(tmp_path):
    rng = np.random.default_rng(1)
    lat, lon = planted(rng, CITIES["sydney"], 30, 50)
    p = probability_map(lat, lon, bandwidth_km=200, res_deg=2.0)
    assert p.shape == (90, 180) and p.sum() == pytest.approx(1.0)
    r, c = np.unravel_index(np.argmax(p), p.shape)
    assert haversine_km(90 - 2 * (r + 0.5), -180 + 2 * (c + 0.5), *CITIES["sydney"]) < 250
    png = tmp_path / "m.png"
    map_png(p, str(png), MapMarks(estimate=CITIES["sydney"]))
    assert png.stat().st_size > 1000
    gj = map_geojson(p, {"lat_deg": -33.9, "lon_deg": 151.2, "confidence": 0.5},
                     [{"lat_deg": float(lat[0]), "lon_deg": float(lon[0])}])
    json.dumps(gj)
    roles = [f["properties"]["role"] for f in gj["features"]]
    assert roles[0] == "estimate" and "neighbour" in roles and "cell" in roles
    cells = [f["properties"]["probability"] for f in gj["features"] if f["properties"]["role"] == "cell"]
    assert sum(cells) >= 0.95 - 1e-9


def test_prior_position_is_the_densest_place_of_the_database():
    rng = np.random.default_rng(0)
    paris, ny, tokyo = CITIES["paris"], CITIES["new_york"], CITIES["tokyo"]
    # 30 photos around Paris (within ~10 km), 20 around New York, 5 in Tokyo
    lat = np.concatenate([c[0] + rng.normal(0, 0.05, n) for c, n in ((paris, 30), (ny, 20), (tokyo, 5))])
    lon = np.concatenate([c[1] + rng.normal(0, 0.05, n) for c, n in ((paris, 30), (ny, 20), (tokyo, 5))])
    la, lo = prior_position(lat, lon)
    assert haversine_km(la, lo, *paris) < 25
    # with every photo a voter and a candidate it is the uniform scale vote's winner
    v = scale_vote(lat, lon)
    assert (la, lo) == (lat[v.index], lon[v.index])
    # a sample of candidates still lands in the densest place (every photo votes)
    la2, lo2 = prior_position(lat, lon, max_candidates=10, chunk=7)
    assert haversine_km(la2, lo2, *paris) < 25
    # London's 343 km from Paris count at 750 and 2,500 km: 20 photos in London and 25 in
    # New York put the answer in Europe, though New York is the densest single city
    lat3 = np.concatenate([paris[0] + rng.normal(0, 0.05, 15), CITIES["london"][0] + rng.normal(0, 0.05, 20),
                           ny[0] + rng.normal(0, 0.05, 25)])
    lon3 = np.concatenate([paris[1] + rng.normal(0, 0.05, 15), CITIES["london"][1] + rng.normal(0, 0.05, 20),
                           ny[1] + rng.normal(0, 0.05, 25)])
    la3, lo3 = prior_position(lat3, lon3)
    assert haversine_km(la3, lo3, *CITIES["london"]) < 25
    with pytest.raises(ValueError, match="at least one"):
        prior_position(np.array([]), np.array([]))


def test_one_mean_shift_two_kernels():
    # the same planted clusters: the Gaussian from every point and the flat kernel from grid
    # seeds (the summaries' settings) both find them, heaviest first; weights reorder both
    rng = np.random.default_rng(3)
    parts = [planted(rng, CITIES["tokyo"], 40, 20), planted(rng, (-17.7, 179.95), 25, 20),
             planted(rng, CITIES["paris"], 10, 20)]
    lat = np.concatenate([p[0] for p in parts])
    lon = np.concatenate([p[1] for p in parts])
    truth = np.repeat([0, 1, 2], [40, 25, 10])
    for kernel, seeds, bw in (("gaussian", "points", 100.0), ("flat", "grid", 150.0)):
        m = mean_shift(lat, lon, opts=MeanShift(bandwidth_km=bw, kernel=kernel, seeds=seeds))
        assert len(m.mass) == 3, kernel
        assert list(m.mass) == [40, 25, 10], kernel
        assert np.array_equal(m.labels, truth), kernel
        assert m.share == pytest.approx(m.mass / 75)
        assert haversine_km(m.lat_deg[1], m.lon_deg[1], -17.7, 179.95) < 15, kernel
        w = np.where(truth == 2, 10.0, 1.0)
        mw = mean_shift(lat, lon, w, MeanShift(bandwidth_km=bw, kernel=kernel, seeds=seeds))
        assert np.array_equal(mw.labels == 0, truth == 2) and mw.mass[0] == 100, kernel
    mode = mean_shift_sphere(lat, lon, bandwidth_km=100.0)
    assert np.array_equal(mode.members, truth == 0) and mode.n_modes == 3


def test_mean_shift_names_a_bad_setting():
    with pytest.raises(ValueError, match="kernel must be one of gaussian, flat"):
        MeanShift(kernel="epanechnikov")
    with pytest.raises(ValueError, match="seeds must be"):
        MeanShift(seeds="random")
    with pytest.raises(ValueError, match="bandwidth_km must be > 0"):
        MeanShift(bandwidth_km=0.0)
    with pytest.raises(ValueError, match="finite"):
        mean_shift(np.array([np.nan]), np.zeros(1), opts=MeanShift(kernel="flat", seeds="grid"))


def test_map_png_draws_coastlines_and_labels(tmp_path):
    import cv2

    from geoloc.geo import MapMarks, map_png
    from placemine.explore.html import coastlines_lonlat

    lines = coastlines_lonlat()
    assert len(lines) > 100 and all(ln.shape[1] == 2 for ln in lines)
    allpts = np.concatenate(lines)
    assert allpts[:, 0].min() >= -180 and allpts[:, 0].max() <= 180 and np.abs(allpts[:, 1]).max() <= 90
    prob = np.zeros((90, 180))
    prob[40, 100] = 1.0
    bare, drawn = tmp_path / "bare.png", tmp_path / "drawn.png"
    map_png(prob, str(bare), width_px=720)
    map_png(prob, str(drawn), MapMarks(estimate=(0.5, 20.5), estimate_label="estimate here", title="where"),
            width_px=720, coastlines=lines)
    a, b = cv2.imread(str(bare)).astype(int), cv2.imread(str(drawn)).astype(int)
    light = (np.abs(b - 200).max(-1) <= 12) & ~(np.abs(a - 200).max(-1) <= 12)
    assert light.sum() > 500  # coastlines (anti-aliased: ~870 px at this size)
    assert (b.min(-1) > 220).sum() > (a.min(-1) > 220).sum() + 200  # labels, title, legend
