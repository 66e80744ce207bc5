"""placemine.pipeline.release_memory: what a finished stage freed leaves the process."""

import numpy as np
import pytest

from placemine.pipeline import _malloc_trim, release_memory


def _rss_mb() -> float:
    psutil = pytest.importorskip("psutil")
    return psutil.Process().memory_info().rss / 1e6


def test_freed_heap_is_returned_to_the_system():
    if _malloc_trim() is None:
        pytest.skip("no glibc malloc_trim here")
    # many small arrays live on the heap (large ones are mmapped and unmapped when freed)
    arrays = [np.ones(2000, np.float64) for _ in range(20_000)]   # 320 MB
    keep = arrays[::50]
    del arrays
    before = _rss_mb()
    release_memory()
    after = _rss_mb()
    assert before - after > 150, (before, after)
    assert all(k.sum() == 2000 for k in keep)    # what is still referenced stays
