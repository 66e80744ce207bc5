"""Synthetic place collections with exact ground truth (places, regions, cameras, GPS).

Most of placemine's tests run on these collections: every photo's place, region, camera
(``K``, ``R``, ``t``) and GPS position is known exactly, so retrieval, matching, structure from
motion and geolocation can be scored without hand labels.

The world
---------
* **Regions** are spread over the globe (centres more than 1,000 km apart, one per hemisphere
  quadrant in turn so that N/S and E/W references all occur). Places of one region share
  appearance statistics -- facade palette, window sizes, texture scale, ground pattern, sky
  colours and a distant skyline -- so scene-level geolocation (Gist, colour histograms) can work
  for places it has never seen, while regions differ clearly.
  With ``appearance_overlap > 0`` the tie between look and region becomes statistical, as in
  real photo collections: each place borrows some groups of its style (facade palette, sky,
  ground, lighting, ...) from one other region, so a region's places share a look only on
  average and some places look like another region (see :func:`place_style`).
* **Places** lie within ~80 km of their region's centre. Each is a small 3D scene in a local
  ENU frame in metres (x east, y north, z up, origin at the foot of the main facade): a main
  building (a box with a protruding portico or tower), one to three neighbouring buildings at
  different depths (so the scene is not a single plane), and a textured ground. Textures are
  procedural and multi-scale (windows, signs, strokes, stains, noise) and drawn per place from
  the seed, so SIFT matches many features between views of one place and essentially none
  between places.
* **Photos** are taken from two to four popular viewpoints per place (as in real collections),
  each photo jittered around one, with varied focal length (0.7-1.5 x image width), roll,
  lighting (gain, gamma, colour cast, vignetting), noise, blur and JPEG quality.
  With ``viewpoints = V > 0`` every place has instead V *well-separated* viewpoint clusters
  (for scene summarization): the street front of the place is cut into V equal segments and
  viewpoint k photographs segment k from its own direction (azimuths spread over +-25 degrees)
  and from close enough that a photo of average focal length covers little more than its
  segment, so photos of one viewpoint share most of their points and those of neighbouring
  viewpoints only a strip at the edges, which keeps the place one connected model.
  **Distractors** are photos of random textures belonging to no place.
* **Tags** (``OUT/tags.csv``, as in Flickr/YFCC metadata): each place photo carries its place's
  name with probability 0.7, its region's name with probability 0.4, one to three generic tags
  drawn Zipf-like from a shared list (``travel``, ``vacation``, ...) and, with probability
  0.05, the name of another place (a mislabel); distractors carry generic tags only. Tags
  are separated by spaces or (for some photos) commas.

Rendering
---------
Each textured rectangle is warped into the photo with its exact plane-induced homography
(``cv2.warpPerspective``), after clipping the rectangle to the camera frustum in 3D -- so no
part of a plane behind the camera is ever drawn -- and composited back to front with a per-pixel
depth test (the inverse depth of a plane is affine in pixel coordinates, so the test is exact
and cheap). A mip level per plane keeps distant surfaces from aliasing. The sky and the distant
skyline are functions of the ray direction, hence consistent between views.

Conventions
-----------
``x_cam = R @ X + t`` (world to camera, OpenCV: camera looks along +z, y down), pixel
coordinates with the centre of the top-left pixel at (0, 0) (OpenCV's), ``K`` with the
principal point at ``(width / 2, height / 2)``. EXIF GPS is the camera centre converted from the
place's ENU frame to WGS84 through ECEF (plus optional noise); ground truth stays exact.

Layout on disk::

    OUT/images/<place>/<NNNN>.jpg       place names r<region>_p<k>, e.g. r0_p1
    OUT/images/distractors/<NNNN>.jpg
    OUT/ground_truth.json
    OUT/tags.csv                        columns path (relative to OUT), tags

Everything is deterministic for a seed: each photo's random numbers come from
``(seed, photo index)`` and each place's scene from ``(seed, place index)``, so parallel
rendering gives byte-identical files.
"""

from __future__ import annotations

import colorsys
import datetime as _dt
import functools
import io
import json
import math
import os
import shutil
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from PIL import Image
from PIL.TiffImagePlugin import IFDRational

GROUND_TRUTH = "ground_truth.json"
TAGS_CSV = "tags.csv"
DISTRACTOR_DIR = "distractors"

# WGS84 ellipsoid.
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
EARTH_RADIUS_KM = 6371.0088

# Texture resolution (texels per metre): facades are seen at ~1 texel per pixel from the
# typical 15-30 m viewing distance at 640 px; the ground is mostly seen obliquely and blurred.
FACADE_PX_PER_M = 32.0
GROUND_PX_PER_M = 12.0
NEAR_M = 0.1
# Sensor width behind the EXIF focal length (a 1/1.7" compact); any value works as long as
# FocalPlaneXResolution is written consistently with it.
SENSOR_WIDTH_MM = 7.6

# EXIF tags.
TAG_MAKE, TAG_MODEL, TAG_ORIENTATION = 0x010F, 0x0110, 0x0112
IFD_EXIF, IFD_GPS = 0x8769, 0x8825
TAG_DATETIME_ORIGINAL = 0x9003
TAG_FOCAL_LENGTH = 0x920A
TAG_FP_XRES, TAG_FP_YRES, TAG_FP_UNIT = 0xA20E, 0xA20F, 0xA210
TAG_FOCAL_35MM = 0xA405
TAG_PIXEL_X, TAG_PIXEL_Y = 0xA002, 0xA003
FULL_FRAME_DIAGONAL_MM = math.hypot(36.0, 24.0)


@dataclass(frozen=True)
class SynthConfig:
    """What to generate.

    Parameters
    ----------
    places : int
        Number of places; place ``p`` belongs to region ``p % regions``.
    per_place : int
        Photos per place.
    regions : int
        Number of regions (> 1000 km apart; visually distinct unless ``appearance_overlap`` > 0).
    distractors : int
        Photos of random textures that belong to no place.
    width, height : int
        Photo size in pixels.
    gps_fraction : float
        Share of place photos whose EXIF carries GPS (a deterministic choice).
    seed : int
        Everything derives from it.
    gps_noise_m : float
        Standard deviation of noise added to the EXIF GPS (per axis, metres); the ground
        truth stays exact.
    jpeg_quality : tuple of int
        ``(low, high)`` inclusive range of JPEG qualities.
    appearance_overlap : float
        In [0, 1]: how loosely appearance is tied to region. Each place picks one other region
        at random and takes each group of its style (:data:`STYLE_GROUPS`: facade palette,
        accents and signs, windows, massing, weathering, sky, ground, skyline, sun) from that
        region with this probability, else from its own. 0 (the default) gives every place its
        region's style exactly, as before this option existed (same bytes for a seed); at 1
        every place looks like some other region. Region and place positions do not depend
        on it (a borrowed "massing" changes building sizes, and so the viewpoints around them).
    viewpoints : int
        0 (the default): two to four popular viewpoints per place, all in front of the main
        facade (the collections made before this option existed, same bytes for a seed).
        ``V > 0``: V well-separated viewpoint clusters per place, each photographing its own
        segment of the place's street front from its own direction (see the module notes);
        ``photos[path].viewpoint`` in the ground truth says which.
    """

    places: int = 4
    per_place: int = 20
    regions: int = 2
    distractors: int = 0
    width: int = 640
    height: int = 480
    gps_fraction: float = 1.0
    seed: int = 0
    gps_noise_m: float = 0.0
    jpeg_quality: tuple = (80, 95)
    appearance_overlap: float = 0.0
    viewpoints: int = 0

    def validate(self) -> None:
        """Raise ``ValueError`` with one clear line for an impossible configuration."""
        if self.places < 0 or self.distractors < 0:
            raise ValueError("places and distractors must be >= 0")
        if self.places > 0 and self.per_place < 1:
            raise ValueError("per_place must be >= 1")
        if self.regions < 1:
            raise ValueError("regions must be >= 1")
        if self.regions > 60:
            raise ValueError("at most 60 regions fit on the globe more than 1000 km apart here")
        if self.width < 64 or self.height < 48 or self.width > 8192 or self.height > 8192:
            raise ValueError("photo size must be between 64x48 and 8192x8192")
        if not 0.0 <= self.gps_fraction <= 1.0:
            raise ValueError("gps_fraction must be in [0, 1]")
        if not 0.0 <= self.appearance_overlap <= 1.0:
            raise ValueError("appearance_overlap must be in [0, 1]")
        if self.gps_noise_m < 0:
            raise ValueError("gps_noise_m must be >= 0")
        if not 0 <= self.viewpoints <= 12:
            raise ValueError("viewpoints must be between 0 (the default layout) and 12")
        q = tuple(self.jpeg_quality)
        if len(q) != 2 or not (1 <= q[0] <= q[1] <= 100):
            raise ValueError("jpeg_quality must be (low, high) with 1 <= low <= high <= 100")
        if self.places + self.distractors == 0:
            raise ValueError("nothing to generate (no places and no distractors)")


# --------------------------------------------------------------------------- geodesy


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


def haversine_km(lat1, lon1, lat2, lon2):
    """Great-circle distance on a sphere of the Earth's mean radius (km)."""
    la1, lo1, la2, lo2 = (np.radians(np.asarray(v, dtype=np.float64)) for v in (lat1, lon1, lat2, lon2))
    a = np.sin((la2 - la1) / 2) ** 2 + np.cos(la1) * np.cos(la2) * np.sin((lo2 - lo1) / 2) ** 2
    return 2 * EARTH_RADIUS_KM * np.arcsin(np.sqrt(np.clip(a, 0, 1)))


# --------------------------------------------------------------------------- cameras


def project_points(K: np.ndarray, R: np.ndarray, t: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Project world points with a pinhole camera (``x_cam = R X + t``).

    Parameters
    ----------
    K : (3, 3) float, R : (3, 3) float, t : (3,) float
    X : (N, 3) float world points

    Returns
    -------
    (N, 2) float64 pixel coordinates (OpenCV convention). Points behind the camera give
    meaningless values; check ``camera_depths`` first.
    """
    K, R, t = (np.asarray(a, dtype=np.float64) for a in (K, R, t))
    Xc = np.asarray(X, dtype=np.float64).reshape(-1, 3) @ R.T + t.reshape(1, 3)
    x = Xc @ K.T
    return x[:, :2] / x[:, 2:3]


def camera_depths(R: np.ndarray, t: np.ndarray, X: np.ndarray) -> np.ndarray:
    """(N,) depth of world points along the optical axis (positive in front)."""
    R, t = np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64)
    return (np.asarray(X, dtype=np.float64).reshape(-1, 3) @ R.T + t.reshape(1, 3))[:, 2]


def camera_center(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(3,) camera centre in world coordinates, ``-R^T t``."""
    R, t = np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64)
    return -R.T @ t


def look_at(center: np.ndarray, target: np.ndarray, roll_rad: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera ``(R, t)`` for a camera at ``center`` looking at ``target`` (z up)."""
    c = np.asarray(center, dtype=np.float64)
    fwd = np.asarray(target, dtype=np.float64) - c
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    R = np.stack([right, down, fwd])
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    R = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1.0]]) @ R
    return R, -R @ c


# --------------------------------------------------------------------------- scene


@dataclass
class Plane:
    """A textured rectangle ``origin + a * u_axis + b * v_axis``, ``a in [0, w], b in [0, h]`` m.

    Texture column index runs along ``u_axis``, row index along ``v_axis``; the rectangle is
    visible from the side of ``normal`` only (box faces point outwards, the ground up).
    """

    kind: str
    origin: np.ndarray
    u_axis: np.ndarray
    v_axis: np.ndarray
    size_m: tuple[float, float]
    normal: np.ndarray
    shade: float = 1.0
    pyramid: list = field(default_factory=list, repr=False)  # uint8 (h, w, 3) textures, level 0 first

    def corners(self) -> np.ndarray:
        w, h = self.size_m
        o, u, v = self.origin, self.u_axis, self.v_axis
        return np.stack([o, o + w * u, o + w * u + h * v, o + h * v])

    def to_json(self) -> dict:
        return {"kind": self.kind, "origin": _r(self.origin), "u_axis": _r(self.u_axis),
                "v_axis": _r(self.v_axis), "size_m": [round(float(s), 6) for s in self.size_m],
                "normal": _r(self.normal)}


@dataclass
class Scene:
    """One place: its planes (ENU metres), viewpoint clusters and region style."""

    place: int
    region: int
    planes: list[Plane]
    viewpoints: list[dict]
    style: dict
    yaw_rad: float
    extent_m: float
    borrowed: dict | None = None  # see place_style: the other region and the groups taken from it


def _r(a, nd: int = 9) -> list:
    return [round(float(v), nd) for v in np.asarray(a).ravel()]


def _rgb(h: float, s: float, v: float) -> np.ndarray:
    return np.array(colorsys.hsv_to_rgb(h % 1.0, float(np.clip(s, 0, 1)), float(np.clip(v, 0, 1)))) * 255.0


_SKIES = [  # (zenith, horizon) RGB: clear blue, hazy white, warm dusk, overcast grey, teal
    ((60, 110, 200), (170, 200, 235)),
    ((150, 170, 190), (225, 228, 230)),
    ((90, 80, 150), (245, 175, 120)),
    ((120, 125, 130), (185, 188, 190)),
    ((40, 120, 140), (150, 210, 205)),
]
_GROUNDS = ["tiles", "cobbles", "grass", "asphalt", "sand"]


def region_style(seed: int, region: int) -> dict:
    """Appearance statistics shared by the places of one region (JSON-serialisable)."""
    rng = np.random.default_rng([seed, 2, region])
    hue = (region * 0.618034 + rng.uniform(0, 0.12)) % 1.0
    # Saturation and brightness levels cycle with the region index too, so that neighbours in
    # hue still differ; within a region the palette is tight (shared appearance statistics).
    sat = [0.25, 0.55, 0.4, 0.65, 0.15][region % 5] + rng.uniform(-0.05, 0.05)
    val = [0.75, 0.55, 0.85, 0.65, 0.5][(region // 2) % 5] + rng.uniform(-0.05, 0.05)
    facades = [_rgb(hue + rng.uniform(-0.03, 0.03), sat + rng.uniform(-0.05, 0.05),
                    val + rng.uniform(-0.07, 0.07)).tolist() for _ in range(4)]
    acc_h = (hue + 0.5 + rng.uniform(-0.1, 0.1)) % 1.0
    accents = [_rgb(acc_h + rng.uniform(-0.05, 0.05), rng.uniform(0.2, 0.7), rng.uniform(0.15, 0.5)).tolist()
               for _ in range(3)]
    win_w = rng.uniform(0.8, 1.7)
    sign_hues = ((hue + np.array([0.15, 0.35, 0.8]) + rng.uniform(-0.05, 0.05, 3)) % 1.0).tolist()
    heights = [(6.0, 11.0), (9.0, 17.0), (14.0, 26.0)][region % 3]
    zen, hor = _SKIES[region % len(_SKIES)]
    jit = rng.uniform(-12, 12, size=3)
    ground_kind = _GROUNDS[(region + region // len(_GROUNDS)) % len(_GROUNDS)]
    ground_col = {"tiles": (150, 140, 130), "cobbles": (120, 110, 100), "grass": (80, 125, 60),
                  "asphalt": (85, 85, 90), "sand": (195, 175, 135)}[ground_kind]
    return {
        "hue": hue,
        "facades": facades,
        "accents": accents,
        "window_w_m": win_w,
        "sign_hues": sign_hues,
        "window_h_m": win_w * rng.uniform(1.1, 1.9),
        "floor_h_m": rng.uniform(3.0, 4.2),
        "col_spacing": rng.uniform(1.7, 2.6),
        "heights_m": heights,
        "widths_m": (rng.uniform(10, 14), rng.uniform(20, 30)),
        "noise": rng.uniform(0.7, 1.3),
        "strokes": rng.uniform(0.5, 1.5),
        "sky_zenith": (np.clip(np.array(zen) + jit, 0, 255)).tolist(),
        "sky_horizon": (np.clip(np.array(hor) + jit, 0, 255)).tolist(),
        "ground_kind": ground_kind,
        "ground_rgb": (np.clip(np.array(ground_col) + rng.uniform(-15, 15, 3), 0, 255)).tolist(),
        "tile_m": rng.uniform(0.4, 1.2),
        "far_rgb": (np.clip(np.array(ground_col) * 0.8 + 20 + rng.uniform(-10, 10, 3), 0, 255)).tolist(),
        "skyline_deg": float([0.0, 6.0, 2.5, 10.0, 4.0][region % 5] * rng.uniform(0.7, 1.3)),
        "skyline_rgb": _rgb(hue + 0.3, 0.25, rng.uniform(0.35, 0.6)).tolist(),
        "skyline_phase": rng.uniform(0, 2 * np.pi, size=4).tolist(),
        "sun_az_deg": rng.uniform(0, 360),
        "sun_el_deg": rng.uniform(20, 60),
    }


# The parts of a region's style a place can borrow from another region, each as a whole (a
# facade palette mixed channel by channel with another would be a third look, not another
# region's). Every key of region_style belongs to exactly one group.
STYLE_GROUPS: dict[str, tuple[str, ...]] = {
    "palette": ("hue", "facades"),
    "accents": ("accents", "sign_hues"),
    "windows": ("window_w_m", "window_h_m", "floor_h_m", "col_spacing"),
    "massing": ("heights_m", "widths_m"),
    "weathering": ("noise", "strokes"),
    "sky": ("sky_zenith", "sky_horizon"),
    "ground": ("ground_kind", "ground_rgb", "tile_m", "far_rgb"),
    "skyline": ("skyline_deg", "skyline_rgb", "skyline_phase"),
    "sun": ("sun_az_deg", "sun_el_deg"),
}


def place_style(seed: int, regions: int, place: int, overlap: float = 0.0) -> tuple[dict, dict | None]:
    """The style place ``place`` is rendered with: its region's, partly borrowed from another.

    With ``overlap`` = 0 this is exactly ``region_style(seed, place % regions)``. Otherwise the
    place draws (from its own random stream ``(seed, 8, place)``) one other region -- uniformly
    among the others; with a single region, a style no region of the world has -- and takes
    each of :data:`STYLE_GROUPS` from it with probability ``overlap``. Appearance then
    correlates with region only statistically: most places of a region share most of its look,
    and a place may look more like another region than like its own (im2gps's setting, where
    one nearest neighbour can be misleading while the mode of many is right).

    Returns
    -------
    style : dict
        Same keys as :func:`region_style`.
    borrowed : dict or None
        ``{"region": int, "groups": [names]}`` (``region`` is ``regions`` for the outside style
        of a one-region world), None when ``overlap`` is 0.
    """
    region = place % regions
    own = region_style(seed, region)
    if overlap <= 0.0:
        return own, None
    rng = np.random.default_rng([seed, 8, place])
    other = regions if regions == 1 else int((region + 1 + rng.integers(regions - 1)) % regions)
    take = rng.random(len(STYLE_GROUPS)) < overlap  # one draw per group whatever overlap is
    groups = [g for g, t in zip(STYLE_GROUPS, take, strict=True) if t]
    style = dict(own)
    if groups:
        src = region_style(seed, other)
        for g in groups:
            for key in STYLE_GROUPS[g]:
                style[key] = src[key]
    return style, {"region": other, "groups": groups}


def _noise_octaves(rng, h: int, w: int, cells: list[float], amps: list[float]) -> np.ndarray:
    """(h, w) float32 sum of smooth random fields of the given cell sizes (pixels)."""
    out = np.zeros((h, w), np.float32)
    for cell, amp in zip(cells, amps, strict=True):
        gh, gw = max(2, int(h / cell) + 2), max(2, int(w / cell) + 2)
        g = rng.standard_normal((gh, gw)).astype(np.float32)
        out += amp * cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC)
    return out


def _jit(rng, rgb, amount: float) -> tuple:
    return tuple(float(c) for c in np.clip(np.asarray(rgb) + rng.uniform(-amount, amount, 3), 0, 255))


def _glyphs(rng, img, x0, y0, x1, y1, colour, scale) -> None:
    """Random text-like strokes inside a box: dense, distinctive corners for SIFT."""
    hgt = max(4, int((y1 - y0) * rng.uniform(0.4, 0.7)))
    x = x0 + 2
    ybase = int((y0 + y1) / 2 + hgt / 2)
    while x < x1 - hgt * 0.6:
        gw = int(hgt * rng.uniform(0.35, 0.8))
        pts = np.stack([rng.integers(x, x + gw + 1, 4), rng.integers(ybase - hgt, ybase + 1, 4)], 1)
        cv2.polylines(img, [pts.astype(np.int32)], False, colour, max(1, int(scale)), cv2.LINE_AA)
        x += gw + max(2, int(hgt * 0.2))


def _speckles(rng, img, base, density_per_m2: float, ppm: float, r_m=(0.04, 0.22), contrast=45.0) -> None:
    """Small blobs of random contrast (weathering, stones, gravel): multi-scale SIFT blobs."""
    H, W = img.shape[:2]
    n = int(rng.poisson(density_per_m2 * W * H / ppm**2))
    xs, ys = rng.uniform(0, W, n), rng.uniform(0, H, n)
    rs = np.maximum(1, np.exp(rng.uniform(np.log(r_m[0]), np.log(r_m[1]), n)) * ppm)
    ratio = rng.uniform(0.5, 1.0, n)
    ang = rng.uniform(0, 180, n)
    dv = rng.normal(0, contrast, (n, 1)) * np.ones((1, 3)) + rng.normal(0, contrast * 0.2, (n, 3))
    cols = np.clip(np.asarray(base)[None, :] + dv, 0, 255).tolist()
    centres = np.stack([xs, ys], 1).astype(int).tolist()
    axes = np.stack([rs, np.maximum(1, rs * ratio)], 1).astype(int).tolist()
    ang = ang.tolist()
    for c, a, g, col in zip(centres, axes, ang, cols, strict=True):
        cv2.ellipse(img, c, a, g, 0, 360, col, -1, cv2.LINE_AA)


def facade_texture(rng: np.random.Generator, style: dict, w_m: float, h_m: float,
                   px_per_m: float = FACADE_PX_PER_M, ground_floor: bool = True) -> np.ndarray:
    """A procedural facade: wall colour, floors, windows, shop signs, posters, graffiti, stains.

    Returns
    -------
    (H, W, 3) uint8 RGB, ``W = round(w_m * px_per_m)``.
    """
    W, H = max(8, round(w_m * px_per_m)), max(8, round(h_m * px_per_m))
    ppm = px_per_m
    base = np.array(style["facades"][rng.integers(len(style["facades"]))]) + rng.uniform(-10, 10, 3)
    sign_hues = style.get("sign_hues") or [rng.random()]

    def sign_hue() -> float:
        return sign_hues[rng.integers(len(sign_hues))] + rng.normal(0, 0.03)

    img = np.empty((H, W, 3), np.float32)
    img[:] = base
    nz = style["noise"]
    lum = _noise_octaves(rng, H, W, [96, 24, 6], [14 * nz, 10 * nz, 6 * nz])
    img += lum[..., None]
    img += _noise_octaves(rng, H, W, [40, 10], [5, 4])[..., None] * rng.uniform(-1, 1, 3).astype(np.float32)
    # Brick/stone courses on some facades.
    if rng.random() < 0.5:
        course = max(3, int(rng.uniform(0.15, 0.5) * ppm))
        dark = tuple(float(c) for c in np.clip(base * 0.75, 0, 255))
        for y in range(int(rng.integers(course)), H, course):
            cv2.line(img, (0, y), (W - 1, y), dark, 1)
    _speckles(rng, img, base, density_per_m2=6.0 * style["noise"], ppm=ppm)
    floor_px = style["floor_h_m"] * ppm * rng.uniform(0.9, 1.1)
    win_w = style["window_w_m"] * ppm * rng.uniform(0.85, 1.15)
    win_h = style["window_h_m"] * ppm * rng.uniform(0.85, 1.15)
    spacing = win_w * style["col_spacing"] * rng.uniform(0.9, 1.1)
    ncols = max(1, int((W - win_w) / spacing) + 1)
    x_start = (W - (ncols - 1) * spacing - win_w) / 2
    nfloors = max(1, int(H / floor_px))
    cornice = tuple(float(c) for c in np.clip(base * rng.uniform(0.6, 1.3), 0, 255))
    accents = style["accents"]
    for f in range(nfloors):
        y_floor_bottom = H - f * floor_px
        y_line = int(y_floor_bottom - floor_px)
        if y_line > 2:
            cv2.rectangle(img, (0, y_line), (W - 1, y_line + max(2, int(0.2 * ppm))), cornice, -1)
        is_ground = ground_floor and f == 0
        for c in range(ncols):
            if rng.random() < 0.08:
                continue
            x0 = x_start + c * spacing + rng.normal(0, 0.02 * ppm)
            if is_ground:
                ww, wh = win_w * rng.uniform(1.0, 1.8), floor_px * rng.uniform(0.6, 0.8)
                y1 = y_floor_bottom - 2
            else:
                ww, wh = win_w, win_h
                y1 = y_floor_bottom - (floor_px - wh) * 0.4
            y0 = y1 - wh
            p0, p1 = (int(x0), int(y0)), (int(x0 + ww), int(y1))
            glass = _jit(rng, accents[rng.integers(len(accents))], 30)
            cv2.rectangle(img, p0, p1, glass, -1)
            frame = _jit(rng, base * 1.25, 25)
            cv2.rectangle(img, p0, p1, frame, max(1, int(0.06 * ppm)))
            # Curtains, blinds, reflections: what makes each window unique.
            r = rng.random()
            if r < 0.35:
                cy = int(y0 + wh * rng.uniform(0.1, 0.8))
                cv2.rectangle(img, (p0[0] + 2, p0[1] + 2), (p1[0] - 2, cy), _jit(rng, (200, 190, 170), 50), -1)
            elif r < 0.6:
                for _ in range(int(rng.integers(2, 6))):
                    yy = int(rng.uniform(y0, y1))
                    cv2.line(img, (p0[0], yy), (p1[0], yy), _jit(rng, glass, 60), 1)
            if rng.random() < 0.6 and not is_ground:
                mx = int(x0 + ww * rng.uniform(0.4, 0.6))
                cv2.line(img, (mx, p0[1]), (mx, p1[1]), frame, max(1, int(0.04 * ppm)))
            if is_ground and rng.random() < 0.8:
                # Shop sign with random "lettering".
                sy1 = int(y0 - 0.1 * ppm)
                sy0 = int(sy1 - rng.uniform(0.4, 0.8) * ppm)
                sign = _jit(rng, _rgb(sign_hue(), 0.7, 0.8), 10)
                cv2.rectangle(img, (p0[0], sy0), (p1[0], sy1), sign, -1)
                _glyphs(rng, img, p0[0], sy0, p1[0], sy1, _jit(rng, (255 - np.array(sign)) * 0.8, 20),
                        max(1, ppm / 20))
    # Posters and plaques.
    for _ in range(int(rng.poisson(3 + 2 * style["strokes"]))):
        pw, ph = rng.uniform(0.4, 1.5) * ppm, rng.uniform(0.5, 2.0) * ppm
        x0, y0 = rng.uniform(0, max(1, W - pw)), rng.uniform(H * 0.3, max(H * 0.3 + 1, H - ph))
        col = _jit(rng, _rgb(sign_hue(), rng.uniform(0.3, 0.9), rng.uniform(0.4, 1.0)), 5)
        cv2.rectangle(img, (int(x0), int(y0)), (int(x0 + pw), int(y0 + ph)), col, -1)
        for _ in range(int(rng.integers(2, 6))):
            yy0 = int(y0 + rng.uniform(0.05, 0.9) * ph)
            yy1 = yy0 + max(2, int(rng.uniform(0.03, 0.12) * ph))
            cv2.rectangle(img, (int(x0 + 0.1 * pw), yy0), (int(x0 + rng.uniform(0.3, 0.9) * pw), yy1),
                          _jit(rng, (255 - np.array(col)), 60), -1)
    # Graffiti strokes and stains (semi-transparent).
    over = img.copy()
    for _ in range(int(rng.poisson(6 * style["strokes"]))):
        n = int(rng.integers(3, 8))
        cx, cy = rng.uniform(0, W), rng.uniform(H * 0.5, H)
        pts = np.stack([cx + np.cumsum(rng.normal(0, 0.3 * ppm, n)), cy + np.cumsum(rng.normal(0, 0.3 * ppm, n))], 1)
        cv2.polylines(over, [pts.astype(np.int32)], False, _jit(rng, _rgb(rng.random(), 0.8, 0.7), 20),
                      max(1, int(rng.uniform(0.03, 0.1) * ppm)), cv2.LINE_AA)
    for _ in range(int(rng.poisson(8))):
        ax = (int(rng.uniform(0.2, 2.5) * ppm), int(rng.uniform(0.2, 2.5) * ppm))
        cv2.ellipse(over, (int(rng.uniform(0, W)), int(rng.uniform(0, H))), ax, float(rng.uniform(0, 180)),
                    0, 360, tuple(float(c) for c in base * rng.uniform(0.5, 1.2)), -1, cv2.LINE_AA)
    img = 0.6 * img + 0.4 * over
    img += _noise_octaves(rng, H, W, [2.5], [5 * nz])[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)


def ground_texture(rng: np.random.Generator, style: dict, w_m: float, h_m: float,
                   px_per_m: float = GROUND_PX_PER_M) -> np.ndarray:
    """A procedural ground: tiles, cobbles, grass, asphalt or sand, with stains and markings.

    Returns
    -------
    (H, W, 3) uint8 RGB.
    """
    W, H = max(8, round(w_m * px_per_m)), max(8, round(h_m * px_per_m))
    base = np.array(style["ground_rgb"])
    img = np.empty((H, W, 3), np.float32)
    img[:] = base
    kind = style["ground_kind"]
    rough = {"grass": 22, "sand": 10, "asphalt": 8}.get(kind, 12)
    img += _noise_octaves(rng, H, W, [60, 12, 3], [12, rough, 8])[..., None]
    if kind in ("tiles", "cobbles"):
        tile = max(3, int(style["tile_m"] * px_per_m * (0.5 if kind == "cobbles" else 1.0)))
        ny, nx = H // tile + 1, W // tile + 1
        jitter = rng.normal(0, 14, (ny, nx)).astype(np.float32)
        img += cv2.resize(jitter, (nx * tile, ny * tile), interpolation=cv2.INTER_NEAREST)[:H, :W, None]
        grout = tuple(float(c) for c in base * 0.75)
        for y in range(0, H, tile):
            cv2.line(img, (0, y), (W - 1, y), grout, 1)
        for x in range(0, W, tile):
            cv2.line(img, (x, 0), (x, H - 1), grout, 1)
    _speckles(rng, img, base, density_per_m2=4.0, ppm=px_per_m, r_m=(0.08, 0.5), contrast=35.0)
    for _ in range(int(rng.poisson(25))):
        ax = (int(rng.uniform(0.3, 3) * px_per_m), int(rng.uniform(0.3, 3) * px_per_m))
        cv2.ellipse(img, (int(rng.uniform(0, W)), int(rng.uniform(0, H))), ax, float(rng.uniform(0, 180)), 0, 360,
                    tuple(float(c) for c in base * rng.uniform(0.6, 1.2)), -1, cv2.LINE_AA)
    if kind == "asphalt":
        for _ in range(int(rng.integers(2, 6))):
            x = int(rng.uniform(0, W))
            cv2.line(img, (x, 0), (x + int(rng.normal(0, W / 4)), H - 1), (230, 230, 225), max(1, int(0.15 * px_per_m)))
    return np.clip(img, 0, 255).astype(np.uint8)


def random_texture(rng: np.random.Generator, w: int, h: int) -> np.ndarray:
    """A distractor: random close-up texture belonging to no place. (h, w, 3) uint8."""
    style = {
        "facades": [_rgb(rng.random(), rng.uniform(0, 0.8), rng.uniform(0.3, 0.9)).tolist()],
        "accents": [_rgb(rng.random(), rng.uniform(0, 0.8), rng.uniform(0.1, 0.6)).tolist() for _ in range(2)],
        "window_w_m": rng.uniform(0.5, 2.0), "window_h_m": rng.uniform(0.5, 3.0),
        "floor_h_m": rng.uniform(2.0, 5.0), "col_spacing": rng.uniform(1.4, 3.0),
        "noise": rng.uniform(0.5, 2.0), "strokes": rng.uniform(0.5, 3.0),
    }
    if rng.random() < 0.5:
        tex = facade_texture(rng, style, w / 40.0, h / 40.0, px_per_m=40.0, ground_floor=False)
    else:
        img = np.empty((h, w, 3), np.float32)
        img[:] = style["facades"][0]
        img += _noise_octaves(rng, h, w, [80, 20, 5], [30, 20, 10])[..., None]
        for _ in range(int(rng.integers(10, 40))):
            c = (int(rng.uniform(0, w)), int(rng.uniform(0, h)))
            col = _jit(rng, _rgb(rng.random(), rng.uniform(0.2, 1), rng.uniform(0.2, 1)), 5)
            if rng.random() < 0.5:
                cv2.circle(img, c, int(rng.uniform(3, h / 6)), col, -1, cv2.LINE_AA)
            else:
                cv2.line(img, c, (int(rng.uniform(0, w)), int(rng.uniform(0, h))), col, int(rng.integers(1, 8)), cv2.LINE_AA)
        tex = np.clip(img, 0, 255).astype(np.uint8)
    return cv2.resize(tex, (w, h), interpolation=cv2.INTER_AREA) if tex.shape[:2] != (h, w) else tex


def _pyramid(tex: np.ndarray, min_side: int = 16) -> list[np.ndarray]:
    levels = [tex]
    while min(levels[-1].shape[:2]) >= 2 * min_side and len(levels) < 7:
        levels.append(cv2.pyrDown(levels[-1]))
    return levels


def _rotz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _box_faces(rng, style, x0, x1, y0, y1, h, detail=1.0, front_only=False, skip=()) -> list[Plane]:
    """Front (-y), left (-x), right (+x) faces and roof of an axis-aligned box (layout frame).

    Back faces are omitted: every camera stands on the -y side of the scene, where they are
    always culled (and the front faces occlude them in any case).
    """
    z = np.array([0.0, 0.0, 1.0])
    faces = []
    spec = [("front", np.array([0, -1.0, 0]), np.array([x0, y0, 0.0]), x1 - x0),
            ("left", np.array([-1.0, 0, 0]), np.array([x0, y1, 0.0]), y1 - y0),
            ("right", np.array([1.0, 0, 0]), np.array([x1, y0, 0.0]), y1 - y0)]
    for name, n, start, width in spec:
        if name in skip or (front_only and name != "front"):
            continue
        u = np.cross(z, n)  # to the right as seen from outside
        faces.append(Plane("facade", start + h * z, u, -z, (float(width), float(h)), n,
                           pyramid=[facade_texture(rng, style, width, h, FACADE_PX_PER_M * detail)]))
    # Roof: seen only from cameras above it.
    faces.append(Plane("roof", np.array([x0, y1, h]), np.array([1.0, 0, 0]), np.array([0, -1.0, 0]),
                       (float(x1 - x0), float(y1 - y0)), z.copy(),
                       pyramid=[ground_texture(rng, {**style, "ground_kind": "asphalt",
                                                     "ground_rgb": list(np.array(style["facades"][0]) * 0.6)},
                                               x1 - x0, y1 - y0, px_per_m=12.0 * detail)]))
    return faces


@functools.lru_cache(maxsize=2)
def build_scene(seed: int, regions: int, place: int, detail: float = 1.0, overlap: float = 0.0,
                n_viewpoints: int = 0) -> Scene:
    """The 3D scene of place ``place`` (deterministic for its arguments).

    ``detail`` scales the texture resolution (texels per metre; 1.0 suits 640-pixel-wide
    photos); the geometry and viewpoints do not depend on it (textures draw from their own
    random stream). ``overlap`` is :attr:`SynthConfig.appearance_overlap` (see
    :func:`place_style`); the scene's style is its region's when it is 0. ``n_viewpoints`` is
    :attr:`SynthConfig.viewpoints` (0: the default popular viewpoints; the geometry does not
    depend on it).
    """
    region = place % regions
    style, borrowed = place_style(seed, regions, place, overlap)
    rng = np.random.default_rng([seed, 1, place])  # geometry, viewpoints
    trng = np.random.default_rng([seed, 7, place])  # textures
    hmin, hmax = style["heights_m"]
    wmin, wmax = style["widths_m"]
    W = rng.uniform(wmin, wmax)
    H = rng.uniform(hmin, hmax)
    D = rng.uniform(8, 14)
    planes = _box_faces(trng, style, -W / 2, W / 2, 0.0, D, H, detail)
    # A protruding portico or tower makes the main facade non-planar (SfM needs depth).
    pw = W * rng.uniform(0.2, 0.35)
    px = rng.uniform(-W / 4, W / 4)
    pd = rng.uniform(1.5, 3.0)
    ph = H * (rng.uniform(0.35, 0.6) if rng.random() < 0.6 else rng.uniform(1.15, 1.5))
    planes += _box_faces(trng, style, px - pw / 2, px + pw / 2, -pd, 0.0, ph, detail)
    # Neighbours on either side, set back or forward.
    xl, xr = -W / 2, W / 2
    sides = ["left", "right"]
    n_side = int(rng.integers(1, 4))
    for i in range(n_side):
        side = sides[i % 2] if i < 2 else sides[int(rng.integers(2))]
        w2 = rng.uniform(6, 14)
        gap = rng.uniform(0.0, 4.0)
        yf = rng.uniform(-2.0, 6.0)
        h2 = rng.uniform(hmin, hmax)
        if side == "left":
            x1 = xl - gap
            x0 = x1 - w2
            xl = x0
        else:
            x0 = xr + gap
            x1 = x0 + w2
            xr = x1
        planes += _box_faces(trng, style, x0, x1, yf, yf + rng.uniform(6, 12), h2, detail)
    # Ground: tiles so each gets its own mip level (near tiles sharp, far ones filtered).
    gx0, gx1, gy0, gy1 = xl - 20.0, xr + 20.0, -60.0, 40.0
    gtex = ground_texture(trng, style, gx1 - gx0, gy1 - gy0, GROUND_PX_PER_M * detail)
    nty, ntx = 4, max(2, round((gx1 - gx0) / 25.0))
    th, tw = gtex.shape[0] / nty, gtex.shape[1] / ntx
    ground = []
    for iy in range(nty):
        for ix in range(ntx):
            r0, r1 = round(iy * th), round((iy + 1) * th)
            c0, c1 = round(ix * tw), round((ix + 1) * tw)
            sx = (gx1 - gx0) / gtex.shape[1]
            sy = (gy1 - gy0) / gtex.shape[0]
            o = np.array([gx0 + c0 * sx, gy1 - r0 * sy, 0.0])
            ground.append(Plane("ground", o, np.array([1.0, 0, 0]), np.array([0, -1.0, 0]),
                                ((c1 - c0) * sx, (r1 - r0) * sy), np.array([0, 0, 1.0]),
                                pyramid=[np.ascontiguousarray(gtex[r0:r1, c0:c1])]))
    planes = ground + planes
    # Rotate the whole layout to a random heading; shade faces by a region-wide sun.
    yaw = rng.uniform(0, 2 * np.pi)
    Rz = _rotz(yaw)
    sun_az, sun_el = math.radians(style["sun_az_deg"]), math.radians(style["sun_el_deg"])
    sun = np.array([math.sin(sun_az) * math.cos(sun_el), math.cos(sun_az) * math.cos(sun_el), math.sin(sun_el)])
    for p in planes:
        p.origin, p.u_axis, p.v_axis, p.normal = Rz @ p.origin, Rz @ p.u_axis, Rz @ p.v_axis, Rz @ p.normal
        p.shade = 0.65 + 0.35 * max(0.0, float(p.normal @ sun)) if p.kind == "facade" else 1.0
        p.pyramid = _pyramid(p.pyramid[0])
    extent = max(float(np.max(np.hypot(p.corners()[:, 0], p.corners()[:, 1])))
                 for p in planes if p.kind != "ground")
    if n_viewpoints > 0:
        vps = _separated_viewpoints(np.random.default_rng([seed, 8, place]), n_viewpoints,
                                    xl, xr, H, Rz)
        return Scene(place=place, region=region, planes=planes, viewpoints=vps, style=style,
                     yaw_rad=float(yaw), extent_m=extent, borrowed=borrowed)
    # Popular viewpoints: in front of the main facade, a few at raised spots (terraces).
    nvp = int(rng.integers(2, 5))
    weights = rng.dirichlet(np.full(nvp, 2.0))
    vps = []
    base_d = float(np.clip(max(W, H) * rng.uniform(0.7, 0.95), 12.0, 35.0))
    azs = np.sort(rng.uniform(-45, 45, nvp)) if nvp > 1 else np.array([0.0])
    for k in range(nvp):
        az = math.radians(float(azs[k]))
        d = base_d * rng.uniform(0.8, 1.25)
        hgt = 1.6 if rng.random() < 0.75 else rng.uniform(4.0, 9.0)
        tgt = np.array([px * 0.5 + rng.uniform(-W / 6, W / 6), 0.0, H * rng.uniform(0.3, 0.55)])
        cen = np.array([tgt[0] + d * math.sin(az), -d * math.cos(az), hgt])
        vps.append({"center": Rz @ cen, "target": Rz @ tgt, "distance_m": d, "weight": float(weights[k])})
    return Scene(place=place, region=region, planes=planes, viewpoints=vps, style=style,
                 yaw_rad=float(yaw), extent_m=extent, borrowed=borrowed)


def _separated_viewpoints(rng: np.random.Generator, n: int, xl: float, xr: float, H: float,
                          Rz: np.ndarray) -> list[dict]:
    """``n`` viewpoint clusters that see different parts of the street front ``[xl, xr]``.

    Layout frame (before the place's yaw ``Rz``): facades face -y, cameras stand at y < 0.
    Segment k of ``n`` equal segments is seen from azimuth ``-25 + 50 k / (n - 1)`` degrees
    (left parts from the left) at 1.2-1.35 segment widths (clipped to 8-45 m): at the average
    focal length (1.1 x image width) a photo covers 1.1-1.2 segments, the widest (0.7 x) up to
    1.9, so neighbouring clusters share an edge strip -- enough verified matches to keep the
    place one model (at 1.0 segment widths, places fell apart into one model per viewpoint).
    """
    seg = (xr - xl) / n
    azs = np.linspace(-25.0, 25.0, n) if n > 1 else np.zeros(1)
    # Concentration 3: sizes vary (as popular spots do) but rarely vanish.
    weights = rng.dirichlet(np.full(n, 3.0))
    vps = []
    for k in range(n):
        d = float(np.clip(seg * rng.uniform(1.2, 1.35), 8.0, 45.0))
        az = math.radians(float(azs[k]) + rng.uniform(-4.0, 4.0))
        hgt = 1.6 if rng.random() < 0.8 else rng.uniform(4.0, 8.0)
        tx = xl + (k + 0.5) * seg + rng.uniform(-0.05, 0.05) * seg
        tgt = np.array([tx, 0.0, min(H * rng.uniform(0.3, 0.45), 0.3 * d + 1.0)])
        cen = np.array([tgt[0] + d * math.sin(az), -d * math.cos(az), hgt])
        vps.append({"center": Rz @ cen, "target": Rz @ tgt, "distance_m": d, "weight": float(weights[k])})
    return vps


# --------------------------------------------------------------------------- rendering


def _clip_polygon(poly: np.ndarray, normals: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Clip a convex 3D polygon (N, 3) by half-spaces ``normals @ X >= offsets`` (Sutherland-Hodgman)."""
    for n, b in zip(normals, offsets, strict=True):
        if len(poly) == 0:
            break
        d = poly @ n - b
        out = []
        for i in range(len(poly)):
            j = (i + 1) % len(poly)
            if d[i] >= 0:
                out.append(poly[i])
            if (d[i] >= 0) != (d[j] >= 0):
                s = d[i] / (d[i] - d[j])
                out.append(poly[i] + s * (poly[j] - poly[i]))
        poly = np.array(out) if out else np.zeros((0, 3))
    return poly


def _frustum(K: np.ndarray, w: int, h: int, margin: float = 2.0):
    """Half-spaces (in camera coordinates) of the visible frustum, near plane included."""
    e3 = np.array([0.0, 0.0, 1.0])
    normals = np.stack([e3, K[0] + margin * e3 + 0.5 * e3, (w - 0.5 + margin) * e3 - K[0],
                        K[1] + margin * e3 + 0.5 * e3, (h - 0.5 + margin) * e3 - K[1]])
    return normals, np.array([NEAR_M, 0, 0, 0, 0])


def _background(style: dict, K: np.ndarray, R: np.ndarray, w: int, h: int) -> np.ndarray:
    """Sky gradient, distant skyline and far ground as functions of the ray direction. (h, w, 3) float32.

    Computed on a 4x coarser grid and upsampled: the background is smooth, and it is a third
    of the rendering time at full resolution.
    """
    step = 4
    hs, ws = (h + step - 1) // step, (w + step - 1) // step
    ys, xs = np.mgrid[0:hs, 0:ws].astype(np.float32) * step + (step - 1) / 2.0
    pix = np.stack([xs, ys, np.ones_like(xs)], -1).reshape(-1, 3)
    d = pix @ (R.T @ np.linalg.inv(K)).T.astype(np.float32)
    horiz = np.hypot(d[:, 0], d[:, 1])
    el = np.degrees(np.arctan2(d[:, 2], horiz))
    az = np.arctan2(d[:, 0], d[:, 1])
    zen, hor = np.array(style["sky_zenith"], np.float32), np.array(style["sky_horizon"], np.float32)
    a = np.clip(el / 60.0, 0, 1)[:, None] ** 0.7
    img = hor * (1 - a) + zen * a
    ph = style["skyline_phase"]
    prof = style["skyline_deg"] * (0.55 + 0.25 * np.sin(2 * az + ph[0]) + 0.15 * np.sin(5 * az + ph[1])
                                   + 0.05 * np.sin(11 * az + ph[2]))
    hill = (el >= 0) & (el < prof)
    img[hill] = np.array(style["skyline_rgb"], np.float32) * (0.85 + 0.15 * (el[hill] / np.maximum(prof[hill], 1e-3)))[:, None]
    below = el < 0
    img[below] = np.array(style["far_rgb"], np.float32)
    img = cv2.resize(img.reshape(hs, ws, 3), (ws * step, hs * step), interpolation=cv2.INTER_LINEAR)
    return np.ascontiguousarray(img[:h, :w])


def render_view(scene: Scene, K: np.ndarray, R: np.ndarray, t: np.ndarray, w: int, h: int) -> np.ndarray:
    """Render the scene from camera ``(K, R, t)``.

    Returns
    -------
    (h, w, 3) float32 RGB in [0, 255], before lighting, noise and compression.
    """
    K, R, t = (np.asarray(a, dtype=np.float64) for a in (K, R, t))
    img = _background(scene.style, K, R, w, h)
    inv_depth = np.zeros((h, w), np.float32)  # 0 = infinitely far (sky)
    Kinv = np.linalg.inv(K)
    fr_n, fr_b = _frustum(K, w, h)
    for pl in scene.planes:
        n_c = R @ pl.normal
        p_c = R @ pl.origin + t
        d_c = float(n_c @ p_c)
        if d_c >= -1e-9:  # camera behind the plane or in it: back-face culled
            continue
        poly = _clip_polygon(pl.corners() @ R.T + t, fr_n, fr_b)
        if len(poly) < 3:
            continue
        pts = poly @ K.T
        pts = pts[:, :2] / pts[:, 2:3]
        x0, y0 = max(0, int(np.floor(pts[:, 0].min()))), max(0, int(np.floor(pts[:, 1].min())))
        x1, y1 = min(w, int(np.ceil(pts[:, 0].max())) + 1), min(h, int(np.ceil(pts[:, 1].max())) + 1)
        if x1 <= x0 or y1 <= y0:
            continue
        tex0 = pl.pyramid[0]
        sx, sy = pl.size_m[0] / tex0.shape[1], pl.size_m[1] / tex0.shape[0]
        U, V = pl.u_axis * sx, pl.v_axis * sy
        o0 = pl.origin + 0.5 * U + 0.5 * V  # texel centres
        Hm = K @ np.column_stack([R @ U, R @ V, R @ o0 + t])  # level-0 texel -> pixel
        # Mip level from the pixel -> texel Jacobian at the visible centroid: its larger
        # singular value (the more minified axis) so grazing views of the ground do not alias;
        # facades, seen more frontally, use the geometric mean to stay sharp.
        G = np.linalg.inv(Hm)
        xc = np.array([pts[:, 0].mean(), pts[:, 1].mean(), 1.0])
        c = G @ xc
        J = (G[:2, :2] - np.outer(c[:2] / c[2], G[2, :2])) / c[2]
        sv = np.linalg.svd(J, compute_uv=False)
        texels_per_px = sv[0] if pl.kind == "ground" else math.sqrt(sv[0] * sv[1])
        lvl = int(np.clip(math.floor(math.log2(max(texels_per_px, 1e-6)) + 0.3), 0, len(pl.pyramid) - 1))
        f = 2.0 ** lvl
        L = np.array([[f, 0, (f - 1) / 2], [0, f, (f - 1) / 2], [0, 0, 1.0]])  # level-l -> level-0 texel
        T = np.array([[1, 0, -x0], [0, 1, -y0], [0, 0, 1.0]]) @ Hm @ L
        bw, bh = x1 - x0, y1 - y0
        warped = cv2.warpPerspective(pl.pyramid[lvl], T, (bw, bh), flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_REPLICATE)
        mask = np.zeros((bh, bw), np.uint8)
        cv2.fillConvexPoly(mask, np.round((pts - [x0, y0]) * 16).astype(np.int32), 1, cv2.LINE_8, 4)
        coef = (n_c @ Kinv) / d_c  # inverse depth is affine in pixel coordinates
        xs = np.arange(x0, x1, dtype=np.float32)
        ys = np.arange(y0, y1, dtype=np.float32)
        iz = (coef[0] * xs)[None, :] + (coef[1] * ys + coef[2])[:, None]
        zb = inv_depth[y0:y1, x0:x1]
        sel = (mask > 0) & (iz > zb)
        # copyto with a mask is several times faster than boolean fancy indexing here.
        np.copyto(img[y0:y1, x0:x1], warped.astype(np.float32) * np.float32(pl.shade), where=sel[..., None])
        np.copyto(zb, iz, where=sel)
    return img


# --------------------------------------------------------------------------- visibility


def _planes_arrays(planes) -> tuple[np.ndarray, ...]:
    """Origins, u, v, normals (P, 3) and sizes (P, 2) from Plane objects or their JSON dicts."""
    def get(p, k):
        return getattr(p, k) if isinstance(p, Plane) else p[k]
    o = np.array([get(p, "origin") for p in planes], dtype=np.float64)
    u = np.array([get(p, "u_axis") for p in planes], dtype=np.float64)
    v = np.array([get(p, "v_axis") for p in planes], dtype=np.float64)
    n = np.array([get(p, "normal") for p in planes], dtype=np.float64)
    s = np.array([get(p, "size_m") for p in planes], dtype=np.float64)
    return o, u, v, n, s


def visible_mask(planes, K, R, t, X, width: int, height: int, margin_px: float = 0.0) -> np.ndarray:
    """Which world points a camera sees (in front, inside the image, not occluded).

    Parameters
    ----------
    planes : list of Plane or of the ``"planes"`` dicts of ``ground_truth.json``'s places
    K, R, t : camera (world to camera)
    X : (N, 3) float world points, normally on the scene's surfaces
    width, height : int image size
    margin_px : float keep points at least this far inside the image border

    Returns
    -------
    (N,) bool
    """
    X = np.asarray(X, dtype=np.float64).reshape(-1, 3)
    o, u, v, n, s = _planes_arrays(planes)
    C = camera_center(R, t)
    z = camera_depths(R, t, X)
    x = project_points(K, R, t, X)
    ok = (z > NEAR_M) & (x[:, 0] >= margin_px - 0.5) & (x[:, 0] <= width - 0.5 - margin_px) \
        & (x[:, 1] >= margin_px - 0.5) & (x[:, 1] <= height - 0.5 - margin_px)
    D = X - C  # (N, 3) rays camera -> point
    num = ((o - C) * n).sum(1)  # (P,)
    den = D @ n.T  # (N, P)
    with np.errstate(divide="ignore", invalid="ignore"):  # rays parallel to a plane
        s_hit = num[None, :] / den
        hit = C[None, None, :] + s_hit[..., None] * D[:, None, :]  # (N, P, 3)
        a = ((hit - o[None]) * u[None]).sum(-1)
        b = ((hit - o[None]) * v[None]).sum(-1)
    inside = (a >= 0) & (a <= s[None, :, 0]) & (b >= 0) & (b <= s[None, :, 1])
    dist = np.linalg.norm(D, axis=1)[:, None]
    # Occluded if the ray crosses another plane more than 1 mm before reaching the point.
    occl = inside & np.isfinite(s_hit) & (s_hit > 0) & (s_hit * dist < dist - 1e-3)
    ok &= ~occl.any(1)
    # A point on a plane seen from its back side is hidden (culled when rendering).
    on = np.abs(((X[:, None, :] - o[None]) * n[None]).sum(-1)) < 1e-6
    a0 = ((X[:, None, :] - o[None]) * u[None]).sum(-1)
    b0 = ((X[:, None, :] - o[None]) * v[None]).sum(-1)
    on &= (a0 >= -1e-6) & (a0 <= s[None, :, 0] + 1e-6) & (b0 >= -1e-6) & (b0 <= s[None, :, 1] + 1e-6)
    facing = ((C[None, :] - X) @ n.T) > 0
    ok &= ~(on & ~facing).any(1)
    return ok


def sample_surface_points(planes, n: int, rng: np.random.Generator, kinds=("facade",),
                          border_m: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Random points on planes of the given kinds (area-weighted), away from their edges.

    Parameters
    ----------
    planes : list of Plane or of ``ground_truth.json`` plane dicts
    n : int
    rng : numpy Generator
    kinds : plane kinds to sample ("facade", "roof", "ground")
    border_m : float distance kept from each plane's edges

    Returns
    -------
    points : (n, 3) float64 world points
    plane_index : (n,) int64 index into ``planes`` of each point's plane
    """
    o, u, v, _, s = _planes_arrays(planes)
    kind = np.array([p.kind if isinstance(p, Plane) else p["kind"] for p in planes])
    idx = np.flatnonzero(np.isin(kind, kinds) & (s.min(1) > 2 * border_m))
    if len(idx) == 0:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    area = s[idx, 0] * s[idx, 1]
    pick = idx[rng.choice(len(idx), size=n, p=area / area.sum())]
    a = rng.uniform(border_m, s[pick, 0] - border_m)
    b = rng.uniform(border_m, s[pick, 1] - border_m)
    return o[pick] + a[:, None] * u[pick] + b[:, None] * v[pick], pick.astype(np.int64)


def plane_homography(K, R, t, origin, u_axis, v_axis, m_per_px: float) -> np.ndarray:
    """(3, 3) homography from a metric grid on a plane (``origin + i*m_per_px*u + j*m_per_px*v``,
    pixel (i, j)) to image pixels. Use with ``cv2.warpPerspective(photo, H, size,
    flags=cv2.WARP_INVERSE_MAP)`` to rectify a patch of a facade seen in any photo."""
    K, R, t = (np.asarray(a, dtype=np.float64) for a in (K, R, t))
    U = np.asarray(u_axis, dtype=np.float64) * m_per_px
    V = np.asarray(v_axis, dtype=np.float64) * m_per_px
    return K @ np.column_stack([R @ U, R @ V, R @ np.asarray(origin, dtype=np.float64) + t])


# --------------------------------------------------------------------------- photos


def _dms(value_deg: float) -> tuple[IFDRational, IFDRational, IFDRational]:
    v = abs(value_deg)
    d = int(v)
    m = int((v - d) * 60)
    s = (v - d - m / 60.0) * 3600.0
    s_num = round(s * 10000)
    if s_num >= 600000:  # rounding carried into the next minute
        s_num -= 600000
        m += 1
        if m == 60:
            m, d = 0, d + 1
    return IFDRational(d, 1), IFDRational(m, 1), IFDRational(s_num, 10000)


def make_exif(width: int, height: int, focal_px: float, taken_at: str, gps: tuple[float, float, float] | None) -> bytes:
    """EXIF bytes: Make/Model, Orientation, DateTimeOriginal, focal length and, optionally, GPS.

    ``focal_px = FocalLength_mm * FocalPlaneXResolution / 10`` (resolution in pixels per cm).
    """
    ex = Image.Exif()
    ex[TAG_MAKE] = "placemine"
    ex[TAG_MODEL] = "synthcam"
    ex[TAG_ORIENTATION] = 1
    e = ex.get_ifd(IFD_EXIF)
    e[TAG_DATETIME_ORIGINAL] = taken_at
    e[TAG_FOCAL_LENGTH] = IFDRational(round(focal_px * SENSOR_WIDTH_MM / width * 10000), 10000)
    res = IFDRational(round(width * 10.0 / SENSOR_WIDTH_MM * 1000), 1000)  # pixels per cm
    e[TAG_FP_XRES] = res
    e[TAG_FP_YRES] = res
    e[TAG_FP_UNIT] = 3
    # CIPA DC-004: the 35 mm equivalent keeps the diagonal angle of view (43.27 mm diagonal).
    e[TAG_FOCAL_35MM] = round(focal_px * FULL_FRAME_DIAGONAL_MM / math.hypot(width, height))
    e[TAG_PIXEL_X] = int(width)
    e[TAG_PIXEL_Y] = int(height)
    if gps is not None:
        lat, lon, alt = gps
        g = ex.get_ifd(IFD_GPS)
        g[0] = b"\x02\x03\x00\x00"  # GPSVersionID 2.3
        g[1] = "N" if lat >= 0 else "S"
        g[2] = _dms(lat)
        g[3] = "E" if lon >= 0 else "W"
        g[4] = _dms(lon)
        g[5] = b"\x00" if alt >= 0 else b"\x01"
        g[6] = IFDRational(round(abs(alt) * 1000), 1000)
    return ex.tobytes()


def _finish(img: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, dict]:
    """Photographic variation: gain, gamma, colour cast, vignetting, blur, sensor noise."""
    h, w = img.shape[:2]
    gain = rng.uniform(0.8, 1.2)
    gamma = rng.uniform(0.8, 1.25)
    cast = (1.0 + rng.normal(0, 0.04, 3)).astype(np.float32)
    vig = rng.uniform(0.0, 0.3)
    blur = rng.uniform(0.3, 0.9) if rng.random() < 0.3 else 0.0
    sigma = rng.uniform(0.5, 3.0)
    # Gain, cast and gamma through a per-channel lookup table on the quantised rendering
    # (a float power over every pixel costs more than the rendering itself).
    levels = np.arange(256, dtype=np.float32)[:, None]
    lut = np.clip(levels * (gain / 255.0) * cast[None, :], 0, 1) ** np.float32(gamma)  # (256, 3)
    q = np.clip(img + 0.5, 0, 255).astype(np.uint8)
    x = np.empty(img.shape, np.float32)
    for c in range(3):
        x[..., c] = lut[q[..., c], c]
    if vig > 0:
        yy, xx = np.ogrid[0:h, 0:w]
        r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
        x *= (1.0 - vig * 0.5 * r2).astype(np.float32)[..., None]
    if blur > 0:
        x = cv2.GaussianBlur(x, (0, 0), blur)
    # Luminance noise per pixel plus coarser chroma noise (as in real sensors after
    # demosaicing); a full-resolution normal draw per channel would dominate the run time.
    luma = rng.standard_normal((h, w), dtype=np.float32) * np.float32(sigma)
    chroma = rng.standard_normal(((h + 1) // 2, (w + 1) // 2, 3), dtype=np.float32) * np.float32(sigma * 0.5)
    chroma = cv2.resize(chroma, ((w + 1) // 2 * 2, (h + 1) // 2 * 2), interpolation=cv2.INTER_NEAREST)[:h, :w]
    x = x * 255.0 + luma[..., None] + chroma
    return np.clip(x + 0.5, 0, 255).astype(np.uint8), {"gain": gain, "gamma": gamma, "noise_sigma": sigma}


def _taken_at(rng: np.random.Generator, base_day: int) -> str:
    day = _dt.date(2005, 1, 1) + _dt.timedelta(days=int(base_day + rng.integers(0, 900)))
    secs = int(rng.integers(7 * 3600, 20 * 3600))
    return f"{day:%Y:%m:%d} {secs // 3600:02d}:{secs // 60 % 60:02d}:{secs % 60:02d}"


def _save_jpeg(path: Path, pix: np.ndarray, quality: int, exif: bytes) -> None:
    buf = io.BytesIO()
    Image.fromarray(pix).save(buf, "JPEG", quality=int(quality), exif=exif)
    tmp = path.with_suffix(".tmp")
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)


@dataclass(frozen=True)
class _Task:
    out_dir: str
    cfg: SynthConfig
    geo: dict  # place -> (lat, lon, alt) of its ENU origin
    place: int | None  # None: distractors
    indices: tuple[int, ...]  # global photo indices
    gps_ids: frozenset  # global indices of the photos whose EXIF carries GPS


def _place_photo(cfg: SynthConfig, scene: Scene, g: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, np.random.Generator]:
    """Camera of the place photo of global index ``g``: ``K, R, t, viewpoint, rng``.

    The returned generator continues the photo's own stream (lighting, noise, time, quality).
    """
    rng = np.random.default_rng([cfg.seed, 3, g])
    w, h = cfg.width, cfg.height
    weights = np.array([vp["weight"] for vp in scene.viewpoints])
    vi = int(rng.choice(len(weights), p=weights / weights.sum()))
    vp = scene.viewpoints[vi]
    d = vp["distance_m"]
    center = vp["center"] + np.array([rng.normal(0, 0.07 * d), rng.normal(0, 0.07 * d), rng.normal(0, 0.15)])
    center[2] = max(center[2], 0.5)
    target = vp["target"] + rng.normal(0, 0.05 * d, 3) * np.array([1, 1, 0.5])
    R, t = look_at(center, target, math.radians(rng.normal(0, 2.0)))
    f = rng.uniform(0.7, 1.5) * w
    K = np.array([[f, 0, w / 2.0], [0, f, h / 2.0], [0, 0, 1.0]])
    return K, R, t, vi, rng


def _place_record(sc: Scene, lat: float, lon: float, alt: float) -> dict:
    """The ``places`` entry of ``ground_truth.json`` for one scene."""
    rec = {
        "region": sc.region, "lat_deg": lat, "lon_deg": lon, "alt_m": alt,
        "extent_m": round(sc.extent_m, 3), "yaw_deg": math.degrees(sc.yaw_rad),
        "planes": [pl.to_json() for pl in sc.planes],
        "viewpoints": [{"center_enu": _r(v["center"]), "target_enu": _r(v["target"]),
                        "weight": v["weight"]} for v in sc.viewpoints],
    }
    if sc.borrowed is not None:  # only with appearance_overlap > 0 (default files unchanged)
        rec["style_borrowed"] = sc.borrowed
    return rec


def _render_task(task: _Task) -> tuple[list[tuple[str, dict]], int | None, dict | None]:
    """Render and write the task's photos: ``(records, place, place_record)``."""
    cfg = task.cfg
    out = Path(task.out_dir)
    w, h = cfg.width, cfg.height
    q0, q1 = (int(v) for v in cfg.jpeg_quality)
    records = []
    if task.place is None:
        for g in task.indices:
            rng = np.random.default_rng([cfg.seed, 3, g])
            pix, light = _finish(random_texture(rng, w, h).astype(np.float32), rng)
            f = rng.uniform(0.7, 1.5) * w
            taken = _taken_at(rng, int(rng.integers(0, 6000)))
            quality = int(rng.integers(q0, q1 + 1))
            rel = f"images/{DISTRACTOR_DIR}/{g - cfg.places * cfg.per_place:04d}.jpg"
            _save_jpeg(out / rel, pix, quality, make_exif(w, h, f, taken, None))
            K = [[f, 0, w / 2.0], [0, f, h / 2.0], [0, 0, 1.0]]
            records.append((rel, {"place": None, "region": None, "lat_deg": None, "lon_deg": None,
                                  "alt_m": None, "K": K, "R": None, "t": None, "viewpoint": None,
                                  "has_gps": False, "focal_px": f, "taken_at": taken,
                                  "jpeg_quality": quality, "width": w, "height": h, "index": g, **light}))
        return records, None, None
    scene = build_scene(cfg.seed, cfg.regions, task.place, texture_detail(cfg.width), cfg.appearance_overlap,
                        cfg.viewpoints)
    lat0, lon0, alt0 = task.geo[task.place]
    name = place_name(task.place, cfg.regions)
    base_day = int(np.random.default_rng([cfg.seed, 5, task.place]).integers(0, 6000))
    for g in task.indices:
        k = g - task.place * cfg.per_place
        K, R, t, vi, rng = _place_photo(cfg, scene, g)
        img = render_view(scene, K, R, t, w, h)
        pix, light = _finish(img, rng)
        C = camera_center(R, t)
        lat, lon, alt = (float(v) for v in enu_to_geodetic(C, lat0, lon0, alt0))
        noise = rng.normal(0, 1.0, 3) * cfg.gps_noise_m  # drawn always: GPS choice must not shift RNG
        has_gps = g in task.gps_ids
        elat, elon, ealt = (float(v) for v in enu_to_geodetic(C + noise, lat0, lon0, alt0))
        taken = _taken_at(rng, base_day)
        quality = int(rng.integers(q0, q1 + 1))
        rel = f"images/{name}/{k:04d}.jpg"
        _save_jpeg(out / rel, pix, quality,
                   make_exif(w, h, float(K[0, 0]), taken, (elat, elon, ealt) if has_gps else None))
        rec = {"place": name, "region": scene.region, "lat_deg": lat, "lon_deg": lon, "alt_m": alt,
               "K": K.tolist(), "R": R.tolist(), "t": t.tolist(), "viewpoint": vi, "has_gps": has_gps,
               "center_enu": C.tolist(), "focal_px": float(K[0, 0]), "taken_at": taken,
               "jpeg_quality": quality, "width": w, "height": h, "index": g, **light}
        if has_gps:
            rec.update({"exif_lat_deg": elat, "exif_lon_deg": elon, "exif_alt_m": ealt})
        records.append((rel, rec))
    return records, task.place, _place_record(scene, lat0, lon0, alt0)


def _map_tasks(tasks: list[_Task], workers: int):
    """Yield each task's result, rendering in ``workers`` forked processes.

    Not index.executor's pool: a child forked from a parent whose OpenCV thread pool has run
    deadlocks when it calls ``cv2.setNumThreads`` (seen with OpenCV 5.1), which that pool's
    initializer does. Setting one thread in the parent *before* forking is safe, gives each
    worker a single OpenCV thread (the processes already use every core), and is undone after.
    (A spawn/forkserver pool would re-run unguarded ``__main__`` scripts.)
    """
    if workers <= 1 or len(tasks) <= 1:
        for task in tasks:
            yield _render_task(task)
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    n_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with ProcessPoolExecutor(max_workers=min(workers, len(tasks)),
                                 mp_context=mp.get_context("fork")) as pool:
            futs = {pool.submit(_render_task, t): t for t in tasks}
            for fut in as_completed(futs):
                task = futs[fut]
                try:
                    res = fut.result()
                except Exception as e:
                    for f in futs:
                        f.cancel()
                    raise RuntimeError(f"rendering photos {task.indices[0]}..{task.indices[-1]} "
                                       f"failed: {e}") from e
                yield res
    finally:
        cv2.setNumThreads(n_threads)


def texture_detail(width: int) -> float:
    """Texture resolution factor for photos ``width`` pixels wide (1.0 at 640, within [0.5, 2])."""
    return float(np.clip(width / 640.0, 0.5, 2.0))


def place_name(place: int, regions: int) -> str:
    """``r<region>_p<k>``: place ``place`` is the k-th place of region ``place % regions``."""
    return f"r{place % regions}_p{place // regions}"


def region_centers(seed: int, regions: int) -> np.ndarray:
    """(R, 3) float64 ``lat_deg, lon_deg, alt_m`` of region centres, > 1000 km apart.

    Region ``r`` lies in hemisphere quadrant ``r % 4`` (NE, SW, NW, SE) so every combination of
    GPS references occurs with a few regions.
    """
    rng = np.random.default_rng([seed, 0])
    signs = [(1, 1), (-1, -1), (1, -1), (-1, 1)]
    out = []
    for r in range(regions):
        sla, slo = signs[r % 4]
        for attempt in range(5000):
            lat = sla * rng.uniform(8, 58)
            lon = slo * rng.uniform(5, 175)
            min_km = 1500.0 if attempt < 2500 else 1000.0
            if all(haversine_km(lat, lon, o[0], o[1]) > min_km for o in out):
                break
        else:
            raise ValueError(f"could not place {regions} regions more than 1000 km apart")
        out.append((lat, lon, float(rng.uniform(5, 1200))))
    return np.array(out, dtype=np.float64).reshape(-1, 3)


def place_origins(seed: int, regions: int, places: int, centers: np.ndarray) -> np.ndarray:
    """(P, 3) float64 ``lat_deg, lon_deg, alt_m`` of place origins (3-80 km from their region centre)."""
    out = []
    for p in range(places):
        rng = np.random.default_rng([seed, 6, p])
        lat0, lon0, alt0 = centers[p % regions]
        d = rng.uniform(3e3, 80e3)
        b = rng.uniform(0, 2 * np.pi)
        lat, lon, _ = enu_to_geodetic(np.array([d * math.sin(b), d * math.cos(b), 0.0]), lat0, lon0, alt0)
        out.append((lat, lon, max(1.0, alt0 + rng.uniform(-60, 60))))
    return np.array(out, dtype=np.float64).reshape(-1, 3)


def _prepare_out(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not (out / GROUND_TRUTH).is_file():
            raise ValueError(f"{out} is not empty and holds no {GROUND_TRUTH}: refusing to write into it")
        # A previous synthetic collection: replace it whole, so no stale photo survives.
        shutil.rmtree(out / "images", ignore_errors=True)
        (out / GROUND_TRUTH).unlink()
        (out / TAGS_CSV).unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)


def generate(out_dir: str | os.PathLike, cfg: SynthConfig, workers: int | None = None,
             progress: Callable[[int], Any] | None = None) -> dict:
    """Write a synthetic collection to ``out_dir`` and return its ground truth.

    Parameters
    ----------
    out_dir : path
        Created if missing; must be empty or hold an earlier synthetic collection (replaced).
    cfg : SynthConfig
    workers : int, optional
        Processes (default: all cores; small collections render in this process). The result
        does not depend on it.
    progress : callable, optional
        Called with the number of photos finished by each completed task.

    Returns
    -------
    dict
        The content of ``OUT/ground_truth.json``: ``photos`` (path relative to OUT -> place,
        region (int), lat_deg, lon_deg, alt_m (exact camera centre), K, R, t (world to camera,
        ENU of the place), viewpoint, has_gps, plus focal_px, taken_at, exif_* (the noisy values
        written, when has_gps), center_enu, ...), ``places`` (name -> region, lat_deg, lon_deg,
        alt_m of the ENU origin, extent_m, planes, viewpoints, and with ``appearance_overlap``
        > 0 ``style_borrowed``: the other region and the style groups taken from it), ``regions`` (str(index) ->
        name, lat_deg, lon_deg, alt_m, style) and ``config``.
    """
    from index.executor import default_workers

    cfg.validate()
    out = Path(out_dir)
    _prepare_out(out)
    centers = region_centers(cfg.seed, cfg.regions)
    origins = place_origins(cfg.seed, cfg.regions, cfg.places, centers)
    geo = {p: tuple(float(v) for v in origins[p]) for p in range(cfg.places)}
    n_place_photos = cfg.places * cfg.per_place
    n_gps = round(cfg.gps_fraction * n_place_photos)
    gps_ids = frozenset(int(i) for i in np.random.default_rng([cfg.seed, 4]).permutation(n_place_photos)[:n_gps])
    for p in range(cfg.places):
        (out / "images" / place_name(p, cfg.regions)).mkdir(parents=True, exist_ok=True)
    if cfg.distractors:
        (out / "images" / DISTRACTOR_DIR).mkdir(parents=True, exist_ok=True)
    # Tasks are runs of photos of one place, so a worker builds each scene once (lru_cache);
    # places are split only when there are too few of them to keep every worker busy.
    n_workers = workers or default_workers()
    splits = max(1, math.ceil(2 * n_workers / max(1, cfg.places)))
    chunk = max(1, math.ceil(cfg.per_place / splits))
    tasks = []
    for p in range(cfg.places):
        idx = list(range(p * cfg.per_place, (p + 1) * cfg.per_place))
        for i in range(0, len(idx), chunk):
            tasks.append(_Task(str(out), cfg, geo, p, tuple(idx[i:i + chunk]), gps_ids))
    didx = list(range(n_place_photos, n_place_photos + cfg.distractors))
    for i in range(0, len(didx), 10):
        tasks.append(_Task(str(out), cfg, geo, None, tuple(didx[i:i + 10]), gps_ids))
    n_total = n_place_photos + cfg.distractors
    if workers is None and n_total < 24:
        workers = 1
    photos: dict[str, dict] = {}
    place_meta: dict[int, dict] = {}
    for records, place, meta in _map_tasks(tasks, n_workers if workers is None else workers):
        photos.update(records)
        if place is not None:
            place_meta[place] = meta
        if progress is not None:
            progress(len(records))
    photos = dict(sorted(photos.items(), key=lambda kv: kv[1]["index"]))
    places = {place_name(p, cfg.regions): place_meta[p] for p in range(cfg.places)}
    regions = {str(r): {"name": f"r{r}", "lat_deg": float(centers[r, 0]), "lon_deg": float(centers[r, 1]),
                        "alt_m": float(centers[r, 2]), "style": _jsonable(region_style(cfg.seed, r))}
               for r in range(cfg.regions)}
    conf = asdict(cfg)
    conf["jpeg_quality"] = list(cfg.jpeg_quality)
    if cfg.appearance_overlap == 0.0:
        # the default is left out so that a collection made without the option is
        # byte-identical to one made before it existed
        del conf["appearance_overlap"]
    if cfg.viewpoints == 0:
        del conf["viewpoints"]  # likewise
    gt = {"photos": photos, "places": places, "regions": regions, "config": conf,
          "conventions": {"pose": "x_cam = R @ X_enu + t (OpenCV: x right, y down, z forward)",
                          "pixels": "OpenCV: centre of the top-left pixel at (0, 0)",
                          "enu": "x east, y north, z up, metres, origin at the place's lat/lon/alt"}}
    write_tags_csv(out / TAGS_CSV, synth_tags(cfg, photos), cfg.seed)
    (out / GROUND_TRUTH).write_text(json.dumps(gt, indent=1))
    return gt


# Generic tags of a photo-sharing site, most frequent first (drawn Zipf-like): they occur in
# every place and so must never become a place's distinctive tag.
GENERIC_TAGS = ("travel", "vacation", "holiday", "city", "architecture", "trip", "summer",
                "building", "street", "europe", "canon", "nikon", "friends", "family", "sky",
                "old", "square", "night", "tourist", "geotagged", "2006", "2007", "photo", "me")
TAG_PLACE_P, TAG_REGION_P, TAG_MISLABEL_P = 0.7, 0.4, 0.05


def synth_tags(cfg: SynthConfig, photos: dict[str, dict]) -> list[tuple[str, list[str]]]:
    """The tags of every photo (deterministic for the seed; see the module notes).

    Parameters
    ----------
    cfg : SynthConfig
    photos : dict
        ``ground_truth["photos"]``: path -> record with ``place``, ``region``, ``index``.

    Returns
    -------
    list of (path, tags)
        In the order of ``photos``; ``tags`` may be empty.
    """
    zipf = 1.0 / np.arange(1, len(GENERIC_TAGS) + 1)
    zipf /= zipf.sum()
    names = [place_name(p, cfg.regions) for p in range(cfg.places)]
    out = []
    for path, rec in photos.items():
        rng = np.random.default_rng([cfg.seed, 9, int(rec["index"])])
        tags: list[str] = []
        if rec["place"] is not None:
            if rng.random() < TAG_PLACE_P:
                tags.append(rec["place"])
            if rng.random() < TAG_REGION_P:
                tags.append(f"r{rec['region']}")
            if len(names) > 1 and rng.random() < TAG_MISLABEL_P:
                tags.append(str(rng.choice([n for n in names if n != rec["place"]])))
        n_generic = int(rng.integers(1, 4) if rec["place"] is not None else rng.integers(0, 4))
        for i in rng.choice(len(GENERIC_TAGS), size=n_generic, replace=False, p=zipf):
            tags.append(GENERIC_TAGS[int(i)])
        order = rng.permutation(len(tags))
        out.append((path, [tags[int(i)] for i in order]))
    return out


def write_tags_csv(path: str | os.PathLike, tags: list[tuple[str, list[str]]], seed: int = 0) -> None:
    """Write ``path,tags`` rows; a third of the rows separate tags by commas, the rest by spaces."""
    import csv

    rng = np.random.default_rng([seed, 10])
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["path", "tags"])
        for rel, tt in tags:
            w.writerow([rel, ("," if rng.random() < 1 / 3 else " ").join(tt)])


def _jsonable(o):
    if isinstance(o, dict):
        return {k: _jsonable(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.generic):
        return o.item()
    return o


def read_ground_truth(out_dir: str | os.PathLike) -> dict:
    """Load ``OUT/ground_truth.json`` (K, R, t stay lists; wrap with ``np.asarray``)."""
    return json.loads((Path(out_dir) / GROUND_TRUTH).read_text())
