"""A small indexed collection for the notebooks and tests: ``PLACEMINE_DB`` when set, else a
synthetic one made and indexed here (a few places, well under a minute on 2 cores)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from index.store import StoreError


@dataclass(frozen=True)
class DemoConfig:
    """The synthetic collection (see :class:`placemine.synth.SynthConfig`)."""

    places: int = 3
    per_place: int = 6
    regions: int = 2
    distractors: int = 1
    width: int = 320
    height: int = 240
    gps_fraction: float = 0.85
    seed: int = 3


def make_demo_photos(out_dir: str | os.PathLike, cfg: DemoConfig = DemoConfig(), workers: int | None = None) -> dict:
    """Write the synthetic photos to ``out_dir`` (returns their ground truth)."""
    from placemine.synth import SynthConfig, generate

    return generate(out_dir, SynthConfig(places=cfg.places, per_place=cfg.per_place, regions=cfg.regions,
                                         distractors=cfg.distractors, width=cfg.width, height=cfg.height,
                                         gps_fraction=cfg.gps_fraction, seed=cfg.seed), workers=workers)


def index_photos(photos: str | os.PathLike, db_path: str | os.PathLike, workers: int | None = None) -> dict:
    """``placemine index PHOTOS --db DB`` (every stage); returns its ``--json`` report.

    Run as that command, in a process of its own: the caller (a notebook's kernel) never loads
    the stages' libraries nor keeps their memory. pycolmap, once imported, prints a C stack
    trace on SIGTERM, which is how Jupyter stops a kernel that is slow to exit.

    Raises
    ------
    RuntimeError
        The command failed (its last line of error output is the message).
    """
    import json
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "placemine", "index", str(photos), "--db", str(db_path), "--json"]
    if workers is not None:
        cmd += ["--workers", str(int(workers))]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode:
        lines = r.stderr.strip().splitlines()
        raise RuntimeError(lines[-1] if lines else f"placemine index exited with {r.returncode}")
    return json.loads(r.stdout)


# A view cluster of the demo's six-photo places has three or more photos: time-lapses of three
# photos make some (the setting's own default asks for more).
DEMO_TIMELAPSE_MIN_PHOTOS = 3


def make_timelapses(db_path: str | os.PathLike, out_dir: str | os.PathLike) -> list:
    """``placemine timelapse --db DB --out OUT --min-photos 3 --json`` in a process of its own
    (as :func:`index_photos`); returns its time-lapses (:data:`DEMO_TIMELAPSE_MIN_PHOTOS`)."""
    import json
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "placemine", "timelapse", "--db", str(db_path), "--out", str(out_dir),
           "--min-photos", str(DEMO_TIMELAPSE_MIN_PHOTOS), "--json"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode:
        lines = r.stderr.strip().splitlines()
        raise RuntimeError(lines[-1] if lines else f"placemine timelapse exited with {r.returncode}")
    return json.loads(r.stdout)


def demo_dir(cfg: DemoConfig = DemoConfig()) -> Path:
    """Where the synthetic collection of ``cfg`` is kept between runs: a folder of the user's
    cache (``$XDG_CACHE_HOME/placemine``, else ``~/.cache/placemine``), named by the settings,
    so every notebook reuses one collection instead of leaving one per run in the temporary
    folder."""
    import hashlib
    import json
    from dataclasses import asdict

    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "placemine"
    key = hashlib.blake2b(json.dumps(asdict(cfg), sort_keys=True).encode(), digest_size=4).hexdigest()
    return base / f"demo-{key}"


def demo_collection(work_dir: str | os.PathLike | None = None, cfg: DemoConfig = DemoConfig(),
                    workers: int | None = None) -> Path:
    """The database a notebook explores.

    ``PLACEMINE_DB`` (an indexed database) when set; else a synthetic collection generated and
    indexed under ``work_dir`` (default: :func:`demo_dir`, in the user's cache), reused when
    already indexed (an interrupted indexing resumes).

    Returns
    -------
    Path of the DuckDB file (``work_dir/placemine.duckdb``); its photos are in ``work_dir/photos``,
    the ground truth in ``work_dir/photos/ground_truth.json`` and its time-lapses' frames in
    ``work_dir/timelapses``.
    """
    env = os.environ.get("PLACEMINE_DB")
    if env:
        if not Path(env).is_file():
            raise StoreError(f"PLACEMINE_DB={env}: no such database")
        return Path(env)
    work = Path(work_dir) if work_dir is not None else demo_dir(cfg)
    work.mkdir(parents=True, exist_ok=True)
    db = work / "placemine.duckdb"
    done = work / ".indexed"
    if db.is_file() and done.is_file():
        return db
    import fcntl

    # two notebooks started together: one builds the shared collection, the other waits
    with open(work / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.is_file():
            photos = work / "photos"
            if not (photos / "ground_truth.json").is_file():
                make_demo_photos(photos, cfg, workers)
            index_photos(photos, db, workers)
            make_timelapses(db, work / "timelapses")
            done.write_text("ok\n")
    return db


def ground_truth(db_path: str | os.PathLike) -> dict | None:
    """The synthetic collection's ``ground_truth.json`` beside the database, if there is one."""
    import json

    p = Path(db_path).parent / "photos" / "ground_truth.json"
    return json.loads(p.read_text()) if p.is_file() else None
