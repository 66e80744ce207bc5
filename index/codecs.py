"""The array codecs and SQL helpers of the store: pure functions, no connection.

Arrays are BLOBs whose dtype and shape the schema's comments give; ids go into SQL as
parameters (:func:`where_id`, :func:`where_in`), never joined into the string. Configs are
recorded in ``runs`` as their JSON dict and a short stable hash.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import asdict, is_dataclass
from typing import Any

import numpy as np


def encode_array(a: np.ndarray, dtype: Any, tail_shape: Sequence[int] = ()) -> bytes:
    """Encode an array as a BLOB after checking its dtype and trailing shape.

    Parameters
    ----------
    a : ndarray
        Array of shape ``(N, *tail_shape)``.
    dtype : numpy dtype
        The dtype the column holds; ``a`` must already have it (no silent casts).
    tail_shape : sequence of int
        Shape of one row; ``()`` for a flat vector.

    Returns
    -------
    bytes
        C-order little-endian bytes.
    """
    dt = np.dtype(dtype)
    if a.dtype != dt:
        raise ValueError(f"array has dtype {a.dtype}, column holds {dt}")
    if tuple(a.shape[1:]) != tuple(tail_shape) or a.ndim != 1 + len(tail_shape):
        raise ValueError(f"array has shape {a.shape}, column holds (N, {', '.join(map(str, tail_shape))})")
    return np.ascontiguousarray(a, dtype=dt.newbyteorder("<")).tobytes()


def decode_array(blob: bytes | bytearray | memoryview | None, dtype: Any,
                 tail_shape: Sequence[int] = ()) -> np.ndarray:
    """Decode a BLOB written by :func:`encode_array`.

    Returns
    -------
    ndarray
        Shape ``(N, *tail_shape)``, the given dtype (a fresh, writable copy).
    """
    dt = np.dtype(dtype)
    if blob is None:
        return np.zeros((0, *tail_shape), dtype=dt)
    buf = bytes(blob)
    row = int(np.prod(tail_shape, dtype=np.int64)) if tail_shape else 1
    if row == 0 or len(buf) % (dt.itemsize * row):
        raise ValueError(f"BLOB of {len(buf)} bytes is not a whole number of {dt}{tuple(tail_shape)} rows")
    a = np.frombuffer(buf, dtype=dt.newbyteorder("<")).astype(dt, copy=True)
    return a.reshape((-1, *tail_shape))


# --- SQL parameters ----------------------------------------------------------------------------


def where_id(sql: str, column: str, value: int | None) -> tuple[str, list]:
    """``sql`` narrowed to ``column = value`` when a value is given, and its parameters.

    Ids are parameters, never joined into the SQL string.

    Returns
    -------
    (str, list)
        The SQL (``sql`` itself when ``value`` is None) and the parameters to execute it with.
    """
    if value is None:
        return sql, []
    return sql + f" WHERE {column} = ?", [int(value)]


def where_in(sql: str, column: str, values) -> tuple[str, list]:
    """``sql`` narrowed to rows whose ``column`` is one of ``values`` (an iterable of ints)
    when given, and its parameters (one list parameter, never an ``IN (...)`` string)."""
    if values is None:
        return sql, []
    return sql + f" WHERE {column} IN (SELECT unnest(?::INTEGER[]))", [[int(v) for v in values]]


# --- runs --------------------------------------------------------------------------------------


def config_dict(cfg: Any) -> dict:
    """A JSON-ready dict of a config dataclass (or dict)."""
    if cfg is None:
        return {}
    if is_dataclass(cfg):
        return asdict(cfg)
    return dict(cfg)


def config_hash(cfg: Any) -> str:
    """A short stable hash of a config: same settings, same hash."""
    blob = json.dumps(config_dict(cfg), sort_keys=True, default=str).encode()
    return hashlib.blake2b(blob, digest_size=8).hexdigest()
