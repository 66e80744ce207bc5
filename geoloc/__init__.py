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

# The smallest radius any location answer states (geolocate, query, geoloc-eval): 10 m, the
# accuracy of a consumer GPS fix. Calibration photos that agree to the metre are still no
# better than their own GPS, so a radius of 1.8 m would promise what the data cannot hold.
# Here, not in geoloc.calibrate, so that a query imports it without cv2.
RADIUS_FLOOR_KM = 0.01
