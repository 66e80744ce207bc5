"""How every benchmark records what it measured: timings with the load average, cached figures
labelled as such, ratios only of figures measured in the same run.

The machine is shared (2 cores, several jobs), so a wall time means little without the load
it ran under: :func:`timed` records ``os.getloadavg()`` at the start and the end of the block.
A figure this run did not measure (a slow anchor from an earlier run) goes through
:func:`cached` and carries :data:`CACHED_LABEL`; :func:`ratio` refuses it.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

CACHED_LABEL = "cached, other run"
# the one current result of every benchmark (older runs are in git history)
RESULTS = Path(__file__).resolve().parent / "results"


def result_path(name: str) -> Path:
    """Where benchmark ``name`` (a script's path or a bare name) writes its result by default:
    ``bench/results/<stem>.json``."""
    return RESULTS / (Path(name).stem + ".json")


def loadavg() -> list[float]:
    """The 1, 5 and 15-minute load averages, rounded."""
    return [round(x, 2) for x in os.getloadavg()]


@contextmanager
def timed(into: dict, key: str) -> Iterator[dict]:
    """Time the block: ``into[key] = {"seconds", "loadavg_start", "loadavg_end"}``.

    The dict is created at the start (yielded, so the block may add its own counts) and its
    ``seconds`` and ``loadavg_end`` filled in when the block ends, also on an exception.
    """
    rec = {"loadavg_start": loadavg()}
    into[key] = rec
    t0 = time.perf_counter()
    try:
        yield rec
    finally:
        rec["seconds"] = round(time.perf_counter() - t0, 3)
        rec["loadavg_end"] = loadavg()


def run_started() -> dict:
    """The header of a benchmark report: start time, cores, load average at the start."""
    return {"started": time.strftime("%Y-%m-%d %H:%M:%S"), "cores": os.cpu_count(),
            "loadavg_start": loadavg()}


def run_finished(report: dict) -> dict:
    """Stamp the end time and load average on a report from :func:`run_started` (in place)."""
    report["finished"] = time.strftime("%Y-%m-%d %H:%M:%S")
    report["loadavg_end"] = loadavg()
    return report


def close_report(report: dict, out: str | None, work=None, keep: bool = False) -> str:
    """End a benchmark that works in a folder: stamp :func:`run_finished`, record ``work_dir``
    (kept) or delete ``work`` (temporary), print the report as JSON and write it to ``out``.

    Returns
    -------
    str
        The JSON text.
    """
    import shutil

    report["work_dir"] = str(work) if keep else None
    if work is not None and not keep:
        shutil.rmtree(work, ignore_errors=True)
    return write_report(report, out)


def write_report(report: dict, out: str | None) -> str:
    """Stamp :func:`run_finished`, print the report as JSON and write it to ``out`` (if given).

    Returns
    -------
    str
        The JSON text.
    """
    import json

    run_finished(report)
    text = json.dumps(report, indent=2, default=str)
    print(text)
    if out:
        Path(out).write_text(text + "\n")
    return text


def cached(figures: dict, source: str) -> dict:
    """Figures from another run (another day, other photos or other load), labelled so."""
    return {"label": CACHED_LABEL, "source": source, **figures}


def is_cached(figures: dict | None) -> bool:
    return isinstance(figures, dict) and figures.get("label") == CACHED_LABEL


def ratio(a: float | None, b: float | None, ndigits: int = 3, *, a_from: dict | None = None,
          b_from: dict | None = None) -> float | None:
    """``a / b`` rounded, None when either is missing or ``b`` is 0.

    ``a_from`` / ``b_from`` are the dicts the figures came from: a cached one raises, since a
    ratio divides two figures measured in the same run on the same photos.
    """
    if is_cached(a_from) or is_cached(b_from):
        raise ValueError("a ratio divides figures of the same run; one of these is cached")
    if a is None or b is None or not b:
        return None
    return round(float(a) / float(b), ndigits)
