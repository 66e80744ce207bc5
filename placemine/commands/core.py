"""Core commands: ingest, index (the whole pipeline) and stats."""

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


def register(cli: click.Group) -> None:
    cli.add_command(ingest_cmd)
    cli.add_command(index_cmd)
    cli.add_command(stats_cmd)
    cli.add_command(query_cmd)


def _ingest_text(s: dict) -> str:
    lines = [f"ingested {s['root']}: {s['found']} photos found, {s['new_images']} new, "
             f"{s['duplicates']} duplicate files, {s['already']} already stored, "
             f"{s['errors']} errors, {s['skipped_other']} other files skipped "
             f"({s['images_per_s']:.1f} images/s)"]
    if s.get("gps_csv"):
        g = s["gps_csv"]
        lines.append(f"gps csv: {g['applied']} photos located, {g['unmatched']} rows match no photo, "
                     f"{g['invalid']} invalid")
        lines += [f"  {p}" for p in g["problems"]]
    if s.get("tags_csv"):
        t = s["tags_csv"]
        lines.append(f"tags csv: {t['applied']} photos tagged ({t['tags']} tags), "
                     f"{t['unmatched']} rows match no photo")
        lines += [f"  {p}" for p in t["problems"]]
    if s["errors"]:
        lines.append("see the errors with `placemine stats --errors`")
    return "\n".join(lines)


@click.command("ingest")
@click.argument("photos", type=click.Path(file_okay=False))
@db_option
@click.option("--gps-csv", type=click.Path(dir_okay=False, exists=True), default=None,
              help="CSV with path (or file), lat_deg, lon_deg: fills or overrides EXIF GPS.")
@click.option("--tags-csv", type=click.Path(dir_okay=False, exists=True), default=None,
              help="CSV with path (or file), tags (separated by spaces or commas): the photos' tags.")
@workers_option
@dask_option
@json_option
def ingest_cmd(photos, db_path, gps_csv, tags_csv, workers, dask_address, as_json):
    """Add the photos under PHOTOS (recursively) with their EXIF."""
    from index.ingest import IngestConfig, run_ingest

    if not os.path.isdir(photos):
        raise click.ClickException(f"no such folder: {photos}")
    with open_db(db_path) as store:
        try:
            s = run_ingest(store, photos, IngestConfig(gps_csv=gps_csv, tags_csv=tags_csv), workers=workers,
                           dask_address=dask_address, progress=is_tty() and not as_json)
        except ValueError as e:
            raise click.ClickException(str(e)) from None
    emit(s.as_dict(), as_json, _ingest_text)


@click.command("index")
@click.argument("photos", type=click.Path(file_okay=False), required=False)
@db_option
@click.option("--gps-csv", type=click.Path(dir_okay=False, exists=True), default=None,
              help="CSV with path (or file), lat_deg, lon_deg for the photos.")
@click.option("--tags-csv", type=click.Path(dir_okay=False, exists=True), default=None,
              help="CSV with path (or file), tags for the photos (names the places mined).")
@click.option("--until", default=None, help="Stop after this stage.")
@click.option("--skip", multiple=True, help="Skip a stage (repeatable).")
@workers_option
@dask_option
@json_option
def index_cmd(photos, db_path, gps_csv, tags_csv, until, skip, workers, dask_address, as_json):
    """Run every stage on PHOTOS in order: ingest through reconstruction (resumable)."""
    from placemine.pipeline import STAGE_NAMES, run_pipeline

    if until and until not in STAGE_NAMES:
        raise click.ClickException(f"unknown stage {until!r}; stages: {', '.join(STAGE_NAMES)}")
    for s in skip:
        if s not in STAGE_NAMES:
            raise click.ClickException(f"unknown stage {s!r}; stages: {', '.join(STAGE_NAMES)}")
    if photos is not None and not os.path.isdir(photos):
        raise click.ClickException(f"no such folder: {photos}")
    with open_db(db_path, must_exist=photos is None) as store:
        report = run_pipeline(store, photos, gps_csv=gps_csv, tags_csv=tags_csv, until=until, skip=set(skip),
                              workers=workers, dask_address=dask_address,
                              progress=is_tty() and not as_json,
                              log=None if as_json else (lambda m: click.echo(m, err=True)))
    emit(report, as_json, key_value_lines)


@click.command("stats")
@db_option
@click.option("--errors", "show_errors", is_flag=True, help="List every ingest/feature error.")
@json_option
def stats_cmd(db_path, show_errors, as_json):
    """Counts per table, errors and the runs recorded."""
    from placemine.stats import collect_stats, format_stats

    with open_db(db_path, read_only=True) as store:
        st = collect_stats(store, show_errors=show_errors)
    emit(st, as_json, format_stats)


@click.command("query")
@click.argument("photo", type=click.Path(dir_okay=False))
@db_option
@click.option("-k", "--top-k", "k", type=click.IntRange(1, 1000), default=20, show_default=True,
              help="Photos retrieved by TF-IDF.")
@click.option("--verify", "verify_top", type=click.IntRange(0, 1000), default=10, show_default=True,
              help="Retrieved photos checked geometrically.")
@click.option("--min-inliers", type=click.IntRange(4, 10000), default=20, show_default=True,
              help="RANSAC inliers for a photo to count as showing the query's place.")
@click.option("--no-geolocate", is_flag=True, help="Skip scene-descriptor kNN geolocation.")
@json_option
def query_cmd(photo, db_path, k, verify_top, min_inliers, no_geolocate, as_json):
    """Which place PHOTO shows, the photos of it, its camera pose and where it was taken."""
    from placemine.query import QueryConfig, format_answer, query_photo

    if not os.path.isfile(photo):
        raise click.ClickException(f"no such photo: {photo}")
    with open_db(db_path, read_only=True) as store:
        ans = query_photo(store, photo, QueryConfig(k=k, verify_top=verify_top,
                                                    min_inliers=min_inliers,
                                                    geolocate=not no_geolocate))
    emit(ans, as_json, format_answer)
