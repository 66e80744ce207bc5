"""Reconstruct on a grown image graph: stable ids, the untouched place kept as it is, the grown
place continued from its stored model (sfm.reconstruct with ReconstructConfig.extend)."""

from __future__ import annotations

import numpy as np

from sfm.match import MatchConfig, run_match
from sfm.reconstruct import ReconstructConfig, run_reconstruct
from sfm.tracks import run_tracks
from tests.sfm.conftest import build_store


def _poses(store) -> dict[int, set[int]]:
    out: dict[int, set[int]] = {}
    for rid, iid in store.con.execute("SELECT reconstruction_id, image_id FROM image_poses").fetchall():
        out.setdefault(int(rid), set()).add(int(iid))
    return out


def test_a_grown_place_is_continued_and_the_other_kept(tmp_path):
    store, gt = build_store(tmp_path / "g.duckdb", n_places=2, n_images=8, n_points=300)
    late = 8  # the last photo of place 0 arrives later: its pairs are not candidates yet
    pairs = store.con.execute("SELECT * FROM candidate_pairs").fetchall()
    store.con.execute("DELETE FROM candidate_pairs WHERE image_id_a = ? OR image_id_b = ?", [late, late])
    run_match(store, MatchConfig(), workers=1)
    run_tracks(store)
    first = run_reconstruct(store, ReconstructConfig(), workers=1)
    assert first["models"] == 2
    before = _poses(store)
    rows0 = dict((r[0], r[1:]) for r in store.con.execute(
        "SELECT reconstruction_id, component_id, n_points3d FROM reconstructions").fetchall())
    comp0 = dict(store.con.execute("SELECT image_id, component_id FROM image_components").fetchall())
    grown_rid = next(r for r, ids in before.items() if 1 in ids)
    other_rid = next(r for r, ids in before.items() if 9 in ids)
    assert late not in before[grown_rid]

    store.con.execute("DELETE FROM candidate_pairs")
    store.insert_arrow("candidate_pairs", {k: [p[i] for p in pairs] for i, k in enumerate(
        ("image_id_a", "image_id_b", "score", "rank", "source"))})
    m = run_match(store, MatchConfig(), workers=1)
    assert m["pairs"] == 15  # only the late photo's pairs
    run_tracks(store)
    again = run_reconstruct(store, ReconstructConfig(), workers=1)
    after = _poses(store)
    # the grown place: same reconstruction id, the late photo registered, continued from its model
    assert again["models"] == 1 and again["extended"] == 1 and again["skipped_done"] == 1
    assert after[grown_rid] == before[grown_rid] | {late}
    # the untouched place: the same rows, the same ids
    assert after[other_rid] == before[other_rid]
    rows = dict((r[0], r[1:]) for r in store.con.execute(
        "SELECT reconstruction_id, component_id, n_points3d FROM reconstructions").fetchall())
    assert rows[other_rid] == rows0[other_rid] and set(rows) == set(rows0)
    comp = dict(store.con.execute("SELECT image_id, component_id FROM image_components").fetchall())
    assert all(comp[i] == c for i, c in comp0.items() if i != late)  # the late one was a lone photo
    # the continued model is as accurate as a fresh one: centres against the truth
    c = np.array([store.con.execute("SELECT cx, cy, cz FROM image_poses WHERE reconstruction_id = ? AND "
                                    "image_id = ?", [grown_rid, i]).fetchall()[0] for i in sorted(after[grown_rid])])
    from sfm import colmap

    truth = np.array([gt[i]["enu"] for i in sorted(after[grown_rid])])
    s, r, t = colmap.sim3_from_points(c, truth)
    assert np.abs(s * c @ r.T + t - truth).max() < 0.5  # metres
    # and a rerun on this graph does nothing
    assert run_reconstruct(store, ReconstructConfig(), workers=1).get("unchanged") is True
    store.close()
