import numpy as np
import pytest

from geoloc.knn import DescriptorIndex, IndexConfig, pair_distance
from geoloc.locate import LocateConfig, chance_errors_within, estimate_location, evaluation_report


def fake_db(n=300, seed=0):
    rng = np.random.default_rng(seed)
    gist = rng.normal(size=(n, 32)).astype(np.float32)
    lab = rng.dirichlet(np.ones(20), n).astype(np.float32)
    return {"gist": gist, "lab": lab}


def test_chi2_distance():
    a = np.array([[0.5, 0.5, 0.0]], np.float32)
    b = np.array([[0.0, 0.5, 0.5]], np.float32)
    assert pair_distance(a, b, "chi2")[0] == pytest.approx(0.5)   # 0.5 * (0.25/0.5 + 0.25/0.5)
    assert pair_distance(a, a, "chi2")[0] == 0


def test_search_finds_duplicates_and_orders_ascending():
    db = fake_db()
    idx = DescriptorIndex(IndexConfig(kinds=("gist", "lab"), shortlist=50)).fit(db)
    q = {k: v[[5, 17]] for k, v in db.items()}
    dist, ids = idx.search(q, 10)
    assert ids[:, 0].tolist() == [5, 17]
    assert np.allclose(dist[:, 0], 0) and (np.diff(dist, axis=1) >= 0).all()


def test_each_descriptor_counts_equally_whatever_its_units():
    db = fake_db()
    q = {k: v[:20] + 0.01 for k, v in db.items()}
    cfg = IndexConfig(kinds=("gist", "lab"), shortlist=300)
    _, ids_a = DescriptorIndex(cfg).fit(db).search(q, 15)
    # the Gist in other units (x 1000) must not take over the ranking
    db_b = {"gist": db["gist"] * 1000, "lab": db["lab"]}
    q_b = {"gist": q["gist"] * 1000, "lab": q["lab"]}
    _, ids_b = DescriptorIndex(cfg).fit(db_b).search(q_b, 15)
    assert (ids_a == ids_b).mean() > 0.95
    # whereas a weight does change it
    _, ids_c = DescriptorIndex(IndexConfig(kinds=("gist", "lab"), weights=(1, 0), shortlist=300)).fit(db).search(q, 15)
    assert (ids_a == ids_c).mean() < 0.9


def test_ivf_pq_shortlist_recall():
    rng = np.random.default_rng(2)
    centres = rng.normal(size=(50, 48)).astype(np.float32) * 3
    x = (centres[rng.integers(0, 50, 5000)] + rng.normal(size=(5000, 48))).astype(np.float32)
    db = {"gist": x}
    exact = DescriptorIndex(IndexConfig(kinds=("gist",), shortlist=20)).fit(db)
    approx = DescriptorIndex(IndexConfig(kinds=("gist",), shortlist=200, factory="IVF64,PQ16", nprobe=16)).fit(db)
    q = {"gist": x[:50] + 0.1}
    _, e = exact.search(q, 20)
    _, a = approx.search(q, 20)
    recall = np.mean([len(set(e[i]) & set(a[i])) / 20 for i in range(50)])
    assert recall > 0.9


def test_estimate_location_and_report():
    lat = np.array([10.0, 10.1, 10.05, 50.0, 50.1, 50.05, 50.02, -20.0])
    lon = np.array([20.0, 20.1, 20.05, 8.0, 8.1, 8.05, 8.02, 40.0])
    dist = np.linspace(1.0, 2.0, len(lat))
    e = estimate_location(lat, lon, dist, LocateConfig(k=8, weighting="uniform", estimator="mean-shift"))
    assert abs(e["lat_deg"] - 50.04) < 0.1 and e["neighbours_in_mode"] == 4
    assert e["confidence"] == pytest.approx(0.5)
    assert (e["nn1_lat_deg"], e["nn1_lon_deg"]) == (10.0, 20.0)
    # distance weighting with a sharp tau follows the nearest neighbours
    e2 = estimate_location(lat, lon, dist, LocateConfig(k=8, weighting="distance", tau=0.05,
                                                         estimator="mean-shift"))
    assert abs(e2["lat_deg"] - 10.0) < 0.2
    ch = chance_errors_within(np.array([10.0]), np.array([20.0]), lat, lon)
    assert ch[0]["25"] == pytest.approx(100 * 3 / 8)
    rep = evaluation_report({"knn": np.array([0.5, 30.0]), "1nn": np.array([3000.0, 10.0])}, ch)
    assert rep["within_km"]["knn"] == {"1": 50.0, "25": 50.0, "200": 100.0, "750": 100.0, "2500": 100.0}
    assert rep["within_km"]["1nn"]["25"] == 50.0 and rep["n"] == 2


def MS(**kw):
    """im2gps's estimator: the mean-shift of uniform votes."""
    return LocateConfig(estimator="mean-shift", weighting="uniform", **kw)


def test_coarse_mode_keeps_the_continent_most_neighbours_agree_on():
    # three near-identical neighbours in Tokyo, and nine spread over Europe, each alone at
    # the 200 km scale: the fine mode alone picks Tokyo; coarse-to-fine picks Europe
    tokyo = np.array([[35.68, 139.69], [35.69, 139.70], [35.67, 139.68]])
    la, lo = np.meshgrid([42.0, 47.0, 52.0], [0.0, 7.0, 14.0])  # 9 photos >= 475 km apart
    europe = np.column_stack([la.ravel(), lo.ravel()])
    ll = np.vstack([tokyo, europe])
    dist = np.linspace(1.0, 2.0, len(ll))
    fine = estimate_location(ll[:, 0], ll[:, 1], dist, MS(bandwidth_km=200, refine_km=None))
    assert abs(fine["lat_deg"] - 35.68) < 0.5 and abs(fine["lon_deg"] - 139.69) < 0.5
    both = estimate_location(ll[:, 0], ll[:, 1], dist, MS(bandwidth_km=200, refine_km=None, coarse_km=2000))
    assert 40 < both["lat_deg"] < 54 and -4 < both["lon_deg"] < 18
    assert both["members"][3:].any() and not both["members"][:3].any()
    # its confidence is the mode's share of all twelve neighbours, not of Europe's nine
    assert both["confidence"] == pytest.approx(both["members"].sum() / len(ll))


def test_vote_weighs_every_scale_at_once():
    # the same neighbours: the vote answers from Europe, where most of them agree at the
    # 750 / 2,500 km scales, though Tokyo's three agree best at 1 / 25 km
    tokyo = np.array([[35.68, 139.69], [35.69, 139.70], [35.67, 139.68]])
    la, lo = np.meshgrid([42.0, 47.0, 52.0], [0.0, 7.0, 14.0])
    ll = np.vstack([tokyo, np.column_stack([la.ravel(), lo.ravel()])])
    dist = np.ones(len(ll))
    v = estimate_location(ll[:, 0], ll[:, 1], dist, LocateConfig(weighting="uniform"))
    assert 40 < v["lat_deg"] < 54 and -4 < v["lon_deg"] < 18
    # the answer is a neighbour's own position, and its support is counted within bandwidth_km
    assert any(np.allclose([v["lat_deg"], v["lon_deg"]], p) for p in ll)
    assert v["neighbours_in_mode"] == v["members"].sum() and not v["members"][:3].any()
    assert v["confidence"] == pytest.approx(v["members"].sum() / len(ll))
    assert v["modes"] >= 2  # Tokyo is a local maximum of its own
    # when the Tokyo photos are far nearer to the query than the rest, their weight wins
    near = np.r_[np.ones(3), np.full(9, 3.0)]
    t = estimate_location(ll[:, 0], ll[:, 1], near, LocateConfig(weighting="distance", tau=0.4))
    assert abs(t["lat_deg"] - 35.68) < 0.1 and abs(t["lon_deg"] - 139.69) < 0.1


def test_scale_vote_is_the_bayes_answer_for_its_scales():
    from geoloc.geo import haversine_km, scale_vote

    rng = np.random.default_rng(3)
    lat = rng.uniform(-60, 60, 40)
    lon = rng.uniform(-180, 180, 40)
    w = rng.uniform(0, 1, 40)
    scales = (200.0, 2500.0)
    v = scale_vote(lat, lon, w, scales_km=scales)
    # brute force: the point with most weight within each scale, summed
    d = haversine_km(lat[:, None], lon[:, None], lat[None, :], lon[None, :])
    score = sum((d <= s) @ w for s in scales)
    assert v.index == int(np.argmax(score)) and v.score == pytest.approx(score.max())
    # one scale alone is the densest point at that scale
    only = scale_vote(lat, lon, w, scales_km=scales, scale_weights=(0.0, 1.0))
    assert only.index == int(np.argmax((d <= 2500) @ w))
    with pytest.raises(ValueError):
        scale_vote(lat, lon, w, scales_km=scales, scale_weights=(1.0,))
    with pytest.raises(ValueError):
        scale_vote(np.array([]), np.array([]))
