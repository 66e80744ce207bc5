"""The vocabulary stage (`placemine vocab`): train, store, read back, and the drift test.

:func:`run_vocab` trains a :class:`index.vocabulary.Vocabulary` on a sample of the collection's
descriptors (:mod:`index.vocab_sample`) with the settings of
:class:`index.vocab_settings.VocabConfig`, or keeps the stored one when it passes the drift test
(:func:`vocabulary_drift`). The vocabulary persists to the ``vocabularies`` / ``vocab_words``
tables, never to a pickle, with its assignment index (``vocabularies.assign_index``): a query's
words are exactly the ones its database twin got, also after a rerun adds photos.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from index.hamming import HammingEmbedding, read_embedding, save_embedding
from index.store import Store
from index.vocab_assign import DIM, graph_from_bytes, index_vectors
from index.vocab_sample import MAX_DRIFT_SAMPLE, sample_descriptors, split_holdout
from index.vocab_settings import VocabConfig, default_n_words, resolve_method
from index.vocabulary import Vocabulary

if TYPE_CHECKING:  # the stage runner (and its process pool) only for run_vocab
    from index.stage import Progress


class TrainingBaseline(NamedTuple):
    """What the drift test compares a grown collection with (:func:`vocabulary_drift`)."""

    n_images: int | None  # photos of the collection the vocabulary was trained on
    n_descriptors: int | None  # and their descriptors
    quant_error: float | None  # mean squared distance of held-out descriptors to their word


def save_vocabulary(store: Store, vocab: Vocabulary, run_id: int | None = None,
                    baseline: TrainingBaseline | None = None, settings_hash: str | None = None) -> None:
    """Replace the stored vocabulary (and everything assigned with the old one).

    ``baseline`` is the drift test's (none: unknown); ``settings_hash`` is
    :meth:`VocabConfig.settings_hash`.
    """
    import pyarrow as pa

    n_images, n_descriptors, quant_error = baseline or TrainingBaseline(None, None, None)
    k = len(vocab.centroids_)
    flat = pa.array(vocab.centroids_.reshape(-1), pa.float32())
    cents = pa.FixedSizeListArray.from_arrays(flat, DIM)
    q = None if quant_error is None or not math.isfinite(quant_error) else float(quant_error)
    with store.transaction():
        # Word ids of the old vocabulary mean nothing in the new one.
        for t in ("vocab_words", "vocabularies", "feature_words", "postings", "idf", "bow_images", "inverted_file",
                  "he_projection", "he_thresholds"):
            store.con.execute(f"DELETE FROM {t}").fetchall()
        store.con.execute(
            "INSERT INTO vocabularies (vocab_id, n_words, dim, descriptor, index_kind, n_train, n_iter, "
            "seed, inertia, run_id, n_images, n_descriptors, quant_error, settings_hash, assign_index) "
            "VALUES (1, ?, ?, 'rootsift', ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            [k, DIM, vocab.index_kind_, vocab.n_train_, vocab.n_iter, vocab.seed,
             None if math.isnan(vocab.inertia_) else vocab.inertia_, run_id, n_images, n_descriptors, q,
             settings_hash, vocab.graph_bytes().tobytes()]).fetchall()
        store.insert_arrow("vocab_words", pa.table({
            "word_id": pa.array(np.arange(k, dtype=np.int32)), "centroid": cents}))
        if getattr(vocab, "he_", None) is not None:
            save_embedding(store, vocab.he_)


def has_vocabulary(store: Store) -> bool:
    return store.count("vocabularies") > 0


def _has_graph_column(store: Store) -> bool:
    return bool(store.con.execute(
        "SELECT count(*) FROM duckdb_columns() WHERE table_name = 'vocabularies' AND column_name = 'assign_index' "
        "AND database_name = current_database()").fetchall()[0][0])


def store_graph(store: Store, vocab: Vocabulary) -> bool:
    """Store the vocabulary's HNSW graph when the database has none yet (a vocabulary saved
    before schema v7); True when it was written."""
    if store.con.execute("SELECT count(*) FROM vocabularies WHERE vocab_id = 1 AND assign_index IS NULL"
                         ).fetchall()[0][0] == 0:
        return False
    with store.transaction():
        store.con.execute("UPDATE vocabularies SET assign_index = ? WHERE vocab_id = 1",
                          [vocab.graph_bytes().tobytes()]).fetchall()
    return True


def use_stored_graph(store: Store, vocab: Vocabulary) -> str | None:
    """Make ``vocab``'s assignment graph (:meth:`Vocabulary.predict_fast`) the stored one
    before it assigns collection photos, so every photo of the collection, whenever it was
    added, and every query get their words from one graph.

    The stored graph is adopted when it is a graph of ``vocab``'s own centroids; a database
    whose vocabulary has no stored graph (saved before schema v7) gets ``vocab``'s.

    Returns
    -------
    str or None
        ``'adopted'``, ``'stored'``, or None (no stored vocabulary, or another one than
        ``vocab``: nothing changed).
    """
    if not _has_graph_column(store):
        return None
    rows = store.con.execute("SELECT n_words, assign_index IS NULL FROM vocabularies WHERE vocab_id = 1"
                             ).fetchall()
    if not rows or rows[0][0] != len(vocab.centroids_):
        return None
    if rows[0][1]:
        if not store_graph(store, vocab):
            return None
        vocab._graph_is_stored = True
        return "stored"
    if getattr(vocab, "_graph_is_stored", False):
        # read back with the vocabulary (read_vocabulary): a second copy of the graph and
        # its centroids would cost ~0.8 GB at 2^20 words
        return "adopted"
    g = graph_from_bytes(store.con.execute("SELECT assign_index FROM vocabularies WHERE vocab_id = 1"
                                           ).fetchall()[0][0])
    if g is None or g.ntotal != len(vocab.centroids_) or not np.array_equal(
            index_vectors(g), vocab.centroids_):
        return None
    vocab._adopt_graph(g)
    vocab._graph_is_stored = True
    return "adopted"


def read_vocabulary(store: Store) -> Vocabulary:
    """The stored vocabulary, fitted (assignment index rebuilt).

    Raises
    ------
    LookupError
        When no vocabulary was built (run `placemine vocab`).
    """
    # a database opened read-only before schema v7 has no stored graph (built on use)
    graph_col = "assign_index" if _has_graph_column(store) else "NULL"
    rows = store.con.execute(
        f"SELECT n_words, index_kind, n_iter, seed, n_train, inertia, {graph_col} FROM vocabularies "
        "WHERE vocab_id = 1").fetchall()
    row = rows[0] if rows else None
    if row is None:
        raise LookupError("no vocabulary in the database (run `placemine vocab` first)")
    g = graph_from_bytes(row[6]) if row[6] is not None else None
    if g is not None and g.ntotal == row[0]:
        # the index stores the centroids themselves (float32, exact): no second read
        cents = index_vectors(g)
    else:
        cents = store.query_matrix("SELECT centroid FROM vocab_words ORDER BY word_id").reshape(-1, DIM)
    if len(cents) != row[0]:
        raise LookupError(f"vocabulary is incomplete ({len(cents)} of {row[0]} words)")
    v = Vocabulary.from_centroids(cents, graph=g, cfg=VocabConfig(index_kind=row[1], n_iter=row[2], seed=row[3]))
    v._graph_is_stored = g is not None and getattr(v, "_graph", None) is g  # see use_stored_graph
    v.n_train_ = int(row[4])
    v.inertia_ = float("nan") if row[5] is None else float(row[5])
    v.he_ = read_embedding(store)  # None for a vocabulary built before the embedding existed
    return v


def _collection_size(store: Store) -> tuple[int, int]:
    """(photos with features, their descriptors)."""
    n, d = store.con.execute("SELECT count(*), coalesce(sum(n_features), 0) FROM features").fetchall()[0]
    return int(n), int(d)


def vocabulary_drift(store: Store, vocab: Vocabulary, cfg: VocabConfig = VocabConfig()) -> dict:
    """Whether the stored vocabulary still serves the collection (the drift test).

    The vocabulary is kept unless one of these holds (checked in this order):

    1. it was built with other settings (:meth:`VocabConfig.settings_hash`);
    2. the collection has more than ``cfg.retrain_growth`` times the photos it was trained
       on (the default word count grows with the collection, and a vocabulary fitted to a
       small part of it under-describes the rest);
    3. the photos not yet assigned to words (new since it was trained) have descriptors
       farther from their words than descriptors it was not fitted to but drawn from its
       own training photos: the mean squared RootSIFT distance to the nearest word of a
       sample of the new photos' descriptors (up to 50,000) over the stored
       ``quant_error`` (the same measure on descriptors held out of k-means) exceeds
       ``cfg.retrain_drift``. New photos of the places it was trained on score about 1;
       photos of a different kind of scene (new textures, another city) score higher.

    Returns
    -------
    dict
        ``retrain`` (None, or the reason as a short phrase), ``new_photos``, ``growth``
        (photos now / photos at training), ``drift`` (the distance ratio; None when no new
        photo or no baseline).
    """
    row = store.con.execute("SELECT n_images, quant_error, settings_hash FROM vocabularies WHERE vocab_id = 1"
                            ).fetchall()[0]
    n_trained, base, settings = row
    n_now, _ = _collection_size(store)
    new_ids = store.query_df("SELECT image_id FROM features WHERE n_features > 0 AND image_id NOT IN "
                             "(SELECT image_id FROM feature_words) ORDER BY image_id")["image_id"]
    out = {"retrain": None, "new_photos": int(len(new_ids)), "growth": None, "drift": None}
    if settings is not None and settings != cfg.settings_hash():
        out["retrain"] = "settings changed"
        return out
    if n_trained is None:  # a vocabulary from before schema v6: what it was trained on is unknown
        n_trained = store.count("feature_words")
    if n_trained:
        out["growth"] = round(n_now / n_trained, 3)
        if n_now > cfg.retrain_growth * n_trained:
            out["retrain"] = f"collection grew {out['growth']:g}x"
            return out
    if len(new_ids) and base:
        X = sample_descriptors(store, MAX_DRIFT_SAMPLE, cfg.seed, image_ids=new_ids)
        err = vocab.quantization_error(X)
        if math.isfinite(err):
            out["drift"] = round(err / float(base), 4)
            if out["drift"] > cfg.retrain_drift:
                out["retrain"] = f"new photos drift {out['drift']:g}x"
    return out


def run_vocab(store: Store, cfg: VocabConfig = VocabConfig(), progress: Progress = True) -> dict:
    """Build the vocabulary from a sample of the collection's descriptors and store it, or keep
    the stored one when it passes the drift test (:func:`vocabulary_drift`).

    ``progress`` (a bar on stderr, or a callback; see :class:`index.stage.ProgressBar`) moves
    per image sampled, then per k-means iteration.

    Returns
    -------
    dict
        ``n_words``, ``n_train``, ``index_kind``, ``method``, ``quant_error``, and the seconds
        spent sampling descriptors, in k-means, and in all (wall); when the stored vocabulary
        is kept, ``reused`` True, ``new_photos``, ``growth`` and ``drift`` instead of the
        training figures (``retrain_reason`` says why a stored one was rebuilt).
    """
    from index.stage import ProgressBar

    with store.run("vocab", cfg) as run:
        t0 = time.perf_counter()
        n_images, total = _collection_size(store)
        if total < 2:
            raise ValueError("too few descriptors for a vocabulary (run `placemine extract` first)")
        if has_vocabulary(store) and not cfg.rebuild:
            old = read_vocabulary(store)
            d = vocabulary_drift(store, old, cfg)
            if d["retrain"] is None:
                if store_graph(store, old):
                    run.counts["graph_stored"] = True
                run.counts.update({"reused": True, "n_words": len(old.centroids_), "n_train": old.n_train_,
                                   "index_kind": old.index_kind_, **{k: v for k, v in d.items() if k != "retrain"},
                                   "retrain_drift": cfg.retrain_drift, "retrain_growth": cfg.retrain_growth,
                                   "seconds": round(time.perf_counter() - t0, 3)})
                return dict(run.counts)
            run.counts["retrain_reason"] = d["retrain"]
        k = cfg.n_words or default_n_words(total, cfg.max_train)
        with ProgressBar(progress, n_images, "vocab: sample", "img") as bar:
            X = sample_descriptors(store, min(cfg.max_train, k * cfg.points_per_word), cfg.seed,
                                   progress=bar.update)
        k = min(k, len(X))
        X, held_out = split_holdout(X, k, cfg.seed)
        t1 = time.perf_counter()
        vocab = Vocabulary(k, cfg)
        # the two-level method trains in faiss' own helper, which reports nothing
        n_steps = cfg.n_iter if resolve_method(cfg.method, k) != "two-level" else None
        # minutes without touching the database: readers get it meanwhile
        with store.released(), ProgressBar(progress, n_steps, f"vocab: k-means {k} words", "iter") as bar:
            vocab.fit(X, progress=bar.update)
            # the Hamming embedding learns its per-word medians on the same training sample
            vocab.he_ = HammingEmbedding(seed=cfg.seed).fit(X, vocab.predict_approx(X), k)
            t2 = time.perf_counter()
            quant = vocab.quantization_error(held_out) if len(held_out) else None
        save_vocabulary(store, vocab, run.run_id, TrainingBaseline(n_images, total, quant),
                        settings_hash=cfg.settings_hash())
        run.counts.update({"n_words": k, "n_train": int(len(X)), "index_kind": vocab.index_kind_,
                           "method": vocab.method_, "quant_error": None if quant is None else round(quant, 6),
                           "sample_seconds": round(t1 - t0, 3),
                           "fit_seconds": round(t2 - t1, 3), "seconds": round(time.perf_counter() - t0, 3)})
    return dict(run.counts)
