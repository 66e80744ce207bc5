"""The one chunked stage runner: todo -> executor -> buffered results -> a transaction per chunk.

Every long stage (ingest, extract, match, reconstruct, describe) is the same loop: a list of
work items (photos, groups of pairs, components) goes to the :class:`~index.executor.Executor`
(local processes or Dask), results and :class:`~index.executor.TaskError` failures come back
in any order and are buffered, and every ``chunk`` units the buffer is written in one
transaction, so a crash loses at most one chunk and a rerun resumes after the last one
committed. A stage supplies only its items, its pure task and its writer::

    with store.run("extract", cfg) as run:
        run_chunked(store, run, items, _extract_task, write, chunk=cfg.chunk_images,
                    workers=workers, dask_address=dask_address, progress=progress,
                    desc="extract", unit="img")

The writer gets the buffered ``(item, result)`` pairs and ``(item, TaskError)`` failures and
returns counts that are added to ``run.counts`` (the ``runs`` table row). Progress is one
API for every stage: ``progress`` is a bool (a tqdm bar on stderr) or a callable given the
units finished since its last call; it moves per task result, not per chunk.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable
from dataclasses import dataclass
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


def _sequenced(task: Callable[[Any], Any], seq_item: tuple[int, Any]) -> Any:
    # the executor sees (sequence number, item); the task sees the item
    return task(seq_item[1])


def _add_counts(counts: dict, got: dict | None) -> None:
    for k, v in (got or {}).items():
        counts[k] = counts.get(k, 0) + v if isinstance(v, int | float) and not isinstance(v, bool) else v


def run_chunked(store: Store, run: Run | None, items: Iterable[Any], task: Callable[[Any], Any],
                write: Writer, *, chunk: int, workers: int | None = None, dask_address: str | None = None,
                progress: Progress = False, total: int | None = None, desc: str = "", unit: str = "it",
                weight: Callable[[Any], int] | None = None, max_pending: int | None = None,
                max_chunks: int | None = None, executor: Executor | None = None,
                counts: dict | None = None, ordered: bool = False,
                strip: Callable[[Any], Any] | None = None) -> dict:
    """Map ``task`` over ``items`` and write the results chunk by chunk.

    Parameters
    ----------
    store : Store
        Written only here, by ``write``, inside one transaction per chunk.
    run : Run, optional
        The stage's open run; the writer's counts go into ``run.counts`` (else ``counts``).
    items : iterable
        Work items (consumed lazily: the executor keeps a bounded window in flight, so a
        generator that reads its inputs from the store per chunk keeps memory bounded).
        A :class:`Resolved` item is not executed.
    task : callable
        A picklable top-level function ``item -> result``; an exception becomes that item's
        :class:`TaskError`.
    write : callable
        ``write(ok, failed) -> counts``: ``ok`` is a list of ``(item, result)``, ``failed`` of
        ``(item, TaskError)``. Runs inside the chunk's transaction; its counts are summed.
    chunk : int
        Units per committed chunk (a unit is an item, or ``weight(item)``).
    workers, dask_address, max_pending, executor
        Where tasks run (see :class:`~index.executor.Executor`).
    progress, total, desc, unit
        See :class:`ProgressBar`; ``total`` in units.
    weight : callable, optional
        Units an item stands for (e.g. the pairs of a group); default 1.
    max_chunks : int, optional
        Stop after committing this many chunks (tests of resuming).
    counts : dict, optional
        Where counts go when there is no ``run``.
    ordered : bool
        Buffer results in the order of ``items``, whichever finishes first (results that
        finish early wait in memory). For writers that assign ids as they write (images,
        reconstructions): the same input then gives the same ids on any executor.
    strip : callable, optional
        ``strip(item) -> item``: what of a finished item the writer (and ``weight``) gets.
        Items that carry their inputs (a group of pairs and its images' features) let them go
        as soon as they finish instead of when their chunk is written.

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
    counts = run.counts if run is not None else (counts if counts is not None else {})
    weight = weight or (lambda _item: 1)
    ex = executor or Executor(workers=workers, dask_address=dask_address, max_pending=max_pending)
    ok: list[tuple[Any, Any]] = []
    failed: list[tuple[Any, TaskError]] = []
    buffered = 0
    n_chunks = 0
    ready: dict[int, tuple[Any, Any]] = {}  # sequence number -> (item, result) not yet buffered
    next_seq = 0

    writer_failed = False

    def flush() -> None:
        nonlocal buffered, n_chunks, writer_failed
        if not ok and not failed:
            return
        try:
            with store.transaction():
                got = write(ok, failed)
        except BaseException:
            writer_failed = True
            raise
        _add_counts(counts, got)
        ok.clear()
        failed.clear()
        buffered = 0
        n_chunks += 1
        trim_heap()  # the chunk's results and inputs are gone: their pages too (see trim_heap)

    def to_execute():
        for seq, it in enumerate(items):
            if isinstance(it, Resolved):
                ready[seq] = (it.item, it.result)
            else:
                yield seq, it

    def take(item: Any, res: Any) -> bool:
        """Buffer one result; True when ``max_chunks`` chunks are committed."""
        nonlocal buffered
        if strip is not None:
            item = strip(item)
        (failed if isinstance(res, TaskError) else ok).append((item, res))
        w = weight(item)
        buffered += w
        bar.update(w)
        if buffered >= chunk:
            flush()
            return max_chunks is not None and n_chunks >= max_chunks
        return False

    def release() -> bool:
        """Buffer what may be buffered now: everything, or (``ordered``) the next in line."""
        nonlocal next_seq
        while ready:
            if ordered:
                if next_seq not in ready:
                    return False
                item, res = ready.pop(next_seq)
                next_seq += 1
            else:
                item, res = ready.pop(next(iter(ready)))
            if take(item, res):
                return True
        return False

    with ProgressBar(progress, total, desc, unit) as bar:
        try:
            stop = False
            for (seq, item), res in ex.map(functools.partial(_sequenced, task), to_execute()):
                ready[seq] = (item, res)
                if release():
                    stop = True
                    break
            if not stop and not release():
                flush()
        except BaseException:
            if not writer_failed:  # a chunk the writer refused is not offered to it twice
                try:
                    flush()
                except Exception:  # noqa: BLE001 - the original error is the one to report
                    pass
            raise
    return counts
