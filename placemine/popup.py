"""Photo pop-up for one photo (``placemine popup``) and the classifier's reproducible fit on
the generator's labelled renders (``placemine popup-train``).

The pure parts live in :mod:`sfm.popup` (labelling, folding, PLY) and :mod:`sfm.popup_model`
(the trees); this module reads photos, makes training collections and writes files.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sfm.popup import (
    FoldError,
    PopupConfig,
    estimate_horizon,
    fold,
    label_photo,
    shares,
    vertex_colours,
    write_ply,
)
from sfm.popup_model import GeometricClassifier
from sfm.regions import region_labels

# Label colours of overlays and pages: ground green, vertical red, sky blue (Hoiem et al.'s).
LABEL_RGB = np.array([[40, 190, 60], [220, 50, 50], [50, 110, 240]], np.float32)
OVERLAY_ALPHA = 0.45  # the labels' tint over the photo in the overlay (the photo stays readable)


@dataclass(frozen=True)
class PopupTrainConfig:
    """The training collections and the classifier's parameters.

    Parameters
    ----------
    seeds : tuple of int
        Synthetic worlds rendered for training (``placemine synth --seed S --labels``); the
        evaluation (``bench/popup.py``) uses seeds from 1000 on, which training never sees.
        (Fitted on worlds 0..2 with 200 iterations of 31 leaves, a model scored 0.989 on the
        15 photos of world 1000; these defaults 0.988: more worlds add little on synthetic photos.)
    places, per_place, regions : int
        Per world: one place per region covers the generator's five skies and grounds.
    width, height : int
    max_iter, learning_rate, max_leaf_nodes, l2_regularization : boosting parameters
    """

    seeds: tuple = tuple(range(6))
    places: int = 5
    per_place: int = 6
    regions: int = 5
    width: int = 640
    height: int = 480
    max_iter: int = 100
    learning_rate: float = 0.1
    max_leaf_nodes: int = 15
    l2_regularization: float = 1.0

    def __post_init__(self):
        if not self.seeds:
            raise ValueError("seeds must name at least one synthetic world")
        if any(int(s) >= 1000 for s in self.seeds):
            raise ValueError("seeds must be below 1000 (1000 and above are held out for evaluation)")
        if self.places < 1 or self.per_place < 1 or self.regions < 1:
            raise ValueError("places, per_place and regions must be positive")


def labelled_collection(out_dir: str | os.PathLike, cfg, workers: int | None = None) -> list[tuple[Path, Path]]:
    """Render the synthetic collection of ``cfg`` (a :class:`placemine.synth.SynthConfig`) with
    label images; ``[(photo, labels png), ...]`` of its place photos (distractors have no
    geometry to learn)."""
    from dataclasses import replace

    from placemine.synth import generate

    gt = generate(out_dir, replace(cfg, labels=True), workers=workers)
    out = Path(out_dir)
    return [(out / rel, out / rec["labels"]) for rel, rec in gt["photos"].items() if rec["place"] is not None]


def read_rgb(path: str | os.PathLike) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a photo, EXIF orientation applied."""
    from index.imageio import load_image

    return load_image(path)[0]


def read_labels(path: str | os.PathLike) -> np.ndarray:
    """(H, W) uint8 of a label PNG."""
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im.convert("L"), np.uint8)


def region_training_rows(photo: np.ndarray, labels: np.ndarray, cfg: PopupConfig = PopupConfig()
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Features, majority class and pixel count of one photo's regions.

    Returns
    -------
    X : (R, F) float32; y : (R,) int64; weight : (R,) float64 (pixels at labelling size)
    """
    import cv2

    from sfm.popup import photo_regions

    small, regions, feats = photo_regions(photo, cfg)
    lab = cv2.resize(labels, (small.shape[1], small.shape[0]), interpolation=cv2.INTER_NEAREST)
    y, n = region_labels(lab, regions)
    return feats, y, n.astype(np.float64)


def _synth_config(cfg: PopupTrainConfig, seed: int):
    """The training world ``seed`` of ``cfg``."""
    from placemine.synth import SynthConfig

    return SynthConfig(places=cfg.places, per_place=cfg.per_place, regions=cfg.regions, width=cfg.width,
                       height=cfg.height, seed=int(seed), labels=True)


def train_popup_model(cfg: PopupTrainConfig = PopupTrainConfig(), work_dir: str | os.PathLike | None = None,
                      popup_cfg: PopupConfig = PopupConfig(), workers: int | None = None,
                      progress=None) -> tuple[GeometricClassifier, dict]:
    """Render the training worlds, collect region rows, fit the classifier.

    Returns
    -------
    model : GeometricClassifier (fitted)
    info : dict ``seeds``, ``photos``, ``regions``, ``train_pixel_accuracy``, ``seconds``
    """
    t0 = time.perf_counter()
    Xs, ys, ws = [], [], []
    n_photos = 0
    with tempfile.TemporaryDirectory(dir=work_dir, prefix="popup-train-") as tmp:
        for seed in cfg.seeds:
            pairs = labelled_collection(Path(tmp) / f"seed{seed}", _synth_config(cfg, seed), workers=workers)
            for photo, lab in pairs:
                X, y, w = region_training_rows(read_rgb(photo), read_labels(lab), popup_cfg)
                Xs.append(X)
                ys.append(y)
                ws.append(w)
                n_photos += 1
            if progress is not None:
                progress(seed, n_photos)
    X, y, w = np.concatenate(Xs), np.concatenate(ys), np.concatenate(ws)
    model = GeometricClassifier(max_iter=cfg.max_iter, learning_rate=cfg.learning_rate,
                                max_leaf_nodes=cfg.max_leaf_nodes,
                                l2_regularization=cfg.l2_regularization, seed=0).fit(X, y, sample_weight=w)
    acc = float((w * (model.predict(X) == y)).sum() / w.sum())
    info = {"seeds": [int(s) for s in cfg.seeds], "photos": n_photos, "regions": int(len(y)),
            "train_pixel_accuracy": round(acc, 4), "seconds": round(time.perf_counter() - t0, 1)}
    return model, info


def photo_focal_px(path: str | os.PathLike) -> float | None:
    """The focal length in pixels that the photo's EXIF gives (oriented image), or None."""
    from index.photofiles import probe_bytes

    try:
        info = probe_bytes(Path(path).read_bytes())
    except Exception:  # noqa: BLE001 - a photo without readable EXIF uses the default field of view
        return None
    f = info.get("focal_px") if info.get("ok") else None
    return float(f) if f else None


# Below this standard deviation of the grey levels (of the photo at 160 pixels) a photo shows
# nothing to label: a flat or blank frame (JPEG noise of a uniform frame stays under 1).
FEATURELESS_GREY_STD = 2.0


def grey_spread(rgb: np.ndarray) -> float:
    """Standard deviation of the photo's grey levels at 160 pixels on its longer side."""
    import cv2

    h, w = rgb.shape[:2]
    s = min(1.0, 160.0 / max(h, w))
    small = cv2.resize(rgb, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)
    return float(cv2.cvtColor(small, cv2.COLOR_RGB2GRAY).std())


def lines_horizon(path: str | os.PathLike, width: int, height: int, focal_px: float | None
                  ) -> tuple[np.ndarray | None, float | None]:
    """The horizon ``(a, b, c)`` from the photo's vanishing points (:mod:`sfm.vanishing`) when
    it is within about 25 degrees of level, and their focal length; ``(None, None)`` when the
    lines say nothing."""
    from sfm.vanishing import analyse_file

    try:
        vp = analyse_file(str(path), width, height, focal_hint_px=focal_px)
    except Exception:  # noqa: BLE001 - without lines the labels alone place the horizon
        return None, None
    line = None
    if vp.horizon is not None and abs(float(vp.horizon[1])) > 0.9:
        line = np.asarray(vp.horizon, np.float64)
    return line, (float(vp.focal_px) if vp.focal_px else None)


def overlay(photo: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8: the photo tinted by its labels (ground green, vertical red, sky blue;
    :data:`OVERLAY_ALPHA` of the label's colour)."""
    a = OVERLAY_ALPHA
    return np.clip((1 - a) * photo.astype(np.float32) + a * LABEL_RGB[labels], 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class PopupOutput:
    """What :func:`popup_photo` writes besides the labels, overlay and mesh: the files' stem
    (default the photo's), whether to write the HTML page, the page's folder (default the
    output folder) and the page's link back (the explorer's model page)."""

    name: str | None = None
    page: bool = True
    page_dir: str | os.PathLike | None = None
    back_href: str | None = None


def popup_photo(path: str | os.PathLike, out_dir: str | os.PathLike, model: GeometricClassifier,
                cfg: PopupConfig = PopupConfig(), focal_px: float | None = None,
                output: PopupOutput = PopupOutput()) -> dict:
    """Label a photo, fold it and write the results into ``out_dir``.

    Writes ``<name>.labels.png`` (8-bit, the photo's size: 0 ground, 1 vertical, 2 sky),
    ``<name>.overlay.jpg``, ``<name>.ply`` (the folded mesh, vertex colours) and, with
    ``output.page``, ``<name>.html`` (the photo, its labels and the mesh in 3D, offline) in
    ``output.page_dir`` (default ``out_dir``; the explorer puts its pages beside its other
    pages). With ``cfg.use_lines`` the photo's vanishing points (:mod:`sfm.vanishing`) give
    the horizon, which constrains the labels (nothing above it is ground, nothing below it
    sky) and places the fold, and a focal length when neither ``focal_px`` nor EXIF has one.

    Returns
    -------
    dict ``photo``, ``labels``, ``mesh`` (None when the labelling cannot be folded, with
    ``note`` saying why), ``shares`` {ground, vertical, sky}, ``overlay``, ``page``,
    ``focal_px``, ``focal_source`` ("exif", "given", "vanishing" or "default"),
    ``horizon_row_px``, ``horizon_source`` ("labels" or "vanishing": the vanishing line of the
    ground, kept within what the labels allow), ``fold_lines``, ``vertices``, ``faces``,
    ``seconds``.
    """
    from PIL import Image

    t0 = time.perf_counter()
    rgb = read_rgb(path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = output.name or Path(path).stem
    focal_px, source, horizon, horizon_line = _focal_and_horizon(path, rgb, focal_px, cfg.use_lines)
    labels = label_photo(rgb, model, cfg, horizon=horizon_line)
    lab_path = out / f"{stem}.labels.png"
    Image.fromarray(labels).save(lab_path)
    ov_path = out / f"{stem}.overlay.jpg"
    Image.fromarray(overlay(rgb, labels)).save(ov_path, quality=88)
    horizon_source = "labels"
    if horizon is not None:
        # The lines' horizon where the labels allow it (no ground above it, no sky below).
        lab_small = labels[::4, ::4]
        clipped = estimate_horizon(lab_small, horizon / 4.0) * 4.0
        horizon_source = "vanishing" if abs(clipped - horizon) < 8 else "vanishing, clipped by labels"
        horizon = clipped
    res = {"photo": str(path), "labels": str(lab_path), "mesh": None, "shares": shares(labels),
           "overlay": str(ov_path), "page": None, "focal_px": None, "focal_source": source,
           "horizon_row_px": None, "horizon_source": horizon_source, "fold_lines": 0, "vertices": 0,
           "faces": 0}
    mesh = _fold_photo(rgb, labels, (focal_px, horizon), cfg, res)
    if mesh is not None:
        ply = write_ply(out / f"{stem}.ply", mesh, vertex_colours(rgb, mesh.uv))
        res.update({"mesh": str(ply), "focal_px": round(mesh.camera["focal_px"], 2),
                    "horizon_row_px": round(mesh.camera["horizon_row_px"], 2),
                    "fold_lines": int(len(mesh.fold_lines)), "vertices": int(len(mesh.vertices)),
                    "faces": int(len(mesh.faces))})
        if not (mesh.face_class == 1).any():
            res["note"] = "no billboard: no vertical region stands on the ground (ground plane only)"
    if output.page:
        from placemine.explore.popup import write_popup_page

        where = (Path(output.page_dir or out), out, stem, output.page_dir is None)
        res["page"] = str(write_popup_page(where, rgb, ov_path, mesh, res, back_href=output.back_href))
    res["seconds"] = round(time.perf_counter() - t0, 3)
    return res


def _focal_and_horizon(path, rgb: np.ndarray, focal_px: float | None, use_lines: bool):
    """The focal length and where it came from ("given", "exif", "vanishing" or "default"),
    and the lines' horizon: its row at the image's centre and its line (None without)."""
    source = "given" if focal_px else None
    if not focal_px:
        focal_px = photo_focal_px(path)
        source = "exif" if focal_px else "default"
    # The photo's lines: the horizon (the ground's vanishing line) and, without EXIF, a focal.
    horizon, horizon_line = None, None
    if use_lines:
        horizon_line, vp_focal = lines_horizon(path, rgb.shape[1], rgb.shape[0], focal_px)
        if source == "default" and vp_focal:
            focal_px, source = vp_focal, "vanishing"
        if horizon_line is not None:
            a, b, c = (float(v) for v in horizon_line)
            horizon = -(a * (rgb.shape[1] - 1) / 2.0 + c) / b
    return focal_px, source, horizon, horizon_line


def _fold_photo(rgb: np.ndarray, labels: np.ndarray, camera: tuple, cfg: PopupConfig, res: dict):
    """The folded mesh of the labels (``camera``: focal length and horizon row), or None with
    ``res["note"]`` saying why."""
    focal_px, horizon = camera
    spread = grey_spread(rgb)
    if spread < FEATURELESS_GREY_STD:
        # Nothing in the photo tells ground from sky: the classifier's answer is its position
        # prior alone, and a model folded from it would be made up.
        res["note"] = (f"featureless photo (grey-level spread {spread:.2f}): the labels follow position "
                       "alone, nothing to fold")
        return None
    try:
        return fold(labels, focal_px, cfg, horizon_row_px=horizon)
    except FoldError as e:
        res["note"] = str(e)
        return None


def pixel_accuracy(pred: np.ndarray, truth: np.ndarray) -> dict:
    """Share of pixels whose class is right, overall and per true class; the confusion counts."""
    conf = np.bincount(truth.ravel().astype(np.int64) * 3 + pred.ravel(), minlength=9).reshape(3, 3)
    per = {name: (round(float(conf[k, k] / conf[k].sum()), 4) if conf[k].sum() else None)
           for k, name in enumerate(("ground", "vertical", "sky"))}
    return {"pixel_accuracy": round(float(np.trace(conf) / max(conf.sum(), 1)), 4), "per_class": per,
            "confusion": conf.tolist()}


def dump_json(obj, path: str | os.PathLike) -> None:
    Path(path).write_text(json.dumps(obj, indent=1) + "\n")
