"""bench/scale.py: collection shapes, model quality against the ground truth, growth
exponents and per-stage memory (#12's scale benchmark)."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.scale import (  # noqa: E402
    GB,
    collection_shape,
    growth_exponent,
    index_measured,
    make_collection,
    model_quality,
    per_stage_memory,
)


def test_collection_shape_has_one_distractor_per_five_place_photos():
    s = collection_shape(5000, 25)
    assert s["places"] >= 100
    assert s["places"] * s["per_place"] + s["distractors"] == 5000
    assert 4.5 <= s["places"] * s["per_place"] / s["distractors"] <= 5.5
    assert 2 <= s["regions"] <= 60


def test_model_quality_counts_mixing_models_and_missing_places():
    place_of = {f"a/{i}.jpg": "a" for i in range(4)} | {f"b/{i}.jpg": "b" for i in range(4)} | \
               {f"c/{i}.jpg": "c" for i in range(4)} | {"x.jpg": None}
    models = {1: ["a/0.jpg", "a/1.jpg", "a/2.jpg"],          # a: 3 of 4, reconstructed
              2: ["b/0.jpg", "c/0.jpg", "c/1.jpg", "x.jpg"],  # mixes b and c, holds a distractor
              3: ["b/1.jpg"]}                                # b: at best 1 of 4
    q = model_quality(models, place_of)
    assert q["models"] == 3 and q["mixing"] == 1 and q["with_distractors"] == 1
    assert q["places"] == 3 and q["reconstructed"] == 2   # a (3/4) and c (2/4)
    assert q["missing"] == ["b"]
    assert q["registered_share"] == round((3 + 1 + 2) / 12, 4)


def test_growth_exponent_is_one_for_linear_time():
    assert growth_exponent(500, 100.0, 5000, 1000.0) == 1.0
    assert growth_exponent(500, 100.0, 1000, 400.0) == 2.0
    assert growth_exponent(500, 0.0, 1000, 1.0) is None


def test_per_stage_memory_takes_each_stage_its_own_samples():
    samples = [(0.5, 1 * GB, GB // 2), (1.5, 3 * GB, GB), (2.5, 2 * GB, GB)]
    m = per_stage_memory(samples, [("a", 1.0), ("b", 2.0), ("c", 2.2), ("d", 3.0)], 0.0)
    assert m["a"]["peak_pss_gb"] == 1.0 and m["b"]["peak_pss_gb"] == 3.0
    assert m["c"]["peak_pss_gb"] is None          # no sample inside a 0.2 s stage
    assert m["d"]["peak_rss_largest_gb"] == 1.0


@pytest.mark.timeout(240)
def test_index_measured_reports_every_stage_with_its_memory(tmp_path):
    gen = make_collection(tmp_path / "synth", 30, 12, "160x120", seed=3, workers=1)
    r = index_measured(tmp_path / "pm.duckdb", gen / "images", workers=1, every_s=0.05)
    assert r["returncode"] == 0
    assert list(r["stages"])[:6] == ["ingest", "extract", "vanishing-points", "vocab", "retrieve", "match"]
    assert r["peak_pss_gb"] > 0.05 and r["peak_rss_largest_gb"] > 0.05
    assert r["stages"]["match"]["pairs"] > 0
    assert sum(s["seconds"] for s in r["stages"].values()) <= r["seconds"] + 1
