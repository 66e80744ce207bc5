"""`placemine extract`, `placemine vocab`, `placemine retrieve`: features, vocabulary, match graph.

Every stage setting is an option generated from the stage's config dataclass
(:mod:`placemine.commands.options`).
"""

from __future__ import annotations

import click

from index.bow import BowConfig
from index.executor import coordinator_threads
from index.pairs import PairsConfig
from index.readers import count_images
from index.retrieval import RetrieveConfig
from placemine.commands.common import (
    check_needs,
    dask_option,
    db_option,
    emit,
    is_tty,
    json_option,
    key_value_lines,
    open_db,
    workers_option,
)
from placemine.commands.options import make_config, stage_config, stage_options
from placemine.registry import get_stage

EXTRACT, VOCAB, RETRIEVE = get_stage("extract"), get_stage("vocab"), get_stage("retrieve")


def register(cli: click.Group) -> None:
    @cli.command("extract")
    @db_option
    @stage_options(EXTRACT)
    @workers_option
    @dask_option
    @json_option
    def extract(db_path, workers, dask_address, as_json, **opts):
        """Extract SIFT features of every ingested photo not done yet (resumable)."""
        from index.features import run_extract

        with open_db(db_path, must_exist=True) as store:
            if count_images(store) == 0:
                raise click.ClickException(f"no photos in {db_path} (run `placemine ingest PHOTOS` first)")
            cfg = stage_config(EXTRACT, opts)
            counts = run_extract(store, cfg, workers=workers, dask_address=dask_address,
                                 progress=is_tty() and not as_json)
        emit(counts, as_json, key_value_lines)

    @cli.command("vocab")
    @db_option
    @stage_options(VOCAB)
    @workers_option
    @dask_option
    @json_option
    def vocab(db_path, workers, dask_address, as_json, **opts):
        """Build the visual vocabulary (faiss k-means on RootSIFT descriptors)."""
        from index.vocab import run_vocab

        cfg = stage_config(VOCAB, opts)
        with open_db(db_path, must_exist=True) as store:
            check_needs(store, VOCAB, db_path)
            try:
                with coordinator_threads(workers):
                    counts = run_vocab(store, cfg, progress=is_tty() and not as_json)
            except ValueError as e:
                raise click.ClickException(str(e)) from None
        emit(counts, as_json, key_value_lines)

    @cli.command("retrieve")
    @db_option
    @stage_options(RETRIEVE)
    @workers_option
    @dask_option
    @json_option
    def retrieve(db_path, workers, dask_address, as_json, **opts):
        """Bag of words, tf-idf inverted file and the budgeted match graph -> candidate_pairs."""
        from index.pairs import run_retrieve

        cfg = stage_config(RETRIEVE, opts)
        with open_db(db_path, must_exist=True) as store:
            check_needs(store, RETRIEVE, db_path)
            try:
                # the re-rank's workers read a local copy of the features: with --dask, here
                counts = run_retrieve(store, cfg, progress=is_tty() and not as_json,
                                      workers=1 if dask_address else workers)
            except LookupError as e:
                raise click.ClickException(str(e).strip("'\"")) from None
        emit(counts, as_json, key_value_lines)


def pairs_config(opts: dict, prefix: str = "") -> PairsConfig:
    """:class:`PairsConfig` (with its bow and retrieval parts) from the generated options (the
    retrieve stage's ``build`` in :mod:`placemine.registry`: bow's chunk is the stage's, and a
    photo keeps at most ``k`` best pairs)."""
    k = opts.get(f"{prefix}k", PairsConfig.k)
    bow = make_config(BowConfig, opts, prefix=f"{prefix}bow__", chunk_images=opts.get(f"{prefix}chunk_images",
                                                                                      BowConfig.chunk_images))
    retrieval = make_config(RetrieveConfig, opts, prefix=f"{prefix}retrieval__")
    minimum = opts.pop(f"{prefix}min_pairs_per_image", PairsConfig.min_pairs_per_image)
    return make_config(PairsConfig, opts, prefix=prefix, bow=bow, retrieval=retrieval,
                       min_pairs_per_image=min(minimum, k))
