"""Where the retrieval's re-rank reads a photo's keypoints, words and signatures from.

A :data:`FeatureSource` maps image ids to ``(keypoints, words, signatures)``: the database's
(:func:`store_feature_source`), or a :class:`FeatureArena`, the same arrays in flat files that
worker processes read without opening the database.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Callable, Iterable

import numpy as np

from index.hamming import has_signature_column
from index.store import Store, decode_array

FeatureSource = Callable[[list[int]], dict[int, tuple]]


def store_feature_source(store: Store) -> FeatureSource:
    """Keypoints, words and Hamming signatures (or None) of collection images.

    Read from ``features`` + ``feature_words``; a database of an earlier release opened
    read-only (no ``signatures`` column) gives None signatures.
    """
    sig_col = "w.signatures" if has_signature_column(store) else "NULL::BLOB AS signatures"

    def read(ids: list[int]) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray | None]]:
        from index.features import read_keypoints

        r = store.query_df(
            f"SELECT w.image_id, w.words, {sig_col} FROM feature_words w "
            "WHERE w.image_id IN (SELECT unnest(?::INTEGER[]))", [[int(i) for i in ids]])
        kp = read_keypoints(store, [int(i) for i in r["image_id"]])
        return {int(i): (kp[int(i)], decode_array(w, np.int32), _signatures(g))
                for i, w, g in zip(r["image_id"], r["words"], r["signatures"], strict=True) if int(i) in kp}

    return read


class FeatureArena:
    """Keypoints, words and Hamming signatures of many photos in three flat files, read back
    a photo at a time: a :data:`FeatureSource` that processes other than the database's
    writer can open (DuckDB lets no other process read a database open for writing).

    ``retrieve``'s query workers re-rank against it (:func:`index.pairs.run_retrieve`). A
    read copies the photo's arrays out of the page cache (``os.pread``), so a worker holds
    the photos its retriever keeps, not the files: through memory maps every page a worker
    had touched stayed in its resident set, and over a stage the workers touched most of the
    files (28 bytes per feature: 0.34 GB at 5,000 synthetic photos against 0.07 at 1,000).

    Parameters
    ----------
    folder : path
        Written by :meth:`build`.
    """

    _DTYPES = {"keypoints": (np.float32, 4), "words": (np.int32, 0), "signatures": (np.uint64, 0)}

    def __init__(self, folder: str | os.PathLike):
        self.folder = os.fspath(folder)
        meta = np.load(os.path.join(self.folder, "index.npz"))
        self.image_ids = meta["image_ids"]
        self.offsets = meta["offsets"]
        self.has_signatures = meta["has_signatures"]
        self._pos = {int(i): j for j, i in enumerate(self.image_ids)}
        self._fds: dict[str, int] | None = None

    @classmethod
    def build(cls, folder: str | os.PathLike, source: FeatureSource, image_ids: Iterable[int],
              batch: int = 256) -> FeatureArena:
        """Write the features of ``image_ids`` read from ``source`` (``batch`` photos a read).

        Photos ``source`` does not return are left out (as the source leaves them out).
        """
        folder = os.fspath(folder)
        ids = [int(i) for i in image_ids]
        kept, counts, has_sig = [], [], []
        files = {k: open(os.path.join(folder, k), "wb") for k in cls._DTYPES}  # noqa: SIM115
        try:
            for s in range(0, len(ids), batch):
                got = source(ids[s:s + batch])
                for i in ids[s:s + batch]:
                    v = got.get(i)
                    if v is None:
                        continue
                    kp, words = np.asarray(v[0], np.float32).reshape(-1, 4), np.asarray(v[1], np.int32)
                    sig = v[2] if len(v) > 2 else None
                    ok = sig is not None and len(sig) == len(words)
                    files["keypoints"].write(np.ascontiguousarray(kp).tobytes())
                    files["words"].write(np.ascontiguousarray(words).tobytes())
                    files["signatures"].write(np.ascontiguousarray(sig, np.uint64).tobytes() if ok
                                              else np.zeros(len(words), np.uint64).tobytes())
                    kept.append(i)
                    counts.append(len(words))
                    has_sig.append(ok)
        finally:
            for f in files.values():
                f.close()
        offsets = np.zeros(len(kept) + 1, np.int64)
        np.cumsum(np.asarray(counts, np.int64), out=offsets[1:])
        np.savez(os.path.join(folder, "index.npz"), image_ids=np.asarray(kept, np.int64), offsets=offsets,
                 has_signatures=np.asarray(has_sig, bool))
        return cls(folder)

    def open(self) -> None:
        """Open the three files (done by the first read otherwise)."""
        if self._fds is None:
            self._fds = {k: os.open(os.path.join(self.folder, k), os.O_RDONLY) for k in self._DTYPES}

    def _read(self, kind: str, a: int, b: int) -> np.ndarray:
        """Rows ``a:b`` of one file, copied (read-only)."""
        self.open()
        dt, tail = self._DTYPES[kind]
        width = np.dtype(dt).itemsize * max(tail, 1)
        buf = os.pread(self._fds[kind], (b - a) * width, a * width)
        arr = np.frombuffer(buf, dt)
        return arr.reshape(-1, tail) if tail else arr

    def close(self) -> None:
        for fd in (self._fds or {}).values():
            os.close(fd)
        self._fds = None

    def __del__(self):
        with contextlib.suppress(Exception):
            self.close()

    def __call__(self, ids: list[int]) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray | None]]:
        """``{image_id: (keypoints (N, 4) float32, words (N,) int32, signatures (N,) uint64 or
        None)}`` of the photos held (read-only arrays)."""
        out = {}
        for i in ids:
            j = self._pos.get(int(i))
            if j is None:
                continue
            a, b = int(self.offsets[j]), int(self.offsets[j + 1])
            out[int(i)] = (self._read("keypoints", a, b), self._read("words", a, b),
                           self._read("signatures", a, b) if self.has_signatures[j] else None)
        return out


def _signatures(blob) -> np.ndarray | None:
    # NULL comes back from fetchnumpy as the masked constant (None or NaN elsewhere); without
    # numpy.ma loaded there is none (and `np.ma` would load it: 20-90 ms of a cold query)
    ma = sys.modules.get("numpy.ma")
    if blob is None or (ma is not None and blob is ma.masked) or (isinstance(blob, float) and np.isnan(blob)):
        return None
    return decode_array(blob, np.uint64)
