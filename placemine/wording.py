"""How placemine writes numbers for a person: counts with their noun, plain values, distances.

Every line a command prints (and every page the explorer writes) goes through these, so a
count agrees with its noun (``1 model``, ``2 models``), a dict or list never shows as a Python
repr and a float never shows all its digits.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

# Irregular plurals of the nouns placemine counts (anything else takes an "s").
_PLURALS = {"match": "matches", "vertex": "vertices", "query": "queries", "index": "indices",
            "photo taken": "photos taken"}


def plural(noun: str, n: float) -> str:
    """``noun`` for a count of ``n``: as given for 1, its plural otherwise (``0 photos``).

    The last word is inflected (``3D point`` -> ``3D points``, ``verified pair`` -> ``verified
    pairs``), by :data:`_PLURALS` where English is irregular.
    """
    if n == 1:
        return noun
    if noun in _PLURALS:
        return _PLURALS[noun]
    head, _, last = noun.rpartition(" ")
    last = _PLURALS.get(last, last[:-1] + "ies" if last.endswith("y") and last[-2:-1] not in "aeiou"
                        else last + ("es" if last.endswith(("s", "x", "ch", "sh")) else "s"))
    return f"{head} {last}" if head else last


def count(n: float | None, noun: str) -> str:
    """``n`` with thousands separators and its noun agreeing: ``1 model``, ``1,234 photos``."""
    n = 0 if n is None else n
    if isinstance(n, float | np.floating) and float(n).is_integer():
        n = int(n)
    return f"{number(n)} {plural(noun, n)}"


def number(v: float | int | None) -> str:
    """A number as a person reads it: integers with thousands separators, floats to 3
    significant digits (no more than the unit place above 100), None and NaN as ``-``."""
    if v is None:
        return "-"
    if isinstance(v, bool | np.bool_):
        return "yes" if v else "no"
    if isinstance(v, int | np.integer):
        return f"{int(v):,}"
    x = float(v)
    if not math.isfinite(x):
        return "-"
    if x == 0:
        return "0"
    if abs(x) >= 100:
        return f"{x:,.0f}"
    if abs(x) < 0.001:
        return f"{x:.1e}"
    s = f"{x:.3g}"
    return s


def value(v) -> str:
    """Any value a command reports, in words: numbers by :func:`number`, a mapping as
    ``key: value`` pairs split by ``/`` (``E: 32 / H: 24``; a comma could be a thousands
    separator), a list as its items (a long one shortened), strings as they are."""
    if isinstance(v, Mapping):
        return " / ".join(f"{k}: {value(x)}" for k, x in v.items()) or "none"
    if isinstance(v, list | tuple | np.ndarray):
        items = [value(x) for x in list(v)]
        if len(items) > 6:
            items = items[:5] + [f"... {len(items) - 5} more"]
        return ", ".join(items) or "none"
    if v is None or isinstance(v, bool | np.bool_ | int | float | np.integer | np.floating):
        return number(v)
    return str(v)


def distance(dist_km: float | None) -> str:
    """A distance in the unit that reads best: ``10 m``, ``850 m``, ``3.2 km``, ``1,204 km``."""
    if dist_km is None or not math.isfinite(float(dist_km)):
        return "-"
    d = float(dist_km)
    if d < 1:
        return f"{d * 1000:.0f} m"
    if d < 10:
        return f"{d:.1f} km"
    return f"{d:,.0f} km"
