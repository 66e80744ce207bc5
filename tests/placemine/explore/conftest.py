"""A small indexed synthetic collection with hostile file names and EXIF, shared by the explorer,
export and notebook tests (built once per session through the notebooks' own helper)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]
# A file name and an EXIF camera make that would run script if a page pasted them in as HTML.
HOSTILE_NAME = "<img src=x onerror=alert(1)>\"'&.jpg"
HOSTILE_MAKE = "<script>alert('make')</script>"


@pytest.fixture(scope="session")
def artefacts() -> Path:
    """Where tests keep what a person should look at (screenshots): PLACEMINE_TEST_ARTEFACTS or
    build/test-artefacts/explore/ in the repository."""
    base = Path(os.environ.get("PLACEMINE_TEST_ARTEFACTS", ROOT / "build" / "test-artefacts"))
    d = base / "explore"
    d.mkdir(parents=True, exist_ok=True)
    return d


@pytest.fixture(scope="session")
def hostile() -> dict:
    """The hostile strings planted in explore_db."""
    return {"name": HOSTILE_NAME, "make": HOSTILE_MAKE}


def _make_hostile(photos: Path) -> tuple[str, str]:
    """Rename one place photo to HOSTILE_NAME and write HOSTILE_MAKE into another's EXIF."""
    from PIL import Image

    jpgs = sorted(p for p in photos.rglob("*.jpg") if "distractor" not in str(p))
    a, b = jpgs[0], jpgs[1]
    renamed = a.with_name(HOSTILE_NAME)
    a.rename(renamed)
    with Image.open(b) as im:
        exif = im.getexif()
        exif[0x010F] = HOSTILE_MAKE   # Make
        im.load()
        im.save(b, "JPEG", quality=92, exif=exif.tobytes())
    return str(renamed.relative_to(photos)), str(b.relative_to(photos))


@pytest.fixture(scope="session")
def explore_db(tmp_path_factory) -> Path:
    """The indexed database (photos beside it in ``photos/``), read-only for tests."""
    from placemine.explore.demo import DemoConfig, index_photos, make_demo_photos, make_timelapses

    work = tmp_path_factory.mktemp("explore")
    photos = work / "photos"
    make_demo_photos(photos, DemoConfig())
    _make_hostile(photos)
    db = work / "placemine.duckdb"
    index_photos(photos, db)
    make_timelapses(db, work / "timelapses")
    (work / ".indexed").write_text("ok\n")
    return db


@pytest.fixture(scope="session")
def explorer_out(explore_db, tmp_path_factory) -> tuple[Path, dict]:
    """``placemine explore`` of explore_db: (OUT_DIR, its summary)."""
    from index.store import Store
    from placemine.explore import build_explorer

    out = tmp_path_factory.mktemp("explorer")
    with Store(explore_db, read_only=True) as store:
        summary = build_explorer(store, out)
    return out, summary
