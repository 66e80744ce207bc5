"""Tracks from hand-made matches: consistent, inconsistent, chains."""

import numpy as np

from sfm.tracks import flatten_matches, make_tracks, track_length_histogram_of


def _tracks(rows):
    a = np.array(rows, np.int64).reshape(-1, 4)
    return make_tracks(a[:, 0], a[:, 1], a[:, 2], a[:, 3], min_length=2)


def _as_sets(tr):
    out = {}
    for t, i, f in zip(tr["track_id"], tr["image_id"], tr["feature_idx"], strict=True):
        out.setdefault(int(t), set()).add((int(i), int(f)))
    return sorted(out.values(), key=lambda s: min(s))


def test_consistent_tracks_and_chain():
    # image 1 feat 0 <-> image 2 feat 5 <-> image 3 feat 7 (a chain across three pairs),
    # and a separate two-view track 1:1 <-> 2:6.
    tr = _tracks([(1, 0, 2, 5), (2, 5, 3, 7), (1, 1, 2, 6)])
    assert _as_sets(tr) == [{(1, 0), (2, 5), (3, 7)}, {(1, 1), (2, 6)}]
    assert tr["match_ok"].all()
    assert tr["n_inconsistent"] == 0
    assert track_length_histogram_of(tr["track_id"]) == {2: 1, 3: 1}


def test_long_chain_through_many_images():
    rows = [(i, 10 + i, i + 1, 10 + i + 1) for i in range(1, 9)]  # 9 images, one track
    tr = _tracks(rows)
    assert len(_as_sets(tr)) == 1
    assert len(tr["track_id"]) == 9


def test_inconsistent_track_is_dropped_with_its_matches():
    # 1:0 - 2:0 - 3:0 - 1:4 puts two features of image 1 in one track: inconsistent.
    rows = [(1, 0, 2, 0), (2, 0, 3, 0), (1, 4, 3, 0), (1, 2, 2, 3)]
    tr = _tracks(rows)
    assert tr["n_inconsistent"] == 1
    assert _as_sets(tr) == [{(1, 2), (2, 3)}]
    assert tr["match_ok"].tolist() == [False, False, False, True]


def test_duplicate_matches_do_not_inflate_tracks():
    tr = _tracks([(1, 0, 2, 0), (1, 0, 2, 0), (2, 0, 3, 1)])
    assert _as_sets(tr) == [{(1, 0), (2, 0), (3, 1)}]


def test_min_length_and_flatten():
    a, fa, b, fb = flatten_matches(np.array([1, 2]), np.array([2, 3]),
                                   [np.array([[0, 5], [1, 6]], np.uint32), np.array([[5, 7]], np.uint32)])
    assert a.tolist() == [1, 1, 2] and fb.tolist() == [5, 6, 7]
    tr = make_tracks(a, fa, b, fb, min_length=3)
    assert _as_sets(tr) == [{(1, 0), (2, 5), (3, 7)}]
    assert tr["n_short"] == 1


def test_empty():
    tr = make_tracks(*(np.zeros(0, np.int64),) * 4, min_length=2)
    assert len(tr["track_id"]) == 0


def _random_matches(rng, m: int, n_images: int, n_features: int, max_step: int):
    """``m`` random matches between nearby images: (image_a, feat_a, image_b, feat_b)."""
    a = rng.integers(0, n_images, m)
    b = (a + rng.integers(1, max_step, m)) % n_images
    return a, rng.integers(0, n_features, m), b, rng.integers(0, n_features, m)


def test_chunked_builder_equals_one_pass():
    """TrackBuilder over chunks of matches gives exactly make_tracks' tracks, whatever the chunks."""
    from sfm.tracks import TrackBuilder

    rng = np.random.default_rng(3)
    m = 3000
    a, fa, b, fb = _random_matches(rng, m, n_images=30, n_features=2000, max_step=5)
    ref = make_tracks(a, fa, b, fb, min_length=3)
    assert ref["n_inconsistent"] > 0 and len(ref["track_id"]) > 0  # both kinds of outcome occur
    for n_chunks in (1, 2, 7, 50):
        cuts = np.sort(rng.choice(np.arange(1, m), n_chunks - 1, replace=False)) if n_chunks > 1 else []
        bld = TrackBuilder()
        for s, e in zip([0, *cuts], [*cuts, m], strict=True):
            bld.add(a[s:e], fa[s:e], b[s:e], fb[s:e])
        got = bld.tracks(min_length=3)
        for k in ("track_id", "image_id", "feature_idx"):
            np.testing.assert_array_equal(got[k], ref[k])
        assert (got["n_inconsistent"], got["n_short"]) == (ref["n_inconsistent"], ref["n_short"])
        assert got["matches_used"] == int(ref["match_ok"].sum())


def test_tracks_equal_networkx_components_of_the_match_graph():
    """Against an independent reference: networkx's components, inconsistent and short ones out."""
    import networkx as nx

    from sfm.tracks import TrackBuilder

    m = 4000
    a, fa, b, fb = _random_matches(np.random.default_rng(11), m, n_images=40, n_features=3000, max_step=6)
    g = nx.Graph()
    ea = zip(a.tolist(), fa.tolist(), strict=True)
    eb = zip(b.tolist(), fb.tolist(), strict=True)
    g.add_edges_from(zip(ea, eb, strict=True))
    want = []
    for comp in nx.connected_components(g):
        images = [i for i, _ in comp]
        if len(set(images)) == len(images) and len(images) >= 3:
            want.append(set(comp))
    want.sort(key=lambda s: min(s))
    bld = TrackBuilder()
    for s in range(0, m, 333):  # chunks that share nodes
        bld.add(a[s:s + 333], fa[s:s + 333], b[s:s + 333], fb[s:s + 333])
    got = bld.tracks(min_length=3)
    assert len(want) > 10
    assert _as_sets(got) == want
    assert np.all(np.diff(got["track_id"]) >= 0)


def test_schema_v4_keeps_the_tracks_of_an_earlier_database_without_their_key(tmp_path):
    from index.store import Store
    from sfm import schema

    with Store(tmp_path / "old.duckdb") as store:
        store.ensure_schema("sfm", schema.SFM_MIGRATIONS[:3])
        store.con.execute("INSERT INTO tracks VALUES (0, 1, 5), (0, 2, 7), (1, 1, 6)")
    with Store(tmp_path / "old.duckdb") as store:
        schema.ensure(store)
        assert store.con.execute("SELECT * FROM tracks ORDER BY track_id, image_id").fetchall() == [
            (0, 1, 5), (0, 2, 7), (1, 1, 6)]
        # no key left to hold in memory: the builder alone keeps (image, feature) unique
        store.con.execute("INSERT INTO tracks VALUES (2, 1, 5)")
