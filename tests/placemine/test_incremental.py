"""Incremental reruns of `placemine index` (issue 12): an unchanged rerun does nothing, adding
photos does only their work, and the places come out as indexing everything from scratch."""

from __future__ import annotations

import shutil

import pytest

from index.pairs import PairsConfig
from index.store import Store
from index.vocab_settings import VocabConfig
from placemine.pipeline import run_pipeline

SKIP = {"summarize", "describe"}  # their own reruns are tested with their packages


@pytest.fixture(scope="module")
def collection(tmp_path_factory):
    """3 places x 10 photos + 2 distractors at 320x240; one photo of places 0 and 1 held back."""
    from placemine.synth.generate import SynthConfig, generate

    root = tmp_path_factory.mktemp("incr")
    generate(root / "gen", SynthConfig(places=3, per_place=10, distractors=2, width=320, height=240, seed=4),
             workers=1)
    photos, held = root / "photos", root / "held"
    shutil.copytree(root / "gen" / "images", photos)
    dirs = sorted(d for d in photos.iterdir() if d.is_dir() and d.name != "distractors")
    assert len(dirs) == 3
    for d in dirs[:2]:
        f = sorted(d.glob("*.jpg"))[-1]
        (held / d.name).mkdir(parents=True)
        shutil.move(str(f), str(held / d.name / f.name))
    return root, photos, held, dirs[2].name


def _index(db, photos, monkeypatch):
    # the small-collection shortcut (exhaustive pairs, no vocabulary) is off: this is about
    # the vocabulary and retrieval of a grown collection, at a size a test can afford
    monkeypatch.setattr("index.search.SMALL_COLLECTION_PHOTOS", 0)
    configs = {"vocab": VocabConfig(n_words=256), "retrieve": PairsConfig(k=8)}
    with Store(db) as store:
        return run_pipeline(store, str(photos), workers=1, skip=SKIP, configs=configs)


def _models(db) -> dict[int, frozenset]:
    with Store(db, read_only=True) as s:
        rows = s.con.execute("SELECT p.reconstruction_id, i.path FROM image_poses p JOIN images i "
                             "USING (image_id)").fetchall()
    out: dict[int, set] = {}
    for rid, path in rows:
        out.setdefault(int(rid), set()).add(path)
    return {k: frozenset(v) for k, v in out.items()}


def _model_rows(db) -> dict[int, tuple]:
    with Store(db, read_only=True) as s:
        return {r[0]: r[1:] for r in s.con.execute(
            "SELECT reconstruction_id, component_id, n_images, n_points3d, mean_reproj_error_px "
            "FROM reconstructions").fetchall()}


def test_rerun_unchanged_then_with_new_photos_matches_scratch(collection, monkeypatch):
    root, photos, held, untouched = collection
    db = root / "incr.duckdb"
    first = _index(db, photos, monkeypatch)
    assert first["vocab"].get("reused") is None and first["reconstruct"]["models"] >= 3
    models0, rows0 = _models(db), _model_rows(db)

    # 1. unchanged: nothing is computed again
    again = _index(db, photos, monkeypatch)
    assert again["ingest"]["new_images"] == 0 and again["extract"]["images"] == 0
    assert again["vocab"]["reused"] is True and again["vocab"]["new_photos"] == 0
    assert again["retrieve"]["queries"] == 0 and again["retrieve"].get("bow_images", 0) == 0
    assert again["match"]["pairs"] == 0
    assert again["reconstruct"]["models"] == 0
    assert again["reconstruct"]["skipped_done"] == again["reconstruct"]["places"]
    assert _models(db) == models0 and _model_rows(db) == rows0

    # 2. two photos added (to places 0 and 1)
    for f in held.rglob("*.jpg"):
        shutil.copy(f, photos / f.parent.name / f.name)
    grown = _index(db, photos, monkeypatch)
    assert grown["ingest"]["new_images"] == 2 and grown["extract"]["images"] == 2
    assert grown["vocab"]["reused"] is True and grown["vocab"]["new_photos"] == 2
    assert grown["vocab"]["drift"] < VocabConfig().retrain_drift
    assert grown["retrieve"]["queries"] == 2 and grown["retrieve"]["queries_skipped"] == 30
    assert grown["retrieve"]["graph_selection"] == "added"

    # the same places as indexing all 32 photos from scratch, each photo in one model at most
    scratch_db = root / "scratch.duckdb"
    scratch = _index(scratch_db, photos, monkeypatch)
    inc, scr = _models(db), _models(scratch_db)
    assert set(inc.values()) == set(scr.values())
    paths = [p for v in inc.values() for p in v]
    assert len(paths) == len(set(paths))
    assert len(inc) >= 3 and sum(len(v) for v in inc.values()) >= 28

    # the work of the rerun is the new photos': their pairs (the budget of 8 per new photo,
    # against 8 per photo from scratch) and the two places they joined
    assert grown["match"]["pairs"] <= 0.1 * scratch["match"]["pairs"]
    assert grown["reconstruct"]["skipped_done"] == grown["reconstruct"]["places"] - 2
    rows = _model_rows(db)
    # the untouched place kept its model row by row (reconstruction id, component id,
    # points); the places that grew kept their reconstruction ids
    kept = [rid for rid, v in models0.items() if all(p.startswith(untouched + "/") for p in v)]
    assert len(kept) == 1 and rows[kept[0]] == rows0[kept[0]] and inc[kept[0]] == models0[kept[0]]
    for rid, v in models0.items():
        if rid not in kept:
            assert rid in inc and v < inc[rid], "a place that grew keeps its reconstruction id"
    for _cid, _n, _pts, err in rows.values():
        assert err < 4.0
