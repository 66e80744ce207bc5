"""Nearest scene neighbours over several descriptors, each counting equally (im2gps).

im2gps compared each descriptor with its own distance (chi-squared for histograms, L1/L2 for
Gist and tiny images), divided each distance by a per-descriptor normaliser so none dominates,
and summed. :class:`DescriptorIndex` does this in two steps so it scales:

1. **Shortlist with faiss** over one combined embedding in which squared L2 equals the
   weighted sum of the per-descriptor squared distances, each divided by its median over
   random database pairs. Histograms enter through their square root (the Hellinger
   embedding, whose L2 distance approximates chi-squared). The faiss index is any
   ``index_factory`` string: ``Flat`` (exact) for small databases, ``PCA..,IVF..,PQ..`` for
   millions (see ``bench/geoloc_scale.py``).
2. **Re-rank the shortlist exactly**: sum over descriptors of ``weight * d / median(d)`` with the
   true metric (chi-squared, L2 or L1).
"""

from __future__ import annotations

from dataclasses import dataclass

import faiss
import numpy as np

from geoloc.descriptors import DEFAULT_KINDS, KIND_WEIGHTS, KINDS, parse_kinds
from index.config import setting, show_comma


def parse_weights(value: str | tuple[float, ...] | None) -> tuple[float, ...] | None:
    """``"2,1,1"`` -> ``(2.0, 1.0, 1.0)`` (``ValueError`` when not numbers)."""
    if value is None or value == "":
        return None
    if not isinstance(value, str):
        return tuple(float(x) for x in value)
    try:
        return tuple(float(x) for x in value.split(","))
    except ValueError:
        raise ValueError(f"weights must be numbers, got {value!r}") from None


@dataclass(frozen=True)
class IndexConfig:
    """How the database is searched.

    Attributes
    ----------
    kinds : descriptor kinds used (keys of geoloc.descriptors.KINDS)
    weights : one weight per kind (None: each kind's :data:`geoloc.descriptors.KIND_WEIGHTS`
        weight, 2 for gist_5x5 and lab and 1 for the rest, chosen on the Im2GPS3k tune authors)
    shortlist : candidates fetched from faiss and re-ranked exactly
    factory : faiss index_factory string over the combined embedding
    nprobe : inverted lists visited (IVF factories only)
    gist_metric : 'l2' or 'l1' for Gist (im2gps used L1 for Gist)
    scale_pairs : random database pairs used to find each descriptor's median distance
    seed : randomness of the pair sample
    """

    kinds: tuple[str, ...] = setting(
        DEFAULT_KINDS, "Descriptors searched (comma-separated; must have been described).",
        parse=parse_kinds, show=show_comma, metavar="KIND,...")
    weights: tuple[float, ...] | None = setting(None, "One weight per kind.", parse=parse_weights,
                                                metavar="W,...", default_help="2 for gist_5x5 and lab, 1 for the rest")
    shortlist: int = setting(1000, "Candidates fetched from faiss and re-ranked exactly.", min=1)
    factory: str = setting("Flat", "faiss index_factory string over the combined embedding.")
    nprobe: int = setting(32, "Inverted lists visited (IVF factories only).", min=1)
    gist_metric: str = setting("l2", "Distance between Gist descriptors (im2gps used L1).", choices=("l2", "l1"))
    scale_pairs: int = setting(4000, "Random database pairs giving each descriptor's median distance.", min=1)
    seed: int = setting(0, "Seed of the pair sample.")

    def __post_init__(self):
        parse_kinds(self.kinds)
        if self.weights is not None and (len(self.weights) != len(self.kinds) or any(w < 0 for w in self.weights)):
            raise ValueError(f"need {len(self.kinds)} non-negative weights (one per kind: {','.join(self.kinds)})")


def metric_of(kind: str, cfg: IndexConfig) -> str:
    m = KINDS[kind]["metric"]
    if kind.startswith("gist"):
        m = cfg.gist_metric
    return m


def pair_distance(a: np.ndarray, b: np.ndarray, metric: str) -> np.ndarray:
    """Row-wise distance between ``a`` and ``b``.

    Parameters
    ----------
    a : (N, d) or (d,) float32
    b : (N, d) float32
    metric : 'l2', 'l1' or 'chi2' (``0.5 * sum (a - b)^2 / (a + b)``, for histograms)

    Returns
    -------
    (N,) float32
    """
    diff = a - b
    if metric == "l2":
        return np.sqrt(np.einsum("ij,ij->i", diff, diff))
    if metric == "l1":
        return np.abs(diff).sum(axis=1)
    if metric == "chi2":
        s = a + b
        return 0.5 * np.sum(np.where(s > 0, diff * diff / np.maximum(s, 1e-12), 0.0), axis=1)
    raise ValueError(f"unknown metric {metric!r}")


def embed(x: np.ndarray, metric: str) -> np.ndarray:
    """The vector whose L2 distance stands in for ``metric`` in the faiss shortlist."""
    x = np.asarray(x, np.float32)
    return np.sqrt(np.maximum(x, 0)) if metric == "chi2" else x


class DescriptorIndex:
    """kNN over several scene descriptors with per-descriptor normalised distances.

    Parameters
    ----------
    cfg : IndexConfig

    Attributes
    ----------
    scales_ : dict kind -> float, median exact distance between random database pairs
    emb_scales_ : dict kind -> float, median squared embedding distance (shortlist weights)
    index_ : faiss.Index over the combined embedding
    n_ : int, database size
    """

    def __init__(self, cfg: IndexConfig = IndexConfig()):
        self.cfg = cfg

    def _weights(self) -> dict[str, float]:
        w = self.cfg.weights or tuple(KIND_WEIGHTS.get(k, 1.0) for k in self.cfg.kinds)
        if len(w) != len(self.cfg.kinds):
            raise ValueError(f"{len(w)} weights for {len(self.cfg.kinds)} descriptor kinds")
        return dict(zip(self.cfg.kinds, map(float, w), strict=True))

    def combined(self, descriptors: dict[str, np.ndarray]) -> np.ndarray:
        """(N, sum d) float32 combined embedding (after :meth:`fit`)."""
        w = self._weights()
        parts = [embed(descriptors[k], metric_of(k, self.cfg)) * np.float32(np.sqrt(w[k] / self.emb_scales_[k]))
                 for k in self.cfg.kinds]
        return np.ascontiguousarray(np.concatenate(parts, axis=1), np.float32)

    def fit(self, descriptors: dict[str, np.ndarray]) -> DescriptorIndex:
        """Learn the normalisers and build the faiss index.

        Parameters
        ----------
        descriptors : dict kind -> (N, d_kind) float32, rows aligned across kinds
        """
        missing = [k for k in self.cfg.kinds if k not in descriptors]
        if missing:
            raise ValueError(f"descriptors lack kind(s) {', '.join(missing)}")
        n = len(descriptors[self.cfg.kinds[0]])
        if n == 0:
            raise ValueError("the geolocation database is empty")
        self.n_ = n
        self.data_ = {k: np.ascontiguousarray(descriptors[k], np.float32) for k in self.cfg.kinds}
        rng = np.random.default_rng(self.cfg.seed)
        i = rng.integers(0, n, self.cfg.scale_pairs)
        j = rng.integers(0, n, self.cfg.scale_pairs)
        keep = i != j
        i, j = (i[keep], j[keep]) if keep.any() else (i, j)
        self.scales_, self.emb_scales_ = {}, {}
        for k in self.cfg.kinds:
            x = self.data_[k]
            m = metric_of(k, self.cfg)
            self.scales_[k] = float(max(np.median(pair_distance(x[i], x[j], m)), 1e-12))
            e = embed(x[i], m) - embed(x[j], m)
            self.emb_scales_[k] = float(max(np.median(np.einsum("ij,ij->i", e, e)), 1e-12))
        comb = self.combined(self.data_)
        self.index_ = build_faiss_index(comb, self.cfg.factory, nprobe=self.cfg.nprobe, seed=self.cfg.seed)
        return self

    def search(self, queries: dict[str, np.ndarray], k: int) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` nearest database rows of each query.

        Parameters
        ----------
        queries : dict kind -> (Q, d_kind) float32
        k : int

        Returns
        -------
        dist : (Q, k') float32, combined normalised distance, ascending (k' = min(k, N))
        idx : (Q, k') int64, database rows
        """
        k = min(k, self.n_)
        w = self._weights()
        comb = self.combined(queries)
        s = min(max(self.cfg.shortlist, k), self.n_)
        _, cand = self.index_.search(comb, s)
        q = len(comb)
        dist = np.full((q, k), np.inf, np.float32)
        idx = np.full((q, k), -1, np.int64)
        for r in range(q):
            c = cand[r][cand[r] >= 0]
            tot = np.zeros(len(c), np.float64)
            for kind in self.cfg.kinds:
                d = pair_distance(queries[kind][r][None, :].astype(np.float32), self.data_[kind][c],
                                  metric_of(kind, self.cfg))
                tot += w[kind] * d / self.scales_[kind]
            top = np.argsort(tot, kind="stable")[:k]
            dist[r, :len(top)] = tot[top]
            idx[r, :len(top)] = c[top]
        return dist, idx


def build_faiss_index(x: np.ndarray, factory: str, nprobe: int, seed: int,
                      train_size: int = 200_000, chunk: int = 500_000) -> faiss.Index:
    """A faiss index over ``x`` (trained on a sample, filled in chunks).

    Parameters
    ----------
    x : (N, d) float32, or any object with ``__len__`` and slicing returning float32 rows
    factory : faiss index_factory string (L2 metric)
    nprobe : inverted lists visited per query (IVF indexes)

    Returns
    -------
    faiss.Index
    """
    d = x.shape[1]
    index = faiss.index_factory(d, factory)
    _no_polysemous(index)
    if not index.is_trained:
        n = len(x)
        rng = np.random.default_rng(seed)
        sel = np.sort(rng.choice(n, size=min(n, train_size), replace=False))
        index.train(np.ascontiguousarray(x[sel], np.float32))
    for s in range(0, len(x), chunk):
        index.add(np.ascontiguousarray(x[s:s + chunk], np.float32))
    set_nprobe(index, nprobe)
    return index


def _no_polysemous(index: faiss.Index) -> None:
    # index_factory's "IVF..,PQ.." turns on polysemous training, which costs ~20x the PQ
    # training itself and only helps Hamming-filtered search, which we do not use.
    try:
        ivf = faiss.downcast_index(faiss.extract_index_ivf(index))
        if hasattr(ivf, "do_polysemous_training"):
            ivf.do_polysemous_training = False
    except (RuntimeError, AttributeError):
        pass


def set_nprobe(index: faiss.Index, nprobe: int) -> None:
    """Set ``nprobe`` on the IVF part of an index (no-op for flat indexes)."""
    try:
        faiss.extract_index_ivf(index).nprobe = nprobe
    except (RuntimeError, AttributeError):
        pass
