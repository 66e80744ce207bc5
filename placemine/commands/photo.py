"""Single-photo geometry: `placemine vanishing PHOTO`, `placemine measure PHOTO`, and the
`placemine vanishing-points` stage over the database."""

from __future__ import annotations

import os
from dataclasses import dataclass

import click

from placemine.commands.common import (
    dask_option,
    db_option,
    emit,
    is_tty,
    json_option,
    key_value_lines,
    open_db,
    workers_option,
)
from placemine.commands.options import config_options, make_config, stage_config, stage_options
from placemine.registry import get_stage
from sfm.vanishing import VanishingConfig


def _probe(photo: str) -> dict:
    """The file's probe (size, content hash, EXIF focal); one clear line when it is no photo."""
    from index.photofiles import probe_bytes

    with open(photo, "rb") as fh:
        probe = probe_bytes(fh.read())
    if not probe["ok"]:
        raise click.ClickException(f"{photo}: {probe['reason']}")
    return probe


def _stored_analysis(photo: str, db_path: str, probe: dict | None):
    """Look PHOTO up in the database (by content when it is a file, else by stored path).

    Returns ``(result, info)`` when the database holds its analysis, else ``(None, (image_id,
    file))``: the stored photo's id (or None) and the file to analyse (a stored path resolves
    to its file).
    """
    from index.images import image_ids_by_path, image_ids_with_hash, read_image_files
    from index.store import StoreError
    from sfm.vanishing_stage import stored_result

    image_id = None
    try:
        with open_db(db_path, read_only=True) as store:
            ids = image_ids_with_hash(store, probe["content_hash"]) if probe else \
                [i for p, i in image_ids_by_path(store).items() if p == photo]
            if not ids:
                return None, (None, photo)
            image_id = ids[0]
            res = stored_result(store, image_id)
            if res is not None:
                size = _image_size(store, image_id)
                return res, {"source": "stored", "image_id": image_id, "width": size[0],
                             "height": size[1], "file": photo}
            if probe is None:
                photo = read_image_files(store, [image_id]).get(image_id, photo)
    except StoreError:
        pass  # the database is in use or unreadable: the photo is still analysed on the spot
    return None, (image_id, photo)


def photo_analysis(photo: str, db_path: str, cfg: VanishingConfig) -> tuple[object, dict]:
    """The vanishing-point analysis of PHOTO: stored (the database holds the same file, or a
    photo at that path) or computed on the spot (no database needed).

    Returns
    -------
    (VanishingResult, info)
        ``info``: ``source`` ('stored' or 'computed'), ``image_id`` (or None), ``width``,
        ``height``, ``file``.
    """
    from sfm.vanishing import analyse_file

    probe = _probe(photo) if os.path.isfile(photo) else None
    image_id = None
    if os.path.isfile(db_path):
        res, found = _stored_analysis(photo, db_path, probe)
        if res is not None:
            return res, found
        image_id, photo = found
    if probe is None:
        if not os.path.isfile(photo):
            raise click.ClickException(f"no such photo: {photo}")
        probe = _probe(photo)
    try:
        res = analyse_file(photo, probe["width"], probe["height"], cfg, probe.get("focal_px"))
    except Exception as e:  # noqa: BLE001 - one clear line for an undecodable photo
        raise click.ClickException(f"{photo}: {e}") from None
    return res, {"source": "computed", "image_id": image_id, "width": probe["width"],
                 "height": probe["height"], "file": photo}


def _image_size(store, image_id: int) -> tuple[int, int]:
    from index.images import read_images

    r = read_images(store, [image_id], ("width", "height"))
    return int(r["width"][0]), int(r["height"][0])


def _vanishing_text(d: dict) -> str:
    lines = [f"{d['photo']}: {len(d['vanishing_points'])} vanishing points ({d['n_segments']} segments, "
             f"confidence {d['confidence']:.2f}, {d['source']})"]
    names = {0: "horizontal", 1: "horizontal", 2: "vertical", -1: ""}
    for (x, y, w, n), ax in zip(d["vanishing_points"], d["axes"], strict=True):
        where = f"({x:.1f}, {y:.1f}) px" if w else f"direction ({x:.3f}, {y:.3f}) at infinity"
        lines.append(f"  {where}  {n} segments  {names[ax]}".rstrip())
    f = d["focal_px"]
    lines.append(f"focal: {f:.1f} px (+- {d['focal_std_px']:.1f})" if f is not None else
                 "focal: not fixed by the lines")
    up = d["up_camera"]
    lines.append(f"up (camera frame): ({up[0]:.4f}, {up[1]:.4f}, {up[2]:.4f})" if up else "up: unknown")
    hz = d["horizon"]
    lines.append(f"horizon: {hz[0]:.4f} x {hz[1]:+.4f} y {hz[2]:+.1f} = 0" if hz else "horizon: unknown")
    return "\n".join(lines)


def register(cli: click.Group) -> None:
    cli.add_command(vanishing)
    cli.add_command(vanishing_points)
    cli.add_command(measure)


@click.command("vanishing")
@click.argument("photo", type=click.Path(dir_okay=False))
@db_option
@config_options(VanishingConfig, exclude=("chunk_images",))
@json_option
def vanishing(photo, db_path, as_json, **opts):
    """Vanishing points, horizon, focal length and vertical of one PHOTO.

    A photo stored in the database (the same file) is answered from the stored analysis;
    any other is analysed on the spot, no database needed. A photo without lines reports
    no point and null estimates.
    """
    from sfm.vanishing import result_json

    cfg = make_config(VanishingConfig, opts)
    res, info = photo_analysis(photo, db_path, cfg)
    out = result_json(photo, res)
    out.update({"source": info["source"], "image_id": info["image_id"]})
    emit(out, as_json, _vanishing_text)


@click.command("vanishing-points")
@db_option
@stage_options(get_stage("vanishing-points"))
@click.option("--redo", is_flag=True, help="Forget stored analyses first.")
@workers_option
@dask_option
@json_option
def vanishing_points(db_path, redo, workers, dask_address, as_json, **opts):
    """Vanishing points, horizon and calibration of every ingested photo (resumable)."""
    from index.readers import count_images
    from sfm.vanishing_stage import run_vanishing

    cfg = stage_config(get_stage("vanishing-points"), opts)
    with open_db(db_path, must_exist=True) as store:
        if count_images(store) == 0:
            raise click.ClickException(f"no images in {db_path} (run `placemine ingest` first)")
        counts = run_vanishing(store, cfg, workers=workers, dask_address=dask_address,
                               progress=is_tty() and not as_json, redo=redo)
    emit(counts, as_json, key_value_lines)


def _floats(text: str, n: int, what: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != n:
        raise click.BadParameter(f"{text!r} is not {what}")
    return vals


def _parse_ref(ctx, param, value):
    if value is None:
        return None
    seg, sep, h = value.partition("=")
    if not sep:
        raise click.BadParameter(f"{value!r} is not X1,Y1,X2,Y2=HEIGHT_M")
    x1, y1, x2, y2 = _floats(seg, 4, "X1,Y1,X2,Y2=HEIGHT_M")
    try:
        height = float(h)
    except ValueError:
        raise click.BadParameter(f"{value!r}: the height {h!r} is not a number of metres") from None
    if not height > 0:
        raise click.BadParameter(f"{value!r}: the reference height must be > 0 m")
    return ((x1, y1), (x2, y2)), height


def _parse_segments(ctx, param, values):
    out = []
    for v in values:
        x1, y1, x2, y2 = _floats(v, 4, "X1,Y1,X2,Y2 (pixels)")
        out.append(((x1, y1), (x2, y2)))
    return out


def _parse_ground(ctx, param, values):
    out = []
    for v in values:
        px, sep, g = v.partition("=")
        if not sep:
            raise click.BadParameter(f"{v!r} is not PX,PY=GX,GY")
        out.append((tuple(_floats(px, 2, "PX,PY=GX,GY")), tuple(_floats(g, 2, "PX,PY=GX,GY"))))
    if out and len(out) < 4:
        raise click.BadParameter(f"four or more ground points are needed, got {len(out)}")
    return out


@dataclass(frozen=True)
class Measurement:
    """What `placemine measure` was asked: the reference, the targets, the ground points and
    the ground distances, as its option callbacks parse them (pixels of the photo as shown)."""

    ref: tuple | None = None  # ((bottom, top), height_m)
    targets: tuple = ()  # (bottom, top) segments
    ground: tuple = ()  # ((px, py), (gx, gy)) pairs
    distances: tuple = ()  # (a, b) pixel pairs on the ground


def _reference_heights(photo: str, res, ref, targets) -> tuple[list, dict]:
    """Heights of ``targets`` from the reference by the cross ratio along the vertical, and
    the vertical vanishing point, horizon and reference to report."""
    import numpy as np

    from sfm import metrology

    vert = res.vanishing_points[res.axis == 2] if len(res.vanishing_points) else np.zeros((0, 4))
    if not len(vert) or res.horizon is None:
        raise click.ClickException(
            f"{photo}: its lines give no {'vertical vanishing point' if not len(vert) else 'horizon'}, "
            "so heights cannot be measured from a reference")
    v, hz = vert[0, :3], res.horizon
    # a point on the ground lies below the horizon (the horizon's normal points down the
    # image): a bottom above it is a top given first
    if float(np.dot(hz, [*ref[0][0], 1.0])) <= 0:
        raise click.ClickException(f"{photo}: the reference's first point {ref[0][0]} is above the horizon, "
                                   "so it is not on the ground: give its bottom first (X1,Y1 bottom, X2,Y2 top)")
    try:
        heights = metrology.heights_from_reference(ref[0], ref[1], targets, v, hz)
    except ValueError as e:
        raise click.ClickException(f"{photo}: {e}") from None
    heights = [h if float(np.dot(hz, [*b, 1.0])) > 0 else None for h, (b, _) in zip(heights, targets, strict=True)]
    return heights, {"vertical_vp": [float(x) for x in v], "horizon": [float(x) for x in hz],
                     "reference": {"bottom": list(ref[0][0]), "top": list(ref[0][1]), "height_m": ref[1]}}


def _measure_targets(photo: str, db_path: str, m: Measurement, cfg: VanishingConfig, out: dict) -> None:
    """Fill ``out``'s targets (and reference, vanishing point, horizon, model): heights from
    the reference, checked against (or, without one, read from) a geo-registered model."""
    import numpy as np

    from sfm import metrology

    res, info = photo_analysis(photo, db_path, cfg)
    out["vanishing_source"] = info["source"]
    model = None
    if info["image_id"] is not None and os.path.isfile(db_path):
        from sfm import read_photo_model

        with open_db(db_path, read_only=True) as store:
            model = read_photo_model(store, info["image_id"])
    targets = list(m.targets)
    checks = metrology.heights_from_photo_model(model, targets) if model is not None else [None] * len(targets)
    if model is not None:
        out["model"] = {"reconstruction_id": model["reconstruction_id"], "metres_per_unit": model["geo_scale"]}
    heights = [None] * len(targets)
    if m.ref is not None:
        heights, found = _reference_heights(photo, res, m.ref, targets)
        out.update(found)
    elif model is None:
        raise click.ClickException(f"{photo}: give --ref X1,Y1,X2,Y2=HEIGHT_M (the photo is in no "
                                   "geo-registered model to measure it from)")
    for (b, t), h, chk in zip(targets, heights, checks, strict=True):
        out["targets"].append({"bottom": list(b), "top": list(t),
                               "height_m": None if h is None or not np.isfinite(h) else float(h),
                               "model_height_m": None if chk is None else chk["height_m"],
                               "model_points": None if chk is None else chk["n_points"]})


def _ground_distances(m: Measurement) -> list[dict]:
    """Distances in metres on the ground plane the ``--ground`` points fix."""
    import numpy as np

    from sfm import metrology

    if not m.ground:
        raise click.ClickException("--distance needs four or more --ground PX,PY=GX,GY points")
    try:
        H = metrology.ground_homography(np.array([p for p, _ in m.ground]), np.array([g for _, g in m.ground]))
    except ValueError as e:
        raise click.ClickException(str(e)) from None
    return [{"from": list(a), "to": list(b), "distance_m": metrology.ground_distance_m(H, a, b)}
            for a, b in m.distances]


def measure_photo(photo: str, db_path: str, m: Measurement, cfg: VanishingConfig) -> dict:
    """What `placemine measure` prints (see its help)."""
    out: dict = {"photo": photo, "reference": None, "targets": [], "ground_distances": [],
                 "vertical_vp": None, "horizon": None, "model": None}
    if m.targets:
        _measure_targets(photo, db_path, m, cfg, out)
    if m.distances:
        out["ground_distances"] = _ground_distances(m)
    return out


def _measure_text(d: dict) -> str:
    lines = []
    for k, t in enumerate(d["targets"], 1):
        h = "?" if t["height_m"] is None else f"{t['height_m']:.2f} m"
        chk = "" if t["model_height_m"] is None else f"  (model: {t['model_height_m']:.2f} m from " \
                                                     f"{t['model_points']} points)"
        lines.append(f"target {k}: {h}{chk}")
    for k, g in enumerate(d["ground_distances"], 1):
        lines.append(f"distance {k}: {g['distance_m']:.2f} m on the ground")
    return "\n".join(lines) or "nothing to measure (give --target or --distance)"


@click.command("measure")
@click.argument("photo", type=click.Path(dir_okay=False))
@click.option("--ref", callback=_parse_ref, metavar="X1,Y1,X2,Y2=HEIGHT_M",
              help="A reference standing on the ground: bottom pixel X1,Y1, top pixel X2,Y2, its height "
                   "in metres.")
@click.option("--target", "targets", multiple=True, callback=_parse_segments, metavar="X1,Y1,X2,Y2",
              help="What to measure: bottom pixel (on the ground) X1,Y1, top pixel X2,Y2 (repeatable).")
@click.option("--ground", multiple=True, callback=_parse_ground, metavar="PX,PY=GX,GY",
              help="A ground point: pixel PX,PY and its ground coordinates GX,GY in metres "
                   "(four or more, any metric frame).")
@click.option("--distance", "distances", multiple=True, callback=_parse_segments, metavar="X1,Y1,X2,Y2",
              help="Two pixels on the ground whose distance to measure (needs --ground; repeatable).")
@db_option
@json_option
def measure(photo, ref, targets, ground, distances, db_path, as_json):  # noqa: PLR0913 - click passes one argument per option
    """Heights and ground distances from one PHOTO (single view metrology).

    A target's height comes from one reference height by the cross ratio along the
    vertical (the photo's vertical vanishing point and horizon); where the photo is in a
    geo-registered model of the database, the model's metric points give the same height,
    printed beside it. Pixels are those of the photo as shown (EXIF orientation applied).
    """
    if not targets and not distances:
        raise click.UsageError("give --target X1,Y1,X2,Y2 (with --ref) or --distance with --ground")
    m = Measurement(ref=ref, targets=tuple(targets), ground=tuple(ground), distances=tuple(distances))
    out = measure_photo(photo, db_path, m, VanishingConfig())
    emit(out, as_json, _measure_text)
