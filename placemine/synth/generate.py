"""Generating a collection: the world's layout (regions, places, viewpoints), rendering
tasks in parallel, the photos, ``ground_truth.json`` and ``tags.csv`` (Flickr-like tags) on disk.
"""

from __future__ import annotations

import datetime as _dt
import functools
import json
import math
import os
import shutil
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from geoloc.geo import haversine_km
from index.config import setting
from index.photofiles import IGNORE_MARKER
from placemine.synth import time as st
from placemine.synth.cameras import camera_center, look_at
from placemine.synth.capture import CAPTURES, capture_plan, shot_fields
from placemine.synth.exif import make_exif, save_jpeg
from placemine.synth.geodesy import enu_to_geodetic
from placemine.synth.render import LABEL_VERTICAL, finish_photo, render_view
from placemine.synth.scene import Scene, build_scene, rounded_list
from placemine.synth.styles import random_texture, region_style, texture_detail
from placemine.synth.time import CLEAN_DIR, MASKS_DIR, parse_time_span, time_rules, timed

GROUND_TRUTH = "ground_truth.json"
TAGS_CSV = "tags.csv"
DISTRACTOR_DIR = "distractors"
LABELS_DIR = "labels"


def parse_quality(value: str | tuple) -> tuple[int, int]:
    """``"80-95"`` (or ``"90"``) -> ``(80, 95)``; ``ValueError`` otherwise."""
    import re

    if not isinstance(value, str):
        return tuple(int(v) for v in value)
    m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", value)
    if not m:
        raise ValueError(f"{value!r} is not LOW-HIGH (e.g. 80-95)")
    lo = int(m.group(1))
    return lo, int(m.group(2) or lo)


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
    labels : bool
        Write a label image per photo (``photos[path].labels`` in the ground truth: its path
        relative to OUT, ``labels/`` + the photo's path under ``images/`` as ``.png``), uint8
        0 ground, 1 vertical (facades, roofs, the distant skyline), 2 sky at each pixel centre:
        the plane that wins the renderer's own depth test. A distractor (a close-up of one
        surface filling the frame) is all vertical. Photos and ground truth are otherwise the
        same bytes as without it.
    capture : str
        ``free`` (the default): every photo from the place's popular viewpoints, the
        collections made before this option existed. ``orbit``, ``panorama``, ``mixed``:
        some photos of each place form orbits (circling a point of interest) or panoramas
        (one spot, turning), see :mod:`placemine.synth.capture`; ``photos[path].capture_group``
        (null for a free photo) and ``capture_order``, and ``places[name].capture_groups``
        record them.
    time_span : str
        ``START:END`` (ISO dates): photos are dated within it, with daylight, seasons, lasting
        changes and events (see :mod:`placemine.synth.time`); ``""`` (the default) keeps the
        collections made before it existed.
    lasting_changes : int
        Changes per place (a structure added, a facade repainted) on a date of the span.
    events : int
        Places that are events (most photos within one to three days, with temporary objects).
    transients : float
        Share of place photos with passing occluders (people, cars).
    transient_truth : bool
        Also write each occluded photo's occluder mask and the photo without its occluders.
    """

    places: int = setting(4, "Number of places (3D scenes).", min=0)
    per_place: int = setting(20, "Photos per place.", min=1)
    regions: int = setting(2, "Regions: places of one region look alike; regions are > 1000 km apart.",
                           min=1, max=60)
    distractors: int = setting(0, "Photos of random textures that belong to no place.", min=0)
    # one option, --size WxH, sets both (see placemine/commands/synth.py)
    width: int = setting(640, "Photo width in pixels.", cli=False)
    height: int = setting(480, "Photo height in pixels.", cli=False)
    gps_fraction: float = setting(1.0, "Share of place photos with EXIF GPS.", min=0.0, max=1.0)
    seed: int = setting(0, "Everything derives from it.")
    gps_noise_m: float = setting(0.0, "Noise (metres, per axis) added to the EXIF GPS; ground truth stays "
                                      "exact.", min=0.0)
    jpeg_quality: tuple = setting((80, 95), "Range of JPEG qualities.", parse=parse_quality,
                                  show=lambda q: f"{q[0]}-{q[1]}", metavar="LO-HI")
    appearance_overlap: float = setting(
        0.0, "Probability that each part of a place's look (facade palette, sky, ground, lighting, ...) "
             "comes from one other region instead of its own: 0 keeps regions visually distinct, higher "
             "values tie appearance to region only statistically (im2gps-like).", min=0.0, max=1.0)
    viewpoints: int = setting(0, "V > 0: V well-separated viewpoint clusters per place (distinct parts of the "
                                 "place seen from their own directions, sharing few points), recorded as "
                                 "photos[path].viewpoint in ground_truth.json; 0: two to four popular "
                                 "viewpoints in front of the main facade.", min=0, max=12)
    labels: bool = setting(False, "Also write OUT/labels/<place>/<NNNN>.png per photo: 0 ground, 1 vertical, "
                                  "2 sky at every pixel, from the scene's geometry (occlusion included).")
    exif_focal_fraction: float = setting(1.0, "Share of photos whose EXIF keeps its focal length (the others "
                                              "carry none; photos[path].exif_focal in ground_truth.json says "
                                              "which, the true focal_px stays).", min=0.0, max=1.0)
    capture: str = setting("free", "free: photos from the popular viewpoints; orbit / panorama / mixed: some of each "
                                   "place's photos circle a point of interest or turn on one spot, recorded as "
                                   "photos[path].capture_group in ground_truth.json.", choices=CAPTURES)
    time_span: str = setting("", "START:END dates (e.g. 2015-01-01:2016-12-31): photos dated within it, with "
                                 "daylight and seasons by hour and month; places' kind and changes in "
                                 "ground_truth.json (none: dated as before, one look).", parse=parse_time_span,
                             metavar="START:END")
    lasting_changes: int = setting(0, "Lasting changes per place on a date of the span (a structure added to a "
                                      "facade, a facade repainted): places[name].changes.", min=0, max=4)
    events: int = setting(0, "Places that are events: most photos within one to three days, with temporary "
                             "objects (stalls, a banner) while it lasts.", min=0)
    transients: float = setting(0.0, "Share of place photos with passing occluders (people, cars): "
                                     "photos[path].transients.", min=0.0, max=1.0)
    transient_truth: bool = setting(False, "Also write OUT/transient_masks/<place>/<NNNN>.png and "
                                           "OUT/clean/<place>/<NNNN>.png: each occluded photo's mask and "
                                           "itself without its occluders (same light and noise).")

    def validate(self) -> None:
        """Raise ``ValueError`` with one clear line for an impossible configuration (the first
        rule broken, in this order)."""
        q = tuple(self.jpeg_quality)
        rules = (
            (self.places < 0 or self.distractors < 0, "places and distractors must be >= 0"),
            (self.places > 0 and self.per_place < 1, "per_place must be >= 1"),
            (self.regions < 1, "regions must be >= 1"),
            (self.regions > 60, "at most 60 regions fit on the globe more than 1000 km apart here"),
            (self.width < 64 or self.height < 48 or self.width > 8192 or self.height > 8192,
             "photo size must be between 64x48 and 8192x8192"),
            (not 0.0 <= self.gps_fraction <= 1.0, "gps_fraction must be in [0, 1]"),
            (not 0.0 <= self.appearance_overlap <= 1.0, "appearance_overlap must be in [0, 1]"),
            (self.gps_noise_m < 0, "gps_noise_m must be >= 0"),
            (not 0.0 <= self.exif_focal_fraction <= 1.0, "exif_focal_fraction must be in [0, 1]"),
            (not 0 <= self.viewpoints <= 12, "viewpoints must be between 0 (the default layout) and 12"),
            (self.capture not in CAPTURES, f"capture must be one of {', '.join(CAPTURES)}"),
            (self.capture != "free" and self.viewpoints > 0, "capture and viewpoints do not combine: choose one"),
            (self.capture != "free" and self.places > 0 and self.per_place < 6,
             "capture orbit, panorama or mixed needs per_place >= 6 (groups beside free photos)"),
            (len(q) != 2 or not (1 <= q[0] <= q[1] <= 100),
             "jpeg_quality must be (low, high) with 1 <= low <= high <= 100"),
            (self.places + self.distractors == 0, "nothing to generate (no places and no distractors)"),
            *time_rules(self),
        )
        for broken, message in rules:
            if broken:
                raise ValueError(message)


@functools.lru_cache(maxsize=4)
def _exif_focal_ids(seed: int, n_total: int, fraction: float) -> frozenset:
    """Global indices of the photos whose EXIF keeps its focal length (an exact share, drawn
    from a stream of its own so that the default collection's bytes do not change)."""
    n = round(fraction * n_total)
    return frozenset(int(i) for i in np.random.default_rng([seed, 12]).permutation(n_total)[:n])


def _exif_focal(cfg: SynthConfig, g: int) -> bool:
    if cfg.exif_focal_fraction >= 1.0:
        return True
    return g in _exif_focal_ids(cfg.seed, cfg.places * cfg.per_place + cfg.distractors, cfg.exif_focal_fraction)


def _taken_at(rng: np.random.Generator, base_day: int) -> str:
    day = _dt.date(2005, 1, 1) + _dt.timedelta(days=int(base_day + rng.integers(0, 900)))
    secs = int(rng.integers(7 * 3600, 20 * 3600))
    return f"{day:%Y:%m:%d} {secs // 3600:02d}:{secs // 60 % 60:02d}:{secs % 60:02d}"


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
        "viewpoints": [{"center_enu": rounded_list(v["center"]), "target_enu": rounded_list(v["target"]),
                        "weight": v["weight"]} for v in sc.viewpoints],
    }
    if sc.borrowed is not None:  # only with appearance_overlap > 0 (default files unchanged)
        rec["style_borrowed"] = sc.borrowed
    return rec


def _render_task(task: _Task) -> tuple[list[tuple[str, dict]], int | None, dict | None]:  # noqa: C901 - one pass over a task's photos: distractors, capture groups, timed scenes, labels, EXIF
    """Render and write the task's photos: ``(records, place, place_record)``."""
    cfg = task.cfg
    out = Path(task.out_dir)
    w, h = cfg.width, cfg.height
    q0, q1 = (int(v) for v in cfg.jpeg_quality)
    records = []
    if task.place is None:
        for g in task.indices:
            rng = np.random.default_rng([cfg.seed, 3, g])
            pix, light = finish_photo(random_texture(rng, w, h).astype(np.float32), rng)
            f = rng.uniform(0.7, 1.5) * w
            taken = _taken_at(rng, int(rng.integers(0, 6000)))
            if cfg.time_span:
                taken = st.exif_time(st.distractor_moment(cfg, g))
            quality = int(rng.integers(q0, q1 + 1))
            rel = f"images/{DISTRACTOR_DIR}/{g - cfg.places * cfg.per_place:04d}.jpg"
            keep = _exif_focal(cfg, g)
            save_jpeg(out / rel, pix, quality, make_exif((w, h), f if keep else None, taken, None))
            K = [[f, 0, w / 2.0], [0, f, h / 2.0], [0, 0, 1.0]]
            rec = {"place": None, "region": None, "lat_deg": None, "lon_deg": None,
                   "alt_m": None, "K": K, "R": None, "t": None, "viewpoint": None,
                   "has_gps": False, "focal_px": f, "taken_at": taken,
                   "jpeg_quality": quality, "width": w, "height": h, "index": g, **light}
            if cfg.exif_focal_fraction < 1.0:  # only then (the default files stay as they were)
                rec["exif_focal"] = keep
            if cfg.labels:
                rec["labels"] = _write_labels(out, rel, np.full((h, w), LABEL_VERTICAL, np.uint8))
            records.append((rel, rec))
        return records, None, None
    scene = build_scene(cfg.seed, cfg.regions, task.place, texture_detail(cfg.width), cfg.appearance_overlap,
                        cfg.viewpoints)
    lat0, lon0, alt0 = task.geo[task.place]
    name = place_name(task.place, cfg.regions)
    base_day = int(np.random.default_rng([cfg.seed, 5, task.place]).integers(0, 6000))
    plan = capture_plan(cfg, task.place, name, scene)
    pt = st.place_time(cfg, scene, lat0) if cfg.time_span else None
    for g in task.indices:
        k = g - task.place * cfg.per_place
        K, R, t, vi, rng = _place_photo(cfg, scene, g)
        shot = plan.shots.get(k) if plan else None
        if shot is not None:  # the free camera's draws are made all the same: the photo's stream goes on unchanged
            K, R, t, vi = shot.K, shot.R, shot.t, None
        labels = np.empty((h, w), np.uint8) if cfg.labels else None
        tp = None
        if timed(cfg):  # never called without the time options: the default bytes stay
            tp = st.render_timed(cfg, scene, pt, g, lat0, functools.partial(_view, (K, R, t), (w, h), labels))
            pix, light, clean = st.finish_both(finish_photo, tp, rng)
        else:
            img = render_view(scene, (K, R, t), (w, h), labels_out=labels)
            pix, light = finish_photo(img, rng)
        C = camera_center(R, t)
        lat, lon, alt = (float(v) for v in enu_to_geodetic(C, lat0, lon0, alt0))
        noise = rng.normal(0, 1.0, 3) * cfg.gps_noise_m  # drawn always: GPS choice must not shift RNG
        has_gps = g in task.gps_ids
        elat, elon, ealt = (float(v) for v in enu_to_geodetic(C + noise, lat0, lon0, alt0))
        taken = _taken_at(rng, base_day)  # drawn always: the time span must not shift the JPEG quality
        if tp is not None and tp.taken is not None:
            taken = tp.taken
        quality = int(rng.integers(q0, q1 + 1))
        rel = f"images/{name}/{k:04d}.jpg"
        keep = _exif_focal(cfg, g)
        exif = make_exif((w, h), float(K[0, 0]) if keep else None, taken, (elat, elon, ealt) if has_gps else None,
                         **({"model": tp.model, "artist": tp.artist} if tp is not None else {}))
        save_jpeg(out / rel, pix, quality, exif)
        rec = {"place": name, "region": scene.region, "lat_deg": lat, "lon_deg": lon, "alt_m": alt,
               "K": K.tolist(), "R": R.tolist(), "t": t.tolist(), "viewpoint": vi, "has_gps": has_gps,
               "center_enu": C.tolist(), "focal_px": float(K[0, 0]), "taken_at": taken,
               "jpeg_quality": quality, "width": w, "height": h, "index": g, **light}
        if has_gps:
            rec.update({"exif_lat_deg": elat, "exif_lon_deg": elon, "exif_alt_m": ealt})
        if cfg.exif_focal_fraction < 1.0:
            rec["exif_focal"] = keep
        if plan is not None:  # only then (the default files stay as they were)
            rec.update(shot_fields(shot))
        if labels is not None:
            rec["labels"] = _write_labels(out, rel, labels)
        if tp is not None:
            rec.update(tp.record)
            if cfg.transient_truth and tp.mask is not None:
                rec.update(_write_transient_truth(out, rel, clean, tp.mask))
        records.append((rel, rec))
    meta = _place_record(scene, lat0, lon0, alt0)
    if plan is not None:
        meta["capture_groups"] = plan.groups
    if pt is not None:
        meta.update(pt.to_json())
    return records, task.place, meta


def _view(camera, size, labels, scene, planes_px, labels_px):
    """render_view for :func:`placemine.synth.time.render_timed`: fills the generator's labels too."""
    img = render_view(scene, camera, size, labels_out=labels if labels_px is None else labels_px,
                      planes_out=planes_px)
    if labels is not None and labels_px is not None:
        labels[:] = labels_px
    return img


def _write_transient_truth(out: Path, rel: str, clean: np.ndarray, mask: np.ndarray) -> dict:
    """Write a photo's occluder-free twin and occluder mask (PNGs); their paths relative to ``out``."""
    from PIL import Image

    paths = {}
    for key, folder, pix in (("clean", CLEAN_DIR, clean), ("transient_mask", MASKS_DIR, mask)):
        prel = folder + "/" + str(Path(rel).relative_to("images").with_suffix(".png").as_posix())
        (out / prel).parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(pix).save(out / prel)
        paths[key] = prel
    return paths


def _write_labels(out: Path, rel: str, labels: np.ndarray) -> str:
    """Write a photo's (h, w) uint8 label image as a PNG; its path relative to ``out``."""
    from PIL import Image

    lrel = LABELS_DIR + "/" + str(Path(rel).relative_to("images").with_suffix(".png").as_posix())
    (out / lrel).parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(labels).save(out / lrel)  # (h, w) uint8: 8-bit grey
    return lrel


def _map_tasks(tasks: list[_Task], workers: int):
    """Yield each task's result, rendering in ``workers`` processes of :class:`index.executor.Executor`.

    The executor owns the process start method and the one-thread-per-library settings of
    its workers; a task that fails stops the collection (a partial ground truth is no use).
    """
    from index.executor import Executor, TaskError

    ex = Executor(workers=1 if len(tasks) <= 1 else min(workers, len(tasks)))
    for task, res in ex.map(_render_task, tasks):
        if isinstance(res, TaskError):
            raise RuntimeError(f"rendering photos {task.indices[0]}..{task.indices[-1]} failed: {res.message}")
        yield res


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
        for folder in (LABELS_DIR, CLEAN_DIR, MASKS_DIR):
            shutil.rmtree(out / folder, ignore_errors=True)
        (out / GROUND_TRUTH).unlink()
        (out / TAGS_CSV).unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)


def _make_folders(out: Path, cfg: SynthConfig) -> None:
    """A folder per place, the distractors' and the labels' (marked as no photos)."""
    for p in range(cfg.places):
        (out / "images" / place_name(p, cfg.regions)).mkdir(parents=True, exist_ok=True)
    if cfg.distractors:
        (out / "images" / DISTRACTOR_DIR).mkdir(parents=True, exist_ok=True)
    if cfg.labels:
        (out / LABELS_DIR).mkdir()
        (out / LABELS_DIR / IGNORE_MARKER).write_text("label images of the photos in ../images, not photos\n")
    if cfg.transient_truth:
        for folder, what in ((CLEAN_DIR, "the photos in ../images without their passing occluders"),
                             (MASKS_DIR, "masks of the passing occluders of the photos in ../images")):
            (out / folder).mkdir()
            (out / folder / IGNORE_MARKER).write_text(f"{what}, not photos\n")


def _tasks(out: Path, cfg: SynthConfig, geo: dict, gps_ids: frozenset, n_workers: int) -> list[_Task]:
    """Tasks are runs of photos of one place, so a worker builds each scene once (lru_cache);
    places are split only when there are too few of them to keep every worker busy."""
    splits = max(1, math.ceil(2 * n_workers / max(1, cfg.places)))
    chunk = max(1, math.ceil(cfg.per_place / splits))
    tasks = []
    for p in range(cfg.places):
        idx = list(range(p * cfg.per_place, (p + 1) * cfg.per_place))
        for i in range(0, len(idx), chunk):
            tasks.append(_Task(str(out), cfg, geo, p, tuple(idx[i:i + chunk]), gps_ids))
    n_place_photos = cfg.places * cfg.per_place
    didx = list(range(n_place_photos, n_place_photos + cfg.distractors))
    for i in range(0, len(didx), 10):
        tasks.append(_Task(str(out), cfg, geo, None, tuple(didx[i:i + 10]), gps_ids))
    return tasks


def _config_json(cfg: SynthConfig) -> dict:
    """``config`` of the ground truth: an option at its default is left out, so that a
    collection made without it is byte-identical to one made before it existed."""
    conf = asdict(cfg)
    conf["jpeg_quality"] = list(cfg.jpeg_quality)
    for name, default in (("appearance_overlap", 0.0), ("viewpoints", 0), ("labels", False),
                          ("exif_focal_fraction", 1.0), ("capture", "free"),
                          ("time_span", ""), ("lasting_changes", 0),
                          ("events", 0), ("transients", 0.0), ("transient_truth", False)):
        if getattr(cfg, name) == default:
            del conf[name]
    return conf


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
    _make_folders(out, cfg)
    n_workers = workers or default_workers()
    tasks = _tasks(out, cfg, geo, gps_ids, n_workers)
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
    gt = {"photos": photos, "places": places, "regions": regions, "config": _config_json(cfg),
          "conventions": {"pose": "x_cam = R @ X_enu + t (OpenCV: x right, y down, z forward)",
                          "pixels": "OpenCV: centre of the top-left pixel at (0, 0)",
                          "enu": "x east, y north, z up, metres, origin at the place's lat/lon/alt"}}
    tags = synth_tags(cfg, photos)
    if cfg.time_span:
        tags = st.add_event_tags(cfg, tags, photos, places)
    write_tags_csv(out / TAGS_CSV, tags, cfg.seed)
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


def write_tags_csv(path: str | os.PathLike, tags: list[tuple[str, list[str]]], seed: int) -> None:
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
