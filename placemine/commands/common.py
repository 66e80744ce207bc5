"""Options and helpers shared by every subcommand."""

from __future__ import annotations

import json
import os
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


class OutputPath(click.ParamType):
    """A folder or file a command writes, checked when the command line is read.

    Every option and argument naming an output (``explore OUT``, ``export --ply DIR``,
    ``summarize --html F``, ``geolocate --map-png F``, ``synth OUT``) has this type, so a
    folder that cannot be written stops the command before any work, with one line naming it
    (a read-only mount, no permission, a file where a folder should be), instead of an
    ``OSError`` when the first file is written. Nothing is created here: the folder to write
    in, or the nearest one that exists above it, is probed with a temporary file.

    Parameters
    ----------
    kind : 'dir' (a folder the command fills, created when missing) or 'file'
    """

    name = "path"

    def __init__(self, kind: str = "dir"):
        if kind not in ("dir", "file"):
            raise ValueError(f"kind must be 'dir' or 'file', not {kind!r}")
        self.kind = kind

    def get_metavar(self, param, ctx=None) -> str | None:  # click >= 8.2 passes ctx
        if getattr(param, "param_type_name", "") == "argument":
            return None  # an argument shows its own name (OUT_DIR)
        return "DIR" if self.kind == "dir" else "FILE"

    def convert(self, value, param, ctx):
        problem = output_problem(value, self.kind)
        if problem:
            self.fail(problem, param, ctx)
        return value


def output_problem(path: str | os.PathLike, kind: str = "dir") -> str | None:
    """Why ``path`` cannot be written (None: it can), naming the folder that stops it.

    Parameters
    ----------
    path : the output folder (``kind='dir'``) or file (``'file'``)
    """
    import tempfile

    p = os.path.abspath(os.fspath(path))
    if kind == "file" and os.path.isdir(p):
        return f"{p} is a folder, not a file"
    if kind == "dir" and os.path.lexists(p) and not os.path.isdir(p):
        return f"cannot write to the folder {p}: it is a file"
    folder = p if kind == "dir" else os.path.dirname(p)
    probe = folder
    while not os.path.lexists(probe):
        probe = os.path.dirname(probe)
    if not os.path.isdir(probe):
        return f"cannot write to the folder {folder}: {probe} is a file, not a folder"
    try:
        fd, tmp = tempfile.mkstemp(dir=probe, prefix=".placemine-write-check-")
        os.close(fd)
        os.unlink(tmp)
    except OSError as e:
        why = e.strerror or str(e)
        if probe != folder:
            return f"cannot create the folder {folder}: {probe} cannot be written ({why})"
        return f"cannot write to the folder {folder} ({why})"
    if kind == "file" and os.path.exists(p) and not os.access(p, os.W_OK):
        return f"cannot write {p} (no permission to replace it)"
    return None


def open_db(path: str, read_only: bool = False, must_exist: bool = False) -> Store:
    """Open the database or fail with one clear line."""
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
