"""Fixtures shared by every test package: the real photo sets and small synthetic collections."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data``; tests that need it skip cleanly where it is absent."""
    if not (SHARED_DATA / "INDEX.csv").is_file():
        pytest.skip("../shared/data is absent")
    return SHARED_DATA


def _make_synth(tmp_path_factory, name: str, **kw) -> Path:
    from placemine.synth import SynthConfig, generate

    out = tmp_path_factory.mktemp(name)
    generate(out, SynthConfig(**kw))
    return out


@pytest.fixture(scope="session")
def synth_small(tmp_path_factory) -> Path:
    """A tiny collection: 2 places x 8 photos, 2 distractors, 1 region, 480x360, all with GPS."""
    return _make_synth(tmp_path_factory, "synth_small", places=2, per_place=8, regions=1,
                       distractors=2, width=480, height=360, gps_fraction=1.0, seed=7)


@pytest.fixture(scope="session")
def synth_world(tmp_path_factory) -> Path:
    """A small world for geolocation: 5 regions x 3 places x 6 photos, 320x240."""
    return _make_synth(tmp_path_factory, "synth_world", places=15, per_place=6, regions=5,
                       distractors=0, width=320, height=240, gps_fraction=1.0, seed=11)


def hold_out_one_per_place(src: Path, root: Path) -> dict[str, Path]:
    """Copy a synthetic collection's ``images/<place>/`` folders to ``root`` without each
    folder's first photo; return ``{place: held-out photo}`` (distractors hold none out)."""
    import shutil

    held = {}
    for place_dir in sorted(p for p in src.iterdir() if p.is_dir()):
        files = sorted(place_dir.glob("*.jpg"))
        (root / place_dir.name).mkdir(parents=True)
        for f in files[1:]:
            shutil.copy(f, root / place_dir.name / f.name)
        if place_dir.name != "distractors":
            held[place_dir.name] = files[0]
    return held
