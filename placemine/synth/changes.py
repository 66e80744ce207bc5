"""The geometry of what time adds to a place (:mod:`placemine.synth.time` dates it).

A lasting change is a structure *added* to the main front (a ground-floor annex or a raised
bay: a box with textures of another hue, :func:`added_structure`) or a rectangle of a front
facade *repainted* (:func:`repainted_facade`); an event puts market stalls before the main
facade and a banner on it (:func:`event_objects`). Planes are in ENU metres, like
:func:`placemine.synth.scene.build_scene`'s.
"""

from __future__ import annotations

import cv2
import numpy as np

from placemine.synth.scene import Plane, Scene, _pyramid, _rotz
from placemine.synth.styles import FACADE_PX_PER_M, facade_texture, ground_texture, texture_detail


def _layout(scene: Scene):
    """The place's rotation (layout frame -> ENU) and the main front's and portico's layout x-range.

    :func:`placemine.synth.scene.build_scene` lists the ground tiles first, then the main
    building's front, left, right and roof, then the portico's four faces.
    """
    Rz = _rotz(scene.yaw_rad)
    n_ground = sum(1 for p in scene.planes if p.kind == "ground")
    front, portico = scene.planes[n_ground], scene.planes[n_ground + 4]
    fx0 = float((Rz.T @ front.origin)[0])
    px0 = float((Rz.T @ portico.origin)[0])
    py = float((Rz.T @ portico.origin)[1])
    return Rz, n_ground, (fx0, fx0 + front.size_m[0]), (px0, px0 + portico.size_m[0]), front.size_m[1], -py


def _box(rng, style, Rz, box: tuple, detail: float, kind: str = "facade"):
    """Faces of the box ``(x0, x1, y0, y1, z0, z1)`` in the layout frame (front -y, left,
    right, top, and bottom when raised), rotated into ENU; returns (planes, 8 corners ENU)."""
    x0, x1, y0, y1, z0, z1 = box
    z = np.array([0.0, 0.0, 1.0])
    ppm = FACADE_PX_PER_M * detail
    h = z1 - z0
    planes = []
    for n, start, width in ((np.array([0, -1.0, 0]), np.array([x0, y0, z1]), x1 - x0),
                            (np.array([-1.0, 0, 0]), np.array([x0, y1, z1]), y1 - y0),
                            (np.array([1.0, 0, 0]), np.array([x1, y0, z1]), y1 - y0)):
        u = np.cross(z, n)
        planes.append(Plane(kind, Rz @ start, Rz @ u, Rz @ -z, (float(width), float(h)), Rz @ n,
                            pyramid=_pyramid(facade_texture(rng, style, width, h, ppm, ground_floor=z0 == 0))))
    top = ground_texture(rng, {**style, "ground_kind": "asphalt",
                               "ground_rgb": list(np.array(style["facades"][0]) * 0.6)},
                         x1 - x0, y1 - y0, px_per_m=12.0 * detail)
    planes.append(Plane("roof", Rz @ np.array([x0, y1, z1]), Rz @ np.array([1.0, 0, 0]), Rz @ np.array([0, -1.0, 0]),
                        (float(x1 - x0), float(y1 - y0)), Rz @ z, pyramid=_pyramid(top)))
    if z0 > 0:
        planes.append(Plane("facade", Rz @ np.array([x0, y0, z0]), Rz @ np.array([1.0, 0, 0]),
                            Rz @ np.array([0, 1.0, 0]), (float(x1 - x0), float(y1 - y0)), Rz @ -z,
                            pyramid=_pyramid(top)))
    corners = [Rz @ np.array([x, y, zz]) for zz in (z0, z1) for y in (y0, y1) for x in (x0, x1)]
    return planes, tuple(tuple(float(v) for v in c) for c in corners)


def _other_style(rng, style: dict) -> dict:
    """The place's style with a facade palette of the opposite hue (a new structure stands out)."""
    import colorsys

    hue = (style["hue"] + rng.uniform(0.35, 0.65)) % 1.0
    cols = [(np.array(colorsys.hsv_to_rgb(hue, rng.uniform(0.35, 0.7), rng.uniform(0.5, 0.9))) * 255).tolist()
            for _ in range(2)]
    return {**style, "facades": cols, "hue": hue}


def added_structure(rng, scene: Scene, detail: float) -> tuple[list[Plane], tuple]:
    """An annex on the ground or a raised bay on the main front, beside the portico."""
    Rz, _, (fx0, fx1), (px0, px1), H, _ = _layout(scene)
    left, right = (fx0 + 0.4, px0 - 0.4), (px1 + 0.4, fx1 - 0.4)
    lo, hi = max((left, right), key=lambda s: s[1] - s[0])
    room = max(hi - lo, 1.0)
    w = float(min(room, rng.uniform(2.5, 6.0)))
    x0 = lo + rng.uniform(0, room - w)
    style = _other_style(rng, scene.style)
    if rng.random() < 0.5:  # annex
        depth, z0, z1 = rng.uniform(1.5, 3.0), 0.0, rng.uniform(2.5, min(4.5, 0.8 * H))
    else:  # raised bay
        z0 = max(2.5, 0.35 * H)
        depth, z1 = rng.uniform(0.8, 1.5), min(H - 0.3, z0 + rng.uniform(2.0, 3.0))
    return _box(rng, style, Rz, (x0, x0 + w, -depth, -0.02, z0, z1), detail)


def repainted_facade(rng, scene: Scene) -> tuple[int, tuple, tuple]:
    """A rectangle of a front facade's texture given another hue: ``(plane index, pyramid, corners)``."""
    Rz, n_ground, *_ = _layout(scene)
    fronts = [i for i, p in enumerate(scene.planes)
              if p.kind == "facade" and float((Rz.T @ p.normal)[1]) < -0.99]
    i = n_ground if rng.random() < 0.7 or len(fronts) == 1 else int(rng.choice(fronts))
    pl = scene.planes[i]
    tex = pl.pyramid[0].copy()
    th, tw = tex.shape[:2]
    r = rng.random()
    if r < 0.4:  # the whole facade
        a0, a1, b0, b1 = 0.0, 1.0, 0.0, 1.0
    elif r < 0.7:  # the ground floor band (b runs down from the top)
        a0, a1, b0, b1 = 0.0, 1.0, rng.uniform(0.4, 0.7), 1.0
    else:  # a vertical bay
        a0 = rng.uniform(0, 0.5)
        a0, a1, b0, b1 = a0, a0 + rng.uniform(0.3, 0.5), 0.0, 1.0
    c0, c1, r0, r1 = round(a0 * tw), round(min(a1, 1.0) * tw), round(b0 * th), round(b1 * th)
    hsv = cv2.cvtColor(tex[r0:r1, c0:c1], cv2.COLOR_RGB2HSV).astype(np.int32)
    hsv[..., 0] = (hsv[..., 0] + int(rng.integers(45, 135))) % 180
    hsv[..., 1] = np.clip(hsv[..., 1] * 0.5 + 90, 0, 255)
    tex[r0:r1, c0:c1] = cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2RGB)
    wm, hm = pl.size_m
    a1 = min(a1, 1.0)
    corners = tuple(tuple(float(v) for v in pl.origin + a * wm * pl.u_axis + b * hm * pl.v_axis)
                    for a, b in ((a0, b0), (a1, b0), (a1, b1), (a0, b1)))
    return i, tuple(_pyramid(tex)), corners


def _stall_texture(rng, w_m: float, h_m: float, ppm: float) -> np.ndarray:
    """Striped awning cloth with wares below: bright, temporary, full of corners."""
    W, H = max(8, round(w_m * ppm)), max(8, round(h_m * ppm))
    c1, c2 = (rng.uniform(60, 255, 3) for _ in range(2))
    stripe = max(2, int(rng.uniform(0.15, 0.4) * ppm))
    img = np.empty((H, W, 3), np.float32)
    cols = (np.arange(W) // stripe) % 2 == 0
    img[:, cols] = c1
    img[:, ~cols] = c2
    awn = int(H * rng.uniform(0.25, 0.4))
    for _ in range(int(rng.integers(15, 40))):
        x, y = int(rng.uniform(0, W)), int(rng.uniform(awn, H))
        cv2.circle(img, (x, y), int(rng.uniform(0.05, 0.2) * ppm) + 1, rng.uniform(0, 255, 3).tolist(), -1)
    img[awn:] = 0.55 * img[awn:] + 0.45 * rng.uniform(40, 120, 3)
    img += rng.normal(0, 6, (H, W, 1)).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def event_objects(cfg, scene: Scene) -> tuple:
    """Market stalls in front of the main facade and a banner on it (stand during the event)."""
    rng = np.random.default_rng([cfg.seed, 13, 4, scene.place])
    Rz, _, (fx0, fx1), _, H, pd = _layout(scene)
    ppm = FACADE_PX_PER_M * texture_detail(cfg.width)
    out = []
    x = fx0 + rng.uniform(0, 2.0)
    y0 = -(pd + rng.uniform(1.5, 3.0))
    while len(out) < 5:
        w = rng.uniform(2.0, 3.5)
        if x + w > fx1:
            break
        d, h = rng.uniform(1.5, 2.5), rng.uniform(2.2, 2.8)
        y = y0 - rng.uniform(0, 1.5)
        planes = []
        corners = [Rz @ np.array([xx, yy, zz]) for zz in (0.0, h) for yy in (y - d, y) for xx in (x, x + w)]
        z = np.array([0.0, 0.0, 1.0])
        for n, start, width in ((np.array([0, -1.0, 0]), np.array([x, y - d, h]), w),
                                (np.array([-1.0, 0, 0]), np.array([x, y, h]), d),
                                (np.array([1.0, 0, 0]), np.array([x + w, y - d, h]), d)):
            u = np.cross(z, n)
            planes.append(Plane("facade", Rz @ start, Rz @ u, Rz @ -z, (float(width), float(h)), Rz @ n,
                                pyramid=_pyramid(_stall_texture(rng, width, h, ppm))))
        out.append(("stall", tuple(planes), tuple(tuple(float(v) for v in c) for c in corners)))
        x += w + rng.uniform(0.8, 3.0)
    # A banner across the upper main front, 5 cm before it.
    bw = (fx1 - fx0) * rng.uniform(0.4, 0.7)
    bx = fx0 + rng.uniform(0, (fx1 - fx0) - bw)
    bh = min(rng.uniform(1.0, 1.8), 0.3 * H)
    bz = H * rng.uniform(0.6, 0.85)
    tex = _stall_texture(rng, bw, bh, ppm)
    origin = np.array([bx, -0.05, bz])
    banner = Plane("facade", Rz @ origin, Rz @ np.array([1.0, 0, 0]), Rz @ np.array([0, 0, -1.0]),
                   (float(bw), float(bh)), Rz @ np.array([0, -1.0, 0]), pyramid=_pyramid(tex))
    out.append(("banner", (banner,), tuple(tuple(float(v) for v in c) for c in banner.corners())))
    return tuple(out)
