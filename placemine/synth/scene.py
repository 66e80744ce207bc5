"""The 3D scene of a place: textured rectangles (:class:`Plane`) of a main building, its
neighbours and the ground, in the place's local ENU frame (metres).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from placemine.synth.styles import (
    FACADE_PX_PER_M,
    GROUND_PX_PER_M,
    facade_texture,
    ground_texture,
    place_style,
)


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
        return {"kind": self.kind, "origin": rounded_list(self.origin), "u_axis": rounded_list(self.u_axis),
                "v_axis": rounded_list(self.v_axis), "size_m": [round(float(s), 6) for s in self.size_m],
                "normal": rounded_list(self.normal)}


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


def rounded_list(a, nd: int = 9) -> list:
    return [round(float(v), nd) for v in np.asarray(a).ravel()]


def _pyramid(tex: np.ndarray, min_side: int = 16) -> list[np.ndarray]:
    levels = [tex]
    while min(levels[-1].shape[:2]) >= 2 * min_side and len(levels) < 7:
        levels.append(cv2.pyrDown(levels[-1]))
    return levels


def _rotz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _box_faces(rng, style, box: tuple, detail=1.0, front_only=False, skip=()) -> list[Plane]:
    """Front (-y), left (-x), right (+x) faces and roof of an axis-aligned box (layout frame)
    ``box = (x0, x1, y0, y1, h)`` (metres; its foot on the ground).

    Back faces are omitted: every camera stands on the -y side of the scene, where they are
    always culled (and the front faces occlude them in any case).
    """
    x0, x1, y0, y1, h = box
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
    planes = _box_faces(trng, style, (-W / 2, W / 2, 0.0, D, H), detail)
    # A protruding portico or tower makes the main facade non-planar (SfM needs depth).
    pw = W * rng.uniform(0.2, 0.35)
    px = rng.uniform(-W / 4, W / 4)
    pd = rng.uniform(1.5, 3.0)
    ph = H * (rng.uniform(0.35, 0.6) if rng.random() < 0.6 else rng.uniform(1.15, 1.5))
    planes += _box_faces(trng, style, (px - pw / 2, px + pw / 2, -pd, 0.0, ph), detail)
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
        planes += _box_faces(trng, style, (x0, x1, yf, yf + rng.uniform(6, 12), h2), detail)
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
