"""Geolocation end to end: a synthetic world with whole places held out, and real Lund photos."""

import json
import shutil

import numpy as np
import pytest

from geoloc.descriptors import DEFAULT_KINDS
from geoloc.knn import IndexConfig
from geoloc.locate import LocateConfig
from geoloc.stages import (
    DescribeConfig,
    GeolocConfig,
    evaluate_split,
    read_geo_database,
    run_describe,
)
from index import ingest
from index.store import Store
from placemine import synth


@pytest.fixture(scope="module")
def world8(tmp_path_factory):
    """8 regions x 3 places x 5 photos (192x144) from placemine.synth, ingested with EXIF GPS and
    described; place 0 of every region is held out. Returns (database, queries)."""
    root = tmp_path_factory.mktemp("world8")
    synth.generate(root, synth.SynthConfig(places=24, per_place=5, regions=8, distractors=0, width=192,
                                           height=144, gps_fraction=1.0, seed=5))
    store = Store(root / "w.duckdb")
    ingest.run_ingest(store, root, workers=1)
    run_describe(store, DescribeConfig(), workers=2)
    gt = json.loads((root / "ground_truth.json").read_text())
    im = store.query_df("SELECT image_id, path FROM images")
    place = {int(i): gt["photos"][p]["place"] for i, p in zip(im["image_id"], im["path"], strict=True)}
    full = read_geo_database(store, DEFAULT_KINDS)
    store.close()
    is_q = np.array([place[int(i)].endswith("_p0") for i in full.image_ids])
    return full.subset(~is_q), full.subset(is_q)


def test_knn_beats_chance_5x_on_unseen_places_of_synth_world(world8):
    db, q = world8
    assert len(db) == 80 and len(q) == 40
    rep, err = evaluate_split(db, q, GeolocConfig(IndexConfig(), LocateConfig(k=120, weighting="uniform",
                                                                             estimator="mean-shift")))
    knn, nn1, chance = (rep["within_km"][m]["750"] for m in ("knn", "1nn", "chance"))
    print(f"\nsynth 8 regions, within 750 km: kNN {knn:.1f} %, 1-NN {nn1:.1f} %, chance {chance:.1f} %")
    assert chance == pytest.approx(12.5, abs=0.5)   # 8 balanced regions > 1,000 km apart
    assert knn >= 5 * chance
    # placemine.synth's regions are so distinct that 1-NN is already right ~90 % of the time;
    # the voting must not lose to it there (it beats it where single matches are noisy, below)
    assert knn >= nn1
    # the default estimator (the vote of N / 4 similarity-weighted neighbours) too beats
    # chance 5x
    rep_v, _ = evaluate_split(db, q, GeolocConfig(IndexConfig(), LocateConfig()))
    assert rep_v["within_km"]["knn"]["750"] >= 5 * chance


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
    root = tmp_path / "lund"
    # a downscaled copy keeps the test fast (the EXIF GPS is what ingest reads, so copy as is)
    shutil.copytree(lund, root)
    store = Store(tmp_path / "lund.duckdb")
    ingest.run_ingest(store, root, workers=1)
    run_describe(store, DescribeConfig(), workers=2)
    full = read_geo_database(store, DEFAULT_KINDS)
    n_images = store.count("images")
    store.close()
    assert len(full) == n_images == 29        # every Lund photo has EXIF GPS
    cfg = GeolocConfig(IndexConfig(), LocateConfig(k=5, bandwidth_km=0.5, refine_km=0.05))
    err_m = {"knn": [], "1nn": []}
    for i in range(len(full)):
        mask = np.ones(len(full), bool)
        mask[i] = False
        _, err = evaluate_split(full.subset(mask), full.subset(~mask), cfg)
        for m in err_m:
            err_m[m].append(float(err[m][0]) * 1000)
    knn, nn1 = np.array(err_m["knn"]), np.array(err_m["1nn"])
    print(f"\nLund leave-one-out: kNN max {knn.max():.0f} m, median {np.median(knn):.0f} m; "
          f"1-NN max {nn1.max():.0f} m, median {np.median(nn1):.0f} m")
    assert knn.max() < 200  # kNN itself, on every photo (not the better of kNN and 1-NN)


def synth_descriptor_world(root, cfg, kinds: tuple[str, ...]):
    """A placemine.synth collection described directly from its JPEGs (no store: cheap).

    Returns (GeoDatabase of every photo, positions from the exact ground truth; (N,) bool,
    True for photos of place 0 of their region).
    """
    from geoloc.descriptors import describe_image
    from geoloc.stages import GeoDatabase
    from index.imageio import load_image

    gt = synth.generate(root, cfg, workers=1)
    photos = [(k, v) for k, v in gt["photos"].items() if v["place"] is not None]
    desc = {k: [] for k in kinds}
    for rel, _ in photos:
        for k, v in describe_image(load_image(root / rel)[0], kinds).items():
            desc[k].append(v)
    lat = np.array([v["lat_deg"] for _, v in photos])
    lon = np.array([v["lon_deg"] for _, v in photos])
    held = np.array([v["place"].endswith("_p0") for _, v in photos])
    return (GeoDatabase(np.arange(len(photos), dtype=np.int64), lat, lon, np.array(["synthetic"] * len(photos), object),
                        {k: np.array(v, np.float32) for k, v in desc.items()}), held)


OVERLAP_KINDS = ("tiny", "lab")


@pytest.fixture(scope="module")
def overlap_worlds(tmp_path_factory):
    """Three placemine.synth worlds (seeds 1-3) of 10 regions x 5 places x 3 photos at 96x72,
    ``appearance_overlap`` 0.25, described with tiny image + Lab only (cheap). Returns a list of
    (GeoDatabase of every photo, (N,) bool: place 0 of its region, held out)."""
    out = []
    for seed in (1, 2, 3):
        cfg = synth.SynthConfig(places=50, per_place=3, regions=10, width=96, height=72, seed=seed,
                                appearance_overlap=0.25)
        full, held = synth_descriptor_world(tmp_path_factory.mktemp(f"overlap{seed}"), cfg, OVERLAP_KINDS)
        assert held.sum() == 30 and len(full) == 150
        out.append((full, held))
    return out


def test_knn_beats_1nn_when_appearance_only_statistically_tied_to_region(overlap_worlds):
    """im2gps's point on placemine.synth worlds with ``appearance_overlap``: whole places held out,
    kNN mean-shift (default k = sqrt(N)) beats the single nearest neighbour and 5x chance.

    Three seeds, all counted (measured: kNN 47 / 50 / 77 %, 1-NN 30 / 43 / 67 %, chance 10 %).
    The full-size version with Gist is bench/geoloc_synth.py.
    """
    hits = {"knn": [], "1nn": [], "chance": []}
    for full, held in overlap_worlds:
        rep, _ = evaluate_split(full.subset(~held), full.subset(held),
                                GeolocConfig(IndexConfig(kinds=OVERLAP_KINDS), LocateConfig()))
        for m in hits:
            hits[m].append(round(rep["within_km"][m]["750"], 1))
    knn, nn1, chance = (float(np.mean(hits[m])) for m in ("knn", "1nn", "chance"))
    print(f"\noverlap 0.25 worlds, within 750 km: kNN {hits['knn']} -> {knn:.1f} %, 1-NN {hits['1nn']} -> "
          f"{nn1:.1f} %, chance {chance:.1f} %")
    assert chance == pytest.approx(10.0, abs=0.5)
    assert all(a >= b for a, b in zip(hits["knn"], hits["1nn"], strict=True))
    assert knn >= nn1 + 5
    assert knn >= 5 * chance


def wk_knn(rep: dict) -> float:
    """kNN within 750 km, percent."""
    return rep["within_km"]["knn"]["750"]


def _auto_figures(rep: dict) -> tuple[float, float, float]:
    """(auto, max(kNN, 1-NN), chance) within 750 km, percent."""
    wk = rep["within_km"]
    return wk["auto"]["750"], max(wk["knn"]["750"], wk["1nn"]["750"]), wk["chance"]["750"]


def test_auto_answer_keeps_the_better_scene_estimate_and_a_calibrated_radius(overlap_worlds, world8):
    """The hierarchical answer (``GeolocConfig()``'s ``method='auto'``) on unseen places: no SIFT
    links, so its instance level is empty and it is the scene level's 1-NN / kNN choice.

    It may not lose more than two queries to the better of kNN and 1-NN on the overlap worlds
    (four on world8, see below), and must beat 3x chance. On the overlap worlds (3 x 30 queries) the share within ``uncertainty_km``
    must be a 50 % radius's: 0.2-0.8 per world and 0.35-0.65 over the 90 (+-3 binomial standard
    deviations around 0.5). Measured: auto = kNN 47 / 50 / 77 %, share 0.47 / 0.47 / 0.73.
    On world8 (distinct regions, 1-NN right 90 % of the time) errors are bimodal -- within the
    region (< 100 km) or > 1,000 km off -- so any radius in between covers the same share, the
    right-region one (measured 0.825): only overconfidence (< 0.2) is an error there.
    """
    shares = []
    for full, held in overlap_worlds:
        rep, err = evaluate_split(full.subset(~held), full.subset(held), GeolocConfig(IndexConfig(kinds=OVERLAP_KINDS)))
        auto, best, chance = _auto_figures(rep)
        assert rep["method"] == "auto" and rep["n"] == 30
        assert rep["methods_used"]["instance"] == 0 and sum(rep["methods_used"].values()) == 30
        assert auto >= best - 100 * 2 / 30 - 1e-9
        assert auto > 3 * chance
        assert 0.2 <= rep["within_uncertainty"] <= 0.8
        assert len(err["auto"]) == 30
        shares.append(rep["within_uncertainty"])
    assert 0.35 <= float(np.mean(shares)) <= 0.65

    db, q = world8
    rep, _ = evaluate_split(db, q, GeolocConfig())
    auto, best, chance = _auto_figures(rep)
    print(f"\nauto within 750 km: world8 {auto:.1f} % (best scene estimate {best:.1f} %, chance {chance:.1f} %), "
          f"within uncertainty {rep['within_uncertainty']:.2f}; overlap worlds' shares {[round(s, 2) for s in shares]}")
    assert rep["methods_used"]["instance"] == 0 and rep["n"] == 40
    # here the vote (the default kNN estimate) is itself 2-4 queries behind the 1-NN (measured
    # 75-78 % against 85 %: regions so distinct that the single nearest photo is right, while
    # the vote also weighs the 2,500 km agreement of neighbouring regions); auto may lose
    # no more than that to it
    assert auto >= wk_knn(rep) - 100 * 1 / 40 - 1e-9
    assert auto >= best - 100 * 4 / 40 - 1e-9
    assert auto > 3 * chance
    assert rep["within_uncertainty"] >= 0.2
