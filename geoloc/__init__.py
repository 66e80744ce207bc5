"""geoloc: im2gps-style geolocation from global scene descriptors.

* :mod:`geoloc.descriptors` -- Gist, tiny image, Lab / texton / line histograms (pure).
* :mod:`geoloc.knn` -- multi-descriptor kNN with per-descriptor normalised distances (faiss).
* :mod:`geoloc.geo` -- haversine, spherical mean-shift, probability maps (PNG, GeoJSON).
* :mod:`geoloc.locate` -- 1-NN / kNN mean-shift estimates and the 1-2500 km evaluation.
* :mod:`geoloc.search` -- the geolocation database as arrays, the search of many queries, the
  answer, the hold-out split (pure).
* :mod:`geoloc.readers` -- readers of its tables for other packages: ``read_scene_descriptors``,
  ``read_geo_database``, ``has_scene_descriptors``.
* :mod:`geoloc.stages` -- adapters: ``run_describe``, ``geolocate_photo``, ``run_geoloc_eval``.
* :mod:`geoloc.schema` -- ``GEOLOC_MIGRATIONS`` (``scene_descriptors``, ``scene_descriptor_errors``).

Imports flow one way: geoloc uses ``index`` only; positions from reconstructions are injected
by the caller (``extra_positions``), and so are the match stage's verdicts (``verdicts``):
never read from ``sfm`` here.
"""
