"""WGS84 geodesy of the synthetic world: geodetic <-> ECEF <-> local ENU (metres).

Great-circle distances are :func:`geoloc.geo.haversine_km` (one definition in the tree).
"""

from __future__ import annotations

import math

import numpy as np

# WGS84 ellipsoid.
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)


def geodetic_to_ecef(lat_deg, lon_deg, alt_m) -> np.ndarray:
    """WGS84 geodetic to ECEF.

    Parameters
    ----------
    lat_deg, lon_deg, alt_m : float or (N,) array

    Returns
    -------
    (..., 3) float64 ECEF metres.
    """
    lat = np.radians(np.asarray(lat_deg, dtype=np.float64))
    lon = np.radians(np.asarray(lon_deg, dtype=np.float64))
    h = np.asarray(alt_m, dtype=np.float64)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    x = (n + h) * np.cos(lat) * np.cos(lon)
    y = (n + h) * np.cos(lat) * np.sin(lon)
    z = (n * (1.0 - WGS84_E2) + h) * np.sin(lat)
    return np.stack([x, y, z], axis=-1)


def ecef_to_geodetic(xyz: np.ndarray) -> np.ndarray:
    """ECEF to WGS84 geodetic.

    Parameters
    ----------
    xyz : (..., 3) float64 ECEF metres

    Returns
    -------
    (..., 3) float64 ``lat_deg, lon_deg, alt_m``.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1.0 - WGS84_E2))
    # Fixed-point iteration on latitude; converges to < 1e-12 rad in a few steps away from
    # the poles (our regions stay within +-60 degrees).
    for _ in range(8):
        n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
        h = p / np.cos(lat) - n
        lat = np.arctan2(z, p * (1.0 - WGS84_E2 * n / (n + h)))
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    h = p / np.cos(lat) - n
    return np.stack([np.degrees(lat), np.degrees(lon), h], axis=-1)


def _enu_basis(lat_deg: float, lon_deg: float) -> np.ndarray:
    """(3, 3) rows east, north, up as ECEF unit vectors."""
    la, lo = math.radians(lat_deg), math.radians(lon_deg)
    return np.array([
        [-math.sin(lo), math.cos(lo), 0.0],
        [-math.sin(la) * math.cos(lo), -math.sin(la) * math.sin(lo), math.cos(la)],
        [math.cos(la) * math.cos(lo), math.cos(la) * math.sin(lo), math.sin(la)],
    ])


def enu_to_geodetic(enu: np.ndarray, lat0_deg: float, lon0_deg: float, alt0_m: float) -> np.ndarray:
    """Local ENU (metres, origin at the given geodetic point) to WGS84, through ECEF.

    Parameters
    ----------
    enu : (N, 3) or (3,) float64 east, north, up metres

    Returns
    -------
    (N, 3) or (3,) float64 ``lat_deg, lon_deg, alt_m``.
    """
    enu = np.asarray(enu, dtype=np.float64)
    ecef = geodetic_to_ecef(lat0_deg, lon0_deg, alt0_m) + enu @ _enu_basis(lat0_deg, lon0_deg)
    return ecef_to_geodetic(ecef)


def geodetic_to_enu(lla: np.ndarray, lat0_deg: float, lon0_deg: float, alt0_m: float) -> np.ndarray:
    """WGS84 ``(lat_deg, lon_deg, alt_m)`` to local ENU metres; inverse of :func:`enu_to_geodetic`.

    Parameters
    ----------
    lla : (N, 3) or (3,) float64

    Returns
    -------
    (N, 3) or (3,) float64 east, north, up metres.
    """
    lla = np.asarray(lla, dtype=np.float64)
    d = geodetic_to_ecef(lla[..., 0], lla[..., 1], lla[..., 2]) - geodetic_to_ecef(lat0_deg, lon0_deg, alt0_m)
    return d @ _enu_basis(lat0_deg, lon0_deg).T
