"""`placemine stats`: what the database holds."""

from __future__ import annotations

from index.images import image_counts
from index.readers import (
    read_feature_errors,
    read_ingest_errors,
    read_runs,
    row_counts,
)
from index.store import Store
from placemine.wording import count, value


def collect_stats(store: Store, show_errors: bool = False) -> dict:
    """Counts per table, error lists and the runs recorded.

    Returns
    -------
    dict
        ``{"db", "tables": {name: rows}, "stages": {...}, "images": {...}, "ingest_errors": [...],
        "runs": [...]}`` plus per-package sections where those packages have data. ``stages``
        follows the registry (:mod:`placemine.registry`): per stage, in pipeline order, the
        rows of each table it writes (None: not created yet) and its last run.
    """
    tables = row_counts(store)
    out: dict = {"db": str(store.path), "tables": tables, "stages": stage_stats(store, tables)}
    if "images" in tables:
        out["images"] = image_counts(store)
    lim = None if show_errors else 10
    out["ingest_errors"] = read_ingest_errors(store, lim)
    out["ingest_error_count"] = tables.get("ingest_errors", 0)
    if "feature_errors" in tables:
        out["feature_errors"] = read_feature_errors(store, lim)
    import sfm  # sfm's own summary (track-length histogram, models)

    out["sfm"] = sfm.stats(store)
    out["runs"] = read_runs(store, 20)
    return out


def stage_stats(store: Store, tables: dict[str, int]) -> dict:
    """Per registered stage: ``{"tables": {name: rows or None}, "last_run": {...} or None}``."""
    from placemine.registry import STAGES

    last = {r["stage"]: {k: r[k] for k in ("run_id", "status", "seconds", "started_at")}
            for r in read_runs(store, newest_first=False)}
    return {spec.name: {"tables": {t: tables.get(t) for t in spec.writes}, "last_run": last.get(spec.name)}
            for spec in STAGES}


def _stage_lines(stages: dict) -> list[str]:
    lines = ["stages:"]
    for name, s in stages.items():
        run = s["last_run"]
        status = f"{run['status']} (run {run['run_id']})" if run else "not run"
        rows = ", ".join(f"{t} {n:,}" for t, n in s["tables"].items() if n)
        lines.append(f"  {name:<12} {status:<16} {rows}".rstrip())
    return lines


def format_stats(st: dict) -> str:
    """Human-readable text of :func:`collect_stats`."""
    lines = [f"database {st['db']}", "tables:"]
    for t, n in st["tables"].items():
        lines.append(f"  {t:<24} {n:>10,}")
    lines += _stage_lines(st.get("stages", {}))
    if "images" in st:
        im = st["images"]
        lines.append(f"images: {im['images']:,} ({count(im['paths'], 'path')}), {im['with_gps']:,} with GPS, "
                     f"{im['with_focal']:,} with focal length, {im['with_time']:,} with time")
    if st["ingest_error_count"]:
        lines.append(f"ingest errors: {st['ingest_error_count']:,}")
        lines += [f"  {e['path']}: {e['reason']}" for e in st["ingest_errors"]]
        if len(st["ingest_errors"]) < st["ingest_error_count"]:
            lines.append("  ... (all with --errors)")
    if st.get("feature_errors"):
        lines.append("feature errors:")
        lines += [f"  image {e['image_id']}: {e['reason']}" for e in st["feature_errors"]]
    if "sfm" in st:
        lines.append("sfm:")
        for k, v in st["sfm"].items():
            lines.append(f"  {k}: {value(v)}")
    if st["runs"]:
        lines.append("recent runs:")
        for r in st["runs"][:10]:
            secs = f"{r['seconds']:.1f} s" if r["seconds"] is not None else "-"
            counts = "; ".join(f"{k} {value(v)}" for k, v in r["counts"].items())
            # "run N": an id (a "#N" is a rank wherever placemine prints one)
            lines.append(f"  run {r['run_id']:<4} {r['stage']:<12} {r['status']:<11} {secs:>8}  {counts}")
    return "\n".join(lines)
