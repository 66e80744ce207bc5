"""Outputs that cannot be written: one line naming the folder, a non-zero exit, no traceback.

Tests run as root, for whom chmod does not stop a write: a read-only tmpfs mount gives the
``Read-only file system`` a user sees (skipped where mounting is not allowed), and a path under
a regular file gives an unwritable folder anywhere.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]


def _placemine(*args, cwd=None):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("PLACEMINE_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "placemine", *map(str, args)], capture_output=True,
                          text=True, env=env, cwd=cwd, timeout=300)


@pytest.fixture()
def read_only_mount(tmp_path, explore_db):
    """A read-only tmpfs holding a copy of explore_db (``db.duckdb``), or a skip."""
    mnt = tmp_path / "ro"
    mnt.mkdir()
    if shutil.which("mount") is None or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64m", "tmpfs", str(mnt)],
                                                       capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here (needs root with CAP_SYS_ADMIN)")
    try:
        shutil.copy(explore_db, mnt / "db.duckdb")
        if subprocess.run(["mount", "-o", "remount,ro", str(mnt)], capture_output=True).returncode:
            pytest.skip("cannot remount the tmpfs read-only")
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def _one_clear_line(r, folder):
    err = r.stderr.strip().splitlines()
    assert r.returncode != 0
    assert len(err) == 1, r.stderr
    assert str(folder) in err[0] and "cannot" in err[0], err[0]
    assert "OSError" not in r.stderr and "Errno" not in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("command", ["explore", "export"])
def test_read_only_folder_is_named(command, read_only_mount, explore_db):
    out = read_only_mount / "out"
    args = ["explore", out] if command == "explore" else ["export", "--ply", out]
    r = _placemine(*args, "--db", explore_db)
    _one_clear_line(r, read_only_mount)
    assert "Read-only file system" in r.stderr


def test_folder_under_a_file_is_named(explore_db, tmp_path):
    f = tmp_path / "a_file"
    f.write_text("x")
    for args in (["explore", f / "out"], ["export", "--ply", f / "ply"], ["export", "--geojson", f / "g.json"],
                 ["summarize", "--html", f / "s.html"]):
        r = _placemine(*args, "--db", explore_db)
        _one_clear_line(r, f)
    assert not (tmp_path / "out").exists()


def test_summary_page_from_a_read_only_database(read_only_mount, tmp_path):
    page = tmp_path / "summary.html"
    r = _placemine("summarize", "--db", read_only_mount / "db.duckdb", "--html", page)
    assert r.returncode == 0, r.stderr
    assert page.is_file() and "<!DOCTYPE html>" in page.read_text(encoding="utf-8")[:100]
    assert "not recomputed" in r.stderr and "#1" in r.stdout
