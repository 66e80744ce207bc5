"""placemine.pipeline.run_pipeline(isolate=True): each stage in a process of its own."""

import os
import signal
import threading
import time

import pytest

from index.store import Store
from placemine.pipeline import NoPhotosError, StageProcessError, run_pipeline

TABLES = ("images", "features", "candidate_pairs", "matches", "runs")


def _counts(store: Store) -> dict:
    return {t: store.count(t) for t in TABLES}


def test_stages_in_their_own_processes_store_what_one_process_stores(synth_small, tmp_path):
    photos = str(synth_small / "images")
    with Store(tmp_path / "one.duckdb") as a:
        ra = run_pipeline(a, photos, until="match", workers=1)
        want = _counts(a)
        verified = a.con.execute("SELECT image_id_a, image_id_b, n_inliers FROM matches WHERE verified "
                                 "ORDER BY ALL").fetchall()
    seen = []
    with Store(tmp_path / "iso.duckdb") as b:
        rb = run_pipeline(b, photos, until="match", workers=1, isolate=True,
                          on_stage=lambda name, counts: seen.append((name, b.count("runs"))))
        # the store is connected again after every stage (on_stage reads it) and at the end
        assert _counts(b) == want
        assert b.con.execute("SELECT image_id_a, image_id_b, n_inliers FROM matches WHERE verified "
                             "ORDER BY ALL").fetchall() == verified
        assert b.con.execute("SELECT count(*) FROM runs WHERE status <> 'ok'").fetchall()[0][0] == 0
    assert [n for n, _ in seen] == list(ra)
    assert ra["match"]["verified"] == rb["match"]["verified"] > 0
    assert want["matches"] > 0


def test_a_stage_error_reaches_the_caller_with_its_type_and_the_store_stays_usable(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    with Store(tmp_path / "x.duckdb") as st:
        with pytest.raises(NoPhotosError, match="no photos found") as info:
            run_pipeline(st, str(empty), isolate=True)
        assert any("ingest stage" in n for n in getattr(info.value, "__notes__", []))
        assert st.count("images") == 0   # connected again


def test_a_killed_stage_process_is_one_error_and_a_rerun_resumes(synth_small, tmp_path):
    psutil = pytest.importorskip("psutil")
    photos = str(synth_small / "images")
    db = tmp_path / "k.duckdb"
    me = psutil.Process()
    killed = []

    def kill_first_child():
        t_end = time.time() + 60
        while time.time() < t_end and not killed:
            for c in me.children():
                try:
                    if "spawn_main" in " ".join(c.cmdline()):  # a spawned stage process
                        os.kill(c.pid, signal.SIGKILL)
                        killed.append(c.pid)
                        return
                except psutil.Error:
                    pass
            time.sleep(0.02)

    th = threading.Thread(target=kill_first_child)
    with Store(db) as st:
        th.start()
        with pytest.raises(StageProcessError, match="ended without a result"):
            run_pipeline(st, photos, until="extract", workers=1, isolate=True)
        th.join()
        assert killed
        # a run the killed stage had started is left 'running': the rerun marks it interrupted
        run_pipeline(st, photos, until="extract", workers=1, isolate=True)
        status = dict(st.con.execute("SELECT status, count(*) FROM runs GROUP BY ALL").fetchall())
        assert set(status) <= {"ok", "interrupted"} and status.get("interrupted", 0) <= 1
        n = st.count("images")
        assert n == len(list((synth_small / "images").rglob("*.jpg")))
        assert st.con.execute("SELECT count(DISTINCT image_id) FROM features").fetchall()[0][0] == n
