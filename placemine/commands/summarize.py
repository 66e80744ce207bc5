"""`placemine summarize`: canonical views, view clusters, ranked places, geo clusters, tags."""

from __future__ import annotations

import os

import click

from placemine.commands.common import db_option, emit, is_tty, json_option, open_db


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


def register(cli: click.Group) -> None:
    @cli.command("summarize")
    @db_option
    @click.option("--alpha", type=click.FloatRange(min=0), default=0.5, show_default=True,
                  help="Cost of each canonical view in E(C) (summed cosine similarity).")
    @click.option("--beta", type=click.FloatRange(min=0), default=3.0, show_default=True,
                  help="Penalty on the similarity between canonical views in E(C).")
    @click.option("--max-views", type=click.IntRange(min=1), default=50, show_default=True,
                  help="Canonical views per place at most.")
    @click.option("--landmark-km", type=click.FloatRange(min=0, min_open=True), default=0.1,
                  show_default=True, help="Mean-shift bandwidth of landmark-scale GPS clusters.")
    @click.option("--city-km", type=click.FloatRange(min=0, min_open=True), default=50.0,
                  show_default=True, help="Mean-shift bandwidth of city-scale GPS clusters.")
    @click.option("--rank-by", type=click.Choice(["sessions", "photos", "days", "cameras"]),
                  default="sessions", show_default=True,
                  help="Rank places by distinct (day, camera) sessions, photos, days or cameras.")
    @click.option("--top-tags", type=click.IntRange(min=0), default=5, show_default=True,
                  help="Distinctive tags kept per place and geo cluster.")
    @click.option("--html", "html_out", type=click.Path(dir_okay=False), default=None,
                  help="Also write a self-contained HTML page of the summary here.")
    @click.option("--html-places", type=click.IntRange(min=1), default=200, show_default=True,
                  help="Places shown on the HTML page at most.")
    @click.option("--show", type=click.IntRange(min=0), default=20, show_default=True,
                  help="Places listed in the text output.")
    @json_option
    def summarize_cmd(db_path, alpha, beta, max_views, landmark_km, city_km, rank_by, top_tags,
                      html_out, html_places, show, as_json):
        """Canonical views and view clusters of every place, places ranked, GPS clusters (resumable)."""
        from summarize.canonical import CanonicalConfig
        from summarize.stage import (
            SummarizeConfig,
            read_geo_clusters,
            read_place_summaries,
            run_summarize,
        )
        from summarize.tags import TagConfig

        cfg = SummarizeConfig(canonical=CanonicalConfig(alpha=alpha, beta=beta, max_views=max_views),
                              tags=TagConfig(top_k=top_tags), landmark_km=landmark_km, city_km=city_km,
                              rank_by=rank_by)
        with open_db(db_path, must_exist=True) as store:
            if store.count("images") == 0:
                raise click.ClickException(f"{db_path} holds no photos (run `placemine index PHOTOS` first)")
            s = run_summarize(store, cfg, progress=is_tty() and not as_json)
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
