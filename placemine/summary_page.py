"""The page of `placemine summarize --html OUT.html`: one self-contained HTML file.

Places in rank order, each with its canonical views (thumbnails embedded as JPEG data URIs, so
the page opens offline and can be mailed), their view-cluster sizes, the place's distinctive
tags, counts and location; then the geo clusters. Nothing is fetched from the network.
"""

from __future__ import annotations

import html
import os

THUMB_PX = 240


def thumbnail_data_uri(path: str, max_px: int = THUMB_PX) -> str | None:
    """A JPEG data URI of the photo scaled to ``max_px`` on its longer side (None if unreadable)."""
    from placemine.explore.thumbs import thumbnail_data_uri as uri

    return uri(path, max_px)


_CSS = """
body{font:14px/1.4 system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:24px;color:#222;background:#fafafa}
h1{font-size:22px;margin:0 0 4px} .sub{color:#666;margin-bottom:20px}
.place{background:#fff;border:1px solid #ddd;border-radius:8px;padding:12px 16px;margin:0 0 16px}
.place h2{font-size:17px;margin:0 0 6px} .rank{color:#888;font-weight:normal;margin-right:6px}
.meta{color:#555;margin-bottom:8px} .kind{font-size:12px;border-radius:4px;padding:1px 6px;margin-left:8px;
vertical-align:middle;background:#e8f0e8;color:#264} .kind.event{background:#fde8cf;color:#843}
.tag{display:inline-block;background:#eef3ff;color:#234;
border-radius:10px;padding:1px 8px;margin:0 4px 4px 0;font-size:13px}
.views{display:flex;flex-wrap:wrap;gap:10px} figure{margin:0;width:244px}
figure img{width:240px;height:180px;object-fit:contain;background:#eee;border:2px solid #ccc;border-radius:4px;display:block}
figure.first img{border-color:#4a7}
figcaption{font-size:12px;color:#444;margin-top:2px;word-break:break-all}
.noimg{width:240px;height:180px;background:#eee;color:#999;display:flex;align-items:center;justify-content:center}
table{border-collapse:collapse;background:#fff} td,th{border:1px solid #ddd;padding:3px 8px;text-align:left;font-size:13px}
"""


def _fmt_loc(p: dict) -> str:
    if p.get("lat_deg") is None:
        return "location unknown"
    src = {"model": "geo-registered model", "gps": "median GPS"}.get(p.get("location_source"), "")
    return f"{p['lat_deg']:.5f}, {p['lon_deg']:.5f} ({src})"


def place_title(p: dict) -> str:
    """A place's heading: its most distinctive tag, else the folder all its canonical views
    share (photo collections are often filed by place), else its component id."""
    if p["tags"]:
        return p["tags"][0]
    dirs = [os.path.dirname(v["path"]) for v in p["canonical_views"]]
    common = os.path.commonpath(dirs) if dirs and all(dirs) else ""
    return f"{common}/" if common else f"place {p['component_id']}"


def kind_text(kind: str | None, ev: dict | None) -> str:
    """``event (83% of 12 dated photos in the densest window, 3 days, 9 photographers then)`` or ``object (...)``."""
    if kind is None:
        return ""
    if not ev or ev.get("window_share") is None:
        tags = f"event tags on {ev['event_tag_share']:.0%} of its photos" if ev and ev.get("event_tags") else \
            "no dated photos"
        return f"{kind} ({tags})"
    people = ev["window_photographers"]
    tags = f", tags {', '.join(ev['event_tags'][:3])}" if ev.get("event_tags") else ""
    return (f"{kind} ({ev['window_share']:.0%} of {ev['n_dated']} dated photos in the densest window, "
            f"{ev['n_days']} day{'s' if ev['n_days'] != 1 else ''}, {people} photographer{'s' if people != 1 else ''} "
            f"then{tags})")


def _count(n: int, what: str, unknown: str) -> str:
    return unknown if n == 0 else f"{n} {what}{'s' if n != 1 else ''}"


def render_summary_page(places: list[dict], geo_clusters: list[dict], title: str,
                        max_places: int | None = None, thumb_px: int = THUMB_PX) -> str:
    """The HTML of the collection summary.

    Parameters
    ----------
    places : list of dict
        :func:`summarize.readers.read_place_summaries` (rank order).
    geo_clusters : list of dict
        :func:`summarize.readers.read_geo_clusters`.
    title : str
        Shown as the heading (the database's name).
    max_places : int, optional
        Show at most this many places (the rest are counted).
    """
    esc = html.escape
    shown = places if max_places is None else places[:max_places]
    n_photos = sum(p["n_photos"] for p in places)
    out = ["<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
           f"<title>{esc(title)}: places</title><style>{_CSS}</style></head><body>",
           f"<h1>{esc(title)}</h1>",
           f"<div class='sub'>{len(places)} places, {n_photos} photos in places; ranked by distinct "
           "(day, camera) sessions, then photos. Each place shows its canonical views (Simon, Snavely "
           "&amp; Seitz 2007) with the number of photos whose view cluster each one heads.</div>"]
    for p in shown:
        tags = "".join(f"<span class='tag'>{esc(t)}</span>" for t in p["tags"]) or "<i>no tags</i>"
        name = esc(place_title(p))
        out.append("<div class='place'>")
        kind = p.get("kind")
        label = f"<span class='kind {esc(kind)}'>{esc(kind)}</span>" if kind else ""
        out.append(f"<h2><span class='rank'>#{p['rank']}</span>{name}{label}</h2>")
        lm = "" if p.get("landmark_cluster_id") is None else f" · landmark cluster {p['landmark_cluster_id']}"
        out.append(f"<div class='meta'>component {p['component_id']} · {p['n_photos']} photos "
                   f"({p['n_registered']} in a model) · {_count(p['n_days'], 'day', 'no EXIF dates')} · "
                   f"{_count(p['n_cameras'], 'camera', 'no EXIF camera')} · "
                   f"{_count(p['n_sessions'], 'session', 'no sessions')} · {esc(_fmt_loc(p))}{lm}</div>")
        if kind:
            out.append(f"<div class='meta'>{esc(kind_text(kind, p.get('kind_evidence')))}</div>")
        out.append(f"<div class='meta'>{tags}</div><div class='views'>")
        for k, v in enumerate(p["canonical_views"]):
            uri = thumbnail_data_uri(os.path.join(v["root"], v["path"]), thumb_px)
            img = (f"<img src='{uri}' alt='{esc(v['path'])}'>" if uri else
                   f"<div class='noimg'>{esc(v['path'])} unreadable</div>")
            out.append(f"<figure class='{'first' if k == 0 else ''}'>{img}<figcaption>"
                       f"view {v['rank']}: <b>{v['cluster_size']}</b> photo"
                       f"{'s' if v['cluster_size'] != 1 else ''} · {esc(v['path'])}</figcaption></figure>")
        out.append("</div></div>")
    if len(shown) < len(places):
        out.append(f"<p>{len(places) - len(shown)} more places not shown (--html-places).</p>")
    for scale in ("landmark", "city"):
        rows = [g for g in geo_clusters if g["scale"] == scale]
        if not rows:
            continue
        bw = rows[0]["bandwidth_km"]
        out.append(f"<h2>GPS clusters at the {scale} scale (mean-shift, {bw:g} km; "
                   f"{len(rows)} clusters)</h2><table><tr><th>cluster</th><th>photos</th>"
                   "<th>lat, lon</th><th>median radius</th><th>kind</th><th>tags</th></tr>")
        for g in rows[:50]:
            gk = g.get("kind")
            out.append(f"<tr><td>{g['cluster_id']}</td><td>{g['n_photos']}</td>"
                       f"<td>{g['lat_deg']:.5f}, {g['lon_deg']:.5f}</td><td>{g['radius_m']:.0f} m</td>"
                       f"<td title='{esc(kind_text(gk, g.get('kind_evidence')))}'>{esc(gk or '')}</td>"
                       f"<td>{esc(', '.join(g['tags']))}</td></tr>")
        out.append("</table>")
        if len(rows) > 50:
            out.append(f"<p>{len(rows) - 50} smaller clusters not shown.</p>")
    out.append("</body></html>")
    return "\n".join(out)
