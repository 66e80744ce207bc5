"""Structure from motion over the pruned match graph.

Stages (each a ``run_<stage>(store, cfg)`` adapter recording a ``runs`` row):
:func:`sfm.match.run_match` (matching + RANSAC verification -> ``matches``),
:func:`sfm.tracks.run_tracks` (union-find -> ``tracks``),
:func:`sfm.reconstruct.run_reconstruct` (components, one pycolmap model per place,
geo-registration -> ``reconstructions``, ``cameras``, ``image_poses``, ``points3d``,
``observations``). Readers for other packages live here.
"""

from __future__ import annotations

from sfm.readers import (
    read_camera_geopositions,
    read_components,
    read_observations,
    read_photo_model,
    read_point_tracks,
    read_poses,
    stats,
)

__all__ = ["read_camera_geopositions", "read_components", "read_observations", "read_photo_model", "read_point_tracks", "read_poses", "stats", "run_match",
           "run_tracks", "run_reconstruct", "localize", "track_length_histogram"]


def __getattr__(name):
    # Lazy, so `import sfm` stays cheap (pycolmap loads only when a stage runs).
    lazy = {"run_match": ("sfm.match", "run_match"), "run_tracks": ("sfm.tracks", "run_tracks"),
            "run_reconstruct": ("sfm.reconstruct", "run_reconstruct"),
            "MatchConfig": ("sfm.match", "MatchConfig"), "TrackConfig": ("sfm.tracks", "TrackConfig"),
            "ReconstructConfig": ("sfm.reconstruct", "ReconstructConfig"),
            "track_length_histogram": ("sfm.tracks", "track_length_histogram"),
            "localize": ("sfm.localize", "localize")}
    if name in lazy:
        import importlib

        mod, attr = lazy[name]
        return getattr(importlib.import_module(mod), attr)
    raise AttributeError(f"module 'sfm' has no attribute {name!r}")
