"""How many threads this process' native libraries (BLAS, OpenMP, faiss) run, and on how many cores.

The light half of :mod:`index.executor` (which imports multiprocessing and the process pool):
what a `placemine query` needs of it, without them.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator
from typing import Any

_POOL_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
# set by start_single_threaded before BLAS and OpenMP loaded: every pool has one thread already
_SINGLE_FROM_START = False


def default_workers() -> int:
    """All cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def start_single_threaded() -> bool:
    """One thread in every BLAS and OpenMP pool of this process, from the start.

    For a command that runs its own threads over small products (`placemine query`: a
    prefetch thread and one verified pair per core): :func:`single_threaded` then has nothing
    left to do, and threadpoolctl (30 ms to import, up to 0.1 s to find the loaded libraries)
    stays unloaded. Only before numpy is imported (the pools read the environment when they
    load) and only where the environment does not already say otherwise.

    Returns
    -------
    bool
        Whether every pool now starts with one thread.
    """
    global _SINGLE_FROM_START
    if "numpy" in sys.modules:
        return _SINGLE_FROM_START
    for var in _POOL_VARS:
        os.environ.setdefault(var, "1")
    _SINGLE_FROM_START = all(os.environ[var] == "1" for var in _POOL_VARS)
    return _SINGLE_FROM_START


# threadpoolctl's view of the loaded BLAS / OpenMP libraries, by the native libraries loaded
# when it was taken (finding them took 0.11 s; a `threadpool_limits` call, which finds them
# again, 2-14 ms): one per process, taken again once faiss / OpenCV / pycolmap load.
_CONTROLLER: tuple[tuple, Any] | None = None


def _threadpools():
    global _CONTROLLER
    key = tuple(m in sys.modules for m in ("numpy", "faiss", "cv2", "pycolmap"))
    if _CONTROLLER is None or _CONTROLLER[0] != key:
        from threadpoolctl import ThreadpoolController

        _CONTROLLER = (key, ThreadpoolController())
    return _CONTROLLER[1]


@contextlib.contextmanager
def single_threaded() -> Iterator[None]:
    """One thread in faiss' OpenMP and in the BLAS / OpenMP pools inside the block (restored after).

    For small products in the coordinator (a query photo's words and pairs): a BLAS or OpenMP
    pool on a few thousand descriptors costs more in waking and spinning threads than it
    gains, and on a loaded machine far more. Measured on a 640x480 query photo (2,357
    descriptors, 4,096 words): its word assignment took 0.47 s of CPU with the BLAS pool and
    0.027 s on one thread, at load 19 on 2 cores. Nothing to do in a process that started
    single-threaded (:func:`start_single_threaded`).
    """
    if _SINGLE_FROM_START:
        yield
        return
    import faiss

    before = faiss.omp_get_max_threads()
    faiss.omp_set_num_threads(1)
    try:
        with _threadpools().limit(limits=1):
            yield
    finally:
        faiss.omp_set_num_threads(before)
