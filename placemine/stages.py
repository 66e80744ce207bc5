"""The pipeline's adapters: each registered stage's ``run`` (see :mod:`placemine.registry`).

Each is ``stage_<name>(store, cfg, ctx) -> counts``: ``cfg`` is the stage's config (the
registry's config class; its defaults unless ``placemine index`` forwarded settings), ``ctx``
a :class:`placemine.registry.StageContext` (the photos folder, workers / Dask, progress). They
call the package's ``run_<stage>`` and add what the pipeline decides across packages (a small
collection matched exhaustively, the camera positions geoloc calibrates with).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from index.readers import count_images
from index.store import Store
from placemine.registry import StageContext

if TYPE_CHECKING:
    from geoloc.stages import DescribeConfig
    from index.features import ExtractConfig
    from index.ingest import IngestConfig
    from index.pairs import PairsConfig
    from index.vocab_settings import VocabConfig
    from sfm.match import MatchConfig
    from sfm.reconstruct import ReconstructConfig
    from sfm.tracks import TrackConfig
    from summarize.stage import SummarizeConfig


class NoPhotosError(Exception):
    """`placemine index FOLDER` found no photo to work on."""


def no_photos_message(folder: str) -> str:
    """What `placemine index` says of a folder without photos (before or after ingesting it)."""
    return f"no photos found in {folder} (JPEG, PNG, TIFF or WebP files, searched recursively)"


def _exec(ctx: StageContext) -> dict[str, Any]:
    return {"workers": ctx.workers, "dask_address": ctx.dask_address}


def stage_ingest(store: Store, cfg: IngestConfig, ctx: StageContext) -> dict:
    from index.ingest import run_ingest

    if ctx.photos is None:
        return {"skipped": "no folder given"}
    s = run_ingest(store, ctx.photos, cfg, progress=ctx.progress, **_exec(ctx))
    d = s.as_dict()
    if d["found"] == 0 and count_images(store) == 0:
        # Stop here with the reason, not two stages later with "too few descriptors".
        raise NoPhotosError(no_photos_message(ctx.photos))
    out = {k: d[k] for k in ("found", "new_images", "duplicates", "errors", "unreadable_folders",
                             "images_per_s")}
    if d.get("gps_csv"):
        out["gps_csv"] = d["gps_csv"]
    if d.get("tags_csv"):
        out["tagged"] = d["tags_csv"]["applied"]
    return out


def stage_extract(store: Store, cfg: ExtractConfig, ctx: StageContext) -> dict:
    from index.features import run_extract

    return run_extract(store, cfg, progress=ctx.progress, **_exec(ctx))


def stage_vocab(store: Store, cfg: VocabConfig, ctx: StageContext) -> dict:
    from index.executor import coordinator_threads
    from index.search import SMALL_COLLECTION_PHOTOS, small_collection
    from index.vocab import run_vocab

    # a small collection is matched exhaustively and searched photo by photo (index.retrieval)
    n = small_collection(store)
    if n is not None:
        from placemine.wording import count

        return {"skipped": f"{count(n, 'photo')}, matched exhaustively (a vocabulary pays off above "
                           f"{SMALL_COLLECTION_PHOTOS})"}
    with coordinator_threads(ctx.workers):
        return run_vocab(store, cfg, progress=ctx.progress)


def stage_retrieve(store: Store, cfg: PairsConfig, ctx: StageContext) -> dict:
    import dataclasses

    from index.pairs import run_retrieve
    from index.search import small_collection

    if small_collection(store) is not None and cfg.mode == "retrieval":
        cfg = dataclasses.replace(cfg, mode="exhaustive")
    # queries run in local worker processes (a Dask cluster's workers could not read the
    # coordinator's feature arena: with --dask they run here)
    workers = 1 if ctx.dask_address else ctx.workers
    return run_retrieve(store, cfg, progress=ctx.progress, workers=workers)


def stage_match(store: Store, cfg: MatchConfig, ctx: StageContext) -> dict:
    from sfm.match import run_match

    return run_match(store, cfg, progress=ctx.progress, **_exec(ctx))


def stage_tracks(store: Store, cfg: TrackConfig, ctx: StageContext) -> dict:
    from sfm.tracks import run_tracks

    return run_tracks(store, cfg)


def stage_reconstruct(store: Store, cfg: ReconstructConfig, ctx: StageContext) -> dict:
    from sfm.reconstruct import run_reconstruct

    return run_reconstruct(store, cfg, progress=ctx.progress, **_exec(ctx))


def stage_related(store: Store, cfg, ctx: StageContext) -> dict:
    from sfm.views import run_related

    return run_related(store, cfg)


def stage_orbits(store: Store, cfg, ctx: StageContext) -> dict:
    from summarize.orbits import run_orbits

    return run_orbits(store, cfg)


def stage_summarize(store: Store, cfg: SummarizeConfig, ctx: StageContext) -> dict:
    from summarize.stage import run_summarize

    s = run_summarize(store, cfg, progress=ctx.progress)
    return {k: s[k] for k in ("places", "places_done", "canonical_views", "geo_clusters")}


def stage_describe(store: Store, cfg: DescribeConfig, ctx: StageContext) -> dict:
    from geoloc.stages import run_describe, store_calibration
    from placemine.wiring import geoloc_inputs

    res = run_describe(store, cfg, progress=ctx.progress, **_exec(ctx))
    # geolocate / query then read the uncertainty calibration instead of computing it per start
    res.update(store_calibration(store, run_id=res.get("run_id"), **geoloc_inputs(store)))
    return res
