"""Synthetic time: dates over a span, daylight and seasons, lasting changes, events, transients.

Everything here is off unless ``placemine synth`` is given ``--time-span``, ``--lasting-changes``,
``--events`` or ``--transients``; without them the generator never calls this module and the
collections are the bytes they were before it existed. Its random numbers come from streams of
their own (``(seed, 13, ...)``), so a photo's camera, lighting and noise do not move when
time is switched on: only its appearance and its date do.

* **Dates** (``--time-span START:END``): an *object* place is photographed on visits spread
  uniformly over the span (one photographer per visit, one to a few photos each, a third of
  the places with one busy visit, as a tour group); an *event* place (``--events M``) gets a
  window of one to three days holding 80-95 % of its photos (many photographers, a few days),
  the rest spread over the span. A photo's hour lies within the daylight of its date at its
  place (sunrise to sunset from the solar declination, plus half an hour of dusk either side).
  EXIF ``DateTimeOriginal`` carries it, ``Model`` the photographer's camera
  (``synthcam-<n>``) and ``Artist`` the photographer (``synth photographer <id>``).
* **Daylight** (by hour, date and latitude): the sun's elevation sets the light level and its
  warmth (low sun: warm and dim; below the horizon: dusk), on the scene and on the sky.
* **Seasons** (by date and hemisphere): vegetation -- the distant skyline and grass grounds --
  cycles through bare (mid-January in the north), fresh green (late April), deep green
  (mid-July) and autumn orange (late October); snow covers grounds and roofs in mid-winter at
  latitudes above ~32 degrees, more the further from the equator.
* **Lasting changes** (``--lasting-changes K`` per place, dates in the middle 80 % of the
  span): a structure *added* to a facade (a ground-floor annex or a raised bay, a box of
  its own textures) or a facade *repainted* (a rectangle of its texture given another hue).
  A photo dated on or after a change's date shows it.
* **Events**: during its window an event place also shows temporary objects -- market stalls
  in front of the main facade and a banner on it -- and its photos are tagged with the event's
  word (``festival``, ``market``, ...) half of the time.
* **Transients** (``--transients P``): that share of place photos have one to three passing
  occluders (people, cars) drawn into the image; ``photos[path].transients`` gives their
  kinds and pixel boxes and ``--transient-truth`` writes each photo's occluder mask and the
  same photo without its occluders (same camera, light and noise, lossless).
"""

from __future__ import annotations

import copy
import datetime as _dt
import functools
import math
import re
from dataclasses import dataclass, replace

import cv2
import numpy as np

from placemine.synth.changes import added_structure, event_objects, repainted_facade
from placemine.synth.render import LABEL_GROUND, LABEL_SKY, LABEL_VERTICAL
from placemine.synth.scene import Plane, Scene, _pyramid, rounded_list
from placemine.synth.styles import texture_detail

CLEAN_DIR = "clean"
MASKS_DIR = "transient_masks"
# Words of an event in photo tags (Quack et al. 2008 tell events from objects partly by them).
EVENT_WORDS = ("festival", "concert", "market", "fair", "parade", "carnival")
EVENT_TAG_P = 0.5
EVENT_SHARE = (0.80, 0.95)  # share of an event's photos inside its window
# Key days of the vegetation cycle (northern hemisphere day of year) and their colours.
_VEG_DAYS = (15.0, 115.0, 196.0, 293.0)
_VEG_RGB = np.array([(112, 98, 82), (125, 175, 80), (70, 122, 52), (196, 122, 48)], np.float32)
_SNOW_RGB = np.array([240, 243, 250], np.float32)
_DATE = re.compile(r"\s*(\d{4}-\d{2}-\d{2})\s*:\s*(\d{4}-\d{2}-\d{2})\s*")


# --------------------------------------------------------------------------- options


def parse_time_span(value: str) -> str:
    """``"2015-01-01:2016-12-31"`` normalised (``""``: no span); ``ValueError`` otherwise."""
    if value is None or not str(value).strip():
        return ""
    m = _DATE.fullmatch(str(value))
    try:
        start, end = (_dt.date.fromisoformat(m.group(i)) for i in (1, 2)) if m else (None, None)
    except ValueError:
        start = None
    if start is None:
        raise ValueError(f"time_span must be START:END dates (YYYY-MM-DD:YYYY-MM-DD), not {value!r}")
    if end <= start:
        raise ValueError(f"time_span must end after it starts ({value!r})")
    return f"{start.isoformat()}:{end.isoformat()}"


def span_dates(span: str) -> tuple[_dt.date, _dt.date]:
    """The first and last day of a (normalised) time span."""
    a, b = span.split(":")
    return _dt.date.fromisoformat(a), _dt.date.fromisoformat(b)


def time_rules(cfg) -> tuple[tuple[bool, str], ...]:
    """The :meth:`SynthConfig.validate` rules of the time options (first broken one wins)."""
    try:
        span = parse_time_span(cfg.time_span)
    except ValueError as e:
        return ((True, str(e)),)
    days = (span_dates(span)[1] - span_dates(span)[0]).days + 1 if span else 0
    return (
        (not 0 <= cfg.lasting_changes <= 4, "lasting_changes must be between 0 and 4 per place"),
        (not 0 <= cfg.events <= cfg.places, "events must be between 0 and the number of places"),
        (not 0.0 <= cfg.transients <= 1.0, "transients must be in [0, 1]"),
        ((cfg.lasting_changes > 0 or cfg.events > 0) and not span,
         "lasting_changes and events need a time_span (--time-span START:END)"),
        (cfg.events > 0 and days < 7, "events need a time_span of at least 7 days"),
        (cfg.lasting_changes > 0 and days < 10, "lasting_changes need a time_span of at least 10 days"),
        (cfg.transient_truth and cfg.transients <= 0, "transient_truth needs transients > 0"),
    )


def timed(cfg) -> bool:
    """Whether any time option is on (else the generator never calls this module)."""
    return bool(cfg.time_span) or cfg.transients > 0


# --------------------------------------------------------------------------- sun and seasons


def sun_elevation_deg(lat_deg: float, day_of_year: float, hour: float) -> float:
    """Elevation of the sun (degrees) at local solar time ``hour`` (Cooper's declination)."""
    decl = math.radians(23.44) * math.sin(2 * math.pi * (284 + day_of_year) / 365.0)
    lat = math.radians(lat_deg)
    ha = math.radians(15.0 * (hour - 12.0))
    s = math.sin(lat) * math.sin(decl) + math.cos(lat) * math.cos(decl) * math.cos(ha)
    return math.degrees(math.asin(max(-1.0, min(1.0, s))))


def daylight_hours(lat_deg: float, day_of_year: float) -> tuple[float, float]:
    """Sunrise and sunset (local solar hours) of a day; polar day/night clip to 0-24 / 12-12."""
    decl = math.radians(23.44) * math.sin(2 * math.pi * (284 + day_of_year) / 365.0)
    c = -math.tan(math.radians(lat_deg)) * math.tan(decl)
    h0 = math.degrees(math.acos(max(-1.0, min(1.0, c)))) / 15.0
    return 12.0 - h0, 12.0 + h0


def season_look(lat_deg: float, day_of_year: float) -> tuple[np.ndarray, float]:
    """Vegetation colour (3,) float32 RGB and snow cover in [0, 1] of a day at a latitude.

    The vegetation colour interpolates cyclically between the key days of ``_VEG_DAYS``
    (shifted half a year south of the equator); snow grows in the coldest ~2 months with
    latitude above 32 degrees (full beyond 47).
    """
    doy = (day_of_year + (182.5 if lat_deg < 0 else 0.0)) % 365.0
    days = np.array(_VEG_DAYS + (_VEG_DAYS[0] + 365.0,))
    d = doy if doy >= days[0] else doy + 365.0
    k = int(np.searchsorted(days, d, side="right") - 1)
    a = (d - days[k]) / (days[k + 1] - days[k])
    veg = (1 - a) * _VEG_RGB[k % 4] + a * _VEG_RGB[(k + 1) % 4]
    winter = 0.5 + 0.5 * math.cos(2 * math.pi * (doy - 20.0) / 365.0)  # 1 on 20 January (north)
    snow = float(np.clip((winter - 0.8) / 0.2, 0, 1) * np.clip((abs(lat_deg) - 32.0) / 15.0, 0, 1))
    return veg.astype(np.float32), snow


def _light(el_deg: float) -> tuple[float, np.ndarray]:
    """Light level and per-channel warmth of the scene for a sun elevation."""
    level = 0.3 + 0.7 * float(np.clip(math.sin(math.radians(el_deg + 4.0)) / math.sin(math.radians(40.0)),
                                      0, 1)) ** 0.6
    warm = float(np.clip(1.0 - (el_deg - 2.0) / 25.0, 0, 1))
    return level, np.array([1 + 0.12 * warm, 1 - 0.03 * warm, 1 - 0.25 * warm], np.float32)


def apply_time_look(img: np.ndarray, labels: np.ndarray, planes_px: np.ndarray, scene: Scene,
                    lat_deg: float, when: _dt.datetime) -> tuple[np.ndarray, dict]:
    """Daylight and season on a rendering.

    Parameters
    ----------
    img : (h, w, 3) float32 RGB in [0, 255], from :func:`placemine.synth.render.render_view`.
    labels : (h, w) uint8 ground / vertical / sky of each pixel.
    planes_px : (h, w) int16 plane index of each pixel, -1 for the background.
    scene : the scene rendered (its planes' kinds, its style).
    lat_deg : float, latitude of the place (hemisphere and snow).
    when : datetime, local solar time of the photo.

    Returns
    -------
    img : (h, w, 3) float32, the changed rendering.
    look : dict
        ``sun_elevation_deg``, ``snow`` (cover in [0, 1]) and ``vegetation_rgb`` applied.
    """
    doy = when.timetuple().tm_yday
    el = sun_elevation_deg(lat_deg, doy, when.hour + when.minute / 60.0)
    veg, snow = season_look(lat_deg, doy)
    kinds = np.array([p.kind for p in scene.planes] + ["background"])
    kind_px = kinds[planes_px]  # -1 indexes "background"
    background = planes_px < 0
    ground = labels == LABEL_GROUND
    skyline = background & (labels == LABEL_VERTICAL)
    out = img.copy()
    # Vegetation: the distant hills, and grass grounds (near and far), keep their texture's
    # relative brightness and take the season's colour.
    ref_skyline = np.maximum(np.asarray(scene.style["skyline_rgb"], np.float32), 1.0)
    out[skyline] *= veg / ref_skyline * (ref_skyline.mean() / max(float(veg.mean()), 1.0))
    if scene.style["ground_kind"] == "grass":
        out[ground] *= veg / _VEG_RGB[2]
    if snow > 0:
        cover = ground | (kind_px == "roof")
        lum = out[cover].mean(1, keepdims=True)
        flake = _SNOW_RGB * (0.82 + 0.18 * lum / max(float(lum.mean()), 1.0)) if lum.size else _SNOW_RGB
        out[cover] = (1 - 0.9 * snow) * out[cover] + 0.9 * snow * flake
        out[skyline] = (1 - 0.6 * snow) * out[skyline] + 0.6 * snow * _SNOW_RGB
    level, warm = _light(el)
    sky = labels == LABEL_SKY
    out[~sky] *= level * warm
    # The sky dims less than the scene at dusk (it is the light source) and warms at the horizon.
    out[sky] *= (0.45 + 0.55 * level) * (1 + 0.6 * (warm - 1))
    return np.clip(out, 0, 255), {"sun_elevation_deg": round(el, 3), "snow": round(snow, 4),
                                  "vegetation_rgb": [round(float(v), 2) for v in veg]}


# --------------------------------------------------------------------------- places over time


@dataclass(frozen=True)
class Change:
    """A lasting change of a place from ``date`` on."""

    date: _dt.date
    kind: str  # "added" | "repainted"
    corners_enu: tuple  # ((x, y, z), ...): 8 box corners ("added") or 4 rectangle corners
    planes: tuple = ()  # "added": the new Planes
    plane_index: int = -1  # "repainted": the plane of scene.planes given a new texture
    pyramid: tuple = ()  # "repainted": its new texture pyramid

    def to_json(self) -> dict:
        rec = {"date": self.date.isoformat(), "kind": self.kind,
               "corners_enu": [rounded_list(c, 6) for c in self.corners_enu]}
        if self.kind == "repainted":
            rec["plane"] = self.plane_index
        return rec


@dataclass(frozen=True)
class Visit:
    """One photographer's visit: ``day`` (date), ``hour`` it starts, ``photographer`` id."""

    day: _dt.date
    hour: float
    photographer: int


@dataclass(frozen=True)
class PlaceTime:
    """A place's life over the span: kind, visits, changes and (events) window and objects."""

    kind: str  # "object" | "event"
    visits: tuple  # Visit, ...
    weights: tuple  # chance of each visit per photo
    changes: tuple  # Change, ... by date
    event_start: _dt.date | None = None
    event_days: int = 0
    event_share: float = 0.0
    event_word: str = ""
    event_visits: int = 0  # the first event_visits visits lie in the window
    event_objects: tuple = ()  # ("stall" | "banner", Plane list, corners), ...

    def in_event(self, day: _dt.date) -> bool:
        return self.event_start is not None and 0 <= (day - self.event_start).days < self.event_days

    def to_json(self) -> dict:
        rec = {"kind": self.kind, "changes": [c.to_json() for c in self.changes]}
        if self.kind == "event":
            end = self.event_start + _dt.timedelta(days=self.event_days - 1)
            rec["event"] = {"start": self.event_start.isoformat(), "end": end.isoformat(),
                            "days": self.event_days, "share": round(self.event_share, 4),
                            "word": self.event_word,
                            "objects": [{"kind": k, "corners_enu": [rounded_list(c, 6) for c in cs]}
                                        for k, _, cs in self.event_objects]}
        return rec


@functools.lru_cache(maxsize=8)
def event_places(seed: int, places: int, events: int) -> frozenset:
    """The places (indices) that are events: ``events`` of them, drawn from the seed."""
    return frozenset(int(p) for p in np.random.default_rng([seed, 13, 0]).permutation(places)[:events])


def _random_day(rng, start: _dt.date, n_days: int) -> _dt.date:
    return start + _dt.timedelta(days=int(rng.integers(0, n_days)))


def _visit_hour(rng, lat_deg: float, day: _dt.date, evening: bool = False) -> float:
    rise, sset = daylight_hours(lat_deg, day.timetuple().tm_yday)
    lo, hi = max(5.0, rise - 0.5), min(22.5, sset + (2.0 if evening else 0.5))
    return float(rng.uniform(lo, max(lo + 0.5, hi - 0.7)))


def place_time(cfg, scene: Scene, lat_deg: float) -> PlaceTime:
    """The life of ``scene``'s place over ``cfg.time_span`` (deterministic for the seed).

    Parameters
    ----------
    cfg : SynthConfig with a ``time_span``.
    scene : the place's scene (its planes carry the changes).
    lat_deg : float, latitude of the place (daylight hours of its visits).
    """
    rng = np.random.default_rng([cfg.seed, 13, 2, scene.place])
    start, end = span_dates(cfg.time_span)
    n_days = (end - start).days + 1
    is_event = scene.place in event_places(cfg.seed, cfg.places, cfg.events)
    n_visits = max(2, round(cfg.per_place / rng.uniform(1.5, 3.0)))
    visits, weights = [], []
    ev = {}
    if is_event:
        days = int(rng.integers(1, 4))
        ev_start = _random_day(rng, start, n_days - days + 1)
        share = float(rng.uniform(*EVENT_SHARE))
        n_in = max(2, round(n_visits * 1.5))
        for _ in range(n_in):
            day = ev_start + _dt.timedelta(days=int(rng.integers(0, days)))
            visits.append(Visit(day, _visit_hour(rng, lat_deg, day, evening=True), int(rng.integers(0, 100000))))
            weights.append(share / n_in)
        ev = {"event_start": ev_start, "event_days": days, "event_share": share,
              "event_word": str(EVENT_WORDS[int(rng.integers(len(EVENT_WORDS)))]), "event_visits": n_in}
        n_out = max(1, n_visits // 2)
        out_w = (1.0 - share) / n_out
    else:
        n_out, out_w = n_visits, 1.0 / n_visits
    window = ((ev_start, ev_start + _dt.timedelta(days=days)) if is_event else None)
    k = 0
    while k < n_out:
        day = _random_day(rng, start, n_days)
        if window and window[0] <= day < window[1]:
            continue  # the rest of an event's photos lie outside its window
        visits.append(Visit(day, _visit_hour(rng, lat_deg, day), int(rng.integers(0, 100000))))
        weights.append(out_w)
        k += 1
    if not is_event and rng.random() < 1 / 3:  # a busy visit (a tour group)
        weights[int(rng.integers(len(weights)))] *= 4.0
    w = np.array(weights)
    changes = _changes(cfg, scene, start, n_days)
    objects = event_objects(cfg, scene) if is_event else ()
    return PlaceTime("event" if is_event else "object", tuple(visits), tuple((w / w.sum()).tolist()),
                     changes, event_objects=objects, **ev)


def photo_moment(cfg, pt: PlaceTime, g: int) -> tuple[_dt.datetime, int]:
    """When photo ``g`` of a place was taken and by whom: ``(datetime, photographer id)``."""
    rng = np.random.default_rng([cfg.seed, 13, 1, g])
    v = pt.visits[int(rng.choice(len(pt.visits), p=np.asarray(pt.weights)))]
    secs = min(int((v.hour + rng.uniform(0, 0.7)) * 3600), 24 * 3600 - 1)
    when = _dt.datetime.combine(v.day, _dt.time(secs // 3600, secs // 60 % 60, secs % 60))
    return when, v.photographer


def distractor_moment(cfg, g: int) -> _dt.datetime:
    """A distractor's time: uniform over the span, during the day."""
    rng = np.random.default_rng([cfg.seed, 13, 1, g])
    start, end = span_dates(cfg.time_span)
    day = _random_day(rng, start, (end - start).days + 1)
    secs = int(rng.integers(8 * 3600, 19 * 3600))
    return _dt.datetime.combine(day, _dt.time(secs // 3600, secs // 60 % 60, secs % 60))


def exif_time(when: _dt.datetime) -> str:
    return f"{when:%Y:%m:%d %H:%M:%S}"


def camera_model(photographer: int) -> str:
    """The camera of a photographer (40 models: distinct cameras approximate photographers)."""
    return f"synthcam-{photographer % 40}"


def scene_at(scene: Scene, pt: PlaceTime, day: _dt.date) -> tuple[Scene, list[int], bool]:
    """The scene as it stands on ``day``: changes up to it applied, event objects while it lasts.

    Returns
    -------
    scene : Scene (``scene`` itself when nothing differs)
    changes : indices into ``pt.changes`` shown
    event : whether the event's temporary objects stand
    """
    shown = [i for i, c in enumerate(pt.changes) if day >= c.date]
    event = pt.in_event(day)
    key = (id(scene), id(pt), tuple(shown), event)
    if key not in _VARIANTS:
        if len(_VARIANTS) >= 8:
            _VARIANTS.clear()
        # scene and pt are kept in the value so their ids stay theirs while cached
        _VARIANTS[key] = (_variant(scene, pt, tuple(shown), event), scene, pt)
    return _VARIANTS[key][0], shown, event


_VARIANTS: dict = {}  # a few scene states per worker (scenes and planes are not hashable)


def _variant(scene: Scene, pt: PlaceTime, shown: tuple, event: bool) -> Scene:
    if not shown and not event:
        return scene
    planes = list(scene.planes)
    extra: list[Plane] = []
    for i in shown:
        c = pt.changes[i]
        if c.kind == "repainted":
            old = planes[c.plane_index]
            pyr = list(c.pyramid)
            if old is not scene.planes[c.plane_index]:
                # an earlier repaint of this facade stands: this one repaints its own
                # rectangle (the texels it changed) over it, it does not undo it
                tex = old.pyramid[0].copy()
                mine = np.any(c.pyramid[0] != scene.planes[c.plane_index].pyramid[0], axis=-1)
                tex[mine] = c.pyramid[0][mine]
                pyr = _pyramid(tex)
            planes[c.plane_index] = replace(old, pyramid=pyr)
        else:
            extra += c.planes
    if event:
        for _, pls, _ in pt.event_objects:
            extra += pls
    return replace(scene, planes=planes + extra)


# --------------------------------------------------------------------------- lasting changes


def _changes(cfg, scene: Scene, start: _dt.date, n_days: int) -> tuple:
    """``cfg.lasting_changes`` changes of a place, dated in the middle 80 % of the span."""
    out = []
    for k in range(cfg.lasting_changes):
        rng = np.random.default_rng([cfg.seed, 13, 3, scene.place, k])
        date = start + _dt.timedelta(days=int(rng.uniform(0.1, 0.9) * n_days))
        if rng.random() < 0.5:
            planes, corners = added_structure(rng, scene, texture_detail(cfg.width))
            out.append(Change(date, "added", corners, planes=tuple(planes)))
        else:
            i, pyr, corners = repainted_facade(rng, scene)
            out.append(Change(date, "repainted", corners, plane_index=i, pyramid=pyr))
    return tuple(sorted(out, key=lambda c: c.date))


# --------------------------------------------------------------------------- transients


@functools.lru_cache(maxsize=4)
def transient_ids(seed: int, n_place_photos: int, share: float) -> frozenset:
    """Global indices of the place photos with passing occluders (an exact share)."""
    n = round(share * n_place_photos)
    return frozenset(int(i) for i in np.random.default_rng([seed, 13, 5]).permutation(n_place_photos)[:n])


def draw_transients(img: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """One to three passing people or cars drawn over a rendering (image space, near the ground).

    Parameters
    ----------
    img : (h, w, 3) float32 RGB in [0, 255].
    rng : the photo's transient stream.

    Returns
    -------
    img : (h, w, 3) float32 with the occluders.
    mask : (h, w) uint8, 255 where an occluder covers the pixel.
    occluders : list of ``{"kind": "person" | "car", "bbox_px": [x0, y0, x1, y1]}`` (inclusive
        pixel bounds of the mask of each).
    """
    h, w = img.shape[:2]
    out = img.copy()
    mask = np.zeros((h, w), np.uint8)
    occluders = []
    for _ in range(int(rng.integers(1, 4))):
        one = np.zeros((h, w), np.uint8)
        layer = np.zeros((h, w, 3), np.float32)
        col = rng.uniform(20, 235, 3).tolist()
        if rng.random() < 0.6:
            kind = "person"
            ph = rng.uniform(0.25, 0.6) * h
            cx, feet = rng.uniform(0.05, 0.95) * w, rng.uniform(0.8, 1.1) * h
            bw = ph * 0.16
            for m, c in ((one, 255), (layer, col)):
                cv2.ellipse(m, (int(cx), int(feet - 0.55 * ph)), (int(bw), int(0.22 * ph)), 0, 0, 360, c, -1)
                cv2.circle(m, (int(cx), int(feet - 0.87 * ph)), max(2, int(0.07 * ph)), c, -1)
                for dx in (-0.4, 0.4):
                    cv2.line(m, (int(cx + dx * bw), int(feet - 0.35 * ph)), (int(cx + 1.2 * dx * bw), int(feet)),
                             c, max(2, int(0.06 * ph)))
            cv2.circle(layer, (int(cx), int(feet - 0.87 * ph)), max(2, int(0.07 * ph)),
                       rng.uniform(120, 220, 3).tolist(), -1)
        else:
            kind = "car"
            cw = rng.uniform(0.3, 0.6) * w
            ch = cw * rng.uniform(0.35, 0.45)
            x0, bottom = rng.uniform(-0.1, 0.9) * w, rng.uniform(0.85, 1.05) * h
            body = (int(x0), int(bottom - 0.6 * ch)), (int(x0 + cw), int(bottom - 0.15 * ch))
            cabin = np.array([[x0 + 0.2 * cw, bottom - 0.6 * ch], [x0 + 0.3 * cw, bottom - ch],
                              [x0 + 0.75 * cw, bottom - ch], [x0 + 0.85 * cw, bottom - 0.6 * ch]], np.int32)
            for m, c in ((one, 255), (layer, col)):
                cv2.rectangle(m, *body, c, -1)
                cv2.fillConvexPoly(m, cabin, c)
            cv2.fillConvexPoly(layer, cabin, (60, 70, 80))
            for fx in (0.2, 0.8):
                for m, c in ((one, 255), (layer, (25, 25, 25))):
                    cv2.circle(m, (int(x0 + fx * cw), int(bottom - 0.15 * ch)), max(2, int(0.14 * ch)), c, -1)
        sel = one > 0
        if not sel.any():
            continue
        out[sel] = layer[sel]
        mask |= one
        ys, xs = np.nonzero(sel)
        occluders.append({"kind": kind, "bbox_px": [int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max())]})
    return out, mask, occluders


# --------------------------------------------------------------------------- one photo


@dataclass
class TimedPhoto:
    """What the time options did to one photo (see :func:`timed_photo`)."""

    img: np.ndarray  # (h, w, 3) float32 to finish
    clean: np.ndarray | None  # the same without transients (None when it has none)
    mask: np.ndarray | None  # (h, w) uint8 occluder mask
    taken: str | None  # EXIF time, None: the generator's own
    model: str
    artist: str | None
    record: dict  # keys added to the photo's ground truth


def render_timed(cfg, scene: Scene, pt: PlaceTime | None, g: int, lat_deg: float, render) -> TimedPhoto:
    """Render place photo ``g`` at its moment: the scene of its date, daylight, season, transients.

    Parameters
    ----------
    cfg : SynthConfig
    scene : the place's scene (as built, without changes)
    pt : its :func:`place_time` (None without a time span)
    g : global photo index
    lat_deg : latitude of the place
    render : callable ``(scene, planes_px) -> (h, w, 3) float32``: the generator's
        :func:`~placemine.synth.render.render_view` call for this photo's camera (it fills
        the labels the generator asked for and ``planes_px``)
    """
    h, w = cfg.height, cfg.width
    rec: dict = {}
    taken, model, artist = None, "synthcam", None
    if pt is not None:
        when, who = photo_moment(cfg, pt, g)
        sc, shown, event = scene_at(scene, pt, when.date())
        planes_px = np.empty((h, w), np.int16)
        labels = np.empty((h, w), np.uint8)
        img = render(sc, planes_px, labels)
        img, look = apply_time_look(img, labels, planes_px, sc, lat_deg, when)
        taken, model, artist = exif_time(when), camera_model(who), f"synth photographer {who}"
        rec = {"photographer": who, "camera_model": model, **look, "changes_shown": shown}
        if pt.kind == "event":
            rec["event_objects"] = event
    else:
        img = render(scene, None, None)
    clean = mask = None
    if cfg.transients > 0:
        occl: list = []
        if g in transient_ids(cfg.seed, cfg.places * cfg.per_place, cfg.transients):
            clean = img
            img, mask, occl = draw_transients(img, np.random.default_rng([cfg.seed, 13, 6, g]))
        rec["transients"] = occl
    return TimedPhoto(img, clean, mask, taken, model, artist, rec)


def finish_both(finish, timed_photo: TimedPhoto, rng: np.random.Generator):
    """Finish a photo and, when it has transients, its clean twin with the very same draws.

    Returns ``(pix, light, clean_pix or None)``; ``rng`` advances as one finish does.
    """
    twin = copy.deepcopy(rng) if timed_photo.clean is not None else None
    pix, light = finish(timed_photo.img, rng)
    clean = finish(timed_photo.clean, twin)[0] if twin is not None else None
    return pix, light, clean


def add_event_tags(cfg, tags: list[tuple[str, list[str]]], photos: dict[str, dict],
                   place_times: dict[str, dict]) -> list[tuple[str, list[str]]]:
    """Photos of an event taken during it carry the event's word with probability ``EVENT_TAG_P``."""
    out = []
    for path, tt in tags:
        rec = photos[path]
        pt = place_times.get(rec["place"]) if rec["place"] is not None else None
        if pt is not None and rec.get("event_objects"):
            rng = np.random.default_rng([cfg.seed, 13, 7, int(rec["index"])])
            if rng.random() < EVENT_TAG_P:
                tt = [*tt, pt["event"]["word"]]
        out.append((path, tt))
    return out
