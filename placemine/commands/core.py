"""Core commands: ingest, index (the whole pipeline) and stats."""

from __future__ import annotations

import os

import click

from index.features import ExtractConfig
from index.ingest import IngestConfig
from index.pairs import PairsConfig
from index.vocab import VocabConfig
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
from placemine.query import QueryConfig
from sfm.reconstruct import ReconstructConfig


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
@config_options(IngestConfig)
@workers_option
@dask_option
@json_option
def ingest_cmd(photos, db_path, workers, dask_address, as_json, **opts):
    """Add the photos under PHOTOS (recursively) with their EXIF."""
    from index.ingest import run_ingest

    if not os.path.isdir(photos):
        raise click.ClickException(f"no such folder: {photos}")
    cfg = make_config(IngestConfig, opts)
    for flag, path in (("--gps-csv", cfg.gps_csv), ("--tags-csv", cfg.tags_csv)):
        if path is not None and not os.path.isfile(path):
            raise click.BadParameter(f"no such file: {path}", param_hint=flag)
    with open_db(db_path) as store:
        try:
            s = run_ingest(store, photos, cfg, workers=workers,
                           dask_address=dask_address, progress=is_tty() and not as_json)
        except ValueError as e:
            raise click.ClickException(str(e)) from None
    emit(s.as_dict(), as_json, _ingest_text)


# The settings users change most, forwarded by `placemine index` to their stages (every other
# setting keeps its stage's default; the stage commands expose all of them).
INDEX_OPTIONS = {
    "extract": (ExtractConfig, ("max_image_size", "max_features")),
    "vocab": (VocabConfig, ("n_words",)),
    "retrieve": (PairsConfig, ("k",)),
    "reconstruct": (ReconstructConfig, ("mapper", "camera_sharing")),
}
_INDEX_HELP = {"k": "Candidate pairs per photo on average (the match graph's budget)."}


def _index_options(f):
    for stage, (cls, names) in reversed(INDEX_OPTIONS.items()):
        f = config_options(cls, only=names, prefix=f"{stage}__", help=_INDEX_HELP)(f)
    return f


def index_configs(opts: dict) -> dict:
    """Each stage's config from the options `placemine index` forwards (others: defaults)."""
    return {stage: make_config(cls, opts, prefix=f"{stage}__") for stage, (cls, _) in INDEX_OPTIONS.items()}


def _stage_list() -> str:
    from placemine.pipeline import STAGE_NAMES

    return ", ".join(STAGE_NAMES)


@click.command("index")
@click.argument("photos", type=click.Path(file_okay=False), required=False)
@db_option
@click.option("--gps-csv", type=click.Path(dir_okay=False, exists=True), default=None,
              help="CSV with path (or file), lat_deg, lon_deg for the photos.")
@click.option("--tags-csv", type=click.Path(dir_okay=False, exists=True), default=None,
              help="CSV with path (or file), tags for the photos (names the places mined).")
@_index_options
@click.option("--until", default=None, metavar="STAGE", help=f"Stop after this stage ({_stage_list()}).")
@click.option("--skip", multiple=True, metavar="STAGE", help="Skip a stage (repeatable).")
@workers_option
@dask_option
@json_option
def index_cmd(photos, db_path, gps_csv, tags_csv, until, skip, workers, dask_address, as_json, **opts):
    """Run every stage on PHOTOS in order: ingest through reconstruction (resumable).

    The options of one stage not listed here are those of its own command
    (`placemine extract --help`, ...); here they keep their defaults.
    """
    from placemine.pipeline import STAGE_NAMES, run_pipeline

    if until and until not in STAGE_NAMES:
        raise click.ClickException(f"unknown stage {until!r}; stages: {', '.join(STAGE_NAMES)}")
    for s in skip:
        if s not in STAGE_NAMES:
            raise click.ClickException(f"unknown stage {s!r}; stages: {', '.join(STAGE_NAMES)}")
    if photos is not None and not os.path.isdir(photos):
        raise click.ClickException(f"no such folder: {photos}")
    configs = index_configs(opts)
    with open_db(db_path, must_exist=photos is None) as store:
        report = run_pipeline(store, photos, gps_csv=gps_csv, tags_csv=tags_csv, until=until, skip=set(skip),
                              workers=workers, dask_address=dask_address, configs=configs,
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
@config_options(QueryConfig)
@json_option
def query_cmd(photo, db_path, as_json, **opts):
    """Which place PHOTO shows, the photos of it, its camera pose and where it was taken."""
    from placemine.query import format_answer, query_photo

    if not os.path.isfile(photo):
        raise click.ClickException(f"no such photo: {photo}")
    cfg = make_config(QueryConfig, opts)
    with open_db(db_path, read_only=True) as store:
        ans = query_photo(store, photo, cfg)
    emit(ans, as_json, format_answer)
