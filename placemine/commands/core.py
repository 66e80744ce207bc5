"""Core commands: ingest, index (the whole pipeline) and stats."""

from __future__ import annotations

import os

import click

from index.ingest import IngestConfig
from placemine.commands.common import (
    dask_option,
    db_option,
    emit,
    is_tty,
    json_option,
    open_db,
    workers_option,
)
from placemine.commands.options import index_configs as stage_index_configs
from placemine.commands.options import index_options, stage_config, stage_options
from placemine.registry import STAGES, get_stage, stage_names


def register(cli: click.Group) -> None:
    cli.add_command(ingest_cmd)
    cli.add_command(index_cmd)
    cli.add_command(stats_cmd)


def _ingest_text(s: dict) -> str:
    from placemine.wording import count

    lines = [f"ingested {s['root']}: {count(s['found'], 'photo')} found, {s['new_images']:,} new, "
             f"{count(s['duplicates'], 'duplicate file')}, {s['already']:,} already stored, "
             f"{count(s['errors'], 'error')}, {count(s['skipped_other'], 'other file')} skipped "
             f"({s['images_per_s']:.1f} images/s)"]
    if s.get("unreadable_folders"):
        lines.append(f"{count(s['unreadable_folders'], 'folder')} could not be read (their photos are not "
                     "ingested; fix the permissions and rerun)")
    if s.get("gps_csv"):
        g = s["gps_csv"]
        lines.append(f"gps csv: {count(g['applied'], 'photo')} located, {count(g['unmatched'], 'row')} "
                     f"matching no photo, {g['invalid']:,} invalid, {g['conflicts']:,} conflicting")
        lines += [f"  {p}" for p in g["problems"]]
        if g.get("more_problems"):
            lines.append(f"  ... and {g['more_problems']:,} more (see --json)")
    if s.get("tags_csv"):
        t = s["tags_csv"]
        lines.append(f"tags csv: {count(t['applied'], 'photo')} tagged ({count(t['tags'], 'tag')}), "
                     f"{count(t['unmatched'], 'row')} matching no photo")
        lines += [f"  {p}" for p in t["problems"]]
    if s["errors"]:
        lines.append("see the errors with `placemine stats --errors`")
    return "\n".join(lines)


@click.command("ingest")
@click.argument("photos", type=click.Path(file_okay=False))
@db_option
@stage_options(get_stage("ingest"))
@workers_option
@dask_option
@json_option
def ingest_cmd(photos, db_path, workers, dask_address, as_json, **opts):
    """Add the photos under PHOTOS (recursively) with their EXIF."""
    from index.ingest import run_ingest

    if not os.path.isdir(photos):
        raise click.ClickException(f"no such folder: {photos}")
    cfg = stage_config(get_stage("ingest"), opts)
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


def index_configs(opts: dict) -> dict:
    """Each stage's config from the options `placemine index` forwards (others: defaults):
    the registry's ``index_options``, the settings users change most (the stage commands
    expose all of them)."""
    return stage_index_configs(STAGES, opts)


def _check_stage_names(until: str | None, skip: tuple[str, ...]) -> None:
    for s in ([until] if until else []) + list(skip):
        if s not in stage_names():
            raise click.ClickException(f"unknown stage {s!r}; stages: {', '.join(stage_names())}")


def _check_csvs(gps_csv: str | None, tags_csv: str | None) -> None:
    """A bad CSV stops the run before anything is walked or written."""
    if gps_csv:
        from index.csvinput import read_gps_csv

        read_gps_csv(gps_csv)
    if tags_csv:
        from index.csvinput import read_tags_csv

        read_tags_csv(tags_csv)


def _refuse_before_creating(photos: str, skip: tuple[str, ...], follow_links: bool) -> None:
    """Refuse a first run before the database is created, so a failed one leaves nothing
    behind: a stage that cannot load is said first (as the pipeline says it before any
    stage), then a folder without photos."""
    from index.photofiles import has_photo
    from placemine import registry
    from placemine.registry import StageLoadError
    from placemine.stages import no_photos_message

    try:
        for spec in registry.STAGES:
            if spec.name not in skip:
                spec.load_all()
    except StageLoadError as e:
        raise click.ClickException(str(e)) from None
    if not has_photo(photos, follow_links):
        raise click.ClickException(no_photos_message(photos))


def _unreached_line(missing: dict[str, list[int]], names: dict[int, str]) -> str:
    """One line: which stage left which photos without a result or a recorded error."""
    parts = []
    for stage, ids in missing.items():
        shown = ", ".join(names.get(i, f"image {i}") for i in ids[:3])
        parts.append(f"{stage} {len(ids)} ({shown}{', ...' if len(ids) > 3 else ''})")
    n = len({i for ids in missing.values() for i in ids})
    return (f"{n} photo{'s' if n != 1 else ''} did not reach every stage and have no recorded error: "
            f"{'; '.join(parts)}; rerun `placemine index` to finish them")


@click.command("index")
@click.argument("photos", type=click.Path(file_okay=False), required=False)
@db_option
@click.option("--gps-csv", type=click.Path(dir_okay=False, exists=True), default=None,
              help="CSV with path (or file), lat_deg, lon_deg for the photos.")
@click.option("--tags-csv", type=click.Path(dir_okay=False, exists=True), default=None,
              help="CSV with path (or file), tags for the photos (names the places mined).")
@index_options(STAGES)
@click.option("--until", default=None, metavar="STAGE", help=f"Stop after this stage ({', '.join(stage_names())}).")
@click.option("--skip", multiple=True, metavar="STAGE", help="Skip a stage (repeatable).")
@click.option("-v", "--verbose", is_flag=True,
              help="Print every counter of each stage under its line (as stored in `runs`).")
@workers_option
@dask_option
@json_option
def index_cmd(photos, db_path, until, skip, as_json, **opts):
    """Run every stage on PHOTOS in order: ingest through summarize and describe (resumable).

    The options of one stage not listed here are those of its own command
    (`placemine extract --help`, ...); here they keep their defaults.
    """
    import time

    from index.images import read_image_paths
    from placemine.console import counter_lines, format_seconds, stage_line
    from placemine.pipeline import NoPhotosError, StageProcessError, run_pipeline, unreached_photos
    from placemine.registry import StageLoadError

    gps_csv, tags_csv, verbose = opts.pop("gps_csv"), opts.pop("tags_csv"), opts.pop("verbose")
    workers, dask_address = opts.pop("workers"), opts.pop("dask_address")
    _check_stage_names(until, skip)
    if photos is not None and not os.path.isdir(photos):
        raise click.ClickException(f"no such folder: {photos}")
    configs = {**index_configs(opts), "ingest": IngestConfig(gps_csv=gps_csv, tags_csv=tags_csv)}
    _check_csvs(gps_csv, tags_csv)

    def on_stage(name: str, counts: dict) -> None:
        click.echo(stage_line(name, counts))
        if verbose:
            click.echo("\n".join(counter_lines(counts)))

    if photos is not None and not os.path.exists(db_path):
        _refuse_before_creating(photos, skip, configs["ingest"].follow_links)
    t0 = time.perf_counter()
    missing: dict[str, list[int]] = {}
    with open_db(db_path, must_exist=photos is None) as store:
        try:
            report = run_pipeline(store, photos, until=until, skip=set(skip),
                                  workers=workers, dask_address=dask_address, configs=configs,
                                  progress=is_tty() and not as_json,
                                  on_stage=None if as_json else on_stage, isolate=True)
        except (NoPhotosError, PermissionError, StageProcessError, StageLoadError) as e:
            raise click.ClickException(str(e)) from None
        missing = unreached_photos(store, report, configs)
        if missing:
            report["unreached"] = missing
            names = read_image_paths(store, sorted({i for ids in missing.values() for i in ids}))
    if missing:
        if as_json:
            emit(report, as_json)
        raise click.ClickException(_unreached_line(missing, names))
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
