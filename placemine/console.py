"""What `placemine index` prints: one short human line per stage.

A stage's full counters (timings of its sub-steps, fractions, sizes) go to ``--json``,
``--verbose`` and the ``runs`` table; the line says what was done, how many, how long.
"""

from __future__ import annotations

from collections.abc import Callable

from placemine.wording import count


def _n(v) -> str:
    """An integer with thousands separators (``1,234``); other values as they are."""
    return f"{v:,}" if isinstance(v, int) and not isinstance(v, bool) else str(v)


def _errors(c: dict) -> str:
    e = int(c.get("errors") or 0) + int(c.get("failed") or 0)
    return f", {count(e, 'error')}" if e else ""


def _ingest(c: dict) -> str:
    s = f"{count(c.get('found', 0), 'photo')} found, {_n(c.get('new_images', 0))} new"
    if c.get("duplicates"):
        s += f", {count(c['duplicates'], 'duplicate file')}"
    if c.get("tagged"):
        s += f", {_n(c['tagged'])} tagged from the CSV"
    if c.get("unreadable_folders"):
        s += f", {count(c['unreadable_folders'], 'unreadable folder')}"
    g = c.get("gps_csv")
    if g:
        s += f", GPS for {_n(g.get('applied', 0))} from the CSV"
        bad = int(g.get("unmatched", 0)) + int(g.get("invalid", 0)) + int(g.get("conflicts", 0))
        if bad:
            s += f" ({count(bad, 'CSV problem')}: `placemine ingest --json` lists them)"
    return s + _errors(c)


def _extract(c: dict) -> str:
    n = int(c.get("images", 0))
    s = f"{count(n, 'photo')}, {count(c.get('features', 0), 'feature')}"
    if n:
        s += f" ({round(c.get('features', 0) / n):,} per photo)"
    if c.get("skipped"):
        s += f", {_n(c['skipped'])} already done"
    return s + _errors(c)


def _vanishing(c: dict) -> str:
    done = f", {_n(c['skipped_done'])} already done" if c.get("skipped_done") else ""
    return (f"{_n(c.get('photos', 0))} photos, {_n(c.get('with_focal', 0))} with a focal length from their "
            f"lines, {_n(c.get('with_vertical', 0))} with their vertical{done}{_errors(c)}")


def _vocab(c: dict) -> str:
    if c.get("reused"):
        s = f"{count(c.get('n_words', 0), 'visual word')} reused"
        if c.get("new_photos"):
            s += f" for {count(c['new_photos'], 'new photo')}"
            if c.get("drift") is not None:
                s += f" (drift {c['drift']:.2f}x, retrain above {c.get('retrain_drift', 1.25):g}x)"
        return s
    return (f"{count(c.get('n_words', 0), 'visual word')} from {count(c.get('n_train', 0), 'descriptor')} "
            f"({c.get('method', '?')} k-means)"
            + (f", rebuilt: {c['retrain_reason']}" if c.get("retrain_reason") else ""))


def _retrieve(c: dict) -> str:
    s = f"{count(c.get('pairs', 0), 'candidate pair')} ({c.get('pairs_per_image', 0):g} per photo"
    return s + (", every pair)" if c.get("mode") == "exhaustive" else ")")


def _match(c: dict) -> str:
    return (f"{_n(c.get('verified', 0))} of {count(c.get('pairs', 0), 'pair')} verified"
            + (f", {_n(c['skipped'])} already matched" if c.get("skipped") else "") + _errors(c))


def _tracks(c: dict) -> str:
    return f"{count(c.get('tracks', 0), 'track')} over {count(c.get('elements', 0), 'observation')}"


def _reconstruct(c: dict) -> str:
    s = (f"{count(c.get('models', 0), 'model')} of {count(c.get('places', 0), 'place')}, "
         f"{count(c.get('registered', 0), 'photo')} registered, {count(c.get('points3d', 0), '3D point')}")
    if c.get("models"):
        s += f", {_n(c.get('geo_registered', 0))} geo-registered"
    return s + _errors(c)


def _describe(c: dict) -> str:
    s = f"{count(c.get('described', 0), 'photo')} described"
    if c.get("skipped"):
        s += f", {_n(c['skipped'])} already done"
    return s + _errors(c)


def _summarize(c: dict) -> str:
    g = c.get("geo_clusters") or {}
    s = (f"{count(c.get('places', 0), 'place')} summarized, {count(c.get('canonical_views', 0), 'canonical view')}, "
         f"GPS clusters {_n(g.get('landmark', 0))} landmark / {_n(g.get('city', 0))} city")
    kept = c.get("places", 0) - c.get("places_done", 0)
    return s + (f", {count(kept, 'place')} unchanged" if kept > 0 else "")


FORMATS: dict[str, Callable[[dict], str]] = {
    "ingest": _ingest, "extract": _extract, "vanishing-points": _vanishing, "vocab": _vocab, "retrieve": _retrieve,
    "match": _match, "tracks": _tracks, "reconstruct": _reconstruct, "summarize": _summarize,
    "describe": _describe}


def format_seconds(s: float) -> str:
    """``0.4 s``, ``12 s``, ``3 min 05 s``, ``1 h 02 min``."""
    if s < 10:
        return f"{s:.1f} s"
    if s < 60:
        return f"{s:.0f} s"
    m, sec = divmod(round(s), 60)
    if m < 60:
        return f"{m} min {sec:02d} s"
    h, m = divmod(m, 60)
    return f"{h} h {m:02d} min"


# The stage name's column in `placemine index`'s lines (the longest common name, 'reconstruct', fits).
STAGE_COLUMN = 12


def stage_line(name: str, counts: dict) -> str:
    """One human line for a finished (or skipped) stage.

    Parameters
    ----------
    name : str
        The stage.
    counts : dict
        What its ``run_<stage>`` returned, plus ``seconds``; ``{"skipped": reason}`` when the
        stage did not run.
    """
    if "skipped" in counts and isinstance(counts["skipped"], str):
        return f"{name:<{STAGE_COLUMN}} skipped: {counts['skipped']}"
    fmt = FORMATS.get(name)
    body = fmt(counts) if fmt else ", ".join(f"{k} {v}" for k, v in counts.items() if k != "seconds")
    secs = counts.get("seconds")
    return f"{name:<{STAGE_COLUMN}} {body}" + (f" ({format_seconds(float(secs))})" if secs is not None else "")


def counter_lines(counts: dict, indent: str = "    ") -> list[str]:
    """Every counter of a stage, ``key: value`` (for ``--verbose``)."""
    return [f"{indent}{k}: {v}" for k, v in counts.items()]
