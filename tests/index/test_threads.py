"""index.threads: a process that starts single-threaded, and one whose user says otherwise."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

_PROBE = """
import json, sys
from index.threads import start_single_threaded, single_threaded
single = start_single_threaded()
import faiss, numpy
with single_threaded():
    pass
loaded = "threadpoolctl" in sys.modules
from threadpoolctl import threadpool_info
blas = sorted({p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"})
print(json.dumps([single, faiss.omp_get_max_threads(), blas, loaded]))
"""


def _probe(**env) -> list:
    base = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                                             "MKL_NUM_THREADS")}
    r = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True,
                       env={**base, "PYTHONPATH": str(ROOT), **env})
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_a_process_started_single_threaded_needs_no_threadpoolctl():
    single, omp, blas, loaded = _probe()
    assert single and omp == 1 and blas == [1]
    assert not loaded  # single_threaded() had nothing to do


def test_the_users_thread_settings_win():
    single, omp, _, loaded = _probe(OMP_NUM_THREADS="2")
    assert not single and omp == 2
    assert loaded  # single_threaded() limits the pools itself then
