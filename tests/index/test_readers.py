"""index's readers of the store's bookkeeping and of ingest / extract (what `stats` shows)."""

from __future__ import annotations

from index import readers as R
from index.store import Store


def test_counts_errors_and_runs(tmp_path):
    with Store(tmp_path / "r.duckdb") as s:
        assert R.count_images(s) == 0 and R.count_features(s) == 0 and not R.has_bag_of_words(s)
        s.con.execute("INSERT INTO images (image_id, path, root, content_hash, bytes, width, height) VALUES "
                      "(1, 'a.jpg', '/r', 'h1', 10, 4, 3), (2, 'b.jpg', '/r', 'h2', 10, 4, 3)")
        s.con.execute("INSERT INTO features (image_id, n_features, extract_scale, extractor) VALUES (1, 0, 1, 'x')")
        s.con.execute("INSERT INTO ingest_errors (root, path, reason) VALUES ('/r', 'z.jpg', 'truncated'), "
                      "('/r', 'y.jpg', 'not an image')")
        s.con.execute("INSERT INTO feature_errors (image_id, reason) VALUES (2, 'too small')")
        for stage in ("ingest", "extract", "vocab"):
            with s.run(stage, {"k": 1}) as run:
                run.counts["n"] = 3
        assert R.count_images(s) == 2 and R.count_features(s) == 1
        assert R.read_ingest_errors(s) == [{"path": "y.jpg", "reason": "not an image"},
                                           {"path": "z.jpg", "reason": "truncated"}]
        assert R.read_ingest_errors(s, limit=1) == [{"path": "y.jpg", "reason": "not an image"}]
        assert R.read_feature_errors(s) == [{"image_id": 2, "reason": "too small"}]
        runs = R.read_runs(s)
        assert [r["stage"] for r in runs] == ["vocab", "extract", "ingest"]
        assert runs[0]["counts"] == {"n": 3} and runs[0]["status"] == "ok"
        assert [r["stage"] for r in R.read_runs(s, limit=2, newest_first=False)] == ["ingest", "extract"]
        counts = R.row_counts(s)
        assert counts["images"] == 2 and counts["runs"] == 3 and "placemine_meta" not in counts
        assert R.row_counts(s, ("features", "matches")) == {"features": 1}  # matches: no such table
