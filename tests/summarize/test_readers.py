"""summarize's readers: canonical views and whether summaries exist."""

from __future__ import annotations

from index.store import Store
from summarize import readers as R
from summarize.schema import ensure


def test_canonical_views_and_has_summaries(tmp_path):
    with Store(tmp_path / "r.duckdb") as s:
        assert not R.has_summaries(s) and len(R.read_canonical_views(s)["image_id"]) == 0
        ensure(s)
        s.con.execute("INSERT INTO canonical_views (component_id, rank, image_id, cluster_size, gain) VALUES "
                      "(1, 2, 30, 4, 0.25), (1, 1, 31, 6, 0.5), (0, 1, 5, 9, 1.0)")
        assert R.has_summaries(s)
        v = R.read_canonical_views(s)
        assert list(zip(v["component_id"].tolist(), v["rank"].tolist(), v["image_id"].tolist(), strict=True)) == [
            (0, 1, 5), (1, 1, 31), (1, 2, 30)]
        assert v["cluster_size"].tolist() == [9, 6, 4] and v["gain"].tolist() == [1.0, 0.5, 0.25]
