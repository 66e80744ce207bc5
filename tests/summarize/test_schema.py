"""The summarize schema: created on first use, a newer one refused by every reader."""

from __future__ import annotations

import pytest

from index.store import SchemaTooNewError, Store
from summarize import schema
from summarize.readers import read_geo_clusters, read_place_summaries, read_view_clusters


def test_ready_creates_the_tables_on_a_writable_store(tmp_path):
    with Store(tmp_path / "a.duckdb") as s:
        assert schema.ready(s)
        assert s.schema_version("summarize") == len(schema.SUMMARIZE_MIGRATIONS)
        assert read_geo_clusters(s) == []


def test_a_read_only_store_without_the_tables_is_not_ready(tmp_path):
    p = tmp_path / "a.duckdb"
    Store(p).close()
    with Store(p, read_only=True) as s:
        assert not schema.ready(s)
        assert read_place_summaries(s) == []


@pytest.mark.parametrize("read_only", [False, True])
def test_every_reader_refuses_a_newer_summarize_schema(tmp_path, read_only):
    p = tmp_path / "a.duckdb"
    with Store(p) as s:
        s.con.execute("INSERT INTO schema_versions (component, version) VALUES ('summarize', 99)")
    with Store(p, read_only=read_only) as s:
        for read in (schema.ready, read_place_summaries, read_geo_clusters, read_view_clusters):
            with pytest.raises(SchemaTooNewError, match="summarize schema v99"):
                read(s)
