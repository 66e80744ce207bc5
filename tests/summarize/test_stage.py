"""The summarize stage on a hand-made store: tables, contract, resume, rerun, CLI."""

from __future__ import annotations

import json

import pytest
from sklearn.metrics import adjusted_rand_score

from summarize.readers import read_geo_clusters, read_place_summaries
from summarize.stage import SummarizeConfig, run_summarize

TABLES = {"view_clusters": ["image_id", "component_id", "canonical_image_id", "similarity"],
          "canonical_views": ["component_id", "rank", "image_id", "cluster_size"],
          "place_summaries": ["component_id", "n_photos", "n_days", "n_cameras", "lat_deg", "lon_deg", "tags"],
          "geo_clusters": ["scale", "cluster_id", "lat_deg", "lon_deg", "n_photos"],
          "image_geo_clusters": ["image_id", "scale", "cluster_id"]}


def _dump(store):
    out = {}
    for t in TABLES:
        cols = [r[0] for r in store.con.execute(f"DESCRIBE {t}").fetchall()]
        out[t] = store.con.execute(f"SELECT * FROM {t} ORDER BY ALL").fetchall(), cols
    return out


def test_contract_tables_and_columns(summary_store):
    store, _ = summary_store
    run_summarize(store)
    for t, cols in TABLES.items():
        have = [r[0] for r in store.con.execute(f"DESCRIBE {t}").fetchall()]
        assert set(cols) <= set(have), t


def test_view_clusters_recover_the_viewpoints(summary_store):
    store, truth = summary_store
    s = run_summarize(store)
    assert s["places"] == 2 and s["places_done"] == 2 and s["photos_in_places"] == 36
    vc = store.con.execute("SELECT image_id, component_id, canonical_image_id, similarity FROM view_clusters "
                           "ORDER BY image_id").fetchall()
    assert len(vc) == 36  # one row per photo of a place, none for component 2
    a = [r for r in vc if r[1] == 0]
    pred = [r[2] for r in a]
    assert adjusted_rand_score(truth["vp_a"], pred) == 1.0  # the 2 photos outside the model too
    cv = store.con.execute("SELECT rank, image_id, cluster_size FROM canonical_views WHERE component_id = 0 "
                           "ORDER BY rank").fetchall()
    assert [r[2] for r in cv] == [15, 10, 5]
    vp_of = dict(zip(truth["ids"][:30].tolist(), truth["vp_a"].tolist(), strict=True))
    assert [vp_of[r[1]] for r in cv] == [0, 1, 2]
    for iid, _, can, sim in vc:
        assert 0 <= sim <= 1
        if iid == can:
            assert sim == pytest.approx(1.0)
    b = store.con.execute("SELECT count(*), count(DISTINCT canonical_image_id) FROM view_clusters "
                          "WHERE component_id = 1").fetchall()[0]
    assert b == (6, 1)


def test_place_summaries_rank_counts_location_tags(summary_store):
    store, truth = summary_store
    run_summarize(store)
    places = read_place_summaries(store)
    assert [p["component_id"] for p in places] == [0, 1] and [p["rank"] for p in places] == [1, 2]
    a, b = places
    assert (a["n_photos"], a["n_days"], a["n_cameras"], a["n_registered"], a["n_canonical"]) == (30, 5, 2, 28, 3)
    assert a["n_sessions"] == 10  # 5 days x 2 cameras
    assert (b["n_photos"], b["n_days"], b["n_cameras"], b["n_sessions"], b["n_registered"]) == (6, 1, 1, 1, 0)
    assert a["location_source"] == "model" and b["location_source"] == "gps"
    assert abs(a["lat_deg"] - 48.8584) < 1e-3 and abs(b["lon_deg"] - 12.4922) < 1e-3
    assert a["tags"][0] == "eiffel" and b["tags"][0] == "colosseum"
    assert "travel" not in a["tags"] + b["tags"]
    assert [v["cluster_size"] for v in a["canonical_views"]] == [15, 10, 5]
    # ranking by photos gives the same order here; the place B linked to its landmark cluster
    lm = {g["cluster_id"]: g for g in read_geo_clusters(store, "landmark")}
    assert lm[b["landmark_cluster_id"]]["n_photos"] == 10  # B's 6 photos and the 4 GPS-only ones
    assert lm[a["landmark_cluster_id"]]["n_photos"] == 29  # A's photos with GPS
    assert "colosseum" in lm[b["landmark_cluster_id"]]["tags"]


def test_geo_clusters_both_scales(summary_store):
    store, _ = summary_store
    run_summarize(store)
    g = read_geo_clusters(store)
    assert sorted((x["scale"], x["n_photos"]) for x in g) == [("city", 10), ("city", 29),
                                                             ("landmark", 10), ("landmark", 29)]
    n = store.con.execute("SELECT scale, count(*) FROM image_geo_clusters GROUP BY scale ORDER BY 1").fetchall()
    assert n == [("city", 39), ("landmark", 39)]
    # the GPS-only photos of the forum are named by their tag at the landmark scale
    rome = [x for x in g if x["scale"] == "landmark" and x["n_photos"] == 10][0]
    assert set(rome["tags"]) >= {"forum", "colosseum"}


def test_rerun_same_tables_and_resume_after_interrupt(summary_store, make_summary_store, tmp_path, monkeypatch):
    from summarize import stage

    store, _ = summary_store
    run_summarize(store)
    full = _dump(store)
    again = run_summarize(store)
    assert again["places_done"] == 0 and again["places_kept"] == 2
    assert _dump(store) == full
    # an interrupted run: the first chunk (one place) is written, then the job dies
    s2, _ = make_summary_store(tmp_path / "resume.duckdb")
    real = stage._write_places
    calls = {"n": 0}

    def dying(*a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(stage, "_write_places", dying)
    with pytest.raises(KeyboardInterrupt):
        run_summarize(s2, SummarizeConfig(chunk_photos=10))
    assert s2.con.execute("SELECT count(*) FROM place_summaries").fetchall()[0][0] == 1
    assert s2.con.execute("SELECT status FROM runs WHERE stage = 'summarize'").fetchall()[-1][0] == "interrupted"
    monkeypatch.setattr(stage, "_write_places", real)
    r = run_summarize(s2, SummarizeConfig(chunk_photos=10))
    assert r["places_done"] == 1 and r["places_kept"] == 1
    assert _dump(s2) == full
    s2.close()


def test_changed_inputs_redo_the_place(summary_store):
    store, _ = summary_store
    run_summarize(store)
    # a new reconstruction moves the poses of place A: A is redone, B kept
    store.con.execute("UPDATE image_poses SET tx = tx + 1")
    r = run_summarize(store)
    assert r["places_done"] == 1 and r["places_kept"] == 1
    # other settings redo everything
    from summarize.canonical import CanonicalConfig

    r = run_summarize(store, SummarizeConfig(canonical=CanonicalConfig(alpha=50.0)))
    assert r["places_done"] == 2
    assert store.con.execute("SELECT max(rank) FROM canonical_views WHERE component_id = 0").fetchall()[0][0] == 1
    # a component that disappears takes its rows with it
    store.con.execute("UPDATE components SET is_place = false WHERE component_id = 1")
    run_summarize(store, SummarizeConfig(canonical=CanonicalConfig(alpha=50.0)))
    assert store.con.execute("SELECT count(*) FROM view_clusters WHERE component_id = 1").fetchall()[0][0] == 0
    assert store.con.execute("SELECT count(*) FROM place_summaries").fetchall()[0][0] == 1


def test_cli_json_text_html(summary_store, tmp_path, capsys):
    from placemine.cli import main

    store, _ = summary_store
    db = str(store.path)
    store.close()
    html = tmp_path / "s.html"
    main(["summarize", "--db", db, "--json", "--html", str(html)])
    r = json.loads(capsys.readouterr().out)
    assert [p["component_id"] for p in r["places"]] == [0, 1]
    assert r["places"][0]["canonical_views"][0]["cluster_size"] == 15
    assert r["html"] == str(html)
    page = html.read_text()
    assert page.startswith("<!DOCTYPE html>") and "eiffel" in page and "colosseum" in page
    assert "http://" not in page and "https://" not in page  # nothing fetched
    assert page.count("<figure") == 4  # 3 views of A, 1 of B (files absent: placeholders)
    main(["summarize", "--db", db])
    out = capsys.readouterr().out
    assert out.startswith("summarized 2 places") and "#1   place 0" in out
    with pytest.raises(SystemExit) as e:
        main(["summarize", "--db", str(tmp_path / "nope.duckdb")])
    assert e.value.code == 1
    assert "no placemine database" in capsys.readouterr().err


def test_collection_without_places_gets_geo_clusters_only(tmp_path):
    """Ingested photos with GPS, nothing reconstructed: no place, GPS clusters all the same."""
    import pyarrow as pa

    from index.store import Store

    with Store(tmp_path / "g.duckdb") as store:
        lat = [48.8584, 48.8585, 48.8584, 41.89]
        store.insert_arrow("images", {
            "image_id": pa.array([1, 2, 3, 4], pa.int32()), "path": ["a", "b", "c", "d"], "root": ["/x"] * 4,
            "content_hash": ["1", "2", "3", "4"], "bytes": pa.array([0] * 4, pa.int64()),
            "width": pa.array([8] * 4, pa.int32()), "height": pa.array([8] * 4, pa.int32()),
            "lat_deg": lat, "lon_deg": [2.2945, 2.2946, 2.2944, 12.49]})
        s = run_summarize(store)
        assert s["places"] == 0 and s["canonical_views"] == 0
        assert s["geo_clusters"] == {"landmark": 2, "city": 2}
        assert read_place_summaries(store) == []


def test_on_the_stage_runner_progress_and_a_failing_place(summary_store, monkeypatch):
    """Progress moves per place by its photos; a place that fails is reported, the others are
    stored, and a rerun summarizes only the failed one."""
    from index import stage as runner
    from summarize import stage

    store, _ = summary_store
    seen = []
    calls = {"chunked": 0}
    real_chunked = runner.run_chunked

    def spy(*a, **k):
        calls["chunked"] += 1
        return real_chunked(*a, **k)

    monkeypatch.setattr(stage, "run_chunked", spy)
    real_task = stage.summarize_place_work

    def broken(work):
        if work.component_id == 1:
            raise ValueError("no such view")
        return real_task(work)

    monkeypatch.setattr(stage, "summarize_place_work", broken)
    with pytest.raises(stage.SummarizeError, match=r"1 place\(s\) could not be summarized.*place 1: no such view"):
        run_summarize(store, SummarizeConfig(chunk_photos=10), progress=seen.append)
    assert calls["chunked"] == 1 and sum(seen) == 36 and seen == [30, 6]
    assert [r[0] for r in store.con.execute("SELECT component_id FROM place_summaries").fetchall()] == [0]
    assert store.con.execute("SELECT status FROM runs WHERE stage = 'summarize'").fetchall()[-1][0] == "failed"
    monkeypatch.setattr(stage, "summarize_place_work", real_task)
    r = run_summarize(store, SummarizeConfig(chunk_photos=10))
    assert r["places_done"] == 1 and r["places_kept"] == 1 and "places_failed" not in r


def test_index_stage_takes_the_forwarded_config(summary_store):
    from placemine.registry import StageContext
    from placemine.stages import stage_summarize
    from summarize.tags import TagConfig

    store, _ = summary_store
    stage_summarize(store, SummarizeConfig(rank_by="photos", tags=TagConfig(top_k=1)), StageContext())
    cfg = json.loads(store.con.execute("SELECT config_json FROM runs WHERE stage = 'summarize'").fetchall()[-1][0])
    assert cfg["rank_by"] == "photos" and cfg["tags"]["top_k"] == 1
    assert all(len(p["tags"]) <= 1 for p in read_place_summaries(store))
