"""The query-time arrays of a collection in flat files beside its database, read by memory map.

A query (``placemine query``, ``placemine similar``) needs the vocabulary's assignment index,
its Hamming embedding, the inverted file and the keypoints, words and signatures of the ~100
photos it re-ranks. From DuckDB these cost a one-photo query most of its index load: BLOBs
fetched and copied, faiss' index deserialized and its lists regrouped (:class:`WordLists`),
every shortlisted photo's arrays decoded (0.47 s of CPU on a 1,000-photo collection). Here they
are ``.npy`` files, mapped rather than read (the pages a query touches are the ones loaded),
and the photos' arrays a :class:`index.feature_source.FeatureArena`.

The folder ``<database>.query/`` holds a copy of what the database holds: nothing is lost
without it, and it is rebuilt when stale. Its key (:func:`index_version`) is a digest of the
runs of the stages that write the tables it copies (``extract``, ``vocab``, ``retrieve``: every
write to them happens inside one of their runs), the index schema version and the tables'
sizes; a run of any of them (even one still running or interrupted) changes it. A query
opens the folder only when its key is the database's, and builds it when missing or stale if
it can write beside the database and no cached stage is running (:func:`query_arrays`);
``placemine index`` builds it at its end.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np

from index.store import Store

# Bump when the files change shape: an older folder is then stale.
CACHE_FORMAT = 1
# the stages whose runs write what the folder copies (features' keypoints; the vocabulary, its
# assignment index and embedding; words, signatures, idf and the inverted file)
CACHED_STAGES = ("extract", "vocab", "retrieve")


def cache_dir(db_path: str | os.PathLike) -> Path:
    """Where the query arrays of the database at ``db_path`` live: ``<db_path>.query``."""
    return Path(str(db_path) + ".query")


def index_version(store: Store) -> str:
    """A digest of what the cached tables hold: the runs of :data:`CACHED_STAGES` (id,
    status, end), the index schema version and the row counts of the tables copied.

    Returns
    -------
    str
        40 hex digits; a new run of a cached stage, a migration or a write to the tables
        changes it.
    """
    con = store.con
    runs = _cached_runs(store)
    sizes = con.execute("SELECT (SELECT count(*) FROM features), (SELECT count(*) FROM feature_words), "
                        "(SELECT count(*) FROM vocabularies), (SELECT count(*) FROM bow_images)").fetchall()
    h = hashlib.sha1(json.dumps([CACHE_FORMAT, store.schema_version("index"), runs, sizes], default=str).encode())
    return h.hexdigest()


def _cached_runs(store: Store) -> list[tuple]:
    """``(run_id, stage, status, finished_at)`` of the runs of :data:`CACHED_STAGES`."""
    return store.con.execute("SELECT run_id, stage, status, coalesce(CAST(finished_at AS VARCHAR), '') FROM runs "
                             "WHERE list_contains(?::VARCHAR[], stage) ORDER BY run_id",
                             [list(CACHED_STAGES)]).fetchall()


class QueryArrays:
    """The query-time arrays of one collection (a folder written by :meth:`build`).

    Parameters
    ----------
    folder : path
    """

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        self.meta = json.loads((self.folder / "meta.json").read_text())

    def _array(self, name: str) -> np.ndarray:
        return np.load(self.folder / f"{name}.npy", mmap_mode="r")

    # -- reading

    def vocabulary(self):
        """The vocabulary (:class:`index.vocabulary.Vocabulary`), its word assignment
        (:class:`index.vocab_assign.WordLists`) and Hamming embedding from the files."""
        from index.akm import CellMembers
        from index.hamming import HammingEmbedding
        from index.vocab import VocabConfig
        from index.vocab_assign import WordLists
        from index.vocabulary import Vocabulary

        m = self.meta["vocabulary"]
        cents = self._array("centroids")
        v = Vocabulary.from_centroids(cents, cfg=VocabConfig(index_kind=m["index_kind"], n_iter=m["n_iter"],
                                                             seed=m["seed"]))
        cells = CellMembers.from_arrays(self._array("cell_order"), self._array("cell_bounds"),
                                        self._array("cell_centroids"), self._array("cell_half_c2"))
        v.adopt_lists(WordLists.from_arrays(self._array("coarse"), cells, cents, m["nprobe"]))
        v.n_train_ = int(m["n_train"])
        v.inertia_ = float("nan") if m["inertia"] is None else float(m["inertia"])
        v.he_ = None
        if m["embedding"]:
            he = HammingEmbedding(seed=0)  # read, not drawn
            he.projection_ = self._array("he_projection")
            he.thresholds_ = self._array("he_thresholds")
            v.he_ = he
        return v

    def inverted_file(self):
        """The inverted file (:class:`index.bow.InvertedFile`) from the files."""
        from index.bow import InvertedFile

        m = self.meta["inverted_file"]
        ivf = InvertedFile(m["n_words"], m["tf_mode"])
        ivf.idf_ = self._array("idf")
        ivf.image_ids_ = self._array("ivf_image_ids")
        ivf.norms_ = self._array("ivf_norms")
        offsets, bounds = self._array("ivf_offsets"), self._array("ivf_block_bounds")
        local, tf = self._array("ivf_local"), self._array("ivf_tf")
        ivf.offsets_ = [offsets[b] for b in range(len(offsets))]
        ivf.local_ = [local[bounds[b]:bounds[b + 1]] for b in range(len(offsets))]
        ivf.tf_ = [tf[bounds[b]:bounds[b + 1]] for b in range(len(offsets))]
        return ivf

    def feature_source(self):
        """Keypoints, words and signatures of the collection's photos
        (:class:`index.feature_source.FeatureArena`)."""
        from index.feature_source import FeatureArena

        arena = FeatureArena(self.folder / "features")
        arena.open()  # now, with the offsets: a folder replaced later cannot mix with these
        return arena

    # -- writing

    @classmethod
    def build(cls, store: Store, folder: str | os.PathLike, version: str | None = None) -> QueryArrays:
        """Write the query arrays of ``store``'s collection into ``folder`` (a new folder).

        Raises
        ------
        LookupError
            The collection has no vocabulary or inverted file (nothing to cache).
        """
        from index.bow import collection_tf_mode, read_inverted_file
        from index.feature_source import FeatureArena, store_feature_source
        from index.vocab import read_vocabulary

        version = version or index_version(store)
        if store.count("bow_images") == 0:
            raise LookupError("no inverted file in the database")
        folder = Path(folder)
        folder.mkdir(parents=True)
        vocab = read_vocabulary(store)
        if not vocab.has_graph:
            # stored before its assignment index: the collection was assigned by the exact
            # search, which its queries keep (index.retrieval.assign_query_words)
            raise LookupError("the vocabulary has no stored assignment index")
        g = vocab.graph()
        if hasattr(g, "hnsw"):
            raise LookupError("the vocabulary assigns words through an HNSW graph (no word lists to cache)")
        lists = vocab.word_lists()
        arrays = {"centroids": vocab.centroids_, "coarse": lists.coarse, "cell_order": lists.cells.order,
                  "cell_bounds": lists.cells.bounds, "cell_centroids": lists.cells.cents,
                  "cell_half_c2": lists.cells.half_c2}
        he = getattr(vocab, "he_", None)
        if he is not None:
            arrays.update(he_projection=he.projection_, he_thresholds=he.thresholds_)
        tf_mode = collection_tf_mode(store)
        ivf = read_inverted_file(store, tf_mode)
        sizes = np.array([len(t) for t in ivf.tf_], np.int64)
        arrays.update(idf=ivf.idf_, ivf_image_ids=ivf.image_ids_, ivf_norms=ivf.norms_,
                      ivf_offsets=np.stack(ivf.offsets_) if ivf.offsets_ else np.zeros((0, ivf.n_words + 1), np.int64),
                      ivf_block_bounds=np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
                      ivf_local=np.concatenate(ivf.local_) if ivf.local_ else np.zeros(0, np.uint16),
                      ivf_tf=np.concatenate(ivf.tf_) if ivf.tf_ else np.zeros(0, np.uint8))
        for name, a in arrays.items():
            np.save(folder / f"{name}.npy", np.ascontiguousarray(a))
        (folder / "features").mkdir()
        FeatureArena.build(folder / "features", store_feature_source(store), ivf.image_ids_.tolist())
        meta = {"format": CACHE_FORMAT, "version": version,
                "vocabulary": {"index_kind": vocab.index_kind, "n_iter": int(vocab.n_iter), "seed": int(vocab.seed),
                               "n_train": int(getattr(vocab, "n_train_", 0)),
                               "inertia": None if not np.isfinite(getattr(vocab, "inertia_", np.nan))
                               else float(vocab.inertia_),
                               "nprobe": int(lists.nprobe), "embedding": he is not None},
                "inverted_file": {"n_words": int(ivf.n_words), "tf_mode": tf_mode}}
        (folder / "meta.json").write_text(json.dumps(meta))  # last: a folder without it is unfinished
        return cls(folder)


def open_query_arrays(store: Store, version: str | None = None) -> QueryArrays | None:
    """The collection's query arrays when the folder beside the database is current, else None."""
    folder = cache_dir(store.path)
    try:
        arrays = QueryArrays(folder)
    except (OSError, ValueError):
        return None
    m = arrays.meta
    if m.get("format") != CACHE_FORMAT or m.get("version") != (version or index_version(store)):
        return None
    return arrays


def query_arrays(store: Store, build: bool = True) -> QueryArrays | None:
    """The collection's current query arrays; built now (``build``) when missing or stale.

    The folder is written under a name of its own and renamed into place, so a query never
    sees a half-written one and two queries building at once both end with a whole one. None
    when it cannot be had: no vocabulary or inverted file (a small collection), a folder
    beside the database that this process cannot write, a full disk. The caller then reads
    the database.
    """
    import duckdb

    try:
        version = index_version(store)
    except duckdb.Error:  # an old database read read-only, without one of the tables
        return None
    arrays = open_query_arrays(store, version)
    if arrays is not None or not build:
        return arrays
    if any(r[2] == "running" for r in _cached_runs(store)):
        # a stage is writing what they would copy (a reader let in by `placemine index`):
        # stale at once, and the copy would hold the writer up; the tables are read instead
        return None
    final = cache_dir(store.path)
    tmp = final.with_name(f"{final.name}.{os.getpid()}.tmp")
    try:
        shutil.rmtree(tmp, ignore_errors=True)
        QueryArrays.build(store, tmp, version)
        old = final.with_name(f"{final.name}.{os.getpid()}.old")
        if final.exists():
            os.replace(final, old)  # a stale folder: out of the way, then removed
        try:
            os.replace(tmp, final)
        except OSError:  # another process put its own in place meanwhile
            pass
        shutil.rmtree(old, ignore_errors=True)
    except (OSError, LookupError, duckdb.Error):
        return None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return open_query_arrays(store, version)

