"""The executor's process pool: results, errors, and workers that die with their coordinator."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from index.executor import Executor, TaskError
from tests.processes import session_processes

ROOT = Path(__file__).resolve().parents[2]


def _fails_on_three(x: int) -> int:
    if x == 3:
        raise ValueError("three is bad")
    return x * x


def test_map_returns_every_result_and_errors_per_item():
    got = dict(Executor(workers=2).map(_fails_on_three, range(6)))
    assert {k: v for k, v in got.items() if k != 3} == {0: 0, 1: 1, 2: 4, 4: 16, 5: 25}
    assert isinstance(got[3], TaskError) and got[3].message == "three is bad"


def _thread_counts(_) -> list[tuple[str, int]]:
    import numpy as np  # noqa: F401 - numpy's BLAS is loaded in every worker
    from threadpoolctl import threadpool_info

    return sorted({(d["internal_api"], int(d["num_threads"])) for d in threadpool_info()})


def test_pool_workers_run_one_blas_and_openmp_thread(monkeypatch):
    # the workers already use every core; a numpy matmul on two BLAS threads in each of two
    # workers on two cores oversubscribes them (and spin-waits when the machine is busy), and
    # a coordinator's OMP_NUM_THREADS must not reach them
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    for _, counts in Executor(workers=2).map(_thread_counts, range(2)):
        assert counts and all(n == 1 for _, n in counts), counts


def _session_processes(sid: int) -> list[int]:
    """Live (not zombie) processes of session ``sid``, from /proc."""
    return list(session_processes(sid))


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_workers_die_with_a_killed_coordinator():
    # The coordinator hands two workers 30 s tasks (and more queued), then is killed with
    # SIGKILL: no cleanup runs in it. Its forkserver, workers and resource tracker must go.
    script = textwrap.dedent("""
        import sys, time
        from index.executor import Executor
        for _ in Executor(workers=2).map(time.sleep, [30.0] * 8):
            pass
    """)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen([sys.executable, "-c", script], env=env, start_new_session=True,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 60
        while time.time() < deadline and len(_session_processes(p.pid)) < 4:  # + forkserver, 2 workers
            time.sleep(0.2)
        assert len(_session_processes(p.pid)) >= 4, "the pool did not start"
        time.sleep(1.0)  # the workers are inside their tasks
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
        deadline = time.time() + 10
        while time.time() < deadline and _session_processes(p.pid):
            time.sleep(0.2)
        left = _session_processes(p.pid)
        assert not left, f"still running 10 s after the coordinator died: {left}"
    finally:
        for pid in _session_processes(p.pid):
            os.kill(pid, signal.SIGKILL)


@pytest.mark.parametrize("when", ["starting", "busy", "busy after importing pycolmap"])
def test_ctrl_c_ends_the_pool_at_once_without_worker_tracebacks(when, tmp_path):
    # Ctrl-C reaches every process of the terminal's group: the coordinator and its workers.
    # The workers must leave it to the coordinator, which ends them at once (their 30 s
    # tasks are not waited for) and alone reports the interrupt. pycolmap (glog) installs a
    # handler that prints a stack trace when its process is sent SIGTERM: a match stage's
    # workers have it.
    (tmp_path / "slow_task.py").write_text(textwrap.dedent("""
        import time
        def work(seconds):
            import pycolmap  # noqa: F401
            time.sleep(seconds)
    """))
    task = "slow_task.work" if "pycolmap" in when else "time.sleep"
    script = textwrap.dedent(f"""
        import signal, sys, time
        import slow_task
        # as in a terminal (a job started in the background of a script inherits SIGINT ignored)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        from index.executor import Executor
        try:
            for _ in Executor(workers=2).map({task}, [30.0] * 8):
                pass
        except KeyboardInterrupt:
            print("coordinator interrupted", file=sys.stderr)
            sys.exit(130)
    """)
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{tmp_path}"}
    p = subprocess.Popen([sys.executable, "-c", script], env=env, start_new_session=True,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 60
        want = 2 if when == "starting" else 4  # the forkserver is up / + 2 workers in their tasks
        while time.time() < deadline and len(_session_processes(p.pid)) < want:
            time.sleep(0.05)
        assert len(_session_processes(p.pid)) >= want, "the pool did not start"
        if when.startswith("busy"):
            time.sleep(3.0 if "pycolmap" in when else 1.0)  # pycolmap takes ~1 s to import
        t0 = time.time()
        os.killpg(p.pid, signal.SIGINT)
        _, err = p.communicate(timeout=20)
        took = time.time() - t0
        deadline = time.time() + 10
        while time.time() < deadline and _session_processes(p.pid):
            time.sleep(0.2)
        assert p.returncode == 130, err
        assert "coordinator interrupted" in err
        assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
        assert "SIGTERM" not in err and "Aborted at" not in err, err
        assert took < 10, f"the pool waited {took:.1f} s for its tasks"
        assert not _session_processes(p.pid), "workers outlived the interrupted coordinator"
    finally:
        for pid in _session_processes(p.pid):
            os.kill(pid, signal.SIGKILL)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc")
def test_trim_heap_gives_freed_arrays_back_to_the_kernel():
    # 400 arrays of 300 kB freed while small blocks allocated after them live on: glibc keeps
    # the ~115 MB resident (its mmap threshold rose to 300 kB at the first free) until trimmed
    script = textwrap.dedent("""
        import sys
        import numpy as np
        from index.executor import trim_heap
        def rss_mb():
            return int(open("/proc/self/statm").read().split()[1]) * 4096 / 2**20
        base = rss_mb()
        keep = []
        for _ in range(3):
            big = []
            for _ in range(400):
                big.append(np.ones(300_000 // 8))
                keep.append(np.ones(64))
            del big
        held = rss_mb() - base
        trimmed = trim_heap()
        print(held, rss_mb() - base, trimmed)
    """)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", script], env=env, check=True, capture_output=True,
                         text=True).stdout.split()
    held, after, trimmed = float(out[0]), float(out[1]), out[2]
    assert held > 60, held  # the effect exists here, so the check below means something
    assert trimmed == "True" and after < 15, (held, after)


def test_single_threaded_limits_faiss_and_blas_inside_the_block_only():
    import faiss
    from threadpoolctl import threadpool_info

    from index.executor import single_threaded

    before = faiss.omp_get_max_threads()
    blas_before = {(i["internal_api"], i["filepath"]): i["num_threads"] for i in threadpool_info()}
    with single_threaded():
        assert faiss.omp_get_max_threads() == 1
        assert all(i["num_threads"] == 1 for i in threadpool_info())
    assert faiss.omp_get_max_threads() == before
    assert {(i["internal_api"], i["filepath"]): i["num_threads"] for i in threadpool_info()} == blas_before
