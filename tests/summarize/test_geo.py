"""Mean-shift on planted GPS clusters at the landmark and city scales."""

from __future__ import annotations

import numpy as np
import pytest

from summarize.geo import mean_shift_gps, median_position, to_xyz_km


def _offset(lat, lon, east_m, north_m):
    """Small ENU offsets (metres) to degrees."""
    return (lat + np.degrees(north_m / 6371008.8),
            lon + np.degrees(east_m / (6371008.8 * np.cos(np.radians(lat)))))


def _planted(rng, centres, n_each, sigma_m):
    lat, lon, lab = [], [], []
    for k, (la, lo) in enumerate(centres):
        e, n = rng.normal(0, sigma_m, (2, n_each[k]))
        a, b = _offset(la, lo, e, n)
        lat.append(a)
        lon.append(b)
        lab.append(np.full(n_each[k], k))
    return np.concatenate(lat), np.concatenate(lon), np.concatenate(lab)


def _purity(pred, truth):
    tot = 0
    for c in np.unique(pred):
        tot += np.bincount(truth[pred == c]).max()
    return tot / len(pred)


def test_landmarks_found_at_100_m():
    rng = np.random.default_rng(0)
    # four landmarks of one city, 300-900 m apart, 20 m spread; one across the date line
    centres = [(48.8584, 2.2945), (48.8606, 2.3376), (48.8530, 2.3499), (48.8566, 2.3522)]
    lat, lon, lab = _planted(rng, centres, [60, 40, 25, 10], 20.0)
    gc = mean_shift_gps(lat, lon, 0.1)
    assert len(gc.n_photos) == 4
    assert list(gc.n_photos) == [60, 40, 25, 10]  # ordered by size
    assert _purity(gc.labels, lab) == 1.0
    for k, (la, lo) in enumerate(centres):
        d = np.linalg.norm(to_xyz_km([la], [lo]) - to_xyz_km(gc.lat_deg[[k]], gc.lon_deg[[k]])) * 1000
        assert d < 15.0  # 0.75 sigma: the 10-photo landmark's mode is noisy
        assert 10 < gc.radius_m[k] < 40  # median of a 2-D Gaussian radius: 1.18 sigma
    # ... and at the city scale they are one cluster
    city = mean_shift_gps(lat, lon, 50.0)
    assert len(city.n_photos) == 1 and city.n_photos[0] == 135


def test_cities_at_50_km_across_the_date_line_and_noise():
    rng = np.random.default_rng(1)
    centres = [(-17.7, 179.98), (-17.9, -179.9), (35.68, 139.76), (64.1, -21.9)]  # Fiji straddles 180
    lat, lon, lab = _planted(rng, centres[1:], [50, 30, 20], 8000.0)
    fiji_lat, fiji_lon, _ = _planted(rng, centres[:1], [40], 8000.0)
    lat = np.concatenate([fiji_lat, lat])
    lon = np.concatenate([fiji_lon, lon])
    lab = np.concatenate([np.zeros(40, int), lab])  # both Fiji sets are one city, 25 km apart
    lab[lab == 1] = 0
    lon = (lon + 180) % 360 - 180
    gc = mean_shift_gps(lat, lon, 50.0)
    assert len(gc.n_photos) == 3
    assert _purity(gc.labels, lab) == 1.0
    assert gc.n_photos[0] == 90
    # input order does not matter
    perm = rng.permutation(len(lat))
    gp = mean_shift_gps(lat[perm], lon[perm], 50.0)
    assert np.array_equal(gp.labels, gc.labels[perm])
    assert np.allclose(gp.lat_deg, gc.lat_deg)


def test_isolated_photos_are_their_own_clusters_and_edge_cases():
    gc = mean_shift_gps(np.array([10.0, 10.0005, 40.0]), np.array([20.0, 20.0, -3.0]), 0.1)
    assert list(gc.n_photos) == [2, 1]
    assert mean_shift_gps(np.zeros(0), np.zeros(0), 0.1).labels.shape == (0,)
    with pytest.raises(ValueError):
        mean_shift_gps(np.array([np.nan]), np.array([0.0]), 0.1)
    with pytest.raises(ValueError):
        mean_shift_gps(np.array([0.0]), np.array([0.0]), 0.0)


def test_median_position_across_the_date_line():
    la, lo = median_position(np.array([0.0, 0.1, -0.1, np.nan]), np.array([179.9, -179.9, 179.95, 5.0]))
    assert abs(la) < 0.11 and abs(abs(lo) - 180) < 0.1
    assert np.isnan(median_position(np.array([np.nan]), np.array([np.nan]))[0])


def test_ten_thousand_photos_stay_fast():
    import time

    rng = np.random.default_rng(2)
    centres = [(rng.uniform(-60, 60), rng.uniform(-180, 180)) for _ in range(50)]
    lat, lon, lab = _planted(rng, centres, [200] * 50, 30.0)
    t0 = time.perf_counter()
    gc = mean_shift_gps(lat, lon, 0.1)
    assert time.perf_counter() - t0 < 20
    assert len(gc.n_photos) == 50 and _purity(gc.labels, lab) == 1.0
