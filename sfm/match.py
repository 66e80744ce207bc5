"""`placemine match`: every candidate pair matched and verified, written to ``matches``.

The store adapter of two pure cores: :mod:`sfm.nn` (nearest neighbours with Lowe's ratio
test and a mutual check, through a per-image inverted file -- faiss k-means lists scored by
matrix products -- as COLMAP's CPU matcher searches approximately) and :mod:`sfm.verify` (COLMAP's two-view estimator after a cheap F/H
screen, a RANSAC trial cap and an a-contrario test). :func:`run_match` runs them over the
``candidate_pairs`` of the index on all cores or a Dask cluster through the stage runner,
committing every ``chunk_pairs`` pairs; pairs already in ``matches`` or ``match_errors`` are
skipped, so a rerun resumes.

Cost per pair against the previous brute-force-both-ways matcher, same 200 real candidate
pairs (``bench/sfm_match_speed.py``): nearest neighbours ~3x cheaper, verification ~1.7x,
the pair ~2x (2.3x for pairs of two large photos), with more pairs verified. Each worker
keeps its photos' prepared descriptors and indexes across groups of pairs
(:class:`sfm.verify.DescriptorCache`, ``cache_mb``)."""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pyarrow as pa

from index.executor import TaskError
from index.stage import Chunks, Execution, Progress, Resolved, run_chunked
from index.store import Store, encode_array
from sfm import schema
from sfm.colmap import CameraSpec
from sfm.inputs import read_candidate_pairs, read_features, read_image_table
from sfm.nn import DescriptorIndex
from sfm.verify import (
    NN_METHODS,
    WORKER_CACHE,
    MatchConfig,
    log10_nfa,
    match_descriptors,
    match_group,
    match_pair,
    ransac_trial_cap,
)

# the pure cores' public names, for callers of the stage's module
__all__ = ["NN_METHODS", "DescriptorIndex", "MatchConfig", "camera_specs", "iter_matches", "log10_nfa",
           "match_descriptors", "match_pair", "ransac_trial_cap", "read_matches", "run_match"]


# --- the adapter -------------------------------------------------------------------------------


def _group_item(group: list[tuple[int, int]], cache: dict, specs: dict, cfg: MatchConfig) -> tuple:
    ids = {i for p in group for i in p}
    return (list(group), {i: cache[i] for i in ids}, {i: specs[i] for i in ids}, cfg)


def camera_specs(images: dict[str, np.ndarray]) -> dict[int, CameraSpec]:
    """``{image_id: CameraSpec}`` from :func:`sfm.inputs.read_image_table` columns."""
    out = {}
    for i, w, h, f in zip(images["image_id"], images["width"], images["height"], images["focal_px"],
                          strict=True):
        out[int(i)] = CameraSpec(int(w), int(h), float(f) if np.isfinite(f) and f > 0 else None)
    return out


def _todo_pairs(store: Store) -> np.ndarray:
    cand = read_candidate_pairs(store)
    pairs = np.stack([cand["image_id_a"], cand["image_id_b"]], axis=1).astype(np.int64).reshape(-1, 2)
    if not len(pairs):
        return pairs
    done = store.query_df("SELECT image_id_a, image_id_b FROM matches UNION ALL "
                          "SELECT image_id_a, image_id_b FROM match_errors")
    if len(done["image_id_a"]):
        key = pairs[:, 0] * (1 << 32) + pairs[:, 1]
        dkey = np.asarray(done["image_id_a"], np.int64) * (1 << 32) + np.asarray(done["image_id_b"], np.int64)
        pairs = pairs[~np.isin(key, dkey)]
    # Pairs of an image stay together so a chunk reads few feature rows.
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


def images_not_matched(store: Store, cfg: MatchConfig | None = None) -> np.ndarray:
    """Photos of candidate pairs with neither a match row nor a recorded match error (what a
    rerun of `match` would do), ascending ``(N,) int64``: none once the stage has run."""
    if not store.has_table("matches"):
        return np.zeros(0, np.int64)
    return np.unique(_todo_pairs(store).reshape(-1))


# Images whose features one read of `match` brings in at most (besides those the previous read
# left that it needs again): the coordinator's features in memory then follow this, not the
# collection. A chunk of 256 pairs named up to 148 images at 1,000 synthetic photos and 242 at
# 5,000 (a photo's candidates spread over more of a larger collection); capped at 96, a
# photo's features are read 2.47 times instead of 1.95 at 5,000.
READ_IMAGES = 96


def read_chunks(pairs: np.ndarray, max_pairs: int, max_images: int = READ_IMAGES) -> Iterator[np.ndarray]:
    """Consecutive runs of ``pairs`` ``(P, 2)`` of at most ``max_pairs`` pairs naming at most
    ``max_images`` distinct images (a run holds one pair at least, whatever it names)."""
    start, n = 0, len(pairs)
    rows = pairs.tolist()
    while start < n:
        seen: set[int] = set()
        end = start
        while end < n and end - start < max_pairs:
            a, b = rows[end]
            grown = len(seen) + (a not in seen) + (b not in seen)
            if grown > max_images and end > start:
                break
            seen.update((a, b))
            end += 1
        yield pairs[start:end]
        start = end


def _blob(a, dtype, tail):
    return None if a is None else encode_array(np.asarray(a, dtype).reshape((-1, *tail)) if tail
                                               else np.asarray(a, dtype).ravel(), dtype, tail)


def _write_chunk(store: Store, rows: list[tuple[int, int, dict]], errors: list[tuple[int, int, str]],
                 run_id: int) -> None:
    # inside the stage runner's transaction of the chunk
    if rows:
        store.insert_arrow("matches", pa.table({
            "image_id_a": pa.array([r[0] for r in rows], pa.int32()),
            "image_id_b": pa.array([r[1] for r in rows], pa.int32()),
            "n_putative": pa.array([r[2]["n_putative"] for r in rows], pa.int32()),
            "n_inliers": pa.array([r[2]["n_inliers"] for r in rows], pa.int32()),
            "verified": pa.array([bool(r[2]["verified"]) for r in rows]),
            "model": pa.array([r[2]["model"] if r[2]["verified"] else "none" for r in rows]),
            "config": pa.array([r[2]["config"] for r in rows]),
            "inliers": pa.array([encode_array(r[2]["inliers"].astype(np.uint32), np.uint32, (2,))
                                 if r[2]["verified"] else None for r in rows], pa.binary()),
            "geometry": pa.array([_blob(r[2]["geometry"], np.float64, (3,)) if r[2]["verified"] else None
                                  for r in rows], pa.binary()),
            "cam_b_from_a": pa.array([_blob(r[2]["cam_b_from_a"], np.float64, ()) if r[2]["verified"]
                                      else None for r in rows], pa.binary()),
            "tri_angle_deg": pa.array([r[2]["tri_angle_deg"] for r in rows], pa.float64()),
            "run_id": pa.array([run_id] * len(rows), pa.int32()),
        }))
    if errors:
        store.insert_arrow("match_errors", {
            "image_id_a": pa.array([e[0] for e in errors], pa.int32()),
            "image_id_b": pa.array([e[1] for e in errors], pa.int32()),
            "reason": [e[2] for e in errors]})


def _match_items(store: Store, todo: np.ndarray, specs: dict, cfg: MatchConfig) -> Iterator:
    """The match stage's todo: groups of pairs with their images' features (or a
    :class:`Resolved` error for a pair missing them).

    One generator over every chunk feeds one process pool (a pool per chunk paid the workers'
    start-up, imports included, every chunk: most of the stage's time at 500 photos). Groups
    of pairs carry their images' features once; features are read per chunk of pairs naming
    at most READ_IMAGES images, so memory follows the chunk.
    """
    cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for chunk in read_chunks(todo, cfg.chunk_pairs):
        need = sorted(set(chunk[:, 0].tolist()) | set(chunk[:, 1].tolist()))
        cache = {i: cache[i] for i in need if i in cache}  # keep what the next chunk reuses
        cache.update(read_features(store, [i for i in need if i not in cache]))
        group = []
        for a, b in chunk.tolist():
            if a not in cache or b not in cache or a not in specs or b not in specs:
                yield Resolved(([(a, b)], None, None, cfg), TaskError("no features for one of the images"))
                continue
            group.append((a, b))
            if len(group) == cfg.group_pairs:
                yield _group_item(group, cache, specs, cfg)
                group = []
        if group:
            yield _group_item(group, cache, specs, cfg)


def run_match(store: Store, cfg: MatchConfig = MatchConfig(), workers: int | None = None,
              dask_address: str | None = None, progress: Progress = False, redo: bool = False) -> dict:
    """Match and verify every candidate pair not yet matched.

    Parameters
    ----------
    store : Store
    cfg : MatchConfig
    workers, dask_address
        Where pairs run (see :class:`index.executor.Executor`).
    progress : bool or callable
        A progress bar on stderr (moving per group of pairs), or a callback given the pairs
        finished (see :class:`index.stage.ProgressBar`).
    redo : bool
        Forget earlier matches (and their errors) first.

    Returns
    -------
    dict
        ``pairs`` attempted, ``verified``, ``errors``, ``skipped`` (already done), ``seconds``.
    """
    schema.ensure(store)
    t0 = time.perf_counter()
    if redo:
        with store.transaction():
            store.con.execute("DELETE FROM matches")
            store.con.execute("DELETE FROM match_errors")
    n_cand = store.count("candidate_pairs")
    todo = _todo_pairs(store)
    specs = camera_specs(read_image_table(store))
    with store.run("match", cfg) as run:
        counts = run.counts
        counts.update({"candidate_pairs": n_cand, "pairs": 0, "verified": 0, "errors": 0,
                       "skipped": n_cand - len(todo)})

        def write(done: list, failed: list) -> dict:
            rows, errors = [], []
            for item, err in failed:
                errors.extend((a, b, err.message) for a, b in item[0])
            for _, res in done:
                for a, b, r in res:
                    if isinstance(r, str):
                        errors.append((a, b, r))
                    else:
                        rows.append((a, b, r))
            _write_chunk(store, rows, errors, run.run_id)
            return {"pairs": len(rows) + len(errors), "verified": sum(1 for r in rows if r[2]["verified"]),
                    "errors": len(errors)}

        try:
            work = Chunks(_match_items(store, todo, specs, cfg), match_group, write, chunk=cfg.chunk_pairs, total=len(todo), unit="pair",
                          weight=lambda item: len(item[0]),
                          # a finished group's features go at once, not when its chunk is written
                          strip=lambda item: (item[0],))
            run_chunked(store, run, work, Execution(workers, dask_address, progress))
        finally:
            # with workers=1 the groups ran here: the memory goes back to the later stages
            WORKER_CACHE.clear()
        counts["seconds"] = round(time.perf_counter() - t0, 3)
    return dict(counts)


# --- readers -----------------------------------------------------------------------------------


# Chunks of a match stream between two hand-backs of DuckDB's cached blocks.
RELEASE_EVERY_CHUNKS = 4


def iter_matches(store: Store, verified_only: bool = True, with_inliers: bool = True, *, chunk_pairs: int,
                 image_ids=None):
    """:func:`read_matches` in chunks of ``chunk_pairs`` pairs (memory follows the chunk).

    Pairs come in ``(image_id_a, image_id_b)`` order, each chunk a dict like
    :func:`read_matches` returns; ``image_ids`` keeps the pairs with both images among them.
    Paged by key (the last pair seen), so each chunk is one indexed range read.
    """

    schema.ensure(store)
    cols = "image_id_a, image_id_b, n_putative, n_inliers, verified, model, config"
    if with_inliers:
        cols += ", inliers, geometry"
    where = ["verified"] if verified_only else []
    params: list = []
    if image_ids is not None:
        ids = [int(i) for i in image_ids]
        where.append("image_id_a IN (SELECT unnest(?::INTEGER[])) AND image_id_b IN (SELECT unnest(?::INTEGER[]))")
        params += [ids, ids]
    last = (-1, -1)
    n_chunks = 0
    while True:
        cond = " AND ".join([*where, "(image_id_a > ? OR (image_id_a = ? AND image_id_b > ?))"])
        rows = store.con.execute(f"SELECT {cols} FROM matches WHERE {cond} ORDER BY image_id_a, image_id_b "
                                 f"LIMIT {int(chunk_pairs)}", [*params, last[0], last[0], last[1]]).fetchnumpy()
        n = len(rows["image_id_a"])
        if n == 0:
            return
        out = _match_columns(rows, with_inliers)
        del rows
        n_chunks += 1
        if n_chunks % RELEASE_EVERY_CHUNKS == 0 or n < chunk_pairs:
            # the caller holds what it keeps; DuckDB's copies of the blocks would fill its cap
            # (a stream of the 49,743 verified pairs of 5,000 photos left 237 MB of them
            # behind; released after every chunk it took 3.6 s against 2.0)
            store.release_cache()
        store.let_readers_in()  # a waiting reader gets the file between two reads (index.dblock)
        yield out
        last = (int(out["image_id_a"][-1]), int(out["image_id_b"][-1]))
        if n < chunk_pairs:
            return


def read_matches(store: Store, verified_only: bool = True, with_inliers: bool = True,
                 image_ids=None) -> dict:
    """The ``matches`` table as numpy columns (ordered by pair).

    Parameters
    ----------
    image_ids : iterable of int, optional
        Only the pairs of two of these photos.

    Returns
    -------
    dict
        ``image_id_a``, ``image_id_b``, ``n_putative``, ``n_inliers`` (P,) int64, ``verified``
        (P,) bool, ``model``, ``config`` (P,) object and, with ``with_inliers``, ``inliers``:
        list of (K, 2) uint32 feature-index pairs, and ``geometry``: list of (3, 3) float64
        (E, F or H per ``model``) or None.
    """

    schema.ensure(store)
    cols = "image_id_a, image_id_b, n_putative, n_inliers, verified, model, config"
    if with_inliers:
        cols += ", inliers, geometry"
    cond, params = (["verified"] if verified_only else []), []
    if image_ids is not None:
        ids = [int(i) for i in image_ids]
        cond += ["image_id_a IN (SELECT unnest(?::INTEGER[]))", "image_id_b IN (SELECT unnest(?::INTEGER[]))"]
        params = [ids, ids]
    where = ("WHERE " + " AND ".join(cond)) if cond else ""
    rows = store.con.execute(f"SELECT {cols} FROM matches {where} ORDER BY image_id_a, image_id_b",
                             params).fetchnumpy()
    return _match_columns(rows, with_inliers)


def _match_columns(rows: dict, with_inliers: bool) -> dict:
    """``fetchnumpy`` rows of ``matches`` as the typed columns ``read_matches`` documents."""
    from index.store import decode_array

    out = {k: np.asarray(rows[k]).astype(np.int64) for k in ("image_id_a", "image_id_b", "n_putative", "n_inliers")}
    out["verified"] = np.asarray(rows["verified"], bool)
    out["model"] = np.asarray(rows["model"], object)
    out["config"] = np.asarray(rows["config"], object)
    if with_inliers:
        out["inliers"] = [decode_array(b, np.uint32, (2,)) for b in rows["inliers"]]
        out["geometry"] = [None if b is None else decode_array(b, np.float64, (3,)) for b in rows["geometry"]]
    return out
