"""`placemine similar`: ranked collection photos per query photo, JSON lines, self left out."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from index.features import ExtractConfig, run_extract
from index.ingest import run_ingest
from index.pairs import PairsConfig, run_retrieve
from index.retrieval import RetrieveConfig
from index.search import SimilarPhotos
from index.store import Store
from index.vocab import run_vocab
from index.vocab_settings import VocabConfig
from tests.conftest import hold_out_one_per_place


@pytest.fixture(scope="module")
def collection(synth_small, tmp_path_factory):
    """synth_small minus one held-out photo per place, indexed up to retrieval."""
    src = synth_small / "images"
    work = tmp_path_factory.mktemp("similar")
    root = work / "images"
    held = hold_out_one_per_place(src, root)
    db = work / "db.duckdb"
    with Store(db) as store:
        run_ingest(store, root)
        run_extract(store, ExtractConfig(max_image_size=480, max_features=1500), workers=1, progress=False)
        run_vocab(store, VocabConfig(n_words=256))
        run_retrieve(store, PairsConfig(k=5, retrieval=RetrieveConfig(shortlist=30)), progress=False)
    return db, root, held


def _run(*args):
    return subprocess.run([sys.executable, "-m", "placemine", "similar", *map(str, args)],
                          capture_output=True, text=True)


def test_similar_json_lines_per_photo(collection):
    db, root, held = collection
    inside = sorted((root / "r0_p0").glob("*.jpg"))[0]
    queries = [*held.values(), inside]
    r = _run(*queries, "--db", db, "-k", "4", "--json")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert len(lines) == len(queries)  # one JSON object per line, in the order given
    docs = [json.loads(ln) for ln in lines]
    for doc, q in zip(docs, queries, strict=True):
        assert set(doc) == {"query", "similar"} and doc["query"] == str(q)
        assert len(doc["similar"]) == 4
        assert all(set(s) == {"path", "score"} for s in doc["similar"])
        scores = [s["score"] for s in doc["similar"]]
        assert scores == sorted(scores, reverse=True)  # best first
    for doc, place in zip(docs[:-1], held, strict=True):
        # paths as images.path (relative to the ingested root), the held-out photo's place first
        assert [s["path"].split("/")[0] for s in doc["similar"]] == [place] * 4
    own = docs[-1]["similar"]
    assert str(inside.relative_to(root)) not in [s["path"] for s in own]  # itself left out
    assert all(s["path"].startswith("r0_p0/") for s in own)


def test_similar_leaves_out_a_copy_by_content(collection, tmp_path):
    db, root, _ = collection
    inside = sorted((root / "r0_p1").glob("*.jpg"))[2]
    copy = tmp_path / "renamed.jpg"
    shutil.copy(inside, copy)  # same bytes, another name: still the same photo
    with Store(db, read_only=True) as store:
        hits = SimilarPhotos(store).query(copy, k=50)
    assert str(inside.relative_to(root)) not in [h["path"] for h in hits]
    assert len(hits) == len({h["image_id"] for h in hits})


def test_similar_bad_photos_reported_batch_goes_on(collection, tmp_path):
    db, _, held = collection
    tiny = tmp_path / "tiny.png"
    Image.new("RGB", (1, 1)).save(tiny)
    bad = tmp_path / "bad.jpg"
    bad.write_text("not a photo")
    good = next(iter(held.values()))
    r = _run(tiny, bad, tmp_path / "none.jpg", good, "--db", db, "--json")
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert "too small" in r.stderr and "not an image" in r.stderr and "no such photo" in r.stderr
    lines = r.stdout.strip().splitlines()
    assert len(lines) == 1 and json.loads(lines[0])["query"] == str(good)
    r = _run(good, "--db", db)
    out = r.stdout.splitlines()
    assert r.returncode == 0 and out[0] == str(good) and len(out) > 5 and out[1].startswith("  ")


def test_similar_needs_an_index(tmp_path):
    db = tmp_path / "empty.duckdb"
    Store(db).close()
    r = _run(tmp_path / "x.jpg", "--db", db)
    assert r.returncode == 1 and "no features" in r.stderr and "Traceback" not in r.stderr


@pytest.fixture(scope="module")
def small(synth_small, tmp_path_factory):
    """synth_small minus one held-out photo per place, only extracted: as `placemine index`
    leaves a collection of at most 41 photos, without a vocabulary."""
    work = tmp_path_factory.mktemp("similar_small")
    root = work / "images"
    held = hold_out_one_per_place(synth_small / "images", root)
    db = work / "db.duckdb"
    with Store(db) as store:
        run_ingest(store, root)
        run_extract(store, ExtractConfig(max_image_size=480, max_features=1500), workers=1, progress=False)
    return db, root, held


def test_similar_scores_every_photo_of_a_collection_without_vocabulary(small, tmp_path):
    """The JSON-lines contract of a vocabulary's collection (it said "no vocabulary")."""
    db, root, held = small
    inside = sorted((root / "r0_p0").glob("*.jpg"))[0]
    noise = tmp_path / "noise.jpg"
    Image.frombytes("RGB", (640, 480), np.random.default_rng(0).integers(0, 256, 640 * 480 * 3, np.uint8)
                    .tobytes()).save(noise)
    queries = [*held.values(), inside, noise]
    r = _run(*queries, "--db", db, "-k", "4", "--json")
    assert r.returncode == 0, r.stderr
    docs = [json.loads(ln) for ln in r.stdout.strip().splitlines()]
    assert [d["query"] for d in docs] == list(map(str, queries))
    for doc in docs:
        assert set(doc) == {"query", "similar"}
        assert all(set(s) == {"path", "score"} for s in doc["similar"])
        scores = [s["score"] for s in doc["similar"]]
        assert scores == sorted(scores, reverse=True) and all(0 <= v <= 1 for v in scores)
    for doc, place in zip(docs[:2], held, strict=True):
        # the held-out photo's place first, scored by matching features
        assert [s["path"].split("/")[0] for s in doc["similar"]] == [place] * 4
        assert min(s["score"] for s in doc["similar"]) > 0.02
    own = docs[2]["similar"]
    assert str(inside.relative_to(root)) not in [s["path"] for s in own]  # itself left out
    assert all(s["path"].startswith("r0_p0/") for s in own)
    # noise shares a stray ratio-test match at most, never a spatially consistent set
    assert all(s["score"] < 0.01 for s in docs[3]["similar"])


def test_a_large_collection_without_vocabulary_is_told_to_index(small, monkeypatch):
    import index.search

    db, _, held = small
    monkeypatch.setattr(index.search, "SMALL_COLLECTION_PHOTOS", 3)
    with Store(db, read_only=True) as store, pytest.raises(LookupError, match="no vocabulary"):
        SimilarPhotos(store)
