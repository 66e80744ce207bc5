"""Geometry on the sphere: great-circle distances, mean-shift modes, probability maps.

Pure functions over arrays of degrees. The Earth is a sphere of mean radius 6,371.0088 km
(IUGG), which is what im2gps-style evaluations at 1 / 25 / 200 / 750 / 2500 km use.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import cv2
import numpy as np

EARTH_RADIUS_KM = 6371.0088


def haversine_km(lat1_deg, lon1_deg, lat2_deg, lon2_deg) -> np.ndarray:
    """Great-circle distance by the haversine formula, broadcasting over its arguments.

    Parameters
    ----------
    lat1_deg, lon1_deg, lat2_deg, lon2_deg : array-like of float, degrees

    Returns
    -------
    ndarray of float64, km (the broadcast shape)
    """
    p1, p2 = np.radians(lat1_deg), np.radians(lat2_deg)
    dp = p2 - p1
    dl = np.radians(np.asarray(lon2_deg, np.float64) - np.asarray(lon1_deg, np.float64))
    a = np.sin(dp / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(dl / 2) ** 2
    return 2 * EARTH_RADIUS_KM * np.arcsin(np.sqrt(np.clip(a, 0.0, 1.0)))


def to_unit(lat_deg, lon_deg) -> np.ndarray:
    """(N, 3) float64 unit vectors of points given in degrees."""
    la, lo = np.radians(np.asarray(lat_deg, np.float64)), np.radians(np.asarray(lon_deg, np.float64))
    return np.stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)], axis=-1)


def from_unit(xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Degrees (lat, lon) of (N, 3) vectors (normalised first)."""
    v = xyz / np.maximum(np.linalg.norm(xyz, axis=-1, keepdims=True), 1e-300)
    return np.degrees(np.arcsin(np.clip(v[..., 2], -1, 1))), np.degrees(np.arctan2(v[..., 1], v[..., 0]))


def _chord_sq_to_km(c2: np.ndarray) -> np.ndarray:
    # chord length c between unit vectors -> arc length 2 asin(c / 2)
    return 2 * EARTH_RADIUS_KM * np.arcsin(np.clip(np.sqrt(np.maximum(c2, 0)) / 2, 0, 1))


def _weighted_points(lat_deg, lon_deg, weights, what: str) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) unit vectors and (N,) float64 weights (uniform when none are given or all are
    zero); ``ValueError`` naming ``what`` for no points."""
    pts = to_unit(lat_deg, lon_deg).reshape(-1, 3)
    if len(pts) == 0:
        raise ValueError(f"{what} needs at least one point")
    w = np.ones(len(pts)) if weights is None else np.asarray(weights, np.float64).reshape(-1)
    if w.sum() <= 0:
        w = np.ones(len(pts))
    return pts, w


@dataclass(frozen=True)
class Modes:
    """Every mode of a :func:`mean_shift` run, strongest first.

    Attributes
    ----------
    lat_deg, lon_deg : (K,) float64
        The modes.
    centres : (K, 3) float64
        The modes as the mean shift left them, in unit-sphere coordinates (the flat kernel's
        means lie slightly inside the sphere; distances to them are chords).
    mass : (K,) float64
        Weight of the points that joined each mode.
    share : (K,) float64
        ``mass`` over the total weight.
    labels : (N,) int64
        The mode each point joined.
    """

    lat_deg: np.ndarray
    lon_deg: np.ndarray
    centres: np.ndarray
    mass: np.ndarray
    share: np.ndarray
    labels: np.ndarray


KERNELS = ("gaussian", "flat")
SEEDS = ("points", "grid")
# The prior's candidate sample (above max_candidates photos) is one fixed sample: the same
# prior for the same database.
PRIOR_SAMPLE_SEED = 0


def _grid_seeds(pts: np.ndarray, bandwidth_km: float) -> np.ndarray:
    """One seed per occupied cell of a grid of half a bandwidth (the mean of its points)."""
    cell = np.floor(pts * EARTH_RADIUS_KM / (bandwidth_km / 2.0)).astype(np.int64)
    _, inv = np.unique(cell, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    n_seeds = int(inv.max()) + 1
    seeds = np.zeros((n_seeds, 3))
    np.add.at(seeds, inv, pts)
    return seeds / np.bincount(inv, minlength=n_seeds)[:, None]


class _Gaussian:
    """Gaussian kernel in great-circle distance over every point; the weighted mean of the
    unit vectors is projected back to the sphere (Kobayashi & Otsu 2010)."""

    def __init__(self, pts: np.ndarray, w: np.ndarray, bandwidth_km: float):
        self.pts, self.w, self.h_rad = pts, w, bandwidth_km / EARTH_RADIUS_KM

    def _kernel(self, x: np.ndarray) -> np.ndarray:
        ang = np.arccos(np.clip(x @ self.pts.T, -1.0, 1.0))
        return np.exp(-0.5 * (ang / self.h_rad) ** 2) * self.w[None, :]

    def shift(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        new = self._kernel(x) @ self.pts
        norm = np.linalg.norm(new, axis=1, keepdims=True)
        ok = norm[:, 0] > 1e-12
        new[ok] /= norm[ok]
        new[~ok] = x[~ok]
        return new, ok

    def density(self, x: np.ndarray) -> np.ndarray:
        return self._kernel(x).sum(axis=1)


class _Flat:
    """Flat kernel: the (weighted) mean of the points within ``bandwidth_km`` (a chord, which
    is the great-circle distance to better than 0.01 % below 100 km), from a k-d tree radius
    query, so each step costs the points near a seed, not all points. The mean is not
    projected back to the sphere (Comaniciu & Meer's mean shift in 3-D)."""

    def __init__(self, pts: np.ndarray, w: np.ndarray | None, bandwidth_km: float):
        # here, not at the top: `placemine index` and `query` import geoloc for their
        # options, and scipy.spatial costs ~0.1 s of every command's start
        from scipy.spatial import cKDTree

        self.pts, self.w = pts, w
        self.r = bandwidth_km / EARTH_RADIUS_KM
        self.tree = cKDTree(pts)

    def shift(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        new = x.copy()
        ok = np.zeros(len(x), bool)
        for j, nb in enumerate(self.tree.query_ball_point(x, r=self.r)):
            if not nb:  # cannot happen for a seed at its points' mean, kept for safety
                continue
            ok[j] = True
            if self.w is None:
                new[j] = self.pts[nb].mean(axis=0)
            else:
                wj = self.w[nb]
                new[j] = (wj @ self.pts[nb]) / max(wj.sum(), 1e-300)
        return new, ok

    def density(self, x: np.ndarray) -> np.ndarray:
        nbrs = self.tree.query_ball_point(x, r=self.r)
        if self.w is None:
            return np.array([len(v) for v in nbrs], np.float64)
        return np.array([self.w[v].sum() for v in nbrs], np.float64)


@dataclass(frozen=True)
class MeanShift:
    """The settings of :func:`mean_shift` (they travel together); checked at construction."""

    bandwidth_km: float = 200.0
    kernel: str = "gaussian"
    seeds: str = "points"
    max_iter: int = 50
    tol_km: float = 0.05
    merge_km: float | None = None

    def __post_init__(self):
        if self.kernel not in KERNELS:
            raise ValueError(f"kernel must be one of {', '.join(KERNELS)}, got {self.kernel!r}")
        if self.seeds not in SEEDS:
            raise ValueError(f"seeds must be one of {', '.join(SEEDS)}, got {self.seeds!r}")
        if self.bandwidth_km <= 0:
            raise ValueError("bandwidth_km must be > 0")


def mean_shift(lat_deg: np.ndarray, lon_deg: np.ndarray, weights: np.ndarray | None = None,
               opts: MeanShift | None = None) -> Modes:
    """Mean shift of positions on the sphere, returning every mode.

    The one mean shift over GPS of the project: geolocation's strongest mode of a photo's
    neighbours (:func:`mean_shift_sphere`: Gaussian kernel, a trajectory from every point) and
    the summaries' landmark and city clusters (``summarize.geo.mean_shift_gps``: flat kernel,
    grid seeds, Crandall et al. 2009) are two settings of it.

    Parameters
    ----------
    lat_deg, lon_deg : (N,) float, degrees, finite
    weights : (N,) float, optional
        Non-negative weight of each point; uniform by default (and when all are zero).
    opts : MeanShift, optional
        The kernel, seeds and stopping rule (defaults: :class:`MeanShift`'s). Its fields:
    bandwidth_km : float
        The Gaussian's sigma, or the flat kernel's radius.
    kernel : {'gaussian', 'flat'}
    seeds : {'points', 'grid'}
        ``'points'``: a trajectory from every point; points whose trajectories end within
        ``merge_km`` (default a quarter of the bandwidth) of the heaviest unmerged point's
        form one mode. ``'grid'``: one seed per occupied cell of half a bandwidth (the binned
        seeding of Carreira-Perpinan's accelerations); converged seeds within ``merge_km``
        (default one bandwidth) of a denser one are suppressed (scikit-learn's MeanShift), and
        every point joins its nearest mode.
    max_iter : int
        Steps per seed.
    tol_km : float
        A seed has converged when a step moves it less than this.

    Returns
    -------
    Modes
        Ordered by mass, heaviest first (ties: the mode formed first). Modes no point joined
        are dropped.
    """
    opts = MeanShift() if opts is None else opts
    pts, w = _weighted_points(lat_deg, lon_deg, weights, "mean-shift")
    if not np.isfinite(pts).all():
        raise ValueError("mean-shift needs finite coordinates")
    bw = opts.bandwidth_km
    # the flat kernel's unweighted mean is numpy's (as the summaries always computed it)
    core = (_Gaussian(pts, w, bw) if opts.kernel == "gaussian"
            else _Flat(pts, None if weights is None else w, bw))
    x = pts.copy() if opts.seeds == "points" else _grid_seeds(pts, bw)
    active = np.ones(len(x), bool)
    for _ in range(opts.max_iter):
        idx = np.flatnonzero(active)
        if len(idx) == 0:
            break
        new, ok = core.shift(x[idx])
        moved = _chord_sq_to_km(np.sum((new - x[idx]) ** 2, axis=1))
        x[idx] = new
        active[idx[(moved < opts.tol_km) | ~ok]] = False
    if opts.seeds == "points":
        centres, labels = _group_ends(x, w, bw / 4 if opts.merge_km is None else opts.merge_km)
    else:
        centres, labels = _suppress(x, pts, core, bw if opts.merge_km is None else opts.merge_km)
    mass = np.bincount(labels, weights=w, minlength=len(centres))
    count = np.bincount(labels, minlength=len(centres))
    order = np.flatnonzero(count > 0)
    order = order[np.argsort(-mass[order], kind="stable")]
    relabel = np.full(len(centres), -1, np.int64)
    relabel[order] = np.arange(len(order))
    lat, lon = from_unit(centres[order])
    return Modes(lat_deg=lat, lon_deg=lon, centres=centres[order], mass=mass[order],
                 share=mass[order] / w.sum(), labels=relabel[labels])


def _group_ends(x: np.ndarray, w: np.ndarray, merge_km: float) -> tuple[np.ndarray, np.ndarray]:
    """Group the trajectories' ends ``x`` (N, 3), heaviest point first: the ends within
    ``merge_km`` of it form a mode. Returns the modes' centres (M, 3) and each point's mode."""
    labels = -np.ones(len(x), np.int64)
    groups: list[np.ndarray] = []
    for i in np.argsort(-w, kind="stable"):
        if labels[i] >= 0:
            continue
        d = _chord_sq_to_km(np.sum((x - x[i]) ** 2, axis=1))
        sel = (d < merge_km) & (labels < 0)
        labels[sel] = len(groups)
        groups.append(sel)
    # a mode's position: the mean of its converged points (they agree to within tol)
    return np.stack([x[g].mean(axis=0) for g in groups]), labels


def _suppress(x: np.ndarray, pts: np.ndarray, core, merge_km: float) -> tuple[np.ndarray, np.ndarray]:
    """Non-maximum suppression of the converged seeds ``x``, densest window first (ties by
    position: the result does not depend on the input order); every point of ``pts`` joins
    its nearest kept seed. Returns the centres (M, 3) and each point's mode."""
    from scipy.spatial import cKDTree

    density = core.density(x)
    order = np.lexsort((x[:, 2], x[:, 1], x[:, 0], -density))
    r = merge_km / EARTH_RADIUS_KM
    stree = cKDTree(x)
    suppressed = np.zeros(len(x), bool)
    keep: list[int] = []
    for s in order:
        if suppressed[s]:
            continue
        keep.append(int(s))
        suppressed[stree.query_ball_point(x[s], r=r)] = True
    centres = x[keep]
    _, near = cKDTree(centres).query(pts)
    return centres, np.asarray(near, np.int64).reshape(-1)


@dataclass(frozen=True)
class Mode:
    """The strongest mode of a mean-shift run."""

    lat_deg: float
    lon_deg: float
    weight_share: float      # share of the total weight that converged to this mode
    members: np.ndarray      # (N,) bool: the points that converged to it
    n_modes: int             # distinct modes found


def mean_shift_sphere(lat_deg: np.ndarray, lon_deg: np.ndarray, weights: np.ndarray | None = None, *,
                      bandwidth_km: float, max_iter: int = 50, tol_km: float = 0.05) -> Mode:
    """The strongest mode of a Gaussian mean shift in great-circle distance, started from every
    point (:func:`mean_shift` with ``kernel='gaussian'``, ``seeds='points'``).

    The mean of the kernel-weighted unit vectors is projected back to the sphere at each step
    (the spherical mean-shift of Kobayashi & Otsu 2010), so modes near the poles and the date
    line are found as anywhere else. Points whose trajectories end within a quarter of the
    bandwidth are merged into one mode; the strongest mode is the one with most weight.

    Parameters
    ----------
    lat_deg, lon_deg : (N,) float, degrees
    weights : (N,) float, optional
        Non-negative weight of each point (e.g. its similarity to the query); uniform by default.
    bandwidth_km : float
        Kernel sigma.

    Returns
    -------
    Mode
    """
    m = mean_shift(lat_deg, lon_deg, weights, MeanShift(bandwidth_km=bandwidth_km, kernel="gaussian",
                                                        seeds="points", max_iter=max_iter, tol_km=tol_km))
    return Mode(lat_deg=float(m.lat_deg[0]), lon_deg=float(m.lon_deg[0]),
                weight_share=float(m.share[0]), members=m.labels == 0,
                n_modes=len(m.mass))


@dataclass(frozen=True)
class Vote:
    """The winner of :func:`scale_vote`."""

    index: int               # the winning point (an index into the points given)
    score: float             # its score: weight within each scale, summed over the scales
    members: np.ndarray      # (N,) bool: the points within ``member_km`` of the winner
    weight_share: float      # their share of the total weight
    n_modes: int             # distinct local maxima of the score at ``member_km``


def _scale_scores(gram: np.ndarray, w: np.ndarray, scales_km, lam) -> np.ndarray:
    """(C,) float64: ``sum_s lam_s * sum_i w_i [d(c, i) <= scale_s]`` from the (C, N) dot
    products of candidate and voter unit vectors."""
    # d <= r on the sphere is cos(angle) >= cos(r / R): one Gram matrix serves every scale
    score = np.zeros(len(gram))
    for r_km, lam_s in zip(scales_km, lam, strict=True):
        if lam_s:
            score += lam_s * ((gram >= np.cos(min(r_km / EARTH_RADIUS_KM, np.pi))) @ w)
    return score


def scale_vote(lat_deg: np.ndarray, lon_deg: np.ndarray, weights: np.ndarray | None = None,
               scales_km: tuple[float, ...] = (1.0, 25.0, 200.0, 750.0, 2500.0),
               scale_weights: tuple[float, ...] | None = None, member_km: float = 200.0) -> Vote:
    """The point with most weight near it, counted at several scales at once.

    Point ``j`` scores ``sum_s lambda_s * sum_i w_i [d(j, i) <= scale_s]``. With the weights a
    posterior over the points' positions, this is the answer that maximises the expected
    number of scales within which it lies of the truth (a Bayes decision under the im2gps score,
    which counts the share of answers within 1 / 25 / 200 / 750 / 2,500 km). A single
    mean-shift bandwidth commits to one scale: a narrow kernel picks the densest few photos
    wherever they are, a wide one averages a region into a point no photo was taken at; the
    vote weighs the continent-scale agreement and the street-scale one together, and it answers
    with a position some point actually has.

    Parameters
    ----------
    lat_deg, lon_deg : (N,) float, degrees (the candidates and the voters alike)
    weights : (N,) float, optional, non-negative; uniform by default
    scales_km : the radii counted
    scale_weights : one ``lambda_s`` per scale (None: all 1)
    member_km : radius of :attr:`Vote.members` and of the local maxima counted in ``n_modes``

    Returns
    -------
    Vote
    """
    pts, w = _weighted_points(lat_deg, lon_deg, weights, "a vote")
    lam = np.ones(len(scales_km)) if scale_weights is None else np.asarray(scale_weights, np.float64)
    if len(lam) != len(scales_km):
        raise ValueError(f"need one weight per scale ({len(scales_km)}), got {len(lam)}")
    g = pts @ pts.T
    score = _scale_scores(g, w, scales_km, lam)
    best = int(np.argmax(score))
    near = g >= np.cos(min(member_km / EARTH_RADIUS_KM, np.pi))
    members = near[best].copy()
    # local maxima at member_km: points that no point within member_km outscores (points at
    # one position count once)
    local = score >= np.where(near, score[None, :], -np.inf).max(axis=1)
    n_modes = len(np.unique(np.round(pts[local], 6), axis=0))
    return Vote(index=best, score=float(score[best]), members=members,
                weight_share=float(w[members].sum() / w.sum()), n_modes=int(n_modes))


def prior_position(lat_deg: np.ndarray, lon_deg: np.ndarray,
                   scales_km: tuple[float, ...] = (1.0, 25.0, 200.0, 750.0, 2500.0),
                   max_candidates: int = 2000, chunk: int = 4096) -> tuple[float, float]:
    """The answer that knows nothing about the photo: the database position with most database
    photos within each of ``scales_km`` of it, summed (:func:`scale_vote` with every photo
    voting alike).

    It is what the database's geography alone gets right, the anchor that tells how much the
    photo's own evidence adds (on Im2GPS3k most of the kNN estimate's score at 2,500 km).

    Parameters
    ----------
    lat_deg, lon_deg : (N,) float, degrees, the database's positions
    max_candidates : above this many photos the candidates are a random sample of them
        (seeded by :data:`PRIOR_SAMPLE_SEED`; every photo still votes), so the cost is
        ``max_candidates x N``, not ``N^2``
    chunk : voters counted at a time (bounded memory)

    Returns
    -------
    (lat_deg, lon_deg) : float, float
    """
    lat, lon = np.asarray(lat_deg, np.float64).reshape(-1), np.asarray(lon_deg, np.float64).reshape(-1)
    pts = to_unit(lat, lon)
    if len(pts) == 0:
        raise ValueError("the prior needs at least one position")
    cand = np.arange(len(pts))
    if len(cand) > max_candidates:
        cand = np.sort(np.random.default_rng(PRIOR_SAMPLE_SEED).choice(len(pts), max_candidates, replace=False))
    lam = np.ones(len(scales_km))
    score = np.zeros(len(cand))
    for s in range(0, len(pts), chunk):
        score += _scale_scores(pts[cand] @ pts[s:s + chunk].T, np.ones(len(pts[s:s + chunk])), scales_km, lam)
    best = int(cand[np.argmax(score)])
    return float(lat[best]), float(lon[best])


# --- probability maps ------------------------------------------------------------------------


def probability_map(lat_deg: np.ndarray, lon_deg: np.ndarray, weights: np.ndarray | None = None, *,
                    bandwidth_km: float, res_deg: float = 1.0) -> np.ndarray:
    """Kernel density of the neighbours' positions on an equirectangular grid, summing to 1.

    Each cell's value is the probability that the photo was taken in that cell (density times
    the cell's area, ``cos(lat)``).

    Returns
    -------
    (round(180 / res_deg), round(360 / res_deg)) float64
        Row 0 is the northernmost band (lat 90 - res/2), column 0 is lon -180 + res/2.
    """
    nr, nc = round(180 / res_deg), round(360 / res_deg)
    clat = 90 - res_deg * (np.arange(nr) + 0.5)
    clon = -180 + res_deg * (np.arange(nc) + 0.5)
    gl, go = np.meshgrid(clat, clon, indexing="ij")
    cells = to_unit(gl.ravel(), go.ravel())
    pts = to_unit(lat_deg, lon_deg).reshape(-1, 3)
    w = np.ones(len(pts)) if weights is None else np.asarray(weights, np.float64)
    h = bandwidth_km / EARTH_RADIUS_KM
    dens = np.zeros(len(cells))
    for s in range(0, len(cells), 16384):  # bounded memory: 16k cells x k points at a time
        ang = np.arccos(np.clip(cells[s:s + 16384] @ pts.T, -1, 1))
        dens[s:s + 16384] = np.exp(-0.5 * (ang / h) ** 2) @ w
    if dens.sum() <= 1e-300:
        # a kernel much narrower than a cell misses every centre: put each weight in its cell
        r = np.clip(((90 - np.asarray(lat_deg)) / res_deg).astype(int), 0, nr - 1)
        c = np.clip(((np.asarray(lon_deg) + 180) / res_deg).astype(int), 0, nc - 1)
        np.add.at(dens, r * nc + c, w)
    p = dens.reshape(nr, nc) * np.cos(np.radians(gl))
    return p / p.sum()


@dataclass(frozen=True)
class MapMarks:
    """What :func:`map_png` draws over the probability: the estimate (a white circle, labelled
    ``estimate_label`` or its coordinates), the truth (a green cross), a title line."""

    estimate: tuple[float, float] | None = None  # (lat_deg, lon_deg)
    estimate_label: str | None = None
    truth: tuple[float, float] | None = None  # (lat_deg, lon_deg)
    title: str | None = None


class _Canvas:
    """An equirectangular BGR image of ``width_px`` x ``width_px / 2`` and its text style."""

    def __init__(self, img: np.ndarray):
        self.img = img
        self.h_px, self.w_px = img.shape[:2]
        self.font, self.fs = cv2.FONT_HERSHEY_SIMPLEX, max(0.35, self.w_px / 3200)

    def px(self, lat: float, lon: float) -> tuple[int, int]:
        return int((lon + 180) / 360 * self.w_px), int((90 - lat) / 180 * self.h_px)

    def text(self, s: str, org, colour=(235, 235, 235), scale: float | None = None) -> None:
        scale = self.fs if scale is None else scale
        # a dark outline under the text keeps it readable on any colour of the map
        cv2.putText(self.img, s, org, self.font, scale, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(self.img, s, org, self.font, scale, colour, 1, cv2.LINE_AA)

    def width_of(self, s: str) -> tuple[int, int]:
        return cv2.getTextSize(s, self.font, self.fs, 1)[0]

    def graticule(self) -> None:
        """Lines every 30 degrees, labelled in degrees."""
        for lon in range(-180, 181, 30):
            cv2.line(self.img, self.px(90, lon), self.px(-90, lon), (90, 90, 90), 1)
        for lat in range(-90, 91, 30):
            cv2.line(self.img, self.px(lat, -180), self.px(lat, 180), (90, 90, 90), 1)

    def graticule_labels(self) -> None:
        for lon in range(-150, 180, 30):
            self.text(f"{abs(lon)}{'E' if lon > 0 else 'W' if lon < 0 else ''}",
                      (self.px(0, lon)[0] + 3, self.h_px - 6))
        for lat in range(-60, 90, 30):
            self.text(f"{abs(lat)}{'N' if lat > 0 else 'S' if lat < 0 else ''}", (4, self.px(lat, 0)[1] - 4))

    def polylines(self, lines: list[np.ndarray]) -> None:
        """(N, 2) (lon_deg, lat_deg) polylines, split where they cross the antimeridian rather
        than drawn across the map."""
        for line in lines:
            ll = np.asarray(line, np.float64).reshape(-1, 2)
            xy = np.column_stack([(ll[:, 0] + 180) / 360 * self.w_px, (90 - ll[:, 1]) / 180 * self.h_px])
            cut = np.flatnonzero(np.abs(np.diff(ll[:, 0])) > 180) + 1
            for seg in np.split(np.round(xy).astype(np.int32), cut):
                if len(seg) > 1:
                    cv2.polylines(self.img, [seg.reshape(-1, 1, 2)], False, (200, 200, 200), 1, cv2.LINE_AA)

    def marks(self, m: MapMarks) -> None:
        if m.estimate is not None:
            x, y = self.px(*m.estimate)
            cv2.circle(self.img, (x, y), 8, (255, 255, 255), 2)
            label = m.estimate_label or f"estimate {m.estimate[0]:.2f}, {m.estimate[1]:.2f}"
            tw, _ = self.width_of(label)
            self.text(label, (x + 12 if x + 12 + tw < self.w_px else x - 12 - tw, y - 10), (255, 255, 255))
        if m.truth is not None:
            x, y = self.px(*m.truth)
            cv2.drawMarker(self.img, (x, y), (0, 255, 0), cv2.MARKER_CROSS, 16, 2)
            self.text("truth", (x + 10, y + 18), (0, 255, 0))
        if m.title:
            self.text(m.title, (8, int(22 * self.fs / 0.45)), (255, 255, 255), self.fs * 1.2)


def map_png(prob: np.ndarray, path: str, marks: MapMarks | None = None, width_px: int = 1440,
            coastlines: list[np.ndarray] | None = None) -> None:
    """Write a probability map as a colour PNG (equirectangular, graticule every 30 degrees
    labelled in degrees, coastlines when given, a legend).

    Parameters
    ----------
    prob : (R, C) float, from :func:`probability_map`
    marks : MapMarks, optional
        The estimate and truth, each labelled, and a title at the top.
    coastlines : list of (N, 2) float arrays (lon_deg, lat_deg), optional
        Polylines drawn over the map (the caller supplies them: geoloc ships no basemap).
    """
    v = np.sqrt(prob / max(prob.max(), 1e-300))  # sqrt stretch so the tails stay visible
    img = cv2.resize((v * 255).astype(np.uint8), (width_px, width_px // 2), interpolation=cv2.INTER_NEAREST)
    c = _Canvas(cv2.applyColorMap(img, cv2.COLORMAP_INFERNO))
    c.graticule()
    c.polylines(coastlines or [])
    c.graticule_labels()
    c.marks(marks or MapMarks())
    legend = "probability (square root): dark = low, yellow = high"
    lw, lh = c.width_of(legend)
    c.text(legend, (width_px - lw - 8, lh + 8))
    if not cv2.imwrite(str(path), c.img):
        raise OSError(f"cannot write {path}")


def map_geojson(prob: np.ndarray, estimate: dict, neighbours: list[dict] | None = None,
                mass: float = 0.95) -> dict:
    """A GeoJSON FeatureCollection: the estimate, the neighbours, and the grid cells holding
    the most probable ``mass`` of the map (each with its ``probability``).

    Returns
    -------
    dict (json.dumps-ready)
    """
    nr, nc = prob.shape
    res = 180.0 / nr
    order = np.argsort(-prob, axis=None)
    cum = np.cumsum(prob.ravel()[order])
    keep = order[: int(np.searchsorted(cum, mass) + 1)]
    feats = [{"type": "Feature", "geometry": {"type": "Point",
                                              "coordinates": [estimate["lon_deg"], estimate["lat_deg"]]},
              "properties": {"role": "estimate", **{k: v for k, v in estimate.items()
                                                    if k not in ("lat_deg", "lon_deg")}}}]
    for nb in neighbours or []:
        feats.append({"type": "Feature", "geometry": {"type": "Point",
                                                      "coordinates": [nb["lon_deg"], nb["lat_deg"]]},
                      "properties": {"role": "neighbour", **{k: v for k, v in nb.items()
                                                             if k not in ("lat_deg", "lon_deg")}}})
    for cell in keep:
        r, c = divmod(int(cell), nc)
        la1, la0 = 90 - r * res, 90 - (r + 1) * res
        lo0, lo1 = -180 + c * res, -180 + (c + 1) * res
        feats.append({"type": "Feature",
                      "geometry": {"type": "Polygon", "coordinates": [[[lo0, la0], [lo1, la0], [lo1, la1],
                                                                       [lo0, la1], [lo0, la0]]]},
                      "properties": {"role": "cell", "probability": float(prob[r, c])}})
    return json.loads(json.dumps({"type": "FeatureCollection", "features": feats}, default=float))
