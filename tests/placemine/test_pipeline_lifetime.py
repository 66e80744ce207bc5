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
import threading
import time
from pathlib import Path

import duckdb
import pytest

from tests.processes import session_processes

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


def wait_gone(sid: int, seconds: float) -> list[str]:
    deadline = time.time() + seconds
    while time.time() < deadline and session_processes(sid):
        time.sleep(0.05)
    return session_processes(sid)


def kill_session(sid: int) -> None:
    for pid in session_processes(sid):
        try:
            os.kill(pid, signal.SIGKILL)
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


def default_stop_signals() -> None:
    """In the child before exec: the stop signals as a terminal gives them. A suite started in
    the background of a script (SIGINT ignored) or under nohup (SIGHUP ignored) would pass its
    ignored signals on, and placemine keeps a signal it was started ignoring ignored."""
    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, signal.SIG_DFL)


def start_index(photos: Path, db: Path, env: dict) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "placemine", "index", str(photos), "--db", str(db), "--until", "extract",
         "--workers", "2"], env=env, start_new_session=True, stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=default_stop_signals)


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
        err = p.stderr.read()  # every process that had it is gone: at its end
        for text in ("Traceback", "warn", "leaked"):
            assert text not in err, err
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


RACER = textwrap.dedent("""
    # opens the database for writing in a tight loop (until it gets in once) and for reading
    # every 0.3 s, until told to stop
    import json, sys, time
    from pathlib import Path
    from index.store import Store, StoreError
    db, stop = sys.argv[1], Path(sys.argv[2])
    got_in_at, refusals, reads, last_read = None, set(), [], 0.0
    while not stop.exists() and got_in_at is None:
        try:
            Store(db).close()
            got_in_at = time.time()
        except StoreError as e:
            refusals.add(str(e))
        if time.time() - last_read > 0.3:
            t0 = time.perf_counter()
            try:
                with Store(db, read_only=True) as s:
                    runs = s.con.execute("SELECT stage, status FROM runs ORDER BY run_id").fetchall()
                    n = s.count("images")
                reads.append([time.perf_counter() - t0, n, runs[-1] if runs else None])
            except StoreError as e:
                reads.append([time.perf_counter() - t0, str(e), None])
            last_read = time.time()
        time.sleep(0.005)
    print(json.dumps({"got_in_at": got_in_at, "refusals": sorted(refusals), "reads": reads}))
""")


def test_one_writer_for_the_whole_index_run_and_readers_meanwhile(synth_small, tmp_path, slow_env):
    # A second writer racing the run (between stages too, where the file passes from one stage
    # process to the next) never gets in and is told which command holds the database; readers
    # are let in between two results of a stage and see what is committed.
    import json

    env, mark = slow_env
    photos, db = synth_small / "images", tmp_path / "w.duckdb"
    other = tmp_path / "other"
    other.mkdir()
    for f in sorted(photos.rglob("*.jpg"))[:2]:
        (other / f"x_{f.name}").write_bytes(f.read_bytes())
    stop = tmp_path / "stop"
    env = {**env, "PLACEMINE_TEST_SLOW_S": "2.0"}  # the extract stage lasts while the commands below run
    p = start_index(photos, db, env)
    lines: list[tuple[float, str]] = []  # the coordinator's stage lines, as they come
    reader = threading.Thread(target=lambda: lines.extend((time.time(), ln) for ln in p.stdout), daemon=True)
    reader.start()
    racer = None
    try:
        deadline = time.time() + 90
        while time.time() < deadline and not db.exists() and p.poll() is None:
            time.sleep(0.01)
        racer = subprocess.Popen([sys.executable, "-c", RACER, str(db), str(stop)], env=env,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        wait_for(mark, p)
        plain = {**os.environ, "PYTHONPATH": str(ROOT)}
        ing = subprocess.run([sys.executable, "-m", "placemine", "ingest", str(other), "--db", str(db)],
                             env=plain, capture_output=True, text=True, timeout=120)
        stats = subprocess.run([sys.executable, "-m", "placemine", "stats", "--db", str(db)],
                               env=plain, capture_output=True, text=True, timeout=120)
        p.wait(timeout=300)
        reader.join(timeout=10)
        err = p.stderr.read()
        stop.touch()
        race = json.loads(racer.communicate(timeout=60)[0])
    finally:
        stop.touch()
        kill_session(p.pid)
        if racer is not None and racer.poll() is None:
            racer.kill()
    assert p.returncode == 0, err
    holder = f"in use by placemine index {photos} --until extract --workers 2 (PID {p.pid}, since "
    assert ing.returncode == 1 and ing.stderr.count("\n") == 1, ing.stderr
    assert ing.stderr.startswith(f"placemine: error: database {db} is {holder}"), ing.stderr
    assert stats.returncode == 0 and "images" in stats.stdout, stats.stderr
    # it got in once the run had ended (its last stage's line was printed before the lock went)
    extract_done = next(t for t, ln in lines if ln.startswith("extract"))
    assert race["got_in_at"] is None or race["got_in_at"] > extract_done, (race, lines)
    assert race["refusals"] and all(holder in r for r in race["refusals"]), race["refusals"]
    n = len(list(photos.rglob("*.jpg")))
    # read while the extract stage ran: every photo ingest committed
    during = [r for r in race["reads"] if r[2] == ["extract", "running"]]
    assert during and all(r[1] == n for r in during), race["reads"]
    assert all(isinstance(r[1], int) for r in race["reads"]), race["reads"]  # no reader refused
    con = duckdb.connect(str(db), read_only=True)
    assert con.execute("SELECT count(*) FROM images").fetchall()[0][0] == n  # OTHER never got in
    assert con.execute("SELECT count(*) FROM features").fetchall()[0][0] == n


def test_index_says_which_photos_did_not_reach_a_stage(synth_small, tmp_path, monkeypatch, capsys):
    # The race of the issue, played in-process: photos ingested under a run after its extract
    # stage (another writer, as before the writer lock). `index` must not print `done`.
    import placemine.pipeline as pipeline
    from index.ingest import run_ingest
    from placemine.cli import main

    photos, db = synth_small / "images", tmp_path / "c.duckdb"
    other = tmp_path / "other"
    other.mkdir()
    for f in sorted(photos.rglob("*.jpg"))[:2]:
        img = bytearray(f.read_bytes())
        img[-3] ^= 0xFF  # another file (another hash), the same picture
        (other / f"late_{f.name}").write_bytes(bytes(img))
    real = pipeline.run_pipeline

    def run_with_a_late_ingest(store, *args, **kw):
        report = real(store, *args, **{**kw, "isolate": False, "workers": 1})
        run_ingest(store, str(other))
        return report

    monkeypatch.setattr(pipeline, "run_pipeline", run_with_a_late_ingest)
    with pytest.raises(SystemExit) as info:
        main(["index", str(photos), "--db", str(db), "--until", "extract"])
    out, err = capsys.readouterr()
    assert info.value.code == 1
    assert "done in" not in out
    line = err.strip()
    assert "\n" not in line, err
    assert line.startswith("placemine: error: 2 photos did not reach every stage and have no recorded error: "
                           "extract 2 (late_"), line
    # a rerun finishes them: every photo extracted, nothing to report
    monkeypatch.setattr(pipeline, "run_pipeline", real)
    main(["index", "--db", str(db), "--until", "extract", "--workers", "1"])
    out, err = capsys.readouterr()
    assert "done in" in out and "did not reach" not in err, err


def test_nohup_keeps_a_command_going_through_a_hangup():
    # a SIGHUP the command was started ignoring (nohup) stays ignored: only the others stop it
    script = textwrap.dedent("""
        import os, signal
        signal.signal(signal.SIGHUP, signal.SIG_IGN)
        from index.processes import interrupt_on_signals
        interrupt_on_signals()
        os.kill(os.getpid(), signal.SIGHUP)
        print("still here", signal.getsignal(signal.SIGTERM) not in (signal.SIG_DFL, None))
    """)
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "still here True", (r.stdout, r.stderr)
