"""Ranking places: how many photos, days and cameras took each (the pure core).

Crandall et al. 2009 rank landmarks by the number of distinct photographers, not photos, so
one person's burst of 200 shots does not make a landmark. Photo collections without owner ids
still carry EXIF time and camera: we count a place's distinct days, distinct cameras
(make + model) and distinct *sessions* -- (day, camera) pairs, the closest proxy for "one
photographer's visit" -- and rank places by sessions, then photos.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

RANK_KEYS = ("sessions", "photos", "days", "cameras")


@dataclass
class PlaceCounts:
    """Per-place counts of :func:`place_counts`, each (K,) int64."""

    n_photos: np.ndarray
    n_days: np.ndarray
    n_cameras: np.ndarray
    n_sessions: np.ndarray


def _distinct_per_label(labels: np.ndarray, values: np.ndarray, k: int) -> np.ndarray:
    ok = values >= 0
    if not ok.any():
        return np.zeros(k, np.int64)
    pairs = np.unique(np.stack([labels[ok], values[ok]], 1), axis=0)
    return np.bincount(pairs[:, 0], minlength=k).astype(np.int64)


def place_counts(labels: np.ndarray, day: np.ndarray, camera: np.ndarray, n_places: int) -> PlaceCounts:
    """Photos, distinct days, cameras and (day, camera) sessions of each place.

    Parameters
    ----------
    labels : (N,) int
        Place index of each photo in ``[0, n_places)``.
    day : (N,) int
        Day number of the photo's EXIF time, -1 when unknown (not counted as a day).
    camera : (N,) int
        Camera index (distinct make + model), -1 when unknown.
    n_places : int

    Returns
    -------
    PlaceCounts
        A photo with an unknown day or camera still makes a session of its own kind: the
        session key uses -1 for the unknown part, so a place of undated photos from one camera
        counts one session, not zero.
    """
    labels = np.asarray(labels, np.int64)
    day = np.asarray(day, np.int64)
    camera = np.asarray(camera, np.int64)
    n_photos = np.bincount(labels, minlength=n_places).astype(np.int64)
    n_days = _distinct_per_label(labels, day, n_places)
    n_cameras = _distinct_per_label(labels, camera, n_places)
    session = (day + 1) * (int(camera.max(initial=-1)) + 2) + (camera + 1)
    n_sessions = _distinct_per_label(labels, session, n_places)
    return PlaceCounts(n_photos, n_days, n_cameras, n_sessions)


def rank_places(counts: PlaceCounts, ids: np.ndarray, by: str = "sessions") -> np.ndarray:
    """Rank (1 = first) of every place.

    Parameters
    ----------
    counts : PlaceCounts
    ids : (K,) int
        Stable ids breaking the last ties (lowest first).
    by : {"sessions", "photos", "days", "cameras"}
        Primary key; then sessions, photos, days, cameras in that order.

    Returns
    -------
    (K,) int64 ranks.
    """
    if by not in RANK_KEYS:
        raise ValueError(f"rank by one of {', '.join(RANK_KEYS)}, not {by!r}")
    cols = {"sessions": counts.n_sessions, "photos": counts.n_photos, "days": counts.n_days,
            "cameras": counts.n_cameras}
    keys = [by] + [k for k in RANK_KEYS if k != by]
    # lexsort: last key is primary
    order = np.lexsort([np.asarray(ids)] + [-cols[k] for k in reversed(keys)])
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(1, len(order) + 1)
    return rank
