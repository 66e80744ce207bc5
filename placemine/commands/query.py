"""`placemine query`: a module of its own so that a query imports only what answering needs.

Loading ``placemine.commands.core`` pulls every stage's config (and with them scipy, networkx
and pycolmap's mapper) for `placemine index`'s options; a cold query paid for all of it.
"""

from __future__ import annotations

import os

import click

from placemine.commands.common import db_option, json_option, open_db
from placemine.commands.options import config_options, make_config
from placemine.query import QueryConfig


def register(cli: click.Group) -> None:
    cli.add_command(query_cmd)


def _answer(session, photo: str, single: bool) -> dict:
    """One photo's answer; in a batch (not ``single``) a failure is ``{"photo", "error"}``
    and its line on stderr, and the batch goes on."""
    from index.store import StoreError
    from placemine.cli import error_line

    try:
        return session.query(photo)
    except StoreError as e:
        if single:
            raise click.ClickException(str(e)) from None
        click.echo(f"placemine: error: {e}", err=True)
        return {"photo": photo, "error": str(e)}
    except Exception as e:  # noqa: BLE001 - one photo's failure is its own line, the batch goes on
        if single or os.environ.get("PLACEMINE_DEBUG"):
            raise
        msg, _ = error_line(e)
        click.echo(f"placemine: error: {photo}: {msg}", err=True)
        return {"photo": photo, "error": msg}


@click.command("query")
@click.argument("photos", nargs=-1, required=True, type=click.Path(dir_okay=False))
@db_option
@config_options(QueryConfig)
@json_option
def query_cmd(photos, db_path, as_json, **opts):
    """Which place each PHOTO shows, the photos of it, its camera pose and where it was taken.

    Several photos are answered in turn with the index loaded once; a photo that cannot be
    read gets its error and the others are still answered (exit code 1 if any failed). A
    photo that matches nothing (noise, a blank frame, another place) is an answer, not an
    error: no place, no verified photos, at most a scene-level location.
    """
    import json

    from placemine.jsonable import json_default
    from placemine.query import QuerySession, format_answer

    if len(photos) == 1 and not os.path.isfile(photos[0]):
        raise click.ClickException(f"no such photo: {photos[0]}")
    failed = 0
    answers = []
    with open_db(db_path, read_only=True) as store, \
            QuerySession(store, make_config(QueryConfig, opts), prefetch=photos[:1]) as session:
        for i, photo in enumerate(photos):
            if i + 1 < len(photos):
                session.prefetch(photos[i + 1])  # decoded and extracted while this one is answered
            ans = _answer(session, photo, single=len(photos) == 1)
            failed += "error" in ans
            if as_json:
                answers.append(ans)
            elif "error" not in ans:
                click.echo(("\n" if i else "") + format_answer(ans))
    if as_json:
        click.echo(json.dumps(answers[0] if len(photos) == 1 else answers, indent=2, default=json_default))
    if failed:
        raise SystemExit(1)
    from placemine.cli import skip_teardown

    skip_teardown()  # the store is closed and the answer printed
