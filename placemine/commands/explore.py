"""`placemine explore`, `export`: see the results, hand them to other tools."""

from __future__ import annotations

import os

import click

from placemine.commands.common import (
    OutputPath,
    db_option,
    emit,
    is_tty,
    json_option,
    key_value_lines,
    open_db,
    workers_option,
)

_EXPORT_WHAT = {"colmap": "COLMAP model", "ply": "PLY file", "nvm": "NVM file", "bundler": "Bundler model"}


def _export_text(out: dict, dirs: dict[str, str | None]) -> str:
    """What `placemine export` wrote, a line per format: how many models, in which folder
    (``dirs``: the folder given to each option)."""
    from placemine.wording import count, value

    frame = {"model": "model coordinates", "enu": "east-north-up metres"}.get(out["frame"], out["frame"])
    lines = []
    for key, what in _EXPORT_WHAT.items():
        if key in out:
            lines.append(f"{key}: {count(len(out[key]), what)} in {dirs.get(key)} ({frame})")
    if "geojson" in out:
        feats = {k.replace("_", " "): v for k, v in out["geojson_features"].items()}
        lines.append(f"geojson: {out['geojson']} ({value(feats)})")
    return "\n".join(lines)


def register(cli: click.Group) -> None:
    cli.add_command(explore)
    cli.add_command(export)


@click.command("explore")
@click.argument("out_dir", type=OutputPath("dir"))
@db_option
@click.option("--max-points", type=click.IntRange(min=1), default=60000, show_default=True,
              help="3D points drawn per model at most (a seeded random subset beyond).")
@click.option("--no-popups", is_flag=True,
              help="No pop-up page (ground / vertical / sky labels, folded 3D model) of each model's first photo.")
@workers_option
@json_option
def explore(out_dir, db_path, max_points, no_popups, workers, as_json):
    """Write an offline HTML explorer: OUT_DIR/index.html (map, places, stages) and a page per
    model (3D points and cameras, histograms, photos, the pop-up of one photo). Opens from disk,
    fetches nothing."""
    from index.readers import count_images
    from placemine.explore import build_explorer

    with open_db(db_path, read_only=True) as store:
        if count_images(store) == 0:
            raise click.ClickException(f"no photos in {db_path} (run `placemine index PHOTOS` first)")
        out = build_explorer(store, out_dir, max_points=max_points, workers=workers,
                             progress=is_tty() and not as_json, popups=not no_popups)
    emit(out, as_json, key_value_lines)


@click.command("export")
@db_option
@click.option("--colmap", "colmap_dir", type=OutputPath("dir"), default=None,
              help="Write each model as a COLMAP binary model under DIR/<reconstruction_id>/.")
@click.option("--frame", type=click.Choice(["model", "enu"]), default="model", show_default=True,
              help="Coordinates of --colmap, --ply, --nvm, --bundler: as reconstructed, or "
                   "geo-registered models in local east-north-up metres (model_aligner's output).")
@click.option("--ply", "ply_dir", type=OutputPath("dir"), default=None,
              help="One PLY per model, DIR/<reconstruction_id>.ply: coloured points and camera centres.")
@click.option("--geojson", "geojson_file", type=OutputPath("file"), default=None,
              help="Every photo position (EXIF, CSV, geo-registered pose, kNN estimate) and model "
                   "footprints as GeoJSON.")
@click.option("--no-knn", is_flag=True, help="Leave kNN estimates out of --geojson.")
@click.option("--nvm", "nvm_dir", type=OutputPath("dir"), default=None,
              help="One VisualSfM NVM_V3 file per model, DIR/<reconstruction_id>.nvm.")
@click.option("--bundler", "bundler_dir", type=OutputPath("dir"), default=None,
              help="Bundler v0.3 per model: DIR/<reconstruction_id>/bundle.out and list.txt.")
@click.option("--reconstruction", "reconstruction_ids", type=int, multiple=True,
              help="Only this model (repeat for several; default: all).")
@json_option
def export(db_path, colmap_dir, frame, ply_dir, geojson_file, no_knn, nvm_dir, bundler_dir,  # noqa: PLR0913 - click passes one argument per option
           reconstruction_ids, as_json):
    """Export reconstructions and positions for other tools (options combine)."""
    from sfm.export import export_bundler, export_colmap, export_nvm, export_ply_models
    from sfm.export import reconstruction_ids as stored_ids

    if not any((colmap_dir, ply_dir, geojson_file, nvm_dir, bundler_dir)):
        raise click.UsageError("give at least one of --colmap DIR, --ply DIR, --geojson FILE, --nvm DIR, "
                               "--bundler DIR")
    if ply_dir and ply_dir.lower().endswith(".ply") and not os.path.isdir(ply_dir):
        raise click.UsageError(f"--ply takes a folder (one PLY per model), not a file: {ply_dir}")
    with open_db(db_path, read_only=True) as store:
        models_wanted = any((colmap_dir, ply_dir, nvm_dir, bundler_dir))
        have = stored_ids(store) if store.schema_version("sfm") > 0 else []
        if models_wanted and not have:
            raise click.ClickException(f"no reconstructions in {db_path} (run `placemine reconstruct` first)")
        ids = list(reconstruction_ids) or None
        missing = [i for i in (ids or []) if i not in have]
        if missing:
            raise click.ClickException(f"no reconstruction {missing[0]} in {db_path} (have {have[:10]})")
        out: dict = {"frame": frame}
        if colmap_dir:
            out["colmap"] = export_colmap(store, colmap_dir, ids, frame)
        if ply_dir:
            out["ply"] = export_ply_models(store, ply_dir, ids, frame)
        if nvm_dir:
            out["nvm"] = export_nvm(store, nvm_dir, ids, frame)
        if bundler_dir:
            out["bundler"] = export_bundler(store, bundler_dir, ids, frame)
        if geojson_file:
            from placemine.explore.geojson import export_geojson

            out["geojson"] = geojson_file
            out["geojson_features"] = export_geojson(store, geojson_file, knn=not no_knn)
    dirs = {"colmap": colmap_dir, "ply": ply_dir, "nvm": nvm_dir, "bundler": bundler_dir}
    emit(out, as_json, lambda o: _export_text(o, dirs))
