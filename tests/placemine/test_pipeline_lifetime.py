"""`placemine index` stopped from outside: kill -9, SIGTERM, SIGHUP, Ctrl-C (real signals).

The coordinator, its stage process, the stage's forkserver and pool workers run in a session
of their own; a test hook (a ``sitecustomize`` on the path of every process of it) makes each
extract task sleep, so the signal lands while workers are busy and some photos are done.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import duckdb
import pytest

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")

SLOW_HOOK = textwrap.dedent("""
    # test hook: every executor task of PLACEMINE_TEST_SLOW_TASK sleeps first and leaves a mark
    import os
    if os.environ.get("PLACEMINE_TEST_SLOW_TASK"):
        import functools
        import time

        import index.executor as _ex

        _orig_call = _ex._call

        def _call(fn, item):
            task = fn.args[0] if isinstance(fn, functools.partial) and fn.args else fn
            if getattr(task, "__name__", "") == os.environ["PLACEMINE_TEST_SLOW_TASK"]:
                open(os.environ["PLACEMINE_TEST_MARK"], "a").close()
                time.sleep(float(os.environ["PLACEMINE_TEST_SLOW_S"]))
            return _orig_call(fn, item)

        _ex._call = _call
""")


def session_processes(sid: int) -> list[str]:
    """``pid command`` of every live (not zombie) process of session ``sid``, from /proc."""
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            fields = Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()
            cmd = Path(f"/proc/{d}/cmdline").read_bytes().replace(b"\0", b" ").decode()[:120]
        except OSError:
            continue
        if int(fields[3]) == sid and fields[0] != "Z":
            out.append(f"{d} {cmd}")
    return out


def wait_gone(sid: int, seconds: float) -> list[str]:
    deadline = time.time() + seconds
    while time.time() < deadline and session_processes(sid):
        time.sleep(0.05)
    return session_processes(sid)


def kill_session(sid: int) -> None:
    for line in session_processes(sid):
        try:
            os.kill(int(line.split()[0]), signal.SIGKILL)
        except OSError:
            pass


@pytest.fixture
def slow_env(tmp_path):
    """Environment whose processes sleep 1 s in each extract task (a mark file says one began)."""
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(SLOW_HOOK)
    mark = tmp_path / "extract-began"
    env = {**os.environ, "PYTHONPATH": f"{hook}{os.pathsep}{ROOT}", "PLACEMINE_TEST_SLOW_TASK": "_extract_task",
           "PLACEMINE_TEST_SLOW_S": "1.0", "PLACEMINE_TEST_MARK": str(mark)}
    return env, mark


def start_index(photos: Path, db: Path, env: dict) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "placemine", "index", str(photos), "--db", str(db), "--until", "extract",
         "--workers", "2"], env=env, start_new_session=True, stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for(mark: Path, p: subprocess.Popen, seconds: float = 90.0) -> None:
    deadline = time.time() + seconds
    while time.time() < deadline and not mark.exists() and p.poll() is None:
        time.sleep(0.05)
    assert mark.exists(), f"the extract stage did not start: {p.communicate()}"
    time.sleep(2.5)  # two workers, 1 s a photo: a few photos are done, two are in their tasks


def rerun(photos: Path, db: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "placemine", "index", str(photos), "--db", str(db),
                           "--until", "extract", "--workers", "2"], env=env, capture_output=True,
                          text=True, timeout=300)


def test_kill_9_of_the_coordinator_takes_the_stage_and_its_workers_within_2_s(synth_small, tmp_path, slow_env):
    env, mark = slow_env
    photos, db = synth_small / "images", tmp_path / "k.duckdb"
    p = start_index(photos, db, env)
    try:
        wait_for(mark, p)
        before = session_processes(p.pid)
        # coordinator, resource tracker, stage process, forkserver, two workers
        assert len(before) >= 5, before
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
        left = wait_gone(p.pid, 2.0)
        assert not left, f"alive 2 s after the coordinator's kill -9: {left}"
    finally:
        kill_session(p.pid)
    # nothing holds the database: an immediate rerun resumes and finishes the stage
    r = rerun(photos, db)
    assert r.returncode == 0, r.stderr
    con = duckdb.connect(str(db), read_only=True)
    n = con.execute("SELECT count(*) FROM images").fetchall()[0][0]
    assert n == len(list(photos.rglob("*.jpg")))
    assert con.execute("SELECT count(DISTINCT image_id) FROM features").fetchall()[0][0] == n
    status = dict(con.execute("SELECT stage || ':' || status, count(*) FROM runs GROUP BY ALL").fetchall())
    assert status.get("extract:interrupted") == 1 and "extract:failed" not in status, status


@pytest.mark.parametrize("signum,group", [(signal.SIGTERM, False), (signal.SIGHUP, True), (signal.SIGINT, True)],
                         ids=["SIGTERM to the coordinator", "SIGHUP to the group", "Ctrl-C"])
def test_a_stop_signal_commits_what_finished_and_says_aborted(synth_small, tmp_path, slow_env, signum, group):
    # SIGTERM from `kill PID` reaches the coordinator alone; a closed terminal's SIGHUP and a
    # Ctrl-C reach every process of the group at once
    env, mark = slow_env
    photos, db = synth_small / "images", tmp_path / "t.duckdb"
    p = start_index(photos, db, env)
    try:
        wait_for(mark, p)
        t0 = time.time()
        (os.killpg if group else os.kill)(p.pid, signum)
        _, err = p.communicate(timeout=60)
        took = time.time() - t0
        left = wait_gone(p.pid, 2.0)
    finally:
        kill_session(p.pid)
    assert p.returncode == 128 + signum, err
    assert err.count("placemine: aborted") == 1, err
    for text in ("Traceback", "stack trace", "SIGTERM", "Aborted at", "KeyboardInterrupt", "Interrupted"):
        assert text not in err, err
    assert took < 10, f"{took:.1f} s to stop"
    assert not left, f"alive after the coordinator ended: {left}"
    con = duckdb.connect(str(db), read_only=True)
    runs = dict(con.execute("SELECT stage, status FROM runs").fetchall())
    assert runs == {"ingest": "ok", "extract": "interrupted"}, runs
    done = con.execute("SELECT count(*) FROM features").fetchall()[0][0]
    n = con.execute("SELECT count(*) FROM images").fetchall()[0][0]
    assert 0 < done < n, (done, n)  # what had finished is committed, the rest is not
    con.close()
    r = rerun(photos, db)  # at once: the database is free and the stage resumes
    assert r.returncode == 0, r.stderr
    assert f"{n - done} photos" in r.stdout, r.stdout
    con = duckdb.connect(str(db), read_only=True)
    assert con.execute("SELECT count(DISTINCT image_id), count(*) FROM features").fetchall()[0] == (n, n)
