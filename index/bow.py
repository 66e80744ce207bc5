"""Bags of visual words, tf-idf weights and the inverted file.

Scoring is the L2-normalised tf-idf cosine of Sivic & Zisserman (2003) with two standard
refinements: burstiness is damped by a power-law on term frequencies (``tf_mode='sqrt'``,
Jegou, Douze & Schmid 2009, "On the burstiness of visual elements"), and words present in
too many images are put on a stop list (they cost the most postings and carry the least idf).

:class:`InvertedFile` stores postings by word in blocks of 65,536 images so an image is a
``uint16`` offset inside its block and a term frequency a ``uint8``: 3 bytes a posting. The
weight of a posting is not stored; it factors into ``tf_weight(tf) * idf[word] / norm[image]``,
the idf applied on the query side and the norm after accumulation. A query touches only the
posting lists of its own words and accumulates with ``np.bincount`` per block.

The adapter functions assign words to every extracted image (``feature_words``, ``postings``,
committed per chunk of images, resumable) and compute ``idf`` and ``bow_images`` in SQL.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from index.config import setting
from index.features import iter_features, rootsift
from index.store import Store, decode_array, encode_array

TF_MODES = ("sqrt", "raw", "log", "binary")
BLOCK = 65536  # images per block: a uint16 local image index


@dataclass(frozen=True)
class BowConfig:
    """Settings of the bag-of-words index (words, postings, idf, norms).

    Parameters
    ----------
    tf_mode : {'sqrt', 'raw', 'log', 'binary'}
        Burstiness damping of term frequencies (see :func:`tf_weight`). The stored norms are
        computed with it, so queries of the collection use the same mode
        (:func:`collection_tf_mode`).
    max_df_fraction, min_df_images : float, int
        Stop list (see :func:`stop_words`).
    chunk_images : int
        Images per committed chunk of word assignment.
    """

    tf_mode: str = setting("sqrt", "Burstiness damping of term frequencies.", choices=TF_MODES)
    max_df_fraction: float = setting(0.05, "Stop list: words in more than this share of the photos ...",
                                     min=0, max=1, min_open=True)
    min_df_images: int = setting(1000, "... and in more than this many photos.", min=1)
    chunk_images: int = setting(256, "Photos per committed chunk of word assignment.", min=1)

    def __post_init__(self):
        if self.tf_mode not in TF_MODES:
            raise ValueError(f"unknown tf_mode {self.tf_mode!r}; choose one of {', '.join(TF_MODES)}")
        if self.chunk_images < 1:
            raise ValueError("chunk_images must be positive")


def tf_weight(tf: np.ndarray, mode: str) -> np.ndarray:
    """Weight of a term frequency (burstiness damping).

    Parameters
    ----------
    tf : array of counts (>= 0)
    mode : {'sqrt', 'raw', 'log', 'binary'}
        ``sqrt``: tf^0.5 (Jegou et al. 2009); ``log``: 1 + ln tf; ``binary``: 1 if tf > 0.

    Returns
    -------
    float32 array, same shape (0 where tf == 0)
    """
    t = np.asarray(tf, dtype=np.float32)
    if mode == "sqrt":
        return np.sqrt(t)
    if mode == "raw":
        return t
    if mode == "log":
        return np.where(t > 0, 1.0 + np.log(np.maximum(t, 1.0)), 0.0).astype(np.float32)
    if mode == "binary":
        return (t > 0).astype(np.float32)
    raise ValueError(f"unknown tf_mode {mode!r}; choose one of {', '.join(TF_MODES)}")


def _tf_sql(mode: str, col: str = "p.tf") -> str:
    # The same weights as tf_weight, for the norms computed in DuckDB.
    return {"sqrt": f"sqrt({col})", "raw": col, "log": f"(1 + ln({col}))", "binary": "1.0"}[mode]


def bag_of_words(words: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct words of an image and their counts.

    Parameters
    ----------
    words : (N,) int
        Word of each keypoint.

    Returns
    -------
    word_ids : (U,) int32, sorted
    tf : (U,) float32 counts
    """
    w, c = np.unique(np.asarray(words, dtype=np.int64), return_counts=True)
    return w.astype(np.int32), c.astype(np.float32)


def stop_words(df: np.ndarray, n_images: int, max_df_fraction: float, min_df_images: int) -> np.ndarray:
    """Words present in too many images to be worth their postings.

    A word is stopped when its document frequency exceeds
    ``max(max_df_fraction * n_images, min_df_images)``. The floor keeps small collections
    whole: among a few hundred photos a word shared by a whole place is its best evidence.

    Returns
    -------
    (V,) bool
    """
    cap = max(max_df_fraction * n_images, float(min_df_images))
    return np.asarray(df) > cap


def idf_weights(df: np.ndarray, n_images: int, stop: np.ndarray | None = None) -> np.ndarray:
    """``ln(n_images / df)`` per word; 0 for unseen and stop words.

    Returns
    -------
    (V,) float32
    """
    df = np.asarray(df, dtype=np.float64)
    idf = np.where(df > 0, np.log(max(n_images, 1) / np.maximum(df, 1.0)), 0.0)
    if stop is not None:
        idf[stop] = 0.0
    return idf.astype(np.float32)


def query_weights(words: np.ndarray, tf: np.ndarray, idf: np.ndarray, tf_mode: str
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The L2-normalised tf-idf vector of a bag of words, zero entries dropped.

    Returns
    -------
    word_ids : (U,) int32
    weights : (U,) float32, unit norm (empty if nothing scores)
    """
    words = np.asarray(words, dtype=np.int64)
    w = tf_weight(tf, tf_mode) * idf[words]
    keep = w > 0
    words, w = words[keep], w[keep]
    n = float(np.sqrt(np.dot(w, w)))
    if n == 0:
        return np.zeros(0, np.int32), np.zeros(0, np.float32)
    return words.astype(np.int32), (w / n).astype(np.float32)


class InvertedFile:
    """Postings by word, in blocks of :data:`BLOCK` images; tf-idf cosine scoring.

    Parameters
    ----------
    n_words : int
    tf_mode : str
        See :func:`tf_weight`.

    Attributes
    ----------
    image_ids_ : (n,) int64
        Image id of each slot (sorted).
    idf_ : (V,) float32
    norms_ : (n,) float32
    offsets_ : list of (V + 1,) int64, one per block
    local_ : list of (M_b,) uint16 -- image slot within the block
    tf_ : list of (M_b,) uint8 -- term frequency (clipped at 255)
    """

    def __init__(self, n_words: int, tf_mode: str):
        if tf_mode not in TF_MODES:
            raise ValueError(f"unknown tf_mode {tf_mode!r}")
        self.n_words = int(n_words)
        self.tf_mode = tf_mode

    # -- building

    def fit(self, word_ids: np.ndarray, slots: np.ndarray, tf: np.ndarray, image_ids: np.ndarray,
            idf: np.ndarray | None = None, cfg: BowConfig = BowConfig()) -> InvertedFile:
        """Build from postings held in memory (small collections, tests).

        Parameters
        ----------
        word_ids, slots : (M,) int
            One posting per distinct (word, image); ``slots`` index ``image_ids``.
        tf : (M,) float
            Term frequencies.
        image_ids : (n,) int
            Sorted image ids (slot order).
        idf : (V,) float32, optional
            Given weights; by default computed from these postings with ``cfg``'s stop list.
        cfg : BowConfig
            Its ``max_df_fraction`` and ``min_df_images`` (the stop list, :func:`stop_words`).
        """
        word_ids = np.asarray(word_ids, np.int64)
        slots = np.asarray(slots, np.int64)
        n = len(image_ids)
        if idf is None:
            df = np.bincount(word_ids, minlength=self.n_words)
            idf = idf_weights(df, n, stop_words(df, n, cfg.max_df_fraction, cfg.min_df_images))
        blocks = []
        for b in range(0, max(n, 1), BLOCK):
            sel = (slots >= b) & (slots < b + BLOCK)
            blocks.append((word_ids[sel], slots[sel] - b, np.asarray(tf)[sel]))
        return self.fit_blocks(blocks, image_ids, idf)

    def fit_blocks(self, blocks: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray]],
                   image_ids: np.ndarray, idf: np.ndarray) -> InvertedFile:
        """Build block by block (memory bounded by one block's postings plus the result).

        Parameters
        ----------
        blocks : iterable of (word_ids (M,) int, local (M,) int, tf (M,) float)
            Block ``b`` holds the postings of slots ``b * BLOCK .. (b + 1) * BLOCK - 1``,
            ``local`` relative to the block start; any order.
        image_ids : (n,) int
        idf : (V,) float32
            0 marks a word that does not score (stop or unseen): its postings are dropped.
        """
        self.image_ids_ = np.asarray(image_ids, dtype=np.int64)
        self.idf_ = np.asarray(idf, dtype=np.float32)
        n = len(self.image_ids_)
        tfw = self._tf_table()
        self.offsets_, self.local_, self.tf_ = [], [], []
        norms2 = np.zeros(n, np.float64)
        # int32 / float32 throughout: a block holds millions of postings, and every temporary
        # of twice the width was fresh memory to fault in (a third of a query session's start)
        wdt = np.int32 if self.n_words < 2**31 else np.int64
        for b, (w, loc, tf) in enumerate(blocks):
            w = np.asarray(w, wdt)
            loc = np.asarray(loc, np.int32)
            tfr = np.rint(np.asarray(tf, np.float32))
            tfq = np.clip(tfr, 1, 255, out=tfr).astype(np.uint8)
            del tfr
            keep = self.idf_[w] > 0
            if not keep.all():
                w, loc, tfq = w[keep], loc[keep], tfq[keep]
            del keep
            # group by word (postings may arrive grouped already). The order within a word's
            # list does not matter: a query adds one weight per (word, image) into the image's
            # score, so each image's sum is over the query's words in the query's order.
            if len(w) > 1 and not (w[1:] >= w[:-1]).all():
                order = np.argsort(w)
                w, loc, tfq = w[order], loc[order], tfq[order]
            off = np.zeros(self.n_words + 1, np.int64)
            np.cumsum(np.bincount(w, minlength=self.n_words), out=off[1:])
            self.offsets_.append(off)
            self.local_.append(loc.astype(np.uint16))
            self.tf_.append(tfq)
            lo = b * BLOCK
            nb = min(BLOCK, n - lo)
            if nb > 0 and len(w):
                x = tfw[tfq]  # float64, as the stored norms
                x *= self.idf_[w]
                x *= x
                norms2[lo:lo + nb] += np.bincount(loc, weights=x, minlength=nb)[:nb]
                del x
        self.norms_ = np.sqrt(norms2).astype(np.float32)
        return self

    def _tf_table(self) -> np.ndarray:
        return tf_weight(np.arange(256), self.tf_mode)

    # -- scoring

    @property
    def n_images(self) -> int:
        return len(self.image_ids_)

    @property
    def nbytes(self) -> int:
        """Memory held by the index arrays."""
        arrs = [self.image_ids_, self.idf_, self.norms_, *self.offsets_, *self.local_, *self.tf_]
        return int(sum(a.nbytes for a in arrs))

    def weights(self, words: np.ndarray, tf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The query vector of a bag of words (see :func:`query_weights`)."""
        return query_weights(words, tf, self.idf_, self.tf_mode)

    def score(self, q_words: np.ndarray, q_weights: np.ndarray) -> np.ndarray:
        """Cosine similarity of a query vector to every image.

        Parameters
        ----------
        q_words : (U,) int
            Distinct words of the query.
        q_weights : (U,) float32
            Its unit-norm tf-idf weights (:meth:`weights`).

        Returns
        -------
        (n,) float32
            Scores in slot order (0 for images sharing no scoring word).
        """
        n = self.n_images
        out = np.zeros(n, np.float32)
        if len(q_words) == 0:
            return out
        q_words = np.asarray(q_words, np.int64)
        q_weights = np.asarray(q_weights, np.float32)
        tfw = self._tf_table()
        # a posting's weight is tf_weight(tf) * idf[word] / norm[image]: fold the idf into the query
        qi = q_weights * self.idf_[q_words]
        for b, off in enumerate(self.offsets_):
            st = off[q_words]
            ln = off[q_words + 1] - st
            tot = int(ln.sum())
            if tot == 0:
                continue
            # indices of the concatenated slices [st_i, st_i + ln_i) without a Python loop
            excl = np.cumsum(ln) - ln
            idx = np.arange(tot, dtype=np.int64) + np.repeat(st - excl, ln)
            w = np.repeat(qi, ln) * tfw[self.tf_[b][idx]]
            lo = b * BLOCK
            nb = min(BLOCK, n - lo)
            out[lo:lo + nb] = np.bincount(self.local_[b][idx], weights=w, minlength=nb)[:nb]
        nz = self.norms_ > 0
        out[nz] /= self.norms_[nz]
        out[~nz] = 0.0
        return out

    def search(self, q_words: np.ndarray, q_weights: np.ndarray, k: int,
               exclude_slot: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Top-``k`` images by cosine.

        Returns
        -------
        slots : (k',) int64, best first (only images with a positive score)
        scores : (k',) float32
        """
        s = self.score(q_words, q_weights)
        if exclude_slot is not None:
            s[exclude_slot] = 0.0
        k = min(k, len(s))
        if k <= 0:
            return np.zeros(0, np.int64), np.zeros(0, np.float32)
        top = np.argpartition(-s, k - 1)[:k]
        top = top[np.lexsort((top, -s[top]))]
        top = top[s[top] > 0]
        return top.astype(np.int64), s[top]


# --- adapters ----------------------------------------------------------------------------------


def chunk_postings(words: np.ndarray, counts: np.ndarray, image_ids: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Postings of a chunk of images at once (the vectorised :func:`bag_of_words`).

    Parameters
    ----------
    words : (N,) int
        Word of every keypoint of the chunk, image after image.
    counts : (n,) int
        Keypoints of each image (``counts.sum() == N``).
    image_ids : (n,) int

    Returns
    -------
    word_ids : (M,) int32
    image_ids : (M,) int32
    tf : (M,) float32
        One posting per distinct (image, word), sorted by image then word.
    """
    words = np.asarray(words, np.int64)
    slot = np.repeat(np.arange(len(counts), dtype=np.int64), counts)
    # one key per (image, word): a single unique over the chunk instead of one per image
    key, tf = np.unique(slot << 32 | words, return_counts=True)
    return ((key & 0xFFFFFFFF).astype(np.int32), np.asarray(image_ids, np.int32)[key >> 32],
            tf.astype(np.float32))


def assign_words(store: Store, vocab, chunk_images: int, batch_descriptors: int = 1 << 17,
                 progress: bool = False) -> dict:
    """Assign every extracted image's keypoints to words; write ``feature_words`` and ``postings``.

    Resumable: images already in ``feature_words`` are skipped; each chunk of images is one
    transaction (its ``feature_words`` and ``postings`` rows together). The descriptors of a
    chunk are converted to RootSIFT and searched in batches of ``batch_descriptors`` rows (one
    faiss call uses every thread; memory bounded by a batch's float32 copy, 64 MB).

    Words come from the vocabulary's stored assignment index (:meth:`Vocabulary.predict_fast`,
    :func:`index.vocab.use_stored_graph`), the search query photos use: a collection photo
    queried gets exactly its stored words, and photos added by a rerun are assigned by the
    same index as the earlier ones.

    Returns
    -------
    dict
        ``images`` assigned now, ``postings`` written, and the wall seconds spent reading
        features, assigning words (RootSIFT + faiss search) and writing rows.
    """
    import pyarrow as pa

    ids = store.query_df(
        "SELECT image_id FROM features WHERE image_id NOT IN (SELECT image_id FROM feature_words) "
        "ORDER BY image_id")["image_id"]
    counts = {"images": 0, "postings": 0, "read_seconds": 0.0, "assign_seconds": 0.0, "write_seconds": 0.0}
    bar = None
    if progress and len(ids):
        from tqdm import tqdm

        bar = tqdm(total=len(ids), desc="words", unit="img", leave=False)
    if len(ids):
        from index.vocab import use_stored_graph

        use_stored_graph(store, vocab)
    for s in range(0, len(ids), chunk_images):
        part = ids[s:s + chunk_images]
        t0 = time.perf_counter()
        got = [(i, d) for i, _, d in iter_features(store, part, batch=chunk_images)]
        img = np.array([i for i, _ in got], np.int64)
        n_feat = np.array([len(d) for _, d in got], np.int64)
        desc = np.concatenate([d for _, d in got]) if got else np.zeros((0, 128), np.uint8)
        t1 = time.perf_counter()
        words = np.empty(len(desc), np.int32)
        # the Hamming embedding's signatures from the same RootSIFT batch (index.hamming)
        he = getattr(vocab, "he_", None)
        sigs = np.empty(len(desc), np.uint64) if he is not None else None
        for b in range(0, len(desc), batch_descriptors):
            x = rootsift(desc[b:b + batch_descriptors])
            # the assignment index, not the exact search: the flat search's cost grows with the
            # words, which grow with the collection (quadratic in all: 751 s of the retrieve
            # stage's 880 s at 1,000 synthetic photos, bench/scale.py run of 2a7b20a)
            words[b:b + batch_descriptors] = vocab.predict_fast(x)
            if sigs is not None:
                sigs[b:b + batch_descriptors] = he.signatures(x, words[b:b + batch_descriptors])
        t2 = time.perf_counter()
        split = np.cumsum(n_feat)[:-1]
        per_image = np.split(words, split) if len(img) else []
        per_sig = np.split(sigs, split) if len(img) and sigs is not None else [None] * len(img)
        p_w, p_i, p_tf = chunk_postings(words, n_feat, img)
        with store.transaction():
            store.insert_arrow("feature_words", pa.table({
                "image_id": pa.array(img.astype(np.int32)), "n_features": pa.array(n_feat.astype(np.int32)),
                "words": pa.array([encode_array(w, np.int32) for w in per_image], pa.binary()),
                "signatures": pa.array([None if g is None else encode_array(g, np.uint64) for g in per_sig],
                                       pa.binary())}))
            store.insert_arrow("postings", pa.table({
                "word_id": pa.array(p_w), "image_id": pa.array(p_i), "tf": pa.array(p_tf)}))
            store.con.execute("DELETE FROM inverted_file").fetchall()  # no longer the postings'
        counts["read_seconds"] += t1 - t0
        counts["assign_seconds"] += t2 - t1
        counts["write_seconds"] += time.perf_counter() - t2
        counts["images"] += len(img)
        counts["postings"] += len(p_w)
        if bar is not None:
            bar.update(len(part))
    if bar is not None:
        bar.close()
    for k in ("read_seconds", "assign_seconds", "write_seconds"):
        counts[k] = round(counts[k], 3)
    return counts


def compute_idf(store: Store, n_words: int, cfg: BowConfig) -> dict:
    """Rewrite ``idf`` (with ``cfg``'s stop list) and ``bow_images`` (norms, ``cfg.tf_mode``)
    from ``postings``.

    Returns
    -------
    dict
        ``n_images``, ``stop_words``, ``words_seen``.
    """
    import pyarrow as pa

    n_images = store.count("feature_words")
    dfr = store.query_df("SELECT word_id, count(*) AS df FROM postings GROUP BY word_id")
    df = np.zeros(n_words, np.int64)
    df[dfr["word_id"].astype(np.int64)] = dfr["df"]
    stop = stop_words(df, n_images, cfg.max_df_fraction, cfg.min_df_images)
    idf = idf_weights(df, n_images, stop)
    with store.transaction():
        store.con.execute("DELETE FROM idf").fetchall()
        store.con.execute("DELETE FROM bow_images").fetchall()
        store.con.execute("DELETE FROM inverted_file").fetchall()  # built from what changes here
        store.insert_arrow("idf", pa.table({
            "word_id": pa.array(np.arange(n_words, dtype=np.int32)), "df": pa.array(df.astype(np.int32)),
            "idf": pa.array(idf), "stop": pa.array(stop)}))
        store.con.execute(f"""
            INSERT INTO bow_images (image_id, n_words, norm)
            SELECT f.image_id, coalesce(s.n_words, 0), coalesce(s.norm, 0)
            FROM feature_words f LEFT JOIN (
                SELECT p.image_id, count(*) AS n_words,
                       sqrt(sum(pow({_tf_sql(cfg.tf_mode)} * i.idf, 2))) AS norm
                FROM postings p JOIN idf i USING (word_id) GROUP BY p.image_id) s
            USING (image_id)""").fetchall()
    return {"n_images": n_images, "stop_words": int(stop.sum()), "words_seen": int((df > 0).sum())}


def read_idf(store: Store) -> np.ndarray:
    """``(V,) float32`` idf by word id (0 for stop and unseen words)."""
    r = store.query_df("SELECT word_id, idf FROM idf ORDER BY word_id")
    return np.asarray(r["idf"], np.float32)


def read_inverted_file(store: Store, tf_mode: str) -> InvertedFile:
    """The inverted file: its stored arrays (``inverted_file``, written by :func:`run_bow`)
    when they were built from the postings and images there are now with this ``tf_mode``,
    else built from ``postings``/``idf``/``bow_images``, one block at a time."""
    stored = _read_stored_inverted_file(store, tf_mode)
    return stored if stored is not None else build_inverted_file(store, tf_mode)


def _stored_state(store: Store) -> tuple[int, int]:
    return store.count("postings"), store.count("bow_images")


def _stored_inverted_file_current(store: Store, tf_mode: str) -> bool:
    """Whether ``inverted_file`` holds arrays built from the postings and images there are
    now with this ``tf_mode`` (its small columns only; no array is read)."""
    if not store.has_table("inverted_file"):  # an older database opened read-only
        return False
    r = store.query_df("SELECT block, tf_mode, n_postings, n_images FROM inverted_file ORDER BY block")
    if not len(r["block"]):
        return False
    n_post, n_img = _stored_state(store)
    return (set(r["tf_mode"].tolist()) == {tf_mode} and set(r["n_postings"].tolist()) == {n_post}
            and set(r["n_images"].tolist()) == {n_img} and r["block"].tolist() == list(range(len(r["block"]))))


def _read_stored_inverted_file(store: Store, tf_mode: str) -> InvertedFile | None:
    if not _stored_inverted_file_current(store, tf_mode):
        return None
    r = store.query_df("SELECT image_ids, norms, offsets, local_slots, tf FROM inverted_file ORDER BY block")
    n_img = _stored_state(store)[1]
    idf = read_idf(store)
    ivf = InvertedFile(len(idf), tf_mode)
    ivf.idf_ = idf
    ivf.image_ids_ = np.concatenate([decode_array(b, np.int64) for b in r["image_ids"]])
    ivf.norms_ = np.concatenate([decode_array(b, np.float32) for b in r["norms"]])
    ivf.offsets_ = [decode_array(b, np.int64) for b in r["offsets"]]
    ivf.local_ = [decode_array(b, np.uint16) for b in r["local_slots"]]
    ivf.tf_ = [decode_array(b, np.uint8) for b in r["tf"]]
    if (len(ivf.image_ids_) != n_img or any(len(o) != len(idf) + 1 for o in ivf.offsets_)
            or any(len(lo) != len(t) or int(o[-1]) != len(t) for o, lo, t in zip(ivf.offsets_, ivf.local_, ivf.tf_,
                                                                                   strict=True))):
        return None
    return ivf


def store_inverted_file(store: Store, tf_mode: str) -> dict:
    """Build the inverted file from the postings and store its arrays (``inverted_file``),
    for query sessions to read instead of building (:func:`read_inverted_file`)."""
    import pyarrow as pa

    t0 = time.perf_counter()
    n_post, n_img = _stored_state(store)
    ivf = build_inverted_file(store, tf_mode)
    rows: dict[str, list] = {k: [] for k in ("block", "tf_mode", "n_postings", "n_images", "image_ids", "norms",
                                             "offsets", "local_slots", "tf")}
    for b, (off, loc, tf) in enumerate(zip(ivf.offsets_, ivf.local_, ivf.tf_, strict=True)):
        lo = b * BLOCK
        rows["block"].append(b)
        rows["tf_mode"].append(tf_mode)
        rows["n_postings"].append(n_post)
        rows["n_images"].append(n_img)
        rows["image_ids"].append(encode_array(ivf.image_ids_[lo:lo + BLOCK], np.int64))
        rows["norms"].append(encode_array(ivf.norms_[lo:lo + BLOCK], np.float32))
        rows["offsets"].append(encode_array(off, np.int64))
        rows["local_slots"].append(encode_array(loc, np.uint16))
        rows["tf"].append(encode_array(tf, np.uint8))
    with store.transaction():
        store.con.execute("DELETE FROM inverted_file").fetchall()
        store.insert_arrow("inverted_file", pa.table({
            "block": pa.array(rows["block"], pa.int32()), "tf_mode": pa.array(rows["tf_mode"], pa.string()),
            "n_postings": pa.array(rows["n_postings"], pa.int64()), "n_images": pa.array(rows["n_images"], pa.int32()),
            **{k: pa.array(rows[k], pa.binary()) for k in ("image_ids", "norms", "offsets", "local_slots", "tf")}}))
    return {"blocks": len(rows["block"]), "seconds": round(time.perf_counter() - t0, 3)}


def build_inverted_file(store: Store, tf_mode: str) -> InvertedFile:
    """Build the inverted file from ``postings``/``idf``/``bow_images``, one block at a time."""
    idf = read_idf(store)
    image_ids = np.asarray(store.query_df("SELECT image_id FROM bow_images ORDER BY image_id")["image_id"],
                           np.int64)

    def blocks() -> Iterator:
        for lo in range(0, len(image_ids), BLOCK):
            ids = image_ids[lo:lo + BLOCK]
            # Unordered (fit_blocks groups by word): DuckDB's ORDER BY of 2M postings took
            # 0.2 s of a query session's 0.25 s start.
            r = store.query_df("SELECT word_id, image_id, tf FROM postings WHERE image_id BETWEEN ? AND ?",
                               [int(ids[0]), int(ids[-1])])
            # slots through a lookup table: searchsorted of 2M ids took another 0.25 s
            slot = np.full(int(ids[-1] - ids[0]) + 1, -1, np.int32)
            slot[ids - ids[0]] = np.arange(len(ids), dtype=np.int32)
            img = np.asarray(r.pop("image_id"), np.int64 if ids[-1] >= 2**31 else np.int32)
            img -= ids[0]
            loc = slot[img]
            del img
            ok = loc >= 0  # postings of an image not in bow_images (none, unless interrupted)
            if ok.all():
                yield r["word_id"], loc, r["tf"]
            else:
                yield r["word_id"][ok], loc[ok], r["tf"][ok]

    return InvertedFile(len(idf), tf_mode).fit_blocks(blocks(), image_ids, idf)


def collection_tf_mode(store: Store) -> str:
    """The ``tf_mode`` the stored norms were computed with (last ``retrieve`` run; ``'sqrt'``)."""
    rows = store.con.execute("SELECT config_json FROM runs WHERE stage = 'retrieve' AND status = 'ok' "
                             "ORDER BY run_id DESC LIMIT 1").fetchall()
    if rows and rows[0][0]:
        d = json.loads(rows[0][0])
        mode = (d.get("bow") or {}).get("tf_mode", d.get("tf_mode"))  # flat in older databases
        if mode in TF_MODES:
            return mode
    return "sqrt"


def _idf_settings_changed(store: Store, cfg: BowConfig) -> bool:
    """Whether the stored idf / norms were computed with other settings (last retrieve run)."""
    rows = store.con.execute("SELECT config_json FROM runs WHERE stage = 'retrieve' AND status = 'ok' "
                             "ORDER BY run_id DESC LIMIT 1").fetchall()
    if not rows or not rows[0][0]:
        return True
    bow = (json.loads(rows[0][0]).get("bow") or {})
    return any(bow.get(k) != getattr(cfg, k) for k in ("tf_mode", "max_df_fraction", "min_df_images"))


def run_bow(store: Store, vocab, cfg: BowConfig = BowConfig(), progress: bool = False) -> dict:
    """Words, postings, idf and norms for the collection (the bag-of-words part of retrieve).

    ``vocab`` may be None when every photo is assigned already and has its Hamming
    signatures; idf and norms are recomputed only when photos were assigned now (or they are
    missing): an unchanged collection costs three counts. A vocabulary built before the
    Hamming embedding existed gets one first (:func:`index.hamming.ensure_embedding`), and
    photos assigned without signatures get them (:func:`index.hamming.backfill_signatures`).
    """
    from index.hamming import backfill_signatures, ensure_embedding

    t0 = time.perf_counter()
    if vocab is not None:
        fitted = ensure_embedding(store, vocab)
        c = assign_words(store, vocab, chunk_images=cfg.chunk_images, progress=progress)
        c["embedding_fitted"] = fitted
        c["signatures_backfilled"] = backfill_signatures(store, vocab, cfg.chunk_images)
    else:
        c = {"images": 0, "postings": 0}
    t1 = time.perf_counter()
    n_words = store.count("vocab_words")
    stale = store.count("idf") != n_words or store.count("bow_images") != store.count("feature_words")
    if c["images"] or stale or _idf_settings_changed(store, cfg):
        c.update(compute_idf(store, n_words, cfg))
    c["idf_seconds"] = round(time.perf_counter() - t1, 3)
    if store.count("bow_images") and not _stored_inverted_file_current(store, cfg.tf_mode):
        c["inverted_file_seconds"] = store_inverted_file(store, cfg.tf_mode)["seconds"]
    c["seconds"] = round(time.perf_counter() - t0, 3)
    return c
