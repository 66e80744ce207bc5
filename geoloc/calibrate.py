"""The hierarchical answer's scene level and its calibrated uncertainty (pure cores).

A location answer comes from the strongest evidence available (the adapters in
:mod:`geoloc.stages` assemble it):

1. **instance**: photos of the collection that the SIFT index verified against the query
   (spatially consistent word matches; or a pose in a geo-registered model, given by the
   caller) -- their inlier-weighted GPS;
2. **scene, 1-NN**: the nearest scene neighbour's GPS, when it is much closer to the query
   than the other neighbours (a near-duplicate view: im2gps' 1-NN wins at street and city
   scale exactly then);
3. **scene, kNN**: the mean-shift mode of the k neighbours otherwise.

The 1-NN / kNN choice is :func:`choose_scene`: 1-NN when ``d_1 / median(d_1..d_k)`` is below
``AutoConfig.nn1_ratio`` (chosen on the Im2GPS3k tuning authors, ``bench/geoloc_real.py``).

Every answer carries ``uncertainty_km``: the radius within which the truth lies with
probability 0.5. :class:`UncertaintyModel` learns it from held-out photos -- database photos
located from the rest of the database by the same method (the photo and photos at its exact
coordinates, which are one author's batch, left out) -- as the median error of the
calibration photos whose evidence is closest to the query's. A calibration from few distinct
places says little about a photo from elsewhere (8 photos of one street agree with each other
and know nothing of Iceland), so the learned radius is shrunk, in log space, towards the
radius of knowing nothing, the median distance between two random points of the sphere
(``pi / 2 * R`` = 10,008 km), with weight ``prior_places / (places + prior_places)``, where
``places`` counts the distinct 25 km cells of the calibration photos. The instance level is not
shrunk: a verified match shows the query's own scene, so the database's errors apply to it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from geoloc import RADIUS_FLOOR_KM
from geoloc.geo import EARTH_RADIUS_KM

# Median great-circle distance between two independent uniform points on a sphere: the
# distance at which P(d <= r) = (1 - cos(r / R)) / 2 = 0.5, i.e. a quarter circumference.
KNOW_NOTHING_KM = float(np.pi / 2 * EARTH_RADIUS_KM)
METHODS = ("instance", "1nn", "knn")
INSTANCE_RADIUS_KM = 25.0


@dataclass(frozen=True)
class AutoConfig:
    """How the hierarchical answer chooses its level.

    Attributes
    ----------
    nn1_ratio : the scene level answers with the 1-NN when ``d_1 / median(d_1..d_k)`` is below
        this (the nearest neighbour stands out from the rest), with the kNN mode otherwise;
        0 always takes the mode, 1 (or more) always the 1-NN. 0.7 was chosen on the Im2GPS3k
        tune authors (455 queries against 2,090 photos, default scene settings; the mean ratio
        to the tiny-image + Lab 1-NN baseline at 25-2500 km: 1.50 at 0.7, 1.49 with the mode
        alone, 1.34 at 0.85, 1.08 with the 1-NN alone); it sends 16 of the 455 to the 1-NN
    instance_min_inliers : spatially consistent word matches for a collection photo to count
        as showing the query's scene (the spatial re-rank's ``min_inliers`` is 12; Photo
        Tourism's 20 keeps repeated facades of the next building out)
    calibration_photos : held-out database photos used to calibrate the uncertainty (a sample
        when the database is larger)
    prior_places : pseudo-count of the shrinkage towards :data:`KNOW_NOTHING_KM`
    window : share of a method's calibration photos (at least ``min_window``) whose errors give
        the median for a query, the ones nearest to it in evidence
    min_window : see ``window``
    """

    nn1_ratio: float = 0.7
    instance_min_inliers: int = 20
    calibration_photos: int = 400
    prior_places: float = 10.0
    window: float = 0.25
    min_window: int = 15


def choose_scene(dist: np.ndarray, cfg: AutoConfig) -> tuple[str, float]:
    """Which scene estimate to trust for one query.

    Parameters
    ----------
    dist : (k,) float, combined descriptor distances of the neighbours, ascending
    cfg : AutoConfig

    Returns
    -------
    method : '1nn' or 'knn'
    ratio : float, ``d_1 / median(d)`` (1.0 when there is a single neighbour)
    """
    d = np.asarray(dist, np.float64)
    med = float(np.median(d)) if len(d) else 0.0
    ratio = float(d[0] / med) if len(d) > 1 and med > 0 else 1.0
    return ("1nn" if ratio < cfg.nn1_ratio else "knn"), ratio


def distinct_places(lat_deg: np.ndarray, lon_deg: np.ndarray, cell_km: float = 25.0) -> int:
    """Distinct ``cell_km`` cells (equal-area in latitude bands) holding the photos."""
    lat = np.asarray(lat_deg, np.float64)
    lon = np.asarray(lon_deg, np.float64)
    if len(lat) == 0:
        return 0
    dlat = np.degrees(cell_km / EARTH_RADIUS_KM)
    row = np.floor((lat + 90.0) / dlat)
    # cells as wide as they are high at their own latitude
    width = dlat / np.maximum(np.cos(np.radians((row + 0.5) * dlat - 90.0)), 1e-6)
    col = np.floor((lon + 180.0) / width)
    return int(len(np.unique(np.stack([row, col], 1), axis=0)))


class UncertaintyModel:
    """The 50 % error radius of an answer, learned from held-out photos.

    Parameters
    ----------
    cfg : AutoConfig

    Attributes
    ----------
    evidence_ : dict method -> (n_m,) float64, calibration evidence, ascending
    errors_ : dict method -> (n_m,) float64, their errors (km), aligned
    places_ : int, distinct 25 km cells of the calibration photos
    n_ : int, calibration photos
    samples_ : dict of (n,) arrays ``method`` (object), ``evidence``, ``errors_km``,
        ``lat_deg``, ``lon_deg`` (float64): what it was fitted on, as given (to store it)
    """

    def __init__(self, cfg: AutoConfig = AutoConfig()):
        self.cfg = cfg

    def fit(self, method: np.ndarray, evidence: np.ndarray, errors_km: np.ndarray, lat_deg: np.ndarray,
            lon_deg: np.ndarray) -> UncertaintyModel:
        """Learn from calibration photos.

        Parameters
        ----------
        method : (n,) str, the level each calibration photo was answered by (:data:`METHODS`)
        evidence : (n,) float, that level's evidence (see :meth:`predict`)
        errors_km : (n,) float, the answer's great-circle error
        lat_deg, lon_deg : (n,) float, the calibration photos' true positions
        """
        method = np.asarray(method, object)
        ev = np.asarray(evidence, np.float64)
        err = np.asarray(errors_km, np.float64)
        self.samples_ = {"method": method, "evidence": ev, "errors_km": err,
                         "lat_deg": np.asarray(lat_deg, np.float64), "lon_deg": np.asarray(lon_deg, np.float64)}
        self.evidence_, self.errors_ = {}, {}
        for m in METHODS:
            sel = method == m
            o = np.argsort(ev[sel], kind="stable")
            self.evidence_[m] = ev[sel][o]
            self.errors_[m] = err[sel][o]
        self.places_ = distinct_places(lat_deg, lon_deg)
        self.n_ = int(len(err))
        return self

    def local_median_km(self, method: str, evidence: float) -> float | None:
        """Median error of the calibration photos nearest in evidence (None without any)."""
        ev, err = self.evidence_.get(method), self.errors_.get(method)
        if ev is None or len(ev) == 0:
            return None
        n = len(ev)
        w = int(min(n, max(self.cfg.min_window, round(self.cfg.window * n))))
        c = int(np.searchsorted(ev, evidence))
        lo = int(np.clip(c - w // 2, 0, n - w))
        return float(np.median(err[lo:lo + w]))

    def predict(self, method: str, evidence: float) -> float:
        """``uncertainty_km`` of one answer.

        Parameters
        ----------
        method : 'instance' (evidence: verified inliers), '1nn' (``d_1 / median(d)``) or
            'knn' (share of the neighbours in the mode)
        evidence : float

        Returns
        -------
        float, km, at least :data:`RADIUS_FLOOR_KM` (at most :data:`KNOW_NOTHING_KM` times a
        little: the prior dominates small calibrations)
        """
        r = self.local_median_km(method, evidence)
        if method == "instance":
            # a verified match shows the query's own scene: the database's errors apply as they
            # are (no shrinkage); without calibration photos of this level, the radius within
            # which instance_estimate gathers its photos
            return float(max(r, RADIUS_FLOOR_KM)) if r is not None else INSTANCE_RADIUS_KM
        if r is None:  # no calibration photo answered this way: the other scene level's
            r = next((x for x in (self.local_median_km(m, evidence) for m in ("knn", "1nn")) if x), None)
        n0 = float(self.cfg.prior_places)
        if r is None:
            return KNOW_NOTHING_KM
        a = self.places_ / (self.places_ + n0) if self.places_ + n0 > 0 else 0.0
        return float(max(RADIUS_FLOOR_KM, np.exp(a * np.log(max(r, RADIUS_FLOOR_KM))
                                                 + (1 - a) * np.log(KNOW_NOTHING_KM))))


def instance_estimate(nbr_lat_deg: np.ndarray, nbr_lon_deg: np.ndarray, inliers: np.ndarray,
                      radius_km: float = INSTANCE_RADIUS_KM) -> tuple[float, float, float]:
    """The instance level's answer from verified collection photos with GPS.

    The photos within ``radius_km`` of the one with most inliers (verified photos of another
    place, e.g. a copy of a famous facade, do not drag the answer between the two), averaged
    on the sphere with their inliers as weights.

    Parameters
    ----------
    nbr_lat_deg, nbr_lon_deg : (m,) float, the verified photos' positions
    inliers : (m,) float, their spatially consistent matches with the query

    Returns
    -------
    lat_deg, lon_deg : float
    evidence : float, the inliers of the photos averaged (the uncertainty model's evidence)
    """
    from geoloc.geo import from_unit, haversine_km, to_unit

    lat = np.asarray(nbr_lat_deg, np.float64)
    lon = np.asarray(nbr_lon_deg, np.float64)
    w = np.asarray(inliers, np.float64)
    if len(lat) == 0:
        raise ValueError("no verified photo")
    b = int(np.argmax(w))
    near = haversine_km(lat[b], lon[b], lat, lon) <= radius_km
    v = (to_unit(lat[near], lon[near]) * w[near, None]).sum(0)
    la, lo = from_unit(v[None, :])
    return float(la[0]), float(lo[0]), float(w[near].sum())
