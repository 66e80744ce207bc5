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
    # a 14-photo toy cannot be significant at 0.01: ranking alone here
    out = distinctive_tags(labels, tp, tt, vocab, cfg=TagConfig(top_k=3, min_photos=2, max_p_value=1.0))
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


def test_chance_fluctuations_are_not_names():
    """72 photos, 3 places of 24: the name on 17 of a place's photos passes Fisher's test, a
    generic tag on 3 of them (4 in the collection) does not, though its lift is 2.25."""
    from scipy.stats import hypergeom

    labels = np.repeat([0, 1, 2], 24)
    tp = np.concatenate([np.arange(17), [0, 5, 9, 40]])
    tt = np.concatenate([np.zeros(17, int), np.ones(4, int)])
    vocab = np.array(["r0_p0", "2007"], object)
    out = distinctive_tags(labels, tp, tt, vocab)
    assert [t for t, _ in out[0]] == ["r0_p0"]
    assert hypergeom.sf(2, 72, 4, 24) > 0.1
    loose = distinctive_tags(labels, tp, tt, vocab, cfg=TagConfig(max_p_value=1.0))
    assert [t for t, _ in loose[0]] == ["r0_p0", "2007"]


def test_duplicates_empty_and_small_clusters():
    labels, tp, tt, vocab = _toy()
    dup = distinctive_tags(labels, np.concatenate([tp, tp]), np.concatenate([tt, tt]), vocab,
                           cfg=TagConfig(max_p_value=1.0))
    assert dup == distinctive_tags(labels, tp, tt, vocab, cfg=TagConfig(max_p_value=1.0))
    assert distinctive_tags(labels, np.zeros(0, int), np.zeros(0, int), vocab, 3) == [[], [], []]
    # a one-photo cluster: min_photos shrinks to its size
    one = distinctive_tags(np.array([0, 1, 1, -1]), np.array([0, 1, 2]), np.array([0, 1, 1]),
                           np.array(["solo", "pair"], object), cfg=TagConfig(max_p_value=1.0))
    assert one[0][0][0] == "solo" and one[1][0][0] == "pair"
