"""`placemine index --dask` against a LocalCluster on 127.0.0.1: every table as a local run.

Workers compute, the coordinator alone writes; so the database built through two Dask worker
processes must hold exactly the rows of a local run (same counts and content hashes), also
when a worker is killed in the middle of a stage (the scheduler retries its tasks elsewhere;
nothing is lost or written twice).
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import threading
import time

import pytest

distributed = pytest.importorskip("distributed")

# columns that say when or by which run a row was written, not what it holds (the retrieval
# state hash covers the vocabulary's run id and creation time)
_VOLATILE = ("run_id", "seconds", "_ms", "state_hash")
_BOOKKEEPING = {"runs", "schema_versions"}


def table_digests(db) -> dict[str, tuple[int, str]]:
    """``{table: (rows, sha1 of the sorted rows)}`` over every content column."""
    from index.store import Store

    out = {}
    with Store(db, read_only=True) as s:
        tables = [r[0] for r in s.con.execute(
            "SELECT table_name FROM information_schema.tables WHERE table_schema = 'main' "
            "AND table_type = 'BASE TABLE' ORDER BY table_name").fetchall()]
        for t in tables:
            if t in _BOOKKEEPING:
                continue
            cols = [r[0] for r in s.con.execute(
                "SELECT column_name FROM information_schema.columns WHERE table_name = ? ORDER BY ordinal_position",
                [t]).fetchall()]
            cols = [c for c in cols if not any(v in c for v in _VOLATILE) and not c.endswith("_at")]
            rows = sorted(repr(r) for r in s.con.execute(
                "SELECT " + ", ".join(f'"{c}"' for c in cols) + f" FROM {t}").fetchall())
            out[t] = (len(rows), hashlib.sha1("\n".join(rows).encode()).hexdigest())
    return out


def _index(photos, db, *extra, env=None):
    return subprocess.Popen([sys.executable, "-m", "placemine", "index", str(photos), "--db", str(db),
                             "--skip", "describe", "--json", *extra], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)


@pytest.fixture(scope="module")
def photos(tmp_path_factory):
    from placemine.synth import SynthConfig, generate

    out = tmp_path_factory.mktemp("dask_photos")
    generate(out, SynthConfig(places=2, per_place=6, regions=1, distractors=1, width=320, height=240,
                              gps_fraction=1.0, seed=5))
    return out


@pytest.fixture(scope="module")
def local_db(photos, tmp_path_factory):
    db = tmp_path_factory.mktemp("local") / "pm.duckdb"
    p = _index(photos, db, "--workers", "2")
    out, err = p.communicate(timeout=900)
    assert p.returncode == 0, err
    return db


@pytest.fixture
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as c:
        yield c


def test_dask_index_equals_a_local_run(photos, local_db, cluster, tmp_path):
    db = tmp_path / "dask.duckdb"
    p = _index(photos, db, "--dask", cluster.scheduler_address)
    out, err = p.communicate(timeout=900)
    assert p.returncode == 0, err
    want, got = table_digests(local_db), table_digests(db)
    assert want["images"][0] == 13 and want["features"][0] == 13 and want["matches"][0] > 0
    assert got == want


def test_dask_worker_killed_mid_stage_loses_and_duplicates_nothing(photos, local_db, cluster, tmp_path):
    db = tmp_path / "dask_killed.duckdb"
    client = distributed.Client(cluster.scheduler_address)
    killed: list[str] = []

    def killer():
        # kill the first worker seen computing a task of extract or match (the stages with
        # one task per photo or group of pairs); the nanny starts a new worker process
        deadline = time.time() + 600
        while time.time() < deadline and not killed:
            for addr, keys in client.processing().items():
                if any(k.startswith(("_call",)) for k in keys) and len(keys):
                    try:
                        client.run(os._exit, 1, workers=[addr], wait=False)
                    except Exception:  # noqa: BLE001 - the worker dies while answering
                        pass
                    killed.append(addr)
                    break
            time.sleep(0.05)

    th = threading.Thread(target=killer, daemon=True)
    th.start()
    p = _index(photos, db, "--dask", cluster.scheduler_address)
    out, err = p.communicate(timeout=900)
    th.join(5)
    client.close()
    assert killed, "no task was seen running on a worker"
    assert p.returncode == 0, err
    assert table_digests(db) == table_digests(local_db)


def test_a_killed_coordinator_takes_its_dask_tasks_with_it(photos, cluster, tmp_path):
    # kill -9 of `placemine index --dask` while its tasks run: its stage process dies with it,
    # its client's connection closes and the scheduler forgets the client's tasks (a task
    # already running finishes on its worker; nothing waits for its result)
    import signal

    client = distributed.Client(cluster.scheduler_address)
    p = _index(photos, tmp_path / "k.duckdb", "--dask", cluster.scheduler_address, "--until", "extract")
    try:
        deadline = time.time() + 300
        while time.time() < deadline and p.poll() is None and \
                not any(k.startswith("_call") for ks in client.processing().values() for k in ks):
            time.sleep(0.02)
        assert p.poll() is None, p.communicate()
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
        t0 = time.time()
        while time.time() - t0 < 2.0 and client.run_on_scheduler(
                lambda dask_scheduler: len(dask_scheduler.tasks) + len(dask_scheduler.clients)) > 2:
            time.sleep(0.05)
        left = client.run_on_scheduler(
            lambda dask_scheduler: (len(dask_scheduler.tasks), sorted(dask_scheduler.clients)))
    finally:
        if p.poll() is None:
            p.kill()
        client.close()
    # what is left is this test's own client (and the scheduler's fire-and-forget one)
    assert left[0] == 0, left
    assert len(left[1]) <= 2, left
