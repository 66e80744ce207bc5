"""The placemine store: one DuckDB file holding every stage's results.

The store owns the connection, the versioned schema migrations and the ``runs`` table (the
array codecs are in :mod:`index.codecs`). Each package that writes tables declares its migrations (a list of SQL scripts,
one per schema version) and calls :func:`Store.ensure_schema` before it writes; the versions
applied are recorded in ``schema_versions`` so a database written by a newer placemine is
refused with one clear line instead of being silently misread.

The raw DuckDB connection (``Store.con``, and ``query_df`` over it) is for the packages that
own tables: their schema, writers and ``read_*`` functions, and the readers of packages that
depend on the owner (sfm, geoloc and summarize join index's tables). ``placemine`` (the CLI,
the explorer, the pages) never touches it: it calls the owners' readers
(``tests/test_ownership.py`` fails otherwise).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import sys
import threading
import time
import uuid
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import duckdb
import numpy as np

# the codecs and SQL helpers live in index.codecs; the store's callers import them from here too
from index.codecs import config_dict, config_hash, decode_array, encode_array, where_id, where_in  # noqa: F401
from index.dblock import LockHeld, ReaderTicket, WriterLock, holder
from index.dblock import runs_placemine as _runs_placemine

if TYPE_CHECKING:  # pyarrow is imported by the writers that use it (a query needs none: 35-50 ms)
    import pyarrow as pa

DEFAULT_DB = "placemine.duckdb"
APP_NAME = "placemine"
# Bump when the store's own bookkeeping tables change shape.
STORE_FORMAT = 1


class StoreError(Exception):
    """A problem with the database that the user must fix (one clear line)."""


class StoreInUseError(StoreError):
    """Another process holds the database open for writing."""


class SchemaTooNewError(StoreError):
    """The database was written by a newer placemine."""


class NotPlacemineError(StoreError):
    """The file is a DuckDB database (or something else) that placemine did not create."""


# --- schema migrations -------------------------------------------------------------------------

def _split_sql(script: str) -> list[str]:
    # DuckDB executes one statement per call reliably; split on ';' at line ends.
    parts = [p.strip() for p in re.split(r";\s*(?:\n|$)", script)]
    return [p for p in parts if p and not all(ln.strip().startswith("--") for ln in p.splitlines())]


@dataclass
class Run:
    """A stage run being recorded; :meth:`Store.finish_run` closes it."""

    run_id: int
    stage: str
    started: float
    counts: dict = field(default_factory=dict)


def ended_status(exc: BaseException) -> str:
    """The ``runs`` status of a run that ``exc`` ended: ``interrupted`` for Ctrl-C, SIGTERM
    and SIGHUP (a ``KeyboardInterrupt``: :class:`index.processes.Interrupted`), else ``failed``."""
    return "interrupted" if isinstance(exc, KeyboardInterrupt) else "failed"


# --- the store ---------------------------------------------------------------------------------


def _lock_holder(msg: str) -> str:
    """Who holds the DuckDB lock, from its message (``... held in PROGRAM (PID N)``).

    A placemine process is named as one only when its command line says so; the holder may
    be any program with the file open (the duckdb shell, a notebook).
    """
    m = re.search(r"held in (.+?) \(PID (\d+)\)", msg)
    if not m:
        pid = re.search(r"PID (\d+)", msg)
        return "another process" + (f" (PID {pid.group(1)})" if pid else "")
    prog, pid = os.path.basename(m.group(1)), m.group(2)
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            argv = [a.decode("utf-8", "replace") for a in fh.read().split(b"\0") if a]
    except OSError:
        argv = []
    if _runs_placemine(argv):
        return f"another placemine process (PID {pid})"
    return f"another program ({prog}, PID {pid})"


# DuckDB compression methods placemine's writes never use (see Store.__init__).
DISABLED_COMPRESSION = "zstd"

# DuckDB's own memory (its buffer pool and query buffers). Its default, 80 % of RAM, lets the
# cache of table blocks grow with the collection: every stage that reads the features keeps
# their blocks (169 MB at 500 synthetic photos, ~1.7 GB at 5,000) in the coordinator. Capped,
# DuckDB evicts cached blocks and spills large sorts and joins to ``<db>.tmp``; placemine's
# largest results (a chunk of features, all postings of the inverted file) stay far below.
# 512 MB rather than 1 GB: drawing the vocabulary's 1M-descriptor sample from a 2,000-photo
# collection (4.75M features) left DuckDB holding 0.686 GB at a 1 GB cap and 0.447 GB at 512 MB,
# peak RSS 1.603-1.665 against 1.370-1.394 GB, in 3.55-3.59 against 3.60-4.41 s (two runs each,
# load 0.7); the evicted blocks are read again from the OS' page cache. 6M-row inserts into a
# two-column primary key pass at 256 MB (but rewriting the tracks of 5,000 photos, 5.9M rows,
# under that key overflowed 512 MB: the key is gone, sfm schema v4).
# Override with PLACEMINE_DUCKDB_MEMORY (a DuckDB size such as '4GB').
DUCKDB_MEMORY_LIMIT = "512MB"

# A reader that finds the file open by a placemine writer waits this long for it to pause
# (it does between two results of a stage, and between stages); a writer waits this long for
# the readers it let in to close the file.
READ_WAIT_S = float(os.environ.get("PLACEMINE_READ_WAIT_S", "60"))
WRITE_WAIT_S = float(os.environ.get("PLACEMINE_WRITE_WAIT_S", "300"))
# How often a writer inside :meth:`Store.released` looks for a waiting reader (one ``flock``).
RELEASE_POLL_S = 0.05

# Runs this process started and has not finished, per database file: the others that are
# still 'running' when a run starts were left by a killed process.
_OPEN_RUNS: dict[str, set[int]] = {}


class Store:
    """An open placemine database.

    Parameters
    ----------
    path : str or Path
        The DuckDB file; created when missing (unless ``read_only``).
    read_only : bool
        Open without write access (several readers may share the file).
    """

    def __init__(self, path: str | os.PathLike = DEFAULT_DB, read_only: bool = False,
                 inherit_lock: bool = False):
        self.path = Path(path)
        self.read_only = read_only
        self._key = str(self.path.resolve())
        self._con = None
        self._lock: WriterLock | None = None
        self._ticket: ReaderTicket | None = None
        self._lent = False  # connection closed to let readers in: reconnect on next use
        if read_only and not self.path.exists():
            raise StoreError(f"no placemine database at {self.path}")
        if self.path.exists() and self.path.is_dir():
            raise StoreError(f"{self.path} is a folder, not a database file")
        if not read_only and str(path) != ":memory:":
            self._take_writer_lock(inherit_lock)
        try:
            if self.path.exists() and self.path.stat().st_size > 0:
                with open(self.path, "rb") as fh:
                    head = fh.read(16)
                # DuckDB files carry the magic 'DUCK' at offset 8.
                if head[8:12] != b"DUCK":
                    raise NotPlacemineError(f"{self.path} is not a placemine database (not a DuckDB file)")
            self._connect(first=True)
            self._bootstrap()
        except BaseException:
            self.close()
            raise

    def _take_writer_lock(self, inherit: bool) -> None:
        try:
            self._lock = WriterLock.inherited(self.path) if inherit else WriterLock.acquire(self.path)
        except LockHeld as e:
            raise StoreInUseError(f"database {self.path} is in use by {e}; "
                                  "wait for it to finish or use another --db") from None
        except OSError:
            self._lock = None  # a folder we may not write lock files in: DuckDB's own lock still holds

    def _gave_up(self, msg: str, wait: float) -> StoreInUseError:
        """The error of a connection that waited ``wait`` s for the lock (``msg``: DuckDB's)."""
        if self.read_only:
            h = holder(self.path)
            return StoreInUseError(
                f"database {self.path} is being written by "
                f"{h.describe() if h else _lock_holder(msg)}, which did not pause for "
                f"readers in {wait:.0f} s; try again")
        return StoreInUseError(f"database {self.path} is in use by {_lock_holder(msg)}; "
                               "wait for it to finish or use another --db")

    def _say_waiting(self, msg: str) -> None:
        """One line on stderr: what this connection waits for."""
        if self.read_only:
            h = holder(self.path)
            what = f"{h.describe() if h else 'the writer'} to let readers in"
        else:
            what = f"{_lock_holder(msg)} to close the database"
        print(f"placemine: waiting for {what}", file=sys.stderr, flush=True)

    def _connect(self, first: bool = False) -> None:
        """Connect to the file (``first``: at open, else again after :meth:`let_readers_in`).

        A writer holding the writer lock first lets waiting readers in, then waits while a
        reader has the file open (:data:`WRITE_WAIT_S`). A reader that finds the file open by
        a placemine writer announces itself and waits for the writer to pause
        (:data:`READ_WAIT_S`).
        """
        self._tables_read_only = None  # a writer may have added tables while it was closed
        if self._lock is not None and not self._lock.wait_for_readers(WRITE_WAIT_S):
            raise StoreInUseError(f"database {self.path} is still read by another process after "
                                  f"{WRITE_WAIT_S:.0f} s; close it and rerun to resume")
        deadline = None
        told = False
        while True:
            try:
                self._con = duckdb.connect(str(self.path), read_only=self.read_only)
                break
            except duckdb.IOException as e:
                msg = str(e)
                if "lock" not in msg.lower():
                    raise StoreError(f"cannot open {self.path}: {msg.splitlines()[0]}") from None
                wait = self._lock_wait(msg, first)
                if wait is None:
                    raise StoreInUseError(
                        f"database {self.path} is in use by {_lock_holder(msg)}; "
                        "wait for it to finish or use another --db") from None
                if deadline is None:
                    deadline = time.monotonic() + wait
                if time.monotonic() > deadline:
                    self._drop_ticket()
                    raise self._gave_up(msg, wait) from None
                if not told and time.monotonic() > deadline - wait + 2.0:
                    told = True
                    self._say_waiting(msg)
                time.sleep(0.02)
            except duckdb.Error as e:
                raise StoreError(f"cannot open {self.path}: {str(e).splitlines()[0]}") from None
        self._lent = False
        self._configure(first)

    def _lock_wait(self, msg: str, first: bool) -> float | None:
        """How long to retry a connection DuckDB refused for its lock; None: refuse now."""
        if self.read_only:
            # a placemine command pauses for announced readers (between two results of its
            # stages); another program holding the writer lock (a script, a notebook) is refused
            h = holder(self.path)
            if h is None:
                return None
            if not h.command.startswith("placemine "):
                raise StoreInUseError(f"database {self.path} is in use by {h.describe()}; "
                                      "wait for it to finish") from None
            if self._ticket is None:
                self._ticket = ReaderTicket.take(self.path)
            return READ_WAIT_S
        if self._lock is None:
            return None
        # we hold the writer lock: the file is open for reading (a placemine reader, or a
        # program such as the duckdb shell). Wait for it, except for another program when the
        # command starts (refused at once, as before the lock); a stage process under way waits.
        if (first and self._lock.owned and not self._lock.readers_waiting()
                and not _lock_holder(msg).startswith("another placemine")):
            return None
        return WRITE_WAIT_S

    def _drop_ticket(self) -> None:
        if self._ticket is not None:
            self._ticket.release()
            self._ticket = None

    def _configure(self, first: bool) -> None:
        # placemine draws its own progress bars; DuckDB's would interleave with them (in Jupyter
        # without ipywidgets DuckDB refuses to change the setting, and has no bar to show)
        try:
            self._con.execute("SET enable_progress_bar = false")
        except duckdb.Error:
            pass
        wal = Path(str(self.path) + ".wal")
        if first and not self.read_only and wal.exists() and wal.stat().st_size > 0:
            # A write-ahead log left by a killed process is replayed into memory at connect and
            # checkpointed at the next commit. Do it now, before the memory cap below: a database
            # of an earlier release (a photo's arrays in one features row of ~1 MB) could need
            # more than the cap to checkpoint them, and a failed checkpoint invalidates it.
            try:
                self._con.execute("CHECKPOINT")
            except duckdb.Error as e:
                raise StoreError(f"cannot recover {self.path}: {str(e).splitlines()[0]}") from None
        if not self.read_only:
            # ZSTD packs a whole row group's BLOBs (every photo's features, up to 122,880 rows)
            # into one segment, so reading one photo's descriptors decompressed all of them:
            # 200 ms per photo on a 1,000-photo collection against 0.2 ms uncompressed, for
            # ~30 % more file. The other methods (bit-packing, dictionaries, FSST) stay.
            self._con.execute(f"SET disabled_compression_methods = '{DISABLED_COMPRESSION}'")
        limit = os.environ.get("PLACEMINE_DUCKDB_MEMORY", DUCKDB_MEMORY_LIMIT).strip()
        if not re.fullmatch(r"\d+(\.\d+)?\s*([KMGT]i?B|[KMGT]B?|B)?", limit, re.IGNORECASE):
            raise StoreError(f"PLACEMINE_DUCKDB_MEMORY={limit!r} is not a memory size (e.g. 512MB, 4GB)")
        self._con.execute(f"SET memory_limit = '{limit}'")
        self.memory_limit = limit

    @property
    def con(self) -> duckdb.DuckDBPyConnection | None:
        """The DuckDB connection (None once closed); connected again on use after the store
        let readers in (:meth:`let_readers_in`)."""
        if self._con is None and self._lent:
            self._connect()
        return self._con

    def let_readers_in(self) -> bool:
        """Between two writes: if a reader waits for the file, close it until the readers are
        done (the next use of :attr:`con` connects again). Only where no transaction is open
        and no result is being fetched or table registered (the chunked runner calls it after
        each result); a no-op without a waiting reader (one ``flock`` call).

        Returns
        -------
        bool
            Whether the file was closed for readers.
        """
        if (self._lock is None or self._con is None or getattr(self, "_tx_open", False)
                or not self._lock.readers_waiting()):
            return False
        self._con.close()
        self._con = None
        self._lent = True
        return True

    @contextlib.contextmanager
    def released(self) -> Iterator[None]:
        """``with store.released():`` around a long computation that does not use the store.

        A reader that asks for the file meanwhile (see :mod:`index.dblock`) gets it within
        :data:`RELEASE_POLL_S` instead of waiting for the computation to end: a watcher thread
        sees it waiting and closes the file (:meth:`let_readers_in`); the first use of
        :attr:`con` after the block connects again, once the readers are done. Vocabulary
        k-means, building tracks or summarizing a large place run for a minute or more with
        no result in between, and readers waited that long. A no-op for readers, in a
        transaction, and without the writer lock.
        """
        if self._lock is None or self.read_only or getattr(self, "_tx_open", False):
            yield
            return
        stop = threading.Event()

        def watch() -> None:
            while not stop.wait(RELEASE_POLL_S):
                self.let_readers_in()

        self.let_readers_in()  # one already waiting gets in now
        t = threading.Thread(target=watch, name="placemine-readers", daemon=True)
        t.start()
        try:
            yield
        finally:
            stop.set()
            t.join()

    # -- lifecycle

    def release_cache(self) -> None:
        """Hand back the memory DuckDB's buffer pool holds for blocks it only caches.

        DuckDB keeps the blocks a stage read (up to its memory cap) until it needs the room,
        and gives nothing back on its own: after a stage that read every photo's features
        the process stays ~0.4-0.5 GB larger through every later stage. Lowering the cap
        evicts them (unpinned blocks; they are read again from the file when needed); the
        cap is then restored. Measured on a 5,000-photo database after reading 3,000 photos'
        features: resident 0.756 -> 0.165 GB, DuckDB 0.386 -> 0.032 GB.
        """
        limit = getattr(self, "memory_limit", None)
        if self._con is None or limit is None or getattr(self, "_tx_open", False):
            return  # an error inside a transaction would abort it: only between transactions
        try:
            self.con.execute("SET memory_limit = '32MB'")
        except duckdb.Error:
            pass  # pinned blocks (an open transaction's data) above it: keep what cannot go
        finally:
            self.con.execute(f"SET memory_limit = '{limit}'")

    def close(self) -> None:
        """Close the file and give up the writer lock (a reader: its place in line)."""
        self.lend()
        self._lent = False
        self._drop_ticket()
        if getattr(self, "_lock", None) is not None:
            self._lock.release()
            self._lock = None

    def lend(self) -> None:
        """Close the file but keep the writer lock: a stage process of this command
        (``Store(path, inherit_lock=True)``) opens it meanwhile; :meth:`reopen` takes it back."""
        if getattr(self, "_con", None) is not None:
            self._con.close()
            self._con = None

    def reopen(self) -> None:
        """Connect again after :meth:`lend` or :meth:`close`, to the same file in the same mode
        (a no-op while connected)."""
        if self._con is not None:
            return
        if self._lock is None and not self.read_only:
            self.__init__(self.path, self.read_only)
        else:
            self._connect()

    def __enter__(self) -> Store:
        return self

    def __del__(self) -> None:
        # a store dropped without close() gives its writer lock back, as DuckDB closes a
        # dropped connection
        with contextlib.suppress(Exception):
            self.close()

    def __exit__(self, *exc) -> None:
        self.close()

    # -- schema

    def _tables(self) -> set[str]:
        # read-only, the tables cannot change while the file is open (no writer gets in): a
        # query asks for them a few times, 3-14 ms each
        cached = getattr(self, "_tables_read_only", None)
        if cached is not None and self.read_only:
            return cached
        rows = self.con.execute(
            "SELECT table_name FROM information_schema.tables WHERE table_schema = 'main'").fetchall()
        tables = {r[0] for r in rows}
        if self.read_only:
            self._tables_read_only = tables
        return tables

    def _bootstrap(self) -> None:
        tables = self._tables()
        if "placemine_meta" not in tables:
            if tables:
                raise NotPlacemineError(
                    f"{self.path} is not a placemine database (it holds other tables: "
                    f"{', '.join(sorted(tables)[:3])})")
            if self.read_only:
                raise NotPlacemineError(f"{self.path} is not a placemine database (it is empty)")
            with self.transaction():
                self.con.execute("CREATE TABLE placemine_meta (key VARCHAR PRIMARY KEY, value VARCHAR)")
                self.con.execute("INSERT INTO placemine_meta VALUES ('app', ?), ('store_format', ?)",
                                 [APP_NAME, str(STORE_FORMAT)])
                self.con.execute("""
                    CREATE TABLE schema_versions (
                        component  VARCHAR NOT NULL,
                        version    INTEGER NOT NULL,
                        applied_at TIMESTAMP NOT NULL DEFAULT current_timestamp,
                        PRIMARY KEY (component, version))""")
                self.con.execute("""
                    CREATE SEQUENCE run_id_seq START 1;
                    CREATE TABLE runs (
                        run_id       INTEGER PRIMARY KEY,
                        stage        VARCHAR NOT NULL,
                        config_json  VARCHAR NOT NULL,
                        config_hash  VARCHAR NOT NULL,
                        started_at   TIMESTAMP NOT NULL,
                        finished_at  TIMESTAMP,
                        seconds      DOUBLE,
                        status       VARCHAR NOT NULL,   -- running, ok, failed, interrupted
                        counts_json  VARCHAR
                    )""")
        meta = dict(self.con.execute("SELECT key, value FROM placemine_meta").fetchall())
        if meta.get("app") != APP_NAME:
            raise NotPlacemineError(f"{self.path} is not a placemine database")
        if int(meta.get("store_format", "0")) > STORE_FORMAT:
            raise SchemaTooNewError(
                f"{self.path} was written by a newer placemine (store format "
                f"{meta['store_format']} > {STORE_FORMAT}); upgrade placemine")
        from index.schema import INDEX_MIGRATIONS  # the index package's own tables

        have = self.schema_version("index")
        if self.read_only and 4 <= have < len(INDEX_MIGRATIONS):
            # A reader of a database made before the optional tables (v5: image_tags): they
            # are simply absent (readers check ``has_table``); opening it for writing upgrades.
            return
        self.ensure_schema("index", INDEX_MIGRATIONS)

    def schema_version(self, component: str) -> int:
        """The highest migration applied for ``component`` (0 when none)."""
        row = self.con.execute(
            "SELECT max(version) FROM schema_versions WHERE component = ?", [component]).fetchall()[0]
        return int(row[0] or 0)

    def check_schema(self, component: str, migrations: Sequence[str]) -> int:
        """Refuse a database whose ``component`` schema is newer than this code knows.

        Every reader of a package's tables calls this (through the package), so a database
        written by a newer placemine is refused by every command, not only by writers.

        Returns
        -------
        int
            The version the database holds (0: the tables do not exist yet).

        Raises
        ------
        SchemaTooNewError
        """
        have = self.schema_version(component)
        if have > len(migrations):
            raise SchemaTooNewError(
                f"{self.path} holds {component} schema v{have}, this placemine knows "
                f"v{len(migrations)}; upgrade placemine")
        return have

    def ensure_schema(self, component: str, migrations: Sequence[str]) -> None:
        """Apply the migrations of ``component`` that this database lacks.

        Parameters
        ----------
        component : str
            The owning package (``index``, ``sfm``, ``geoloc``, ``summarize``).
        migrations : sequence of str
            SQL scripts; ``migrations[i]`` brings the schema to version ``i + 1``.

        Raises
        ------
        SchemaTooNewError
            When the database already holds a newer version than the code knows.
        """
        have = self.check_schema(component, migrations)
        if have == len(migrations):
            return
        if self.read_only:
            raise StoreError(f"{self.path} needs a schema upgrade ({component} v{have} -> "
                             f"v{len(migrations)}); open it once for writing")
        with self.transaction():
            for v in range(have, len(migrations)):
                for stmt in _split_sql(migrations[v]):
                    self.con.execute(stmt)
                self.con.execute("INSERT INTO schema_versions (component, version) VALUES (?, ?)",
                                 [component, v + 1])

    # -- transactions and bulk writes

    class _Tx:
        def __init__(self, store: Store):
            self.store = store

        def __enter__(self):
            self.store.con.execute("BEGIN TRANSACTION")
            self.store._tx_open = True
            return self.store.con

        def __exit__(self, et, ev, tb):
            self.store._tx_open = False
            if et is None:
                self.store.con.execute("COMMIT")
            else:
                self.store.con.execute("ROLLBACK")
            return False

    def transaction(self) -> Store._Tx:
        """``with store.transaction():`` commits on success, rolls back on error."""
        return Store._Tx(self)

    def insert_arrow(self, table: str, data: pa.Table | dict, on_conflict: str | None = None) -> int:
        """Bulk-insert an Arrow table (or a dict of columns) into ``table``.

        Columns are matched by name; the insert goes through DuckDB's Arrow scan, not row by row.

        Parameters
        ----------
        table : str
            Target table.
        data : pyarrow.Table or dict of column -> array-like
        on_conflict : {None, 'ignore', 'replace'}
            ``INSERT OR IGNORE`` / ``INSERT OR REPLACE`` semantics on the primary key.

        Returns
        -------
        int
            Number of rows offered.
        """
        import pyarrow as pa

        if isinstance(data, dict):
            data = pa.table({k: (v if isinstance(v, pa.Array | pa.ChunkedArray) else pa.array(v))
                             for k, v in data.items()})
        if data.num_rows == 0:
            return 0
        name = f"_arrow_{uuid.uuid4().hex[:12]}"
        cols = ", ".join(f'"{c}"' for c in data.column_names)
        verb = {None: "INSERT", "ignore": "INSERT OR IGNORE", "replace": "INSERT OR REPLACE"}[on_conflict]
        self.con.register(name, data)
        try:
            self.con.execute(f'{verb} INTO {table} ({cols}) SELECT {cols} FROM "{name}"')
        finally:
            self.con.unregister(name)
        return data.num_rows

    def next_ids(self, sequence: str, n: int) -> np.ndarray:
        """``n`` fresh ids from a DuckDB sequence, as int64."""
        if n == 0:
            return np.zeros(0, dtype=np.int64)
        rows = self.con.execute(f"SELECT nextval('{sequence}') FROM range(?)", [n]).fetchnumpy()
        return np.asarray(next(iter(rows.values())), dtype=np.int64)

    def query_df(self, sql: str, params: Iterable | None = None) -> dict[str, np.ndarray]:
        """Run a query and return its columns as numpy arrays (fully fetched)."""
        return self.con.execute(sql, list(params) if params is not None else []).fetchnumpy()

    def query_matrix(self, sql: str, params: Iterable | None = None, dtype=np.float32) -> np.ndarray:
        """A query's single fixed-size ARRAY column (``FLOAT[128]``, ...) as one ``(rows, width)``
        array, without a Python object per row.

        Read through Arrow's child values (a column's ``flatten()`` loads ``pyarrow.compute``,
        0.35 s of a one-photo `placemine query`).
        """
        tbl = self.con.sql(sql, params=list(params) if params is not None else None).to_arrow_table()
        col = tbl.column(0).combine_chunks()
        width = col.type.list_size
        if col.null_count:
            raise StoreError(f"NULL arrays in {sql!r}")
        flat = col.values.slice(col.offset * width, len(col) * width)
        return np.asarray(flat.to_numpy(zero_copy_only=False), dtype).reshape(len(col), width)

    def count(self, table: str) -> int:
        return int(self.con.execute(f"SELECT count(*) FROM {table}").fetchall()[0][0])

    def has_table(self, table: str) -> bool:
        return table in self._tables()

    def tables(self) -> list[str]:
        """Every table of the database, sorted."""
        return sorted(self._tables())

    # -- runs

    def start_run(self, stage: str, cfg: Any = None) -> Run:
        """Record that ``stage`` started with config ``cfg``; returns the open run.

        Runs still ``running`` that this process did not start are marked ``interrupted``
        first: DuckDB admits one writing process, so they belong to a process that was killed
        (``kill -9``, a power cut) before it could record how it ended.
        """
        self.interrupt_stale_runs()
        run_id = int(self.next_ids("run_id_seq", 1)[0])
        self.con.execute(
            "INSERT INTO runs (run_id, stage, config_json, config_hash, started_at, status) "
            "VALUES (?, ?, ?, ?, current_timestamp, 'running')",
            [run_id, stage, json.dumps(config_dict(cfg), sort_keys=True, default=str),
             config_hash(cfg)])
        _OPEN_RUNS.setdefault(self._key, set()).add(run_id)
        return Run(run_id=run_id, stage=stage, started=time.perf_counter())

    def interrupt_stale_runs(self) -> None:
        """Mark ``interrupted`` the runs left ``running`` by a process that is gone.

        DuckDB admits one writing process, so a ``running`` run this process did not start
        belongs to one that was killed (``kill -9``, a power cut, a stage process killed
        after its grace) before it could record how it ended.
        """
        mine = _OPEN_RUNS.get(self._key, set())
        self.con.execute(
            "UPDATE runs SET status = 'interrupted' WHERE status = 'running' AND NOT "
            "list_contains(?::INTEGER[], run_id)", [sorted(mine)])

    @contextlib.contextmanager
    def run(self, stage: str, cfg: Any = None) -> Iterator[Run]:
        """Record a stage run around a ``with`` block.

        The block fills ``run.counts``; they are stored when it ends. The run is recorded as
        ``ok`` when the block finishes, ``interrupted`` when Ctrl-C, SIGTERM or SIGHUP cut it
        short (a ``KeyboardInterrupt``) and ``failed`` when it raises anything else, with the
        counts reached so far, so a cut-short job shows in ``runs`` and a rerun resumes.

        Examples
        --------
        >>> with store.run("extract", cfg) as run:   # doctest: +SKIP
        ...     run.counts["images"] = 10
        """
        run = self.start_run(stage, cfg)
        try:
            yield run
        except BaseException as e:
            self.finish_run(run, status=ended_status(e))
            raise
        self.finish_run(run)

    def finish_run(self, run: Run, status: str = "ok", **counts: Any) -> None:
        """Close a run with its counts (rows written, errors, seconds)."""
        run.counts.update(counts)
        self.con.execute(
            "UPDATE runs SET finished_at = current_timestamp, seconds = ?, status = ?, counts_json = ? "
            "WHERE run_id = ?",
            [time.perf_counter() - run.started, status, json.dumps(run.counts, default=str), run.run_id])
        _OPEN_RUNS.get(self._key, set()).discard(run.run_id)
