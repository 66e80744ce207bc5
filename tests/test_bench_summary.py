"""The benchmarks' honesty rules (bench/measure.py, bench/summary.py): no ratio divides by a
figure of another run, and make bench's summary says which run each headline comes from."""

import json
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import measure  # noqa: E402
import summary  # noqa: E402


def test_ratio_refuses_a_cached_figure_and_timed_records_the_load():
    anchor = measure.cached({"seconds": 1807.0}, "issue 4")
    assert anchor["label"] == "cached, other run"
    with pytest.raises(ValueError, match="same run"):
        measure.ratio(792.0, anchor["seconds"], b_from=anchor)
    assert measure.ratio(1.0, 4.0) == 0.25 and measure.ratio(1.0, 0) is None
    rec: dict = {}
    with measure.timed(rec, "x"):
        time.sleep(0.01)
    assert rec["x"]["seconds"] >= 0.01
    assert len(rec["x"]["loadavg_start"]) == 3 and len(rec["x"]["loadavg_end"]) == 3


def _mixed(pycolmap: dict | None, cached: list | None = None) -> dict:
    d = {"photos": 226, "labels": "all", **measure.run_started(),
         "placemine": {"seconds": 800.0, "registered": 150, "models": 20, "models_mixing_places": 0,
                       "mean_reproj_error_px": 0.35}}
    if pycolmap is not None:
        d["pycolmap"] = pycolmap
    if cached is not None:
        d["pycolmap_cached"] = cached
    return measure.run_finished(d)


def test_summary_divides_only_figures_of_one_run(tmp_path):
    since = time.time() - 5
    (tmp_path / "sfm_mixed.json").write_text(json.dumps(_mixed(None, [measure.cached(
        {"seconds": 1807.0, "registered": 57}, "bench/anchors_sfm.json")])))
    items = {i["file"]: i for i in summary.collect(since, tmp_path)}
    mixed = items["bench/sfm_mixed.json"]
    assert mixed["this_run"] is True
    assert all(h["ratio"] is None and h["anchor"] is None for h in mixed["headlines"])
    assert "cached, other run: 1807.0 s" in mixed["headlines"][0]["note"]
    assert items["bench/sfm_strecha.json"]["missing"]

    measured = {"source": "measured in this run", "seconds": 1600.0, "registered": 60,
                "mean_reproj_error_px": 0.39}
    (tmp_path / "sfm_mixed.json").write_text(json.dumps(_mixed(measured)))
    heads = {h["headline"]: h for h in summary.collect(since, tmp_path)[0]["headlines"]}
    assert heads["mixed 226: index time, placemine / pycolmap exhaustive"]["ratio"] == 0.5
    text = summary.render(summary.collect(since, tmp_path))
    assert "800 s vs 1,600 s = 0.5x" in text and "[this make bench]" in text
    # a JSON of a run before this make bench is flagged as such
    assert "[EARLIER RUN" in summary.render(summary.collect(time.time() + 60, tmp_path))
