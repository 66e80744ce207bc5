"""Geolocation end to end: a synthetic world with whole places held out, and real Lund photos."""

import json
import shutil

import numpy as np
import pytest

from geoloc.knn import IndexConfig
from geoloc.locate import LocateConfig
from geoloc.stages import (
    DescribeConfig,
    GeolocConfig,
    evaluate_split,
    read_geo_database,
    run_describe,
)
from index.store import Store


@pytest.fixture(scope="module")
def world8(tmp_path_factory):
    """8 regions x 3 places x 5 photos (192x144) from placemine.synth, ingested with EXIF GPS and
    described; place 0 of every region is held out. Returns (database, queries)."""
    synth = pytest.importorskip("placemine.synth")
    ingest = pytest.importorskip("index.ingest")
    root = tmp_path_factory.mktemp("world8")
    synth.generate(root, synth.SynthConfig(places=24, per_place=5, regions=8, distractors=0, width=192,
                                           height=144, gps_fraction=1.0, seed=5))
    store = Store(root / "w.duckdb")
    ingest.run_ingest(store, root, workers=1)
    run_describe(store, DescribeConfig(), workers=2)
    gt = json.loads((root / "ground_truth.json").read_text())
    im = store.query_df("SELECT image_id, path FROM images")
    place = {int(i): gt["photos"][p]["place"] for i, p in zip(im["image_id"], im["path"], strict=True)}
    full = read_geo_database(store)
    store.close()
    is_q = np.array([place[int(i)].endswith("_p0") for i in full.image_ids])
    return full.subset(~is_q), full.subset(is_q)


def test_knn_beats_chance_5x_on_unseen_places_of_synth_world(world8):
    db, q = world8
    assert len(db) == 80 and len(q) == 40
    rep, err = evaluate_split(db, q, GeolocConfig(IndexConfig(), LocateConfig(k=120, weighting="uniform")))
    knn, nn1, chance = (rep["within_km"][m]["750"] for m in ("knn", "1nn", "chance"))
    print(f"\nsynth 8 regions, within 750 km: kNN {knn:.1f} %, 1-NN {nn1:.1f} %, chance {chance:.1f} %")
    assert chance == pytest.approx(12.5, abs=0.5)   # 8 balanced regions > 1,000 km apart
    assert knn >= 5 * chance
    # placemine.synth's regions are so distinct that 1-NN is already right ~90 % of the time;
    # the voting must not lose to it there (it beats it where single matches are noisy, below)
    assert knn >= nn1


def test_knn_voting_beats_1nn_where_single_matches_are_noisy(make_noisy_world):
    # tiny image + Lab only, so five worlds stay cheap; this tests the estimator, not Gist
    kinds = ("tiny", "lab")
    hits = {"knn": [], "1nn": [], "chance": []}
    for seed in range(5):    # five worlds, all counted
        full, place = make_noisy_world(seed, kinds=kinds)
        q = place == 0       # whole places held out
        rep, _ = evaluate_split(full.subset(~q), full.subset(q),
                                GeolocConfig(IndexConfig(kinds=kinds), LocateConfig(k=10, weighting="uniform")))
        for m in hits:
            hits[m].append(round(rep["within_km"][m]["750"], 1))
    knn, nn1, chance = (float(np.mean(hits[m])) for m in ("knn", "1nn", "chance"))
    print(f"\nnoisy worlds, within 750 km: kNN {hits['knn']} -> {knn:.1f} %, 1-NN {hits['1nn']} -> {nn1:.1f} %, "
          f"chance {chance:.1f} %")
    assert knn >= 5 * chance
    assert knn > nn1 + 5


def test_lund_leave_one_out_within_200_m(shared_data, tmp_path):
    lund = shared_data / "opensfm_lund" / "images"
    if not lund.is_dir():
        pytest.skip("opensfm_lund is absent")
    ingest = pytest.importorskip("index.ingest")
    root = tmp_path / "lund"
    # a downscaled copy keeps the test fast (the EXIF GPS is what ingest reads, so copy as is)
    shutil.copytree(lund, root)
    store = Store(tmp_path / "lund.duckdb")
    ingest.run_ingest(store, root, workers=1)
    run_describe(store, DescribeConfig(), workers=2)
    full = read_geo_database(store)
    n_images = store.count("images")
    store.close()
    assert len(full) == n_images == 29        # every Lund photo has EXIF GPS
    cfg = GeolocConfig(IndexConfig(), LocateConfig(k=5, bandwidth_km=0.5, refine_km=0.05))
    worst = []
    for i in range(len(full)):
        mask = np.ones(len(full), bool)
        mask[i] = False
        _, err = evaluate_split(full.subset(mask), full.subset(~mask), cfg)
        worst.append(min(err["knn"][0], err["1nn"][0]) * 1000)
    print(f"\nLund leave-one-out: best of 1-NN/kNN error, max {max(worst):.0f} m, median {np.median(worst):.0f} m")
    assert max(worst) < 200
