"""Places from GPS alone: mean-shift on photo positions at a landmark and a city scale
(Crandall, Backstrom, Huttenlocher & Kleinberg, "Mapping the World's Photos", WWW 2009).

Crandall et al. find the peaks of photo density with mean-shift at two scales, ~100 m for
landmarks and ~50 km for cities. Positions are taken as 3-D points on a sphere of the Earth's
mean radius (km), so the chord between two photos is their great-circle distance to better
than 0.01 % below 100 km, and clusters across the date line or near a pole are found like any
other. The kernel is flat (every photo within ``bandwidth_km`` counts equally, as in Crandall et
al. and Comaniciu & Meer's mean-shift), each iteration a radius query in a k-d tree
(scipy's cKDTree), so the cost grows with the photos near each seed, not with all photos.

Seeds are the occupied cells of a grid of ``bandwidth / 2`` (the binned seeding of
Carreira-Perpinan's accelerations): one seed per cell instead of one per photo, so a dense
landmark of 10,000 photos costs a few seeds. Modes closer than one bandwidth are merged (the
one with more photos in its window wins), and every photo joins its nearest mode.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

EARTH_RADIUS_KM = 6371.0088

# The two scales of Crandall et al. 2009.
LANDMARK_KM = 0.1
CITY_KM = 50.0


def to_xyz_km(lat_deg: np.ndarray, lon_deg: np.ndarray) -> np.ndarray:
    """(N, 3) float64 points on a sphere of the Earth's mean radius, km."""
    la = np.radians(np.asarray(lat_deg, np.float64))
    lo = np.radians(np.asarray(lon_deg, np.float64))
    return EARTH_RADIUS_KM * np.stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)], -1)


def from_xyz(xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Latitude and longitude (degrees) of (N, 3) points (any radius)."""
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    r = np.linalg.norm(xyz, axis=1)
    r = np.where(r > 0, r, 1.0)
    return (np.degrees(np.arcsin(np.clip(xyz[:, 2] / r, -1, 1))),
            np.degrees(np.arctan2(xyz[:, 1], xyz[:, 0])))


@dataclass
class GeoClusters:
    """Result of :func:`mean_shift_gps`.

    Attributes
    ----------
    labels : (N,) int64
        Cluster of each photo, 0 = most photos.
    lat_deg, lon_deg : (K,) float64
        Each cluster's mode.
    n_photos : (K,) int64
        Photos assigned to it.
    radius_m : (K,) float64
        Median distance of its photos to the mode.
    """

    labels: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    n_photos: np.ndarray
    radius_m: np.ndarray


def mean_shift_gps(lat_deg: np.ndarray, lon_deg: np.ndarray, bandwidth_km: float,
                   max_iter: int = 100, tol_frac: float = 1e-3) -> GeoClusters:
    """Flat-kernel mean-shift of GPS positions.

    Parameters
    ----------
    lat_deg, lon_deg : (N,) float, degrees, finite
    bandwidth_km : float
        Kernel radius (0.1 for landmarks, 50 for cities in Crandall et al.).
    max_iter : int
        Iterations per seed.
    tol_frac : float
        A seed has converged when it moves less than this fraction of the bandwidth.

    Returns
    -------
    GeoClusters
        Clusters ordered by photo count (ties: by latitude, then longitude, so the result
        does not depend on the input order).
    """
    if bandwidth_km <= 0:
        raise ValueError("bandwidth_km must be > 0")
    lat = np.asarray(lat_deg, np.float64).reshape(-1)
    lon = np.asarray(lon_deg, np.float64).reshape(-1)
    n = len(lat)
    if n == 0:
        z = np.zeros(0)
        return GeoClusters(np.zeros(0, np.int64), z, z, np.zeros(0, np.int64), z)
    if not (np.isfinite(lat).all() and np.isfinite(lon).all()):
        raise ValueError("mean-shift needs finite coordinates")
    # here, not at the top: `placemine index` and `query` import this module for their options,
    # and scipy.spatial costs ~0.1 s of every command's start
    from scipy.spatial import cKDTree

    pts = to_xyz_km(lat, lon)
    tree = cKDTree(pts)
    # Binned seeding: one seed per occupied grid cell of half a bandwidth (the mean of its photos).
    cell = np.floor(pts / (bandwidth_km / 2.0)).astype(np.int64)
    _, inv = np.unique(cell, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    n_seeds = int(inv.max()) + 1
    seeds = np.zeros((n_seeds, 3))
    np.add.at(seeds, inv, pts)
    seeds /= np.bincount(inv, minlength=n_seeds)[:, None]
    tol = tol_frac * bandwidth_km
    active = np.ones(n_seeds, bool)
    for _ in range(max_iter):
        idx = np.flatnonzero(active)
        if len(idx) == 0:
            break
        nbrs = tree.query_ball_point(seeds[idx], r=bandwidth_km)
        for j, nb in zip(idx, nbrs, strict=True):
            if not nb:  # cannot happen for a seed at its photos' mean, kept for safety
                active[j] = False
                continue
            new = pts[nb].mean(axis=0)
            if np.linalg.norm(new - seeds[j]) < tol:
                active[j] = False
            seeds[j] = new
    # Merge modes within one bandwidth: the densest window first (its photo count).
    density = np.array([len(v) for v in tree.query_ball_point(seeds, r=bandwidth_km)], np.int64)
    order = np.lexsort((seeds[:, 2], seeds[:, 1], seeds[:, 0], -density))
    # Non-maximum suppression as in scikit-learn's MeanShift: a kept mode removes every
    # weaker one within a bandwidth (a k-d tree over the seeds keeps this O(K log K)).
    stree = cKDTree(seeds)
    suppressed = np.zeros(n_seeds, bool)
    keep: list[int] = []
    for s in order:
        if suppressed[s]:
            continue
        keep.append(int(s))
        suppressed[stree.query_ball_point(seeds[s], r=bandwidth_km)] = True
    modes = seeds[keep]
    _, near = cKDTree(modes).query(pts)
    near = np.asarray(near, np.int64).reshape(-1)
    counts = np.bincount(near, minlength=len(modes))
    # Modes without photos (a seed pulled between two denser ones) are dropped.
    m_lat, m_lon = from_xyz(modes)
    live = np.flatnonzero(counts > 0)
    order = live[np.lexsort((m_lon[live], m_lat[live], -counts[live]))]
    relabel = np.full(len(modes), -1, np.int64)
    relabel[order] = np.arange(len(order))
    labels = relabel[near]
    dist_m = 1000.0 * np.linalg.norm(pts - modes[near], axis=1)
    radius = np.array([np.median(dist_m[labels == k]) for k in range(len(order))])
    return GeoClusters(labels=labels, lat_deg=m_lat[order], lon_deg=m_lon[order],
                       n_photos=counts[order].astype(np.int64), radius_m=radius)


def median_position(lat_deg: np.ndarray, lon_deg: np.ndarray) -> tuple[float, float]:
    """A robust centre of positions: their 3-D component-wise median, back on the sphere.

    Medians of latitude and longitude break at the date line; the median of the points on
    the sphere does not. NaN when no position is finite.
    """
    lat = np.asarray(lat_deg, np.float64)
    lon = np.asarray(lon_deg, np.float64)
    ok = np.isfinite(lat) & np.isfinite(lon)
    if not ok.any():
        return float("nan"), float("nan")
    p = to_xyz_km(lat[ok], lon[ok])
    med = np.median(p, axis=0)
    la, lo = from_xyz(med[None])
    return float(la[0]), float(lo[0])
