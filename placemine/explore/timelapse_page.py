"""The time-lapse page of a place (``place_<id>.html``): each of its time-lapses played frame
by frame on the frames' time axis.

The frames and the video are copied beside the page (``timelapses/place_<id>_view_<rank>/``),
so the explorer folder opens anywhere, offline. The player is the page script's
(``assets/explorer.js``: ``data.timelapses``).
"""

from __future__ import annotations

import shutil
from pathlib import Path

from placemine.explore import figures as F
from placemine.explore.html import esc, figure_json, page_html
from placemine.wording import count


def place_page_name(component_id: int) -> str:
    return f"place_{int(component_id)}.html"


def _kind_label(store, component_id: int) -> str:
    """The place's kind (object / event, summarize's place kinds) as a small label, its evidence on hover."""
    from placemine.summary_page import kind_text
    from summarize.readers import read_kinds

    k = read_kinds(store, "place").get(int(component_id))
    if not k:
        return ""
    return (f' <span class="kind {esc(k["kind"])}" title="{esc(kind_text(k["kind"], k["evidence"]))}">'
            f'{esc(k["kind"])}</span>')


def _copy(src: str, dst: Path) -> bool:
    s = Path(src)
    if not s.is_file():
        return False
    if not (dst.is_file() and dst.stat().st_size == s.stat().st_size and dst.stat().st_mtime >= s.stat().st_mtime):
        shutil.copy2(s, dst)
    return True


def place_timelapse_page(store, component_id: int, timelapses: list[dict], out: Path) -> tuple[str, dict]:
    """The HTML of one place's time-lapse page and what it copied.

    Returns
    -------
    (html, {"frames": copied, "missing": frame files not found})
    """
    body, players, figs = [], [], {}
    copied = missing = 0
    for t in timelapses:
        key = f"place_{int(t['place'])}_view_{int(t['view_cluster'])}"
        d = out / "timelapses" / key
        d.mkdir(parents=True, exist_ok=True)
        frames = []
        for f in t["frames"]:
            name = Path(f["file"]).name
            ok = _copy(f["file"], d / name)
            copied += ok
            missing += not ok
            frames.append({"src": f"timelapses/{key}/{name}" if ok else None, "photo": f["photo"],
                           "taken": f["taken"].isoformat(sep=" ") if hasattr(f["taken"], "isoformat") else str(f["taken"]),
                           "warp": f["warp"], "residual_px": round(float(f["residual_px"]), 2)})
        video = f"timelapses/{key}/{Path(t['video']).name}" if _copy(t["video"], d / Path(t["video"]).name) else None
        axis_id = f"axis_{key}"
        figs[axis_id] = figure_json(F.timelapse_axis_figure([f["taken"] for f in t["frames"]],
                                                            [f["photo"] for f in t["frames"]],
                                                            [f["residual_px"] for f in t["frames"]]))
        players.append({"id": key, "axis": axis_id, "fps": float(t["fps"]), "frames": frames})
        span = f"{t['taken_from']:%Y-%m-%d} to {t['taken_to']:%Y-%m-%d}"
        lost = sum(1 for f in frames if f["src"] is None)
        note = (f" <strong>{count(lost, 'frame')} not found</strong> (rerun <code>placemine timelapse</code>)"
                if lost else "")
        vid = f' · <a href="{esc(video)}">video (animated WebP)</a>' if video else ""
        body.append(f"""<section class="timelapse" id="{esc(key)}"><h2>View {int(t['view_cluster'])}:
{count(len(frames), 'frame')}, {esc(span)}</h2>
<p class="note">Reference (every frame is warped into it): {esc(t['reference'])}{vid}.
Light matched to the reference (a gain per channel), then a per-pixel median of {count(int(t['median_window']), 'frame')}: passers-by fade,
lasting change stays.{note}</p>
<div class="player"><img class="tl-frame" alt="time-lapse frame" width="{int(t['width'])}" height="{int(t['height'])}">
<div class="controls"><button type="button" class="tl-play">play</button>
<input type="range" class="tl-slider" min="0" max="{max(len(frames) - 1, 0)}" value="0" step="1">
<span class="tl-label"></span></div>
<div id="{esc(axis_id)}" class="plot tl-axis"></div></div></section>""")
    payload = {"figures": figs, "photos": {}, "timelapses": players}
    html = page_html(f"placemine: place {int(component_id)} time-lapses",
                 f"place {int(component_id)}{_kind_label(store, component_id)} · {esc(store.path)}",
                 '<p><a href="index.html">← collection</a></p>\n' + "\n".join(body), payload, geo=False)
    return html, {"frames": copied, "missing": missing}


def write_place_pages(store, out: Path) -> dict:
    """A page per place with time-lapses. Returns ``{component_id: page file name}`` and the
    copy counts under ``"_counts"``."""
    from summarize.readers import read_timelapses

    by: dict[int, list] = {}
    for t in read_timelapses(store):
        by.setdefault(int(t["place"]), []).append(t)
    pages, copied, missing = {}, 0, 0
    for c, tls in sorted(by.items()):
        html, n = place_timelapse_page(store, c, tls, out)
        (out / place_page_name(c)).write_text(html, encoding="utf-8")
        pages[c] = place_page_name(c)
        copied += n["frames"]
        missing += n["missing"]
    return {"pages": pages, "frames": copied, "missing": missing}
