"""Figures of a collection straight from its store: what the pages and the notebooks show.

Each function reads through :mod:`placemine.explore.data` (or the packages' readers) and draws
with :mod:`placemine.explore.figures`; ``fig.show()`` in a notebook, or the explorer embeds them.
"""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

from index.store import Store
from placemine.explore import data as D
from placemine.explore import figures as F
from placemine.explore.thumbs import thumbnail_data_uri
from placemine.wording import count

LAYOUT_SEED = 0  # the match graph's spring layout: the same picture on every run


def collection_map_layers(store: Store, photos: dict | None = None, models: list[dict] | None = None,
                          link_models: bool = True) -> list[dict]:
    """Map layers: photo GPS by source, geo-registered camera centres, models (size by photos).

    With ``link_models`` a model marker's ``customdata`` is its explorer page (a click opens it).
    """
    from placemine.explore.html import model_page_name

    photos = D.read_photos(store) if photos is None else photos
    models = D.read_models(store) if models is None else models
    rows = {int(i): k for k, i in enumerate(photos["image_id"].tolist())}
    layers = []
    has = np.isfinite(photos["lat_deg"]) & np.isfinite(photos["lon_deg"])
    for src in sorted(set(photos["gps_source"][has].tolist())):
        sel = has & (photos["gps_source"] == src)
        layers.append({"name": f"photo GPS ({src or 'exif'})", "lat_deg": photos["lat_deg"][sel],
                       "lon_deg": photos["lon_deg"][sel], "text": photos["path"][sel].tolist(), "size": 5,
                       "colour": F.SOURCE_COLOURS.get(src or "exif", "#1f77b4"),
                       "customdata": photos["image_id"][sel]})
    pose = D.read_pose_positions(store)
    if len(pose["image_id"]):
        paths = [photos["path"][rows[int(i)]] if int(i) in rows else str(i) for i in pose["image_id"]]
        layers.append({"name": "geo-registered camera", "lat_deg": pose["lat_deg"], "lon_deg": pose["lon_deg"],
                       "text": paths, "size": 4, "colour": F.SOURCE_COLOURS["pose"], "symbol": "x",
                       "customdata": pose["image_id"]})
    gc = D.read_geo_clusters(store, "landmark")
    if len(gc["cluster_id"]):
        layers.append({"name": "landmark GPS cluster", "lat_deg": gc["lat_deg"], "lon_deg": gc["lon_deg"],
                       "text": [f"GPS cluster {c}: {count(n, 'photo')} {' '.join(t[:5])}"
                                for c, n, t in zip(gc["cluster_id"], gc["n_photos"], gc["tags"], strict=True)],
                       "size": np.clip(6 + 2 * np.sqrt(gc["n_photos"]), 6, 28), "colour": "#8c564b",
                       "symbol": "circle-open", "opacity": 0.9})
    geo = [m for m in models if m["enu_from_model"] is not None and m.get("ref_lat_deg") is not None]
    if geo:
        layers.append({"name": "model (click to open)" if link_models else "model",
                       "lat_deg": [m["ref_lat_deg"] for m in geo], "lon_deg": [m["ref_lon_deg"] for m in geo],
                       "text": [f"model {m['reconstruction_id']}: {count(m['n_images'], 'photo')}, "
                                f"{count(m['n_points3d'], 'point')}"
                                for m in geo],
                       "size": [float(np.clip(8 + 2 * np.sqrt(m["n_images"]), 8, 30)) for m in geo],
                       "colour": "#2ca02c", "symbol": "square", "opacity": 0.6,
                       "customdata": [model_page_name(m["reconstruction_id"]) if link_models
                                      else int(m["reconstruction_id"]) for m in geo]})
    return layers


def collection_map(store: Store, **kw):
    """World map of every photo with GPS, every geo-registered camera and model."""
    return F.world_map_figure(collection_map_layers(store, link_models=False), **kw)


def match_graph(store: Store, **kw):
    """The verified match graph (spring layout seeded by :data:`LAYOUT_SEED`), nodes coloured by
    image-graph component."""
    import networkx as nx

    from sfm.readers import read_verified_pairs

    m = read_verified_pairs(store)
    comp = D.read_photos(store)
    g = nx.Graph()
    g.add_nodes_from(comp["image_id"].tolist())
    edges = np.column_stack([m["image_id_a"], m["image_id_b"]]).astype(np.int64).reshape(-1, 2)
    g.add_weighted_edges_from([(int(a), int(b), float(w)) for (a, b), w in zip(edges, m["n_inliers"], strict=True)])
    pos = nx.spring_layout(g, seed=LAYOUT_SEED, weight=None)
    component = dict(zip(comp["image_id"].tolist(), comp["component_id"].tolist(), strict=True))
    names = dict(zip(comp["image_id"].tolist(), comp["path"].tolist(), strict=True))
    return F.match_graph_figure({int(k): np.asarray(v) for k, v in pos.items()}, edges, component,
                                np.asarray(m["n_inliers"]), names=names, **kw)


def track_lengths(store: Store, **kw):
    """Histogram of track lengths (photos per track) over all tracks (Photo Tourism's figure)."""
    from sfm.readers import read_track_lengths

    return F.histogram_figure(read_track_lengths(store), ("track length", "photos observing the track"),
                              integer=True, log_y=True, **kw)


def model_3d(store: Store, reconstruction_id: int, max_points: int = 60000, **kw):
    """A model's points and camera frusta (in ENU metres when geo-registered)."""
    view = D.read_model_view(store, reconstruction_id)
    photos = D.read_photos(store)
    rows = {int(i): k for k, i in enumerate(photos["image_id"].tolist())}
    labels = [photos["path"][rows[int(i)]] for i in view.image_ids]
    enu = D.to_enu(view)
    if enu is not None:
        xyz, centres, rot = enu
        gps = np.array([view.gps_enu[int(i)] for i in view.image_ids if int(i) in view.gps_enu]).reshape(-1, 3)
        return F.model_figure(xyz, view.rgb, centres, rot, view.camera, view.image_ids, labels,
                              up=np.array([0.0, 0.0, 1.0]), max_points=max_points, gps=gps,
                              units="metres (east, north, up)", **kw)
    rot = np.transpose(D.quat_to_matrix(view.cam_from_world[:, :4]), (0, 2, 1))
    return F.model_figure(view.xyz, view.rgb, view.centres, rot, view.camera, view.image_ids, labels,
                          max_points=max_points, units="model units (not geo-registered)", **kw)


def reprojection_errors(store: Store, reconstruction_id: int | None = None, **kw):
    """Histogram of per-point mean reprojection errors (one model, or all)."""
    from sfm.readers import read_points3d

    e = read_points3d(store, int(reconstruction_id) if reconstruction_id else None)["error_px"]
    hi = max(float(np.percentile(e, 99.5)) if len(e) else 1.0, 1e-3)
    return F.histogram_figure(e, ("reprojection error per point", "mean reprojection error (px)"),
                              bins=np.linspace(0, hi, 41), **kw)


def georegistration_residuals(store: Store) -> dict[int, np.ndarray]:
    """Per geo-registered model: horizontal distance (m) of each GPS photo's registered camera
    centre from its GPS. Returns ``{reconstruction_id: (n,) float64}``."""
    from geoloc.geo import haversine_km
    from index.images import read_images
    from sfm.readers import read_pose_geopositions

    p = read_pose_geopositions(store)
    g = read_images(store, np.unique(p["image_id"]).tolist(), ("lat_deg", "lon_deg"))
    row = np.searchsorted(g["image_id"], p["image_id"])
    ok = row < len(g["image_id"])
    ok[ok] = g["image_id"][row[ok]] == p["image_id"][ok]
    ok[ok] = np.isfinite(g["lat_deg"][row[ok]])
    d = haversine_km(p["lat_deg"][ok], p["lon_deg"][ok], g["lat_deg"][row[ok]], g["lon_deg"][row[ok]]) * 1000.0
    rid = p["reconstruction_id"][ok]
    return {int(k): np.asarray(d[rid == k]) for k in np.unique(rid)}


def georegistration_figure(store: Store, height_px: int = 360):
    """Box plot per model of :func:`georegistration_residuals` (metres)."""
    import plotly.graph_objects as go

    res = georegistration_residuals(store)
    fig = go.Figure([go.Box(y=v, name=f"model {k}", boxpoints="all", jitter=0.4) for k, v in res.items()])
    fig.update_layout(height=height_px, showlegend=False, margin={"l": 50, "r": 10, "t": 30, "b": 40},
                      yaxis={"title": {"text": "camera centre to GPS (m)"}},
                      title={"text": "geo-registration residuals"})
    return fig


def geolocation_holdout(store: Store, holdout_fraction: float, seed: int) -> dict:
    """im2gps on held-out geotagged photos: predictions, truth, errors of kNN and 1-NN, chance.

    ``holdout_fraction`` of the described photos with GPS (a draw seeded by ``seed``) are the
    queries, the rest the database (``placemine geoloc-eval``'s ``EvalConfig`` names the same
    two settings; the notebook holds out more than its 0.1 of a small collection).

    Returns
    -------
    dict ``image_id`` (Q,), ``truth`` (Q, 2) lat, lon, ``knn`` (Q, 2), ``nn1`` (Q, 2),
    ``errors_km`` {'kNN mean-shift', '1-NN'} (Q,), ``chance`` (thresholds_km, fraction)
    """
    from geoloc.geo import haversine_km
    from geoloc.knn import DescriptorIndex
    from geoloc.locate import THRESHOLDS_KM, chance_errors_within
    from geoloc.search import GeolocConfig, locate_many
    from geoloc.stages import read_geo_database

    cfg = GeolocConfig()
    full = read_geo_database(store, cfg.index.kinds)
    if len(full) < 3:
        raise ValueError(f"only {len(full)} described photos with GPS: nothing to hold out")
    rng = np.random.default_rng(seed)
    q = np.zeros(len(full), bool)
    q[rng.choice(len(full), size=max(1, min(len(full) - 2, round(holdout_fraction * len(full)))), replace=False)] = True
    db, qs = full.subset(~q), full.subset(q)
    ests = locate_many(DescriptorIndex(cfg.index).fit(db.descriptors), db, qs.descriptors, cfg)
    knn = np.array([[e["lat_deg"], e["lon_deg"]] for e in ests]).reshape(-1, 2)
    nn1 = np.array([[e["nn1_lat_deg"], e["nn1_lon_deg"]] for e in ests]).reshape(-1, 2)
    truth = np.column_stack([qs.lat_deg, qs.lon_deg])
    errors = {"kNN mean-shift": haversine_km(truth[:, 0], truth[:, 1], knn[:, 0], knn[:, 1]),
              "1-NN": haversine_km(truth[:, 0], truth[:, 1], nn1[:, 0], nn1[:, 1])}
    pct, _ = chance_errors_within(qs.lat_deg, qs.lon_deg, db.lat_deg, db.lon_deg)
    th = np.array(THRESHOLDS_KM, np.float64)
    chance = (th, np.array([pct[str(t)] / 100.0 for t in THRESHOLDS_KM]))
    return {"image_id": qs.image_ids, "truth": truth, "knn": knn, "nn1": nn1, "errors_km": errors,
            "chance": chance}


def geolocation_map(result: dict, **kw):
    """Held-out photos' truth and kNN predictions on the world map, joined by lines."""
    import plotly.graph_objects as go

    t, p = result["truth"], result["knn"]
    fig = F.world_map_figure([
        {"name": "truth (GPS)", "lat_deg": t[:, 0], "lon_deg": t[:, 1], "colour": F.SOURCE_COLOURS["exif"],
         "size": 7},
        {"name": "kNN estimate", "lat_deg": p[:, 0], "lon_deg": p[:, 1], "colour": F.SOURCE_COLOURS["knn"],
         "size": 7, "symbol": "diamond"}], **kw)
    lat = np.column_stack([t[:, 0], p[:, 0], np.full(len(t), np.nan)]).ravel()
    lon = np.column_stack([t[:, 1], p[:, 1], np.full(len(t), np.nan)]).ravel()
    fig.add_trace(go.Scattergeo(lat=lat, lon=lon, mode="lines", line={"width": 1, "color": "#888"},
                                name="error", hoverinfo="skip"))
    return fig


def geolocation_cdf(result: dict, **kw):
    """Error CDFs of kNN and 1-NN against chance (a random database photo's position)."""
    return F.cdf_figure(result["errors_km"], reference={"chance": result["chance"]}, **kw)


def canonical_views_html(store: Store, *, max_views: int, max_places: int = 20, thumb_px: int = 160) -> str:
    """Each place's canonical views as an image grid (rank order, cluster sizes), as HTML with
    embedded thumbnails; every file-derived string escaped. Empty string without summaries.

    ``max_views`` of each place's canonical views are shown (the summarize stage keeps up to
    ``CanonicalConfig.max_views`` of them), for ``max_places`` places.
    """
    photos = D.read_photos(store)
    rows = {int(i): k for k, i in enumerate(photos["image_id"].tolist())}
    places = D.read_places(store, photos)
    out = []
    for rank, p in enumerate(places[:max_places], 1):
        if not p.canonical:
            continue
        cells = []
        for c in p.canonical[:max_views]:
            k = rows.get(c["image_id"])
            if k is None:
                continue
            uri = thumbnail_data_uri(Path(str(photos["root"][k])) / str(photos["path"][k]), thumb_px)
            img = f'<img src="{uri}" style="height:{thumb_px * 3 // 4}px">' if uri else "<div>photo not found</div>"
            cells.append(f'<figure style="margin:0;display:inline-block;width:{thumb_px}px;vertical-align:top">{img}'
                         f'<figcaption style="font-size:11px">#{c["rank"]}: {count(c["cluster_size"], "photo")}<br>'
                         f'{html.escape(str(photos["path"][k]))}</figcaption></figure>')
        tags = " ".join((p.summary or {}).get("tags", [])[:6])
        out.append(f'<div style="margin:8px 0"><b>{rank}. place {p.component_id}</b> · {count(p.n_images, "photo")}'
                   f'{" · " + html.escape(tags) if tags else ""}<div style="display:flex;gap:6px;flex-wrap:wrap">'
                   + "".join(cells) + "</div></div>")
    return "".join(out)


def use_offline_renderer() -> None:
    """Make ``fig.show()`` in a notebook draw offline: plotly.js and the Natural Earth basemap
    the explorer ships are embedded once (in this call's output), no figure loads anything
    from the network (plotly's own notebook renderer links MathJax from a CDN and plotly.js
    fetches the map's topojson from one), and plotly's JSON is emitted beside the HTML."""
    import plotly.io as pio
    from plotly.io._base_renderers import NotebookRenderer

    class OfflineNotebookRenderer(NotebookRenderer):
        def activate(self):
            from IPython.display import display_html
            from plotly.offline import get_plotlyjs

            from placemine.explore.html import geo_assets_js

            display_html("<script>window.PlotlyConfig = {MathJaxConfig: 'local'};</script>"
                         f"<script>{get_plotlyjs()}</script><script>{geo_assets_js()}</script>", raw=True)

        def to_mimebundle(self, fig_dict):
            return {"text/html": pio.to_html(fig_dict, config=self.config, include_plotlyjs=False,
                                              include_mathjax=False, full_html=False, default_width="100%",
                                              default_height=525, validate=False)}

    pio.renderers["placemine_offline"] = OfflineNotebookRenderer()
    pio.renderers.default = "plotly_mimetype+placemine_offline"


def timelapse_html(timelapse: dict, width_px: int = 480) -> str:
    """One stored time-lapse (a :func:`summarize.readers.read_timelapses` entry) as HTML: its
    video (the animated WebP, embedded, so it plays offline) beside its first and last frames,
    with its span. Every file-derived string escaped."""
    import base64

    def uri(path: str, mime: str) -> str | None:
        p = Path(path)
        return f"data:{mime};base64," + base64.b64encode(p.read_bytes()).decode() if p.is_file() else None

    t = timelapse
    parts = []
    for label, src, mime in (("time-lapse", t["video"], "image/webp"),
                             ("first frame", t["frames"][0]["file"] if t["frames"] else "", "image/png"),
                             ("last frame", t["frames"][-1]["file"] if t["frames"] else "", "image/png")):
        u = uri(src, mime) if src else None
        img = f'<img src="{u}" style="width:{width_px}px">' if u else "<div>file not found</div>"
        parts.append(f'<figure style="margin:0;display:inline-block;vertical-align:top">{img}'
                     f'<figcaption style="font-size:11px">{label}</figcaption></figure>')
    head = (f"<b>place {int(t['place'])}, view {int(t['view_cluster'])}</b> · {count(int(t['n_frames']), 'frame')}, "
            f"{t['taken_from']:%Y-%m-%d} to {t['taken_to']:%Y-%m-%d} · reference {html.escape(str(t['reference']))}")
    return f'<div style="margin:8px 0">{head}<div style="display:flex;gap:6px;flex-wrap:wrap">{"".join(parts)}</div></div>'


def timelapse_axis(timelapse: dict, **kw):
    """The time axis of a stored time-lapse: a marker per frame at its date, its residual as
    height (:func:`placemine.explore.figures.timelapse_axis_figure`)."""
    t = timelapse
    return F.timelapse_axis_figure([f["taken"] for f in t["frames"]], [f["photo"] for f in t["frames"]],
                                   [f["residual_px"] for f in t["frames"]], **kw)
