"""``placemine explore OUT_DIR``: static HTML pages that open from disk, offline.

``OUT_DIR/index.html`` (the collection: map, places ranked, counts per stage) and one
``model_<id>.html`` per model (3D points and cameras, histograms, the component's photos), with
``assets/`` (plotly.js, the Natural Earth basemap, the page script and style) and ``thumbs/``
beside them. Every string that comes from files is escaped here (``html.escape``) or passed to
the page script as JSON (which sets it as text, never as HTML).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from index.store import Store
from placemine.explore import data as D
from placemine.explore import figures as F
from placemine.explore.html import (
    esc,
    figure_json,
    model_page_name,
    popup_page_name,
    write_assets,
)
from placemine.explore.html import page_html as _page
from placemine.explore.thumbs import make_thumbnails
from placemine.explore.timelapse_page import write_place_pages
from placemine.explore.viewer import model_viewer, model_viewer_annotations, viewer_section_html
from placemine.summary_page import kind_text
from placemine.wording import count
from summarize import readers as summarize_readers


def _fmt(v, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "–"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    if isinstance(v, int | np.integer):
        return f"{int(v):,}"
    return esc(v)


def _photo_info(photos: dict, row: int, thumbs: dict, status: str = "") -> dict:
    iid = int(photos["image_id"][row])
    lat, lon = photos["lat_deg"][row], photos["lon_deg"][row]
    cam = " ".join(s for s in (photos["make"][row], photos["model"][row]) if s)
    gps = f"{lat:.6f}, {lon:.6f} ({photos['gps_source'][row] or 'exif'})" if np.isfinite(lat) else ""
    return {"path": str(photos["path"][row]), "thumb": thumbs.get(iid), "camera": cam,
            "taken_at": str(photos["taken_at"][row]), "gps": gps, "status": status}


def _thumb_html(iid: int, photos_json: dict, cls: str = "", title: str = "", extra: str = "") -> str:
    p = photos_json.get(str(iid), {})
    img = (f"<img src=\"thumbs/{esc(p['thumb'])}\" alt=\"{esc(p.get('path'))}\" loading=\"lazy\">"
           if p.get("thumb") else "<div class=\"missing\">photo not found</div>")
    t = f" title=\"{esc(title)}\"" if title else ""
    return (f"<figure class=\"thumb {cls}\" data-image-id=\"{int(iid)}\"{t}>{img}"
            f"<figcaption>{esc(p.get('path', iid))}{extra}</figcaption></figure>")


def _unplaced_html(photos: dict, places: list[D.Place], photos_json: dict, limit: int = 300) -> str:
    in_place = set()
    for p in places:
        in_place |= set(p.image_ids.tolist())
    rest = [int(i) for i in photos["image_id"].tolist() if int(i) not in in_place]
    if not rest:
        return ""
    more = f" (first {limit} shown)" if len(rest) > limit else ""
    return (f"<section><details><summary>{count(len(rest), 'photo')} in no place{more}: matched too few others "
            f"to be reconstructed</summary><div class=\"grid\">"
            + "".join(_thumb_html(i, photos_json, "unregistered") for i in rest[:limit])
            + "</div></details></section>")


def collection_page(store: Store, photos: dict, models: list[dict], places: list[D.Place],
                    thumbs: dict, place_pages: dict | None = None) -> str:
    """The HTML of ``index.html`` (``place_pages``: component id -> its time-lapse page)."""
    rows = {int(i): k for k, i in enumerate(photos["image_id"].tolist())}
    photos_json = {str(i): _photo_info(photos, k, thumbs) for i, k in rows.items()}
    from placemine.explore.plots import collection_map_layers

    has = np.isfinite(photos["lat_deg"]) & np.isfinite(photos["lon_deg"])
    geo_models = [m for m in models if m["enu_from_model"] is not None and m.get("ref_lat_deg") is not None]
    layers = collection_map_layers(store, photos, models, link_models=True)
    map_fig = F.world_map_figure(layers)
    n_gps = int(has.sum())

    stage_rows = []
    for s in D.stage_counts(store):
        rows_txt = _fmt(s["rows"]) if s["rows"] is not None else "–"
        if s.get("extra") is not None:
            rows_txt += f" / {_fmt(s['extra'])}"
        # the run that did the work; resumes after it that found it all done say so
        resumed = (f" <span class=\"note\">(then {count(s['resumed'], 'resume')} with nothing new)</span>"
                   if s.get("resumed") else "")
        stage_rows.append(f"<tr><td>{esc(s['stage'])}</td><td>{esc(s['what'])}</td>"
                          f"<td class=\"num\">{rows_txt}</td><td>{esc(s['status'] or 'not run')}{resumed}</td>"
                          f"<td class=\"num\">{_fmt(s['seconds'])}</td></tr>")
    has_summaries = summarize_readers.has_summaries(store)
    place_rows = []
    for rank, p in enumerate(places, 1):
        links = " ".join(f"<a href=\"{model_page_name(m['reconstruction_id'])}\">model {int(m['reconstruction_id'])}"
                         f"</a> ({int(m['n_images'])})" for m in p.models) or esc(p.status)
        if place_pages and p.component_id in place_pages:
            links += f" · <a href=\"{esc(place_pages[p.component_id])}\">time-lapse</a>"
        loc = f"{p.lat_deg:.4f}, {p.lon_deg:.4f}" if p.lat_deg is not None else "–"
        if p.canonical:
            views = "".join(_thumb_html(c["image_id"], photos_json, extra=f" · {count(c['cluster_size'], 'photo')}")
                            for c in p.canonical[:6])
        else:
            views = "".join(_thumb_html(int(i), photos_json) for i in p.image_ids[:4])
        s = p.summary or {}
        tags = f"<div class=\"tags\">{esc(' '.join(s['tags'][:8]))}</div>" if s.get("tags") else ""
        if s.get("kind"):  # object or event (summarize's place kinds), its evidence on hover
            tags = (f" <span class=\"kind {esc(s['kind'])}\" title=\"{esc(kind_text(s['kind'], s.get('kind_evidence')))}\">"
                    f"{esc(s['kind'])}</span>{tags}")
        extra = (f"<td class=\"num\">{_fmt(s.get('n_days'))}</td><td class=\"num\">{_fmt(s.get('n_cameras'))}</td>"
                 if has_summaries else "")
        place_rows.append(f"<tr><td class=\"num\">{rank}</td><td>place {p.component_id}{tags}</td>"
                          f"<td class=\"num\">{p.n_images}</td><td class=\"num\">{p.n_registered}</td>{extra}"
                          f"<td>{links}</td><td>{loc}</td><td><div class=\"canon\">{views}</div></td></tr>")
    extra_head = "<th class=\"num\">days</th><th class=\"num\">cameras</th>" if has_summaries else ""
    views_head = "canonical views (cluster size)" if has_summaries else "photos (no summaries yet: " \
        "run <code>placemine summarize</code> for canonical views)"
    n_models, n_geo = len(models), len(geo_models)
    body = f"""
<section><h2>Map</h2>
<p class="note">{n_gps:,} of {count(len(photos['image_id']), 'photo')} {'has' if n_gps == 1 else 'have'} GPS;
{n_geo} of {count(n_models, 'model')} {'is' if n_geo == 1 else 'are'} geo-registered (squares; click one to open it). Scroll to zoom, drag to pan.</p>
<div id="map" class="plot"></div></section>
<section><h2>Places ({len(places)}), ranked</h2>
<table><thead><tr><th class="num">rank</th><th>place</th><th class="num">photos</th>
<th class="num">registered</th>{extra_head}<th>models (photos)</th><th>location (lat, lon)</th><th>{views_head}</th></tr></thead>
<tbody>{''.join(place_rows) or '<tr><td colspan="8">no places (run <code>placemine reconstruct</code>)</td></tr>'}</tbody></table>
</section>
{_unplaced_html(photos, places, photos_json)}
<section><h2>Stages</h2>
<table><thead><tr><th>stage</th><th>rows are</th><th class="num">rows</th><th>last run that did the work</th><th class="num">seconds</th></tr></thead>
<tbody>{''.join(stage_rows)}</tbody></table></section>
<section><h2>Models ({n_models})</h2>
<table><thead><tr><th>model</th><th>place</th><th class="num">photos</th><th class="num">points</th>
<th class="num">reprojection error (px)</th><th class="num">mean track length</th><th class="num">geo RMSE (m)</th></tr></thead>
<tbody>{''.join(f'<tr><td><a href="{model_page_name(m["reconstruction_id"])}">model {int(m["reconstruction_id"])}</a></td>'
                f'<td>{int(m["component_id"])}</td><td class="num">{int(m["n_images"])}</td>'
                f'<td class="num">{int(m["n_points3d"]):,}</td><td class="num">{_fmt(m["mean_reproj_error_px"])}</td>'
                f'<td class="num">{_fmt(m["mean_track_length"])}</td><td class="num">{_fmt(m.get("geo_rmse_m"))}</td></tr>'
                for m in models)}</tbody></table></section>
"""
    sub = (f"{esc(store.path)} · {count(len(photos['image_id']), 'photo')} · {count(len(places), 'place')} · "
           f"{count(n_models, 'model')}")
    payload = {"figures": {"map": figure_json(map_fig)}, "photos": {}}
    return _page("placemine: collection", sub, body, payload, geo=True)


def model_page(store: Store, view: D.ModelView, photos: dict, thumbs: dict, max_points: int = 60000,
               extras: dict | None = None) -> str:
    """The HTML of one model's page; ``extras``, its optional parts: ``popup_href`` (the pop-up
    page of one of its photos) and ``viewer`` (:func:`placemine.explore.viewer.viewer_payload`,
    the photo viewer's data)."""
    popup_href, viewer = (extras or {}).get("popup_href"), (extras or {}).get("viewer")
    rows = {int(i): k for k, i in enumerate(photos["image_id"].tolist())}
    reg = set(view.image_ids.tolist())
    shown = set(view.component_image_ids.tolist()) | reg
    for nb in view.neighbours.values():
        shown |= {a for a, _ in nb}
    photos_json = {}
    for i in sorted(shown):
        if i in rows:
            st = "registered in this model" if i in reg else view.unregistered_reason.get(i, "not in this model")
            photos_json[str(i)] = _photo_info(photos, rows[i], thumbs, st)
    enu = D.to_enu(view)
    if enu is not None:
        xyz, centres, rot = enu
        up, units = np.array([0.0, 0.0, 1.0]), "metres (east, north, up)"
        gps = np.array([view.gps_enu[int(i)] for i in view.image_ids if int(i) in view.gps_enu]).reshape(-1, 3)
    else:
        from placemine.explore.data import quat_to_matrix

        xyz, centres = view.xyz, view.centres
        rot = np.transpose(quat_to_matrix(view.cam_from_world[:, :4]), (0, 2, 1))
        up, units, gps = None, "model units (not geo-registered)", None
    labels = [photos["path"][rows[int(i)]] if int(i) in rows else str(i) for i in view.image_ids]
    fig3d = F.model_figure(xyz, view.rgb, centres, rot, view.camera, view.image_ids, labels, up=up,
                           max_points=max_points, gps=gps, units=units)
    h_err = F.histogram_figure(view.error_px, ("reprojection error per point", "mean reprojection error (px)"),
                               bins=np.linspace(0, max(float(np.percentile(view.error_px, 99.5)) if len(view.error_px)
                                                       else 1.0, 1e-3), 41))
    h_len = F.histogram_figure(view.track_length, ("track length per point", "photos observing the point"),
                               integer=True, log_y=True)
    info = view.info
    grid = []
    for i in view.component_image_ids.tolist():
        if i in reg:
            grid.append(_thumb_html(i, photos_json, "registered", "registered in this model"))
        else:
            why = view.unregistered_reason.get(i, "not registered")
            grid.append(_thumb_html(i, photos_json, "unregistered", why, extra=f" · {esc(why)}"))
    n_shown = min(len(view.xyz), max_points)
    geo_txt = (f"geo-registered from {info.get('geo_n_inliers')} of {info.get('geo_n_gps')} GPS photos, "
               f"RMSE {_fmt(info.get('geo_rmse_m'))} m, centre {info['ref_lat_deg']:.5f}, {info['ref_lon_deg']:.5f}"
               if enu is not None else "not geo-registered (fewer than 3 photos with agreeing GPS)")
    popup_link = (f' · <a href="{esc(popup_href)}">pop-up of one photo (ground, billboards, sky)</a>'
                  if popup_href else "")
    body = f"""
<p><a href="index.html">← collection</a>{popup_link}</p>
<section><h2>3D: {count(len(view.image_ids), 'camera')}, {count(len(view.xyz), 'point')}{f' ({n_shown:,} drawn)' if n_shown < len(view.xyz) else ''}</h2>
<p class="note">{esc(geo_txt)}. Drag to orbit, scroll to zoom; click a camera (red) to see its photo and
its neighbours in the match graph.</p>
<div id="viewer"><div id="model3d" class="plot"></div>
<aside id="camera-panel"><p class="note">Click a camera or a photo.</p></aside></div></section>
{viewer_section_html() if viewer else ""}
<section><h2>Quality</h2><div class="row"><div id="hist_err" class="plot"></div><div id="hist_len" class="plot"></div></div>
<table><tr><th>mean reprojection error (px)</th><td class="num">{_fmt(info.get('mean_reproj_error_px'))}</td>
<th>mean track length</th><td class="num">{_fmt(info.get('mean_track_length'))}</td>
<th>observations</th><td class="num">{_fmt(info.get('n_observations'))}</td>
<th>mapper</th><td>{esc(info.get('mapper'))}</td></tr></table></section>
<section id="photos"><h2>Photos of place {int(info['component_id'])}: {len(reg)} registered in this model,
{len(view.component_image_ids) - len(reg & set(view.component_image_ids.tolist()))} not</h2>
<p class="legend"><span class="reg">■ registered</span><span class="unreg">▢ not registered here (reason in the caption)</span></p>
<div class="grid">{''.join(grid)}</div></section>
"""
    payload = {"figures": {"model3d": figure_json(fig3d), "hist_err": figure_json(h_err),
                           "hist_len": figure_json(h_len)},
               "photos": photos_json,
               "neighbours": {str(k): v for k, v in view.neighbours.items()},
               "initial_camera": int(view.image_ids[0]) if len(view.image_ids) else None}
    if viewer:
        payload["viewer"] = viewer
    sub = (f"model {view.reconstruction_id} of place {int(info['component_id'])} · {esc(store.path)}")
    return _page(f"placemine: model {view.reconstruction_id}", sub, body, payload, geo=False,
                 after=("viewer.js",) if viewer else ())


def _model_popup(out: Path, view: D.ModelView, photos: dict, model_href: str, state: dict) -> str | None:
    """The pop-up page of the model's first registered photo (its file must be readable);
    None when there is none. ``state`` caches the classifier and counts failures."""
    from placemine.popup import PopupOutput, popup_photo
    from sfm.popup import load_model

    if not len(view.image_ids):
        return None
    iid = int(view.image_ids[0])
    rows = np.flatnonzero(photos["image_id"] == iid)
    if not len(rows):
        return None
    r = int(rows[0])
    src = Path(str(photos["root"][r])) / str(photos["path"][r])
    if not src.is_file():
        return None
    try:
        if "model" not in state:
            state["model"] = load_model()
        # The model's own focal length for this photo, at the photo's full size.
        k = int(np.flatnonzero(view.image_ids == iid)[0])
        focal = float(view.camera["focal_px"][k]) * float(photos["width"][r]) / max(float(view.camera["width"][k]), 1.0)
        page = popup_page_name(iid)
        popup_photo(src, out / "popup", state["model"], focal_px=focal,
                    output=PopupOutput(name=page[:-5], page_dir=out, back_href=model_href))
    except Exception as e:  # noqa: BLE001 - a photo that cannot be popped up must not stop the explorer
        state.setdefault("errors", []).append(f"{iid}: {type(e).__name__}: {e}")
        return None
    return page


def build_explorer(store: Store, out_dir: str | os.PathLike, max_points: int = 60000,
                   workers: int | None = None, progress: bool = False, popups: bool = True) -> dict:
    """Write the explorer: ``index.html``, a page per model, assets and thumbnails.

    Parameters
    ----------
    store : Store (read-only is enough)
    out_dir : folder to write into (created; files of an earlier run are overwritten, thumbnails
        of unchanged photos reused)
    max_points : 3D points drawn per model at most (a seeded random subset beyond)
    popups : a pop-up page (``popup_<image_id>.html``: labels and the folded model) for the
        first registered photo of each model, linked from the model's page

    Returns
    -------
    dict ``out``, ``pages`` (files written), ``models``, ``places``, ``photos``, ``thumbnails``,
    ``missing_photos`` (originals that could not be read), ``popups`` (pop-up pages written),
    ``timelapse_pages`` (a page per place with time-lapses: ``place_<id>.html``),
    ``timelapse_frames_missing`` (stored frame files not found),
    ``popup_errors``, ``seconds``.
    """
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_assets(out)
    photos = D.read_photos(store)
    models = D.read_models(store)
    places = D.read_places(store, photos, models)
    thumbs = make_thumbnails(photos, out / "thumbs", workers=workers)
    pages = []
    tl = write_place_pages(store, out)
    pages += [str(out / f) for f in tl["pages"].values()]
    (out / "index.html").write_text(collection_page(store, photos, models, places, thumbs, tl["pages"]),
                                    encoding="utf-8")
    pages.append(str(out / "index.html"))
    it = models
    state: dict = {}
    annotations = model_viewer_annotations(store)
    if progress:
        from tqdm import tqdm

        it = tqdm(models, desc="explore", unit="model")
    for m in it:
        view = D.read_model_view(store, m["reconstruction_id"])
        p = out / model_page_name(m["reconstruction_id"])
        href = _model_popup(out, view, photos, p.name, state) if popups else None
        if href:
            pages.append(str(out / href))
        viewer = model_viewer(store, view, photos, annotations, out) if len(view.image_ids) else None
        p.write_text(model_page(store, view, photos, thumbs, max_points, extras={"popup_href": href, "viewer": viewer}),
                     encoding="utf-8")
        pages.append(str(p))
    missing = sum(1 for v in thumbs.values() if v is None)
    return {"out": str(out / "index.html"), "pages": len(pages), "models": len(models), "places": len(places),
            "photos": len(photos["image_id"]), "thumbnails": len(thumbs) - missing, "missing_photos": missing,
            "popups": sum(1 for q in pages if Path(q).name.startswith("popup_")),
            "timelapse_pages": len(tl["pages"]), "timelapse_frames_missing": tl["missing"],
            "popup_errors": state.get("errors", []), "seconds": round(time.perf_counter() - t0, 3)}
