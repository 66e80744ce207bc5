"""What a model page's photo viewer needs (Photo Tourism's browsing, Snavely et al. 2006/2008).

The page (``assets/viewer.js``) stands at a registered photo's camera, steps to its related
views, draws a box for the photos of what is inside it, shows the stored annotations and plays
a path or an orbit as a sequence. Everything is computed here by the owners' functions and
shipped, except what depends on what the user picks:

- **photos-of** of a box drawn in the page: a box is any four numbers, so no table of answers
  can hold it. The page computes it with the formula of :func:`sfm.views.photos_of` (its box
  sampling, visibility, size and frontal terms, its thresholds read from that function's
  defaults) over the model's cameras (file pixels), points and observations, shipped in a
  script beside the page (``model_<id>_views.js``, loaded when a box is first drawn, so the
  page itself stays small). The tests check the page's answer against ``photos_of``'s.
- **paths** between two photos the user picks: the edges of :func:`sfm.paths.path_edges`
  with their transition costs are shipped and the page runs Dijkstra over them, the search
  :func:`sfm.paths.plan_path` runs.
- related views, annotations (:func:`sfm.annotate.transfers`) and orbits and panoramas
  (:func:`summarize.readers.read_capture_groups`, played in their order) are stored tables:
  shipped as they are read.
"""

from __future__ import annotations

import base64

import numpy as np

from index.store import Store


def _b64(a: np.ndarray, dtype: str) -> str:
    """A little-endian typed array as base64 (the page reads it into the same typed array)."""
    return base64.b64encode(np.ascontiguousarray(a, dtype=np.dtype(dtype).newbyteorder("<")).tobytes()).decode("ascii")


def _rounded(a: np.ndarray, digits: int = 6) -> list:
    return [round(float(v), digits) for v in np.asarray(a, np.float64).ravel()]


def median_depths(mv) -> np.ndarray:
    """(R,) float64 median depth of each photo's observed points (model units; NaN for none):
    the page draws a photo on the plane at that depth, as Photo Tourism projects it onto the
    scene (a plane through its points)."""
    cams = mv.cams
    depth = np.einsum("mk,mk->m", mv.xyz[mv.obs_point], cams.R[mv.obs_image, 2, :]) + cams.t[mv.obs_image, 2]
    out = np.full(len(cams.image_id), np.nan)
    order = np.argsort(mv.obs_image, kind="stable")
    rows, start = np.unique(mv.obs_image[order], return_index=True)
    for r, a, b in zip(rows, start, np.r_[start[1:], len(order)], strict=True):
        out[r] = float(np.median(depth[order[a:b]]))
    return out


def photos_of_settings() -> dict:
    """The thresholds and box sampling the page's photos-of uses: :func:`sfm.views.photos_of`'s
    (one source: :class:`sfm.views.PhotosOfConfig` and :func:`sfm.views.box_samples`'s grid)."""
    from sfm.views import BOX_NEAREST_POINTS, BOX_SAMPLES_PER_SIDE, PhotosOfConfig

    cfg = PhotosOfConfig()
    return {"min_points": int(cfg.min_points), "min_fraction": float(cfg.min_fraction),
            "need_centre": True, "samples_per_side": BOX_SAMPLES_PER_SIDE, "nearest": BOX_NEAREST_POINTS}


def views_script(mv) -> str:
    """``model_<id>_views.js``: the model's cameras (file pixels, model frame), points and
    observations for the page's photos-of, as base64 typed arrays.

    Cameras: (R, 23) float64 rows ``R`` (9, cam_from_world), ``t`` (3), ``centre`` (3),
    ``focal_px``, ``cx_px``, ``cy_px``, ``k1``, ``k2``, ``width``, ``height``, ``image_id``;
    points: (P, 3) float64; observations grouped by point: per point its count (P,) and the
    camera rows observing it, in point order.
    """
    import json

    c = mv.cams
    cams = np.column_stack([c.R.reshape(-1, 9), c.t, c.centre, c.focal_px, c.cx_px, c.cy_px, c.k1, c.k2,
                            c.width, c.height, c.image_id.astype(np.float64)]) if len(c.image_id) else np.zeros((0, 23))
    # one observation per (photo, point): Python's ``seen`` is a boolean matrix
    key = np.unique(mv.obs_point.astype(np.int64) * max(len(c.image_id), 1) + mv.obs_image)
    pt, cam = key // max(len(c.image_id), 1), key % max(len(c.image_id), 1)
    counts = np.bincount(pt, minlength=len(mv.xyz))
    row_t = "u2" if len(c.image_id) < 2 ** 16 else "u4"
    cnt_t = "u2" if (counts.max(initial=0) < 2 ** 16) else "u4"
    data = {"cams": _b64(cams, "f8"), "n_cams": int(len(c.image_id)), "xyz": _b64(mv.xyz, "f8"),
            "n_points": int(len(mv.xyz)), "counts": _b64(counts, cnt_t), "counts_type": cnt_t,
            "rows": _b64(cam, row_t), "rows_type": row_t}
    return ("(window.placemineViews = window.placemineViews || {})[" + str(int(mv.reconstruction_id)) + "] = "
            + json.dumps(data, separators=(",", ":")) + ";\n")


def views_script_name(reconstruction_id: int) -> str:
    return f"model_{int(reconstruction_id)}_views.js"


def viewer_payload(view, mv, model_reads: tuple[dict, dict], annotations: list[dict], paths: dict[int, str],
                   groups: list[dict] = ()) -> dict:
    """The model page's ``viewer`` data (pure: the store is read by :func:`model_viewer`).

    Parameters
    ----------
    view : :class:`placemine.explore.data.ModelView` (its frame: ENU when geo-registered)
    mv : :class:`sfm.views.ModelViews` of the same model
    model_reads : (related, graph)
        :func:`sfm.views.read_model_related` of the model and its :func:`sfm.paths.read_path_graph`
        (rows of ``mv.cams``).
    annotations : :func:`sfm.annotate.transfers` of the store (placed ones are kept)
    paths : {image_id: stored path}
    groups : :func:`summarize.readers.read_capture_groups` of the model (orbits, panoramas)

    Returns
    -------
    dict
        ``reconstruction_id``; ``cams``: ``image_id`` (R,), ``centre`` (3R,) and ``rotation``
        (9R,, cam_from_world) in the page's 3D frame, ``focal_px``, ``cx_px``, ``cy_px``,
        ``width``, ``height`` (R,) in file pixels, ``depth`` (R,) median point depth in that
        frame; ``related`` {image_id: {relation: [image_id, ...]}}; ``annotations``
        {image_id: [{label, box, n_points, source}]}; ``graph``: ``n_edges``, ``a``, ``b``
        (rows of ``cams``, base64 ``rows_type`` 'u2' or 'u4'), ``cost`` (base64 float64);
        ``photos_of`` settings; ``views_src``;
        ``orbits`` [{kind, photos: [image_id, ...] in order, span_deg}].
    """
    related, graph = model_reads
    from sfm.paths import path_edges

    c = mv.cams
    geo = view.info.get("enu_from_model")
    R, centre, depth = c.R, c.centre, median_depths(mv)
    if geo is not None:  # the page's 3D frame is ENU metres: X_enu = s r X + t
        s, r, t = geo["scale"], geo["rotation"], geo["translation"]
        R = np.einsum("nij,kj->nik", R, r)   # cam_from_enu = cam_from_model r^T (scale drops out)
        centre = s * centre @ r.T + t
        depth = s * depth
    if not np.array_equal(graph["image_id"], c.image_id):
        raise ValueError("the path graph and the cameras disagree on the model's photos")
    e = path_edges(graph["axes"], graph["a"], graph["b"], graph["inliers"])
    ids = set(c.image_id.tolist())
    row_t = "u2" if len(c.image_id) < 2 ** 16 else "u4"
    anns: dict[str, list[dict]] = {}
    for a in annotations:
        if a.get("image_id") in ids and a.get("box") is not None:
            anns.setdefault(str(a["image_id"]), []).append(
                {"label": a["label"], "box": a["box"], "n_points": a["n_points"],
                 "source": paths.get(a["source_image_id"], str(a["source_image_id"]))})
    return {"reconstruction_id": int(view.reconstruction_id),
            "cams": {"image_id": c.image_id.tolist(), "centre": _rounded(centre), "rotation": _rounded(R, 8),
                     "focal_px": _rounded(c.focal_px, 3), "cx_px": _rounded(c.cx_px, 3), "cy_px": _rounded(c.cy_px, 3),
                     "width": _rounded(c.width, 1), "height": _rounded(c.height, 1),
                     "depth": [None if not np.isfinite(d) else round(float(d), 6) for d in depth]},
            "related": {str(k): v for k, v in related.items() if k in ids}, "annotations": anns,
            # typed arrays as base64: a 1,000-photo model has tens of thousands of edges
            "graph": {"n_edges": int(len(e["a"])), "rows_type": row_t, "a": _b64(e["a"], row_t),
                      "b": _b64(e["b"], row_t), "cost": _b64(e["cost"], "f8")},
            "photos_of": photos_of_settings(), "views_src": views_script_name(view.reconstruction_id),
            "orbits": [{"kind": g["kind"], "photos": [int(i) for i in g["image_ids"] if i in ids],
                        "span_deg": round(float(g["span_deg"]), 1)} for g in groups
                       if sum(1 for i in g["image_ids"] if i in ids) >= 2]}


def model_viewer_annotations(store: Store) -> list[dict]:
    """Every stored annotation placed on the photos that show it (:func:`sfm.annotate.transfers`),
    read once for all the model pages."""
    from sfm.annotate import transfers

    return transfers(store)


def model_viewer(store: Store, view, photos: dict, annotations: list[dict], out_dir) -> dict:
    """Write ``model_<id>_views.js`` into ``out_dir`` and return the page's viewer data
    (:func:`viewer_payload`)."""
    from pathlib import Path

    from sfm.paths import read_path_graph
    from sfm.views import read_model_related, read_model_views
    from summarize.readers import read_capture_groups

    rid = view.reconstruction_id
    mv = read_model_views(store, rid)
    (Path(out_dir) / views_script_name(rid)).write_text(views_script(mv), encoding="utf-8")
    paths = {int(i): str(p) for i, p in zip(photos["image_id"].tolist(), photos["path"], strict=True)}
    return viewer_payload(view, mv, (read_model_related(store, rid), read_path_graph(store, rid)), annotations,
                          paths, read_capture_groups(store, reconstruction_id=rid))


def viewer_section_html() -> str:
    """The photo viewer's section of a model page (``assets/viewer.js`` fills it)."""
    return """<section id="photoview"><h2>Photo view</h2>
<p class="note">The model seen from a photo's camera, its photo at its frustum (a selected camera's
<b>view from this photo</b> button chooses the photo). The arrows (and the arrow keys) step to the related
views (Photo Tourism): the camera moves and the photos cross-fade. Drag a box on the photo to list the
photos of what is inside it, best view first; yellow boxes are the stored annotations. A path plays the
photos <code>placemine path</code> would choose, from this photo to another.</p>
<div id="pv-wrap"><div id="pv-main"><div id="pv-photo" class="pv-title"></div>
<canvas id="pv-canvas" width="960" height="600"></canvas>
<div id="pv-arrows" class="pv-bar"></div>
<div class="pv-bar">path to <select id="pv-target"></select> <button id="pv-play-path" type="button">play path</button>
<select id="pv-orbit"></select> <button id="pv-play-orbit" type="button">play orbit</button></div>
<div id="pv-status" class="note"></div></div>
<aside id="pv-side"><h4>annotations on this photo</h4><ul id="pv-annotations"></ul>
<h4 id="pv-hits-title">drag a box on the photo for its photos-of</h4><div id="pv-hits" class="grid small"></div></aside></div>
</section>"""
