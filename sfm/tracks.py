"""Feature tracks: union-find over the verified inlier matches (`placemine tracks`).

A track is a connected component of the graph whose nodes are (image, feature) and whose
edges are inlier matches. Photo Tourism (Snavely et al. 2006) removes *inconsistent* tracks,
those holding two different features of one image: such a track cannot be one 3D point, and
the matches that built it are unreliable. We drop them (and the matches inside them are
then excluded from reconstruction, which reads only features that belong to a track).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from index.config import setting
from index.store import Store
from sfm import schema

_SHIFT = np.int64(1) << np.int64(32)


@dataclass(frozen=True)
class TrackConfig:
    """Settings of track building.

    Parameters
    ----------
    min_length : int
        Tracks seen in fewer images are dropped (2 keeps every match).
    chunk_pairs : int
        Verified pairs whose inlier matches are read and merged at a time: memory holds one
        chunk of matches plus the nodes (matched features), not every match.
    """

    min_length: int = setting(2, "Drop tracks seen in fewer photos.", min=2)
    chunk_pairs: int = setting(4096, "Verified pairs read per chunk (memory follows the chunk).",
                               flags=("--chunk",), min=1)


class TrackBuilder:
    """Connected components of the match graph, built from chunks of matches.

    Memory follows the nodes (features that have a match), not the matches: the nodes are
    one sorted key array with a component label and a match count each. A chunk adds its new
    nodes as components of their own, then joins components with one connected-components
    pass over a graph whose vertices are the components and whose edges are the chunk's
    matches, so a chunk costs O(nodes) in memory and time, with no sort of all the nodes.
    The result does not depend on how the matches were chunked.
    """

    def __init__(self):
        self.keys = np.zeros(0, np.int64)       # (n,) sorted image_id << 32 | feature_idx
        self.label = np.zeros(0, np.int32)      # (n,) component of each node, 0..n_comp-1
        self.n_matches_at = np.zeros(0, np.int32)  # (n,) matches whose first feature is the node
        self.n_comp = 0
        self.n_matches = 0

    def add(self, image_a: np.ndarray, feat_a: np.ndarray, image_b: np.ndarray, feat_b: np.ndarray
            ) -> TrackBuilder:
        """Merge a chunk of inlier matches ((M,) integer arrays each)."""
        ka = np.asarray(image_a, np.int64) * _SHIFT + np.asarray(feat_a, np.int64)
        kb = np.asarray(image_b, np.int64) * _SHIFT + np.asarray(feat_b, np.int64)
        if not len(ka):
            return self
        # The chunk's distinct keys by sorting (numpy's hash-based unique took 1.8 s a chunk
        # at 7M nodes), minus those already nodes.
        new = np.concatenate([ka, kb])
        new.sort()
        new = new[np.r_[True, new[1:] != new[:-1]]]
        n_old = len(self.keys)
        pos = np.searchsorted(self.keys, new)
        if n_old:
            fresh = (pos == n_old) | (self.keys[np.minimum(pos, n_old - 1)] != new)
            new, pos = new[fresh], pos[fresh]
        n_vertices = self.n_comp + len(new)
        # Insert in place of a merge: the keys stay sorted and every label and count stays
        # aligned with its key; each new node is a component of its own until joined below.
        self.keys = np.insert(self.keys, pos, new)
        self.label = np.insert(self.label, pos, np.arange(self.n_comp, n_vertices, dtype=np.int32))
        self.n_matches_at = np.insert(self.n_matches_at, pos, np.int32(0))
        del new, pos
        ia = np.searchsorted(self.keys, ka)
        np.add.at(self.n_matches_at, ia, 1)
        ca, cb = self.label[ia], self.label[np.searchsorted(self.keys, kb)]
        del ia
        g = coo_matrix((np.ones(len(ca), np.int8), (ca, cb)), shape=(n_vertices, n_vertices))
        self.n_comp, joined = connected_components(g, directed=False)
        self.label = joined.astype(np.int32, copy=False)[self.label]
        self.n_matches += len(ka)
        return self

    def node_of(self, image_id: np.ndarray, feature_idx: np.ndarray) -> np.ndarray:
        """Node index of each (image, feature) (they must have a match)."""
        return np.searchsorted(self.keys, np.asarray(image_id, np.int64) * _SHIFT + np.asarray(feature_idx, np.int64))

    def tracks(self, min_length: int) -> dict:
        """The kept tracks (see :func:`make_tracks`), plus ``keep_node`` (n,) bool and
        ``matches_used`` (matches inside kept tracks)."""
        n = len(self.keys)
        empty = {"track_id": np.zeros(0, np.int32), "image_id": np.zeros(0, np.int32),
                 "feature_idx": np.zeros(0, np.int32), "n_inconsistent": 0, "n_short": 0,
                 "keep_node": np.zeros(n, bool), "matches_used": 0}
        if n == 0:
            return empty
        label = self.label
        n_comp = self.n_comp
        # One int64 temporary per step, sorted in place: at 7M nodes the argsorts, lexsorts
        # and int64 copies of image and feature this replaced took 0.5 GB.
        node_img = (self.keys >> 32).astype(np.int32)
        # Inconsistent: a component with two nodes of one image (sort by component, image).
        comp_img = (label.astype(np.int64) << 32) | node_img
        comp_img.sort()
        dup = comp_img[1:] == comp_img[:-1]
        bad = np.zeros(n_comp, bool)
        bad[(comp_img[1:][dup] >> 32).astype(np.int64)] = True
        del comp_img, dup
        size = np.bincount(label, minlength=n_comp)  # consistent => nodes == images
        short = (size < min_length) & ~bad
        keep_comp = ~bad & ~short
        keep_node = keep_comp[label]
        # Renumber kept components 0.. in order of their first node.
        first = np.full(n_comp, n, np.int64)
        np.minimum.at(first, label, np.arange(n))
        kept = np.nonzero(keep_comp)[0]
        kept = kept[np.argsort(first[kept], kind="stable")]
        del first
        new_id = np.full(n_comp, -1, np.int32)
        new_id[kept] = np.arange(len(kept), dtype=np.int32)
        sel = np.nonzero(keep_node)[0]
        # Element order: by track, then image (a kept track holds one feature per image).
        order = (new_id[label[sel]].astype(np.int64) << 32) | node_img[sel]
        o = np.argsort(order)
        del order
        sel = sel[o]
        del o
        return {"track_id": new_id[label[sel]], "image_id": node_img[sel],
                "feature_idx": (self.keys[sel] & 0xFFFFFFFF).astype(np.int32),
                "n_inconsistent": int(bad.sum()), "n_short": int(short.sum()), "keep_node": keep_node,
                "matches_used": int(self.n_matches_at[keep_node].sum())}


def make_tracks(image_a: np.ndarray, feat_a: np.ndarray, image_b: np.ndarray, feat_b: np.ndarray,
                min_length: int) -> dict[str, np.ndarray]:
    """Connected components of the match graph, inconsistent ones removed.

    Parameters
    ----------
    image_a, feat_a, image_b, feat_b : (M,) integer
        One row per inlier match: feature ``feat_a`` of image ``image_a`` matches feature
        ``feat_b`` of image ``image_b``.
    min_length : int
        Minimum number of images a kept track spans.

    Returns
    -------
    dict
        ``track_id``, ``image_id``, ``feature_idx`` (T,) int32 — one row per track element,
        track ids ``0..n_tracks-1`` ordered by first appearance; ``match_ok`` (M,) bool — the
        match lies in a kept track; ``n_inconsistent`` int — tracks dropped for holding two
        features of one image; ``n_short`` int — tracks dropped by ``min_length``.

    See Also
    --------
    TrackBuilder : the same from chunks of matches (what :func:`run_tracks` uses).
    """
    b = TrackBuilder().add(image_a, feat_a, image_b, feat_b)
    tr = b.tracks(min_length)
    m = len(np.asarray(image_a))
    ok = tr.pop("keep_node")[b.node_of(image_a, feat_a)] if m else np.zeros(0, bool)
    tr.pop("matches_used")
    tr["match_ok"] = ok
    return tr


def flatten_matches(image_id_a: np.ndarray, image_id_b: np.ndarray, inliers: list[np.ndarray]
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-pair inlier lists -> flat ``(image_a, feat_a, image_b, feat_b)`` (M,) int64 arrays."""
    if not len(inliers):
        z = np.zeros(0, np.int64)
        return z, z, z, z
    lens = np.array([len(x) for x in inliers], np.int64)
    allm = np.concatenate([np.asarray(x, np.int64).reshape(-1, 2) for x in inliers])
    return (np.repeat(np.asarray(image_id_a, np.int64), lens), allm[:, 0],
            np.repeat(np.asarray(image_id_b, np.int64), lens), allm[:, 1])


def track_length_histogram_of(track_id: np.ndarray) -> dict[int, int]:
    """``{length: number of tracks}`` of a ``track_id`` column (one row per element)."""
    if not len(track_id):
        return {}
    lengths = np.bincount(np.asarray(track_id, np.int64))
    lengths = lengths[lengths > 0]
    vals, cnt = np.unique(lengths, return_counts=True)
    return {int(v): int(c) for v, c in zip(vals, cnt, strict=True)}


# --- the adapter -------------------------------------------------------------------------------


def matches_state(store: Store) -> str:
    """A fingerprint of the ``matches`` table (rows are only ever added, or all deleted)."""
    from index.store import config_hash

    schema.ensure(store)
    row = store.con.execute("SELECT count(*), coalesce(sum(n_inliers), 0), coalesce(max(run_id), 0), "
                            "count(*) FILTER (WHERE verified) FROM matches").fetchall()[0]
    return config_hash({"matches": [int(v) for v in row]})


def last_run(store: Store, stage: str, cfg) -> dict | None:
    """The counts of the last successful run of ``stage`` with the settings ``cfg`` (or None)."""
    import json

    from index.store import config_hash

    rows = store.con.execute("SELECT config_hash, counts_json FROM runs WHERE stage = ? AND status = 'ok' "
                             "ORDER BY run_id DESC LIMIT 1", [stage]).fetchall()
    if not rows or rows[0][0] != config_hash(cfg) or not rows[0][1]:
        return None
    return json.loads(rows[0][1])


def run_tracks(store: Store, cfg: TrackConfig = TrackConfig(), redo: bool = False) -> dict:
    """Rebuild the ``tracks`` table from the verified matches (read in chunks; one write).

    Skipped when the matches are those the stored tracks were built from, with the same
    settings (``unchanged`` True, the stored run's counts), unless ``redo``.

    Returns
    -------
    dict
        ``tracks``, ``elements``, ``inconsistent`` (dropped), ``short`` (dropped),
        ``matches_used``, ``matches_dropped``, ``seconds``.
    """
    from sfm.match import iter_matches

    schema.ensure(store)
    t0 = time.perf_counter()
    state = matches_state(store)
    prev = last_run(store, "tracks", cfg)
    if not redo and prev is not None and prev.get("input_state") == state:
        out = {k: v for k, v in prev.items() if k != "seconds"}
        out.update({"unchanged": True, "seconds": round(time.perf_counter() - t0, 3)})
        return out
    with store.run("tracks", cfg) as run:
        b = TrackBuilder()
        for m in iter_matches(store, verified_only=True, chunk_pairs=cfg.chunk_pairs):
            with store.released():  # a reader waiting for the file gets it between two chunks
                b.add(*flatten_matches(m["image_id_a"], m["image_id_b"], m["inliers"]))
        with store.released():  # union-find over every match: a minute at 5,000 photos
            tr = b.tracks(cfg.min_length)
        with store.transaction():
            store.con.execute("DELETE FROM tracks")
            store.insert_arrow("tracks", pa.table({
                "track_id": pa.array(tr["track_id"]), "image_id": pa.array(tr["image_id"]),
                "feature_idx": pa.array(tr["feature_idx"])}))
        counts = {"tracks": int(tr["track_id"].max() + 1) if len(tr["track_id"]) else 0,
                  "elements": len(tr["track_id"]), "inconsistent": tr["n_inconsistent"],
                  "short": tr["n_short"], "matches_used": tr["matches_used"],
                  "matches_dropped": b.n_matches - tr["matches_used"], "input_state": state,
                  "seconds": round(time.perf_counter() - t0, 3)}
        run.counts.update(counts)
    return counts


def read_tracks(store: Store, image_ids=None) -> dict[str, np.ndarray]:
    """``track_id``, ``image_id``, ``feature_idx`` (T,) int64 (optionally of some images)."""
    schema.ensure(store)
    if image_ids is None:
        rows = store.query_df("SELECT track_id, image_id, feature_idx FROM tracks ORDER BY track_id, image_id")
    else:
        rows = store.query_df(
            "SELECT track_id, image_id, feature_idx FROM tracks WHERE image_id IN "
            "(SELECT unnest(?::INTEGER[])) ORDER BY track_id, image_id", [[int(i) for i in image_ids]])
    return {k: np.asarray(v, np.int64) for k, v in rows.items()}


def track_length_histogram(store: Store) -> dict[int, int]:
    """``{track length in images: number of tracks}`` (for `placemine stats`)."""
    schema.ensure(store)
    rows = store.con.execute(
        "SELECT len, count(*) FROM (SELECT count(*) AS len FROM tracks GROUP BY track_id) "
        "GROUP BY len ORDER BY len").fetchall()
    return {int(a): int(b) for a, b in rows}
