"""The CLI layer wires sfm's outputs into geoloc (which may not import sfm)."""

from __future__ import annotations

import numpy as np

from index.store import Store
from placemine.wiring import geoloc_inputs


def test_geoloc_inputs_are_sfms_readers(tmp_path):
    from geoloc.stages import read_instance_links
    from sfm.schema import ensure

    with Store(tmp_path / "w.duckdb") as s:
        empty = geoloc_inputs(s)
        assert len(empty["extra_positions"]["image_id"]) == 0 and len(empty["verdicts"]["verified"]) == 0
        ensure(s)
        s.con.execute("INSERT INTO candidate_pairs (image_id_a, image_id_b, score, rank, source, tfidf, n_inliers, "
                      "n_shared) VALUES (1, 2, 0.5, 1, 'retrieval', 0.1, 5, 0)")
        s.con.execute("INSERT INTO matches (image_id_a, image_id_b, n_putative, n_inliers, verified, model, config) "
                      "VALUES (1, 2, 60, 46, true, 'F', 'UNCALIBRATED')")
        got = geoloc_inputs(s)
        assert got["verdicts"]["n_inliers"].tolist() == [46] and got["verdicts"]["verified"].tolist() == [True]
        # the verified pair is an instance link only through the verdicts passed in
        assert read_instance_links(s, 20) == {}
        links = read_instance_links(s, 20, got["verdicts"])
        assert {k: v[0].tolist() for k, v in links.items()} == {1: [2], 2: [1]}
        assert np.array_equal(got["extra_positions"]["image_id"], np.zeros(0, np.int64))
