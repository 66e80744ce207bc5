"""Places from GPS alone: mean-shift on photo positions at a landmark and a city scale
(Crandall, Backstrom, Huttenlocher & Kleinberg, "Mapping the World's Photos", WWW 2009).

Crandall et al. find the peaks of photo density with mean-shift at two scales, ~100 m for
landmarks and ~50 km for cities. Positions are taken as 3-D points on a sphere of the Earth's
mean radius (km), so the chord between two photos is their great-circle distance to better
than 0.01 % below 100 km, and clusters across the date line or near a pole are found like any
other. The kernel is flat (every photo within ``bandwidth_km`` counts equally, as in Crandall et
al. and Comaniciu & Meer's mean-shift), each iteration a radius query in a k-d tree
(scipy's cKDTree), so the cost grows with the photos near each seed, not with all photos.
The mean shift itself is geolocation's (``geoloc.geo.mean_shift``), with that kernel.

Seeds are the occupied cells of a grid of ``bandwidth / 2`` (the binned seeding of
Carreira-Perpinan's accelerations): one seed per cell instead of one per photo, so a dense
landmark of 10,000 photos costs a few seeds. Modes closer than one bandwidth are merged (the
one with more photos in its window wins), and every photo joins its nearest mode.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from geoloc.geo import EARTH_RADIUS_KM, MeanShift, from_unit, mean_shift, to_unit

# The two scales of Crandall et al. 2009.
LANDMARK_KM = 0.1
CITY_KM = 50.0


def to_xyz_km(lat_deg: np.ndarray, lon_deg: np.ndarray) -> np.ndarray:
    """(N, 3) float64 points on a sphere of the Earth's mean radius, km."""
    return EARTH_RADIUS_KM * to_unit(lat_deg, lon_deg)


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
                   max_iter: int = 100, converge_frac: float = 1e-3) -> GeoClusters:
    """Flat-kernel mean-shift of GPS positions from grid seeds (``geoloc.geo.mean_shift`` with
    ``kernel='flat'``, ``seeds='grid'``).

    Parameters
    ----------
    lat_deg, lon_deg : (N,) float, degrees, finite
    bandwidth_km : float
        Kernel radius (0.1 for landmarks, 50 for cities in Crandall et al.).
    max_iter : int
        Iterations per seed.
    converge_frac : float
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
    if len(lat) == 0:
        z = np.zeros(0)
        return GeoClusters(np.zeros(0, np.int64), z, z, np.zeros(0, np.int64), z)
    m = mean_shift(lat, lon, opts=MeanShift(bandwidth_km=bandwidth_km, kernel="flat", seeds="grid",
                                            max_iter=max_iter, tol_km=converge_frac * bandwidth_km))
    counts = np.rint(m.mass).astype(np.int64)
    order = np.lexsort((m.lon_deg, m.lat_deg, -counts))
    relabel = np.empty(len(order), np.int64)
    relabel[order] = np.arange(len(order))
    labels = relabel[m.labels]
    # chord distance of each photo to its mode (the mode lies where the flat mean left it)
    dist_m = 1000.0 * EARTH_RADIUS_KM * np.linalg.norm(to_unit(lat, lon) - m.centres[m.labels], axis=1)
    radius = np.array([np.median(dist_m[labels == k]) for k in range(len(order))])
    return GeoClusters(labels=labels, lat_deg=m.lat_deg[order], lon_deg=m.lon_deg[order],
                       n_photos=counts[order], radius_m=radius)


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
    la, lo = from_unit(med[None])
    return float(la[0]), float(lo[0])
