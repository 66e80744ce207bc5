"""`placemine index` on rendered photos: summarize runs after reconstruct and names the places."""

from __future__ import annotations

import json

import pytest


@pytest.fixture(scope="module")
def indexed(tmp_path_factory):
    from index.store import Store
    from placemine.pipeline import run_pipeline
    from placemine.synth import TAGS_CSV, SynthConfig, generate

    base = tmp_path_factory.mktemp("summ_e2e")
    out = base / "synth"
    gt = generate(out, SynthConfig(places=2, per_place=12, regions=1, distractors=2, width=320, height=240,
                                   seed=4, viewpoints=2), workers=1)
    db = base / "pm.duckdb"
    with Store(db) as store:
        report = run_pipeline(store, str(out), tags_csv=str(out / TAGS_CSV), skip={"describe"}, workers=1)
    return db, gt, report


def test_index_summarizes_every_place(indexed):
    from index.store import Store
    from summarize.readers import read_place_summaries

    db, gt, report = indexed
    assert report["summarize"]["places"] >= 2
    with Store(db, read_only=True) as store:
        places = read_place_summaries(store)
        paths = dict(store.con.execute("SELECT image_id, path FROM images").fetchall())
        vc = store.con.execute("SELECT image_id, component_id FROM view_clusters").fetchall()
    assert {p["rank"] for p in places} == set(range(1, len(places) + 1))
    members: dict = {}
    for iid, c in vc:
        members.setdefault(c, []).append(gt["photos"][paths[iid]]["place"])
    named = 0
    for p in places:
        truth = set(members[p["component_id"]])
        assert len(truth) == 1 and None not in truth  # no place mixes places or takes distractors
        # Never a wrong name. With 12 photos a name can miss Fisher's test: here one place
        # carries its name on only 4 of its photos (0.7 expected), so only the other is named.
        if p["tags"]:
            assert p["tags"][0] == next(iter(truth))
            named += 1
        assert p["location_source"] == "model" and p["canonical_views"]
        assert sum(v["cluster_size"] for v in p["canonical_views"]) == p["n_photos"]
    assert named >= 1


def test_rerun_changes_nothing(indexed, capsys):
    from index.store import Store
    from placemine.cli import main

    db, _, _ = indexed
    with Store(db, read_only=True) as store:
        before = store.con.execute("SELECT * FROM view_clusters ORDER BY ALL").fetchall()
    main(["summarize", "--db", str(db), "--json"])
    assert json.loads(capsys.readouterr().out)["run"]["places_done"] == 0
    with Store(db, read_only=True) as store:
        assert store.con.execute("SELECT * FROM view_clusters ORDER BY ALL").fetchall() == before

