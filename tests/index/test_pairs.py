"""The pruned match graph: symmetrisation, run_retrieve modes, and the CLI commands."""

from __future__ import annotations

import json
import shutil

import numpy as np
from click.testing import CliRunner

from index.pairs import read_candidate_pairs, symmetrize
from index.store import Store
from placemine.cli import cli


def test_symmetrize_keeps_best_score_and_rank():
    a = np.array([1, 2, 1, 3, 2])
    b = np.array([2, 1, 3, 1, 2])
    s = np.array([0.5, 0.9, 0.2, 0.1, 1.0])
    r = np.array([3, 1, 2, 4, 1])
    lo, hi, sc, rk = symmetrize(a, b, s, r)
    assert list(zip(lo.tolist(), hi.tolist(), strict=True)) == [(1, 2), (1, 3)]  # self pair dropped
    np.testing.assert_allclose(sc, [0.9, 0.2])
    assert list(rk) == [1, 2]


def _invoke(args):
    return CliRunner().invoke(cli, args)


def test_cli_errors(tmp_path):
    db = str(tmp_path / "none.duckdb")
    r = _invoke(["extract", "--db", db])
    assert r.exit_code != 0 and "no placemine database" in r.output
    Store(tmp_path / "empty.duckdb").close()
    r = _invoke(["extract", "--db", str(tmp_path / "empty.duckdb")])
    assert r.exit_code != 0 and "no photos" in r.output
    r = _invoke(["vocab", "--db", str(tmp_path / "empty.duckdb")])
    assert r.exit_code != 0 and "no features" in r.output
    r = _invoke(["extract", "--db", str(tmp_path / "empty.duckdb"), "--workers", "0"])
    assert r.exit_code != 0


def test_cli_pipeline_and_modes(synth_small, tmp_path):
    root = tmp_path / "images"
    for sub in ("r0_p0", "r0_p1"):
        (root / sub).mkdir(parents=True)
        for f in sorted((synth_small / "images" / sub).glob("*.jpg"))[:5]:
            shutil.copy(f, root / sub / f.name)
    db = str(tmp_path / "db.duckdb")
    with Store(db) as s:
        from index.ingest import run_ingest

        run_ingest(s, root)
    r = _invoke(["retrieve", "--db", db])
    assert r.exit_code != 0 and "no features" in r.output
    r = _invoke(["extract", "--db", db, "--max-image-size", "480", "--max-features", "1000",
                 "--workers", "1", "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["images"] == 10
    r = _invoke(["retrieve", "--db", db])
    assert r.exit_code != 0 and "no vocabulary" in r.output
    r = _invoke(["vocab", "--db", db, "--words", "128", "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["n_words"] == 128
    r = _invoke(["retrieve", "--db", db, "-k", "3", "--shortlist", "9", "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    with Store(db, read_only=True) as s:
        p = read_candidate_pairs(s)
        im = s.query_df("SELECT image_id, path FROM images")
    lab = {int(i): q.split("/")[0] for i, q in zip(im["image_id"], im["path"], strict=True)}
    assert out["pairs"] == len(p["image_id_a"])
    assert (p["image_id_a"] < p["image_id_b"]).all() and (p["rank"] >= 1).all()
    assert 10 * 3 / 2 <= len(p["image_id_a"]) <= 10 * 3
    same = np.array([lab[a] == lab[b] for a, b in zip(p["image_id_a"], p["image_id_b"], strict=True)])
    assert same[p["rank"] == 1].all()  # every photo's best neighbour shows its place
    assert same.mean() >= 0.75
    r = _invoke(["retrieve", "--db", db, "--mode", "exhaustive", "--json"])
    assert r.exit_code == 0, r.output
    with Store(db, read_only=True) as s:
        p = read_candidate_pairs(s)
    assert len(p["image_id_a"]) == 45
    # exhaustive pairs still carry tf-idf scores: same-place pairs score higher on average
    same = np.array([lab[a] == lab[b] for a, b in zip(p["image_id_a"], p["image_id_b"], strict=True)])
    assert p["score"][same].mean() > p["score"][~same].mean() + 0.05
    assert (p["rank"] >= 1).all()


def test_budget_keeps_best_ranks_first():
    from index.pairs import budget_mask

    score = np.array([0.9, 0.1, 0.5, 0.7, 0.2])
    rank = np.array([1, 1, 2, 3, 2])
    keep = budget_mask(score, rank, n_images=2, max_pairs_per_image=1.5)  # 3 pairs
    assert keep.tolist() == [True, True, True, False, False]  # ranks 1, 1, then the better rank 2
    assert budget_mask(score, rank, 2, None).all()
    assert budget_mask(score, rank, 10, 20.0).all()  # under budget: all kept
