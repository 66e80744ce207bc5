"""A synthetic webcam: photos of one place from one fixed spot over months, with ground truth.

What a fixed outdoor camera (the AMOS / TILDE webcams) records: the same view every time, the
camera shaking by a few pixels, the light changing with the hour and the season, passers-by
(transient occluders) in some photos and, from a known date on, a lasting change (a patch of
the facade repainted). The view is one rendered photo of a synthetic place
(:func:`placemine.synth.scene.build_scene`), larger than the frames; each photo is a crop
of it through a small homography, so the truth of every photo is exact: its homography from
the view, its occluders, whether the change is in it, and the same photo without occluders
(``clean/``) to score a temporal filter against.
"""

from __future__ import annotations

import datetime as _dt
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from index.config import setting

GROUND_TRUTH = "fixed_spot.json"


@dataclass(frozen=True)
class FixedSpotConfig:
    """Settings of a synthetic webcam.

    Parameters
    ----------
    photos : int
    width, height : int
        Photo size in pixels.
    days : int
        The photos' span: one photo every ``days / photos`` days from ``start``, at a random
        hour between 08:00 and 18:00.
    start : str
        First day, ``YYYY-MM-DD``.
    shake_px : float
        Standard deviation of the camera's shake (translation, px; rotation and zoom in
        proportion).
    transients : float
        Share of photos with passing occluders (one to three flat-coloured boxes).
    change_at : float
        Where in the span the lasting change happens (0..1; outside it: no change).
    seed : int
    """

    photos: int = setting(40, "Photos.", min=2)
    width: int = setting(640, "Photo width, px.", min=64)
    height: int = setting(480, "Photo height, px.", min=48)
    days: int = setting(240, "Days the photos span.", min=1)
    start: str = setting("2013-03-01", "First day (YYYY-MM-DD).")
    shake_px: float = setting(3.0, "Camera shake, px (standard deviation).", min=0)
    transients: float = setting(0.3, "Share of photos with passing occluders.", min=0, max=1)
    change_at: float = setting(0.5, "Where in the span the lasting change happens (0..1).")
    seed: int = setting(0, "Everything derives from it.")

    def __post_init__(self) -> None:
        _dt.date.fromisoformat(self.start)
        if self.photos < 2:
            raise ValueError(f"photos must be >= 2, not {self.photos}")
        if not 0 <= self.transients <= 1:
            raise ValueError(f"transients must be in [0, 1], not {self.transients}")


def _view(cfg: FixedSpotConfig, margin: int) -> np.ndarray:
    """The fixed camera's view, rendered ``margin`` px larger than the photos on every side."""
    from placemine.synth.cameras import look_at
    from placemine.synth.generate import texture_detail
    from placemine.synth.render import render_view
    from placemine.synth.scene import build_scene

    w, h = cfg.width + 2 * margin, cfg.height + 2 * margin
    scene = build_scene(cfg.seed, 1, 0, texture_detail(w), 0.0, 0)
    vp = scene.viewpoints[0]
    R, t = look_at(vp["center"], vp["target"], 0.0)
    f = 0.9 * w
    K = np.array([[f, 0, w / 2.0], [0, f, h / 2.0], [0, 0, 1.0]])
    return np.clip(render_view(scene, (K, R, t), (w, h)), 0, 255).astype(np.uint8)


def _shake(rng: np.random.Generator, cfg: FixedSpotConfig, margin: int) -> np.ndarray:
    """(3, 3) view px -> photo px: the crop at ``margin`` moved by the shake."""
    s = cfg.shake_px
    ang = rng.normal(0, s / max(cfg.width, 1))           # radians: s px at the border
    zoom = 1.0 + rng.normal(0, s / max(cfg.width, 1))
    tx, ty = rng.normal(0, s, 2)
    cx, cy = cfg.width / 2.0, cfg.height / 2.0
    c, si = np.cos(ang) * zoom, np.sin(ang) * zoom
    # rotate and zoom about the photo centre, then shift
    A = np.array([[c, -si, cx - c * cx + si * cy + tx], [si, c, cy - si * cx - c * cy + ty], [0, 0, 1.0]])
    crop = np.array([[1, 0, -margin], [0, 1, -margin], [0, 0, 1.0]])
    return A @ crop


def _light(rng: np.random.Generator, day_of_year: int, hour: float) -> np.ndarray:
    """Per-channel gain of a photo: brighter at midday and in summer, warmer at the ends of
    the day. (3,) float32."""
    season = 0.85 + 0.15 * np.sin(2 * np.pi * (day_of_year - 80) / 365.0)
    daylight = 0.75 + 0.25 * np.sin(np.pi * (hour - 6.0) / 14.0)
    warm = 0.08 * abs(hour - 13.0) / 5.0
    g = season * daylight * (1.0 + rng.normal(0, 0.03))
    return np.array([g * (1 + warm), g, g * (1 - warm)], np.float32)


def generate_fixed_spot(out_dir: str | Path, cfg: FixedSpotConfig = FixedSpotConfig()) -> dict:
    """Write ``images/webcam/NNNN.jpg`` (dated EXIF), ``clean/NNNN.png`` (the same photos
    without occluders) and ``fixed_spot.json``.

    Returns
    -------
    dict
        The ground truth: ``config``; ``change``: ``{"date", "box_view": [x0, y0, x1, y1]}``
        (view px; None without a change); ``photos``: path -> ``{"taken_at" (EXIF format),
        "view_to_photo" (3x3), "occluders": [[x0, y0, x1, y1], ...] (photo px),
        "changed": bool, "clean": png path}``.
    """
    import cv2

    from placemine.synth.exif import make_exif, save_jpeg

    out = Path(out_dir)
    (out / "images" / "webcam").mkdir(parents=True, exist_ok=True)
    (out / "clean").mkdir(parents=True, exist_ok=True)
    margin = int(np.ceil(6 * cfg.shake_px)) + 8
    view = _view(cfg, margin).astype(np.float32)
    rng = np.random.default_rng([cfg.seed, 41])
    vh, vw = view.shape[:2]
    # the lasting change: a facade patch repainted, in the middle third of the view
    bw, bh = vw // 6, vh // 6
    x0 = int(rng.integers(vw // 3, 2 * vw // 3 - bw))
    y0 = int(rng.integers(vh // 3, 2 * vh // 3 - bh))
    box = [x0, y0, x0 + bw, y0 + bh]
    changed_view = view.copy()
    changed_view[y0:y0 + bh, x0:x0 + bw] = 0.35 * view[y0:y0 + bh, x0:x0 + bw] + 0.65 * np.array([200, 40, 40])
    start = _dt.datetime.fromisoformat(cfg.start)
    change_date = start + _dt.timedelta(days=cfg.change_at * cfg.days) if 0 <= cfg.change_at <= 1 else None
    photos = {}
    for k in range(cfg.photos):
        prng = np.random.default_rng([cfg.seed, 42, k])
        day = start + _dt.timedelta(days=cfg.days * k / cfg.photos)
        hour = float(prng.uniform(8, 18))
        taken = day.replace(hour=int(hour), minute=int(hour % 1 * 60), second=int(prng.integers(0, 60)))
        changed = change_date is not None and taken >= change_date
        src = changed_view if changed else view
        M = _shake(prng, cfg, margin)
        img = cv2.warpPerspective(src, M, (cfg.width, cfg.height), flags=cv2.INTER_LINEAR)
        img = img * _light(prng, taken.timetuple().tm_yday, hour)
        clean = np.clip(img + prng.normal(0, 1.5, img.shape), 0, 255).astype(np.uint8)
        occ = []
        pix = clean.copy()
        if prng.random() < cfg.transients:
            for _ in range(int(prng.integers(1, 4))):
                ow, oh = int(prng.integers(cfg.width // 12, cfg.width // 5)), int(prng.integers(cfg.height // 6, cfg.height // 3))
                ox, oy = int(prng.integers(0, cfg.width - ow)), int(prng.integers(cfg.height // 3, cfg.height - oh))
                pix[oy:oy + oh, ox:ox + ow] = prng.integers(0, 256, 3)
                occ.append([ox, oy, ox + ow, oy + oh])
        rel = f"images/webcam/{k:04d}.jpg"
        stamp = f"{taken:%Y:%m:%d %H:%M:%S}"
        save_jpeg(out / rel, pix, 95, make_exif((cfg.width, cfg.height), None, stamp, None))
        cv2.imwrite(str(out / "clean" / f"{k:04d}.png"), clean[..., ::-1])
        photos[rel] = {"taken_at": stamp, "view_to_photo": M.tolist(), "occluders": occ, "changed": bool(changed),
                       "clean": f"clean/{k:04d}.png"}
    gt = {"config": asdict(cfg), "margin_px": margin,
          "change": None if change_date is None else {"date": change_date.isoformat(), "box_view": box},
          "photos": photos}
    (out / GROUND_TRUTH).write_text(json.dumps(gt, indent=1))
    return gt
