"""What one library package needs from another it may not import, wired by the CLI layer.

geoloc depends on index only (tests/test_layering.py), yet two of its inputs are sfm's: the
camera centres of geo-registered reconstructions (positions for photos without GPS) and the
match stage's verdicts (the instance level's verified links). placemine reads them through
sfm's readers and passes them in; geoloc never reads sfm's tables.
"""

from __future__ import annotations

from index.store import Store


def geoloc_inputs(store: Store) -> dict:
    """The keyword arguments geoloc's adapters take from sfm.

    Returns
    -------
    dict
        ``extra_positions``: :func:`sfm.readers.read_camera_geopositions` (empty arrays before
        any model); ``verdicts``: :func:`sfm.readers.read_match_verdicts` (empty before the
        match stage ran).
    """
    from sfm.readers import read_camera_geopositions, read_match_verdicts

    return {"extra_positions": read_camera_geopositions(store), "verdicts": read_match_verdicts(store)}
