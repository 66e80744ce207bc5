"""plotly figures of a collection, pure over arrays (the pages and the notebooks draw these).

plotly is what hloc uses for its 3D views; its figures are JSON that plotly.js renders offline
from one local script, and the same figure objects show in a notebook.
"""

from __future__ import annotations

import html

import numpy as np
import plotly.graph_objects as go

from placemine.wording import count

CAMERA_COLOUR = "#d62728"
GPS_COLOUR = "#1f77b4"
SOURCE_COLOURS = {"exif": "#1f77b4", "csv": "#9467bd", "pose": "#d62728", "knn": "#ff7f0e"}


def esc(s) -> str:
    """HTML-escape a file-derived string for plotly text (plotly renders a subset of HTML)."""
    return html.escape(str(s), quote=True)


def frustum_lines(centres: np.ndarray, world_from_cam: np.ndarray, camera: dict, size: float) -> np.ndarray:
    """Line segments of camera frusta (apex to the four image corners, and the image rectangle).

    Parameters
    ----------
    centres : (R, 3) float, camera centres
    world_from_cam : (R, 3, 3) float, rotations camera -> world
    camera : dict of (R,) float pinhole intrinsics ``width``, ``height``, ``focal_px``, ``cx_px``,
        ``cy_px`` (COLMAP convention)
    size : float, depth of the drawn image plane in world units

    Returns
    -------
    (R * 12, 3) float64 with NaN rows separating polylines (plotly breaks lines at NaN/None).
    """
    centres = np.asarray(centres, np.float64).reshape(-1, 3)
    rot = np.asarray(world_from_cam, np.float64).reshape(-1, 3, 3)
    w, h, f, cx, cy = (np.asarray(camera[k], np.float64).reshape(-1)
                       for k in ("width", "height", "focal_px", "cx_px", "cy_px"))
    # Image corners as rays at unit depth: ((u - cx) / f, (v - cy) / f, 1).
    us = np.stack([np.zeros_like(w), w, w, np.zeros_like(w)], 1)
    vs = np.stack([np.zeros_like(h), np.zeros_like(h), h, h], 1)
    rays = np.stack([(us - cx[:, None]) / f[:, None], (vs - cy[:, None]) / f[:, None], np.ones_like(us)], -1)
    corners = centres[:, None, :] + size * np.einsum("rij,rkj->rki", rot, rays)   # (R, 4, 3)
    c = centres[:, None, :]
    nan = np.full((len(centres), 1, 3), np.nan)
    # One polyline per camera: apex-c0-c1-apex-c2-c3-apex, c0-c3 closing the rectangle (c1-c2 too).
    seq = np.concatenate([c, corners[:, [0]], corners[:, [1]], c, corners[:, [2]], corners[:, [3]], c,
                          corners[:, [0]], corners[:, [3]], corners[:, [2]], corners[:, [1]], nan], 1)
    return seq.reshape(-1, 3)


def scene_extent(xyz: np.ndarray, centres: np.ndarray) -> float:
    """Robust size of a scene: diagonal of the 5-95 percentile box of points (or cameras)."""
    pts = xyz if len(xyz) >= 10 else np.concatenate([xyz.reshape(-1, 3), centres.reshape(-1, 3)])
    if len(pts) < 2:
        return 1.0
    lo, hi = np.percentile(pts, 5, axis=0), np.percentile(pts, 95, axis=0)
    d = float(np.linalg.norm(hi - lo))
    return d if d > 0 else 1.0


# The seed of the points a model page draws when it has more than it may: one subset per model.
SUBSAMPLE_SEED = 0


def subsample(n: int, max_n: int) -> np.ndarray:
    """Sorted indices of at most ``max_n`` of ``n`` items (all when n <= max_n; a seeded
    random subset beyond)."""
    if n <= max_n:
        return np.arange(n)
    return np.sort(np.random.default_rng(SUBSAMPLE_SEED).choice(n, size=max_n, replace=False))


def model_figure(xyz: np.ndarray, rgb: np.ndarray, centres: np.ndarray, world_from_cam: np.ndarray,  # noqa: PLR0913 - a figure's data arrays and presentation keywords
                 camera: dict, image_ids: np.ndarray, labels: list[str] | None = None,
                 up: np.ndarray | None = None, max_points: int = 60000, gps: np.ndarray | None = None,
                 units: str = "model units", height_px: int = 640) -> go.Figure:
    """3D points and camera frusta of one model (orbit and zoom in plotly's scene).

    Parameters
    ----------
    xyz : (P, 3) float points; rgb : (P, 3) uint8 colours
    centres : (R, 3) float camera centres; world_from_cam : (R, 3, 3) float rotations
    camera : dict of (R,) arrays ``width``, ``height``, ``focal_px``, ``cx_px``, ``cy_px``
    image_ids : (R,) int, the ``customdata`` of the camera markers (what a click reports)
    labels : R strings for the hover text (escaped here)
    up : (3,) the scene's up direction (default: opposite the cameras' mean image-down axis)
    max_points : points drawn at most (a seeded random subset beyond)
    gps : (G, 3) float, optional GPS positions in the same frame (drawn as small markers)

    Returns
    -------
    plotly.graph_objects.Figure with traces ``points``, ``frusta``, ``cameras`` (and ``GPS``).
    """
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    centres = np.asarray(centres, np.float64).reshape(-1, 3)
    rot = np.asarray(world_from_cam, np.float64).reshape(-1, 3, 3)
    keep = subsample(len(xyz), max_points)
    size = 0.04 * scene_extent(xyz, centres)
    lines = frustum_lines(centres, rot, camera, size)
    rgb = np.asarray(rgb, np.uint8).reshape(-1, 3)[keep]
    colours = [f"#{r:02x}{g:02x}{b:02x}" for r, g, b in rgb.tolist()]
    labels = [esc(s) for s in (labels or [str(int(i)) for i in image_ids])]
    # The points trace is a plain dict added without plotly's per-element validation (it would
    # check every colour string: most of the explorer's time on a real collection).
    points = {"type": "scatter3d", "x": xyz[keep, 0], "y": xyz[keep, 1], "z": xyz[keep, 2], "mode": "markers",
              "name": "points", "marker": {"size": 1.6, "color": colours}, "hoverinfo": "skip"}
    traces = [
        go.Scatter3d(x=lines[:, 0], y=lines[:, 1], z=lines[:, 2], mode="lines", name="frusta",
                     line={"color": CAMERA_COLOUR, "width": 2}, hoverinfo="skip", connectgaps=False),
        go.Scatter3d(x=centres[:, 0], y=centres[:, 1], z=centres[:, 2], mode="markers", name="cameras",
                     marker={"size": 4, "color": CAMERA_COLOUR}, customdata=[int(i) for i in image_ids],  # a list: gd.data keeps it readable in JS
                     hovertext=labels, hoverinfo="text"),
    ]
    if gps is not None and len(gps):
        g = np.asarray(gps, np.float64).reshape(-1, 3)
        traces.append(go.Scatter3d(x=g[:, 0], y=g[:, 1], z=g[:, 2], mode="markers", name="GPS",
                                   marker={"size": 3, "color": GPS_COLOUR, "symbol": "diamond"},
                                   hoverinfo="skip"))
    if up is None:
        up = -rot[:, :, 1].mean(0) if len(rot) else np.array([0.0, 0.0, 1.0])
    up = np.asarray(up, np.float64)
    up = up / (np.linalg.norm(up) or 1.0)
    fig = go.Figure([points], _validate=False)
    fig.add_traces(traces)
    lo, hi = view_box(xyz, centres)
    span = np.maximum(hi - lo, 1e-9)
    ratio = span / span.max()
    axes = [{"title": {"text": t}, "showbackground": False, "range": [float(a), float(b)]}
            for t, a, b in zip((units, "", ""), lo, hi, strict=True)]
    fig.update_layout(
        height=height_px, margin={"l": 0, "r": 0, "t": 30, "b": 0}, uirevision="model",
        legend={"x": 0, "y": 1, "bgcolor": "rgba(255,255,255,0.7)"},
        scene={"aspectmode": "manual", "aspectratio": {"x": float(ratio[0]), "y": float(ratio[1]),
                                                        "z": float(ratio[2])},
               "xaxis": axes[0], "yaxis": axes[1], "zaxis": axes[2], "dragmode": "orbit",
               "camera": {"up": {"x": float(up[0]), "y": float(up[1]), "z": float(up[2])}}})
    return fig


def view_box(xyz: np.ndarray, centres: np.ndarray, q: float = 2.0, pad: float = 0.08
             ) -> tuple[np.ndarray, np.ndarray]:
    """Axis ranges that show every camera and the bulk of the points.

    A few stray triangulations hundreds of metres out would otherwise shrink the model to a dot
    (plotly's ``aspectmode='data'`` fits every point); points beyond the box are clipped.

    Returns
    -------
    lo, hi : (3,) float64, the ``q``-th and ``100 - q``-th percentiles of the points joined with
    the cameras' extent, padded by ``pad`` of the span.
    """
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    centres = np.asarray(centres, np.float64).reshape(-1, 3)
    parts = [centres] if len(centres) else []
    if len(xyz):
        parts.append(np.percentile(xyz, [q, 100 - q], axis=0))
    if not parts:
        return -np.ones(3), np.ones(3)
    allp = np.concatenate(parts)
    lo, hi = allp.min(0), allp.max(0)
    span = np.maximum(hi - lo, 1e-6 * max(float(np.abs(allp).max()), 1.0))
    return lo - pad * span, hi + pad * span


def histogram_figure(values: np.ndarray, labels: tuple[str, str], bins: int | np.ndarray = 40,
                     integer: bool = False, log_y: bool = False, height_px: int = 300) -> go.Figure:
    """A histogram computed here (the page holds counts, not every value), drawn as a filled
    step line: a ``scatter`` trace, which every plotly.js bundle has (bars are not in gl3d's).

    Parameters
    ----------
    values : (N,) float or int
    labels : (title, x-axis label)
    bins : number of bins or (B + 1,) edges (ignored when ``integer``)
    integer : one bin per integer value (track lengths)

    Returns
    -------
    Figure whose trace ``meta`` holds ``edges`` (B + 1,) and ``counts`` (B,).
    """
    title, xlabel = labels
    v = np.asarray(values, np.float64)
    v = v[np.isfinite(v)]
    if integer:
        lo, hi = (int(v.min()), int(v.max())) if len(v) else (0, 1)
        edges = np.arange(lo, hi + 2) - 0.5
    else:
        edges = np.histogram_bin_edges(v, bins=bins) if len(v) else np.linspace(0, 1, 2)
    counts, edges = np.histogram(v, bins=edges)
    y = np.append(counts, counts[-1] if len(counts) else 0).astype(np.float64)
    if log_y:
        y = np.where(y > 0, y, np.nan)   # empty bins have no height on a log axis
    fig = go.Figure(go.Scatter(x=edges, y=y, mode="lines", line={"shape": "hv", "color": "#4c72b0", "width": 1},
                               fill="tozeroy", fillcolor="rgba(76,114,176,0.6)", name=esc(title),
                               meta={"edges": edges.tolist(), "counts": counts.tolist()},
                               hovertemplate="%{x}: %{y}<extra></extra>"))
    med = float(np.median(v)) if len(v) else float("nan")
    fig.update_layout(title={"text": f"{esc(title)} (n = {len(v):,}, median {med:.3g})", "font": {"size": 14}},
                      height=height_px, margin={"l": 50, "r": 10, "t": 40, "b": 40}, showlegend=False,
                      xaxis={"title": {"text": esc(xlabel)}},
                      yaxis={"title": {"text": "count"}, "type": "log" if log_y else "linear", "rangemode": "tozero"})
    return fig


def lon_arc(lon_deg: np.ndarray) -> tuple[float, float]:
    """The shortest arc of longitudes holding every point: ``(west_deg, width_deg)``.

    Points at 170 E and 170 W lie 20 degrees apart across the antimeridian, not 340: the arc is
    the circle less its largest gap between sorted longitudes.
    """
    lon = np.sort(np.mod(np.asarray(lon_deg, np.float64) + 180.0, 360.0) - 180.0)
    if len(lon) == 0:
        return -180.0, 360.0
    gaps = np.diff(np.concatenate([lon, lon[:1] + 360.0]))
    k = int(np.argmax(gaps))
    west = float(lon[(k + 1) % len(lon)])
    return west, float(360.0 - gaps[k])


def map_view(lat_deg: np.ndarray, lon_deg: np.ndarray, min_span_deg: float = 30.0,
             aspect: float = 2.2) -> dict:
    """What the map shows: a box holding every point, padded, at least ``min_span_deg`` wide.

    The box's longitudes are the shortest arc holding the points (:func:`lon_arc`), so places
    at 170 E and 170 W are 20 degrees apart, and places at (40, 50) and (-31, -120) are both on
    screen; plotly.js fits the projection to the axis ranges.

    Parameters
    ----------
    lat_deg, lon_deg : (N,) float, NaN where unknown
    min_span_deg : the narrowest map, in degrees of longitude
    aspect : the figure's width over its height (the box is widened to it)

    Returns
    -------
    dict
        plotly ``layout.geo`` settings: ``projection`` (natural earth, rotated to the box's
        middle longitude so a collection across the antimeridian is one piece), ``lonaxis``
        and ``lataxis`` ranges (degrees; longitudes may run past 180 to stay increasing).
    """
    lat = np.asarray(lat_deg, np.float64)
    lon = np.asarray(lon_deg, np.float64)
    ok = np.isfinite(lat) & np.isfinite(lon)
    if not ok.any():
        return {"projection": {"type": "natural earth", "rotation": {"lon": 0.0}},
                "lonaxis": {"range": [-180.0, 180.0]}, "lataxis": {"range": [-90.0, 90.0]}}
    lat, lon = lat[ok], lon[ok]
    west, width = lon_arc(lon)
    lat0, lat1 = float(lat.min()), float(lat.max())
    # a margin around the points, then at least the minimum span (twice as wide as tall)
    pad = 0.1 * max(width, lat1 - lat0)
    west, width = west - pad, width + 2 * pad
    lat0, lat1 = lat0 - pad, lat1 + pad
    if width < min_span_deg:
        west, width = west - (min_span_deg - width) / 2, min_span_deg
    if lat1 - lat0 < min_span_deg / 2:
        mid = (lat0 + lat1) / 2
        lat0, lat1 = mid - min_span_deg / 4, mid + min_span_deg / 4
    # the box in the figure's proportions (degrees of longitude per degree of latitude), so
    # the projection fills the figure instead of leaving blank bands beside or above it
    if width < aspect * (lat1 - lat0):
        west, width = west - (aspect * (lat1 - lat0) - width) / 2, aspect * (lat1 - lat0)
    else:
        grow = (width / aspect - (lat1 - lat0)) / 2
        lat0, lat1 = lat0 - grow, lat1 + grow
    if lat0 < -90.0:
        lat0, lat1 = -90.0, min(90.0, lat1 - 90.0 - lat0)
    if lat1 > 90.0:
        lat0, lat1 = max(-90.0, lat0 - (lat1 - 90.0)), 90.0
    if width >= 300:  # most of the way round: the whole world, unclipped
        west, width = -180.0, 360.0
    c_lon = float(np.mod(west + width / 2 + 180.0, 360.0) - 180.0)
    return {"projection": {"type": "natural earth", "rotation": {"lon": c_lon}},
            "lonaxis": {"range": [c_lon - width / 2, c_lon + width / 2]}, "lataxis": {"range": [lat0, lat1]}}


def world_map_figure(layers: list[dict], height_px: int = 520, min_span_deg: float = 30.0) -> go.Figure:
    """A world map (Natural Earth 1:110m land, coastlines, borders) with point layers.

    Parameters
    ----------
    layers : list of dict with ``name``, ``lat_deg``, ``lon_deg`` (N,) arrays, optional
        ``text`` (N strings, escaped here), ``size`` (scalar or (N,)), ``colour``, ``symbol``,
        ``customdata`` (N,) (what a click reports), ``opacity``
    """
    fig = go.Figure()
    all_lat, all_lon = [], []
    for L in layers:
        lat = np.asarray(L["lat_deg"], np.float64)
        lon = np.asarray(L["lon_deg"], np.float64)
        all_lat.append(lat)
        all_lon.append(lon)
        text = [esc(t) for t in L.get("text", [])] or None
        fig.add_trace(go.Scattergeo(
            lat=lat, lon=lon, mode="markers", name=esc(L["name"]), hovertext=text,
            hoverinfo="text" if text else "lat+lon",
            customdata=None if L.get("customdata") is None else
            [c if isinstance(c, str) else int(c) for c in L["customdata"]],
            marker={"size": L.get("size", 6), "color": L.get("colour"), "symbol": L.get("symbol", "circle"),
                    "opacity": L.get("opacity", 0.8), "line": {"width": 0.5, "color": "white"}}))
    view = map_view(np.concatenate(all_lat) if all_lat else np.zeros(0),
                    np.concatenate(all_lon) if all_lon else np.zeros(0), min_span_deg)
    fig.update_layout(
        height=height_px, margin={"l": 0, "r": 0, "t": 10, "b": 0},
        legend={"x": 0, "y": 0, "bgcolor": "rgba(255,255,255,0.8)"},
        geo={"resolution": 110, "showland": True, "landcolor": "#eeeadf", "showocean": True,
             "oceancolor": "#dbe8f3", "showcountries": True, "countrycolor": "#9a9a9a",
             "showcoastlines": True, "coastlinecolor": "#6b6b6b", "showlakes": True, "lakecolor": "#dbe8f3",
             "showframe": False, **view})
    return fig


def match_graph_figure(pos: dict[int, np.ndarray], edges: np.ndarray, component: dict[int, int],
                       weights: np.ndarray | None = None, height_px: int = 520,
                       names: dict[int, str] | None = None) -> go.Figure:
    """The verified match graph drawn at ``pos``, nodes coloured by component.

    Parameters
    ----------
    pos : {image_id: (2,) float} node positions (e.g. ``networkx.spring_layout``)
    edges : (E, 2) int image ids
    component : {image_id: component_id} (-1: in none)
    weights : (E,) optional inlier counts (hover text)
    names : {image_id: file name} for the hover text (photos are named by file)
    """
    ids = np.array(sorted(pos), np.int64)
    xy = np.array([pos[int(i)] for i in ids]).reshape(-1, 2)
    seg = []
    for a, b in np.asarray(edges, np.int64).reshape(-1, 2).tolist():
        if a in pos and b in pos:
            seg += [pos[a], pos[b], (np.nan, np.nan)]
    seg = np.array(seg, np.float64).reshape(-1, 2)
    comp = np.array([component.get(int(i), -1) for i in ids])
    fig = go.Figure([
        go.Scatter(x=seg[:, 0], y=seg[:, 1], mode="lines", line={"width": 0.6, "color": "#999"},
                   hoverinfo="skip", name="verified pairs"),
        go.Scatter(x=xy[:, 0], y=xy[:, 1], mode="markers", name="photos",
                   marker={"size": 8, "color": comp, "colorscale": "Turbo", "showscale": True,
                           "colorbar": {"title": {"text": "component"}}},
                   hovertext=[esc(f"{(names or {}).get(int(i), 'photo')}, component {int(c)}")
                              for i, c in zip(ids, comp, strict=True)],
                   hoverinfo="text"),
    ])
    fig.update_layout(height=height_px, showlegend=False, margin={"l": 10, "r": 10, "t": 30, "b": 10},
                      xaxis={"visible": False}, yaxis={"visible": False, "scaleanchor": "x"},
                      title={"text": f"match graph: {count(len(ids), 'photo')}, {count(len(edges), 'verified pair')}"})
    return fig


def cdf_figure(curves: dict[str, np.ndarray], xlabel: str = "error (km)", log_x: bool = True,
               reference: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
               height_px: int = 380) -> go.Figure:
    """Cumulative distributions of errors, one line per method.

    Parameters
    ----------
    curves : {name: (N,) errors}
    reference : {name: (x, fraction)} curves given as points (e.g. chance at thresholds)
    """
    fig = go.Figure()
    for name, e in curves.items():
        e = np.sort(np.asarray(e, np.float64)[np.isfinite(e)])
        if not len(e):
            continue
        frac = np.arange(1, len(e) + 1) / len(e)
        x = np.maximum(e, 1e-3) if log_x else e
        fig.add_trace(go.Scatter(x=np.repeat(x, 2)[1:], y=np.repeat(frac, 2)[:-1], mode="lines",
                                 name=f"{esc(name)} (median {np.median(e):.3g})"))
    for name, (x, y) in (reference or {}).items():
        fig.add_trace(go.Scatter(x=np.asarray(x, np.float64), y=np.asarray(y, np.float64),
                                 mode="lines+markers", line={"dash": "dot"}, name=esc(name)))
    fig.update_layout(height=height_px, margin={"l": 50, "r": 10, "t": 30, "b": 40},
                      xaxis={"title": {"text": xlabel}, "type": "log" if log_x else "linear"},
                      yaxis={"title": {"text": "fraction of photos"}, "range": [0, 1.02]})
    return fig


def timelapse_axis_figure(taken: list, labels: list[str], residual_px: list[float],
                          height_px: int = 170) -> go.Figure:
    """The time axis of a time-lapse: one marker per frame at its capture time (the frames
    are evenly spaced in the video, the photos are not), its alignment residual as height.

    Parameters
    ----------
    taken : list of datetime (or ISO strings), one per frame, in order
    labels : photo file per frame (hover text)
    residual_px : alignment residual per frame

    Returns
    -------
    Figure with two traces: ``frames`` (customdata: frame index) and ``current`` (the frame
    shown, moved by the page's player).
    """
    x = [t.isoformat() if hasattr(t, "isoformat") else str(t) for t in taken]
    y = [float(r) for r in residual_px]
    fig = go.Figure()
    fig.add_trace(go.Scatter(x=x, y=y, mode="markers", name="frames", customdata=list(range(len(x))),
                             text=[esc(s) for s in labels], marker={"size": 7, "color": "#4c72b0"},
                             hovertemplate="%{x}<br>%{text}<br>residual %{y:.2f} px<extra></extra>"))
    fig.add_trace(go.Scatter(x=x[:1], y=y[:1], mode="markers", name="current",
                             marker={"size": 13, "color": "#ffbf00", "line": {"color": "#333", "width": 1}},
                             hoverinfo="skip"))
    fig.update_layout(height=height_px, margin={"l": 50, "r": 10, "t": 10, "b": 40}, showlegend=False,
                      xaxis={"type": "date", "title": "taken"}, yaxis={"title": "residual (px)", "rangemode": "tozero"},
                      plot_bgcolor="#fff")
    return fig
