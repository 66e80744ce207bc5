"""What a person reads: counts agree with their noun, values are words, not Python reprs."""

from __future__ import annotations

import re

from placemine.console import stage_line
from placemine.stats import format_stats
from placemine.wording import count, distance, number, plural, value


def test_counts_agree_with_their_noun():
    assert count(1, "model") == "1 model" and count(2, "model") == "2 models"
    assert count(0, "photo") == "0 photos" and count(1234, "photo") == "1,234 photos"
    assert count(1, "3D point") == "1 3D point" and count(3, "3D point") == "3 3D points"
    assert plural("match", 2) == "matches" and plural("query", 2) == "queries"
    assert plural("verified pair", 5) == "verified pairs" and plural("inlier", 1) == "inlier"


def test_values_are_words():
    assert value({"E": 246, "H": 24}) == "E: 246 / H: 24"
    assert value(["/a/photos"]) == "/a/photos"
    assert value(0.3892211092838989) == "0.389" and number(32480.0) == "32,480"
    assert value(list(range(20))).endswith("... 15 more")
    assert number(None) == "-" and number(float("nan")) == "-"
    assert distance(0.01) == "10 m" and distance(3.25) == "3.2 km" and distance(1204.4) == "1,204 km"


def test_stage_lines_use_singulars():
    line = stage_line("reconstruct", {"models": 1, "places": 1, "registered": 1, "points3d": 1,
                                      "geo_registered": 1, "seconds": 1.0})
    assert "1 model of 1 place, 1 photo registered, 1 3D point" in line
    assert "1 photo, 1 feature" in stage_line("extract", {"images": 1, "features": 1})
    assert "1 error" in stage_line("match", {"verified": 0, "pairs": 1, "errors": 1}) \
        and "1 errors" not in stage_line("match", {"verified": 0, "pairs": 1, "errors": 1})


def test_stats_text_has_no_python_reprs_or_raw_floats():
    st = {"db": "x.duckdb", "tables": {"images": 1}, "ingest_error_count": 0, "ingest_errors": [],
          "sfm": {"verified_by_model": {"E": 246}, "tracks_length_2_fraction": 0.49196217494089833,
                  "track_length_histogram": {2: 2081, 3: 878}},
          "runs": [{"run_id": 8, "stage": "ingest", "status": "ok", "seconds": 1.234,
                    "counts": {"root": ["/data/photos"], "images_per_s": 11.538461538,
                               "geo_clusters": {"landmark": 2}}}]}
    text = format_stats(st)
    assert "{" not in text and "[" not in text and "'" not in text, text
    assert not re.search(r"\d\.\d{4,}", text), text  # no float with all its digits
    assert "E: 246" in text and "0.492" in text and "2: 2,081 / 3: 878" in text
    # "#N" is a rank wherever placemine prints one: a run is "run 8"
    assert "run 8" in text and "#8" not in text


def test_summarize_text_singulars():
    from placemine.commands.summarize import _text

    r = {"run": {"places": 1, "photos_in_places": 1, "places_done": 1, "places_kept": 0, "canonical_views": 1,
                 "geo_clusters": {"landmark": 1, "city": 1}, "seconds": 0.1},
         "places": [{"rank": 1, "component_id": 7, "n_photos": 3, "n_days": 1, "n_cameras": 1, "n_sessions": 1,
                     "lat_deg": None, "lon_deg": None, "location_source": None, "tags": [],
                     "canonical_views": [{"rank": 1, "path": "a.jpg", "cluster_size": 1}]}],
         "show": 20}
    out = _text(r)
    assert "summarized 1 place (1 photo," in out and "1 canonical view;" in out
    assert "1 day, 1 camera, 1 session" in out and "(1 photo)" in out
    assert not re.search(r"\b1 (places|photos|days|cameras|sessions|views)\b", out), out


def test_export_text_says_what_was_written_where():
    from placemine.commands.explore import _export_text

    out = _export_text({"frame": "model", "ply": ["/o/ply/1.ply"], "colmap": ["/o/c/1", "/o/c/2"],
                        "geojson": "/o/g.json", "geojson_features": {"exif": 16, "model_footprints": 1}},
                       {"ply": "/o/ply", "colmap": "/o/c"})
    assert "ply: 1 PLY file in /o/ply" in out and "colmap: 2 COLMAP models in /o/c" in out
    assert "geojson: /o/g.json (exif: 16 / model footprints: 1)" in out
    assert "[" not in out and "{" not in out
