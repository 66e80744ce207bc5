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
        {"seconds": 1807.0, "registered": 57}, "bench/results/anchors_sfm.json")])))
    items = {i["file"]: i for i in summary.collect(since, tmp_path)}
    mixed = items["bench/results/sfm_mixed.json"]
    assert mixed["this_run"] is True
    assert all(h["ratio"] is None and h["anchor"] is None for h in mixed["headlines"])
    assert "cached, other run: 1807.0 s" in mixed["headlines"][0]["note"]
    assert items["bench/results/sfm_strecha.json"]["missing"]

    measured = {"source": "measured in this run", "seconds": 1600.0, "registered": 60,
                "mean_reproj_error_px": 0.39}
    (tmp_path / "sfm_mixed.json").write_text(json.dumps(_mixed(measured)))
    heads = {h["headline"]: h for h in summary.collect(since, tmp_path)[0]["headlines"]}
    assert heads["mixed 226: index time, placemine / pycolmap exhaustive"]["ratio"] == 0.5
    text = summary.render(summary.collect(since, tmp_path))
    assert "800 s vs 1,600 s = 0.5x" in text and "[this make bench]" in text
    # a JSON of a run before this make bench is flagged as such
    assert "[EARLIER RUN" in summary.render(summary.collect(time.time() + 60, tmp_path))


def test_every_benchmark_json_has_headlines_and_no_share_of_a_cached_figure():
    """Each JSON in bench/ is read by a source of summary.py (anchor files aside) without error,
    and a figure of another run is never divided into (summarize_mixed's index time)."""
    assert summary.unlisted() == []
    items = summary.collect()
    for it in items:
        assert "error" not in it, (it["file"], it.get("error"))
    by = {i["file"]: i for i in items}
    for it in items:
        for h in it.get("headlines", []):
            if h["ratio"] is not None:
                assert h["anchor"] is not None and "cached" not in str(h["anchor"]), (it["file"], h)
    summ = by["bench/results/summarize_mixed.json"]
    if not summ.get("missing"):
        note = summ["headlines"][1]["note"]
        assert "no share" in note and "%" not in note


def test_results_live_in_bench_results_one_per_source():
    """Every benchmark result is under bench/results/ (none left at the old bench/<name>.json
    path), each read by exactly one source, and a script's default output is under it."""
    assert summary.stray() == []
    names = [f for f, _, _ in summary.SOURCES]
    assert len(names) == len(set(names))
    assert summary.RESULTS == Path(summary.__file__).resolve().parent / "results"
    assert measure.result_path("/x/bench/scale.py") == measure.RESULTS / "scale.json"
    bench = Path(summary.__file__).resolve().parent
    for script in bench.glob("*.py"):
        text = script.read_text()
        assert 'with_suffix(".json")' not in text and 'with_name("' not in text, script.name


def test_summarize_mixed_shows_the_cached_index_time_without_a_share(tmp_path):
    d = {**measure.run_started(), "entries_per_place": {"a": 1, "b": 2}, "mixing": [], "summarize_seconds": 4.0,
         "summarize_cpu_seconds": 0.5, "index_seconds": 4000.0, "index_report": "report.json",
         "index_share": 0.001}
    (tmp_path / "summarize_mixed.json").write_text(json.dumps(measure.run_finished(d)))
    it = {i["file"]: i for i in summary.collect(None, tmp_path)}["bench/results/summarize_mixed.json"]
    one, secs = it["headlines"]
    assert one["placemine"] == 1 and secs["placemine"] == 4.0 and secs["ratio"] is None
    assert "4000.0 s (cached, other run" in secs["note"] and "0.10%" not in secs["note"]
    text = summary.render([it])
    assert "load average [" in text


def test_older_load_average_keys_are_shown(tmp_path):
    rows = [{"images": 1000, "words_per_image": 10, "query_ms_median": 5.0, "index_gb": 0.1,
             "goal_query_ms": 50}]
    (tmp_path / "retrieval_scale.json").write_text(json.dumps(rows))
    (tmp_path / "sfm_match_speed.json").write_text(json.dumps({
        "pairs": 2, "load_avg_1min_at_start": 1.5, "load_avg_1min_at_end": 2.5,
        "matchers": {"old": {"cpu_s_per_pair": 0.2, "verified": 4}, "ivf": {"cpu_s_per_pair": 0.1, "verified": 5}}}))
    items = {i["file"]: i for i in summary.collect(None, tmp_path)}
    assert items["bench/results/retrieval_scale.json"]["headlines"][0]["ratio"] == 0.1
    ms = items["bench/results/sfm_match_speed.json"]
    assert ms["run"] == {"loadavg_start": 1.5, "loadavg_end": 2.5}
    assert [h["ratio"] for h in ms["headlines"]] == [2.0, 1.25]
    assert "load average 1.50 -> 2.50" in summary.render([ms])
