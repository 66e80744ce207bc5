"""Annotations that travel (Photo Tourism, section 5.1.3): a label on the 3D points inside a
box of one photo, shown on every registered photo that observes enough of those points.

A label is stored with its points (model, point id, track) and with the source photo's
features that observe them: features do not change when a model is rebuilt, so the label
is re-attached to the rebuilt model's points that those features (or, when the source photo
is no longer registered, the tracks through them) became. A label whose points can no
longer be found says so instead of disappearing.

The transfer itself is :func:`sfm.views.views_of` with the label's box: the box's pixels are
lifted to 3D at the depth of their nearest labelled point; a photo shows the label when it
observes at least ``min_points`` of the points and sees ``min_fraction`` of the samples (a
sample whose point the photo does not observe, because it is occluded or outside, is not
seen), its box the projection of the samples it sees, clipped to the photo.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from index.store import Store
from sfm.views import (
    ModelViews,
    PhotosOfConfig,
    box_points,
    photo_model,
    read_model_views,
    views_of,
)


@dataclass(frozen=True)
class TransferConfig(PhotosOfConfig):
    """How many of a label's points a photo must observe to show it: photos-of's thresholds
    (:class:`sfm.views.PhotosOfConfig`, validated there) with a larger ``min_fraction``.

    Parameters
    ----------
    min_points : int
    min_fraction : float
        Share of the label's box a photo must see (its samples, :func:`sfm.views.views_of`).
        0.25, a margin over the fifth of a box that counts as seeing it: the share is estimated
        from sparse points (box pixels away from every point are lifted onto the nearest
        points' surface, and left out past two point spacings), with a median error of 0.024
        against the truth (bench/browse.py), so at 0.2 photos that truly see 18-19 % of a box
        showed its label (4 of 43 photos not seeing a box); at 0.25 2 of 43, while 91 % of the
        photos that see one still show it with IoU >= 0.7 (92 % at 0.2).
    """

    min_fraction: float = 0.25


def annotate(store: Store, image_id: int, box, label: str, cfg: TransferConfig = TransferConfig()) -> dict:
    """Store ``label`` on the 3D points inside ``box`` (file pixels) of photo ``image_id``.

    Returns
    -------
    dict
        ``annotation_id`` int, ``n_points`` int (points labelled), ``reconstruction_id`` int.

    Raises
    ------
    LookupError
        The photo is in no model.
    ValueError
        An empty label, a malformed box, or a box holding fewer than ``cfg.min_points`` points.
    """
    from sfm import schema

    schema.ensure(store)
    if not label.strip():
        raise ValueError("the label is empty")
    rid = photo_model(store, image_id)
    if rid is None:
        raise LookupError("not registered in any model")
    mv = read_model_views(store, rid)
    pts = box_points(mv, image_id, box)
    if len(pts) < cfg.min_points:
        raise ValueError(f"the box holds {len(pts)} reconstructed point(s); at least {cfg.min_points} are needed")
    r = mv.cams.row(image_id)
    own = mv.obs_image == r
    feat = np.full(len(mv.xyz), -1, np.int64)
    feat[mv.obs_point[own]] = mv.obs_feature[own]
    x0, y0, x1, y1 = (float(v) for v in box)
    with store.transaction():
        aid = int(store.con.execute("SELECT coalesce(max(annotation_id), 0) + 1 FROM annotations").fetchall()[0][0])
        store.con.execute("INSERT INTO annotations (annotation_id, label, source_image_id, x0, y0, x1, y1) "
                          "VALUES (?, ?, ?, ?, ?, ?, ?)", [aid, label, int(image_id), x0, y0, x1, y1])
        store.insert_arrow("annotation_points", pa.table({
            "annotation_id": pa.array(np.full(len(pts), aid, np.int32)),
            "reconstruction_id": pa.array(np.full(len(pts), rid, np.int32)),
            "point3d_id": pa.array(mv.point3d_id[pts]),
            "track_id": pa.array(mv.track_id[pts].astype(np.int32)),
            "image_id": pa.array(np.full(len(pts), int(image_id), np.int32)),
            "feature_idx": pa.array(feat[pts].astype(np.int32))}))
    return {"annotation_id": aid, "n_points": int(len(pts)), "reconstruction_id": rid}


def _attach(store: Store, source: int, features: np.ndarray, cache: dict) -> tuple[ModelViews | None, np.ndarray]:
    """The current model and point rows of a label's source features (see the module doc)."""
    rid = photo_model(store, source)
    if rid is not None:
        mv = cache.get(rid) or cache.setdefault(rid, read_model_views(store, rid))
        r = mv.cams.row(source)
        m = (mv.obs_image == r) & np.isin(mv.obs_feature, features)
        return mv, np.unique(mv.obs_point[m])
    # the source photo left the models: the tracks through its features may still be points
    rows = store.con.execute(
        "SELECT p.reconstruction_id, p.point3d_id FROM tracks t JOIN points3d p USING (track_id) "
        "WHERE t.image_id = ? AND t.feature_idx IN (SELECT unnest(?::INTEGER[]))",
        [int(source), [int(f) for f in features]]).fetchall()
    if not rows:
        return None, np.zeros(0, np.int64)
    rids = np.array([r for r, _ in rows], np.int64)
    best = int(np.bincount(rids).argmax())
    mv = cache.get(best) or cache.setdefault(best, read_model_views(store, best))
    pid = np.array([p for r, p in rows if r == best], np.int64)
    return mv, np.unique(np.searchsorted(mv.point3d_id, pid))


def transfers(store: Store, image_id: int | None = None, cfg: TransferConfig = TransferConfig(),
              annotation_id: int | None = None) -> list[dict]:
    """Every stored label on the photos that show it (optionally on one photo, or one label,
    only). See :func:`sfm.views.views_of` for which photos and which box.

    Returns
    -------
    list of dict
        Per (label, photo): ``annotation_id``, ``image_id``, ``label``, ``box`` [x0, y0, x1,
        y1] file pixels, ``n_points``, ``score``, ``source_image_id``; the source photo is
        listed too. A label that can no longer be placed is one entry with ``image_id`` and
        ``box`` None, ``n_points`` 0 and ``status`` saying why (unless ``image_id`` is given).
    """
    from sfm.readers import _ready

    if not _ready(store) or not store.has_table("annotations"):
        return []
    sql = "SELECT annotation_id, label, source_image_id, x0, y0, x1, y1 FROM annotations"
    params: list = []
    if annotation_id is not None:
        sql += " WHERE annotation_id = ?"
        params = [int(annotation_id)]
    anns = store.con.execute(sql + " ORDER BY annotation_id", params).fetchall()
    out: list[dict] = []
    cache: dict = {}
    for aid, label, source, *box in anns:
        feats = np.asarray(store.query_df("SELECT feature_idx FROM annotation_points WHERE annotation_id = ?",
                                          [int(aid)])["feature_idx"], np.int64)
        mv, pts = _attach(store, int(source), feats, cache)
        base = {"annotation_id": int(aid), "label": str(label), "source_image_id": int(source)}
        if mv is None or len(pts) < cfg.min_points:
            if image_id is None:
                out.append({**base, "image_id": None, "box": None, "n_points": 0, "score": 0.0,
                            "status": f"cannot be placed: {len(pts)} of its {len(feats)} points are in the "
                                      "current models"})
            continue
        # the box is sampled where the source photo is in the model; else its points alone
        here = int(source) in mv.cams.image_id
        for v in views_of(mv, pts, int(source) if here else None, cfg.min_points, cfg.min_fraction,
                          box=tuple(box) if here else None):
            if image_id is None or v["image_id"] == int(image_id):
                out.append({**base, **v, "status": "placed"})
    return out
