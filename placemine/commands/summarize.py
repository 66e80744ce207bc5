"""`placemine summarize`: canonical views, view clusters, ranked places, geo clusters, tags.

Every stage setting is an option generated from :class:`summarize.stage.SummarizeConfig` and
its parts (:class:`summarize.canonical.CanonicalConfig`, :class:`summarize.tags.TagConfig`).
"""

from __future__ import annotations

import os

import click

from placemine.commands.common import db_option, emit, is_tty, json_option, open_db
from placemine.commands.options import stage_config, stage_options
from placemine.registry import get_stage
from summarize.stage import SummarizeConfig

SUMMARIZE = get_stage("summarize")


def _text(r: dict) -> str:
    s = r["run"]
    gc = s.get("geo_clusters", {})
    lines = [f"summarized {s['places']} places ({s['photos_in_places']} photos, {s['places_done']} "
             f"computed, {s['places_kept']} unchanged): {s['canonical_views']} canonical views; "
             f"GPS clusters: {gc.get('landmark', 0)} landmark, {gc.get('city', 0)} city "
             f"({s['seconds']:.2f} s)"]
    for p in r["places"][: r["show"]]:
        loc = ("location unknown" if p["lat_deg"] is None else
               f"{p['lat_deg']:.5f}, {p['lon_deg']:.5f} ({p['location_source']})")
        tags = f" [{', '.join(p['tags'])}]" if p["tags"] else ""
        lines.append(f"#{p['rank']:<3} place {p['component_id']}: {p['n_photos']} photos, {p['n_days']} days, "
                     f"{p['n_cameras']} cameras, {p['n_sessions']} sessions, {loc}{tags}")
        for v in p["canonical_views"][:5]:
            lines.append(f"       view {v['rank']}: {v['path']} ({v['cluster_size']} photos)")
        if len(p["canonical_views"]) > 5:
            lines.append(f"       ... {len(p['canonical_views']) - 5} more views")
    if len(r["places"]) > r["show"]:
        lines.append(f"... {len(r['places']) - r['show']} more places (--json lists all)")
    if r.get("html"):
        lines.append(f"wrote {r['html']}")
    return "\n".join(lines)


def summarize_config(opts: dict, prefix: str = "") -> SummarizeConfig:
    """:class:`SummarizeConfig` (with its canonical-view and tag parts) from the generated options."""
    return stage_config(SUMMARIZE, opts, prefix)


def register(cli: click.Group) -> None:
    @cli.command("summarize")
    @db_option
    @stage_options(SUMMARIZE)
    @click.option("--html", "html_out", type=click.Path(dir_okay=False), default=None,
                  help="Also write a self-contained HTML page of the summary here.")
    @click.option("--html-places", type=click.IntRange(min=1), default=200, show_default=True,
                  help="Places shown on the HTML page at most.")
    @click.option("--show", type=click.IntRange(min=0), default=20, show_default=True,
                  help="Places listed in the text output.")
    @json_option
    def summarize_cmd(db_path, html_out, html_places, show, as_json, **opts):
        """Canonical views and view clusters of every place, places ranked, GPS clusters (resumable)."""
        from index.readers import count_images
        from summarize.readers import read_geo_clusters, read_place_summaries
        from summarize.stage import SummarizeError, run_summarize

        cfg = summarize_config(opts)
        with open_db(db_path, must_exist=True) as store:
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
                from placemine.summary_page import render_summary_page

                page = render_summary_page(places, geo, os.path.basename(db_path), max_places=html_places)
                tmp = html_out + ".tmp"
                with open(tmp, "w", encoding="utf-8") as fh:
                    fh.write(page)
                os.replace(tmp, html_out)
                result["html"] = html_out
        if as_json:
            result.pop("show")
        emit(result, as_json, _text)
