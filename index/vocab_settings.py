"""The vocabulary's settings (`placemine vocab`) and how their ``auto`` values resolve.

:class:`VocabConfig` holds what a user sets; the ``resolve_*`` functions turn an ``auto``
(and :func:`default_n_words` an unset word count) into the concrete choice for a vocabulary
of ``n_words`` words, with the measurements that chose the thresholds beside them. Training
(:mod:`index.vocabulary`), assignment (:mod:`index.vocab_assign`) and the stage
(:mod:`index.vocab`) all read them from here.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from index.config import setting
from index.store import config_hash

MIN_WORDS, MAX_WORDS = 2**12, 2**20
MIN_TRAIN_PER_WORD = 16
# Up to this many words the exact index (`predict`, the drift test's quantization error) is a
# flat search; above it the HNSW graph. Photos are never assigned by the flat search: its cost
# is descriptors x words, and the default word count grows with the collection, so assigning
# the collection grew quadratically (bench/scale.py, run of 2a7b20a: 751 of the retrieve stage's 880 s at
# 1,000 synthetic photos, 16,384 words). The graph's cost grows ~log(words); see
# docs/retrieval.md "Word assignment" for its seconds and mAP.
FLAT_MAX_WORDS = 2**14
# k-means++ seeding (scikit-learn's, on a subsample) only for small vocabularies: its cost is
# sequential in k, and above a few hundred words random seeding loses little on real
# descriptors (faiss' default; the big vocabularies of the literature are seeded so).
KMEANSPP_MAX_WORDS = 512
KMEANSPP_POINTS_PER_WORD = 4
# From this many words on, k-means is approximate (AKM): below it an exact search of a few
# hundred centroids is as cheap as any approximate index.
AKM_MIN_WORDS = 2048
# From this many words on, AKM's assignment scores the same IVF cells and probes by matrix
# products (index/akm.py) instead of faiss' IVF scanner, which computes one 128-d distance at a
# time. On the 979k sampled descriptors of a 1,000-photo synthetic collection, 32,768 words:
# 14.9 s against 24.0 s wall an iteration (26 vs 46 CPU s), objective equal to 0.01 %; at
# 8,192 words the scanner is cheaper (14.6 vs 23.1 CPU s), its cells being small.
AKM_LISTS_MIN_WORDS = 2**15


def default_n_words(n_descriptors: int, max_train: int | None) -> int:
    """A vocabulary size for a collection with this many descriptors.

    About one word per 128 descriptors (4,096 words for 0.5M descriptors, as in the anchor
    measurements), rounded to a power of two and clipped to 2^12 .. 2^20, and never more
    than k-means can train: at least :data:`MIN_TRAIN_PER_WORD` (16) training descriptors per
    word, counted in the sample k-means sees (at most ``max_train``), not in the collection.
    Philbin et al. (2007) trained their 1M words on 16.7M descriptors, ~16 a word. Without
    the sample's bound a 5,000-photo synthetic collection (11.9M descriptors) asked for
    131,072 words of a 1M-descriptor sample, 7 descriptors a word.
    Tiny collections (tests) get fewer words by the same rule.

    Parameters
    ----------
    n_descriptors : int
        Descriptors of the collection.
    max_train : int, optional
        The most descriptors k-means samples (:attr:`VocabConfig.max_train`); None: all.
    """
    if n_descriptors <= 0:
        raise ValueError("no descriptors to build a vocabulary from")
    k = 2 ** round(math.log2(max(1.0, n_descriptors / 128.0)))
    k = int(min(max(k, MIN_WORDS), MAX_WORDS))
    n_train = n_descriptors if max_train is None else min(n_descriptors, int(max_train))
    cap = 2 ** int(math.floor(math.log2(max(2, n_train // MIN_TRAIN_PER_WORD))))
    return int(max(2, min(k, cap)))


def _resolve(option: str, value: str, auto: str, choices: tuple[str, ...]) -> str:
    """``auto``'s choice, or ``value`` itself when it is one of ``choices``."""
    if value == "auto":
        return auto
    if value not in choices:
        raise ValueError(f"unknown {option} {value!r}")
    return value


def resolve_method(method: str, n_words: int) -> str:
    """The k-means method of :class:`VocabConfig` ``method`` for ``n_words`` words: ``auto`` is
    ``akm`` from :data:`AKM_MIN_WORDS` words on, ``flat`` below."""
    return _resolve("method", method, "akm" if n_words >= AKM_MIN_WORDS else "flat", ("flat", "akm", "two-level"))


def resolve_akm_index(akm_index: str, n_words: int) -> str:
    """AKM's assignment index: ``auto`` is ``lists`` from :data:`AKM_LISTS_MIN_WORDS` words on,
    ``ivf`` below."""
    return _resolve("akm_index", akm_index, "lists" if n_words >= AKM_LISTS_MIN_WORDS else "ivf",
                    ("ivf", "lists", "hnsw"))


def resolve_init(init: str, n_words: int) -> str:
    """k-means seeding: ``auto`` is ``kmeans++`` up to :data:`KMEANSPP_MAX_WORDS` words, ``random``
    above."""
    return _resolve("init", init, "kmeans++" if n_words <= KMEANSPP_MAX_WORDS else "random", ("kmeans++", "random"))


def resolve_kind(index_kind: str, n_words: int) -> str:
    """The exact word index: ``auto`` is ``flat`` up to :data:`FLAT_MAX_WORDS` words, ``hnsw``
    above."""
    return _resolve("index_kind", index_kind, "flat" if n_words <= FLAT_MAX_WORDS else "hnsw", ("flat", "hnsw"))


@dataclass(frozen=True)
class VocabConfig:
    """Settings of `placemine vocab`.

    Parameters
    ----------
    n_words : int, optional
        Vocabulary size; default :func:`default_n_words` of the collection.
    max_train : int
        At most this many descriptors sampled (uniformly over all features) for k-means;
        bounds memory at ``512 * max_train`` bytes.
    points_per_word : int
        k-means trains on at most ``points_per_word * n_words`` sampled descriptors (also
        faiss' ``max_points_per_centroid``; 256 is faiss' own default). Fewer points (64)
        or iterations (10) cost retrieval quality on real photos (mAP 0.812 -> 0.78-0.79,
        ``bench/results/retrieval_vocab.json``); approximate k-means makes the full setting cheap.
    n_iter : int
        Lloyd iterations.
    seed : int
    index_kind : {'auto', 'flat', 'hnsw'}
        The exact word index of the drift test's quantization error (see
        :class:`Vocabulary`); photos are assigned through the HNSW graph whatever it is.
    method : {'auto', 'flat', 'akm', 'two-level'}
        k-means method (see :class:`Vocabulary`); ``auto`` is approximate k-means from
        2,048 words on.
    akm_index : {'auto', 'ivf', 'lists', 'hnsw'}
        The approximate index of AKM's iterations (see :class:`Vocabulary`). A vocabulary
        stored under ``ivf`` (the default before ``auto``) is kept under ``auto``: both are
        the same k-means up to the approximate assignment, so a changed default is no reason
        to rebuild.
    retrain_growth, retrain_drift : float
        When a vocabulary is stored already, it is kept unless the collection has grown past
        ``retrain_growth`` times the photos it was trained on, or the new photos'
        descriptors lie farther from their words than ``retrain_drift`` times held-out
        training descriptors do (:func:`vocabulary_drift`).
    rebuild : bool
        Rebuild whatever the drift test says.
    """

    n_words: int | None = setting(None, "Vocabulary size.", flags=("--words",), min=2, max=2**20,
                                  default_help="one per 128 descriptors, 2^12..2^20, at most one per 16 sampled (32,768 at the default --max-train)")
    max_train: int = setting(1_000_000, "Descriptors sampled for k-means.", min=100)
    points_per_word: int = setting(256, "k-means trains on at most this many sampled descriptors per word.",
                                   min=1)
    n_iter: int = setting(20, "k-means iterations.", flags=("--iterations",), min=1)
    seed: int = setting(0, "Sampling and k-means seed.")
    index_kind: str = setting("auto", "faiss index of the exact word search (drift test); photos are "
                                      "assigned through the HNSW graph.", flags=("--index",),
                              choices=("auto", "flat", "hnsw"))
    method: str = setting("auto", "k-means: exact (flat), approximate with an IVF/HNSW assignment index "
                                  "(akm, Philbin et al. 2007) or two-level; auto = akm from 2,048 words.",
                          choices=("auto", "flat", "akm", "two-level"))
    akm_index: str = setting("auto", "Assignment index of the approximate k-means iterations: faiss' IVF "
                                     "scanner, the same IVF cells scored by matrix products (lists) or "
                                     "HNSW; auto = lists from 32,768 words.",
                             choices=("auto", "ivf", "lists", "hnsw"))
    retrain_growth: float = setting(2.0, "Retrain the stored vocabulary when the collection has grown to more "
                                         "than this many times the photos it was trained on.", min=1)
    retrain_drift: float = setting(1.25, "Retrain when new photos' descriptors lie this many times farther "
                                         "(mean squared distance to their word) than held-out training "
                                         "descriptors.", min=1)
    rebuild: bool = setting(False, "Rebuild the vocabulary even when the stored one passes the drift test.")

    def __post_init__(self):
        if self.n_words is not None and not (2 <= self.n_words <= MAX_WORDS):
            raise ValueError(f"n_words must be in 2 .. {MAX_WORDS}")
        if self.points_per_word < 1 or self.n_iter < 1 or self.max_train < 2:
            raise ValueError("points_per_word, n_iter and max_train must be positive")
        if self.method not in ("auto", "flat", "akm", "two-level"):
            raise ValueError(f"unknown method {self.method!r}")
        if self.akm_index not in ("auto", "ivf", "lists", "hnsw"):
            raise ValueError(f"unknown akm_index {self.akm_index!r}")
        if self.index_kind not in ("auto", "flat", "hnsw"):
            raise ValueError(f"unknown index_kind {self.index_kind!r}")
        if self.retrain_growth < 1 or self.retrain_drift < 1:
            raise ValueError("retrain_growth and retrain_drift must be at least 1")

    def settings_hash(self) -> str:
        """A hash of the settings that shape the vocabulary (the drift test's left out): a
        stored vocabulary built with other settings is rebuilt."""
        d = dataclasses.asdict(self)
        for k in _REUSE_SETTINGS:
            d.pop(k)
        if d["akm_index"] == "auto":
            # hashed as the default it replaced: a vocabulary stored under 'ivf' is kept
            d["akm_index"] = "ivf"
        return config_hash(d)


# settings of when to rebuild, not of what is built
_REUSE_SETTINGS = ("retrain_growth", "retrain_drift", "rebuild")
# descriptors held out of k-means to measure the quantization error of unseen descriptors
