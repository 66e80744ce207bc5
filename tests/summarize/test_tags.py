"""Tag ranking on a toy collection."""

from __future__ import annotations

import numpy as np

from summarize.tags import TagConfig, distinctive_tags


def _toy():
    # 3 clusters of 4 photos and 2 photos in none; tags per photo
    photos = [
        (0, ["eiffel", "paris", "travel"]), (0, ["eiffel", "travel"]), (0, ["eiffel", "night"]),
        (0, ["paris", "travel"]),
        (1, ["louvre", "paris", "travel"]), (1, ["louvre", "museum"]), (1, ["louvre", "travel"]),
        (1, ["paris"]),
        (2, ["colosseum", "rome", "travel"]), (2, ["colosseum"]), (2, ["rome", "eiffel"]),
        (2, ["travel"]),
        (-1, ["travel"]), (-1, ["paris", "me"]),
    ]
    vocab = np.array(sorted({t for _, ts in photos for t in ts}), object)
    idx = {t: i for i, t in enumerate(vocab)}
    labels = np.array([c for c, _ in photos])
    tp = np.array([i for i, (_, ts) in enumerate(photos) for _ in ts])
    tt = np.array([idx[t] for _, ts in photos for t in ts])
    return labels, tp, tt, vocab


def test_distinctive_tags_name_the_clusters():
    labels, tp, tt, vocab = _toy()
    out = distinctive_tags(labels, tp, tt, vocab, cfg=TagConfig(top_k=3, min_photos=2))
    assert [t for t, _ in out[0]][0] == "eiffel"
    assert [t for t, _ in out[1]][0] == "louvre"
    assert [t for t, _ in out[2]][:2] == ["colosseum", "rome"]
    for tags in out:
        assert "travel" not in [t for t, _ in tags]  # everywhere: not distinctive
        assert "paris" not in [t for t, _ in tags]  # the city's tag is no landmark's name
        scores = [s for _, s in tags]
        assert scores == sorted(scores, reverse=True) and all(s > 0 for s in scores)
    # "museum" is on one photo only: below min_photos
    assert "museum" not in [t for t, _ in out[1]]
    # hand-computed: eiffel is on 3/4 of cluster 0 and 4/14 of the collection
    s = dict(out[0])["eiffel"]
    assert np.isclose(s, 0.75 * np.log(0.75 / (4 / 14)))


def test_duplicates_empty_and_small_clusters():
    labels, tp, tt, vocab = _toy()
    dup = distinctive_tags(labels, np.concatenate([tp, tp]), np.concatenate([tt, tt]), vocab)
    assert dup == distinctive_tags(labels, tp, tt, vocab)
    assert distinctive_tags(labels, np.zeros(0, int), np.zeros(0, int), vocab, 3) == [[], [], []]
    # a one-photo cluster: min_photos shrinks to its size
    one = distinctive_tags(np.array([0, 1, 1, -1]), np.array([0, 1, 2]), np.array([0, 1, 1]),
                           np.array(["solo", "pair"], object))
    assert one[0][0][0] == "solo" and one[1][0][0] == "pair"
