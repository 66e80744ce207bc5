"""Adapters from the pipeline's context to each package's ``run_<stage>``.

Each takes ``(store, ctx)`` where ``ctx`` carries the CLI's workers / Dask / progress settings
and ``configs`` (stage name -> config; the package's default when absent) and returns the
stage's counts. `placemine index` forwards a few settings; the per-stage commands
(`placemine extract`, `placemine match`, ...) expose every option.
"""

from __future__ import annotations

from index.store import Store


def _cfg(ctx: dict, stage: str, default):
    return (ctx.get("configs") or {}).get(stage) or default()


def _exec(ctx: dict) -> dict:
    return {"workers": ctx.get("workers"), "dask_address": ctx.get("dask_address")}


def stage_extract(store: Store, ctx: dict) -> dict:
    from index.features import ExtractConfig, run_extract

    return run_extract(store, _cfg(ctx, "extract", ExtractConfig), progress=ctx.get("progress", False), **_exec(ctx))


# Collections of at most this many photos are matched exhaustively and get no vocabulary
# until they grow past it. At the default k = 20 pairs per photo the retrieval budget
# floor(k * n) covers all n (n - 1) / 2 pairs up to n = 2k + 1 = 41, so retrieval cannot prune
# there at all, and the vocabulary costs more than the pairs it would save a little above
# (bench/small_collections.py measures both sides; bench/README.md has the figures).
SMALL_COLLECTION_PHOTOS = 41


def small_collection(store: Store) -> int | None:
    """The number of photos with features when the collection is small enough to match
    exhaustively without a vocabulary (see ``SMALL_COLLECTION_PHOTOS``), else None."""
    n = int(store.con.execute("SELECT count(*) FROM features").fetchall()[0][0])
    return n if n <= SMALL_COLLECTION_PHOTOS else None


def stage_vocab(store: Store, ctx: dict) -> dict:
    from index.executor import coordinator_threads
    from index.vocab import VocabConfig, run_vocab

    n = small_collection(store)
    if n is not None:
        return {"skipped": f"{n} photos, matched exhaustively (a vocabulary pays off above "
                           f"{SMALL_COLLECTION_PHOTOS})"}
    with coordinator_threads(ctx.get("workers")):
        return run_vocab(store, _cfg(ctx, "vocab", VocabConfig), progress=ctx.get("progress", False))


def stage_retrieve(store: Store, ctx: dict) -> dict:
    import dataclasses

    from index.pairs import PairsConfig, run_retrieve

    cfg = _cfg(ctx, "retrieve", PairsConfig)
    if small_collection(store) is not None and cfg.mode == "retrieval":
        cfg = dataclasses.replace(cfg, mode="exhaustive")
    # queries run in local worker processes (a Dask cluster's workers could not read the
    # coordinator's feature arena: with --dask they run here)
    workers = 1 if ctx.get("dask_address") else ctx.get("workers")
    return run_retrieve(store, cfg, progress=ctx.get("progress", False), workers=workers)


def stage_match(store: Store, ctx: dict) -> dict:
    from sfm.match import MatchConfig, run_match

    return run_match(store, _cfg(ctx, "match", MatchConfig), progress=ctx.get("progress", False), **_exec(ctx))


def stage_tracks(store: Store, ctx: dict) -> dict:
    from sfm.tracks import TrackConfig, run_tracks

    return run_tracks(store, _cfg(ctx, "tracks", TrackConfig))


def stage_reconstruct(store: Store, ctx: dict) -> dict:
    from sfm.reconstruct import ReconstructConfig, run_reconstruct

    return run_reconstruct(store, _cfg(ctx, "reconstruct", ReconstructConfig), progress=ctx.get("progress", False), **_exec(ctx))


def stage_summarize(store: Store, ctx: dict) -> dict:
    from summarize.stage import SummarizeConfig, run_summarize

    s = run_summarize(store, _cfg(ctx, "summarize", SummarizeConfig), progress=ctx.get("progress", False))
    return {k: s[k] for k in ("places", "places_done", "canonical_views", "geo_clusters")}


def stage_describe(store: Store, ctx: dict) -> dict:
    from geoloc.stages import DescribeConfig, run_describe, store_calibration
    from sfm import read_camera_geopositions

    res = run_describe(store, _cfg(ctx, "describe", DescribeConfig), progress=ctx.get("progress", False),
                       **_exec(ctx))
    # geolocate / query then read the uncertainty calibration instead of computing it per start
    res.update(store_calibration(store, extra_positions=read_camera_geopositions(store), run_id=res.get("run_id")))
    return res
