"""`placemine summarize`: canonical views, view clusters, ranked places, geo clusters, tags.

Every stage setting is an option generated from :class:`summarize.stage.SummarizeConfig` and
its parts (:class:`summarize.canonical.CanonicalConfig`, :class:`summarize.tags.TagConfig`).
"""

from __future__ import annotations

import os

import click
import numpy as np

from placemine.commands.common import OutputPath, db_option, emit, is_tty, json_option, open_db
from placemine.commands.options import config_options, make_config, stage_config, stage_options
from placemine.registry import get_stage
from placemine.summary_page import kind_text
from placemine.wording import count, number
from summarize.stage import SummarizeConfig
from summarize.timelapse import TimelapseConfig

SUMMARIZE = get_stage("summarize")


def _text(r: dict) -> str:
    s = r["run"]
    lines = []
    if s is None:  # shown from a database that cannot be written: nothing was recomputed
        lines.append(f"stored summaries of {count(len(r['places']), 'place')} (not recomputed)")
    else:
        gc = s.get("geo_clusters", {})
        lines += [f"summarized {count(s['places'], 'place')} ({count(s['photos_in_places'], 'photo')}, "
                  f"{number(s['places_done'])} computed, {number(s['places_kept'])} unchanged): "
                  f"{count(s['canonical_views'], 'canonical view')}; "
                  f"{count(s.get('events', 0), 'event')}; "
                  f"GPS clusters: {number(gc.get('landmark', 0))} landmark, {number(gc.get('city', 0))} city "
                  f"({s['seconds']:.2f} s)"]
    for p in r["places"][: r["show"]]:
        loc = ("location unknown" if p["lat_deg"] is None else
               f"{p['lat_deg']:.5f}, {p['lon_deg']:.5f} ({p['location_source']})")
        tags = f" [{', '.join(p['tags'])}]" if p["tags"] else ""
        kind = f", {kind_text(p['kind'], p['kind_evidence'])}" if p.get("kind") else ""
        # "#N" is a rank wherever placemine prints one; ids are "place N", "model N", "run N"
        lines.append(f"#{p['rank']:<3} place {p['component_id']}: {count(p['n_photos'], 'photo')}, "
                     f"{count(p['n_days'], 'day')}, {count(p['n_cameras'], 'camera')}, "
                     f"{count(p['n_sessions'], 'session')}, {loc}{kind}{tags}")
        for v in p["canonical_views"][:5]:
            lines.append(f"       view {v['rank']}: {v['path']} ({count(v['cluster_size'], 'photo')})")
        if len(p["canonical_views"]) > 5:
            lines.append(f"       ... {count(len(p['canonical_views']) - 5, 'more view')}")
    if len(r["places"]) > r["show"]:
        lines.append(f"... {count(len(r['places']) - r['show'], 'more place')} (--json lists all)")
    if r.get("html"):
        lines.append(f"wrote {r['html']}")
    return "\n".join(lines)


def _read_only(db_path: str) -> bool:
    """The database exists but cannot be written (a read-only file, folder or mount: DuckDB
    writes its log beside the file)."""
    if not os.path.exists(db_path):
        return False
    folder = os.path.dirname(os.path.abspath(db_path))
    return not (os.access(db_path, os.W_OK) and os.access(folder, os.W_OK))


def _write_page(places: list, geo: dict, db_path: str, html_out: str, max_places: int) -> str:
    """Write the summary page atomically (a reader never sees half a page); returns its path."""
    from placemine.summary_page import render_summary_page

    page = render_summary_page(places, geo, os.path.basename(db_path), max_places=max_places)
    tmp = html_out + ".tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(page)
    os.replace(tmp, html_out)
    return html_out


def summarize_config(opts: dict, prefix: str = "") -> SummarizeConfig:
    """:class:`SummarizeConfig` (with its canonical-view and tag parts) from the generated options."""
    return stage_config(SUMMARIZE, opts, prefix)


def register(cli: click.Group) -> None:
    @cli.command("summarize")
    @db_option
    @stage_options(SUMMARIZE)
    @click.option("--html", "html_out", type=OutputPath("file"), default=None,
                  help="Also write a self-contained HTML page of the summary here.")
    @click.option("--html-places", type=click.IntRange(min=1), default=200, show_default=True,
                  help="Places shown on the HTML page at most.")
    @click.option("--show", type=click.IntRange(min=0), default=20, show_default=True,
                  help="Places listed in the text output.")
    @json_option
    def summarize_cmd(db_path, html_out, html_places, show, as_json, **opts):
        """Canonical views and view clusters of every place, places ranked, GPS clusters (resumable)."""
        from index.readers import count_images
        from summarize.readers import has_summaries, read_geo_clusters, read_place_summaries
        from summarize.stage import SummarizeError, run_summarize

        cfg = summarize_config(opts)
        read_only = _read_only(db_path)
        with open_db(db_path, read_only=read_only, must_exist=True) as store:
            if read_only:
                # Nothing can be recomputed, but the summaries stored need no write to be
                # shown (or drawn as the --html page): show those, saying they were not.
                s = None
                if not has_summaries(store):
                    raise click.ClickException(
                        f"{db_path} cannot be written and holds no summaries to show (run "
                        "`placemine summarize` where the database can be written)")
                click.echo(f"placemine: note: {db_path} cannot be written: showing the summaries stored "
                           "in it, not recomputed", err=True)
            else:
                if count_images(store) == 0:
                    raise click.ClickException(f"{db_path} holds no photos (run `placemine index PHOTOS` first)")
                try:
                    s = run_summarize(store, cfg, progress=is_tty() and not as_json)
                except SummarizeError as e:
                    raise click.ClickException(str(e)) from None
            places = read_place_summaries(store)
            geo = read_geo_clusters(store)
            result = {"run": s, "places": places, "geo_clusters": geo, "show": show}
            if html_out:
                result["html"] = _write_page(places, geo, db_path, html_out, html_places)
        if as_json:
            result.pop("show")
        emit(result, as_json, _text)

    cli.add_command(timelapse_cmd)


def _timelapse_json(tl: list[dict]) -> list[dict]:
    """The ``--json`` contract: ``[{"place", "view_cluster", "reference", "video", "frames":
    [{"photo", "taken", "file", "residual_px"}, ...]}, ...]`` (plus the warp and span)."""
    return [{"place": t["place"], "view_cluster": t["view_cluster"], "reference": t["reference"],
             "video": t["video"], "taken_from": t["taken_from"], "taken_to": t["taken_to"],
             "frames": [{"photo": f["photo"], "taken": f["taken"], "file": f["file"],
                         "residual_px": round(float(f["residual_px"]), 3), "warp": f["warp"]}
                        for f in t["frames"]]} for t in tl]


def _too_few(c: dict, min_photos: int) -> str:
    why = []
    if c["undated"]:
        why.append(f"{number(c['undated'])} undated")
    if c["unaligned"]:
        why.append(f"{number(c['unaligned'])} not aligned to it")
    more = f" ({', '.join(why)})" if why else ""
    return (f"place {c['place']}, view {c['view_cluster']}: too few dated registered photos for a time-lapse: "
            f"{c['dated_aligned']} of {count(c['photos'], 'photo')}{more}; at least {min_photos} needed")


def _timelapse_text(r: dict) -> str:
    lines = []
    by_id = {t["timelapse_id"]: t for t in r["timelapses"]}
    for c in r["clusters"]:
        t = by_id.get(c["timelapse_id"])
        if t is None:
            lines.append(_too_few(c, r["min_photos"]))
            continue
        warps: dict[str, int] = {}
        for f in t["frames"]:
            warps[f["warp"]] = warps.get(f["warp"], 0) + 1
        res = np.median([f["residual_px"] for f in t["frames"]]) if t["frames"] else float("nan")
        how = ", ".join(f"{w} {n}" for w, n in sorted(warps.items()))
        lines.append(f"place {t['place']}, view {t['view_cluster']}: {count(t['n_frames'], 'frame')} "
                     f"{t['taken_from']:%Y-%m-%d} .. {t['taken_to']:%Y-%m-%d} ({how}; median residual {res:.2f} px)"
                     f"{'; no model: aligned by the homographies of its verified matches' if c['fixed_spot'] else ''}"
                     f" -> {t['video']}")
    if not r["clusters"]:
        lines.append("no viewpoint clusters (run `placemine summarize` first)")
    return "\n".join(lines)


@click.command("timelapse")
@db_option
@click.option("--place", "place", type=click.IntRange(min=0), default=None, help="Only this place (its id).")
@click.option("--all", "all_places", is_flag=True, help="Every place (the default).")
@click.option("--out", "out_dir", type=OutputPath("dir"), default="timelapses", show_default=True,
              help="Folder of the frames and videos (place_<id>/view_<rank>/).")
@config_options(TimelapseConfig)
@json_option
def timelapse_cmd(db_path, place, all_places, out_dir, as_json, **opts):
    """Time-lapses of each place's viewpoint clusters: photos warped into the canonical view, in date order."""
    from summarize.readers import has_summaries, read_timelapses
    from summarize.timelapse_stage import run_timelapse

    if place is not None and all_places:
        raise click.UsageError("give --place N or --all, not both")
    cfg = make_config(TimelapseConfig, opts)
    with open_db(db_path, must_exist=True) as store:
        if not has_summaries(store):
            raise click.ClickException(f"{db_path} holds no view clusters (run `placemine summarize` first)")
        s = run_timelapse(store, cfg, out_dir, None if place is None else [place])
        if place is not None and not s["clusters"]:
            raise click.ClickException(f"place {place} has no view clusters in {db_path}")
        tl = [t for t in read_timelapses(store) if t["timelapse_id"] in set(s["timelapses"])]
    if place is not None and not tl:
        raise click.ClickException("; ".join(_too_few(c, cfg.min_photos) for c in s["clusters"]))
    if as_json:
        for c in s["clusters"]:
            if c["timelapse_id"] is None:
                click.echo(f"placemine: note: {_too_few(c, cfg.min_photos)}", err=True)
        emit(_timelapse_json(tl), True)
    else:
        emit({**s, "timelapses": tl, "min_photos": cfg.min_photos}, False, _timelapse_text)
