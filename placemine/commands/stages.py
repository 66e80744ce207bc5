"""`placemine <stage>` for each registered stage without a hand-written command.

A stage registered in :mod:`placemine.registry` with no ``command`` module gets one here:
its options are its config's settings (:func:`placemine.commands.options.stage_options`),
``--workers``, ``--dask`` and ``--json``; it checks that the tables the stage ``needs`` hold
rows (naming the stage that writes them), runs the stage as ``placemine index`` does
(:func:`placemine.pipeline.run_stage`) and prints its counts.
"""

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
from placemine.registry import StageSpec, command_help, generated_stages


def stage_command(spec: StageSpec) -> click.Command:
    """The command of stage ``spec``."""
    from placemine.commands.options import stage_config, stage_options

    def run(db_path, workers, dask_address, as_json, **opts):
        from placemine.pipeline import run_stage
        from placemine.registry import StageContext

        cfg = stage_config(spec, opts)
        ctx = StageContext(workers=workers, dask_address=dask_address, progress=is_tty() and not as_json)
        with open_db(db_path, must_exist=True) as store:
            check_needs(store, spec, db_path)
            try:
                counts = run_stage(store, spec, cfg, ctx)
            except ValueError as e:
                raise click.ClickException(str(e)) from None
        emit(counts, as_json, key_value_lines)

    run.__doc__ = command_help(spec)
    for deco in reversed((db_option, stage_options(spec), workers_option, dask_option, json_option)):
        run = deco(run)
    return click.command(spec.cli_name)(run)


def register(cli: click.Group) -> None:
    for spec in generated_stages():
        cli.add_command(stage_command(spec))
