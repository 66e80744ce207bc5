"""The descriptors a vocabulary is trained on: a uniform sample of the collection's RootSIFT,
and the held-out part the drift test measures against (:func:`index.vocab.vocabulary_drift`).

Also the Hamming embedding's sample (:func:`index.hamming.ensure_embedding`), so it lives below
both the vocabulary and the embedding.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from index.features import iter_features, rootsift
from index.store import Store

DIM = 128
# (5 % of the sample, at most this many), and sampled from new photos for the drift test
HOLDOUT_FRACTION, MAX_DRIFT_SAMPLE = 0.05, 50_000


def sample_descriptors(store: Store, max_train: int, seed: int, batch: int = 256,
                       progress: Callable[[int], None] | None = None, image_ids=None) -> np.ndarray:
    """A uniform sample of at most ``max_train`` RootSIFT descriptors of the collection.

    Streams the features table (memory bounded by the sample and one batch of images);
    ``progress`` is called with the images read. ``image_ids`` samples these photos only.

    Returns
    -------
    (M, 128) float32
    """
    if image_ids is None:
        total = int(store.con.execute("SELECT coalesce(sum(n_features), 0) FROM features").fetchall()[0][0])
    else:
        image_ids = [int(i) for i in image_ids]
        total = int(store.con.execute(
            "SELECT coalesce(sum(n_features), 0) FROM features WHERE image_id IN (SELECT unnest(?::INTEGER[]))",
            [image_ids]).fetchall()[0][0])
    if total == 0:
        return np.zeros((0, DIM), np.float32)
    frac = min(1.0, max_train / total)
    rng = np.random.default_rng(seed)
    # The sample is gathered as raw uint8 SIFT (a quarter of float32) and turned into RootSIFT
    # in blocks straight into the one float32 array returned: at the 1M-descriptor cap the
    # float32 parts and their concatenation held ~1 GB at once, the coordinator's largest
    # allocation of `placemine index`. RootSIFT is per row, so the rows are the ones sampling
    # float32 rows would give.
    # The raw rows go into one buffer sized for the draw (its count is binomial: the mean plus
    # ten standard deviations, grown if ever exceeded), not into a list of per-photo parts
    # joined at the end: at 5,000 photos a photo gives ~200 rows (25 KB), parts small enough
    # for the C heap, and the 128 MB of them stayed resident after the join (the heap
    # fragments), through the k-means that follows.
    mean = total * frac
    cap = int(mean + 10 * math.sqrt(mean * (1 - frac)) + 1024)
    raw = np.empty((min(cap, total), DIM), np.uint8)
    n_raw = 0
    for _, _, d in iter_features(store, image_ids, batch=batch):
        if progress is not None:
            progress(1)
        if len(d) == 0:
            continue
        if frac < 1.0:
            d = d[rng.random(len(d)) < frac]
        if n_raw + len(d) > len(raw):  # pragma: no cover - ten standard deviations
            raw = np.concatenate([raw[:n_raw], np.empty((max(len(d), len(raw) // 2), DIM), np.uint8)])
        raw[n_raw:n_raw + len(d)] = d
        n_raw += len(d)
    raw = raw[:n_raw]
    rows = rng.choice(len(raw), max_train, replace=False) if len(raw) > max_train else None
    n = len(raw) if rows is None else len(rows)
    X = np.empty((n, DIM), np.float32)
    for s in range(0, n, _ROOTSIFT_BLOCK):
        block = raw[s:s + _ROOTSIFT_BLOCK] if rows is None else raw[rows[s:s + _ROOTSIFT_BLOCK]]
        X[s:s + len(block)] = rootsift(block)
    return X


# rows turned into RootSIFT at a time (32 MB of float32)
_ROOTSIFT_BLOCK = 65_536


def split_holdout(X: np.ndarray, n_words: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Split a training sample into the descriptors k-means sees and a held-out part.

    The held-out part (:data:`HOLDOUT_FRACTION` of the sample, at most
    :data:`MAX_DRIFT_SAMPLE`, none when k-means would be left with fewer than ``n_words``
    points) measures how far descriptors the words were not fitted to lie from them: the
    baseline of the drift test (:func:`vocabulary_drift`). The training points' own
    distance would be optimistic, the words having been fitted to them.

    The training part is ``X`` itself compacted in place (:func:`compact_rows`): ``X`` is
    overwritten, so callers rebind it (``X, held = split_holdout(X, k, seed)``).

    Returns
    -------
    train : (M - H, 128) float32, a view of ``X``
    held_out : (H, 128) float32
    """
    n_hold = min(MAX_DRIFT_SAMPLE, int(len(X) * HOLDOUT_FRACTION))
    if n_hold == 0 or len(X) - n_hold < n_words:
        return X, X[:0]
    perm = np.random.default_rng(seed + 1).permutation(len(X))
    held_rows = np.sort(perm[:n_hold])
    held = X[held_rows]
    keep = np.ones(len(X), bool)
    keep[held_rows] = False
    return compact_rows(X, keep), held


def compact_rows(X: np.ndarray, keep: np.ndarray, block: int = 65_536) -> np.ndarray:
    """``X[keep]`` written over ``X`` itself, in order; returns a view of its first rows.

    The training sample is the largest array of the vocabulary stage (512 MB at 1M
    descriptors): ``X[keep]`` would copy it whole. Rows only move forward (the write position
    never passes the read position), so block by block is safe; ``X`` is overwritten.

    Parameters
    ----------
    X : (N, D) array, C-contiguous
    keep : (N,) bool

    Returns
    -------
    (K, D) view of ``X``, K = ``keep.sum()``
    """
    w = 0
    for s in range(0, len(X), block):
        rows = X[s:s + block][keep[s:s + block]]
        X[w:w + len(rows)] = rows
        w += len(rows)
    return X[:w]
