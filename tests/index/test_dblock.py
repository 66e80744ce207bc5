"""index.dblock through the store: one writer per database, readers let in between writes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from index.dblock import command_line, lock_path, readers_path
from index.store import Store, StoreInUseError

ROOT = Path(__file__).resolve().parents[2]


def _writer(p: Path, body: str, *argv: str) -> subprocess.Popen:
    """A process holding ``p`` writable (its command line ends with ``argv``) that prints
    "ready", then runs ``body`` (``s`` is its store) until stdin closes."""
    return subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import sys, threading, time
        from index.store import Store
        s = Store({str(p)!r})
        s.con.execute("CREATE TABLE IF NOT EXISTS t (i INTEGER)")
        stop = threading.Event()
        threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
        print("ready", flush=True)
    """) + textwrap.dedent(body), *argv], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})


def test_a_second_writer_is_refused_with_the_holders_command_and_the_lock_goes_with_it(tmp_path):
    p = tmp_path / "a.duckdb"
    w = _writer(p, "stop.wait()\ns.close()\n", "placemine", "index", "photos", "--db", str(p))
    try:
        assert w.stdout.readline().strip() == "ready"
        assert lock_path(p).exists() and readers_path(p).exists()
        with pytest.raises(StoreInUseError) as info:
            Store(p)
        msg = str(info.value)
        assert msg.startswith(f"database {p} is in use by placemine index photos (PID {w.pid}, since ")
        assert msg.endswith("); wait for it to finish or use another --db"), msg
    finally:
        w.communicate("", timeout=30)
    assert not lock_path(p).exists() and not readers_path(p).exists()  # closed: its files went
    with Store(p) as s:
        assert s.has_table("t")


def test_a_killed_writers_lock_file_is_taken_over(tmp_path):
    p = tmp_path / "k.duckdb"
    w = _writer(p, "import os, signal\nos.kill(os.getpid(), signal.SIGKILL)\n")
    w.communicate(timeout=30)
    assert w.returncode == -signal.SIGKILL
    assert lock_path(p).exists()  # left behind, unlocked
    with Store(p) as s:
        assert s.has_table("t")


def test_a_reader_is_let_in_between_two_writes_and_the_writer_goes_on(tmp_path):
    # the writer commits a row every 50 ms and offers the file to readers after each, as the
    # chunked stage runner does; a reader waits for it instead of being refused
    p = tmp_path / "r.duckdb"
    w = _writer(p, """
        n = 0
        while not stop.is_set():
            with s.transaction():
                s.con.execute("INSERT INTO t VALUES (?)", [n])
            n += 1
            s.let_readers_in()
            time.sleep(0.05)
        print(n, s.count("t"), flush=True)
        s.close()
    """, "placemine", "ingest", "photos")
    try:
        assert w.stdout.readline().strip() == "ready"
        time.sleep(0.5)
        seen = []
        for _ in range(3):
            t0 = time.perf_counter()
            with Store(p, read_only=True) as r:
                waited = time.perf_counter() - t0
                rows = r.con.execute("SELECT count(*), count(DISTINCT i), coalesce(max(i), -1) FROM t").fetchall()[0]
            assert waited < 5, waited
            assert rows[0] == rows[1] == rows[2] + 1  # every committed row, no half of a write
            seen.append(rows[0])
            time.sleep(0.3)
        assert seen[0] < seen[1] < seen[2]  # the writer went on between the reads
    finally:
        out, err = w.communicate("", timeout=60)
    n, stored = map(int, out.split()[-2:])
    assert n == stored > seen[-1], err


def test_command_line_names_a_placemine_command_without_its_db():
    assert command_line(["/usr/bin/python3", "-m", "placemine", "index", "photos", "--db", "x.duckdb"]) == \
        "placemine index photos"
    assert command_line(["/venv/bin/placemine", "ingest", "my photos", "--db=x.duckdb", "--workers", "2"]) == \
        "placemine ingest 'my photos' --workers 2"
    assert command_line(["/usr/bin/python3.11", "-c", "import this"]) == "python3.11 -c …"
    assert command_line(["/usr/bin/python3", "job.py", "--n", "3"]) == "python3 job.py --n 3"


# a writer's first step: six photos' features (what a reader counts)
_SIX_PHOTOS = """
        import numpy as np
        from index.features import _write_chunk

        rng = np.random.default_rng(0)
        feats = [(i, np.zeros((50, 4), np.float32), rng.integers(0, 255, (50, 128)).astype(np.uint8), 1.0)
                 for i in range(1, 7)]
        with s.transaction():
            _write_chunk(s, feats, [], "opencv-sift", 0)
"""


def _reader_wait(p: Path, w: subprocess.Popen, signal_line: str) -> float:
    """Seconds a reader waits for ``p`` once writer ``w`` printed ``signal_line``."""
    assert w.stdout.readline().strip() == "ready"
    assert w.stdout.readline().strip() == signal_line
    time.sleep(0.3)  # the long step is under way
    t0 = time.perf_counter()
    with Store(p, read_only=True) as r:
        waited = time.perf_counter() - t0
        assert r.count("features") == 6
    return waited


def test_a_reader_gets_in_during_a_long_computation_of_a_stage(tmp_path):
    """Vocabulary k-means (here made to take 8 s) touches no table: the writer does not hold
    the file through it, and a reader waits well under the computation (it waited all 8 s)."""
    p = tmp_path / "v.duckdb"
    w = _writer(p, _SIX_PHOTOS + """
        from index.vocab import read_vocabulary, run_vocab
        from index.vocab_settings import VocabConfig
        from index.vocabulary import Vocabulary

        fit = Vocabulary.fit

        def slow_fit(self, X, progress=None):
            print("fitting", flush=True)
            time.sleep(8)
            return fit(self, X, progress=progress)

        Vocabulary.fit = slow_fit
        t0 = time.perf_counter()
        run_vocab(s, VocabConfig(n_words=8, n_iter=5), progress=False)
        print(round(time.perf_counter() - t0, 2), len(read_vocabulary(s).centroids_), flush=True)
        s.close()
    """, "placemine", "index", "photos")
    try:
        waited = _reader_wait(p, w, "fitting")
    finally:
        out, err = w.communicate("", timeout=120)
    assert w.returncode == 0, err[-2000:]
    assert waited < 2.0, waited
    stage_s, n_words = out.split()[-2:]
    assert int(n_words) == 8 and float(stage_s) >= 8  # the writer went on and stored it
    with Store(p, read_only=True) as r:
        assert r.con.execute("SELECT status FROM runs WHERE stage = 'vocab'").fetchall() == [("ok",)]


def test_a_reader_gets_in_while_a_stage_task_computes_in_the_writers_process(tmp_path):
    """A stage run with one worker computes its tasks in the writing process (here one task of
    8 s): a reader gets the file meanwhile, not after the task."""
    p = tmp_path / "t.duckdb"
    w = _writer(p, _SIX_PHOTOS + """
        from index.stage import Chunks, Execution, run_chunked

        def task(i):
            print("computing", flush=True)
            time.sleep(8)
            return i * 2

        def write(ok, failed):
            s.con.executemany("INSERT INTO t VALUES (?)", [[r] for _, r in ok])
            return {"rows": len(ok)}

        with s.run("test-stage") as run:
            run_chunked(s, run, Chunks([21], task, write, chunk=1), Execution(workers=1))
        print(s.count("t"), flush=True)
        s.close()
    """, "placemine", "index", "photos")
    try:
        waited = _reader_wait(p, w, "computing")
    finally:
        out, err = w.communicate("", timeout=120)
    assert w.returncode == 0, err[-2000:]
    assert waited < 2.0, waited
    assert out.split()[-1] == "1"  # the writer connected again and wrote the task's result
