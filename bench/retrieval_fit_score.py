"""Fit the retrieval score's logistic model (``index.retrieval.FUSION_LOGIT``) on tuning photos.

The score of a retrieved photo is the estimated probability that it shows the query's place,
``1 / (1 + exp(-(b0 + b1 ln(sim + 1e-4) + b2 ln(1 + inliers))))`` of the re-rank's
Hamming-embedding similarity ``sim`` and spatial inliers (:func:`index.retrieval.fuse_scores`).
This script fits ``(b0, b1, b2)``: every photo of a set is a query against the rest, and every
photo the re-rank checked (its shortlist: all of them when the set has at most ``shortlist``
+ 1 photos) is an example, labelled by whether INDEX.csv gives both photos the same
``place_label``. scikit-learn's ``LogisticRegression`` (C = 1e4: nearly unregularised).
The default score (``fusion='verified'``) is this probability, an unverified photo's scaled
below every verified one's (:func:`index.retrieval.fuse_scores`); ``--fusion verified_only``
fits the variant whose unverified photos' inliers count 0.

Only tuning sets (``tune62``, ``mixed226``: ``../shared/data`` without ``validation/``); the
validation set is refused. Prints the coefficients to put in ``FUSION_LOGIT``, the pairs used,
and the share of same-place pairs in score bands under the fitted and the current constants.

    nice .venv/bin/python bench/retrieval_fit_score.py [--sets tune62 | --db DB ...] [--fusion verified]
        [--out FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.measure import run_finished, run_started, timed  # noqa: E402
from bench.retrieval_unseen import prepare  # noqa: E402

BANDS = (0.0, 0.1, 0.5, 0.9, 1.0 + 1e-9)


def examples(db: str, labels: dict[int, str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(similarity, inliers, same place) of every checked (query, photo) pair of a set."""
    from index.retrieval import RetrieveConfig, open_retriever
    from index.store import Store

    cfg = dataclasses.replace(RetrieveConfig(), fusion="sim")
    sims, inl, same = [], [], []
    with Store(db, read_only=True) as store:
        retr = open_retriever(store, cfg)
        ids = [int(i) for i in retr.ivf.image_ids_]
        retr.prefetch(ids)
        for i in ids:
            kp, words = retr._get([i])[i]
            sig = retr.signatures(i)
            if sig is None:
                raise SystemExit(f"{db}: photo {i} has no Hamming signatures (run retrieve first)")
            # the shortlist comes first and is what the re-rank scored with the embedding
            for h in retr.query(kp, words, k=len(ids) - 1, exclude_image_id=i, signatures=sig)[:cfg.shortlist]:
                sims.append(h.similarity)
                inl.append(h.n_inliers)
                same.append(labels[i] == labels[h.image_id])
    return np.array(sims), np.array(inl), np.array(same)


def features(sim: np.ndarray, inl: np.ndarray, verified_only: bool = False) -> np.ndarray:
    """The model's inputs; ``verified_only``: inliers of an unverified check count 0."""
    from index.retrieval import RetrieveConfig

    if verified_only:
        inl = np.where(inl >= RetrieveConfig().min_spatial_inliers, inl, 0)
    return np.c_[np.log(np.maximum(sim, 0) + 1e-4), np.log1p(inl)]


def bands(p: np.ndarray, y: np.ndarray) -> list[dict]:
    out = []
    for lo, hi in zip(BANDS[:-1], BANDS[1:], strict=True):
        m = (p >= lo) & (p < hi)
        out.append({"score": f"[{lo:g}, {min(hi, 1):g}{']' if hi > 1 else ')'}", "pairs": int(m.sum()),
                    "same_place_share": round(float(y[m].mean()), 4) if m.any() else None})
    return out


def main() -> None:
    from sklearn.linear_model import LogisticRegression

    from index.retrieval import FUSION_LOGIT

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sets", nargs="+", default=["tune62"], choices=["tune62", "mixed226"])
    ap.add_argument("--fusion", default="verified", choices=["verified", "verified_only"],
                    help="verified_only: the inliers of an unverified photo count 0")
    ap.add_argument("--db", nargs="+", default=None,
                    help="tuning databases with INDEX.csv's photos as images 1..n (retrieval_transfer.py's "
                         "'labelled' collection) instead of --sets")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    res: dict = {**run_started(), "sets": args.db or args.sets, "fusion": args.fusion}
    parts = []
    with timed(res, "examples"):
        if args.db:
            from bench.features_common import index_rows

            labels = {i: (r["place_label"] if r["place_label"] != "geotag_single" else f"single_{i}")
                      for i, r in enumerate(index_rows(), start=1)}
            if any("validation" in d for d in args.db):
                raise SystemExit("validation photos are for reporting only: no fit on them")
            parts = [examples(d, labels) for d in args.db]
        else:
            for s in args.sets:
                db, labels = prepare(s, args.workers)
                parts.append(examples(db, labels))
    sim, inl, y = (np.concatenate(x) for x in zip(*parts, strict=True))
    X = features(sim, inl, args.fusion == "verified_only")
    current = FUSION_LOGIT
    model = LogisticRegression(C=1e4, max_iter=1000).fit(X, y)
    coef = (round(float(model.intercept_[0]), 3), round(float(model.coef_[0][0]), 3),
            round(float(model.coef_[0][1]), 3))

    def prob(c):
        return 1 / (1 + np.exp(-(c[0] + X @ np.array(c[1:]))))

    res.update({"pairs": int(len(y)), "same_place_pairs": int(y.sum()), "fitted": coef,
                "current": list(current),
                "bands_fitted": bands(prob(coef), y), "bands_current": bands(prob(current), y)})
    run_finished(res)
    text = json.dumps(res, indent=2)
    print(text)
    print(f"FUSION_LOGIT = {coef}  # on {len(y)} pairs of {', '.join(res['sets'])}")
    if args.out:
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
