"""Run a pure function over many items on all cores, or on a Dask cluster.

Stages hand the executor a picklable top-level function and a list of work items (image ids
with paths, pairs, ...). Workers compute; results stream back to the coordinator, which alone
writes to DuckDB (DuckDB has one writer). An exception in one item is returned as a
:class:`TaskError` for that item so a batch job records it and goes on.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import sys
import threading
import traceback
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Any

from index.processes import (
    STOP_SIGNALS,
    die_with_parent,
    ignore_stop_signals,
    start_resource_tracker,
    stop_signals_ignored,
)

# the thread helpers live in index.threads (a query imports them without the process pool);
# the executor's callers import them from here too
from index.threads import _threadpools, default_workers, single_threaded  # noqa: F401


@dataclass
class TaskError:
    """The failure of one work item: a one-line message and the traceback text."""

    message: str
    detail: str = ""


_IN_POOL_WORKER = False
_LIMITED: set[str] = set()


def _call(fn: Callable, item: Any) -> Any:
    if _IN_POOL_WORKER:
        _limit_loaded_libraries()
    try:
        return fn(item)
    except Exception as e:  # noqa: BLE001 - one bad item must not stop a batch
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        return TaskError(message=msg, detail=traceback.format_exc())
    finally:
        if _IN_POOL_WORKER:
            trim_heap()  # what the task freed goes back before the next one (see trim_heap)


def _started() -> None:
    """A first task that only starts a worker (see ``Executor.idle_context``)."""


def _limit_loaded_libraries() -> None:
    # faiss' OpenMP pool and OpenCV's thread pool exist once their library is loaded; a task's
    # module may load them after the initializer ran (unpickling the task imports it), so each
    # call limits what is loaded by then, once per library.
    if "cv2" in sys.modules and "cv2" not in _LIMITED:
        _LIMITED.add("cv2")
        sys.modules["cv2"].setNumThreads(1)
    if "faiss" in sys.modules and "faiss" not in _LIMITED:
        _LIMITED.add("faiss")
        sys.modules["faiss"].omp_set_num_threads(1)


def _limit_threads() -> None:
    """Initializer of every pool worker: one thread per library in each process.

    The workers already use every core; all-core BLAS / OpenMP (faiss) / OpenCV pools in each
    of them would oversubscribe the machine. This is the only place placemine sets thread
    counts: the environment covers OpenMP / BLAS loaded later, :func:`_limit_loaded_libraries`
    what is loaded (OpenCV always, faiss once a task's module loaded it). (The coordinator, and ``workers=1`` runs in it, keep every thread.)
    """
    global _IN_POOL_WORKER
    _IN_POOL_WORKER = True
    # set, not defaulted: a coordinator started with OMP_NUM_THREADS=2 (for its own k-means)
    # must not give each of its workers two OpenMP threads that spin-wait on a busy machine
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    try:  # OpenCV reads no environment variable for its pool: load it and set it here
        import cv2  # noqa: F401
    except ImportError:  # pragma: no cover
        pass
    # BLAS / OpenMP already loaded (the forkserver preloads the main module, numpy with it)
    # read their thread count at load time: set it on the loaded libraries too
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1)
    _limit_loaded_libraries()


@contextlib.contextmanager
def coordinator_threads(n: int | None) -> Iterator[None]:
    """Run a block of coordinator-side work (faiss k-means, word assignment) on ``n`` threads.

    ``--workers N`` means N cores for a stage's tasks; for the stages that compute in the
    coordinator (vocab) it caps faiss' OpenMP and OpenCV threads the same way. ``None``
    leaves every thread (the default: all cores).
    """
    if not n:
        yield
        return
    import cv2
    import faiss

    before = faiss.omp_get_max_threads(), cv2.getNumThreads()
    faiss.omp_set_num_threads(int(n))
    cv2.setNumThreads(int(n))
    try:
        yield
    finally:
        faiss.omp_set_num_threads(before[0])
        cv2.setNumThreads(before[1])


_LIBC = None


def trim_heap() -> bool:
    """Give the C heap's free pages back to the kernel (glibc's ``malloc_trim(0)``).

    glibc keeps freed memory for reuse, and raises its mmap threshold to the largest block
    freed so far (up to 32 MB), so arrays of a few hundred kB (a photo's descriptors, a
    pair's products) come from the heap: a long stage's workers, freeing thousands of them
    among blocks that live on, stayed resident near their high-water mark, and more so the
    more distinct photos they saw. Called after each task in a pool worker and after each
    committed chunk in the coordinator: resident memory then follows what is live. (Fixing
    the thresholds instead, as ``MALLOC_TRIM_THRESHOLD_`` does for Dask's workers, made every
    such array a fresh mmap: the 500-photo synthetic ``match`` took 180.8 s in a scale run, against
    84.8 s in an earlier scale run without it (another run: shown, not divided).)
    Elsewhere than glibc it does nothing.

    Returns
    -------
    bool
        Whether memory was returned.
    """
    global _LIBC
    if _LIBC is None:
        _LIBC = False
        if sys.platform.startswith("linux"):
            import ctypes
            import ctypes.util

            try:
                lib = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
                _LIBC = lib.malloc_trim
            except (OSError, AttributeError):  # pragma: no cover - musl and other C libraries
                _LIBC = False
    return bool(_LIBC(0)) if _LIBC else False


def _worker_init() -> None:
    # Ctrl-C, SIGTERM and SIGHUP are the coordinator's to handle: it ends the workers itself
    # (see Executor._map_processes). A worker would otherwise print a KeyboardInterrupt
    # traceback of its own, or die first and turn its item into a recorded error.
    ignore_stop_signals()
    _limit_threads()
    # a busy worker does not notice that its coordinator was killed (kill -9, out of memory)
    # and went on for minutes; the forkserver stays up as long as any worker does
    die_with_parent()


def _forkserver_ignoring_sigint() -> None:
    """Start multiprocessing's forkserver (once per process) with the stop signals ignored.

    Pool workers are forked from it and start with its signal dispositions, so a Ctrl-C that
    lands while they are still starting (importing, before :func:`_worker_init`) does not
    print a traceback in each of them either, and a SIGTERM or SIGHUP sent to the whole
    process group does not kill the forkserver (and with it every worker, whose items would
    be recorded as failed) before the coordinator has committed what finished. Only the main
    thread may change a handler; elsewhere the forkserver starts as multiprocessing starts it.
    """
    from multiprocessing import forkserver

    start_resource_tracker()
    with stop_signals_ignored():
        forkserver.ensure_running()


@contextlib.contextmanager
def _sigint_deferred() -> Iterator[None]:
    """Hold a stop signal (Ctrl-C, SIGTERM, SIGHUP) that arrives inside the block until the
    block is done.

    ``pool.submit`` may start a worker process; interrupted between the start and the
    pool's record of it, the worker would be left to start alone after the pool is gone (and
    fail on its vanished semaphore, with a traceback). Python runs signal handlers in the main
    thread only, so swapping the handlers there defers the signal wherever it was delivered.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: list[int] = []
    old = {s: signal.signal(s, lambda signum, _frame: got.append(signum)) for s in STOP_SIGNALS}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if got:
            signum = got[0]
            h = old[signum]
            if h is signal.default_int_handler:
                raise KeyboardInterrupt
            if h is signal.SIG_DFL:
                os.kill(os.getpid(), signum)
            elif callable(h):
                h(signum, None)


def _end_workers(pool: ProcessPoolExecutor) -> None:
    """Cancel what is queued and end the pool's worker processes now (they ignore SIGINT,
    so after a Ctrl-C the pool would otherwise wait for their running tasks: a place's
    mapping can take minutes). Python 3.14 has ``terminate_workers``; before it the
    processes are only reachable as ``_processes``.

    They are killed, not terminated: pycolmap (glog) installs a handler that prints a stack
    trace for SIGTERM, so a match stage's workers would each print one on a Ctrl-C. A worker
    holds nothing the coordinator needs (it writes nothing to the database)."""
    procs = list((getattr(pool, "_processes", None) or {}).values())  # shutdown forgets them
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        with contextlib.suppress(Exception):
            proc.kill()


# How often a waiting coordinator offers its idle time (Executor.on_idle).
IDLE_S = 0.2


class Executor:
    """Map a function over items with local processes or a Dask cluster.

    Parameters
    ----------
    workers : int, optional
        Local worker processes (default: all cores). ``1`` runs in this process, which keeps
        tracebacks simple and is what tests on tiny collections use.
    dask_address : str, optional
        ``tcp://host:8786`` of a Dask scheduler; items then run as Dask tasks.
    max_pending : int
        Bound on items in flight, so memory is bounded by the window, not the collection.

    Attributes
    ----------
    on_idle : callable, optional
        Called every :data:`IDLE_S` while local workers compute and no result has come (the
        stage runner lets a waiting reader into the database then: a place's mapping can
        take minutes).
    idle_context : callable, optional
        A context manager factory for what the coordinator does without touching its data:
        each task run in this process (``workers=1``) and the start of the worker processes
        (the forkserver imports the stage's modules first: seconds, a minute on a loaded
        machine). The stage runner gives :meth:`index.store.Store.released`, so a reader gets
        the database meanwhile.
    """

    def __init__(self, workers: int | None = None, dask_address: str | None = None,
                 max_pending: int | None = None):
        self.workers = workers or default_workers()
        self.dask_address = dask_address
        self.max_pending = max_pending or max(4, 4 * self.workers)
        self.on_idle: Callable[[], Any] | None = None
        self.idle_context: Callable[[], contextlib.AbstractContextManager] | None = None

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[tuple[Any, Any]]:
        """Yield ``(item, result)`` as results complete (order not guaranteed).

        ``result`` is a :class:`TaskError` when ``fn(item)`` raised.
        """
        if self.dask_address:
            yield from self._map_dask(fn, items)
        elif self.workers <= 1:
            for it in items:
                with self._idle():
                    res = _call(fn, it)
                yield it, res
        else:
            yield from self._map_processes(fn, items)

    def _idle(self) -> contextlib.AbstractContextManager:
        return self.idle_context() if self.idle_context is not None else contextlib.nullcontext()

    def _map_processes(self, fn, items):
        it = iter(items)
        # forkserver, not fork: a child forked from a parent that already ran OpenCV's thread
        # pool or faiss' OpenMP can deadlock on their inherited locks (seen with cv2 5.1).
        # (forkserver starts workers from a fresh interpreter, so the start method is safe
        # whatever the coordinator loaded; it is the only process pool placemine uses. Like
        # spawn it imports the main module in the workers: scripts need the usual
        # ``if __name__ == "__main__":`` guard.)
        ctx = multiprocessing.get_context("forkserver")
        _forkserver_ignoring_sigint()
        with ProcessPoolExecutor(max_workers=self.workers, initializer=_worker_init,
                                 mp_context=ctx) as pool:
            try:
                if self.idle_context is not None:
                    with self._idle():  # the forkserver and a first worker start here
                        pool.submit(_started).result()
                yield from self._pool_loop(pool, fn, it)
            except BaseException:
                # Ctrl-C in the coordinator, the consumer closing the stream after a failed
                # write, or a failed read: what was yielded is the caller's, the rest is dropped
                _end_workers(pool)
                raise

    def _pool_loop(self, pool, fn, it):
        pending = {}
        for item in it:
            with _sigint_deferred():
                pending[pool.submit(_call, fn, item)] = item
            if len(pending) >= self.max_pending:
                break
        while pending:
            done, _ = wait(pending, timeout=IDLE_S if self.on_idle else None, return_when=FIRST_COMPLETED)
            if not done:
                self.on_idle()
                continue
            for fut in done:
                item = pending.pop(fut)
                try:
                    res = fut.result()
                except Exception as e:  # a worker died (e.g. out of memory)
                    res = TaskError(message=f"worker failed: {e}")
                yield item, res
                nxt = next(it, _END)
                if nxt is not _END:
                    with _sigint_deferred():
                        pending[pool.submit(_call, fn, nxt)] = nxt

    def _map_dask(self, fn, items):
        try:
            from dask.distributed import Client, as_completed
        except ImportError as e:  # pragma: no cover - optional dependency
            raise RuntimeError("--dask needs dask[distributed]: pip install 'placemine[dask]'") from e
        client = Client(self.dask_address)
        try:
            it = iter(items)
            futs = {}
            for item in it:
                futs[client.submit(_call, fn, item, pure=False)] = item
                if len(futs) >= self.max_pending:
                    break
            ac = as_completed(list(futs))
            for fut in ac:
                item = futs.pop(fut)
                try:
                    res = fut.result()
                except Exception as e:  # noqa: BLE001 - e.g. KilledWorker after its retries
                    res = TaskError(message=f"worker failed: {type(e).__name__}: {e}".splitlines()[0],
                                    detail=traceback.format_exc())
                yield item, res
                nxt = next(it, _END)
                if nxt is not _END:
                    nf = client.submit(_call, fn, nxt, pure=False)
                    futs[nf] = nxt
                    ac.add(nf)
        finally:
            client.close()


_END = object()
