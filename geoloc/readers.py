"""Readers of the tables the ``geoloc`` package owns (``scene_descriptors``, ...), for the
packages above it; :mod:`geoloc.stages` re-exports them.

The geolocation database holds only photos with a position: GPS in ``images`` (EXIF or a GPS
CSV) or, injected by the caller, camera centres of geo-registered reconstructions
(``extra_positions``; geoloc never imports sfm).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from geoloc.descriptors import KINDS
from geoloc.schema import GEOLOC_MIGRATIONS
from geoloc.search import GeoDatabase, build_geo_database, common_image_ids, merge_positions
from index.images import read_images
from index.store import Store, StoreError, decode_array


def has_scene_descriptors(store: Store) -> bool:
    """Whether ``placemine describe`` has stored any scene descriptor (a newer geoloc schema
    is refused)."""
    store.check_schema("geoloc", GEOLOC_MIGRATIONS)
    return store.has_table("scene_descriptors") and store.count("scene_descriptors") > 0


def read_scene_descriptors(store: Store, kinds: Sequence[str],
                           image_ids: Sequence[int] | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The stored descriptors of the images that have every requested kind.

    Returns
    -------
    image_ids : (N,) int64, ascending
    descriptors : dict kind -> (N, dims) float32, rows aligned with ``image_ids``
    """
    store.check_schema("geoloc", GEOLOC_MIGRATIONS)  # a newer geoloc schema is refused
    if not store.has_table("scene_descriptors"):
        raise StoreError(f"{store.path} has no scene descriptors; run `placemine describe` first")
    per_kind = {k: store.query_df("SELECT image_id, dims, vector FROM scene_descriptors WHERE kind = ? "
                                  "ORDER BY image_id", [k]) for k in kinds}
    common = common_image_ids((np.asarray(r["image_id"], np.int64) for r in per_kind.values()), image_ids)
    out = {}
    for k, r in per_kind.items():
        pos = np.searchsorted(np.asarray(r["image_id"], np.int64), common)
        d = KINDS[k]["dims"]
        mat = np.empty((len(common), d), np.float32)
        vecs = r["vector"]
        for row, p in enumerate(pos):
            mat[row] = decode_array(vecs[p], np.float32, (d,))[0]
        out[k] = mat
    return common, out


def read_positions(store: Store, extra_positions: np.ndarray | dict | None = None) -> dict[int, tuple]:
    """Every known photo position: ``image_id -> (lat_deg, lon_deg, source)``.

    Photos with GPS in ``images`` (valid coordinates only) come first; ``extra_positions``
    (camera centres of geo-registered reconstructions, (M, 3) image_id, lat_deg, lon_deg or a
    dict of such arrays) fill in photos without GPS. A photo with neither is absent.
    """
    r = read_images(store, columns=("lat_deg", "lon_deg", "gps_source"), with_gps_only=True)
    return merge_positions(r["image_id"].tolist(), r["lat_deg"].tolist(), r["lon_deg"].tolist(),
                           r["gps_source"].tolist(), extra_positions)


def read_geo_database(store: Store, kinds: Sequence[str],
                      extra_positions: np.ndarray | dict | None = None,
                      exclude_image_ids: Sequence[int] | None = None) -> GeoDatabase:
    """The geolocation database: described photos that have a position.

    Parameters
    ----------
    store : Store
    kinds : descriptor kinds every row must have
    extra_positions : (M, 3) float array or dict, optional (see :func:`read_positions`)
    exclude_image_ids : photos left out (held-out queries)

    Returns
    -------
    GeoDatabase
    """
    pos = read_positions(store, extra_positions)
    ids, desc = read_scene_descriptors(store, kinds)
    return build_geo_database(pos, ids, desc, exclude_image_ids)
