"""Region and place styles (palettes, window grids, skies, grounds) and the procedural
textures drawn from them (facades, grounds, distractors).
"""

from __future__ import annotations

import colorsys

import cv2
import numpy as np

# Texture resolution (texels per metre): facades are seen at ~1 texel per pixel from the
# typical 15-30 m viewing distance at 640 px; the ground is mostly seen obliquely and blurred.
FACADE_PX_PER_M = 32.0
GROUND_PX_PER_M = 12.0


def texture_detail(width: int) -> float:
    """Texture resolution factor for photos ``width`` pixels wide (1.0 at 640, within [0.5, 2])."""
    return float(np.clip(width / 640.0, 0.5, 2.0))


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


def _glyphs(rng, img, box, colour, scale) -> None:
    """Random text-like strokes inside ``box`` ``(x0, y0, x1, y1)``: dense, distinctive corners
    for SIFT."""
    x0, y0, x1, y1 = box
    hgt = max(4, int((y1 - y0) * rng.uniform(0.4, 0.7)))
    x = x0 + 2
    ybase = int((y0 + y1) / 2 + hgt / 2)
    while x < x1 - hgt * 0.6:
        gw = int(hgt * rng.uniform(0.35, 0.8))
        pts = np.stack([rng.integers(x, x + gw + 1, 4), rng.integers(ybase - hgt, ybase + 1, 4)], 1)
        cv2.polylines(img, [pts.astype(np.int32)], False, colour, max(1, int(scale)), cv2.LINE_AA)
        x += gw + max(2, int(hgt * 0.2))


def _speckles(rng, img, base, density_per_m2: float, ppm: float, blobs=((0.04, 0.22), 45.0)) -> None:
    """Small blobs of random contrast (weathering, stones, gravel): multi-scale SIFT blobs;
    ``blobs``: their range of radii in metres and their contrast."""
    r_m, contrast = blobs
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


def facade_texture(rng: np.random.Generator, style: dict, w_m: float, h_m: float,  # noqa: C901 - a procedural texture: one branch per facade element (floors, windows, shops, posters, graffiti, stains)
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
                _glyphs(rng, img, (p0[0], sy0, p1[0], sy1), _jit(rng, (255 - np.array(sign)) * 0.8, 20),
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
    _speckles(rng, img, base, density_per_m2=4.0, ppm=px_per_m, blobs=((0.08, 0.5), 35.0))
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
