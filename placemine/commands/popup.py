"""`placemine popup PHOTO --out DIR`: ground / vertical / sky labels and the folded 3D model of
one photo; `placemine popup-train`: rebuild the shipped classifier from synthetic renders."""

from __future__ import annotations

import os

import click

from placemine.commands.common import db_option, emit, is_tty, json_option, workers_option


def _stored_photo(photo: str, db_path: str) -> tuple[str, float | None]:
    """The file and stored focal length of a photo named by image id or stored path."""
    from index.images import image_ids_by_path, read_image_files, read_images
    from index.readers import count_images
    from placemine.commands.common import open_db

    if not os.path.exists(db_path):
        raise click.ClickException(f"no such photo: {photo} (and no database at {db_path} to look it up in)")
    with open_db(db_path, read_only=True) as store:
        if count_images(store) == 0:
            raise click.ClickException(f"no such photo: {photo} (the database {db_path} has no photos)")
        iid = int(photo) if photo.isdigit() else image_ids_by_path(store).get(photo.replace(os.sep, "/"))
        files = read_image_files(store, [iid]) if iid is not None else {}
        if not files:
            raise click.ClickException(f"no such photo: {photo} (not a file, nor an image id or path in {db_path})")
        f = float(read_images(store, [iid], ("focal_px",))["focal_px"][0])
    return files[iid], (f if f == f else None)


def register(cli: click.Group) -> None:
    cli.add_command(popup)
    cli.add_command(popup_train)


@click.command("popup")
@click.argument("photo")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False),
              help="Folder for the label image, the overlay, the mesh (PLY) and the page.")
@click.option("--focal-px", type=click.FloatRange(min=1.0, min_open=False), default=None,
              help="Focal length in pixels (default: the photo's EXIF, else a 60-degree field of view).")
@click.option("--model", "model_path", type=click.Path(dir_okay=False), default=None,
              help="Classifier file (default: the shipped sfm/data/popup_model.npz).")
@click.option("--no-page", is_flag=True, help="Do not write the HTML page.")
@db_option
@json_option
def popup(photo, out_dir, focal_px, model_path, no_page, db_path, as_json):  # noqa: PLR0913 - click passes one argument per option
    """Label PHOTO's pixels ground / vertical / sky and fold it into a 3D model: a ground plane
    and vertical billboards standing on it (Hoiem, Efros & Hebert 2005). PHOTO is a file (no
    database needed) or a stored photo's image id or path. Writes DIR/<name>.labels.png
    (0 ground, 1 vertical, 2 sky), DIR/<name>.ply and DIR/<name>.html."""
    from index.imageio import ImageDecodeError
    from placemine.popup import PopupOutput, popup_photo
    from sfm.popup import load_model

    path, stored_focal = (photo, None) if os.path.isfile(photo) else _stored_photo(photo, db_path)
    try:
        model = load_model(model_path)
    except ValueError as e:
        raise click.ClickException(str(e)) from None
    try:
        res = popup_photo(path, out_dir, model, focal_px=focal_px or stored_focal,
                          output=PopupOutput(page=not no_page))
    except OSError as e:
        raise click.ClickException(f"cannot write into {out_dir}: {e.strerror or e}") from None
    except (ValueError, ImageDecodeError) as e:
        raise click.ClickException(f"{photo}: {e}") from None
    if focal_px is None and stored_focal is not None:
        res["focal_source"] = "stored"

    def text(r):
        sh = r["shares"]
        lines = [f"{r['photo']}: ground {sh['ground']:.1%}, vertical {sh['vertical']:.1%}, sky {sh['sky']:.1%}",
                 f"labels  {r['labels']}", f"mesh    {r['mesh'] or '(none)'}"]
        if r["mesh"]:
            lines.append(f"        {r['fold_lines']} fold lines, {r['faces']:,} faces, focal {r['focal_px']} px "
                         f"({r['focal_source']}), horizon at row {r['horizon_row_px']}")
        if r.get("note"):
            lines.append(f"note    {r['note']}")
        if r.get("page"):
            lines.append(f"page    {r['page']}")
        return "\n".join(lines)

    emit(res, as_json, text)


@click.command("popup-train")
@click.option("--seed", "seeds", type=click.IntRange(0, 999), multiple=True,
              help="Synthetic world rendered for training (repeat; default 0..5). Seeds 1000 and "
                   "above are kept for evaluation.")
@click.option("--out", "out_path", type=click.Path(dir_okay=False), default=None,
              help="Model file to write (default: the shipped sfm/data/popup_model.npz).")
@click.option("--work-dir", type=click.Path(file_okay=False), default=None,
              help="Where the training renders go while fitting (removed after; default: a temporary folder).")
@workers_option
@json_option
def popup_train(seeds, out_path, work_dir, workers, as_json):
    """Fit the pop-up's ground / vertical / sky classifier on the generator's labelled renders
    (`synth --labels`, 5 places x 6 photos per seed) and write it as arrays (.npz, no pickle).
    Deterministic for the seeds."""
    from placemine.popup import PopupTrainConfig, train_popup_model
    from sfm.popup_model import DEFAULT_MODEL

    cfg = PopupTrainConfig(seeds=tuple(seeds)) if seeds else PopupTrainConfig()
    bar = None
    if is_tty() and not as_json:
        from tqdm import tqdm

        bar = tqdm(total=len(cfg.seeds), unit="world", desc="popup-train", leave=False)
    model, info = train_popup_model(cfg, work_dir, workers=workers,
                                    progress=(lambda s, n: bar.update(1)) if bar else None)
    if bar is not None:
        bar.close()
    out = out_path or str(DEFAULT_MODEL)
    model.save(out, seeds=list(info["seeds"]), photos=info["photos"], regions=info["regions"],
               train_pixel_accuracy=info["train_pixel_accuracy"],
               places=cfg.places, per_place=cfg.per_place, size=f"{cfg.width}x{cfg.height}")
    info["model"] = out
    info["bytes"] = os.path.getsize(out)
    emit(info, as_json, lambda r: (f"fitted on {r['regions']:,} regions of {r['photos']} photos "
                                   f"(seeds {r['seeds'][0]}..{r['seeds'][-1]}), training pixel accuracy "
                                   f"{r['train_pixel_accuracy']:.4f}, in {r['seconds']} s: {r['model']} "
                                   f"({r['bytes']:,} bytes)"))
