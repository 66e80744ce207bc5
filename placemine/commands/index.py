"""`placemine extract`, `placemine vocab`, `placemine retrieve`: features, vocabulary, match graph."""

from __future__ import annotations

import click

from placemine.commands.common import (
    dask_option,
    db_option,
    emit,
    is_tty,
    json_option,
    key_value_lines,
    open_db,
    workers_option,
)


def register(cli: click.Group) -> None:
    @cli.command("extract")
    @db_option
    @click.option("--max-image-size", type=click.IntRange(min=16), default=1600, show_default=True,
                  help="Downscale photos so the longer side is at most this many pixels.")
    @click.option("--max-features", type=click.IntRange(min=1), default=8192, show_default=True,
                  help="Keypoints kept per photo (strongest first).")
    @click.option("--extractor", type=click.Choice(["opencv-sift", "pycolmap-sift"]), default="opencv-sift",
                  show_default=True, help="SIFT implementation.")
    @click.option("--chunk", "chunk_images", type=click.IntRange(min=1), default=64, show_default=True,
                  help="Photos per committed chunk.")
    @workers_option
    @dask_option
    @json_option
    def extract(db_path, max_image_size, max_features, extractor, chunk_images, workers, dask_address,
                as_json):
        """Extract SIFT features of every ingested photo not done yet (resumable)."""
        from index.features import ExtractConfig, run_extract

        with open_db(db_path, must_exist=True) as store:
            if store.count("images") == 0:
                raise click.ClickException(f"no photos in {db_path} (run `placemine ingest PHOTOS` first)")
            cfg = ExtractConfig(max_image_size=max_image_size, max_features=max_features,
                                extractor=extractor, chunk_images=chunk_images)
            counts = run_extract(store, cfg, workers=workers, dask_address=dask_address,
                                 progress=is_tty() and not as_json)
        emit(counts, as_json, key_value_lines)

    @cli.command("vocab")
    @db_option
    @click.option("--words", "n_words", type=click.IntRange(min=2, max=2**20), default=None,
                  help="Vocabulary size (default: from the collection size, 2^12..2^20).")
    @click.option("--max-train", type=click.IntRange(min=100), default=1_000_000, show_default=True,
                  help="Descriptors sampled for k-means.")
    @click.option("--points-per-word", type=click.IntRange(min=1), default=256, show_default=True,
                  help="k-means trains on at most this many sampled descriptors per word.")
    @click.option("--iterations", "n_iter", type=click.IntRange(min=1), default=20, show_default=True,
                  help="k-means iterations.")
    @click.option("--method", type=click.Choice(["auto", "flat", "akm", "two-level"]), default="auto",
                  show_default=True,
                  help="k-means: exact (flat), approximate with an IVF/HNSW assignment index (akm, "
                       "Philbin et al. 2007) or two-level; auto = akm from 2,048 words.")
    @click.option("--akm-index", type=click.Choice(["ivf", "hnsw"]), default="ivf", show_default=True,
                  help="Assignment index of the approximate k-means iterations.")
    @click.option("--index", "index_kind", type=click.Choice(["auto", "flat", "hnsw"]), default="auto",
                  show_default=True, help="faiss index used to assign words.")
    @click.option("--seed", type=int, default=0, show_default=True)
    @workers_option
    @dask_option
    @json_option
    def vocab(db_path, n_words, max_train, points_per_word, n_iter, method, akm_index, index_kind, seed,
              workers, dask_address, as_json):
        """Build the visual vocabulary (faiss k-means on RootSIFT descriptors)."""
        from index.vocab import VocabConfig, run_vocab

        with open_db(db_path, must_exist=True) as store:
            if store.count("features") == 0:
                raise click.ClickException(f"no features in {db_path} (run `placemine extract` first)")
            if workers:
                import faiss

                faiss.omp_set_num_threads(workers)
            try:
                counts = run_vocab(store, VocabConfig(n_words=n_words, max_train=max_train,
                                                      points_per_word=points_per_word, n_iter=n_iter,
                                                      seed=seed, index_kind=index_kind, method=method,
                                                      akm_index=akm_index))
            except ValueError as e:
                raise click.ClickException(str(e)) from None
        emit(counts, as_json, key_value_lines)

    @cli.command("retrieve")
    @db_option
    @click.option("-k", "--k", "k", type=click.IntRange(min=1), default=20, show_default=True,
                  help="Match-graph budget in pairs per photo (with --selection topk: each photo's "
                       "top-k neighbours).")
    @click.option("--mode", type=click.Choice(["retrieval", "exhaustive"]), default="retrieval",
                  show_default=True, help="exhaustive: every pair (small collections, reference).")
    @click.option("--selection", type=click.Choice(["budget", "topk"]), default="budget", show_default=True,
                  help="budget: choose k x photos pairs from longer lists (verified first, then "
                       "2-hop); topk: the union of every photo's top-k list.")
    @click.option("--list-k", type=click.IntRange(min=1), default=None,
                  help="Neighbours retrieved per photo for the budgeted selection [default: 2k].")
    @click.option("--min-pairs-per-image", type=click.IntRange(min=0), default=5, show_default=True,
                  help="Best pairs every photo keeps, whatever the global selection.")
    @click.option("--no-expand", is_flag=True, help="No 2-hop pairs (A~B, B~C verified -> A~C).")
    @click.option("--shortlist", type=click.IntRange(min=1), default=100, show_default=True,
                  help="Photos re-ranked by the spatial check per query.")
    @click.option("--no-spatial", is_flag=True, help="Skip spatial re-ranking.")
    @click.option("--max-pairs-per-image", type=click.FloatRange(min=0, min_open=True), default=None,
                  help="Pair budget per photo on average; replaces k as the budget (with "
                       "--selection topk it cuts the merged lists).")
    @click.option("--query-expansion", is_flag=True, help="Average query expansion.")
    @workers_option
    @dask_option
    @json_option
    def retrieve(db_path, k, mode, selection, list_k, min_pairs_per_image, no_expand, shortlist, no_spatial,
                 max_pairs_per_image, query_expansion, workers, dask_address, as_json):
        """Bag of words, tf-idf inverted file and the budgeted match graph -> candidate_pairs."""
        from index.pairs import run_retrieve
        from index.retrieval import RetrieveConfig

        with open_db(db_path, must_exist=True) as store:
            if store.count("features") == 0:
                raise click.ClickException(f"no features in {db_path} (run `placemine extract` first)")
            cfg = RetrieveConfig(k=k, mode=mode, shortlist=shortlist, spatial=not no_spatial,
                                 query_expansion=query_expansion, max_pairs_per_image=max_pairs_per_image,
                                 selection=selection, list_k=list_k,
                                 min_pairs_per_image=min(min_pairs_per_image, k), expand=not no_expand)
            try:
                counts = run_retrieve(store, cfg, progress=is_tty() and not as_json)
            except LookupError as e:
                raise click.ClickException(str(e).strip("'\"")) from None
        emit(counts, as_json, key_value_lines)
