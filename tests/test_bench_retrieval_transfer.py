"""bench/retrieval_transfer.py: which photos are queries, per-set AP, and the regression rule."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.retrieval_transfer import choose, per_set_ap, place_labels, sets_without_queries  # noqa: E402

ROWS = [{"place_label": "castle", "dataset": "castles"}, {"place_label": "castle", "dataset": "castles"},
        {"place_label": "arezzo_exif_samples", "dataset": "misc"},
        {"place_label": "arezzo_exif_samples", "dataset": "misc"},
        {"place_label": "geotag_single", "dataset": "misc"}]


def test_unrelated_photos_under_one_label_are_distractors_not_a_set():
    labels = place_labels(ROWS)
    sets = {i: r["dataset"] for i, r in enumerate(ROWS, start=1)}
    # the two Arezzo street views are two places: neither is a query, and "misc" has no AP
    assert labels[3] != labels[4] and labels[1] == labels[2] == "castle"
    assert sets_without_queries(labels, sets) == ["misc"]
    aps = per_set_ap(labels, sets, {1: [3, 2, 4], 2: [1], 3: [1, 2], 4: [3], 5: [1]})
    assert aps == {"castles": 0.75}  # (1/2 + 1) / 2; before, "misc" scored 0 for ranking castles first


def test_a_variant_that_helps_the_mean_but_loses_more_than_005_on_a_set_is_a_regression():
    table = {"base": {"a": 0.8, "b": 0.8, "c": 0.8},
             "mean_up": {"a": 1.0, "b": 1.0, "c": 0.74},   # mean 0.913, c -0.06
             "small": {"a": 0.85, "b": 0.8, "c": 0.8}}
    got = choose(table, ["a", "b", "c"], "base")
    assert got["regressions"] == {"mean_up": {"c": -0.06}}
    # the leximin-best (worst set first) of those within 0.05 of the base on every set
    assert got["default"] == "small"
    # held out c, the variant best on a and b is mean_up, scored 0.74 there: the honest figure
    assert got["loso"]["c"] == {"chosen": "mean_up", "AP": 0.74} and got["loso_worst"] == 0.74
