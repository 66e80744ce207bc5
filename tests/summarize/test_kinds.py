"""Objects and events (summarize.kinds): the densest window, the evidence, the decision, the stage."""

from __future__ import annotations

import json

import numpy as np
import pytest

from summarize.kinds import KindConfig, cluster_kinds, densest_window, event_tag_mask

CFG = KindConfig(min_photographers=2)


def _two():
    from summarize.stage import SummarizeConfig

    return SummarizeConfig(kinds=CFG)


TWO = _two()


def _kinds(labels, t, who, tags=(), n=None):
    """cluster_kinds with tags given as (photo, tag) pairs."""
    vocab = np.array(sorted({tg for _, tg in tags}) or ["travel"], object)
    idx = {v: i for i, v in enumerate(vocab)}
    tp = np.array([p for p, _ in tags], np.int64)
    ti = np.array([idx[tg] for _, tg in tags], np.int64)
    n = int(max(labels)) + 1 if n is None else n
    return cluster_kinds(np.asarray(labels), np.asarray(t, float), np.asarray(who), (tp, ti, vocab), n, CFG)


def test_densest_window_counts_per_cluster_and_marks_its_photos():
    labels = np.array([0, 0, 0, 0, 1, 1, 1, -1, 0])
    t = np.array([0.0, 1.0, 2.5, 10.0, 5.0, 5.1, np.nan, 1.0, 2.9])
    count, start, inside = densest_window(labels, t, 3, 3.0)
    assert count.tolist() == [4, 2, 0]  # 0.0, 1.0, 2.5, 2.9 in [0, 3); cluster 2 has no photo
    assert start[0] == 0.0 and start[1] == 5.0 and np.isnan(start[2])
    assert inside.tolist() == [True, True, True, False, True, True, False, False, True]
    # the window never reaches into the next cluster, whatever the times
    count, _, _ = densest_window(np.array([0, 1]), np.array([100.0, 100.5]), 2, 3.0)
    assert count.tolist() == [1, 1]


def test_event_object_burst_and_tags():
    rng = np.random.default_rng(0)
    n = 20
    # 0: an event, 18 of 20 photos within two days by 18 people
    t0 = np.r_[1000 + rng.uniform(0, 2, 18), rng.uniform(0, 700, 2)]
    # 1: an object, photos spread over two years
    t1 = rng.uniform(0, 730, n)
    # 2: one photographer's afternoon: dense, but no event
    t2 = 50 + rng.uniform(0, 0.2, n)
    # 3: 40 % in the window, backed by "festival" tags on 6 photos
    t3 = np.r_[300 + rng.uniform(0, 1, 8), rng.uniform(0, 700, 12)]
    # 4: undated, half tagged "concert"; 5: undated, no tags
    t = np.r_[t0, t1, t2, t3, np.full(n, np.nan), np.full(n, np.nan)]
    labels = np.repeat(np.arange(6), n)
    who = np.r_[np.arange(n), np.arange(n) % 10, np.zeros(n, int), np.arange(n), np.arange(n), np.full(n, -1)]
    tags = [(3 * n + i, "festival2015") for i in range(6)] + [(4 * n + i, "Concerts") for i in range(10)]
    tags += [(i, "travel") for i in range(6 * n)]
    k = _kinds(labels, t, who, tags)
    assert k.kind.tolist() == ["event", "object", "object", "event", "event", "object"]
    assert k.window_share[0] == pytest.approx(0.9) and k.window_photographers[0] == 18
    assert k.window_share[2] == 1.0 and k.window_photographers[2] == 1 and k.n_days[2] == 1
    assert k.n_days[1] > 15 and k.window_share[1] < 0.2
    assert k.event_tags[3] == ["festival2015"] and k.event_tag_share[3] == pytest.approx(0.3)
    assert k.event_tags[4] == ["Concerts"] and k.n_dated[4] == 0 and np.isnan(k.window_share[4])
    assert k.event_tags[1] == [] and k.event_tag_share[1] == 0
    # without the tags place 3 is an object: 40 % is below event_share
    k2 = _kinds(labels, t, who, [(i, "travel") for i in range(6 * n)])
    assert k2.kind[3] == "object" and k2.kind[4] == "object"


def test_unknown_photographers_leave_the_decision_to_time():
    t = np.r_[np.zeros(9) + np.linspace(0, 1, 9), [500.0]]
    k = _kinds(np.zeros(10, int), t, np.full(10, -1))
    assert k.kind[0] == "event" and k.n_photographers[0] == 0
    k = _kinds(np.zeros(3, int), [0.0, 0.1, 0.2], [1, 2, 3])  # too few dated photos to judge
    assert k.kind[0] == "object"


def test_event_words_match_whole_words_plurals_and_years():
    vocab = np.array(["festival", "Concerts", "market2016", "oktober-fest", "terrace", "showroom",
                      "fairfax", "street market", "eiffel"], object)
    assert event_tag_mask(vocab, CFG.event_words).tolist() == [True, True, True, True, False, False, False,
                                                                True, False]


@pytest.mark.parametrize("bad, msg", [(dict(window_days=0), "window_days"),
                                      (dict(event_share=0.2, tagged_share=0.3), "tagged_share <= event_share"),
                                      (dict(tag_photo_share=2), "tag shares"), (dict(min_dated=0), "min_dated")])
def test_bad_kind_config(bad, msg):
    with pytest.raises(ValueError, match=msg):
        KindConfig(**bad).validate()


def test_stage_stores_kinds_of_places_and_landmarks(summary_store, tmp_path, capsys):
    from placemine.cli import main
    from summarize.readers import read_geo_clusters, read_kinds, read_place_summaries
    from summarize.stage import run_summarize

    store, _ = summary_store
    counts = run_summarize(store, TWO)
    places = {p["component_id"]: p for p in read_place_summaries(store)}
    # A: 30 photos over 5 consecutive days, 18 in the densest 3 (60 %), two cameras -> an event
    # when two photographers make one; B: 6 photos in 6 minutes from one camera -> one
    # photographer's burst, an object
    assert places[0]["kind"] == "event" and places[1]["kind"] == "object"
    ev = places[0]["kind_evidence"]
    assert ev["window_share"] == pytest.approx(0.6) and ev["n_days"] == 5 and ev["n_photographers"] == 2
    assert ev["window_start"].startswith("2008-05-01")
    assert places[1]["kind_evidence"]["window_photographers"] == 1
    assert counts["events"] == 1
    lm = [g for g in read_geo_clusters(store, "landmark")]
    assert lm and all(g["kind"] in ("object", "event") for g in lm)
    assert all(g["kind"] is None for g in read_geo_clusters(store, "city"))
    assert set(read_kinds(store, "landmark")) == {g["cluster_id"] for g in lm}
    # rerun on unchanged inputs: the same kinds (rewritten whole, not duplicated)
    run_summarize(store, TWO)
    assert store.con.execute("SELECT count(*) FROM place_kinds WHERE scope = 'place'").fetchall()[0][0] == 2
    db = str(store.path)
    store.close()
    html = tmp_path / "s.html"
    main(["summarize", "--db", db, "--json", "--html", str(html), "--event-share", "0.7"])
    r = json.loads(capsys.readouterr().out)
    assert [p["kind"] for p in r["places"]] == ["object", "object"]  # 60 % < 70 %
    assert r["places"][0]["kind_evidence"]["window_share"] == pytest.approx(0.6)
    assert "class='kind object'" in html.read_text()
    main(["summarize", "--db", db, "--event-min-photographers", "2"])
    out = capsys.readouterr().out
    from index.store import Store
    from placemine.explore.timelapse_page import place_timelapse_page

    with Store(db, read_only=True) as ro:  # the explorer's place page carries the label too
        page, _ = place_timelapse_page(ro, 0, [], tmp_path)
    assert '<span class="kind event"' in page
    assert "event (60% of 30 dated photos in the densest window, 5 days, 2 photographers then)" in out
    assert "1 event;" in out


def test_older_summaries_gain_the_kinds_table(summary_store):
    """A database summarized before place kinds: the table is added (schema v4) and filled by
    the next run; read before that, places have no kind."""
    from summarize import schema
    from summarize.readers import read_place_summaries
    from summarize.stage import run_summarize

    store, _ = summary_store
    run_summarize(store, TWO)
    store.con.execute("DROP TABLE place_kinds")
    store.con.execute("DELETE FROM schema_versions WHERE component = 'summarize' AND version >= 4")
    schema.ensure(store)
    assert store.has_table("place_kinds")
    assert all(p["kind"] is None for p in read_place_summaries(store))
    run_summarize(store, TWO)
    assert {p["kind"] for p in read_place_summaries(store)} == {"event", "object"}
