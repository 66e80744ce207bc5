"""The placemine store: one DuckDB file holding every stage's results.

The store owns the connection, the versioned schema migrations, the ``runs`` table and the
array codecs. Each package that writes tables declares its migrations (a list of SQL scripts,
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
import hashlib
import json
import os
import re
import time
import uuid
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, field, is_dataclass
from pathlib import Path
from typing import Any

import duckdb
import numpy as np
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


# --- array codecs ------------------------------------------------------------------------------


def encode_array(a: np.ndarray, dtype: Any, tail_shape: Sequence[int] = ()) -> bytes:
    """Encode an array as a BLOB after checking its dtype and trailing shape.

    Parameters
    ----------
    a : ndarray
        Array of shape ``(N, *tail_shape)``.
    dtype : numpy dtype
        The dtype the column holds; ``a`` must already have it (no silent casts).
    tail_shape : sequence of int
        Shape of one row; ``()`` for a flat vector.

    Returns
    -------
    bytes
        C-order little-endian bytes.
    """
    dt = np.dtype(dtype)
    if a.dtype != dt:
        raise ValueError(f"array has dtype {a.dtype}, column holds {dt}")
    if tuple(a.shape[1:]) != tuple(tail_shape) or a.ndim != 1 + len(tail_shape):
        raise ValueError(f"array has shape {a.shape}, column holds (N, {', '.join(map(str, tail_shape))})")
    return np.ascontiguousarray(a, dtype=dt.newbyteorder("<")).tobytes()


def decode_array(blob: bytes | bytearray | memoryview | None, dtype: Any,
                 tail_shape: Sequence[int] = ()) -> np.ndarray:
    """Decode a BLOB written by :func:`encode_array`.

    Returns
    -------
    ndarray
        Shape ``(N, *tail_shape)``, the given dtype (a fresh, writable copy).
    """
    dt = np.dtype(dtype)
    if blob is None:
        return np.zeros((0, *tail_shape), dtype=dt)
    buf = bytes(blob)
    row = int(np.prod(tail_shape, dtype=np.int64)) if tail_shape else 1
    if row == 0 or len(buf) % (dt.itemsize * row):
        raise ValueError(f"BLOB of {len(buf)} bytes is not a whole number of {dt}{tuple(tail_shape)} rows")
    a = np.frombuffer(buf, dtype=dt.newbyteorder("<")).astype(dt, copy=True)
    return a.reshape((-1, *tail_shape))


# --- SQL parameters ----------------------------------------------------------------------------


def where_id(sql: str, column: str, value: int | None) -> tuple[str, list]:
    """``sql`` narrowed to ``column = value`` when a value is given, and its parameters.

    Ids are parameters, never joined into the SQL string.

    Returns
    -------
    (str, list)
        The SQL (``sql`` itself when ``value`` is None) and the parameters to execute it with.
    """
    if value is None:
        return sql, []
    return sql + f" WHERE {column} = ?", [int(value)]


def where_in(sql: str, column: str, values) -> tuple[str, list]:
    """``sql`` narrowed to rows whose ``column`` is one of ``values`` (an iterable of ints)
    when given, and its parameters (one list parameter, never an ``IN (...)`` string)."""
    if values is None:
        return sql, []
    return sql + f" WHERE {column} IN (SELECT unnest(?::INTEGER[]))", [[int(v) for v in values]]


# --- runs --------------------------------------------------------------------------------------


def config_dict(cfg: Any) -> dict:
    """A JSON-ready dict of a config dataclass (or dict)."""
    if cfg is None:
        return {}
    if is_dataclass(cfg):
        return asdict(cfg)
    return dict(cfg)


def config_hash(cfg: Any) -> str:
    """A short stable hash of a config: same settings, same hash."""
    blob = json.dumps(config_dict(cfg), sort_keys=True, default=str).encode()
    return hashlib.blake2b(blob, digest_size=8).hexdigest()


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


def _runs_placemine(argv: list[str]) -> bool:
    """Whether a command line runs placemine: its ``placemine`` script or ``-m placemine``.

    Not any mention of the word: an interpreter in ``.../placemine/.venv/bin/python`` (a
    checkout named placemine) running something else is another program.
    """
    for i, a in enumerate(argv):
        if os.path.basename(a) == "placemine":
            return True
        if a == "-m" and i + 1 < len(argv) and argv[i + 1].split(".")[0] == "placemine":
            return True
    return False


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

    def __init__(self, path: str | os.PathLike = DEFAULT_DB, read_only: bool = False):
        self.path = Path(path)
        self.read_only = read_only
        self._key = str(self.path.resolve())
        if read_only and not self.path.exists():
            raise StoreError(f"no placemine database at {self.path}")
        if self.path.exists() and self.path.is_dir():
            raise StoreError(f"{self.path} is a folder, not a database file")
        if self.path.exists() and self.path.stat().st_size > 0:
            with open(self.path, "rb") as fh:
                head = fh.read(16)
            # DuckDB files carry the magic 'DUCK' at offset 8.
            if head[8:12] != b"DUCK":
                raise NotPlacemineError(f"{self.path} is not a placemine database (not a DuckDB file)")
        try:
            self.con = duckdb.connect(str(self.path), read_only=read_only)
        except duckdb.IOException as e:
            msg = str(e)
            if "lock" in msg.lower():
                raise StoreInUseError(
                    f"database {self.path} is in use by {_lock_holder(msg)}; "
                    "wait for it to finish or use another --db") from None
            raise StoreError(f"cannot open {self.path}: {msg.splitlines()[0]}") from None
        except duckdb.Error as e:
            raise StoreError(f"cannot open {self.path}: {str(e).splitlines()[0]}") from None
        # placemine draws its own progress bars; DuckDB's would interleave with them (in Jupyter
        # without ipywidgets DuckDB refuses to change the setting, and has no bar to show)
        try:
            self.con.execute("SET enable_progress_bar = false")
        except duckdb.Error:
            pass
        wal = Path(str(self.path) + ".wal")
        if not read_only and wal.exists() and wal.stat().st_size > 0:
            # A write-ahead log left by a killed process is replayed into memory at connect and
            # checkpointed at the next commit. Do it now, before the memory cap below: a database
            # of an earlier release (a photo's arrays in one features row of ~1 MB) could need
            # more than the cap to checkpoint them, and a failed checkpoint invalidates it.
            try:
                self.con.execute("CHECKPOINT")
            except duckdb.Error as e:
                self.con.close()
                raise StoreError(f"cannot recover {self.path}: {str(e).splitlines()[0]}") from None
        if not read_only:
            # ZSTD packs a whole row group's BLOBs (every photo's features, up to 122,880 rows)
            # into one segment, so reading one photo's descriptors decompressed all of them:
            # 200 ms per photo on a 1,000-photo collection against 0.2 ms uncompressed, for
            # ~30 % more file. The other methods (bit-packing, dictionaries, FSST) stay.
            self.con.execute(f"SET disabled_compression_methods = '{DISABLED_COMPRESSION}'")
        limit = os.environ.get("PLACEMINE_DUCKDB_MEMORY", DUCKDB_MEMORY_LIMIT).strip()
        if not re.fullmatch(r"\d+(\.\d+)?\s*([KMGT]i?B|[KMGT]B?|B)?", limit, re.IGNORECASE):
            self.con.close()
            raise StoreError(f"PLACEMINE_DUCKDB_MEMORY={limit!r} is not a memory size (e.g. 512MB, 4GB)")
        self.con.execute(f"SET memory_limit = '{limit}'")
        self.memory_limit = limit
        self._bootstrap()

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
        if getattr(self, "con", None) is None or limit is None or getattr(self, "_tx_open", False):
            return  # an error inside a transaction would abort it: only between transactions
        try:
            self.con.execute("SET memory_limit = '32MB'")
        except duckdb.Error:
            pass  # pinned blocks (an open transaction's data) above it: keep what cannot go
        finally:
            self.con.execute(f"SET memory_limit = '{limit}'")

    def close(self) -> None:
        if getattr(self, "con", None) is not None:
            self.con.close()
            self.con = None

    def reopen(self) -> None:
        """Connect again after :meth:`close`, to the same file in the same mode (a no-op while
        connected). DuckDB admits one writing process at a time, so a store hands the file to
        another process by closing and takes it back by reopening."""
        if getattr(self, "con", None) is None:
            self.__init__(self.path, self.read_only)

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- schema

    def _tables(self) -> set[str]:
        rows = self.con.execute(
            "SELECT table_name FROM information_schema.tables WHERE table_schema = 'main'").fetchall()
        return {r[0] for r in rows}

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
