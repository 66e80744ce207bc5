"""Reading what the ``index`` package wrote (features, candidate pairs, images).

Goes through the index package's ``read_*`` functions where they exist, so sfm never depends
on how index lays out its BLOBs.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from index.store import Store


def read_features(store: Store, image_ids: Iterable[int] | None = None
                  ) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """``{image_id: (keypoints (N, 4) float32, descriptors (N, 128) uint8)}``."""
    from index.features import read_features as _read

    return _read(store, image_ids)


def read_keypoints(store: Store, image_ids: Iterable[int]) -> dict[int, np.ndarray]:
    """``{image_id: keypoints (N, 4) float32}`` without decoding descriptors."""
    from index.features import read_keypoints as _read

    return _read(store, image_ids)


def read_candidate_pairs(store: Store) -> dict[str, np.ndarray]:
    """``image_id_a``, ``image_id_b`` (P,) int64 of the pruned match graph, ordered."""
    from index.pair_store import read_candidate_pairs as _read

    got = _read(store)
    return {"image_id_a": np.asarray(got["image_id_a"], np.int64),
            "image_id_b": np.asarray(got["image_id_b"], np.int64)}


def read_image_table(store: Store, image_ids: Iterable[int] | None = None) -> dict[str, np.ndarray]:
    """Image columns sfm needs, NULLs as NaN: image_id, path, root, width, height, focal_px,
    lat_deg, lon_deg, alt_m, make, model ('' when NULL) (ordered by image_id)."""
    from index.images import read_images

    out = read_images(store, image_ids, ("path", "root", "width", "height", "focal_px", "lat_deg",
                                         "lon_deg", "alt_m", "make", "model"))
    for k in ("make", "model"):
        out[k] = np.array(["" if v is None else v for v in out[k]], dtype=object)
    return out
