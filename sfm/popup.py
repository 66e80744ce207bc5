"""Automatic photo pop-up (Hoiem, Efros & Hebert, SIGGRAPH 2005): label a photo's regions
ground / vertical / sky, then cut and fold it into a ground plane and vertical billboards
standing on it.

* :func:`label_photo`: SLIC regions (:func:`sfm.regions.slic`), their features
  (:func:`sfm.regions.region_features`) and the boosted-tree classifier
  (:class:`sfm.popup_model.GeometricClassifier`) -> one class per pixel.
* :func:`fold`: the camera (focal from EXIF or a default field of view; the horizon from the
  labels: below every sky pixel, above every ground pixel, else the image centre's row), the
  ground-vertical contact row of each column, simplified to a polyline whose segments are the
  fold lines; each segment's vertical plane holds the vertical pixels above it. The mesh is a
  grid of cells over the photo, each cell on the surface its class says, in metres for an
  assumed camera height: x right, y up (the ground is y = 0), z towards the camera (the camera
  at ``(0, camera_height_m, 0)`` looks along -z).

Pure functions over arrays; ``placemine popup`` is the command.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from sfm.popup_model import CLASSES, GeometricClassifier
from sfm.regions import region_features, slic

GROUND, VERTICAL, SKY = 0, 1, 2


@dataclass(frozen=True)
class PopupConfig:
    """Settings of labelling and folding.

    Parameters
    ----------
    work_px : int
        Labelling runs on the photo resized so its longer side is this many pixels (the
        features were fitted at this size; the labels are upsampled back).
    region_px : int
        SLIC seed spacing at ``work_px`` (regions of about 14 x 14 pixels: ~400 per photo).
    compactness : float
        SLIC's colour / space trade-off.
    default_hfov_deg : float
        Horizontal field of view when the photo's EXIF has no focal length (60 degrees is the
        middle of the synthetic photos' range and of common phone lenses).
    camera_height_m : float
        The camera's height over the ground: the unknown scale of a single photo (eye level).
    max_distance_m : float
        Ground and billboard points farther than this from the camera are left out (near the
        horizon the ground's depth grows without bound).
    grid_px : int
        Mesh cell size in pixels at ``work_px``.
    fold_tolerance_px : float
        Douglas-Peucker tolerance of the ground-vertical boundary polyline (pixels at
        ``work_px``): its segments are the fold lines.
    horizon_veto_max : float
        The largest share of the pixels labelled ground (or sky) that a horizon from the lines
        may relabel (:func:`label_photo`); beyond it the labels are kept.
    use_lines : bool
        ``placemine.popup.popup_photo``: the photo's vanishing points give the horizon (and a
        focal length when neither the caller nor EXIF has one).
    """

    work_px: int = 320
    region_px: int = 14
    compactness: float = 12.0
    default_hfov_deg: float = 60.0
    camera_height_m: float = 1.6
    max_distance_m: float = 150.0
    grid_px: int = 2
    fold_tolerance_px: float = 4.0
    horizon_veto_max: float = 0.5
    use_lines: bool = True

    def __post_init__(self):
        if self.work_px < 64:
            raise ValueError("work_px must be at least 64")
        if not 4 <= self.region_px <= self.work_px // 4:
            raise ValueError("region_px must be between 4 and work_px / 4")
        if not self.compactness > 0:
            raise ValueError("compactness must be positive")
        if not 10.0 <= self.default_hfov_deg <= 150.0:
            raise ValueError("default_hfov_deg must be between 10 and 150")
        if not self.camera_height_m > 0 or not self.max_distance_m > self.camera_height_m:
            raise ValueError("camera_height_m must be positive and max_distance_m larger")
        if self.grid_px < 1:
            raise ValueError("grid_px must be at least 1")
        if not self.fold_tolerance_px > 0:
            raise ValueError("fold_tolerance_px must be positive")
        if not 0.0 <= self.horizon_veto_max <= 1.0:
            raise ValueError("horizon_veto_max must be in [0, 1]")


def work_image(rgb: np.ndarray, cfg: PopupConfig) -> np.ndarray:
    """The photo at labelling size (longer side ``cfg.work_px``, area interpolation). uint8."""
    h, w = rgb.shape[:2]
    s = cfg.work_px / float(max(h, w))
    if abs(s - 1.0) < 1e-9:
        return np.ascontiguousarray(rgb)
    size = (max(1, round(w * s)), max(1, round(h * s)))
    return cv2.resize(rgb, size, interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)


def photo_regions(rgb: np.ndarray, cfg: PopupConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Regions of the photo at labelling size and their features.

    Returns
    -------
    small : (h, w, 3) uint8 the photo at ``cfg.work_px``
    regions : (h, w) int32
    features : (R, F) float32
    """
    small = work_image(rgb, cfg)
    regions = slic(small, cfg.region_px, cfg.compactness)
    return small, regions, region_features(small, regions)


def load_model(path: str | os.PathLike | None = None) -> GeometricClassifier:
    """The classifier at ``path`` (default: the shipped ``sfm/data/popup_model.npz``)."""
    from sfm.popup_model import DEFAULT_MODEL

    p = Path(path) if path is not None else DEFAULT_MODEL
    if not p.is_file():
        raise ValueError(f"no pop-up model at {p} (build it with `placemine popup-train`)")
    return GeometricClassifier.load(p)


def label_photo(rgb: np.ndarray, model: GeometricClassifier, cfg: PopupConfig = PopupConfig(),
                horizon: np.ndarray | None = None) -> np.ndarray:
    """Ground (0) / vertical (1) / sky (2) of every pixel of the photo.

    Parameters
    ----------
    rgb : (H, W, 3) uint8
    model : the fitted region classifier
    horizon : (3,) float, optional
        The horizon ``a x + b y + c = 0`` in the photo's pixels (``b > 0``: positive below it),
        e.g. the ground's vanishing line from :mod:`sfm.vanishing`. The ground is seen only
        below it and the sky only above it, so a region wholly above it is not ground and one
        wholly below it not sky: each takes its likelier allowed class, unless that would
        relabel more than ``cfg.horizon_veto_max`` of a class.

    Returns
    -------
    (H, W) uint8
    """
    small, regions, feats = photo_regions(rgb, cfg)
    proba = model.predict_proba(feats)
    h, w = rgb.shape[:2]
    if horizon is not None:
        a, b, c = (float(v) for v in horizon)
        hs, ws = small.shape[:2]
        ys, xs = np.mgrid[0:hs, 0:ws]
        # the line's value at each labelling pixel, in full-size pixels (b > 0: positive below)
        val = a * ((xs + 0.5) * w / ws - 0.5) + b * ((ys + 0.5) * h / hs - 0.5) + c
        margin = 0.02 * h  # the lines' horizon is good to about this (bench/vanishing.py)
        R = len(proba)
        n = np.maximum(np.bincount(regions.ravel(), minlength=R), 1)
        below = np.bincount(regions.ravel(), (val > margin).ravel(), minlength=R) / n
        above = np.bincount(regions.ravel(), (val < -margin).ravel(), minlength=R) / n
        free = proba.argmax(1)
        proba = proba.copy()
        for k, banned in ((GROUND, below < 0.02), (SKY, above < 0.02)):
            had = n[free == k].sum()
            lost = n[(free == k) & banned].sum()
            # The horizon takes a class away only where lines and labels mostly agree: if it
            # would remove most of what looks like ground (a street climbing a hill, stairs) or
            # sky, one of them is wrong and the labels stand.
            if had and lost <= cfg.horizon_veto_max * had:
                proba[banned, k] = 0.0
    cls = proba.argmax(1).astype(np.uint8)
    lab = cls[regions]
    if lab.shape != (h, w):
        lab = cv2.resize(lab, (w, h), interpolation=cv2.INTER_NEAREST)
    return lab


def shares(labels: np.ndarray) -> dict[str, float]:
    """Share of the pixels in each class: ``{"ground": g, "vertical": v, "sky": s}``."""
    c = np.bincount(labels.ravel(), minlength=3)[:3].astype(np.float64)
    c /= max(c.sum(), 1.0)
    return {name: round(float(v), 6) for name, v in zip(CLASSES, c, strict=True)}


def focal_from_fov(width_px: int, hfov_deg: float) -> float:
    """Focal length in pixels of a horizontal field of view over ``width_px`` pixels."""
    return 0.5 * width_px / math.tan(math.radians(hfov_deg) / 2.0)


def estimate_horizon(labels: np.ndarray, cy: float) -> float:
    """Row of the horizon (pixels) for a camera without roll.

    A ground plane is seen only below the horizon and the sky (beyond an unbounded ground)
    only above it, so the horizon lies between the lowest sky row and the highest ground row. The principal
    point's row (a level camera) is taken when it lies between them, else the nearer bound;
    robust percentiles keep a few mislabelled pixels from deciding. Bounds that cross (a
    labelling that no level camera explains) give their middle.
    """
    rows = np.arange(labels.shape[0], dtype=np.float64)[:, None] * np.ones((1, labels.shape[1]))
    sky = rows[labels == SKY]
    ground = rows[labels == GROUND]
    lo = float(np.percentile(sky, 98)) if len(sky) else -np.inf  # horizon at or below this
    hi = float(np.percentile(ground, 2)) if len(ground) else np.inf  # and above this
    if lo > hi:
        return 0.5 * (lo + hi)
    return float(np.clip(cy, lo, hi - 1.0))


@dataclass
class PopupMesh:
    """The folded model.

    Attributes
    ----------
    vertices : (V, 3) float64 metres (x right, y up, z towards the camera; ground y = 0)
    faces : (F, 3) int32 vertex indices, counter-clockwise seen from the camera
    uv : (V, 2) float64 pixel coordinates of each vertex in the photo given to :func:`fold`
    face_class : (F,) uint8 0 ground, 1 vertical
    fold_lines : (L, 2, 3) float64 the ground line of each billboard
    camera : dict ``focal_px``, ``cx_px``, ``cy_px``, ``horizon_row_px``, ``pitch_deg``,
        ``camera_height_m``
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    face_class: np.ndarray
    fold_lines: np.ndarray
    camera: dict = field(default_factory=dict)


class FoldError(ValueError):
    """The labelling cannot be folded (no ground to stand on)."""


def _rays(u: np.ndarray, v: np.ndarray, f: float, cx: float, cy: float, pitch: float) -> np.ndarray:
    """World directions (N, 3) of pixels for a camera pitched up by ``pitch`` radians."""
    x, y, z = u - cx, -(v - cy), -np.full_like(u, f, dtype=np.float64)
    c, s = math.cos(pitch), math.sin(pitch)
    return np.stack([x, y * c - z * s, y * s + z * c], -1)


def contact_rows(labels: np.ndarray) -> np.ndarray:
    """Per column, the row just below the ground-vertical boundary (pixel rows, float), NaN
    where the column has no vertical pixel directly above its bottom run of ground.

    (W,) float64.
    """
    h, w = labels.shape
    out = np.full(w, np.nan)
    ground = labels == GROUND
    # Bottom run of ground: rows from the bottom while ground.
    not_ground = ~ground[::-1]
    has_break = not_ground.any(0)
    run = np.where(has_break, not_ground.argmax(0), h)  # length of the bottom ground run
    ok = (run > 0) & (run < h)
    top = h - run  # first row of the bottom ground run
    above = labels[np.clip(top - 1, 0, h - 1), np.arange(w)]
    ok &= above == VERTICAL
    out[ok] = top[ok]
    return out


def fold(labels: np.ndarray, focal_px: float | None = None, cfg: PopupConfig = PopupConfig(),
         horizon_row_px: float | None = None) -> PopupMesh:
    """Cut and fold a labelling into a ground plane and vertical billboards.

    Parameters
    ----------
    labels : (H, W) uint8 0 ground, 1 vertical, 2 sky (at any size: folded at ``cfg.work_px``)
    focal_px : float, optional
        Focal length in pixels of ``labels``'s size (default from ``cfg.default_hfov_deg``).
    horizon_row_px : float, optional
        The horizon's row (e.g. from vanishing points); default :func:`estimate_horizon`.

    Returns
    -------
    PopupMesh, its ``uv`` in pixels of ``labels``.

    Raises
    ------
    FoldError
        No ground pixel (nothing to stand on), or the ground lies only above the horizon.
    """
    H, W = labels.shape
    s = min(1.0, cfg.work_px / float(max(H, W)))
    lab = labels if s == 1.0 else cv2.resize(labels, (max(1, round(W * s)), max(1, round(H * s))),
                                             interpolation=cv2.INTER_NEAREST)
    h, w = lab.shape
    sx, sy = w / W, h / H
    f = (focal_px * sx) if focal_px else focal_from_fov(w, cfg.default_hfov_deg)
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    if not (lab == GROUND).any():
        raise FoldError("no ground in the labelling: nothing for the billboards to stand on")
    vh = estimate_horizon(lab, cy) if horizon_row_px is None else float(horizon_row_px) * sy
    pitch = math.atan2(vh - cy, f)  # horizon below the centre: the camera looks up
    view = _View(f, cx, cy, pitch, np.array([0.0, cfg.camera_height_m, 0.0]))
    planes, lines = _billboards(_fold_segments(lab, cfg), view, cfg)
    V, uv, faces, fcls = _mesh(lab, planes, view, cfg)
    uv = np.column_stack([(uv[:, 0] + 0.5) / sx - 0.5, (uv[:, 1] + 0.5) / sy - 0.5])
    cam = {"focal_px": f / sx, "cx_px": (cx + 0.5) / sx - 0.5, "cy_px": (cy + 0.5) / sy - 0.5,
           "horizon_row_px": (vh + 0.5) / sy - 0.5, "pitch_deg": math.degrees(pitch),
           "camera_height_m": cfg.camera_height_m}
    return PopupMesh(vertices=V, faces=faces, uv=uv, face_class=fcls,
                     fold_lines=np.array(lines, np.float64).reshape(-1, 2, 3), camera=cam)


@dataclass(frozen=True)
class _View:
    """The folding camera: focal length and principal point in pixels of the working labels,
    its pitch (radians, up) and its centre ``C`` (3,), ``camera_height_m`` above the ground."""

    f: float
    cx: float
    cy: float
    pitch: float
    C: np.ndarray

    def rays(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return _rays(u, v, self.f, self.cx, self.cy, self.pitch)


def _fold_segments(lab: np.ndarray, cfg: PopupConfig) -> list[tuple]:
    """The fold lines: the contact polyline simplified (Douglas-Peucker), as image segments
    ``(u0, v0, u1, v1)`` with u increasing."""
    cr = contact_rows(lab)
    cols = np.flatnonzero(np.isfinite(cr))
    segs = []
    if not len(cols):
        return segs
    med = cr.copy()
    k = 5
    for c in cols:  # a running median over the columns that have a contact
        nb = cols[(cols >= c - k) & (cols <= c + k)]
        med[c] = np.median(cr[nb])
    # split where columns without contact interrupt the boundary for long
    breaks = np.flatnonzero(np.diff(cols) > 8)
    for run in np.split(cols, breaks + 1):
        if len(run) < 3:
            continue
        pts = np.stack([run, med[run]], 1).astype(np.float32).reshape(-1, 1, 2)
        poly = cv2.approxPolyDP(pts, cfg.fold_tolerance_px, False).reshape(-1, 2).astype(np.float64)
        for a, b in zip(poly[:-1], poly[1:], strict=True):
            if b[0] > a[0]:
                segs.append((a[0], a[1], b[0], b[1]))
    return segs


def _billboards(segs: list[tuple], view: _View, cfg: PopupConfig) -> tuple[list, list]:
    """Each fold segment's ground line and the vertical plane through it.

    Returns the planes ``(point on plane (3,), horizontal normal (3,), u0, u1)`` and the
    ground lines ((2, 3) each), of the segments that lie on the ground within reach.
    """
    planes, lines = [], []
    C = view.C
    for u0, v0, u1, v1 in segs:
        d = view.rays(np.array([u0, u1]), np.array([v0, v1]))
        if not (d[:, 1] < 0).all():
            continue
        G = C[None] + (cfg.camera_height_m / -d[:, 1])[:, None] * d
        if np.linalg.norm(G - C, axis=1).max() > cfg.max_distance_m:
            continue
        t = G[1] - G[0]
        n = np.array([-t[2], 0.0, t[0]])
        nn = np.linalg.norm(n)
        if nn < 1e-9:
            continue
        planes.append((G[0], n / nn, u0, u1))
        lines.append(G)
    return planes, lines


def _column_planes(planes: list, w: int) -> np.ndarray:
    """Which billboard each of the ``w + 1`` pixel-corner columns uses: the fold segment over
    it, else the nearest one (-1 without billboards)."""
    if not planes:
        return np.full(w + 1, -1)
    mids = np.array([(p[2] + p[3]) / 2 for p in planes])
    spans = np.array([(p[2], p[3]) for p in planes])
    us = np.arange(w + 1, dtype=np.float64) - 0.5
    inside = (us[:, None] >= spans[None, :, 0]) & (us[:, None] <= spans[None, :, 1])
    dist = np.where(inside, 0.0, np.minimum(np.abs(us[:, None] - spans[None, :, 0]),
                                            np.abs(us[:, None] - spans[None, :, 1])))
    dist = dist + 1e-6 * np.abs(us[:, None] - mids[None])
    return dist.argmin(1)


def _grid(w: int, h: int, g: int) -> tuple[np.ndarray, np.ndarray]:
    """Cell corners every ``g`` pixels, the image's edges included: (columns, rows)."""
    gu = np.arange(0, w + 1, g, dtype=np.float64)
    gv = np.arange(0, h + 1, g, dtype=np.float64)
    if gu[-1] != w:
        gu = np.r_[gu, w]
    if gv[-1] != h:
        gv = np.r_[gv, h]
    return gu, gv


def _on_billboards(keys: np.ndarray, D: np.ndarray, planes: list, view: _View, cfg: PopupConfig):
    """Billboard cells' corners ``keys`` (corner * n_planes + plane): where each lies on its
    plane. Returns the kept cells' keys, the positions and corners of the distinct keys, and
    the row of each distinct key."""
    n_pl = max(1, len(planes))
    C = view.C
    used = np.unique(keys)
    corner, plane = used // n_pl, used % n_pl
    P0 = np.array([q[0] for q in planes])[plane]
    N = np.array([q[1] for q in planes])[plane]
    d = D[corner]
    with np.errstate(divide="ignore", invalid="ignore"):
        sv = ((P0 - C[None]) * N).sum(1) / (d * N).sum(1)
    P = C[None] + sv[:, None] * d
    ok = (np.isfinite(sv) & (sv > 0) & (P[:, 1] >= -1e-6)
          & (np.linalg.norm(P - C, axis=1) <= cfg.max_distance_m))
    P[:, 1] = np.maximum(P[:, 1], 0.0)
    good = ok[np.searchsorted(used, keys)].all(1)
    return keys[good], P, corner, dict(zip(used.tolist(), range(len(used)), strict=True))


def _mesh(lab: np.ndarray, planes: list, view: _View, cfg: PopupConfig):
    """The grid mesh of the ground cells and the billboard cells (vertices at cell corners,
    cells classed by their centre pixel; a billboard cell lies whole on its column's plane).

    Returns vertices (V, 3), their uv (V, 2) in pixels of ``lab``, faces (F, 3) int32 and
    each face's class (F,) uint8.
    """
    h, w = lab.shape
    C = view.C
    col_plane = _column_planes(planes, w)
    gu, gv = _grid(w, h, cfg.grid_px)
    nu, nv = len(gu), len(gv)
    UU, VV = np.meshgrid(gu - 0.5, gv - 0.5)  # corners of pixels, in pixel-centre coordinates
    D = view.rays(UU.ravel(), VV.ravel())
    # Ground positions of every corner.
    with np.errstate(divide="ignore", invalid="ignore"):
        sg = np.where(D[:, 1] < 0, cfg.camera_height_m / -D[:, 1], np.nan)
    Pg = C[None] + sg[:, None] * D
    Pg[:, 1] = 0.0
    okg = np.isfinite(sg) & (np.linalg.norm(Pg - C, axis=1) <= cfg.max_distance_m)
    ci, cj = np.meshgrid(np.arange(nv - 1), np.arange(nu - 1), indexing="ij")
    ccy = np.clip(((gv[ci] + gv[ci + 1]) / 2).astype(int), 0, h - 1).ravel()
    ccx = np.clip(((gu[cj] + gu[cj + 1]) / 2).astype(int), 0, w - 1).ravel()
    cell_cls = lab[ccy, ccx]
    corners = np.stack([ci * nu + cj, ci * nu + cj + 1, (ci + 1) * nu + cj + 1, (ci + 1) * nu + cj],
                       -1).reshape(-1, 4)
    n_pl = max(1, len(planes))
    uv_all = np.column_stack([UU.ravel(), VV.ravel()])
    verts, uvs, faces, fcls = [], [], [], []
    n_vert = 0
    for cls_id in (GROUND, VERTICAL):
        sel = cell_cls == cls_id
        if cls_id == VERTICAL:
            if not planes:
                continue
            keys, P, corner, table = _on_billboards(corners[sel] * n_pl + col_plane[ccx[sel]][:, None],
                                                    D, planes, view, cfg)
        else:
            keys = corners[sel]
            keys = keys[okg[keys].all(1)]
            P, corner, table = Pg, np.arange(len(Pg)), None
        if not len(keys):
            continue
        ukeys, inv = np.unique(keys.ravel(), return_inverse=True)
        rows = ukeys if table is None else np.array([table[k] for k in ukeys.tolist()], np.int64)
        verts.append(P[rows])
        uvs.append(uv_all[corner[rows]])
        q = inv.reshape(-1, 4) + n_vert
        # Counter-clockwise seen from the camera: image corners run clockwise (rows go down).
        faces.append(np.concatenate([q[:, [0, 3, 2]], q[:, [0, 2, 1]]]))
        fcls.append(np.full(2 * len(q), cls_id, np.uint8))
        n_vert += len(ukeys)
    if not faces:
        raise FoldError("no ground within reach: every ground pixel lies at or above the horizon")
    return (np.concatenate(verts), np.concatenate(uvs), np.concatenate(faces).astype(np.int32),
            np.concatenate(fcls))


def vertex_colours(rgb: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(V, 3) uint8 colours of the photo at the vertices' pixel coordinates (bilinear)."""
    h, w = rgb.shape[:2]
    mx = np.clip(uv[:, 0], 0, w - 1).astype(np.float32).reshape(-1, 1)
    my = np.clip(uv[:, 1], 0, h - 1).astype(np.float32).reshape(-1, 1)
    return cv2.remap(rgb, mx, my, cv2.INTER_LINEAR).reshape(-1, 3)


def write_ply(path: str | os.PathLike, mesh: PopupMesh, colours: np.ndarray) -> Path:
    """Binary little-endian PLY: vertices with colours, triangle faces."""
    V = np.asarray(mesh.vertices, np.float32)
    Fc = np.asarray(mesh.faces, np.int32)
    col = np.asarray(colours, np.uint8).reshape(-1, 3)
    vdt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    va = np.empty(len(V), vdt)
    va["x"], va["y"], va["z"] = V[:, 0], V[:, 1], V[:, 2]
    va["red"], va["green"], va["blue"] = col[:, 0], col[:, 1], col[:, 2]
    fdt = np.dtype([("n", "u1"), ("i", "<i4", (3,))])
    fa = np.empty(len(Fc), fdt)
    fa["n"] = 3
    fa["i"] = Fc
    header = ("ply\nformat binary_little_endian 1.0\ncomment placemine popup: metres, y up, ground y = 0\n"
              f"element vertex {len(V)}\nproperty float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\n"
              f"element face {len(Fc)}\nproperty list uchar int vertex_indices\nend_header\n")
    p = Path(path)
    with open(p, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(va.tobytes())
        fh.write(fa.tobytes())
    return p
