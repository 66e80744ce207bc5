"""A photo's pop-up page: the photo, its ground / vertical / sky labels and the folded model in
3D (plotly ``mesh3d`` with the photo's colours at the vertices), offline like every page of
the explorer. Written by ``placemine popup`` and, for a photo of each model, by
``placemine explore``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import plotly.graph_objects as go

from placemine.explore.html import esc, figure_json, write_assets
from placemine.explore.html import page_html as _page


def popup_figure(mesh, colours: np.ndarray, height_px: int = 560) -> go.Figure:
    """The folded mesh, unlit (the photo's colours as they are), seen from about the photo's
    camera (y up).

    Parameters
    ----------
    mesh : sfm.popup.PopupMesh
    colours : (V, 3) uint8 vertex colours
    """
    V = np.asarray(mesh.vertices, np.float64)
    F = np.asarray(mesh.faces, np.int64)
    hexes = [f"#{r:02x}{g:02x}{b:02x}" for r, g, b in np.asarray(colours, np.uint8).tolist()]
    trace = {"type": "mesh3d", "x": V[:, 0], "y": V[:, 1], "z": V[:, 2], "i": F[:, 0], "j": F[:, 1],
             "k": F[:, 2], "vertexcolor": hexes, "flatshading": True, "name": "pop-up",
             "lighting": {"ambient": 1.0, "diffuse": 0.0, "specular": 0.0, "roughness": 1.0, "fresnel": 0.0},
             "hoverinfo": "skip"}
    cam = np.array([0.0, float(mesh.camera.get("camera_height_m", 1.6)), 0.0])
    # The box around most of the model (a few far billboards would shrink the rest to a dot;
    # what lies beyond is clipped by the axes' ranges, and shown by zooming out).
    lo = np.minimum(np.percentile(V, 3, axis=0), cam)
    hi = np.maximum(np.percentile(V, 97, axis=0), cam)
    pad = 0.05 * (hi - lo)
    lo, hi = lo - pad, hi + pad
    lo[1] = min(lo[1], 0.0)
    span = np.maximum(hi - lo, 1e-6)
    centre = (lo + hi) / 2
    # plotly's eye is in the box's normalised units (the box spans aspectratio, centred at 0):
    # put it behind the photo's camera so the first view is the photo, then let the user orbit.
    ratio = span / span.max()
    eye = (cam - centre) / span * ratio + np.array([0.0, 0.15, 0.35])
    fig = go.Figure([trace], _validate=False)
    axis = {"showbackground": False, "showgrid": True, "zeroline": False}
    fig.update_layout(
        height=height_px, margin={"l": 0, "r": 0, "t": 10, "b": 0}, showlegend=False,
        scene={"aspectmode": "manual",
               "aspectratio": {"x": float(ratio[0]), "y": float(ratio[1]), "z": float(ratio[2])},
               "xaxis": {**axis, "title": {"text": "x (m)"}, "range": [float(lo[0]), float(hi[0])]},
               "yaxis": {**axis, "title": {"text": "up (m)"}, "range": [float(lo[1]), float(hi[1])]},
               "zaxis": {**axis, "title": {"text": "z (m)"}, "range": [float(lo[2]), float(hi[2])]},
               "dragmode": "orbit",
               "camera": {"up": {"x": 0, "y": 1, "z": 0},
                          "center": {"x": 0, "y": 0, "z": 0},
                          "eye": {"x": float(eye[0]), "y": float(eye[1]), "z": float(eye[2])}}})
    return fig


def popup_html(title: str, images: tuple[str, str], mesh, colours: np.ndarray | None,
               res: dict, back_href: str | None = None) -> str:
    """The page's HTML; ``images``: the photo's and the overlay's paths relative to the page."""
    photo_src, overlay_src = images
    sh = res["shares"]
    facts = (f"ground {sh['ground']:.1%} · vertical {sh['vertical']:.1%} · sky {sh['sky']:.1%}"
             f" · focal {res.get('focal_px') or '–'} px ({res.get('focal_source')})")
    if mesh is not None:
        facts += (f" · horizon at row {res.get('horizon_row_px')} · {res.get('fold_lines')} fold lines · "
                  f"{res.get('faces'):,} faces")
    note = f"<p class=\"note\">{esc(res['note'])}</p>" if res.get("note") else ""
    back = f"<p><a href=\"{esc(back_href)}\">← back</a></p>" if back_href else ""
    model = ("<div id=\"popup3d\" class=\"plot\" style=\"flex: 1 1 auto; min-width: 0\"></div>" if mesh is not None
             else "<div class=\"missing\">no folded model</div>")
    body = f"""{back}
<section><h2>Pop-up: ground, vertical billboards, sky left out</h2>
<p class="note">{esc(facts)}. The model's scale assumes the camera {esc(res.get('camera_height_m', 1.6))} m
above the ground. Drag to orbit, scroll to zoom.</p>{note}
<div id="viewer"><div style="flex: 0 0 380px"><figure class="popup-photo"><img src="{esc(photo_src)}" alt="photo" style="width:100%"><figcaption>photo</figcaption></figure>
<figure class="popup-photo"><img src="{esc(overlay_src)}" alt="labels" style="width:100%">
<figcaption>labels: <span style="color:#28be3c">■ ground</span> <span style="color:#dc3232">■ vertical</span>
<span style="color:#326ef0">■ sky</span></figcaption></figure></div>
{model}</div></section>
"""
    payload = {"figures": {"popup3d": figure_json(popup_figure(mesh, colours))} if mesh is not None else {},
               "photos": {}}
    return _page(title, esc(res["photo"]), body, payload, geo=False)


def write_popup_page(where: tuple, rgb: np.ndarray, overlay_file: str | os.PathLike, mesh, res: dict,
                     back_href: str | None = None) -> Path:
    """Write ``page_dir/<stem>.html``, its photo as ``files_dir/<stem>.photo.jpg`` (and with
    ``assets`` the explorer's ``assets/`` into ``page_dir``); ``where = (page_dir, files_dir,
    stem, assets)``."""
    from PIL import Image

    from sfm.popup import vertex_colours

    page_dir, files_dir, stem, assets = where
    page_dir, files_dir = Path(page_dir), Path(files_dir)
    if assets:
        write_assets(page_dir)
    photo_file = files_dir / f"{stem}.photo.jpg"
    h, w = rgb.shape[:2]
    s = min(1.0, 1280.0 / max(h, w))
    im = Image.fromarray(rgb)
    if s < 1.0:
        im = im.resize((max(1, round(w * s)), max(1, round(h * s))), Image.Resampling.LANCZOS)
    im.save(photo_file, quality=88)
    colours = vertex_colours(rgb, mesh.uv) if mesh is not None else None

    def rel(p) -> str:
        return Path(os.path.relpath(p, page_dir)).as_posix()

    page = page_dir / f"{stem}.html"
    page.write_text(popup_html(f"placemine: pop-up of {Path(res['photo']).name}", (rel(photo_file),
                               rel(overlay_file)), mesh, colours, res, back_href), encoding="utf-8")
    return page
