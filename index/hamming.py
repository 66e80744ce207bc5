"""Hamming embedding of descriptors within their visual word (Jegou, Douze & Schmid 2008).

A small vocabulary (the 4,096 words a collection of a few hundred photos can train) puts
many unrelated descriptors into one word, so "same word" is weak evidence of "same point".
Hamming embedding refines it: each RootSIFT descriptor is projected on 64 random orthogonal
directions and each projection compared with that word's median along it (learned on the
vocabulary's training sample), which gives a 64-bit signature. Two features of the same word
whose signatures differ in few bits are close in descriptor space; COLMAP's vocabulary tree
(``VisualIndex``, 64-bit embedding) scores images that way. Here the signatures filter the
word correspondences of the spatial re-rank and give its similarity score
(:func:`he_similarity`): matches weighted by ``exp(-h^2 / sigma^2)`` (Jegou et al. 2010,
sigma = 16 for 64 bits) and by the word's idf squared, burstiness damped by dividing each
feature's matches by the square root of their number (Jegou, Douze & Schmid 2009), normalised
by the self-similarity of the two images.

:class:`HammingEmbedding` follows the vocabulary's habits (``fit`` returns self, learned
attributes end in ``_``, seeded) and persists to ``he_projection`` / ``he_thresholds``
(written with the vocabulary by ``placemine vocab``). A database indexed before the embedding
existed (index schema v7 or older) gets it from ``placemine retrieve``: :func:`ensure_embedding` fits
one on a sample of the collection's descriptors and :func:`backfill_signatures` gives the
stored features their signatures; until then queries re-rank without it.
"""

from __future__ import annotations

import numpy as np

from index.features import iter_features, rootsift
from index.store import Store, decode_array, encode_array
from index.vocab_sample import sample_descriptors

N_BITS = 64
# Jegou et al. 2008/2010 (64-bit signatures): matches beyond 24 differing bits are dropped,
# the rest weighted by exp(-h^2 / 16^2); COLMAP's VisualIndex uses the same pair.
MAX_HAMMING = 24
SIGMA_BITS = 16.0
_POP8 = np.array([bin(i).count("1") for i in range(256)], np.uint8)
# training rows projected at a time by HammingEmbedding.fit (16 MB of float32 projections)
_FIT_BLOCK = 65_536


class HammingEmbedding:
    """Per-word binary signatures of RootSIFT descriptors.

    Parameters
    ----------
    seed : int
        Seed of the random orthogonal projection (the vocabulary's; an embedding read back
        keeps its stored projection, whatever the seed).
    n_bits : int
        Signature length (64: one uint64 per feature).

    Attributes
    ----------
    projection_ : (n_bits, 128) float32, orthonormal rows
    thresholds_ : (n_words, n_bits) float32, per-word medians of the projections
    """

    def __init__(self, seed: int, n_bits: int = N_BITS):
        if n_bits != N_BITS:
            raise ValueError("signatures are stored as one uint64: n_bits must be 64")
        self.n_bits = n_bits
        self.seed = seed

    def fit(self, X: np.ndarray, words: np.ndarray, n_words: int) -> HammingEmbedding:
        """Learn the projection and the per-word medians.

        Parameters
        ----------
        X : (N, 128) float32
            RootSIFT training descriptors.
        words : (N,) int
            Their words.
        n_words : int
            Vocabulary size (words without training points take the global medians).
        """
        rng = np.random.default_rng(self.seed)
        q, _ = np.linalg.qr(rng.normal(size=(X.shape[1], X.shape[1])))
        self.projection_ = np.ascontiguousarray(q[:self.n_bits].astype(np.float32))
        X = np.asarray(X, np.float32)
        w = np.asarray(words, np.int64)
        P = self.projection_
        # Never the (N, bits) projections at once (256 MB at the 1M-descriptor training
        # sample, the vocabulary stage's largest allocation after the sample itself): the
        # global medians (words without training points) come 8 bits at a time, the per-word
        # medians from blocks of whole words in word order.
        glob = (np.concatenate([np.median(X @ P[j:j + 8].T, axis=0) for j in range(0, self.n_bits, 8)])
                if len(X) else np.zeros(self.n_bits, np.float32))
        thr = np.tile(glob.astype(np.float32), (n_words, 1))
        if len(w):
            o = np.argsort(w, kind="stable")
            u, start, count = np.unique(w[o], return_index=True, return_counts=True)
            ends = start + count
            g = 0
            while g < len(u):
                # words g .. h-1: about _FIT_BLOCK rows (one word may be more)
                h = max(g + 1, int(np.searchsorted(ends, start[g] + _FIT_BLOCK, side="right")))
                lo, hi = int(start[g]), int(ends[h - 1])
                ps = X[o[lo:hi]] @ P.T
                for word, s_, c in zip(u[g:h].tolist(), (start[g:h] - lo).tolist(), count[g:h].tolist(),
                                       strict=True):
                    thr[word] = np.median(ps[s_:s_ + c], axis=0)
                g = h
        self.thresholds_ = thr.astype(np.float32)
        return self

    def signatures(self, X: np.ndarray, words: np.ndarray) -> np.ndarray:
        """(N,) uint64 signatures of RootSIFT descriptors ``X`` (N, 128) assigned to ``words``."""
        if len(X) == 0:
            return np.zeros(0, np.uint64)
        bits = (np.asarray(X, np.float32) @ self.projection_.T) > self.thresholds_[np.asarray(words, np.int64)]
        return np.packbits(bits, axis=1, bitorder="little").view(np.uint64).ravel()


def hamming(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Bits differing between uint64 signatures, elementwise -> (N,) uint8."""
    x = np.bitwise_xor(np.asarray(a, np.uint64), np.asarray(b, np.uint64))
    if hasattr(np, "bitwise_count"):  # numpy >= 2.0: a popcount instruction
        return np.bitwise_count(x).astype(np.uint8)
    return _POP8[x.view(np.uint8).reshape(-1, 8)].sum(axis=1, dtype=np.uint8)


def he_weights(h: np.ndarray) -> np.ndarray:
    """Match weight of a Hamming distance: ``exp(-h^2 / sigma^2)``, 0 beyond :data:`MAX_HAMMING`."""
    h = np.asarray(h, np.float64)
    return np.where(h <= MAX_HAMMING, np.exp(-(h * h) / (SIGMA_BITS * SIGMA_BITS)), 0.0)


def self_similarity(words: np.ndarray, idf: np.ndarray, max_occurrence: int = 4) -> float:
    """The normaliser of :func:`he_similarity`: an image against itself, ``sum idf[w]^2``.

    Each feature matches itself (h = 0, weight 1); features of words repeated more than
    ``max_occurrence`` times make no correspondences, so they count for nothing here either.
    """
    w = np.asarray(words, np.int64)
    if len(w) == 0:
        return 0.0
    u, inv, c = np.unique(w, return_inverse=True, return_counts=True)
    ok = c[inv.ravel()] <= max_occurrence
    return float(np.sum(idf[w[ok]].astype(np.float64) ** 2))


def he_similarity(ia: np.ndarray, ib: np.ndarray, h: np.ndarray, words_a: np.ndarray, idf: np.ndarray,  # noqa: PLR0913 - one shortlisted photo's correspondences, distances and both self-similarities, per query hit
                  self_a: float, self_b: float) -> tuple[float, np.ndarray]:
    """Hamming-embedding similarity of two images from their word correspondences.

    Parameters
    ----------
    ia, ib : (P,) int
        Feature pairs sharing a word (:func:`index.spatial.word_correspondences`).
    h : (P,) int
        Hamming distance of each pair's signatures.
    words_a : (Na,) int
        Words of image a (``words_a[ia]`` is each pair's word).
    idf : (V,) float32
    self_a, self_b : float
        :func:`self_similarity` of the two images.

    Returns
    -------
    score : float in [0, 1] (1 for an image against itself)
    keep : (P,) bool, the pairs within :data:`MAX_HAMMING`
    """
    keep = np.asarray(h) <= MAX_HAMMING
    if not keep.any() or self_a <= 0 or self_b <= 0:
        return 0.0, keep
    a, b = np.asarray(ia)[keep], np.asarray(ib)[keep]
    w = he_weights(np.asarray(h)[keep]) * idf[np.asarray(words_a, np.int64)[a]].astype(np.float64) ** 2
    # burstiness: a feature matched m times gives each match 1 / sqrt(m) (on both sides);
    # counted with bincount, not unique: this runs for every shortlisted photo of a query
    ca = np.bincount(a)[a]
    cb = np.bincount(b)[b]
    w = w / np.sqrt(ca * cb.astype(np.float64))
    return float(min(1.0, w.sum() / np.sqrt(self_a * self_b))), keep


# --- persistence -------------------------------------------------------------------------------


def save_embedding(store: Store, he: HammingEmbedding) -> None:
    """Replace the stored embedding (call inside the vocabulary's transaction)."""
    import pyarrow as pa

    store.con.execute("DELETE FROM he_projection").fetchall()
    store.con.execute("DELETE FROM he_thresholds").fetchall()
    store.insert_arrow("he_projection", pa.table({
        "bit": pa.array(np.arange(he.n_bits, dtype=np.int32)),
        "direction": pa.FixedSizeListArray.from_arrays(pa.array(he.projection_.reshape(-1), pa.float32()), 128)}))
    store.insert_arrow("he_thresholds", pa.table({
        "word_id": pa.array(np.arange(len(he.thresholds_), dtype=np.int32)),
        "thresholds": pa.FixedSizeListArray.from_arrays(pa.array(he.thresholds_.reshape(-1), pa.float32()),
                                                        he.n_bits)}))


def has_signature_column(store: Store) -> bool:
    """Whether ``feature_words`` has its ``signatures`` column (index schema v8; a database of an
    earlier release opened read-only has not)."""
    return bool(store.con.execute(
        "SELECT count(*) FROM information_schema.columns WHERE table_schema = 'main' "
        "AND table_name = 'feature_words' AND column_name = 'signatures'").fetchall()[0][0])


def read_embedding(store: Store) -> HammingEmbedding | None:
    """The stored embedding, or None (a vocabulary built before it existed)."""
    if not store.has_table("he_projection") or store.count("he_projection") == 0:
        return None
    he = HammingEmbedding(seed=0)  # the projection is read, not drawn
    he.projection_ = store.query_matrix("SELECT direction FROM he_projection ORDER BY bit").reshape(-1, 128)
    he.thresholds_ = store.query_matrix("SELECT thresholds FROM he_thresholds ORDER BY word_id").reshape(-1, N_BITS)
    return he


# descriptors sampled to fit the embedding of a vocabulary stored without one
BACKFILL_SAMPLE = 262_144


def ensure_embedding(store: Store, vocab) -> bool:
    """Give a vocabulary built before the Hamming embedding existed its embedding.

    The per-word medians are learned on a uniform sample of :data:`BACKFILL_SAMPLE` of the
    collection's descriptors (as ``placemine vocab`` does on its k-means sample), drawn with
    the vocabulary's seed, and stored; ``vocab.he_`` is set.

    Returns
    -------
    bool
        True when an embedding was fitted now.
    """
    if getattr(vocab, "he_", None) is not None:
        return False
    seed = int(vocab.seed)
    X = sample_descriptors(store, BACKFILL_SAMPLE, seed)
    if len(X) == 0:
        return False
    # the words descriptors get (the assignment graph), as placing per-word medians needs
    vocab.he_ = HammingEmbedding(seed=seed).fit(X, vocab.predict_fast(X), len(vocab.centroids_))
    with store.transaction():
        save_embedding(store, vocab.he_)
    return True


def missing_signatures(store: Store) -> int:
    """Photos assigned to words that have features but no signatures (assigned before the
    embedding existed)."""
    return int(store.con.execute("SELECT count(*) FROM feature_words WHERE signatures IS NULL "
                                 "AND n_features > 0").fetchall()[0][0])


def backfill_signatures(store: Store, vocab, chunk_images: int) -> int:
    """Hamming signatures of photos assigned before the vocabulary had an embedding.

    Their words are kept (the vocabulary is the same); each chunk of photos is one
    transaction, so an interrupted run resumes with the photos still without signatures.

    Returns
    -------
    int, photos given signatures
    """
    import pyarrow as pa

    he = getattr(vocab, "he_", None)
    if he is None:
        return 0
    ids = store.query_df("SELECT image_id FROM feature_words WHERE signatures IS NULL AND n_features > 0 "
                         "ORDER BY image_id")["image_id"]
    done = 0
    for s in range(0, len(ids), chunk_images):
        part = [int(i) for i in ids[s:s + chunk_images]]
        r = store.query_df("SELECT image_id, words FROM feature_words WHERE image_id IN "
                           "(SELECT unnest(?::INTEGER[]))", [part])
        words = {int(i): decode_array(b, np.int32) for i, b in zip(r["image_id"], r["words"], strict=True)}
        img, sig = [], []
        for i, _, d in iter_features(store, part, batch=chunk_images):
            w = words.get(int(i))
            if w is not None and len(w) == len(d):
                img.append(int(i))
                sig.append(encode_array(he.signatures(rootsift(d), w), np.uint64))
        tbl = pa.table({"image_id": pa.array(img, pa.int32()), "sig": pa.array(sig, pa.binary())})
        with store.transaction():
            store.con.register("_he_sigs", tbl)
            try:
                store.con.execute("UPDATE feature_words SET signatures = _he_sigs.sig FROM _he_sigs "
                                  "WHERE feature_words.image_id = _he_sigs.image_id").fetchall()
            finally:
                store.con.unregister("_he_sigs")
        done += len(img)
    return done
