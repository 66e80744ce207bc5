"""Single-photo geometry: `placemine vanishing PHOTO`, `placemine measure PHOTO`, and the
`placemine vanishing-points` stage over the database."""

from __future__ import annotations

import os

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
from placemine.commands.options import config_options, make_config
from sfm.vanishing import VanishingConfig


def photo_analysis(photo: str, db_path: str, cfg: VanishingConfig) -> tuple[object, dict]:
    """The vanishing-point analysis of PHOTO: stored (the database holds the same file, or a
    photo at that path) or computed on the spot (no database needed).

    Returns
    -------
    (VanishingResult, info)
        ``info``: ``source`` ('stored' or 'computed'), ``image_id`` (or None), ``width``,
        ``height``, ``file``.
    """
    from index.photofiles import probe_bytes
    from index.store import StoreError
    from sfm.vanishing import analyse_file, stored_result

    probe = None
    if os.path.isfile(photo):
        with open(photo, "rb") as fh:
            probe = probe_bytes(fh.read())
        if not probe["ok"]:
            raise click.ClickException(f"{photo}: {probe['reason']}")
    image_id = None
    if os.path.isfile(db_path):
        from index.images import image_ids_by_path, image_ids_with_hash, read_image_files

        try:
            with open_db(db_path, read_only=True) as store:
                ids = image_ids_with_hash(store, probe["content_hash"]) if probe else \
                    [i for p, i in image_ids_by_path(store).items() if p == photo]
                if ids:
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
    if probe is None:
        if not os.path.isfile(photo):
            raise click.ClickException(f"no such photo: {photo}")
        with open(photo, "rb") as fh:
            probe = probe_bytes(fh.read())
        if not probe["ok"]:
            raise click.ClickException(f"{photo}: {probe['reason']}")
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
    lines.append(f"horizon: {hz[0]:.4f} x + {hz[1]:.4f} y + {hz[2]:.1f} = 0" if hz else "horizon: unknown")
    return "\n".join(lines)


def register(cli: click.Group) -> None:
    @cli.command("vanishing")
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

    @cli.command("vanishing-points")
    @db_option
    @config_options(VanishingConfig)
    @click.option("--redo", is_flag=True, help="Forget stored analyses first.")
    @workers_option
    @dask_option
    @json_option
    def vanishing_points(db_path, redo, workers, dask_address, as_json, **opts):
        """Vanishing points, horizon and calibration of every ingested photo (resumable)."""
        from sfm.vanishing import run_vanishing

        cfg = make_config(VanishingConfig, opts)
        with open_db(db_path, must_exist=True) as store:
            if not store.has_table("images") or store.count("images") == 0:
                raise click.ClickException(f"no images in {db_path} (run `placemine ingest` first)")
            counts = run_vanishing(store, cfg, workers=workers, dask_address=dask_address,
                                   progress=is_tty() and not as_json, redo=redo)
        emit(counts, as_json, key_value_lines)
