"""bench/distractors.py: which models count as mixing places (#12's real-distractor run)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.distractors import model_report  # noqa: E402

LABELS = {"mixed/a/1.jpg": "castle", "mixed/a/2.jpg": "castle", "mixed/b/1.jpg": "fountain",
          "mixed/g/1.jpg": "geotag_single"}
GPS = {"im2gps3k/p.jpg": (48.8584, 2.2945), "im2gps3k/q.jpg": (48.8600, 2.2950),   # 0.2 km apart
       "im2gps3k/r.jpg": (41.8902, 12.4922)}                                      # Rome


def _report(*models):
    return model_report([{"names": list(m)} for m in models], LABELS, GPS, mix_km=25.0)


def test_one_place_per_model_mixes_nothing():
    r = _report(["mixed/a/1.jpg", "mixed/a/2.jpg"], ["im2gps3k/p.jpg", "im2gps3k/q.jpg"])
    assert r["models_mixing_places"] == 0
    assert r["models_of_im2gps3k_photos_only"] == 1
    assert r["per_place"]["castle"] == {"photos": 2, "models": 1, "registered": 2}
    assert r["registered_labelled"] == 2 and r["registered_im2gps3k"] == 2


def test_two_labels_a_distractor_in_a_place_or_distant_flickr_photos_mix():
    r = _report(["mixed/a/1.jpg", "mixed/b/1.jpg"],         # two labelled places
                ["mixed/a/2.jpg", "im2gps3k/p.jpg"],        # a place and a distractor
                ["im2gps3k/q.jpg", "im2gps3k/r.jpg"],       # Paris and Rome
                ["mixed/g/1.jpg"])                          # a label that is no place
    assert [m["mixes_places"] for m in r["detail"]] == [True, True, True, True]
    assert r["detail"][2]["im2gps3k_spread_km"] > 1000
