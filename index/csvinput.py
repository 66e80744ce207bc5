"""Metadata CSVs of a collection (GPS, tags) as plain rows, with file-and-line problems (pure).

A GPS CSV (``path`` or ``file``, ``lat_deg``, ``lon_deg``) fills or overrides EXIF GPS; a tags
CSV (``path`` or ``file``, ``tags``) gives the photos' tags. The parsers here work on the
file's text and return rows plus one ``FILE, line N: ...`` problem per row they ignore; a
file that cannot be read at all is a :class:`CsvError` naming the file and the line. The
resolution of several rows for one photo (the last row wins, a conflict is reported with
every line) is pure as well: :func:`resolve_gps_rows` per path, :func:`resolve_gps_images`
per photo once the store told which paths are one identical file. Only
:func:`read_gps_csv` / :func:`read_tags_csv` read the file; nothing here touches the store.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from collections.abc import Iterable, Mapping


class CsvError(ValueError):
    """A metadata CSV (GPS, tags) that cannot be read at all; the message names the file and
    the line."""


GpsCsvError = CsvError  # the name the GPS reader's callers know


def csv_path(value: str | None) -> str:
    """A CSV path cell as ``images.path`` spells it: forward slashes, no leading ``./``."""
    p = (value or "").strip().replace("\\", "/")
    while p.startswith("./"):
        p = p[2:]
    return p


def decode_csv(data: bytes, name: str, what: str) -> str:
    """The text of a metadata CSV's bytes, or a :class:`CsvError` naming the file and line
    when it is not UTF-8 (UTF-16 from Excel, Latin-1). A UTF-8 byte-order mark is dropped."""
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise CsvError(f"{name}: the {what} is UTF-16 text; save it as UTF-8")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data[:e.start].count(b"\n") + 1
        raise CsvError(f"{name}, line {line}: the {what} is not UTF-8 text "
                       f"(byte 0x{data[e.start]:02x}); save it as UTF-8") from None


def _read_text(path: str | os.PathLike, what: str) -> str:
    name = os.fspath(path)
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as e:
        raise CsvError(f"{name}: cannot read the {what}: {e.strerror or e}") from None
    return decode_csv(data, name, what)


# --- GPS -----------------------------------------------------------------------------------------


def parse_gps_csv(text: str, name: str = "GPS CSV") -> tuple[list[tuple[str, float, float, int]], list[str]]:
    """Rows of a GPS CSV's text and the problems found in it.

    Paths are normalised (``\\`` -> ``/``, leading ``./`` dropped, see :func:`csv_path`) so
    ``./x.jpg`` and ``x.jpg`` are one photo. Coordinates must be finite, in range and not
    (0, 0): receivers without a fix write (0, 0), and EXIF (0, 0) is treated as no position
    for the same reason.

    Parameters
    ----------
    text : str
        The file's text.
    name : str
        The file's name, for the messages.

    Returns
    -------
    rows : list of (relpath, lat_deg, lon_deg, line)
        ``line`` is the 1-based line of the file (the header is line 1).
    problems : list of str
        One ``NAME, line N: ...`` entry per row that was ignored.

    Raises
    ------
    CsvError
        The text is not CSV or lacks the columns.
    """
    rows: list[tuple[str, float, float, int]] = []
    problems: list[str] = []
    reader = csv.DictReader(io.StringIO(text, newline=""))
    try:
        fields = reader.fieldnames
        if not fields:
            raise CsvError(f"{name}, line 1: the GPS CSV is empty (it needs a header line "
                           "path,lat_deg,lon_deg)")
        cols = {c.strip().lower(): c for c in fields if c is not None}
        pcol = cols.get("path") or cols.get("file")
        lat_c, lon_c = cols.get("lat_deg"), cols.get("lon_deg")
        if not (pcol and lat_c and lon_c):
            missing = [c for c, have in (("path (or file)", pcol), ("lat_deg", lat_c),
                                         ("lon_deg", lon_c)) if not have]
            raise CsvError(f"{name}, line 1: the GPS CSV lacks column {', '.join(missing)} "
                           f"(it has {', '.join(fields)})")
        for r in reader:
            i = reader.line_num
            p = csv_path(r.get(pcol))
            if not p:
                problems.append(f"{name}, line {i}: empty path")
                continue
            try:
                lat, lon = float(r[lat_c]), float(r[lon_c])
                ok = (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90
                      and -180 <= lon <= 180)
            except (TypeError, ValueError):
                ok = False
            if not ok:
                problems.append(f"{name}, line {i}: invalid coordinates ({r.get(lat_c)!r}, "
                                f"{r.get(lon_c)!r}) for {p}")
                continue
            if lat == 0 and lon == 0:
                problems.append(f"{name}, line {i}: invalid coordinates (0, 0) for {p} (the "
                                "position of a receiver without a fix)")
                continue
            rows.append((p, lat, lon, i))
    except csv.Error as e:
        # the DictReader's own line_num is still the last good record's: the csv reader's names
        # the line that failed
        raise CsvError(f"{name}, line {reader.reader.line_num}: not a valid CSV: {e}") from None
    return rows, problems


def read_gps_csv(path: str | os.PathLike) -> tuple[list[tuple[str, float, float, int]], list[str]]:
    """:func:`parse_gps_csv` of a file.

    Raises
    ------
    CsvError
        The file cannot be read, is not UTF-8 text, is not CSV, or lacks the columns.
    """
    return parse_gps_csv(_read_text(path, "GPS CSV"), os.fspath(path))


def resolve_gps_rows(rows: Iterable[tuple[str, float, float, int]], name: str = "GPS CSV"
                     ) -> tuple[list[tuple[str, float, float, int]], list[str]]:
    """One position per path: the **last row of the file wins**.

    Parameters
    ----------
    rows : iterable of (relpath, lat_deg, lon_deg, line)
        As :func:`parse_gps_csv` returns them (in file order).
    name : str
        The file's name, for the messages.

    Returns
    -------
    last : list of (relpath, lat_deg, lon_deg, line)
        The winning row of every path, in order of the path's first row.
    conflicts : list of str
        One message per path given different positions, naming every line.
    """
    by_path: dict[str, list[tuple[float, float, int]]] = {}
    for p, lat, lon, line in rows:
        by_path.setdefault(p, []).append((lat, lon, line))
    conflicts = []
    for p, hits in by_path.items():
        if len({(la, lo) for la, lo, _ in hits}) > 1:
            conflicts.append(f"{name}: conflicting positions for {p} on lines "
                             f"{', '.join(str(h[2]) for h in hits)}; the last (line {hits[-1][2]}) is used")
    return [(p, h[-1][0], h[-1][1], h[-1][2]) for p, h in by_path.items()], conflicts


def resolve_gps_images(last: Iterable[tuple[str, float, float, int]], image_of_path: Mapping[str, int],
                       name: str = "GPS CSV") -> tuple[dict[int, tuple[float, float]], list[str], list[tuple[str, int]]]:
    """One position per photo when several paths name one identical file.

    Parameters
    ----------
    last : iterable of (relpath, lat_deg, lon_deg, line)
        One row per path (:func:`resolve_gps_rows`).
    image_of_path : mapping relpath -> image_id
        The stored photo at each path (paths of no photo are absent).
    name : str
        The file's name, for the messages.

    Returns
    -------
    positions : dict image_id -> (lat_deg, lon_deg)
        The row of the latest line wins, as for one path.
    conflicts : list of str
        One message per photo whose paths were given different positions (by image_id).
    unmatched : list of (relpath, line)
        Rows that name no photo, by line.
    """
    hits: dict[int, list[tuple[int, str, float, float]]] = {}
    unmatched = []
    for p, lat, lon, line in last:
        iid = image_of_path.get(p)
        if iid is None:
            unmatched.append((p, line))
        else:
            hits.setdefault(int(iid), []).append((line, p, lat, lon))
    positions, conflicts = {}, []
    for iid in sorted(hits):
        h = sorted(hits[iid])
        positions[iid] = (h[-1][2], h[-1][3])
        if len({(la, lo) for _, _, la, lo in h}) > 1:
            conflicts.append(f"{name}: conflicting positions for one photo ({', '.join(x[1] for x in h)}: "
                             f"identical files) on lines {', '.join(str(x[0]) for x in h)}; the last "
                             f"(line {h[-1][0]}) is used")
    unmatched.sort(key=lambda x: x[1])
    return positions, conflicts, unmatched


# --- tags ----------------------------------------------------------------------------------------

_TAG_SPLIT = re.compile(r"[\s,;]+")


def parse_tags(text: str | None) -> list[str]:
    """Tags of one CSV cell: split on spaces, commas or semicolons, lower-cased, deduplicated.

    Flickr's machine tags and multi-word tags arrive already joined (``eiffeltower``), so a
    tag is a token; order of first appearance is kept.
    """
    out: list[str] = []
    for t in _TAG_SPLIT.split((text or "").strip().lower()):
        t = t.strip("\"'#")
        if t and t not in out:
            out.append(t)
    return out


def parse_tags_csv(text: str, name: str = "tags CSV") -> tuple[list[tuple[str, list[str]]], list[str]]:
    """Rows of a tags CSV's text and the problems found in it.

    Returns
    -------
    rows : list of (relpath, tags)
        ``tags`` may be empty (the photo has no tags: its stored tags are cleared).
    problems : list of str
        One line per unusable row.

    Raises
    ------
    CsvError
        The text is not CSV or lacks the columns.
    """
    rows, problems = [], []
    reader = csv.DictReader(io.StringIO(text, newline=""))
    try:
        cols = {c.strip().lower(): c for c in (reader.fieldnames or []) if c is not None}
        pcol = cols.get("path") or cols.get("file")
        tcol = cols.get("tags")
        if not (pcol and tcol):
            raise CsvError(f"{name}, line 1: a tags CSV needs columns path (or file) and tags; "
                           f"it has {', '.join(reader.fieldnames or []) or 'none'}")
        for r in reader:
            i = reader.line_num
            p = csv_path(r.get(pcol))
            if not p:
                problems.append(f"{name}, line {i}: empty path")
                continue
            rows.append((p, parse_tags(r.get(tcol))))
    except csv.Error as e:
        # the DictReader's own line_num is still the last good record's: the csv reader's names
        # the line that failed
        raise CsvError(f"{name}, line {reader.reader.line_num}: not a valid CSV: {e}") from None
    return rows, problems


def read_tags_csv(path: str | os.PathLike) -> tuple[list[tuple[str, list[str]]], list[str]]:
    """:func:`parse_tags_csv` of a file (a :class:`CsvError` when it cannot be read or is not
    UTF-8)."""
    return parse_tags_csv(_read_text(path, "tags CSV"), os.fspath(path))


def tags_by_image(rows: Iterable[tuple[str, list[str]]], image_of_path: Mapping[str, int]
                  ) -> tuple[dict[int, list[str]], list[str]]:
    """The tags of every photo the rows name: a photo stored under several paths (identical
    files) gets the union of their rows' tags, in order of first appearance.

    Returns
    -------
    tagged : dict image_id -> list of str
        A photo named with no tags maps to ``[]`` (its stored tags are cleared).
    unmatched : list of str
        Paths of rows that name no photo, in file order.
    """
    tagged: dict[int, list[str]] = {}
    unmatched = []
    for p, tags in rows:
        iid = image_of_path.get(p)
        if iid is None:
            unmatched.append(p)
            continue
        have = tagged.setdefault(int(iid), [])
        have += [t for t in tags if t not in have]
    return tagged, unmatched
