"""`placemine match`, `tracks`, `reconstruct`: structure from motion (`export` is in explore.py)."""

from __future__ import annotations

import click

from placemine.commands.common import (
    check_needs,
    dask_option,
    db_option,
    emit,
    is_tty,
    json_option,
    key_value_lines,
    open_db,
    workers_option,
)
from placemine.commands.options import stage_config, stage_options
from placemine.registry import get_stage
from sfm.readers import count_matches, count_tracks

MATCH, TRACKS, RECONSTRUCT = get_stage("match"), get_stage("tracks"), get_stage("reconstruct")


def register(cli: click.Group) -> None:
    @cli.command("match")
    @db_option
    @stage_options(MATCH)
    @click.option("--redo", is_flag=True, help="Forget stored matches first.")
    @workers_option
    @dask_option
    @json_option
    def match(db_path, redo, workers, dask_address, as_json, **opts):
        """Match and verify (RANSAC F/E/H) every candidate pair not done yet (resumable)."""
        from sfm.match import run_match

        cfg = stage_config(MATCH, opts)
        with open_db(db_path, must_exist=True) as store:
            check_needs(store, MATCH, db_path)
            counts = run_match(store, cfg, workers=workers, dask_address=dask_address,
                               progress=is_tty() and not as_json, redo=redo)
        emit(counts, as_json, key_value_lines)

    @cli.command("tracks")
    @db_option
    @stage_options(TRACKS)
    @json_option
    def tracks(db_path, as_json, **opts):
        """Build feature tracks from the verified matches (inconsistent tracks dropped)."""
        from sfm.tracks import run_tracks, track_length_histogram

        cfg = stage_config(TRACKS, opts)
        with open_db(db_path, must_exist=True) as store:
            check_needs(store, TRACKS, db_path)
            counts = run_tracks(store, cfg)
            counts["track_length_histogram"] = track_length_histogram(store)
        emit(counts, as_json, key_value_lines)

    @cli.command("reconstruct")
    @db_option
    @stage_options(RECONSTRUCT)
    @click.option("--redo", is_flag=True, help="Rebuild every component's reconstruction.")
    @workers_option
    @dask_option
    @json_option
    def reconstruct(db_path, redo, workers, dask_address, as_json, **opts):
        """Reconstruct every place (component of >= 3 photos), bundle-adjust, geo-register."""
        from sfm.reconstruct import run_reconstruct

        cfg = stage_config(RECONSTRUCT, opts)
        with open_db(db_path, must_exist=True) as store:
            check_needs(store, TRACKS, db_path)  # its matches (tracks may be none: checked next)
            if count_tracks(store) == 0 and count_matches(store, verified_only=True) > 0:
                raise click.ClickException(f"no tracks in {db_path} (run `placemine tracks` first)")
            counts = run_reconstruct(store, cfg, workers=workers, dask_address=dask_address,
                                     progress=is_tty() and not as_json, redo=redo)
        emit(counts, as_json, key_value_lines)
