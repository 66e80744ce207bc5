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
    open_db,
    workers_option,
)
from placemine.commands.options import config_options, make_config
from sfm.reconstruct import ReconstructConfig
from summarize.canonical import CanonicalConfig
from summarize.stage import SummarizeConfig
from summarize.tags import TagConfig


def register(cli: click.Group) -> None:
    cli.add_command(ingest_cmd)
    cli.add_command(index_cmd)
    cli.add_command(stats_cmd)


def _ingest_text(s: dict) -> str:
    lines = [f"ingested {s['root']}: {s['found']} photos found, {s['new_images']} new, "
             f"{s['duplicates']} duplicate files, {s['already']} already stored, "
             f"{s['errors']} errors, {s['skipped_other']} other files skipped "
             f"({s['images_per_s']:.1f} images/s)"]
    if s.get("unreadable_folders"):
        lines.append(f"{s['unreadable_folders']} folders could not be read (their photos are not "
                     "ingested; fix the permissions and rerun)")
    if s.get("gps_csv"):
        g = s["gps_csv"]
        lines.append(f"gps csv: {g['applied']} photos located, {g['unmatched']} rows match no photo, "
                     f"{g['invalid']} invalid, {g['conflicts']} conflicting")
        lines += [f"  {p}" for p in g["problems"]]
        if g.get("more_problems"):
            lines.append(f"  ... and {g['more_problems']} more (see --json)")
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
        except (ValueError, PermissionError) as e:
            raise click.ClickException(str(e)) from None
    emit(s.as_dict(), as_json, _ingest_text)


# The settings users change most, forwarded by `placemine index` to their stages (every other
# setting keeps its stage's default; the stage commands expose all of them).
INDEX_OPTIONS = {
    "extract": (ExtractConfig, ("max_image_size", "max_features")),
    "vocab": (VocabConfig, ("n_words",)),
    "retrieve": (PairsConfig, ("k",)),
    "reconstruct": (ReconstructConfig, ("mapper", "camera_sharing")),
    "summarize": (SummarizeConfig, ("rank_by",)),
    # parts of a stage's config: STAGE__FIELD (the stage's config gets them as that field)
    "summarize__canonical": (CanonicalConfig, ("max_views",)),
    "summarize__tags": (TagConfig, ("top_k",)),
}
_INDEX_HELP = {"k": "Candidate pairs per photo on average (the match graph's budget)."}


def _index_options(f):
    for stage, (cls, names) in reversed(INDEX_OPTIONS.items()):
        f = config_options(cls, only=names, prefix=f"{stage}__", help=_INDEX_HELP)(f)
    return f


def index_configs(opts: dict) -> dict:
    """Each stage's config from the options `placemine index` forwards (others: defaults)."""
    parts: dict[str, dict] = {}
    for key, (cls, _) in INDEX_OPTIONS.items():
        if "__" in key:
            stage, part = key.split("__")
            parts.setdefault(stage, {})[part] = make_config(cls, opts, prefix=f"{key}__")
    return {stage: make_config(cls, opts, prefix=f"{stage}__", **parts.get(stage, {}))
            for stage, (cls, _) in INDEX_OPTIONS.items() if "__" not in stage}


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
@click.option("-v", "--verbose", is_flag=True,
              help="Print every counter of each stage under its line (as stored in `runs`).")
@workers_option
@dask_option
@json_option
def index_cmd(photos, db_path, gps_csv, tags_csv, until, skip, verbose, workers, dask_address, as_json,
              **opts):
    """Run every stage on PHOTOS in order: ingest through summarize and describe (resumable).

    The options of one stage not listed here are those of its own command
    (`placemine extract --help`, ...); here they keep their defaults.
    """
    import time

    from placemine.console import counter_lines, format_seconds, stage_line
    from placemine.pipeline import STAGE_NAMES, NoPhotosError, StageProcessError, run_pipeline


    if until and until not in STAGE_NAMES:
        raise click.ClickException(f"unknown stage {until!r}; stages: {', '.join(STAGE_NAMES)}")
    for s in skip:
        if s not in STAGE_NAMES:
            raise click.ClickException(f"unknown stage {s!r}; stages: {', '.join(STAGE_NAMES)}")
    if photos is not None and not os.path.isdir(photos):
        raise click.ClickException(f"no such folder: {photos}")
    configs = index_configs(opts)
    # a bad CSV stops the run before anything is walked or written
    if gps_csv:
        from index.csvinput import read_gps_csv

        read_gps_csv(gps_csv)
    if tags_csv:
        from index.csvinput import read_tags_csv

        read_tags_csv(tags_csv)

    def on_stage(name: str, counts: dict) -> None:
        click.echo(stage_line(name, counts))
        if verbose:
            click.echo("\n".join(counter_lines(counts)))

    t0 = time.perf_counter()
    with open_db(db_path, must_exist=photos is None) as store:
        try:
            report = run_pipeline(store, photos, gps_csv=gps_csv, tags_csv=tags_csv,
                                  until=until, skip=set(skip),
                                  workers=workers, dask_address=dask_address, configs=configs,
                                  progress=is_tty() and not as_json,
                                  on_stage=None if as_json else on_stage, isolate=True)
        except (NoPhotosError, PermissionError, StageProcessError) as e:
            raise click.ClickException(str(e)) from None
    if as_json:
        emit(report, as_json)
    else:
        click.echo(f"done in {format_seconds(time.perf_counter() - t0)}: {db_path} "
                   "(`placemine stats` for the tables, `placemine query PHOTO` to ask)")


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
