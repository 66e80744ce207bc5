import json
import re
import subprocess
import sys

import numpy as np
from PIL import Image

from placemine.cli import cli


def run(*args):
    """Run the real entry point in a subprocess: exit codes and stderr as a user sees them."""
    return subprocess.run([sys.executable, "-m", "placemine", *args], capture_output=True, text=True)


def test_help_lists_every_command():
    r = run("--help")
    assert r.returncode == 0
    for name in ("ingest", "index", "stats", "synth"):
        assert name in r.stdout
    cli.load_all()
    assert len(cli.commands) >= 15
    for name in cli.commands:
        assert name in r.stdout
        sub = run(name, "--help")
        assert sub.returncode == 0, name
        if name not in ("synth", "popup-train"):  # they write photos or a model file, not a database
            assert "--db" in sub.stdout, name


def test_unknown_command_and_missing_folder_fail_cleanly(tmp_path):
    r = run("frobnicate")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "No such command 'frobnicate'" in r.stderr
    r = run("ingest", str(tmp_path / "nope"), "--db", str(tmp_path / "x.duckdb"))
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [f"placemine: error: no such folder: {tmp_path / 'nope'}"]
    assert not (tmp_path / "x.duckdb").exists()  # a failed command leaves no empty database behind


def test_stats_on_missing_db_is_one_line(tmp_path):
    r = run("stats", "--db", str(tmp_path / "none.duckdb"))
    assert r.returncode == 1 and "no placemine database" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_not_a_placemine_db(tmp_path):
    p = tmp_path / "x.duckdb"
    p.write_text("not a db")
    r = run("stats", "--db", str(p))
    assert r.returncode == 1 and "not a placemine database" in r.stderr and "Traceback" not in r.stderr


def test_ingest_then_stats_json(tmp_path):
    root = tmp_path / "photos"
    root.mkdir()
    for i in range(3):
        a = np.random.default_rng(i).integers(0, 255, (40, 60, 3), dtype=np.uint8)
        Image.fromarray(a).save(root / f"{i}.jpg")
    (root / "bad.jpg").write_text("nope")
    db = str(tmp_path / "db.duckdb")
    r = run("ingest", str(root), "--db", db, "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["new_images"] == 3 and out["errors"] == 1 and out["images_per_s"] > 0
    r = run("stats", "--db", db, "--json")
    st = json.loads(r.stdout)
    assert st["tables"]["images"] == 3 and st["ingest_error_count"] == 1
    assert st["runs"][0]["stage"] == "ingest"
    r = run("stats", "--db", db)
    assert "ingest errors: 1" in r.stdout and "bad.jpg" in r.stdout


def test_no_arguments_prints_help_and_succeeds():
    r = run()
    assert r.returncode == 0 and r.stderr == ""
    assert r.stdout.startswith("Usage: placemine") and "index" in r.stdout


def test_index_of_an_empty_folder_stops_with_the_reason(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "notes.txt").write_text("no photos here")
    r = run("index", str(empty), "--db", str(tmp_path / "db.duckdb"))
    assert r.returncode == 1
    assert r.stderr.strip().splitlines() == [
        f"placemine: error: no photos found in {empty} (JPEG, PNG, TIFF or WebP files, searched recursively)"]
    # nothing is created: the database (and its log) was left behind
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty"]
    # a hidden folder's photos are not found, as the walk passes them over
    (empty / ".thumbs").mkdir()
    (empty / ".thumbs" / "a.jpg").write_bytes(b"x")
    assert run("index", str(empty), "--db", str(tmp_path / "db.duckdb")).returncode == 1
    assert not (tmp_path / "db.duckdb").exists()


def test_every_reader_refuses_a_newer_geoloc_schema(tmp_path):
    import duckdb

    from index.store import Store

    db = tmp_path / "db.duckdb"
    photo = tmp_path / "q.jpg"
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (64, 80, 3), dtype=np.uint8)).save(photo)
    Store(db).close()
    con = duckdb.connect(str(db))
    con.execute("INSERT INTO schema_versions (component, version) VALUES ('geoloc', 99)")
    con.close()
    for args in (["stats"], ["geolocate", str(photo)], ["query", str(photo)], ["describe"]):
        r = run(*args, "--db", str(db))
        assert r.returncode == 1, (args, r.stderr)
        (line,) = r.stderr.strip().splitlines()
        assert re.fullmatch(f"placemine: error: {re.escape(str(db))} holds geoloc schema v99, this "
                            r"placemine knows v\d+; upgrade placemine", line), args


def test_no_arguments_uses_the_terminal_width_and_lists_h():
    import os

    r = subprocess.run([sys.executable, "-m", "placemine"], capture_output=True, text=True,
                       env={**os.environ, "COLUMNS": "72"})
    assert r.returncode == 0
    assert "-h, --help" in r.stdout  # as `placemine --help` lists it
    assert max(len(line) for line in r.stdout.splitlines()) <= 72  # was 110 whatever the terminal
