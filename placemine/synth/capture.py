"""Capture patterns of a place's photos: orbits and panoramas (``SynthConfig.capture``).

Finding Paths through the World's Photos (Snavely, Garg, Seitz & Szeliski, SIGGRAPH 2008)
observes that people photograph a place in a few recurring ways besides the free shots
from its popular viewpoints: they **orbit** an object (walking around it, keeping it in the
centre of the frame) and they shoot **panoramas** (one spot, turning the camera). This module
plans those groups so that their detection can be measured.

* ``free`` (the default): every photo is taken from the place's popular viewpoints, as before
  the option existed (the same bytes for a seed).
* ``orbit``: up to two orbit groups per place; ``panorama``: up to two panorama groups;
  ``mixed``: one of each (one only, alternating by place, when the place has too few photos).
  The other photos of the place stay free.

An **orbit** circles a point of interest on one of the street front's faces (layout frame:
facades face -y, cameras stand at y < 0) at 10-20 m, 1.6 m above the ground, over an arc of
60-90 degrees of azimuth centred within 15 degrees of the facade's normal, every photo looking
at the point (jitter: 1 degree of azimuth, 2 % of radius, 1 % of radius in the aim). A
**panorama** turns on one spot 14-26 m in front of the street front, kept 4 m away from the
place's viewpoints (so free photos are not taken from it): headings over 60-80 degrees (at
least 45: fewer where the street front is narrow, so that every frame shows it), a pitch of 0-8 degrees up, the centre moving by 3 cm (a hand-held pivot). A group has one
focal length (people do not zoom within a sequence): 0.8-1.1 x the width for an orbit,
0.75-0.95 x for a panorama (a panorama's neighbouring photos overlap by more than half).

Which photos of a place form which group is a random choice (a stream of its own, so the
photos' lighting, noise and times do not change); the order within a group runs along its
arc or its turn, independent of the file names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from placemine.synth.cameras import look_at
from placemine.synth.scene import Scene, rounded_list

CAPTURES = ("free", "orbit", "panorama", "mixed")


@dataclass(frozen=True)
class Shot:
    """One photo of a capture group: its camera and its place in the group."""

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    group: str  # "<place name>/<kind><j>", e.g. "r0_p1/orbit0"
    kind: str  # "orbit" or "panorama"
    order: int  # 0 at one end of the arc or turn


@dataclass(frozen=True)
class Plan:
    """A place's capture groups: ``shots`` by the photo's index within its place, and each
    group's record for ``ground_truth.json`` (``id``, ``kind``, ``photos`` in order,
    ``poi_enu`` / ``radius_m`` for an orbit, ``spot_enu`` for a panorama)."""

    shots: dict[int, Shot]
    groups: list[dict]


def group_sizes(per_place: int) -> list[int]:
    """Sizes of a place's groups: a third of its photos each (4-12), two groups when at least
    six free photos remain beside them (the free photos hold the model together: a panorama
    alone has no baseline to triangulate from), else one group leaving two free."""
    g = int(np.clip(round(0.3 * per_place), 4, 12))
    if per_place >= 2 * g + 6:
        return [g, g]
    return [min(g, max(per_place - 2, 0))] if per_place >= 6 else []


def _layout_fronts(scene: Scene) -> list[tuple[float, float, float, float]]:
    """``(x0, x1, y, height)`` of the facades facing the cameras, in the layout frame."""
    c, s = math.cos(scene.yaw_rad), math.sin(scene.yaw_rad)
    unrot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    out = []
    for p in scene.planes:
        n = unrot @ p.normal
        if p.kind != "facade" or n[1] > -0.99:
            continue
        o = unrot @ p.origin
        out.append((float(o[0]), float(o[0] + p.size_m[0]), float(o[1]), float(p.size_m[1])))
    return out


def _rotz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _K(f: float, w: int, h: int) -> np.ndarray:
    return np.array([[f, 0, w / 2.0], [0, f, h / 2.0], [0, 0, 1.0]])


def _orbit(rng: np.random.Generator, street: tuple, n: int, size_px: tuple[int, int], taken: list):
    """Cameras of one orbit (layout frame) and its record; ``street``: the facades facing the
    cameras (:func:`_layout_fronts`) and the nearest one's y."""
    fronts, y_min = street
    w, h = size_px
    widths = np.array([x1 - x0 for x0, x1, _, _ in fronts])
    for _ in range(50):  # a point of interest away from the earlier groups' points
        x0, x1, y, hgt = fronts[int(rng.choice(len(fronts), p=widths / widths.sum()))]
        poi = np.array([x0 + (x1 - x0) * rng.uniform(0.2, 0.8), y, min(hgt * rng.uniform(0.3, 0.5), 6.0)])
        if all(np.linalg.norm(poi[:2] - q[:2]) > 6.0 for q in taken):
            break
    taken.append(poi)
    radius = rng.uniform(10.0, 20.0)
    mid, span = math.radians(rng.uniform(-15, 15)), math.radians(rng.uniform(60, 90))
    f = rng.uniform(0.8, 1.1) * w
    cams = []
    for k in range(n):
        az = mid - span / 2 + span * k / max(n - 1, 1) + math.radians(rng.normal(0, 1.0))
        r = radius * (1 + rng.normal(0, 0.02))
        c = np.array([poi[0] + r * math.sin(az), poi[1] - r * math.cos(az), 1.6 + rng.normal(0, 0.05)])
        c[1] = min(c[1], y_min - 2.0)  # never inside a protruding front
        R, t = look_at(c, poi + rng.normal(0, 0.01 * radius, 3), math.radians(rng.normal(0, 1.0)))
        cams.append((_K(f, w, h), R, t))
    return cams, {"kind": "orbit", "poi": poi, "radius_m": round(float(radius), 6)}


def _panorama(rng: np.random.Generator, street: tuple, viewpoints: list, n: int, size_px: tuple[int, int],
              taken: list):
    """Cameras of one panorama (layout frame) and its record (``street`` as :func:`_orbit`'s)."""
    fronts, y_min = street
    w, h = size_px
    xl, xr = min(f[0] for f in fronts), max(f[1] for f in fronts)
    f = rng.uniform(0.75, 0.95) * w
    fov = 2 * math.atan(w / (2 * f))
    for _ in range(50):  # away from the viewpoints (free photos) and the earlier spots
        d = rng.uniform(14.0, 26.0)
        spot = np.array([rng.uniform(0.5 * xl, 0.5 * xr), y_min - d, 1.6])
        # headings that keep the street front in most of the frame (a turn past its ends
        # shows bare ground and sky, which nothing else of the place sees)
        lo = math.atan2(xl - spot[0], d) + 0.3 * fov
        hi = math.atan2(xr - spot[0], d) - 0.3 * fov
        if hi - lo >= math.radians(45) and all(np.linalg.norm(spot[:2] - q[:2]) > 4.0
                                                for q in list(viewpoints) + taken):
            break
    taken.append(spot)
    span = max(min(math.radians(rng.uniform(60, 80)), hi - lo), math.radians(30))
    mid = rng.uniform(lo + span / 2, hi - span / 2) if hi - lo > span else (lo + hi) / 2
    pitch = math.radians(rng.uniform(0, 8))
    cams = []
    for k in range(n):
        hd = mid - span / 2 + span * k / max(n - 1, 1) + math.radians(rng.normal(0, 0.5))
        c = spot + rng.normal(0, 0.03, 3)
        aim = np.array([math.sin(hd) * math.cos(pitch), math.cos(hd) * math.cos(pitch), math.sin(pitch)])
        R, t = look_at(c, c + 10.0 * aim, math.radians(rng.normal(0, 1.0)))
        cams.append((_K(f, w, h), R, t))
    return cams, {"kind": "panorama", "spot": spot}


def capture_plan(cfg, place: int, name: str, scene: Scene) -> Plan | None:
    """The capture groups of place ``place`` (None for ``free``; see the module notes), by the
    ``capture``, ``seed``, ``per_place`` and photo size of ``cfg`` (a
    :class:`placemine.synth.SynthConfig`).

    Returns
    -------
    Plan or None
        Cameras ``K, R, t`` (world to camera, the place's ENU frame, OpenCV) of the photos
        in groups, keyed by their index within the place (``0 .. per_place - 1``).
    """
    capture, seed, per_place, size_px = cfg.capture, cfg.seed, cfg.per_place, (cfg.width, cfg.height)
    if capture == "free":
        return None
    if capture not in CAPTURES:
        raise ValueError(f"capture must be one of {', '.join(CAPTURES)}")
    rng = np.random.default_rng([seed, 13, place])
    sizes = group_sizes(per_place)
    kinds = {"orbit": ["orbit", "orbit"], "panorama": ["panorama", "panorama"],
             "mixed": ["orbit", "panorama"] if len(sizes) == 2 else ["orbit" if place % 2 == 0 else "panorama"]}[capture]
    fronts = _layout_fronts(scene)
    y_min = min(f[2] for f in fronts)
    Rz = _rotz(scene.yaw_rad)
    unrot = Rz.T
    viewpoints = [unrot @ v["center"] for v in scene.viewpoints]
    members = rng.permutation(per_place)
    shots: dict[int, Shot] = {}
    groups = []
    taken_poi: list = []
    taken_spot: list = []
    start = 0
    counters = {"orbit": 0, "panorama": 0}
    for size, kind in zip(sizes, kinds, strict=False):
        if kind == "orbit":
            cams, rec = _orbit(rng, (fronts, y_min), size, size_px, taken_poi)
        else:
            cams, rec = _panorama(rng, (fronts, y_min), viewpoints, size, size_px, taken_spot)
        gid = f"{name}/{kind}{counters[kind]}"
        counters[kind] += 1
        idx = [int(i) for i in members[start:start + size]]
        start += size
        for order, (k, (K, R, t)) in enumerate(zip(idx, cams, strict=True)):
            # layout frame -> the place's ENU frame: X_layout = Rz^T X_enu
            R_enu = R @ unrot
            shots[k] = Shot(K, R_enu, t, gid, kind, order)
        out = {"id": gid, "kind": kind, "photos": [f"images/{name}/{k:04d}.jpg" for k in idx]}
        if kind == "orbit":
            out.update({"poi_enu": rounded_list(Rz @ rec["poi"]), "radius_m": rec["radius_m"]})
        else:
            out["spot_enu"] = rounded_list(Rz @ rec["spot"])
        groups.append(out)
    return Plan(shots, groups)


def shot_fields(shot: Shot | None) -> dict:
    """A photo's ``capture_group`` (None: a free photo) and ``capture_order`` for the ground truth."""
    return {"capture_group": shot.group if shot else None, "capture_order": shot.order if shot else None}
