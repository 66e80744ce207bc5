"""`placemine similar PHOTO [PHOTO ...]`: the collection photos most like each photo (fast, no RANSAC)."""

from __future__ import annotations

import json
import os
import sys

import click

from placemine.commands.common import db_option, open_db


def register(cli: click.Group) -> None:
    cli.add_command(similar_cmd)


@click.command("similar")
@click.argument("photos", nargs=-1, required=True, type=click.Path(dir_okay=False))
@db_option
@click.option("-k", "k", type=click.IntRange(1, 10000), default=20, show_default=True,
              help="Similar photos listed per photo.")
@click.option("--json", "as_json", is_flag=True,
              help='One JSON object per line: {"query": PHOTO, "similar": [{"path", "score"}, ...]}.')
def similar_cmd(photos, db_path, k, as_json):
    """Rank the collection for each PHOTO by TF-IDF with the spatial re-rank (no RANSAC).

    A photo that is itself in the collection (same content) is left out of its own list.
    Paths are as stored in `images.path`; `score` is the retrieval score (see the README,
    "Retrieval scores"). A collection too small for a vocabulary (at most 41 photos) has
    every photo scored instead: `score` is then the share of matching features (spatially
    consistent ratio-test matches / sqrt of the two photos' feature counts). The index is
    loaded once for all the photos. A photo that cannot be read is reported on stderr and
    the others are still answered (exit code 1).
    """
    from index.search import SimilarPhotos

    store = open_db(db_path, read_only=True)
    failed = 0
    try:
        try:
            search = SimilarPhotos(store)
        except LookupError as e:
            raise click.ClickException(str(e).strip("'\"")) from None
        for photo in photos:
            if not os.path.isfile(photo):
                click.echo(f"placemine: error: no such photo: {photo}", err=True)
                failed += 1
                continue
            try:
                hits = search.query(photo, k=k)
            except ValueError as e:
                click.echo(f"placemine: error: {e}", err=True)
                failed += 1
                continue
            except Exception as e:  # noqa: BLE001 - one photo's failure is its own line, the batch goes on
                if os.environ.get("PLACEMINE_DEBUG"):
                    raise
                from placemine.cli import error_line

                click.echo(f"placemine: error: {photo}: {error_line(e)[0]}", err=True)
                failed += 1
                continue
            if as_json:
                click.echo(json.dumps({"query": photo, "similar": [{"path": h["path"], "score": h["score"]}
                                                                   for h in hits]}))
            else:
                from placemine.wording import count

                click.echo(photo)
                for h in hits:
                    click.echo(f"  {h['score']:9.4f}  {h['path']}"
                               + (f"  ({count(h['n_inliers'], 'inlier')})" if h["n_inliers"] else ""))
    finally:
        store.close()
    if failed:
        sys.exit(1)  # the answered photos are printed; the failures said why on stderr
