"""The sfm subcommands end to end on a synthetic store."""

import json

from click.testing import CliRunner

from placemine.cli import cli


def _run(*args):
    res = CliRunner().invoke(cli, list(args), catch_exceptions=False)
    return res


def test_match_tracks_reconstruct_export(synth_db_path, tmp_path):
    db = str(synth_db_path)
    r = _run("match", "--db", db, "--workers", "1", "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["verified"] == 30  # 2 places x C(6, 2)
    r = _run("tracks", "--db", db, "--json")
    assert json.loads(r.output)["track_length_histogram"] == {"6": 400}
    r = _run("reconstruct", "--db", db, "--json")
    out = json.loads(r.output)
    assert out["models"] == 2 and out["registered"] == 12
    r = _run("export", "--db", db, "--colmap", str(tmp_path / "m"), "--ply", str(tmp_path / "p"), "--json")
    out = json.loads(r.output)
    assert len(out["colmap"]) == 2 and len(out["ply"]) == 2
    from sfm.colmap import read_model

    assert read_model(out["colmap"][1]).num_reg_images() == 6


def test_errors_are_one_line(tmp_path):
    r = _run("export", "--db", str(tmp_path / "none.duckdb"), "--ply", str(tmp_path / "x"))
    assert r.exit_code != 0 and "no placemine database" in r.output
    r = _run("match", "--db", str(tmp_path / "none.duckdb"))
    assert r.exit_code != 0 and "no placemine database" in r.output
