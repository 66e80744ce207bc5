import json

import numpy as np
import pytest

from geoloc.geo import (
    EARTH_RADIUS_KM,
    haversine_km,
    map_geojson,
    map_png,
    mean_shift_sphere,
    probability_map,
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
    map_png(p, str(png), estimate=CITIES["sydney"])
    assert png.stat().st_size > 1000
    gj = map_geojson(p, {"lat_deg": -33.9, "lon_deg": 151.2, "confidence": 0.5},
                     [{"lat_deg": float(lat[0]), "lon_deg": float(lon[0])}])
    json.dumps(gj)
    roles = [f["properties"]["role"] for f in gj["features"]]
    assert roles[0] == "estimate" and "neighbour" in roles and "cell" in roles
    cells = [f["properties"]["probability"] for f in gj["features"] if f["properties"]["role"] == "cell"]
    assert sum(cells) >= 0.95 - 1e-9
