"""From scene neighbours to a position, and the im2gps evaluation (pure cores).

im2gps (Hays & Efros 2008) answers with the GPS of the first nearest neighbour ("1-NN") or
with the mode of the k = 120 nearest neighbours' positions found by mean-shift ("kNN"); the
share of neighbours in the mode is a confidence. Evaluation counts the share of queries
within 1 / 25 / 200 / 750 / 2500 km (street, city, region, country, continent) and compares
with chance, a random database photo's position.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from geoloc.geo import haversine_km, mean_shift_sphere, scale_vote
from index.config import setting

THRESHOLDS_KM: tuple[int, ...] = (1, 25, 200, 750, 2500)


@dataclass(frozen=True)
class LocateConfig:
    """How a position is read off the neighbours.

    Attributes
    ----------
    estimator : 'vote' (the default): :func:`geoloc.geo.scale_vote` over the neighbours, at
        the five im2gps scales: the neighbour position with most weight within 1, 25, 200, 750
        and 2,500 km of it, summed (``bandwidth_km`` is then only the radius of the mode's
        members and confidence; ``refine_km`` and ``coarse_km`` do not apply: the scales play
        their parts); 'mean-shift': im2gps's mode
    k : neighbours used; None (the default) adapts to the database: see :func:`neighbours_for`
        (the vote: N / 4 up to 600; the mean-shift: im2gps's 120 for a database of 14,400
        photos or more)
    bandwidth_km : mean-shift kernel sigma on the sphere; for the vote, the radius around
        the answer within which neighbours count as its support (``confidence``, ``members``)
    weighting : 'uniform' (im2gps), or 'distance' (the default): neighbour i weighs
        ``exp(-(d_i / d_1 - 1) / tau)`` so near-duplicates of the query dominate the mode
    tau : softness of the 'distance' weighting
    refine_km : after the mode is chosen, a second mean-shift of that mode's members with
        this narrow bandwidth places the answer where they agree most closely (a wide kernel
        picks the right region but averages a landmark's neighbours with the region's other
        photos); None keeps the wide mode
    coarse_km : before the mode is chosen, a mean-shift with this wide bandwidth picks the
        continent-scale cluster holding most of the neighbours' weight, and the mode is chosen
        among its members only (coarse to fine, as the thresholds im2gps is scored at: a
        200 km mode of a few near neighbours on another continent no longer outvotes the
        region most neighbours agree on); None chooses among all neighbours
    """

    estimator: str = setting("vote", "How the neighbours' positions become one answer: vote = the neighbour position "
                                     "with most neighbour weight near it at 1 / 25 / 200 / 750 / 2,500 km at once; "
                                     "mean-shift = im2gps's mode at --bandwidth-km.",
                             choices=("vote", "mean-shift"))
    # defaults: the vote of N / 4 neighbours (at most 600) weighted by similarity (tau 0.4),
    # chosen by a five-fold cross-validation over the Im2GPS3k authors that are never reported
    # on (bench/geoloc_cv.py: 2,545 queries; see K_VOTE_SHARE); the mean-shift keeps im2gps's
    # 200 km kernel and a 25 km refinement
    k: int | None = setting(None, "Neighbours that vote.", flags=("--k",), min=1,
                            default_help="vote: min(600, database size / 4); mean-shift: min(120, sqrt(database size))")
    bandwidth_km: float = setting(200.0, "Mean-shift kernel width on the sphere (vote: the radius of the "
                                         "answer's supporting neighbours).", min=0.001)
    weighting: str = setting("distance", "Neighbour weights (uniform = im2gps; distance = nearer "
                                         "neighbours count more).", choices=("uniform", "distance"))
    tau: float = setting(0.4, "Softness of the distance weighting.", min=0, min_open=True)
    refine_km: float | None = setting(25.0, "Bandwidth of the second, narrow mean-shift of the mode's "
                                            "members.", min=0, min_open=True,
                                      none_flag=("--no-refine", "Keep the wide mode."))
    coarse_km: float | None = setting(None, "Bandwidth of a first, continent-scale mean-shift; the mode is "
                                            "chosen inside its strongest cluster.", min=0, min_open=True,
                                      none_flag=("--no-coarse", "Choose the mode among all neighbours."))


K_IM2GPS = 120
# The vote's k: a quarter of the database, at most 600. More neighbours carry more of the
# database's prior over where photos are taken, which is most of what a scene descriptor knows
# at 750 - 2,500 km. On the Im2GPS3k cross-validation by author (2,545 queries, databases of
# ~2,036; bench/results/geoloc_cv.json), % within 1 / 25 / 200 / 750 / 2,500 km of the
# kNN vote, tau 0.4:
#   k = 3 sqrt(N) (~135, the previous rule)  0.39 / 1.53 / 2.40 / 12.22 / 34.18
#   k = N / 8 (~255)                         0.51 / 1.53 / 2.16 / 12.26 / 35.80
#   k = N / 4 (~510)                         0.55 / 1.45 / 2.20 / 12.53 / 36.90
#   k = 600                                  0.55 / 1.49 / 2.32 / 12.69 / 37.21
# Where descriptors do tell regions apart (placemine.synth worlds of 60 - 240 photos, whole
# places held out) a k near N lets every region vote (37 against 53 % within 750 km on one world
# of 120 photos, 47 % at k = 33), and k = N / 4 is what 3 sqrt(N) was there (40 against 38 at
# N = 160). A quarter scales the vote with the database up to N = 2,400; above it the cap keeps
# k / N shrinking (the kNN estimate stays consistent) and the cost at k^2 distances a query.
K_VOTE, K_VOTE_SHARE = 600, 0.25


def neighbours_for(cfg: LocateConfig, n_database: int) -> int:
    """How many neighbours vote: ``cfg.k`` if set, else ``min(600, round(N / 4))`` for
    the vote (:data:`K_VOTE`) and ``min(120, round(sqrt(N)))`` for the mean-shift.

    For the mean-shift:

    im2gps's k = 120 was chosen for a database of 6M photos, where 120 neighbours are a
    vanishing share of it. Over a small collection the same k takes in much of the database,
    every region's photos vote, and the mode drifts to whichever region is largest (with
    k >= N it is a constant). The mean-shift estimate, like any kNN density estimate, needs
    k to grow with N while k / N shrinks; the textbook choice k ~ sqrt(N) does both, and it
    meets im2gps's 120 at N = 14,400, above which im2gps's value is kept. On the synthetic
    worlds of bench/geoloc_synth.py (160 photos, 16 per region) it gives 13, within the
    k = 10 .. 20 that vote best there, where k = 120 falls to 1-NN's level or below.
    On Im2GPS3k (database 2,545, so k = 50) it is a wash against 120: 12.2 vs 10.0 % within
    750 km on held-out authors, 12.4 vs 14.6 % on a random split (bench/results/geoloc_real.json).
    Callers that pass ``k`` (the CLI's ``--k``) are unaffected.
    """
    if cfg.k is not None:
        return max(1, int(cfg.k))
    if cfg.estimator == "vote":
        return int(max(1, min(K_VOTE, round(K_VOTE_SHARE * n_database), n_database)))
    return sqrt_neighbours(n_database)


def sqrt_neighbours(n_database: int) -> int:
    """``min(120, round(sqrt(N)))``: the mean-shift's k, and the neighbours whose distances
    the hierarchical answer's 1-NN test compares with (``AutoConfig.nn1_ratio`` was chosen with
    that many)."""
    return int(max(1, min(K_IM2GPS, round(np.sqrt(max(n_database, 1))))))


def neighbour_weights(dist: np.ndarray, cfg: LocateConfig) -> np.ndarray:
    """(k,) float64 weights of neighbours given their (ascending) combined distances."""
    d = np.asarray(dist, np.float64)
    if cfg.weighting == "uniform":
        return np.ones(len(d))
    if cfg.weighting == "distance":
        d1 = max(float(d[0]), 1e-9)
        return np.exp(-(d / d1 - 1.0) / max(cfg.tau, 1e-6))
    raise ValueError(f"unknown weighting {cfg.weighting!r} (uniform, distance)")


def estimate_location(nbr_lat_deg: np.ndarray, nbr_lon_deg: np.ndarray, nbr_dist: np.ndarray,
                      cfg: LocateConfig = LocateConfig()) -> dict:
    """1-NN and kNN mean-shift estimates from one query's neighbours.

    Parameters
    ----------
    nbr_lat_deg, nbr_lon_deg : (k,) float, neighbours' positions, nearest first
    nbr_dist : (k,) float, their combined descriptor distances (ascending)
    cfg : LocateConfig; the first ``cfg.k`` neighbours are used (all of them if ``cfg.k`` is
        None: the caller, which knows the database size, chose how many to pass; see
        :func:`neighbours_for`)

    Returns
    -------
    dict
        ``lat_deg, lon_deg`` (the kNN mode), ``confidence`` (share of the neighbours' weight in
        the mode; with uniform weights, the share of neighbours), ``neighbours_used``,
        ``neighbours_in_mode``, ``modes``, ``nn1_lat_deg, nn1_lon_deg``, ``members`` ((k,) bool).
    """
    k = len(nbr_lat_deg) if cfg.k is None else min(cfg.k, len(nbr_lat_deg))
    if k == 0:
        raise ValueError("no neighbours")
    lat, lon, dist = (np.asarray(a, np.float64)[:k] for a in (nbr_lat_deg, nbr_lon_deg, nbr_dist))
    w = neighbour_weights(dist, cfg)
    if cfg.estimator == "vote":
        v = scale_vote(lat, lon, w, scales_km=THRESHOLDS_KM, member_km=cfg.bandwidth_km)
        return {"lat_deg": float(lat[v.index]), "lon_deg": float(lon[v.index]), "confidence": v.weight_share,
                "neighbours_used": int(k), "neighbours_in_mode": int(v.members.sum()), "modes": v.n_modes,
                "nn1_lat_deg": float(lat[0]), "nn1_lon_deg": float(lon[0]), "members": v.members, "weights": w}
    if cfg.estimator != "mean-shift":
        raise ValueError(f"unknown estimator {cfg.estimator!r} (vote, mean-shift)")
    inside = np.arange(k)
    if cfg.coarse_km and cfg.coarse_km > cfg.bandwidth_km and k > 1:
        inside = np.flatnonzero(mean_shift_sphere(lat, lon, w, bandwidth_km=cfg.coarse_km).members)
    mode = mean_shift_sphere(lat[inside], lon[inside], w[inside], bandwidth_km=cfg.bandwidth_km)
    members = np.zeros(k, bool)
    members[inside[mode.members]] = True
    out_lat, out_lon = mode.lat_deg, mode.lon_deg
    if cfg.refine_km and cfg.refine_km < cfg.bandwidth_km and members.sum() > 1:
        fine = mean_shift_sphere(lat[members], lon[members], w[members], bandwidth_km=cfg.refine_km)
        out_lat, out_lon = fine.lat_deg, fine.lon_deg
    # the mode's share of all k neighbours' weight (not of the coarse cluster's)
    confidence = float(w[members].sum() / w.sum()) if w.sum() > 0 else float(members.mean())
    return {"lat_deg": out_lat, "lon_deg": out_lon, "confidence": confidence,
            "neighbours_used": int(k), "neighbours_in_mode": int(members.sum()),
            "modes": mode.n_modes, "nn1_lat_deg": float(lat[0]), "nn1_lon_deg": float(lon[0]),
            "members": members, "weights": w}


def chance_errors_within(q_lat: np.ndarray, q_lon: np.ndarray, db_lat: np.ndarray, db_lon: np.ndarray,
                         thresholds_km=THRESHOLDS_KM, chunk: int = 256) -> tuple[dict, float]:
    """Chance: the expected result of answering with a uniformly random database photo's GPS.

    Computed exactly (over every query x database pair) rather than from one random draw.

    Returns
    -------
    within : dict threshold -> percent
    median_km : float, the median error of the random answer
    """
    counts = np.zeros(len(thresholds_km))
    hist_edges = np.linspace(0, 20040, 20041)  # 1 km bins up to half the circumference
    hist = np.zeros(len(hist_edges) - 1)
    for s in range(0, len(q_lat), chunk):
        d = haversine_km(np.asarray(q_lat[s:s + chunk])[:, None], np.asarray(q_lon[s:s + chunk])[:, None],
                         db_lat[None, :], db_lon[None, :])
        for i, t in enumerate(thresholds_km):
            counts[i] += (d <= t).mean(axis=1).sum()
        hist += np.histogram(d, bins=hist_edges)[0]
    cdf = np.cumsum(hist) / max(hist.sum(), 1)
    median = float(hist_edges[1:][np.searchsorted(cdf, 0.5)])
    return {str(t): float(100 * counts[i] / max(len(q_lat), 1)) for i, t in enumerate(thresholds_km)}, median


def within_percent(errors_km: np.ndarray, thresholds_km=THRESHOLDS_KM) -> dict[str, float]:
    """Percent of errors at or below each threshold, keyed by the threshold as a string."""
    e = np.asarray(errors_km, np.float64)
    return {str(t): float(100 * np.mean(e <= t)) if len(e) else 0.0 for t in thresholds_km}


def evaluation_report(errors_km: dict[str, np.ndarray], chance: tuple[dict, float]) -> dict:
    """The ``placemine geoloc-eval --json`` document.

    Parameters
    ----------
    errors_km : {'knn': (Q,), '1nn': (Q,)[, 'auto': (Q,)][, 'prior': (Q,)]} float, per-query
        great-circle errors (``prior``: every query answered with the database's
        :func:`geoloc.geo.prior_position`)
    chance : output of :func:`chance_errors_within`

    Returns
    -------
    dict ``{"n", "median_km": {method: km, "chance": km}, "within_km": {method: {...},
    "chance": {...}}}`` for every method given (``auto`` first when present)
    """
    n = len(errors_km["knn"])
    methods = [m for m in ("auto", "knn", "1nn", "prior") if m in errors_km]
    return {"n": int(n),
            "median_km": {**{m: float(np.median(errors_km[m])) if n else None for m in methods},
                          "chance": chance[1]},
            "within_km": {**{m: within_percent(errors_km[m]) for m in methods}, "chance": chance[0]}}
