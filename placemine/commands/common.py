"""Options and helpers shared by every subcommand."""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from typing import Any

import click

from index.store import DEFAULT_DB, Store, StoreError
from placemine.jsonable import json_default

db_option = click.option(
    "--db", "db_path", default=DEFAULT_DB, show_default=True, type=click.Path(dir_okay=False),
    help="The placemine database file.")
json_option = click.option("--json", "as_json", is_flag=True, help="Print machine-readable JSON.")
workers_option = click.option(
    "--workers", type=click.IntRange(min=1), default=None, help="Worker processes (default: all cores).")
dask_option = click.option(
    "--dask", "dask_address", default=None, metavar="tcp://HOST:PORT",
    help="Run tasks on this Dask scheduler instead of local processes.")


def open_db(path: str, read_only: bool = False, must_exist: bool = False) -> Store:
    """Open the database or fail with one clear line."""
    import os

    if (read_only or must_exist) and not os.path.exists(path):
        raise click.ClickException(f"no placemine database at {path} (run `placemine index PHOTOS` first)")
    try:
        store = Store(path, read_only=read_only)
    except StoreError as e:
        raise click.ClickException(str(e)) from None
    try:
        check_schemas(store)
    except StoreError as e:
        store.close()
        raise click.ClickException(str(e)) from None
    return store


def check_schemas(store: Store) -> None:
    """Refuse a database any of whose packages' schemas is newer than this placemine's.

    The store checks the index schema when it opens; every command reads the others' tables
    too (``stats`` all of them, ``query`` sfm and geoloc), so all are checked up front.
    """
    from geoloc.schema import GEOLOC_MIGRATIONS
    from sfm.schema import SFM_MIGRATIONS

    for component, migrations in (("sfm", SFM_MIGRATIONS), ("geoloc", GEOLOC_MIGRATIONS)):
        store.check_schema(component, migrations)


def check_needs(store: Store, spec, db_path: str) -> None:
    """One clear line when a table registered stage ``spec`` reads (its ``needs``) is missing
    or empty, naming the stage that writes it."""
    from index.readers import row_counts
    from placemine.registry import writer_of

    rows = row_counts(store, spec.needs)
    for table in spec.needs:
        if not rows.get(table):
            writer = writer_of(table)
            hint = f" (run `placemine {writer.cli_name}` first)" if writer is not None else ""
            raise click.ClickException(f"no {table.replace('_', ' ')} in {db_path}{hint}")


def emit(result: Any, as_json: bool, text: Callable[[Any], str] | None = None) -> None:
    """Print ``result`` as JSON or through ``text``."""
    if as_json:
        click.echo(json.dumps(result, indent=2, default=json_default))
    else:
        click.echo(text(result) if text else str(result))


def key_value_lines(d: dict) -> str:
    """``key: value`` lines: the text form of a stage's counts."""
    return "\n".join(f"{k}: {v}" for k, v in d.items())


def is_tty() -> bool:
    return sys.stderr.isatty()
