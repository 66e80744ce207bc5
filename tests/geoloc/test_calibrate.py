"""The hierarchical answer's level choice and the calibrated 50 % radius (pure cores)."""

from __future__ import annotations

import numpy as np
import pytest

from geoloc.calibrate import (
    KNOW_NOTHING_KM,
    AutoConfig,
    UncertaintyModel,
    choose_scene,
    distinct_places,
    instance_estimate,
)
from geoloc.geo import haversine_km


def test_know_nothing_radius_is_the_median_distance_on_the_sphere():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(200_000, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    lat, lon = np.degrees(np.arcsin(v[:, 2])), np.degrees(np.arctan2(v[:, 1], v[:, 0]))
    d = haversine_km(lat[::2], lon[::2], lat[1::2], lon[1::2])
    assert np.median(d) == pytest.approx(KNOW_NOTHING_KM, rel=0.01)


def test_choose_scene_takes_a_standout_nearest_neighbour():
    cfg = AutoConfig(nn1_ratio=0.8)
    assert choose_scene(np.array([0.2, 1.0, 1.0, 1.1, 1.2]), cfg) == ("1nn", pytest.approx(0.2))
    m, r = choose_scene(np.array([0.95, 1.0, 1.0, 1.1, 1.2]), cfg)
    assert m == "knn" and r == pytest.approx(0.95)
    assert choose_scene(np.array([0.3]), cfg)[0] == "knn"  # one neighbour: no contrast to judge by
    assert choose_scene(np.array([0.2, 1.0, 1.0]), AutoConfig(nn1_ratio=0.0))[0] == "knn"


def test_distinct_places_counts_25km_cells():
    lat = np.array([55.70, 55.7001, 55.71, 64.1, -33.9])
    lon = np.array([13.19, 13.1901, 13.20, -21.9, 151.2])
    assert distinct_places(lat, lon) == 3
    assert distinct_places(np.zeros(0), np.zeros(0)) == 0


def _calibration(n, places, rng):
    """Errors whose scale falls with the evidence (lognormal around 3000 / (1 + 9 e) km)."""
    ev = rng.uniform(0, 1, n)
    err = np.exp(rng.normal(np.log(3000 / (1 + 9 * ev)), 1.0))
    lat = rng.uniform(-60, 60, places)[rng.integers(0, places, n)]
    lon = rng.uniform(-180, 180, places)[rng.integers(0, places, n)]
    return ev, err, lat, lon


def test_uncertainty_is_calibrated_on_held_out_photos():
    rng = np.random.default_rng(1)
    ev, err, lat, lon = _calibration(3000, 800, rng)
    m = UncertaintyModel().fit(np.full(1500, "knn", object), ev[:1500], err[:1500], lat[:1500], lon[:1500])
    radius = np.array([m.predict("knn", e) for e in ev[1500:]])
    share = float(np.mean(err[1500:] <= radius))
    assert 0.45 <= share <= 0.55
    # stronger evidence, smaller radius
    assert m.predict("knn", 0.9) < m.predict("knn", 0.1) / 3


def test_one_cluster_database_gives_large_radii():
    # 8 photos of one street locate each other within a few hundred metres: that says nothing
    # of a photo taken elsewhere, so the radius stays near the know-nothing one
    rng = np.random.default_rng(2)
    lat = 55.7047 + rng.normal(0, 0.001, 8)
    lon = 13.1910 + rng.normal(0, 0.001, 8)
    m = UncertaintyModel().fit(np.full(8, "knn", object), rng.uniform(0.5, 1, 8), rng.uniform(0.05, 0.3, 8),
                               lat, lon)
    assert m.places_ == 1
    assert m.predict("knn", 1.0) > 1000
    assert m.local_median_km("knn", 1.0) < 0.5


def test_uncertainty_without_calibration_of_a_level():
    m = UncertaintyModel().fit(np.array([], object), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0))
    assert m.predict("knn", 0.5) == pytest.approx(KNOW_NOTHING_KM)
    assert m.predict("instance", 50) == 25.0  # the radius the instance answer gathers photos in
    # instance answers calibrate without shrinkage: a verified match shows the query's scene
    one = UncertaintyModel().fit(np.full(20, "instance", object), np.arange(20.0), np.full(20, 0.2),
                                 np.full(20, 55.7), np.full(20, 13.2))
    assert one.predict("instance", 10) == pytest.approx(0.2)


def test_instance_estimate_keeps_the_best_photos_place():
    lat = np.array([48.8867, 48.8866, 40.0])  # two Sacre Coeur photos and a look-alike far away
    lon = np.array([2.3431, 2.3430, -3.0])
    la, lo, ev = instance_estimate(lat, lon, np.array([80.0, 40.0, 30.0]))
    assert haversine_km(la, lo, 48.8867, 2.3431) < 0.05 and ev == 120.0
    with pytest.raises(ValueError):
        instance_estimate(np.zeros(0), np.zeros(0), np.zeros(0))


def test_every_radius_has_the_10_m_floor():
    # calibration photos that agree to 1.8 m (a synthetic collection's exact GPS) still state
    # 10 m, the accuracy of the GPS they come from: geolocate printed 0.0018 km
    from geoloc import RADIUS_FLOOR_KM

    n = 40
    rng = np.random.default_rng(3)
    lat, lon = rng.uniform(-60, 60, n), rng.uniform(-180, 180, n)
    m = UncertaintyModel().fit(np.array(["instance"] * n + ["knn"] * n, object),
                               np.concatenate([np.full(n, 100.0), np.full(n, 1.0)]),
                               np.full(2 * n, 0.0018), np.tile(lat, 2), np.tile(lon, 2))
    assert RADIUS_FLOOR_KM == 0.01
    assert m.predict("instance", 100.0) == pytest.approx(RADIUS_FLOOR_KM)
    assert m.predict("knn", 1.0) >= RADIUS_FLOOR_KM
