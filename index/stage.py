"""The one chunked stage runner: todo -> executor -> buffered results -> a transaction per chunk.

Every long stage (ingest, extract, match, reconstruct, describe) is the same loop: a list of
work items (photos, groups of pairs, components) goes to the :class:`~index.executor.Executor`
(local processes or Dask), results and :class:`~index.executor.TaskError` failures come back
in any order and are buffered, and every ``chunk`` units the buffer is written in one
transaction, so a crash loses at most one chunk and a rerun resumes after the last one
committed. A stage describes its work as one :class:`Chunks` (its todo, its pure per-item
task, its writer, the chunk size) and the run's :class:`Execution` says where the tasks go::

    with store.run("extract", cfg) as run:
        work = Chunks(todo, _extract_task, write, chunk=cfg.chunk_images, total=len(todo), unit="img")
        run_chunked(store, run, work, Execution(workers, dask_address, progress))

The writer gets the buffered ``(item, result)`` pairs and ``(item, TaskError)`` failures and
returns counts that are added to ``run.counts`` (the ``runs`` table row). Progress is one
API for every stage: ``progress`` is a bool (a tqdm bar on stderr) or a callable given the
units finished since its last call; it moves per task result, not per chunk.

A stage of ``placemine index`` is described once in :mod:`placemine.registry`; a stage
whose whole run is one :class:`Chunks` needs nothing else (the registry's ``chunks`` entry).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from index.executor import Executor, TaskError, trim_heap
from index.store import Run, Store

Progress = bool | Callable[[int], None] | None
Writer = Callable[[list[tuple[Any, Any]], list[tuple[Any, TaskError]]], dict | None]


@dataclass
class Resolved:
    """A work item the coordinator already answered (e.g. a pair with no features): it skips
    the executor and goes straight to the buffer with ``result`` (a :class:`TaskError` or a
    value)."""

    item: Any
    result: Any


class ProgressBar:
    """``progress`` as one object: ``update(n)`` on a tqdm bar, a callback, or nothing.

    Parameters
    ----------
    progress : bool or callable or None
        True: a tqdm bar on stderr (left on screen when done); a callable: called with the
        units finished since the last call; False / None: silent.
    total : int, optional
        Units expected (the bar's length).
    desc, unit : str
        The bar's label and unit.
    """

    def __init__(self, progress: Progress, total: int | None = None, desc: str = "", unit: str = "it"):
        self._bar = None
        self._fn = None
        if callable(progress):
            self._fn = progress
        elif progress and (total is None or total > 0):
            from tqdm import tqdm

            self._bar = tqdm(total=total, desc=desc, unit=unit, leave=False)

    def update(self, n: int = 1) -> None:
        if n <= 0:
            return
        if self._bar is not None:
            self._bar.update(n)
        elif self._fn is not None:
            self._fn(n)

    def set_postfix(self, text: str) -> None:
        if self._bar is not None:
            self._bar.set_postfix_str(text, refresh=False)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass(frozen=True, eq=False)
class Chunks:
    """The work of one stage run as the runner sees it: what to do, how, and how to store it.

    Parameters
    ----------
    items : iterable
        The todo: work items, consumed lazily (the executor keeps a bounded window in flight,
        so a generator that reads its inputs from the store per chunk keeps memory bounded).
        A :class:`Resolved` item is not executed.
    task : callable
        The per-item function: a picklable top-level ``item -> result``; an exception becomes
        that item's :class:`TaskError`.
    write : callable
        ``write(ok, failed) -> counts``: ``ok`` is a list of ``(item, result)``, ``failed`` of
        ``(item, TaskError)``. Runs inside the chunk's transaction; its counts are summed.
    chunk : int
        Units per committed chunk (a unit is an item, or ``weight(item)``).
    total : int, optional
        Units expected (the progress bar's length).
    desc, unit : str
        The progress bar's label (default: the run's stage) and unit.
    weight : callable, optional
        Units an item stands for (e.g. the pairs of a group); default 1.
    ordered : bool
        Buffer results in the order of ``items``, whichever finishes first (results that
        finish early wait in memory). For writers that assign ids as they write (images,
        reconstructions): the same input then gives the same ids on any executor.
    strip : callable, optional
        ``strip(item) -> item``: what of a finished item the writer (and ``weight``) gets.
        Items that carry their inputs (a group of pairs and its images' features) let them go
        as soon as they finish instead of when their chunk is written.
    """

    items: Iterable[Any]
    task: Callable[[Any], Any]
    write: Writer
    chunk: int
    total: int | None = None
    desc: str = ""
    unit: str = "it"
    weight: Callable[[Any], int] | None = None
    ordered: bool = False
    strip: Callable[[Any], Any] | None = None


@dataclass(frozen=True)
class Execution:
    """Where a run's tasks go and what it shows: the executor's settings and the progress.

    Parameters
    ----------
    workers, dask_address, max_pending
        See :class:`~index.executor.Executor`.
    progress : bool or callable or None
        See :class:`ProgressBar`.
    max_chunks : int, optional
        Stop after committing this many chunks (tests of resuming).
    executor : Executor, optional
        Use this one instead of making one from the settings above.
    """

    workers: int | None = None
    dask_address: str | None = None
    progress: Progress = False
    max_pending: int | None = None
    max_chunks: int | None = None
    executor: Any = field(default=None, repr=False)

    def make_executor(self) -> Any:
        return self.executor or Executor(workers=self.workers, dask_address=self.dask_address,
                                         max_pending=self.max_pending)


def _sequenced(task: Callable[[Any], Any], seq_item: tuple[int, Any]) -> Any:
    # the executor sees (sequence number, item); the task sees the item
    return task(seq_item[1])


def _add_counts(counts: dict, got: dict | None) -> None:
    for k, v in (got or {}).items():
        counts[k] = counts.get(k, 0) + v if isinstance(v, int | float) and not isinstance(v, bool) else v


class _StopChunks(Exception):
    """``max_chunks`` chunks are committed: the loop ends (not an error)."""


class _ChunkBuffer:
    """The runner's state: results waiting for their turn, the chunk being filled, counts."""

    def __init__(self, store: Store, work: Chunks, counts: dict, max_chunks: int | None, bar: ProgressBar):
        self.store, self.work, self.counts, self.bar = store, work, counts, bar
        self.max_chunks = max_chunks
        self.weight = work.weight or (lambda _item: 1)
        self.ok: list[tuple[Any, Any]] = []
        self.failed: list[tuple[Any, TaskError]] = []
        self.buffered = 0
        self.n_chunks = 0
        self.ready: dict[int, tuple[Any, Any]] = {}  # sequence number -> (item, result) not yet buffered
        self.next_seq = 0
        self.writer_failed = False

    def to_execute(self):
        """``(sequence number, item)`` of the items to execute; resolved ones wait in ``ready``."""
        for seq, it in enumerate(self.work.items):
            if isinstance(it, Resolved):
                self.ready[seq] = (it.item, it.result)
            else:
                yield seq, it

    def flush(self) -> None:
        """Write the chunk in one transaction (a writer's failure rolls it back and is final)."""
        if not self.ok and not self.failed:
            return
        try:
            with self.store.transaction():
                got = self.work.write(self.ok, self.failed)
        except BaseException:
            self.writer_failed = True
            raise
        _add_counts(self.counts, got)
        self.ok.clear()
        self.failed.clear()
        self.buffered = 0
        self.n_chunks += 1
        trim_heap()  # the chunk's results and inputs are gone: their pages too (see trim_heap)

    def take(self, item: Any, res: Any) -> None:
        """Buffer one result; a full chunk is written (raises :class:`_StopChunks` after
        ``max_chunks``)."""
        if self.work.strip is not None:
            item = self.work.strip(item)
        (self.failed if isinstance(res, TaskError) else self.ok).append((item, res))
        w = self.weight(item)
        self.buffered += w
        self.bar.update(w)
        if self.buffered >= self.work.chunk:
            self.flush()
            if self.max_chunks is not None and self.n_chunks >= self.max_chunks:
                raise _StopChunks
        # a reader (`query`, `stats`) waiting for the file gets it now, between two results:
        # it sees every chunk committed so far (see index.dblock)
        self.store.let_readers_in()

    def _next_ready(self) -> tuple[Any, Any] | None:
        if not self.work.ordered:
            return self.ready.pop(next(iter(self.ready)))
        if self.next_seq not in self.ready:
            return None
        self.next_seq += 1
        return self.ready.pop(self.next_seq - 1)

    def release(self) -> None:
        """Buffer what may be buffered now: everything, or (``ordered``) the next in line."""
        while self.ready:
            got = self._next_ready()
            if got is None:
                return
            self.take(*got)

    def salvage(self) -> None:
        """After an interruption: write what is buffered, unless the writer is what failed (a
        chunk it refused is not offered to it twice)."""
        if self.writer_failed:
            return
        try:
            self.flush()
        except Exception:  # noqa: BLE001 - the original error is the one to report
            pass


def _drive(buf: _ChunkBuffer, ex: Any, task: Callable[[Any], Any]) -> None:
    """The loop: results in, chunks out, the last partial chunk at the end."""
    # while the workers compute, a reader waiting for the file gets it (see index.dblock)
    lend = isinstance(ex, Executor) and ex.on_idle is None and ex.idle_context is None
    if lend:
        ex.on_idle = buf.store.let_readers_in
        # tasks run here (workers=1), the workers' start: the same, meanwhile
        ex.idle_context = buf.store.released
    try:
        for (seq, item), res in ex.map(functools.partial(_sequenced, task), buf.to_execute()):
            buf.ready[seq] = (item, res)
            buf.release()
        buf.release()
        buf.flush()
    except _StopChunks:
        return
    finally:
        if lend:
            ex.on_idle = ex.idle_context = None


def run_chunked(store: Store, run: Run | None, work: Chunks, execution: Execution = Execution()) -> dict:
    """Map ``work.task`` over ``work.items`` and write the results chunk by chunk.

    Parameters
    ----------
    store : Store
        Written only here, by ``work.write``, inside one transaction per chunk.
    run : Run, optional
        The stage's open run; the writer's counts go into ``run.counts`` (else a new dict).
    work : Chunks
        The stage's todo, task, writer and chunking.
    execution : Execution
        Where the tasks run, the progress, ``max_chunks``.

    Returns
    -------
    dict
        The counts (``run.counts`` when given).

    Notes
    -----
    When the loop is interrupted (Ctrl-C, a dead coordinator-side read), the results
    already computed are still written before the exception propagates, so nothing finished
    is lost and a rerun resumes after it. When the writer itself fails (or is interrupted
    while writing), its chunk is rolled back and the exception propagates at once: the
    chunk is not written a second time behind the failure, so the tables hold exactly the
    chunks committed before it.
    """
    counts = run.counts if run is not None else {}
    desc = work.desc or (run.stage if run is not None else "")
    with ProgressBar(execution.progress, work.total, desc, work.unit) as bar:
        buf = _ChunkBuffer(store, work, counts, execution.max_chunks, bar)
        try:
            _drive(buf, execution.make_executor(), work.task)
        except BaseException:
            buf.salvage()
            raise
    return counts
