"""`placemine explore`: the files it writes, escaping, thumbnails, offline assets."""

from __future__ import annotations

import html
import json
import re
from pathlib import Path

import numpy as np
from click.testing import CliRunner
from PIL import Image

from index.store import Store
from placemine.cli import cli
from placemine.explore import data as D
from placemine.explore.html import json_for_script


def _pages(out):
    return {p.name: p.read_text(encoding="utf-8") for p in out.glob("*.html")}


def test_writes_index_and_a_page_per_model(explorer_out, explore_db):
    out, summary = explorer_out
    with Store(explore_db, read_only=True) as store:
        n_models = store.count("reconstructions")
        n_photos = store.count("images")
    pages = _pages(out)
    assert "index.html" in pages
    assert summary["models"] == n_models >= 2
    popups = sorted(n for n in pages if n.startswith("popup_"))
    places = sorted(n for n in pages if n.startswith("place_"))
    assert sorted(set(pages) - set(popups) - set(places)) == sorted(["index.html"] + [f"model_{i}.html"
                                                                                      for i in range(1, n_models + 1)])
    # one pop-up per model (its first registered photo), linked from the model's page
    assert len(popups) == summary["popups"] == n_models and summary["popup_errors"] == []
    for i in range(1, n_models + 1):
        linked = re.findall(r'href="(popup_\d+\.html)"', pages[f"model_{i}.html"])
        assert len(linked) == 1 and linked[0] in popups
        assert 'href="model_' in pages[linked[0]] and '"type":"mesh3d"' in pages[linked[0]]
    assert summary["thumbnails"] == n_photos and summary["missing_photos"] == 0
    # every model page is linked from the collection page
    for i in range(1, n_models + 1):
        assert f'href="model_{i}.html"' in pages["index.html"]
    bundles = [p.name for p in (out / "assets").glob("plotly*.js")]
    assert bundles and all((out / "assets" / b).stat().st_size > 1_000_000 for b in bundles)
    topo = (out / "assets" / "world_110m.js").read_text()
    assert "PlotlyGeoAssets.topojson.world_110m" in topo and '"coastlines"' in topo


def test_a_place_page_per_place_with_time_lapses(explorer_out, explore_db):
    """Each time-lapse is on its place's page, its frames and video copied beside it (the
    folder opens anywhere), the page linked from the collection page."""
    from summarize.readers import read_timelapses

    out, summary = explorer_out
    with Store(explore_db, read_only=True) as store:
        tls = read_timelapses(store)
    assert tls, "the demo collection has time-lapses (tests/placemine/explore/conftest.py)"
    pages = _pages(out)
    by_place = {t["place"] for t in tls}
    assert sorted(n for n in pages if n.startswith("place_")) == sorted(f"place_{c}.html" for c in by_place)
    assert summary["timelapse_pages"] == len(by_place) and summary["timelapse_frames_missing"] == 0
    for t in tls:
        page = pages[f"place_{t['place']}.html"]
        assert f'href="place_{t["place"]}.html"' in pages["index.html"]
        data = json.loads(html.unescape(page.split('id="pm-data">', 1)[1].split("</script>", 1)[0]))
        player = next(p for p in data["timelapses"] if p["id"] == f"place_{t['place']}_view_{t['view_cluster']}")
        assert [f["photo"] for f in player["frames"]] == [f["photo"] for f in t["frames"]]
        for f, stored in zip(player["frames"], t["frames"], strict=True):
            assert not f["src"].startswith("/") and (out / f["src"]).read_bytes() == Path(stored["file"]).read_bytes()
        # its time axis: one marker per frame at its date
        axis = data["figures"][player["axis"]]["data"][0]
        assert len(axis["x"]) == len(t["frames"]) and axis["x"][0][:10] == f"{t['taken_from']:%Y-%m-%d}"


def test_pages_reference_only_local_files(explorer_out):
    out, _ = explorer_out
    for name, text in _pages(out).items():
        for ref in re.findall(r'(?:src|href)="([^"]*)"', text):
            assert not re.match(r"^[a-z]+:", ref), f"{name} refers to {ref}"
            assert (out / html.unescape(ref)).exists(), f"{name}: {ref} is missing"
        assert "cdn.plot.ly" not in text and "https://" not in text.split('id="pm-data"')[0]


def test_thumbnails_are_small_jpegs_not_the_originals(explorer_out, explore_db):
    out, _ = explorer_out
    thumbs = sorted((out / "thumbs").glob("*.jpg"))
    assert thumbs
    for t in thumbs:
        with Image.open(t) as im:
            assert im.format == "JPEG" and max(im.size) <= 320
    with Store(explore_db, read_only=True) as store:
        root = store.con.execute("SELECT any_value(root) FROM images").fetchall()[0][0]
    for text in _pages(out).values():
        assert f'src="{root}' not in text and "file://" not in text


def test_file_strings_are_escaped(explorer_out, hostile):
    HOSTILE_NAME, HOSTILE_MAKE = hostile["name"], hostile["make"]
    out, _ = explorer_out
    pages = _pages(out)
    everything = "".join(pages.values())
    for raw in (HOSTILE_NAME, HOSTILE_MAKE, "<img src=x", "<script>alert"):
        assert raw not in everything
    # the hostile name is shown, escaped, on the page of the model that holds its photo
    assert any(html.escape(HOSTILE_NAME, quote=True) in t for t in pages.values())
    # and sits in the JSON data block only with < > & encoded
    blocks = [t.split('id="pm-data">', 1)[1].split("</script>", 1)[0] for t in pages.values()]
    assert all("<" not in b for b in blocks)
    assert any(json.dumps(HOSTILE_NAME)[1:-1].replace("<", "\\u003c").replace(">", "\\u003e")
               .replace("&", "\\u0026") in b for b in blocks)


def test_json_for_script_round_trips():
    s = "</script><script>alert(1)</script> & \u2028"
    enc = json_for_script({"p": s})
    assert "<" not in enc and ">" not in enc and "&" not in enc
    assert json.loads(enc) == {"p": s}


def test_rerun_reuses_thumbnails_and_reports_missing_photos(explore_db, tmp_path):
    from placemine.explore import build_explorer

    with Store(explore_db, read_only=True) as store:
        first = build_explorer(store, tmp_path)
        stamps = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "thumbs").glob("*.jpg")}
        second = build_explorer(store, tmp_path)
    assert first["thumbnails"] == second["thumbnails"]
    assert {p.name: p.stat().st_mtime_ns for p in (tmp_path / "thumbs").glob("*.jpg")} == stamps


def test_missing_original_is_a_placeholder(explore_db, tmp_path):
    import shutil

    from placemine.explore import build_explorer

    db = tmp_path / "copy.duckdb"
    shutil.copyfile(explore_db, db)
    with Store(db) as store:
        store.con.execute("UPDATE images SET root = ? WHERE image_id = 1", [str(tmp_path / "gone")])
    with Store(db, read_only=True) as store:
        out = build_explorer(store, tmp_path / "out")
    assert out["missing_photos"] == 1
    assert "photo not found" in "".join(_pages(tmp_path / "out").values())


def test_places_ranked_by_photo_count(explore_db):
    with Store(explore_db, read_only=True) as store:
        places = D.read_places(store)
        comp = dict(store.con.execute("SELECT component_id, n_images FROM components WHERE is_place").fetchall())
    assert [p.component_id for p in places] == sorted(comp, key=lambda c: (-comp[c], c))
    assert all(p.lat_deg is not None for p in places)


def test_model_view_unregistered_and_neighbours(explore_db):
    with Store(explore_db, read_only=True) as store:
        v = D.read_model_view(store, 1)
        verified = store.con.execute(
            "SELECT count(*) FROM matches WHERE verified AND (image_id_a = ? OR image_id_b = ?)",
            [int(v.image_ids[0])] * 2).fetchall()[0][0]
    assert set(v.image_ids) <= set(v.component_image_ids)
    assert len(v.neighbours[int(v.image_ids[0])]) == min(verified, 12)
    c = v.centres
    assert c.shape == (len(v.image_ids), 3) and np.isfinite(c).all()
    enu = D.to_enu(v)
    assert enu is not None
    # geo-registered camera centres land near the photos' GPS (metres)
    gps = np.array([v.gps_enu[int(i)] for i in v.image_ids if int(i) in v.gps_enu])
    cen = np.array([enu[1][k] for k, i in enumerate(v.image_ids) if int(i) in v.gps_enu])
    assert np.median(np.linalg.norm(gps - cen, axis=1)) < 5.0


def test_cli_explore(explore_db, tmp_path):
    r = CliRunner().invoke(cli, ["explore", str(tmp_path / "site"), "--db", str(explore_db), "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    assert out["out"].endswith("index.html") and out["pages"] >= 3
    r = CliRunner().invoke(cli, ["explore", str(tmp_path / "x"), "--db", str(tmp_path / "none.duckdb")])
    assert r.exit_code != 0 and "no placemine database" in r.output


def test_stage_table_shows_the_run_that_did_the_work(explore_db, tmp_path):
    """A resume that found every photo extracted does not replace the run that extracted them."""
    import shutil

    from placemine.explore import build_explorer

    db = tmp_path / "copy.duckdb"
    shutil.copy(explore_db, db)
    with Store(db) as store:
        before = {s["stage"]: s for s in D.stage_counts(store)}
        n = store.count("features")
        store.finish_run(store.start_run("extract"), "ok", images=0, features=0, skipped=n)
        store.finish_run(store.start_run("match"), "ok", pairs=0, verified=0, skipped=10)
    with Store(db, read_only=True) as store:
        after = {s["stage"]: s for s in D.stage_counts(store)}
        build_explorer(store, tmp_path / "out")
    for stage in ("extract", "match"):
        assert after[stage]["seconds"] == before[stage]["seconds"] and after[stage]["resumed"] == 1
    assert after["ingest"]["resumed"] == 0
    page = (tmp_path / "out" / "index.html").read_text(encoding="utf-8")
    assert page.count("(then 1 resume with nothing new)") == 2


def test_last_work_runs_keeps_failures_and_work():
    runs = [(1, "extract", "ok", 5.0, {"images": 18}), (2, "extract", "ok", 0.01, {"images": 0, "skipped": 18}),
            (3, "vocab", "ok", 9.0, {"n_words": 10}), (4, "vocab", "ok", 0.1, {"reused": True}),
            (5, "match", "ok", 7.0, {"pairs": 9}), (6, "match", "interrupted", 1.0, {"pairs": 0})]
    last = D.last_work_runs(runs)
    assert last["extract"] == ("ok", 5.0, 1) and last["vocab"] == ("ok", 9.0, 1)
    assert last["match"] == ("interrupted", 1.0, 0)  # a run cut short is news
