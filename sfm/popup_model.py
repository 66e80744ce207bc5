"""The ground / vertical / sky classifier of image regions: boosted trees (scikit-learn's
histogram gradient boosting) fitted once, then kept as plain arrays and evaluated with numpy.

The model persists as an ``.npz`` of numbers (loaded with ``allow_pickle=False``: no code runs
when it is read), as the project keeps every learned model as data. The shipped model
``sfm/data/popup_model.npz`` is built by ``placemine popup-train`` (see that command).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

CLASSES = ("ground", "vertical", "sky")
DEFAULT_MODEL = Path(__file__).resolve().parent / "data" / "popup_model.npz"
# Bumped when the region features change meaning: a model fitted on other features is refused.
FEATURES_VERSION = 1


class GeometricClassifier:
    """Boosted trees over region features, scikit-learn style (``fit`` returns self, learned
    attributes end in ``_``). Its settings have no defaults: ``placemine popup-train`` passes
    ``PopupTrainConfig``'s, :meth:`load` the stored ones.

    Parameters
    ----------
    max_iter : int
        Boosting iterations (one tree per class each).
    learning_rate : float
    max_leaf_nodes : int
    l2_regularization : float
    seed : int
        Randomness of the fit (the trees do not subsample by default; kept for the habit).

    Attributes
    ----------
    feature_, threshold_, left_, right_, value_, is_leaf_, missing_left_ : (N,) arrays
        Every tree's nodes, concatenated; ``left_``/``right_`` index this array.
    roots_ : (T,) int32 root node of each tree; tree_class_ : (T,) int32 the class it scores
    baseline_ : (C,) float64 raw score before any tree
    n_features_in_ : int
    """

    def __init__(self, max_iter: int, learning_rate: float, max_leaf_nodes: int, l2_regularization: float,
                 seed: int):
        self.max_iter = max_iter
        self.learning_rate = learning_rate
        self.max_leaf_nodes = max_leaf_nodes
        self.l2_regularization = l2_regularization
        self.seed = seed

    def fit(self, X: np.ndarray, y: np.ndarray, sample_weight: np.ndarray | None = None) -> GeometricClassifier:
        """Fit on region features ``X`` (n, F) float and classes ``y`` (n,) in 0..2."""
        from sklearn.ensemble import HistGradientBoostingClassifier

        X = np.asarray(X, np.float64)
        y = np.asarray(y, np.int64)
        if set(np.unique(y).tolist()) != {0, 1, 2}:
            raise ValueError("training regions must include all three classes (ground, vertical, sky)")
        hgb = HistGradientBoostingClassifier(
            max_iter=self.max_iter, learning_rate=self.learning_rate, max_leaf_nodes=self.max_leaf_nodes,
            l2_regularization=self.l2_regularization, early_stopping=False, random_state=self.seed)
        hgb.fit(X, y, sample_weight=sample_weight)
        self._export(hgb)
        self.n_features_in_ = X.shape[1]
        return self

    def _export(self, hgb) -> None:
        # scikit-learn keeps the fitted trees in `_predictors` (iterations x classes of
        # TreePredictor with a structured `nodes` array) and the starting raw score in
        # `_baseline_prediction`; a test checks that the arrays predict what it predicts.
        feats, thr, left, right, val, leaf, miss, roots, cls = ([] for _ in range(9))
        n = 0
        for it in hgb._predictors:
            for c, tree in enumerate(it):
                nd = tree.nodes
                if np.any(nd["is_categorical"]):
                    raise ValueError("categorical splits are not exported")
                roots.append(n)
                cls.append(c)
                feats.append(nd["feature_idx"].astype(np.int32))
                thr.append(nd["num_threshold"].astype(np.float64))
                left.append(nd["left"].astype(np.int32) + n)
                right.append(nd["right"].astype(np.int32) + n)
                val.append(nd["value"].astype(np.float64))
                leaf.append(nd["is_leaf"].astype(bool))
                miss.append(nd["missing_go_to_left"].astype(bool))
                n += len(nd)
        self.feature_ = np.concatenate(feats)
        self.threshold_ = np.concatenate(thr)
        self.left_ = np.concatenate(left)
        self.right_ = np.concatenate(right)
        self.value_ = np.concatenate(val)
        self.is_leaf_ = np.concatenate(leaf)
        self.missing_left_ = np.concatenate(miss)
        self.roots_ = np.asarray(roots, np.int32)
        self.tree_class_ = np.asarray(cls, np.int32)
        self.baseline_ = np.asarray(hgb._baseline_prediction, np.float64).ravel()
        if len(self.baseline_) != len(CLASSES):
            raise ValueError(f"expected {len(CLASSES)} classes, the fit has {len(self.baseline_)}")

    def decision_function(self, X: np.ndarray) -> np.ndarray:
        """Raw class scores (n, 3) float64: the baseline plus every tree's leaf value."""
        X = np.asarray(X, np.float64)
        if X.ndim != 2 or X.shape[1] != self.n_features_in_:
            raise ValueError(f"expected (n, {self.n_features_in_}) features, got {X.shape}")
        rows = np.arange(len(X))[:, None]
        node = np.broadcast_to(self.roots_[None, :], (len(X), len(self.roots_))).copy()
        while True:
            internal = ~self.is_leaf_[node]
            if not internal.any():
                break
            x = X[rows, self.feature_[node]]
            go_left = np.where(np.isnan(x), self.missing_left_[node], x <= self.threshold_[node])
            nxt = np.where(go_left, self.left_[node], self.right_[node])
            node = np.where(internal, nxt, node)
        raw = np.tile(self.baseline_, (len(X), 1))
        for c in range(len(CLASSES)):
            raw[:, c] += self.value_[node[:, self.tree_class_ == c]].sum(1)
        return raw

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """(n, 3) float64 probabilities of ground, vertical, sky (softmax of the raw scores)."""
        raw = self.decision_function(X)
        raw -= raw.max(1, keepdims=True)
        e = np.exp(raw)
        return e / e.sum(1, keepdims=True)

    def predict(self, X: np.ndarray) -> np.ndarray:
        """(n,) int64 class: 0 ground, 1 vertical, 2 sky."""
        return self.decision_function(X).argmax(1)

    _ARRAYS = ("feature_", "threshold_", "left_", "right_", "value_", "is_leaf_", "missing_left_",
               "roots_", "tree_class_", "baseline_")

    def save(self, path: str | os.PathLike, **meta) -> None:
        """Write the trees (and ``meta``: numbers, strings or arrays of them) to an ``.npz``."""
        arrays = {k: getattr(self, k) for k in self._ARRAYS}
        params = {"max_iter": self.max_iter, "learning_rate": self.learning_rate,
                  "max_leaf_nodes": self.max_leaf_nodes, "l2_regularization": self.l2_regularization,
                  "seed": self.seed, "n_features_in": self.n_features_in_,
                  "features_version": FEATURES_VERSION}
        arrays.update({f"param_{k}": np.asarray(v) for k, v in params.items()})
        arrays.update({f"meta_{k}": np.asarray(v) for k, v in meta.items()})
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        with open(path, "wb") as fh:
            np.savez_compressed(fh, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike = DEFAULT_MODEL) -> GeometricClassifier:
        """Read a model written by :meth:`save` (numbers only: ``allow_pickle=False``)."""
        try:
            z = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise ValueError(f"cannot read the pop-up model {path}: {e}") from None
        with z:
            if int(z["param_features_version"]) != FEATURES_VERSION:
                raise ValueError(f"the pop-up model {path} was fitted on features version "
                                 f"{int(z['param_features_version'])}, this code computes {FEATURES_VERSION}: "
                                 "rebuild it with `placemine popup-train`")
            m = cls(max_iter=int(z["param_max_iter"]), learning_rate=float(z["param_learning_rate"]),
                    max_leaf_nodes=int(z["param_max_leaf_nodes"]),
                    l2_regularization=float(z["param_l2_regularization"]), seed=int(z["param_seed"]))
            for k in cls._ARRAYS:
                setattr(m, k, z[k])
            m.n_features_in_ = int(z["param_n_features_in"])
            m.meta_ = {k[5:]: z[k].tolist() for k in z.files if k.startswith("meta_")}
        return m
