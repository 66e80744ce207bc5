"""Fixtures of the index package's tests."""

from __future__ import annotations

import pytest

from tests.conftest import hold_out_one_per_place


@pytest.fixture(scope="package")
def retrieval_db(synth_small, tmp_path_factory):
    """synth_small minus one held-out photo per place, extracted, with a vocabulary, words and
    the inverted file: ``(database path (closed; copy it before writing), {place: held-out photo})``."""
    from index.features import ExtractConfig, run_extract
    from index.ingest import run_ingest
    from index.pairs import PairsConfig, run_retrieve
    from index.retrieval import RetrieveConfig
    from index.store import Store
    from index.vocab import run_vocab
    from index.vocab_settings import VocabConfig

    root = tmp_path_factory.mktemp("retrieval_db") / "images"
    held = hold_out_one_per_place(synth_small / "images", root)
    db = root.parent / "db.duckdb"
    with Store(db) as store:
        run_ingest(store, root)
        run_extract(store, ExtractConfig(max_image_size=480, max_features=1500), workers=1, progress=False)
        run_vocab(store, VocabConfig(n_words=256))
        run_retrieve(store, PairsConfig(k=5, retrieval=RetrieveConfig(shortlist=30)), progress=False)
    return db, held
