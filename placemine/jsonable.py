"""What ``json.dumps`` cannot encode by itself, made encodable: one rule for the CLI's ``--json``
output and the explorer's embedded data."""

from __future__ import annotations

import datetime
from typing import Any

import numpy as np


def json_default(o: Any) -> Any:
    """``default=`` for ``json.dumps``: numpy scalars and arrays as Python numbers and lists,
    dates as ISO 8601, anything else as its ``str``."""
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, datetime.datetime | datetime.date):
        return o.isoformat()
    return str(o)
