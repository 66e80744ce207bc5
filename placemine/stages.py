"""Adapters from the pipeline's context to each package's ``run_<stage>``.

Each takes ``(store, ctx)`` where ``ctx`` carries the CLI's workers / Dask / progress settings
and returns the stage's counts. Stage configs are the packages' defaults; the per-stage commands
(`placemine extract`, `placemine match`, ...) expose every option.
"""

from __future__ import annotations

from index.store import Store


def _exec(ctx: dict) -> dict:
    return {"workers": ctx.get("workers"), "dask_address": ctx.get("dask_address")}


def stage_extract(store: Store, ctx: dict) -> dict:
    from index.features import ExtractConfig, run_extract

    return run_extract(store, ExtractConfig(), progress=ctx.get("progress", False), **_exec(ctx))


def stage_vocab(store: Store, ctx: dict) -> dict:
    from index.vocab import VocabConfig, run_vocab

    return run_vocab(store, VocabConfig(), progress=ctx.get("progress", False))


def stage_retrieve(store: Store, ctx: dict) -> dict:
    from index.pairs import run_retrieve
    from index.retrieval import RetrieveConfig

    return run_retrieve(store, RetrieveConfig(), progress=ctx.get("progress", False))


def stage_match(store: Store, ctx: dict) -> dict:
    from sfm.match import MatchConfig, run_match

    return run_match(store, MatchConfig(), progress=ctx.get("progress", False), **_exec(ctx))


def stage_tracks(store: Store, ctx: dict) -> dict:
    from sfm.tracks import TrackConfig, run_tracks

    return run_tracks(store, TrackConfig())


def stage_reconstruct(store: Store, ctx: dict) -> dict:
    from sfm.reconstruct import ReconstructConfig, run_reconstruct

    return run_reconstruct(store, ReconstructConfig(), progress=ctx.get("progress", False), **_exec(ctx))


def stage_describe(store: Store, ctx: dict) -> dict:
    from geoloc.stages import DescribeConfig, run_describe

    return run_describe(store, DescribeConfig(), **_exec(ctx))
