"""The ``placemine`` command line: one entry point, kebab-case subcommands.

Each package's commands live in ``placemine/commands/<name>.py`` and register themselves on the
group; this module only builds the group and turns errors into one clear line.
"""

from __future__ import annotations

import os
import signal
import sys

import click

from placemine.commands import COMMAND_MODULES, LazyGroup


class _Stopped(Exception):  # noqa: N818 - not an error: SIGTERM or SIGHUP
    """SIGTERM or SIGHUP ended the command (not a KeyboardInterrupt, so click does not print
    the blank line that closes a terminal's ``^C`` echo before ``placemine: aborted``)."""

    def __init__(self, exit_code: int):
        super().__init__(exit_code)
        self.exit_code = exit_code


class _Group(LazyGroup):
    def invoke(self, ctx: click.Context):
        from index.processes import Interrupted

        try:
            return super().invoke(ctx)
        except Interrupted as e:
            if e.signum == signal.SIGINT:
                raise
            raise _Stopped(e.exit_code) from None


# Help is wrapped at the terminal's width (click reads it, COLUMNS too), at most 110 columns.
@click.group(cls=_Group, modules=COMMAND_MODULES,
             context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 110})
@click.version_option(package_name="placemine")
def cli() -> None:
    """placemine: mine photo collections of places into one DuckDB file.

    Typical use: `placemine index PHOTOS` then `placemine query PHOTO`.
    Every command takes --db PATH (default ./placemine.duckdb).
    """



_FAST_EXIT = False
# Commands that parallelize with threads of their own over small products: their BLAS and
# OpenMP pools get one thread from the start (index.threads.start_single_threaded).
SINGLE_THREADED_COMMANDS = ("query",)


def skip_teardown() -> None:
    """Let a read-only command that has finished end the process without the interpreter's
    teardown (freeing every module's objects, 0.1 s of a one-photo `placemine query`).

    Call it when the database is closed and the output written; it takes effect only in the
    console entry point (``main()`` of a process of its own, not ``main(argv)`` in a test).
    """
    global _FAST_EXIT
    _FAST_EXIT = True


def main(argv: list[str] | None = None) -> None:
    """Console entry point: run the CLI, one line per error, non-zero exit."""
    global _FAST_EXIT
    args = sys.argv[1:] if argv is None else list(argv)
    if not args:  # `placemine` alone prints the help and succeeds, as `git` does
        # the group's context settings (-h, the width) as `placemine --help` has them
        click.echo(cli.get_help(click.Context(cli, info_name="placemine", **cli.context_settings)))
        sys.exit(0)
    _FAST_EXIT = False
    if args[0] in SINGLE_THREADED_COMMANDS:
        from index.threads import start_single_threaded

        start_single_threaded()  # before anything loads numpy
    from index.processes import STOP_SIGNALS, interrupt_on_signals

    # SIGTERM and SIGHUP (the terminal closed) stop a command as Ctrl-C does: what finished is
    # committed, the run recorded `interrupted`, one line, exit 128 + the signal's number
    handlers = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    interrupt_on_signals()
    try:
        code = _run(args, console=argv is None)
    finally:
        if argv is not None:  # called in-process (tests): leave the caller's handlers as they were
            for s, h in handlers.items():
                if h is not None:
                    signal.signal(s, h)
    if code is not None:
        sys.exit(code)


def _run(args: list[str], console: bool) -> int | None:
    """Run the group on ``args``; the exit code to leave with (None: the command returned).

    Every way a command can end becomes one line on stderr and its exit code here.
    """
    from index.processes import exit_code

    try:
        cli.main(args=args, prog_name="placemine", standalone_mode=False)
    except (click.exceptions.Abort, KeyboardInterrupt) as e:
        # KeyboardInterrupt: outside the command (click turns one inside into Abort)
        click.echo("placemine: aborted", err=True)
        return exit_code(e)
    except _Stopped as e:
        click.echo("placemine: aborted", err=True)
        return e.exit_code
    except click.ClickException as e:
        click.echo(f"placemine: error: {e.format_message()}", err=True)
        return e.exit_code or 1
    except click.exceptions.Exit as e:
        return e.exit_code
    except Exception as e:  # noqa: BLE001 - a user sees one line, a developer asks for more
        if os.environ.get("PLACEMINE_DEBUG"):
            raise
        msg, user_error = error_line(e)
        click.echo(f"placemine: error: {msg}", err=True)
        if not user_error:
            click.echo("  (set PLACEMINE_DEBUG=1 for the traceback)", err=True)
        return 1
    if _FAST_EXIT and console:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)
    return None


def error_line(e: Exception) -> tuple[str, bool]:
    """An error as the one line a user sees, and whether it is about their input.

    Errors about the user's input (:class:`index.store.StoreError`, a CSV's) already say what
    is wrong and where; any other is prefixed with its type (a bug: ``PLACEMINE_DEBUG=1``
    shows its traceback). A batch command (`query`, `similar`) records this line for the
    photo that failed and goes on with the others.
    """
    from index.ingest import CsvError
    from index.store import StoreError

    user_error = isinstance(e, StoreError | CsvError)
    kind = "" if user_error else f"{type(e).__name__}: "
    msg = str(e).splitlines()[0] if str(e) else ""
    return f"{kind}{msg}", user_error


if __name__ == "__main__":  # pragma: no cover
    main()
