"""The chunked stage runner and the executor it drives (local processes and Dask)."""

from __future__ import annotations

import math
import operator

import pytest

from index.executor import Executor, TaskError
from index.stage import Chunks, Execution, ProgressBar, Resolved, run_chunked
from index.store import Store


@pytest.fixture
def store(tmp_path):
    s = Store(tmp_path / "s.duckdb")
    s.con.execute("CREATE TABLE out (item INTEGER PRIMARY KEY, value DOUBLE)")
    s.con.execute("CREATE TABLE err (item INTEGER PRIMARY KEY, reason VARCHAR)")
    yield s
    s.close()


def _writer(store, calls):
    def write(ok, failed):
        calls.append((len(ok), len(failed), store.con.execute("SELECT count(*) FROM out").fetchall()[0][0]))
        for item, v in ok:
            store.con.execute("INSERT INTO out VALUES (?, ?)", [item, v])
        for item, e in failed:
            store.con.execute("INSERT INTO err VALUES (?, ?)", [item, e.message])
        return {"done": len(ok), "failed": len(failed)}
    return write


def _inverse(x):
    return 1.0 / x


def test_chunks_counts_errors_and_progress(store):
    calls, ticks = [], []
    with store.run("t") as run:
        counts = run_chunked(store, run, Chunks(range(10), _inverse, _writer(store, calls), chunk=4),
                             Execution(workers=1, progress=ticks.append))
    # item 0 raises ZeroDivisionError: recorded as that item's error, the batch goes on
    assert counts == {"done": 9, "failed": 1}
    assert [c[:2] for c in calls] == [(3, 1), (4, 0), (2, 0)]  # 4 + 4 + 2 items
    assert [c[2] for c in calls] == [0, 3, 7]  # each chunk saw the previous ones committed
    assert ticks == [1] * 10  # per result, not per chunk
    assert store.con.execute("SELECT reason FROM err").fetchall() == [("float division by zero",)]
    rec = store.con.execute("SELECT status, counts_json FROM runs WHERE stage = 't'").fetchall()[0]
    assert rec[0] == "ok" and '"done": 9' in rec[1]


def test_weights_resolved_items_and_max_chunks(store):
    calls, ticks = [], []
    items = [(1, 2), Resolved((3,), TaskError("no input")), (4, 5, 6), (7,)]
    counts = run_chunked(store, None, Chunks(items, len, lambda ok, failed: calls.append(
        ([i for i, _ in ok], [i for i, _ in failed])) or {"n": len(ok)}, chunk=3, weight=len),
        Execution(workers=1, progress=ticks.append))
    assert sum(ticks) == 2 + 1 + 3 + 1 and counts == {"n": 3}
    assert calls[0] == ([(1, 2)], [(3,)]) and calls[1] == ([(4, 5, 6)], [])
    calls.clear()
    run_chunked(store, None, Chunks([(1,), (2,), (3,)], len, lambda ok, failed: calls.append(len(ok)), chunk=1),
                Execution(workers=1, max_chunks=2))
    assert calls == [1, 1]


class _ReversedExecutor:
    """Results in the reverse order of the items (as a pool may finish them)."""

    def map(self, fn, items):
        items = list(items)
        for it in reversed(items):
            yield it, fn(it)


def test_ordered_results_follow_the_items(store):
    got = []
    items = [0, 1, Resolved(2, TaskError("known")), 3, 4, 5]
    run_chunked(store, None, Chunks(items, abs, lambda ok, failed: got.extend(i for i, _ in ok + failed),
                                    chunk=1, ordered=True), Execution(executor=_ReversedExecutor()))
    assert got == [0, 1, 2, 3, 4, 5]
    got.clear()
    run_chunked(store, None, Chunks(items, abs, lambda ok, failed: got.extend(i for i, _ in ok + failed),
                                    chunk=2), Execution(executor=_ReversedExecutor()))
    assert sorted(got) == [0, 1, 2, 3, 4, 5] and got[0] != 0  # unordered: as they finish


def test_interrupted_loop_keeps_what_was_computed(store):
    calls = []

    def items():
        yield from (1, 2, 3)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt), store.run("t") as run:
        run_chunked(store, run, Chunks(items(), _inverse, _writer(store, calls), chunk=100), Execution(workers=1))
    assert store.con.execute("SELECT count(*) FROM out").fetchall()[0][0] == 3
    assert store.con.execute("SELECT status FROM runs WHERE stage = 't'").fetchall()[0][0] == "interrupted"


def test_failing_writer_rolls_back_its_chunk(store):
    def write(ok, failed):
        for item, v in ok:
            store.con.execute("INSERT INTO out VALUES (?, ?)", [item % 3, v])  # duplicate keys
        return {}

    with pytest.raises(Exception, match="onstraint"):
        run_chunked(store, None, Chunks([1, 2, 3, 4, 5], _inverse, write, chunk=2), Execution(workers=1))
    # first chunk (1, 2) committed; the failing chunk (3, 4 -> keys 0, 1) rolled back whole
    assert sorted(r[0] for r in store.con.execute("SELECT item FROM out").fetchall()) == [1, 2]


def test_progress_bar_forms():
    got = []
    with ProgressBar(got.append, total=3) as bar:
        bar.update(2)
        bar.update(0)
        bar.update(1)
    assert got == [2, 1]
    with ProgressBar(False, total=3) as bar:  # silent
        bar.update(1)


def test_process_pool_returns_task_errors():
    res = dict(Executor(workers=2).map(math.sqrt, [4.0, -1.0, 9.0]))
    assert res[4.0] == 2.0 and res[9.0] == 3.0
    assert isinstance(res[-1.0], TaskError) and "math domain error" in res[-1.0].message


def _pool_threads(_):
    import cv2
    import faiss  # loaded by the task, after the worker started

    return cv2.getNumThreads(), faiss.omp_get_max_threads()


def test_pool_workers_run_one_opencv_thread():
    """Thread settings live in the executor: workers get one thread, the coordinator keeps all."""
    import cv2

    before = cv2.getNumThreads()
    res = dict(Executor(workers=2).map(_pool_threads, [0, 1]))
    assert all(v == (1, 1) for v in res.values()), res
    assert cv2.getNumThreads() == before


@pytest.fixture(scope="module")
def dask_cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        yield cluster


def test_dask_returns_task_errors_like_the_process_pool(dask_cluster):
    ex = Executor(dask_address=dask_cluster.scheduler_address)
    res = dict(ex.map(math.sqrt, [4.0, -1.0, 9.0]))
    assert res[4.0] == 2.0 and res[9.0] == 3.0
    assert isinstance(res[-1.0], TaskError) and "math domain error" in res[-1.0].message
    assert dict(ex.map(operator.neg, range(20))) == {i: -i for i in range(20)}


def test_dask_worker_death_is_a_task_error(dask_cluster):
    import os

    # os._exit(1) kills whichever worker runs it; the scheduler retries it on the others, then
    # gives up (KilledWorker): the item is a TaskError and the rest of the batch goes on.
    from distributed import Client

    with Client(dask_cluster.scheduler_address) as c:
        c.run_on_scheduler(lambda dask_scheduler: setattr(dask_scheduler, "allowed_failures", 1))
    res = dict(Executor(dask_address=dask_cluster.scheduler_address).map(os._exit, [1]))
    assert isinstance(res[1], TaskError) and "worker failed" in res[1].message
    dask_cluster.wait_for_workers(2, timeout=60)
    assert dict(Executor(dask_address=dask_cluster.scheduler_address).map(abs, [-3])) == {-3: 3}


def test_coordinator_threads_caps_and_restores():
    import cv2
    import faiss

    from index.executor import coordinator_threads

    before = faiss.omp_get_max_threads(), cv2.getNumThreads()
    with coordinator_threads(1):
        assert (faiss.omp_get_max_threads(), cv2.getNumThreads()) == (1, 1)
    assert (faiss.omp_get_max_threads(), cv2.getNumThreads()) == before
    with coordinator_threads(None):
        assert faiss.omp_get_max_threads() == before[0]


def test_interrupted_writer_is_not_called_again(store):
    """Ctrl-C inside the writer rolls its chunk back and stops: the chunk is not written a
    second time behind the interruption (the tables hold the chunks committed before)."""
    calls = []
    inner = _writer(store, [])

    def write(ok, failed):
        calls.append(len(ok))
        got = inner(ok, failed)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return got

    with pytest.raises(KeyboardInterrupt):
        run_chunked(store, None, Chunks([1, 2, 3, 4, 5], _inverse, write, chunk=2), Execution(workers=1))
    assert calls == [2, 2]
    assert sorted(r[0] for r in store.con.execute("SELECT item FROM out").fetchall()) == [1, 2]


def test_strip_hands_the_writer_what_it_keeps_of_each_finished_item(store):
    import gc
    import weakref

    class Payload:  # the inputs an item carries (a group's features)
        pass

    payloads = [Payload() for _ in range(6)]
    alive_at_write, written = [], []
    refs = [weakref.ref(p) for p in payloads]

    def write(ok, failed):
        gc.collect()
        written.extend(item for item, _ in ok)
        # of the items handed over so far (the rest still sit in `payloads`)
        alive_at_write.append(sum(r() is not None for r in refs[:len(written)]))
        return {}

    items = ((k, payloads.pop(0)) for k in range(6))  # the generator hands its payloads over
    run_chunked(store, None, Chunks(items, operator.itemgetter(0), write, chunk=3,
                                    strip=operator.itemgetter(0), weight=lambda item: 1), Execution(workers=1))
    assert written == [0, 1, 2, 3, 4, 5]  # the writer got the kept part, in order
    # the payloads of a written chunk's items are gone by the time it is written (one item of
    # the loop may still be referenced by the runner itself)
    assert alive_at_write[0] <= 1 and alive_at_write[1] <= 1
