import re
import subprocess
import sys
import textwrap
from pathlib import Path

import duckdb
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from index.store import (
    NotPlacemineError,
    SchemaTooNewError,
    Store,
    StoreInUseError,
    decode_array,
    encode_array,
)


def test_new_db_has_schema_and_meta(tmp_path):
    with Store(tmp_path / "a.duckdb") as s:
        assert {"images", "image_paths", "ingest_errors", "runs", "schema_versions",
                "features", "candidate_pairs"} <= set(s.tables())
        assert s.schema_version("index") >= 2
    # reopening applies nothing twice
    with Store(tmp_path / "a.duckdb") as s:
        n = s.con.execute("SELECT count(*) FROM schema_versions WHERE component='index'").fetchall()[0][0]
        assert n == s.schema_version("index")


def test_component_migrations_apply_in_order_once(tmp_path):
    migs = ["CREATE TABLE t1 (x INTEGER)", "ALTER TABLE t1 ADD COLUMN y INTEGER;\nCREATE TABLE t2 (z INTEGER)"]
    with Store(tmp_path / "a.duckdb") as s:
        s.ensure_schema("demo", migs[:1])
        assert s.schema_version("demo") == 1
        s.ensure_schema("demo", migs)
        assert s.schema_version("demo") == 2
        s.ensure_schema("demo", migs)
        cols = [r[0] for r in s.con.execute("DESCRIBE t1").fetchall()]
        assert cols == ["x", "y"] and s.has_table("t2")


def test_newer_schema_refused(tmp_path):
    p = tmp_path / "a.duckdb"
    with Store(p) as s:
        s.con.execute("INSERT INTO schema_versions (component, version) VALUES ('index', 99)")
    with pytest.raises(SchemaTooNewError, match="newer|upgrade"):
        Store(p)


def test_failed_migration_rolls_back(tmp_path):
    with Store(tmp_path / "a.duckdb") as s:
        with pytest.raises(duckdb.Error):
            s.ensure_schema("demo", ["CREATE TABLE ok1 (x INT)", "CREATE TABLE broken ("])
        assert s.schema_version("demo") == 0 and not s.has_table("ok1")


def test_foreign_duckdb_and_non_duckdb_refused(tmp_path):
    other = tmp_path / "other.duckdb"
    con = duckdb.connect(str(other))
    con.execute("CREATE TABLE customers (id INT)")
    con.close()
    with pytest.raises(NotPlacemineError, match="not a placemine database"):
        Store(other)
    txt = tmp_path / "notes.duckdb"
    txt.write_text("hello, this is not a database at all\n")
    with pytest.raises(NotPlacemineError, match="not a placemine database"):
        Store(txt)


def test_runs_recorded(tmp_path):
    with Store(tmp_path / "a.duckdb") as s:
        r = s.start_run("demo", {"k": 3})
        s.finish_run(r, rows=5)
        stage, status, counts, h = s.con.execute(
            "SELECT stage, status, counts_json, config_hash FROM runs").fetchall()[0]
        assert stage == "demo" and status == "ok" and '"rows": 5' in counts and len(h) == 16


def test_run_context_records_ok_failed_and_interrupted(tmp_path):
    from index.processes import Interrupted

    with Store(tmp_path / "a.duckdb") as s:
        with s.run("good", {"k": 1}) as r:
            r.counts["rows"] = 2
        with pytest.raises(ValueError), s.run("bad") as r:
            r.counts["rows"] = 7
            raise ValueError("bad input")
        # Ctrl-C, and SIGTERM / SIGHUP (Interrupted), cut a run short: it did not fail
        with pytest.raises(KeyboardInterrupt), s.run("ctrl-c") as r:
            raise KeyboardInterrupt
        with pytest.raises(KeyboardInterrupt), s.run("sigterm") as r:
            raise Interrupted(15)
        rows = s.con.execute("SELECT stage, status, counts_json FROM runs ORDER BY run_id").fetchall()
        assert [(a, b) for a, b, _ in rows] == [("good", "ok"), ("bad", "failed"), ("ctrl-c", "interrupted"),
                                                ("sigterm", "interrupted")]
        assert '"rows": 2' in rows[0][2] and '"rows": 7' in rows[1][2]


def test_insert_arrow_bulk_and_conflicts(tmp_path):
    with Store(tmp_path / "a.duckdb") as s:
        n = s.insert_arrow("ingest_errors", {"root": ["r"] * 3, "path": ["a", "b", "c"],
                                             "reason": ["x", "y", "z"], "bytes": [1, 2, 3]})
        assert n == 3 and s.count("ingest_errors") == 3
        s.insert_arrow("ingest_errors", {"root": ["r"], "path": ["a"], "reason": ["new"], "bytes": [9]},
                       on_conflict="replace")
        assert s.con.execute("SELECT reason FROM ingest_errors WHERE path='a'").fetchall()[0][0] == "new"
        s.insert_arrow("ingest_errors", {"root": ["r"], "path": ["b"], "reason": ["no"], "bytes": [9]},
                       on_conflict="ignore")
        assert s.con.execute("SELECT reason FROM ingest_errors WHERE path='b'").fetchall()[0][0] == "y"


@settings(max_examples=40, deadline=None)
@given(hnp.arrays(dtype=st.sampled_from([np.uint8, np.float32, np.int32, np.float64]),
                  shape=hnp.array_shapes(min_dims=2, max_dims=2, min_side=1, max_side=40)))
def test_codec_round_trip(a):
    blob = encode_array(a, a.dtype, a.shape[1:])
    b = decode_array(blob, a.dtype, a.shape[1:])
    assert b.dtype == a.dtype and b.shape == a.shape
    np.testing.assert_array_equal(a, b)


def test_codec_checks_dtype_and_shape():
    a = np.zeros((3, 128), np.uint8)
    with pytest.raises(ValueError, match="dtype"):
        encode_array(a.astype(np.float32), np.uint8, (128,))
    with pytest.raises(ValueError, match="shape"):
        encode_array(a, np.uint8, (64,))
    with pytest.raises(ValueError, match="whole number"):
        decode_array(b"\x00" * 130, np.uint8, (128,))


def test_codec_blob_through_duckdb(tmp_path):
    a = np.random.default_rng(0).integers(0, 256, (500, 128), dtype=np.uint8)
    con = duckdb.connect(str(tmp_path / "c.duckdb"))
    con.execute("CREATE TABLE t (b BLOB)")
    con.execute("INSERT INTO t VALUES (?)", [encode_array(a, np.uint8, (128,))])
    np.testing.assert_array_equal(decode_array(con.execute("SELECT b FROM t").fetchall()[0][0], np.uint8, (128,)), a)


def _hold_open(p, *argv: str, raw: bool = False) -> subprocess.Popen:
    """A process that opens ``p`` writable (``raw``: with duckdb itself, not a Store), prints
    "ready" and waits for a line on stdin; ``argv`` is appended to its command line (what the
    lock message reads)."""
    opener = f"import duckdb; s = duckdb.connect({str(p)!r})" if raw else \
        f"from index.store import Store; s = Store({str(p)!r})"
    return subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import sys
        {opener}
        print("ready", flush=True)
        sys.stdin.readline()
    """), *argv], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)


@pytest.mark.parametrize("raw", [False, True], ids=["a Store", "duckdb itself"])
def test_db_in_use_by_another_process(tmp_path, raw):
    p = tmp_path / "busy.duckdb"
    Store(p).close()
    holder = _hold_open(p, raw=raw)
    # the holder's command line does not say placemine: it is named as a program (with its
    # start when it holds placemine's writer lock), and readers are refused at once too
    want = r"in use by another program \(python[0-9.]*, PID \d+\)" if raw else \
        r"in use by python[0-9.]* -c … \(PID \d+, since \d\d:\d\d\)"
    try:
        assert holder.stdout.readline().strip() == "ready"
        with pytest.raises(StoreInUseError, match=want):
            Store(p)
        r = subprocess.run([sys.executable, "-m", "placemine", "stats", "--db", str(p)],
                           capture_output=True, text=True)
        assert r.returncode != 0
        assert re.search(want, r.stderr), r.stderr
        assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    finally:
        holder.communicate("\n", timeout=20)


def test_db_in_use_by_a_placemine_command_says_so(tmp_path):
    p = tmp_path / "busy.duckdb"
    Store(p).close()
    # a process whose command line is a placemine command
    holder = _hold_open(p, "placemine", "index", "photos", "--db", str(p))
    try:
        assert holder.stdout.readline().strip() == "ready"
        with pytest.raises(StoreInUseError,
                           match=r"in use by placemine index photos \(PID \d+, since \d\d:\d\d\); wait"):
            Store(p)
    finally:
        holder.communicate("\n", timeout=20)


def test_killed_runs_are_marked_interrupted_when_the_next_run_starts(tmp_path):
    p = tmp_path / "a.duckdb"
    # a process that starts a run and is killed before it can finish it
    r = subprocess.run([sys.executable, "-c", textwrap.dedent(f"""
        import os, signal
        from index.store import Store
        s = Store({str(p)!r})
        s.start_run("extract", {{"x": 1}})
        s.con.execute("CHECKPOINT")
        os.kill(os.getpid(), signal.SIGKILL)
    """)], capture_output=True, text=True)
    assert r.returncode == -9, r.stderr
    with Store(p) as s:
        assert s.con.execute("SELECT status FROM runs").fetchall() == [("running",)]
        outer = s.start_run("retrieve")
        inner = s.start_run("bow")  # a run this process has open is not touched
        assert dict(s.con.execute("SELECT stage, status FROM runs").fetchall()) == {
            "extract": "interrupted", "retrieve": "running", "bow": "running"}
        s.finish_run(inner)
        s.finish_run(outer)
        assert dict(s.con.execute("SELECT stage, status FROM runs").fetchall()) == {
            "extract": "interrupted", "retrieve": "ok", "bow": "ok"}


def test_newer_component_schema_refused_by_readers(tmp_path):
    from geoloc.descriptors import DEFAULT_KINDS
    from geoloc.stages import read_scene_descriptors
    from sfm.readers import read_poses

    p = tmp_path / "a.duckdb"
    with Store(p) as s:
        s.con.execute("INSERT INTO schema_versions (component, version) VALUES ('geoloc', 99), ('sfm', 99)")
    with Store(p, read_only=True) as s:
        with pytest.raises(SchemaTooNewError, match="geoloc schema v99"):
            read_scene_descriptors(s, DEFAULT_KINDS)
        with pytest.raises(SchemaTooNewError, match="sfm schema v99"):
            read_poses(s)


def _blob_compressions(con, table: str) -> set[str]:
    return {r[0] for r in con.execute(
        f"SELECT DISTINCT compression FROM pragma_storage_info('{table}') WHERE segment_type = 'BLOB'").fetchall()}


def test_store_writes_blobs_without_zstd(tmp_path):
    # SIFT-like blobs: compressible, so DuckDB's default picks ZSTD for them -- which packs a
    # row group's blobs into one segment and makes reading one photo's features read all.
    rng = np.random.default_rng(0)
    blobs = [(rng.integers(0, 40, 64_000, dtype=np.uint8)).tobytes() for _ in range(64)]

    def fill(con):
        con.execute("CREATE TABLE t (i INTEGER, b BLOB)")
        con.executemany("INSERT INTO t VALUES (?, ?)", list(enumerate(blobs)))
        con.execute("CHECKPOINT")

    plain = duckdb.connect(str(tmp_path / "plain.duckdb"))
    fill(plain)
    assert "ZSTD" in _blob_compressions(plain, "t")  # the premise: the default compresses them so
    plain.close()
    store = Store(tmp_path / "pm.duckdb")
    fill(store.con)
    assert "ZSTD" not in _blob_compressions(store.con, "t")
    got = store.con.execute("SELECT b FROM t WHERE i = 17").fetchone()[0]
    assert bytes(got) == blobs[17]
    store.close()


def test_duckdb_memory_is_capped_and_the_cap_can_be_set(tmp_path, monkeypatch):
    from index.store import StoreError

    with Store(tmp_path / "a.duckdb") as st:
        limit = st.con.execute("SELECT current_setting('memory_limit')").fetchall()[0][0]
        assert limit.replace(" ", "") in ("488.2MiB", "512.0MiB")
    monkeypatch.setenv("PLACEMINE_DUCKDB_MEMORY", "3GB")
    with Store(tmp_path / "a.duckdb") as st:
        assert st.con.execute("SELECT current_setting('memory_limit')").fetchall()[0][0].startswith("2.7")
    monkeypatch.setenv("PLACEMINE_DUCKDB_MEMORY", "lots'; DROP TABLE x; --")
    with pytest.raises(StoreError, match="not a memory size"):
        Store(tmp_path / "a.duckdb")


def test_release_cache_hands_back_duckdbs_cached_blocks_and_keeps_the_cap(tmp_path):
    def held(st):
        return st.con.execute("SELECT sum(memory_usage_bytes) FROM duckdb_memory()").fetchall()[0][0]

    with Store(tmp_path / "a.duckdb") as st:
        st.con.execute("CREATE TABLE t AS SELECT i, md5(i::VARCHAR) || md5((i + 1)::VARCHAR) AS s "
                       "FROM range(3000000) r(i)")
        st.con.execute("CHECKPOINT")
        assert st.con.execute("SELECT max(s), sum(i) FROM t").fetchall()[0][1] > 0
        before = held(st)
        st.release_cache()
        after = held(st)
        assert before > 80e6 and after < 40e6, (before, after)
        limit = st.con.execute("SELECT current_setting('memory_limit')").fetchall()[0][0]
        assert limit.replace(" ", "") in ("488.2MiB", "512.0MiB")
        assert st.con.execute("SELECT count(*) FROM t").fetchall()[0][0] == 3000000  # nothing lost
        # inside a transaction it does nothing (an error there would abort the transaction)
        with st.transaction():
            st.con.execute("INSERT INTO t VALUES (-1, 'x')")
            st.release_cache()
        assert st.con.execute("SELECT count(*) FROM t").fetchall()[0][0] == 3000001


def test_only_a_command_that_runs_placemine_is_named_placemine():
    from index.store import _runs_placemine

    assert _runs_placemine(["/usr/bin/python3", "/home/u/.local/bin/placemine", "index", "photos"])
    assert _runs_placemine(["python", "-m", "placemine", "stats"])
    assert _runs_placemine(["python", "-m", "placemine.demo_query", "query"])
    # an interpreter inside a checkout named placemine, running something else
    assert not _runs_placemine(["/src/placemine/.venv/bin/python", "-c", "import duckdb"])
    assert not _runs_placemine(["duckdb", "/data/placemine.duckdb"])


def test_a_write_ahead_log_left_by_a_killed_process_is_checkpointed_at_open(tmp_path):
    db = tmp_path / "killed.duckdb"
    Store(db).close()
    # a process that commits and dies without closing leaves its write-ahead log
    code = textwrap.dedent(f"""
        import os
        from index.store import Store
        s = Store({str(db)!r})
        s.con.execute("CREATE TABLE t AS SELECT range AS i FROM range(1000)")
        os._exit(0)
    """)
    subprocess.run([sys.executable, "-c", code], check=True, cwd=str(Path(__file__).resolve().parents[2]))
    wal = Path(str(db) + ".wal")
    assert wal.exists() and wal.stat().st_size > 0
    with Store(db) as s:
        # replayed and checkpointed before the memory cap applies: the log is empty already
        assert not wal.exists() or wal.stat().st_size == 0
        assert s.con.execute("SELECT count(*) FROM t").fetchall()[0][0] == 1000
