"""The pruned match graph: symmetrisation, run_retrieve modes, and the CLI commands."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
from click.testing import CliRunner

from index.pair_select import symmetrize
from index.pair_store import read_candidate_pairs
from index.store import Store
from placemine.cli import cli


def select_pairs(a, b, score, rank, n_images, pairs_per_image, min_pairs_per_image=5, min_spatial_inliers=12,
                 expand=True, expansion_rank=0, min_for=None, n_inliers=None, min_score=None,
                 connected_pairs=None, likely_score=None, connected_before=None):
    """index.pair_select.select_pairs with the arrays and the rule spelled out (these tests'
    own values, not the settings' defaults)."""
    from index.pair_select import PairRule
    from index.pair_select import select_pairs as select

    lists = {"image_id_a": a, "image_id_b": b, "score": score, "rank": rank}
    if n_inliers is not None:
        lists["n_inliers"] = n_inliers
    rule = PairRule(pairs_per_image, min_pairs_per_image, min_spatial_inliers, expand, expansion_rank,
                    min_score=min_score, connected_pairs=connected_pairs, likely_score=likely_score)
    return select(lists, n_images, rule, min_for=min_for, connected_before=connected_before)



def test_symmetrize_keeps_best_score_and_rank():
    a = np.array([1, 2, 1, 3, 2])
    b = np.array([2, 1, 3, 1, 2])
    s = np.array([0.5, 0.9, 0.2, 0.1, 1.0])
    r = np.array([3, 1, 2, 4, 1])
    lo, hi, sc, rk = symmetrize(a, b, s, r)
    assert list(zip(lo.tolist(), hi.tolist(), strict=True)) == [(1, 2), (1, 3)]  # self pair dropped
    np.testing.assert_allclose(sc, [0.9, 0.2])
    assert list(rk) == [1, 2]


def _invoke(args):
    return CliRunner().invoke(cli, args)


def test_cli_errors(tmp_path):
    db = str(tmp_path / "none.duckdb")
    r = _invoke(["extract", "--db", db])
    assert r.exit_code != 0 and "no placemine database" in r.output
    Store(tmp_path / "empty.duckdb").close()
    r = _invoke(["extract", "--db", str(tmp_path / "empty.duckdb")])
    assert r.exit_code != 0 and "no photos" in r.output
    r = _invoke(["vocab", "--db", str(tmp_path / "empty.duckdb")])
    assert r.exit_code != 0 and "no features" in r.output
    r = _invoke(["extract", "--db", str(tmp_path / "empty.duckdb"), "--workers", "0"])
    assert r.exit_code != 0


def test_cli_pipeline_and_modes(synth_small, tmp_path):
    root = tmp_path / "images"
    for sub in ("r0_p0", "r0_p1"):
        (root / sub).mkdir(parents=True)
        for f in sorted((synth_small / "images" / sub).glob("*.jpg"))[:5]:
            shutil.copy(f, root / sub / f.name)
    db = str(tmp_path / "db.duckdb")
    with Store(db) as s:
        from index.ingest import run_ingest

        run_ingest(s, root)
    r = _invoke(["retrieve", "--db", db])
    assert r.exit_code != 0 and "no features" in r.output
    r = _invoke(["extract", "--db", db, "--max-image-size", "480", "--max-features", "1000",
                 "--workers", "1", "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["images"] == 10
    r = _invoke(["retrieve", "--db", db])
    assert r.exit_code != 0 and "no vocabulary" in r.output
    r = _invoke(["vocab", "--db", db, "--words", "128", "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["n_words"] == 128
    r = _invoke(["retrieve", "--db", db, "-k", "3", "--shortlist", "9", "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    with Store(db, read_only=True) as s:
        p = read_candidate_pairs(s)
        im = s.query_df("SELECT image_id, path FROM images")
    lab = {int(i): q.split("/")[0] for i, q in zip(im["image_id"], im["path"], strict=True)}
    assert out["pairs"] == len(p["image_id_a"])
    assert (p["image_id_a"] < p["image_id_b"]).all() and (p["rank"] >= 1).all()
    # the budget, k pairs per photo on average, is a cap: pairs of next to no chance to show
    # one place are left out (min_pair_probability), while every photo keeps its 3 best
    assert len(p["image_id_a"]) <= 10 * 3
    deg = np.bincount(np.r_[p["image_id_a"], p["image_id_b"]])
    assert deg[list(lab)].min() >= 3
    same = np.array([lab[a] == lab[b] for a, b in zip(p["image_id_a"], p["image_id_b"], strict=True)])
    assert same[p["rank"] == 1].mean() >= 0.8  # photos' best neighbours show their place
    assert same.mean() > 2 * 10 / 45  # same-place pairs above their share of all pairs
    r = _invoke(["retrieve", "--db", db, "-k", "3", "--shortlist", "9", "--no-min-pair-probability", "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["pairs"] == 10 * 3  # without the floor the budget is spent exactly
    r = _invoke(["retrieve", "--db", db, "--mode", "exhaustive", "--json"])
    assert r.exit_code == 0, r.output
    with Store(db, read_only=True) as s:
        p = read_candidate_pairs(s)
    assert len(p["image_id_a"]) == 45
    # exhaustive pairs still carry tf-idf scores: same-place pairs score higher on average
    same = np.array([lab[a] == lab[b] for a, b in zip(p["image_id_a"], p["image_id_b"], strict=True)])
    assert p["score"][same].mean() > p["score"][~same].mean() + 0.05
    assert (p["rank"] >= 1).all()


def test_budget_keeps_best_ranks_first():
    from index.pair_select import budget_mask

    score = np.array([0.9, 0.1, 0.5, 0.7, 0.2])
    rank = np.array([1, 1, 2, 3, 2])
    keep = budget_mask(score, rank, n_images=2, max_pairs_per_image=1.5)  # 3 pairs
    assert keep.tolist() == [True, True, True, False, False]  # ranks 1, 1, then the better rank 2
    assert budget_mask(score, rank, 2, None).all()
    assert budget_mask(score, rank, 10, 20.0).all()  # under budget: all kept


def _random_lists(n_img: int, list_k: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    qa = np.repeat(np.arange(1, n_img + 1), list_k)
    qb = np.concatenate([rng.choice(np.setdiff1d(np.arange(1, n_img + 1), [i]), list_k, replace=False)
                         for i in range(1, n_img + 1)])
    verified = rng.random(len(qa)) < 0.3
    qs = rng.random(len(qa)) * 0.5 + np.where(verified, rng.integers(12, 200, len(qa)), 0)
    qr = np.tile(np.arange(1, list_k + 1), n_img)
    return symmetrize(qa, qb, qs, qr)


def test_select_pairs_respects_budget_and_minimum():
    n_img = 60
    a, b, s, r = _random_lists(n_img, 12)
    for budget, m in [(4.0, 3), (2.5, 2), (6.0, 0)]:
        sel = select_pairs(a, b, s, r, n_img, budget, min_pairs_per_image=m)
        n_sel = len(sel["image_id_a"])
        assert n_sel == int(budget * n_img)  # enough candidates: the budget is spent exactly
        assert (sel["image_id_a"] < sel["image_id_b"]).all()
        assert len(set(zip(sel["image_id_a"].tolist(), sel["image_id_b"].tolist(), strict=True))) == n_sel
        deg = np.bincount(np.r_[sel["image_id_a"], sel["image_id_b"]], minlength=n_img + 1)[1:]
        assert deg.min() >= m  # no image starved
        # every image's m best retrieved pairs are in
        for i in (1, 17, 60):
            mine = np.flatnonzero((a == i) | (b == i))
            best = mine[np.lexsort((-s[mine], r[mine]))[:m]]
            got = set(zip(sel["image_id_a"].tolist(), sel["image_id_b"].tolist(), strict=True))
            assert {(int(a[j]), int(b[j])) for j in best} <= got
    # fewer candidates than the budget: all direct pairs kept
    sel = select_pairs(a, b, s, r, n_img, 1000.0, expand=False)
    assert len(sel["image_id_a"]) == len(a)
    # spatially verified pairs (score >= min_spatial_inliers) come before unverified ones
    sel = select_pairs(a, b, s, r, n_img, 3.0, min_pairs_per_image=0, expand=False)
    kept_min = s[np.isin(a * 1000 + b, sel["image_id_a"] * 1000 + sel["image_id_b"])].min()
    assert kept_min >= 12 or (s >= 12).sum() < 3 * n_img
    try:
        select_pairs(a, b, s, r, n_img, 2.0, min_pairs_per_image=3)
    except ValueError:
        pass
    else:
        raise AssertionError("a minimum above the budget must be refused")


def test_two_hop_expansion_adds_a_chain_missing_pair():
    from index.pair_select import shared_neighbours

    # a street sequence 1-2-3-4-5: consecutive photos verified; each list misses the photo two
    # steps away. Weak unverified pairs to a distractor 9 compete for the budget.
    a = np.array([1, 2, 3, 4, 1, 2, 3, 4, 5])
    b = np.array([2, 3, 4, 5, 9, 9, 9, 9, 9])
    s = np.array([40.5, 35.2, 30.1, 45.3, 0.4, 0.3, 0.35, 0.2, 0.3])
    r = np.array([1, 1, 1, 1, 2, 2, 2, 2, 1])
    na, nb, ns = shared_neighbours(np.array([0, 1]), np.array([1, 2]), np.array([True, True]), 3)
    assert (na.tolist(), nb.tolist(), ns.tolist()) == ([0], [2], [1])
    # 9 pairs: each photo's best, the verified 3-4, the three 2-hop pairs, then the best weak one
    sel = select_pairs(a, b, s, r, n_images=6, pairs_per_image=1.5, min_pairs_per_image=1, expansion_rank=41)
    got = {(int(x), int(y)): (float(ns), int(rk), bool(e)) for x, y, ns, rk, e in
           zip(sel["image_id_a"], sel["image_id_b"], sel["n_shared"], sel["rank"], sel["expansion"], strict=True)}
    assert len(got) == 9
    assert (1, 9) in got and (2, 9) not in got and (4, 9) not in got  # 2-hop pairs outrank weak ones
    for pair in [(1, 3), (2, 4), (3, 5)]:  # the chain's missing pairs, one shared neighbour each
        assert got[pair] == (1.0, 41, True)
    exp = sel["expansion"]
    assert (sel["score"][exp] == 0).all() and (sel["n_inliers"][exp] == 0).all()  # no list scored them
    assert (sel["row"][exp] == -1).all() and (sel["row"][~exp] >= 0).all()
    # the verified chain pairs keep their inliers, read off the tiered score by default
    assert sorted(sel["n_inliers"][~exp & (sel["n_inliers"] > 0)].tolist()) == [30, 35, 40, 45]
    # the inliers given apart, the score a probability: the same graph
    same = select_pairs(a, b, s / 100, r, n_images=6, pairs_per_image=1.5, min_pairs_per_image=1,
                        expansion_rank=41, n_inliers=np.floor(s).astype(int) * (s >= 12))
    assert same["image_id_a"].tolist() == sel["image_id_a"].tolist()
    assert same["image_id_b"].tolist() == sel["image_id_b"].tolist()
    assert all(got[(i, i + 1)][2] is False for i in range(1, 5))
    off = select_pairs(a, b, s, r, n_images=6, pairs_per_image=1.5, min_pairs_per_image=1, expand=False)
    assert (1, 3) not in set(zip(off["image_id_a"].tolist(), off["image_id_b"].tolist(), strict=True))
    assert not off["expansion"].any()


def test_a_new_photo_enters_the_lists_it_beats():
    from index.pair_select import reverse_entries

    # earlier queries: 10 listed 4 neighbours, the last at 0.5; 11 at 3.0; 12 listed only 2
    done = {10: (0.5, 4), 11: (3.0, 4), 12: (9.0, 2)}
    hits = np.array([20, 10, 11, 12, 13])   # the new photo's shortlist, best first
    score = np.array([9.0, 0.8, 0.7, 0.1, 0.05])
    got = reverse_entries(hits, score, own_len=1, list_min_score=done, list_k=4)
    # 20 is in its own list; it beats 10's last; not 11's; 12's list was short; 13 is no earlier query
    assert got.tolist() == [False, True, False, True, False]


def test_added_photos_get_the_minimum_not_the_earlier_ones():
    # earlier photos 1..4, new photo 9 with a pair to each of them
    a = np.array([1, 2, 3, 4])
    b = np.array([9, 9, 9, 9])
    score, rank = np.array([0.4, 0.3, 0.2, 0.1]), np.array([1, 2, 3, 4])
    every = select_pairs(a, b, score, rank, n_images=1, pairs_per_image=2, min_pairs_per_image=2)
    # every image's minimum: each earlier photo keeps its only pair, over the budget
    assert len(every["image_id_a"]) == 4
    new_only = select_pairs(a, b, score, rank, n_images=1, pairs_per_image=2, min_pairs_per_image=2,
                            min_for=np.array([9]))
    assert new_only["image_id_a"].tolist() == [1, 2]


def test_select_pairs_probability_floor_leaves_the_budget_unspent():
    # image 1 and 2 show one place (0.9); every other pair is a near-certain non-match
    a = np.array([1, 1, 1, 2, 2, 3, 3, 4])
    b = np.array([2, 3, 4, 3, 4, 4, 5, 5])
    s = np.array([0.9, 0.002, 0.001, 0.003, 0.001, 0.2, 0.001, 0.002])
    r = np.array([1, 2, 3, 2, 3, 1, 2, 2])
    inl = np.zeros(len(a), np.int64)
    full = select_pairs(a, b, s, r, 5, 10.0, min_pairs_per_image=1, expand=False, n_inliers=inl)
    assert len(full["image_id_a"]) == len(a)  # room for all: without a floor every pair is kept
    sel = select_pairs(a, b, s, r, 5, 10.0, min_pairs_per_image=1, expand=False, n_inliers=inl, min_score=0.05)
    got = set(zip(sel["image_id_a"].tolist(), sel["image_id_b"].tolist(), strict=True))
    # above the floor, plus each image's best pair (image 5's best is 0.002 to image 4)
    assert got == {(1, 2), (3, 4), (4, 5)}
    assert (sel["score"][sel["tier"] == 3] >= 0.05).all()


def _connected_case():
    # photos 1-4 (and 7 to 1) verified by the re-rank; 5 has no verified neighbour, 6 one
    # probable pair (0.6, to 2); the rest are unverified pairs of low probability
    pairs = [(1, 2, 20), (1, 3, 20), (1, 4, 20), (2, 3, 20), (2, 4, 20), (3, 4, 20), (1, 7, 20),
             (2, 6, 0.6), (1, 6, 0.2), (3, 7, 0.1), (1, 5, 0.05), (2, 5, 0.04), (3, 5, 0.03),
             (4, 5, 0.02), (5, 6, 0.01)]
    a, b, s = (np.array(x) for x in zip(*pairs, strict=True))
    inl = np.where(s >= 12, s, 0).astype(np.int64)
    score = np.where(s >= 12, 0.99, s).astype(np.float64)
    return a, b, score, np.ones(len(a), np.int64), inl


def test_select_pairs_spends_unverified_pairs_only_on_photos_short_of_connections():
    a, b, s, r, inl = _connected_case()
    kw = dict(n_images=7, pairs_per_image=100.0, min_pairs_per_image=0, expand=False, n_inliers=inl)
    every = select_pairs(a, b, s, r, **kw)
    assert len(every["image_id_a"]) == len(a)  # room for all: by score every pair is kept
    sel = select_pairs(a, b, s, r, **kw, connected_pairs=3, likely_score=0.5)
    got = set(zip(sel["image_id_a"].tolist(), sel["image_id_b"].tolist(), strict=True))
    # 5 (no connection) takes its 3 best, 6 (one: the probable pair) its 2, 7 (one) its only
    # other pair; (4, 5) is 5's fourth and 4 is connected: left out
    assert got == set(zip(a.tolist(), b.tolist(), strict=True)) - {(4, 5)}
    # without "likely", 6 has no connection yet but only two other pairs: the same graph
    assert len(select_pairs(a, b, s, r, **kw, connected_pairs=3)["image_id_a"]) == len(a) - 1
    # 5 had two connections in the graph selected before: it takes one more pair
    ids = np.unique(np.r_[a, b])
    before = np.where(ids == 5, 2, 0)
    sel = select_pairs(a, b, s, r, **kw, connected_pairs=3, likely_score=0.5, connected_before=before)
    got = set(zip(sel["image_id_a"].tolist(), sel["image_id_b"].tolist(), strict=True))
    assert {(1, 5), (5, 6)} <= got and not got & {(2, 5), (3, 5), (4, 5)}


def test_select_pairs_connected_photos_keep_their_verified_pairs_whatever_the_rule():
    a, b, s, r, inl = _connected_case()
    sel = select_pairs(a, b, s, r, 7, 100.0, min_pairs_per_image=0, expand=False, n_inliers=inl,
                       connected_pairs=1, likely_score=0.5)
    got = set(zip(sel["image_id_a"].tolist(), sel["image_id_b"].tolist(), strict=True))
    assert {(x, y) for x, y, n in zip(a, b, inl, strict=True) if n} | {(2, 6)} <= got
    # the budget still caps it: 2 pairs per photo of 7 -> 14 of the 15
    capped = select_pairs(a, b, s, r, 7, 2.0, min_pairs_per_image=0, expand=False, n_inliers=inl,
                          connected_pairs=3, likely_score=0.5)
    assert len(capped["image_id_a"]) == 14


def test_graph_connections_count_the_verified_2hop_and_likely_pairs_of_the_stored_graph(tmp_path):
    from index.pairs import PairsConfig, graph_connections

    with Store(tmp_path / "g.duckdb") as s:
        s.insert_arrow("candidate_pairs", {
            "image_id_a": [1, 1, 2, 3], "image_id_b": [2, 3, 3, 4], "score": [0.9, 0.01, 0.6, 0.01],
            "rank": [1, 2, 1, 3], "source": ["retrieval"] * 4, "tfidf": [0.3, 0.1, 0.2, 0.1],
            "n_inliers": [30, 0, 0, 0], "n_shared": [0, 1, 0, 0]})
        got = graph_connections(s, PairsConfig())
        # (1,2) verified, (1,3) 2-hop, (2,3) likely (0.6); (3,4) none of them
        assert got == {1: 2, 2: 2, 3: 2}
        # scores that are not probabilities make no pair likely
        off = PairsConfig(retrieval=dataclasses.replace(PairsConfig().retrieval, fusion="sim"))
        assert graph_connections(s, off) == {1: 2, 2: 1, 3: 1}


def _indexed_small(synth_small, tmp_path):
    """The synthetic collection's 18 photos ingested, extracted and given a vocabulary."""
    from index.features import ExtractConfig, run_extract
    from index.ingest import run_ingest
    from index.vocab import run_vocab
    from index.vocab_settings import VocabConfig

    db = tmp_path / "base.duckdb"
    with Store(db) as s:
        run_ingest(s, synth_small / "images")
        run_extract(s, ExtractConfig(max_image_size=480, max_features=800), workers=1, progress=False)
        run_vocab(s, VocabConfig(n_words=128), progress=False)
    return db


def _table(db, name):
    with Store(db, read_only=True) as s:
        cols = [c[0] for c in s.con.execute(f"DESCRIBE {name}").fetchall() if c[0] != "run_id"]
        return s.con.execute(f"SELECT {', '.join(cols)} FROM {name} ORDER BY ALL").fetchall()


def test_retrieve_queries_in_worker_processes_give_the_serial_lists_and_graph(synth_small, tmp_path, monkeypatch):
    import index.pairs as pairs
    from index.pairs import PairsConfig, run_retrieve

    base = _indexed_small(synth_small, tmp_path)
    serial, par = tmp_path / "serial.duckdb", tmp_path / "parallel.duckdb"
    shutil.copy(base, serial)
    shutil.copy(base, par)
    # small chunks: several commits, with batches finishing out of order across two workers
    cfg = PairsConfig(k=4, chunk_images=5)
    with Store(serial) as s:
        a = run_retrieve(s, cfg, progress=False, workers=1)
    import tempfile

    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    monkeypatch.setattr(pairs, "PARALLEL_MIN_QUERIES", 0)
    monkeypatch.setattr(pairs, "QUERY_BATCH", 2)
    with Store(par) as s:
        b = run_retrieve(s, cfg, progress=False, workers=2)
    assert a["query_workers"] == 1 and b["query_workers"] == 2
    assert a["queries"] == b["queries"] == 18
    for t in ("candidate_lists", "candidate_pairs"):
        rows = _table(serial, t)
        assert rows and rows == _table(par, t), t
    assert not list(tmp.iterdir())  # the workers' copy of the features is gone with the stage


def test_feature_arena_reads_what_the_store_holds(synth_small, tmp_path):
    from index.bow import run_bow
    from index.feature_source import FeatureArena, store_feature_source
    from index.vocab import read_vocabulary

    db = _indexed_small(synth_small, tmp_path)
    (tmp_path / "arena").mkdir()
    with Store(db) as s:
        run_bow(s, read_vocabulary(s), progress=False)
        src = store_feature_source(s)
        ids = sorted(int(i) for i in s.query_df("SELECT image_id FROM bow_images")["image_id"])
        want = src(ids)

        def without_signatures_for_the_first(batch):
            got = src(batch)
            if ids[0] in got:
                got[ids[0]] = got[ids[0]][:2] + (None,)
            return got

        arena = FeatureArena.build(tmp_path / "arena", without_signatures_for_the_first, ids + [10**6], batch=4)
    got = FeatureArena(arena.folder)(ids + [10**6])
    assert sorted(got) == ids  # a photo the source does not hold is left out
    for i in ids:
        np.testing.assert_array_equal(got[i][0], want[i][0])
        np.testing.assert_array_equal(got[i][1], want[i][1])
        if i == ids[0]:
            assert got[i][2] is None
        else:
            np.testing.assert_array_equal(got[i][2], want[i][2])
