"""Browsing a reconstructed collection as Photo Tourism does: `placemine related PHOTO`,
`placemine photos-of PHOTO --box ...`, `placemine annotate PHOTO --box ... --label ...` and
`placemine annotations`. Photos are named as `placemine similar` names them (the stored path,
relative to the collection, or the file's absolute path; an image id works too) and printed
as stored paths."""

from __future__ import annotations

import json
import os

import click

from placemine.commands.common import db_option, json_option, open_db


def _photo_id(store, photo: str) -> int:
    """The image id of a photo named by stored path, absolute path or id (ClickException)."""
    from index.images import image_ids_by_path, read_image_files

    by_path = image_ids_by_path(store)
    iid = by_path.get(photo.replace(os.sep, "/"))
    if iid is None and os.path.exists(photo):
        real = os.path.realpath(photo)
        iid = next((i for i, f in read_image_files(store).items() if os.path.realpath(f) == real), None)
    if iid is None and photo.isdigit() and int(photo) in set(by_path.values()):
        iid = int(photo)
    if iid is None:
        raise click.ClickException(f"{photo}: not a photo of this database")
    return int(iid)


def _registered(store, photo: str) -> int:
    """The image id of a photo that some model registered (one clear error line otherwise)."""
    from sfm.readers import read_unregistered
    from sfm.views import photo_model

    iid = _photo_id(store, photo)
    if photo_model(store, iid) is None:
        why = read_unregistered(store, [iid]).get(iid)
        raise click.ClickException(f"{photo}: not registered in any model"
                                   + (f" ({why})" if why else " (run placemine index or placemine sfm first)"))
    return iid


def _box(text: str) -> tuple[float, float, float, float]:
    try:
        v = [float(s) for s in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 4:
        raise click.BadParameter(f"{text!r}: expected X0,Y0,X1,Y1 (file pixels)", param_hint="--box")
    return tuple(v)


def _paths(store, ids) -> dict[int, str]:
    from index.images import read_image_paths

    ids = sorted({int(i) for i in ids if i is not None})
    return read_image_paths(store, ids) if ids else {}


def _fmt_box(box) -> str:
    return ",".join(f"{v:g}" for v in box)


def _echo_list(rows: list[dict], as_json: bool, empty: str, line) -> None:
    """A JSON list, or one line per row (``empty`` when there is none)."""
    if as_json:
        click.echo(json.dumps(rows))
        return
    if not rows:
        click.echo(empty)
    for r in rows:
        click.echo(line(r))


def register(cli: click.Group) -> None:
    cli.add_command(related)
    cli.add_command(photos_of_cmd)
    cli.add_command(annotate_cmd)
    cli.add_command(annotations_cmd)
    cli.add_command(path_cmd)
    cli.add_command(orbits_cmd)


@click.command("related")
@click.argument("photo")
@db_option
@json_option
def related(photo, db_path, as_json):
    """List PHOTO's related views (Photo Tourism): the registered photos to its left, right,
    up, down, a closer view, a wider one and similar views, best first (the related views
    stage, run by `placemine index`, stores them)."""
    from sfm.views import RELATIONS, read_related

    with open_db(db_path, read_only=True, must_exist=True) as store:
        iid = _registered(store, photo)
        try:
            rel = read_related(store, iid) or {r: [] for r in RELATIONS}
        except LookupError as e:
            raise click.ClickException(str(e).strip("'\"")) from None
        paths = _paths(store, [iid] + [o for v in rel.values() for o in v])
    res = {"photo": paths[iid], **{r: [paths[o] for o in rel[r]] for r in RELATIONS}}
    if as_json:
        click.echo(json.dumps(res))
        return
    click.echo(res["photo"])
    for r in RELATIONS:
        click.echo(f"  {r:8s} " + (", ".join(res[r]) if res[r] else "-"))


@click.command("photos-of")
@click.argument("photo")
@click.option("--box", "box", required=True, metavar="X0,Y0,X1,Y1",
              help="A box in PHOTO's file pixels (origin top-left, x right, y down).")
@db_option
@json_option
def photos_of_cmd(photo, box, db_path, as_json):
    """The registered photos that see the 3D points inside a box of PHOTO, best view first
    (the share of the points each observes x the square root of the image share their
    projection covers x how frontally it sees their surface), each with the points'
    projected box in its own file pixels. PHOTO itself is listed too."""
    from sfm.views import photos_of

    b = _box(box)
    with open_db(db_path, read_only=True, must_exist=True) as store:
        iid = _registered(store, photo)
        try:
            hits = photos_of(store, iid, b)
        except ValueError as e:
            raise click.ClickException(f"{photo}: {e}") from None
        paths = _paths(store, [h["image_id"] for h in hits])
    res = [{"photo": paths[h["image_id"]], "score": h["score"], "box": h["box"], "n_points": h["n_points"]}
           for h in hits]
    _echo_list(res, as_json, "no reconstructed points inside the box",
               lambda h: f"  {h['score']:.4f}  {h['photo']}  box {_fmt_box(h['box'])}  ({h['n_points']} points)")


@click.command("annotate")
@click.argument("photo")
@click.option("--box", "box", required=True, metavar="X0,Y0,X1,Y1",
              help="A box in PHOTO's file pixels (origin top-left, x right, y down).")
@click.option("--label", required=True, help="The label's text.")
@db_option
@json_option
def annotate_cmd(photo, box, label, db_path, as_json):
    """Store LABEL on the 3D points inside a box of PHOTO; `placemine annotations` shows it
    on every registered photo that observes enough of them (a model rebuilt later gets it
    back through the points' tracks)."""
    from sfm.annotate import annotate

    b = _box(box)
    with open_db(db_path, must_exist=True) as store:
        iid = _registered(store, photo)
        try:
            res = annotate(store, iid, b, label)
        except ValueError as e:
            raise click.ClickException(f"{photo}: {e}") from None
    res = {"annotation_id": res["annotation_id"], "photo": photo, "label": label, "n_points": res["n_points"]}
    if as_json:
        click.echo(json.dumps(res))
    else:
        click.echo(f"annotation {res['annotation_id']}: {label!r} on {res['n_points']} points of {photo}")


@click.command("annotations")
@click.option("--photo", default=None, help="Only the labels shown on this photo.")
@db_option
@json_option
def annotations_cmd(photo, db_path, as_json):
    """List the labels per photo that shows them: the label, its box (the projection of its
    points the photo observes, clipped to the photo, file pixels), the points and the photo
    it was written on. A label that can no longer be placed (its points are gone from the
    rebuilt models) is listed with photo and box null and a status saying so."""
    from sfm.annotate import transfers

    with open_db(db_path, read_only=True, must_exist=True) as store:
        iid = _registered(store, photo) if photo else None
        rows = transfers(store, iid)
        paths = _paths(store, [r["image_id"] for r in rows] + [r["source_image_id"] for r in rows])
    res = [{"photo": paths.get(r["image_id"]), "label": r["label"], "box": r["box"], "n_points": r["n_points"],
            "source": paths[r["source_image_id"]], "annotation_id": r["annotation_id"], "status": r["status"]}
           for r in rows]
    _echo_list(res, as_json, "no annotations",
               lambda r: f"  {r['label']!r} (from {r['source']}): {r['status']}" if r["photo"] is None else
               f"  {r['photo']}  {r['label']!r}  box {_fmt_box(r['box'])}  ({r['n_points']} points, "
               f"from {r['source']})")


@click.command("path")
@click.argument("photo_a")
@click.argument("photo_b")
@db_option
@json_option
def path_cmd(photo_a, photo_b, db_path, as_json):
    """A path of registered photos from PHOTO_A to PHOTO_B in which every step is a small,
    well-supported move (>= 50 verified inliers, a turn of at most 45 degrees), the cheapest
    by Finding Paths' transition cost rather than the fewest hops."""
    from sfm.paths import find_path

    with open_db(db_path, read_only=True, must_exist=True) as store:
        a, b = _registered(store, photo_a), _registered(store, photo_b)
        try:
            res = find_path(store, a, b)
        except LookupError as e:
            raise click.ClickException(str(e).strip("'\"")) from None
        paths = _paths(store, res["image_ids"])
    out = {"photos": [paths[i] for i in res["image_ids"]], "steps": res["steps"]}
    if as_json:
        click.echo(json.dumps(out))
        return
    click.echo(out["photos"][0])
    for p, st in zip(out["photos"][1:], out["steps"], strict=True):
        click.echo(f"  -> {p}  ({st['inliers']} inliers, {st['angle_deg']:g} degrees)")


@click.command("orbits")
@click.option("--kind", type=click.Choice(["orbit", "panorama"]), default=None, help="Only this kind.")
@db_option
@json_option
def orbits_cmd(kind, db_path, as_json):
    """List the orbits (photos circling a point of interest) and panoramas (photos taken from
    one spot, turning) found in the models, each with its photos in order along the arc or
    the turn (the orbits stage, `placemine find-orbits` or `placemine index`, finds them)."""
    from summarize.readers import count_searched_models, read_capture_groups

    with open_db(db_path, read_only=True, must_exist=True) as store:
        groups = read_capture_groups(store, kind)
        searched = count_searched_models(store)
        paths = _paths(store, [i for g in groups for i in g["image_ids"]])
    res = [{"kind": g["kind"], "place": g["component_id"], "photos": [paths[i] for i in g["image_ids"]],
            "group_id": g["group_id"], "model": g["reconstruction_id"], "span_deg": round(g["span_deg"], 1)}
           for g in groups]
    empty = (f"no orbits or panoramas in the {searched} model(s)" if searched else
             "no orbits or panoramas searched for yet (placemine find-orbits, or placemine index)")
    _echo_list(res, as_json, empty,
               lambda g: f"  {g['kind']:8s} place {g['place']}  {len(g['photos'])} photos over "
               f"{g['span_deg']:g} degrees: " + ", ".join(g["photos"]))
