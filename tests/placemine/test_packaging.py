"""The wheel a stranger installs (`pip install .`, not editable) holds every subpackage.

The test builds the wheel from a copy of the sources (so the checkout gets no build/ or
egg-info), installs it with ``--no-deps`` into a fresh venv outside the checkout whose only
other path is this interpreter's site-packages (the dependencies; no network), and runs the
installed ``placemine`` script there: ``--help``, then a tiny ``synth`` + ``index``.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ["placemine", "index", "sfm", "geoloc", "summarize"]


def _has_build_backend() -> bool:
    try:
        import setuptools  # noqa: F401
        import wheel  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> dict:
    if not _has_build_backend():
        pytest.skip("setuptools and wheel are needed to build the wheel offline (the dev extra)")
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in PACKAGES:
        shutil.copytree(ROOT / name, src / name, ignore=ignore)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    dist = tmp / "dist"
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                        "--no-index", "-v", "-w", str(dist), str(src)],
                       capture_output=True, text=True, cwd=tmp)
    assert r.returncode == 0, r.stderr[-2000:]
    build_log = r.stdout + r.stderr
    (whl,) = dist.glob("placemine-*.whl")
    env_dir = tmp / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    site = Path(subprocess.check_output(
        [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], text=True).strip())
    # The dependencies come from this interpreter's site-packages, added as a plain path: its
    # .pth files (an editable placemine among them) are not processed, so only the wheel's
    # placemine can be imported.
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    r = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps",
                        "--no-index", "-q", str(whl)], capture_output=True, text=True, cwd=tmp)
    assert r.returncode == 0, r.stderr[-2000:]
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    return {"tmp": tmp, "whl": whl, "py": py, "bin": env_dir / "bin", "site": site, "env": env,
            "build_log": build_log}


def test_build_prints_no_deprecation(installed):
    """`project.license` as a table printed about 30 setuptools deprecation lines per build
    (`pip install .`, `make demo`): an SPDX string needs setuptools >= 77."""
    log = installed["build_log"]
    assert "Building wheel for placemine" in log  # the backend's output is in the log (-v)
    assert "deprecated" not in log.lower() and "BuildBackendWarning" not in log, log[-3000:]


def _run(inst: dict, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(inst["bin"] / "placemine"), *args], capture_output=True, text=True,
                          cwd=inst["tmp"], env=inst["env"], timeout=600)


def test_wheel_holds_every_subpackage(installed):
    import zipfile

    names = zipfile.ZipFile(installed["whl"]).namelist()
    for pkg_init in ROOT.glob("*/**/__init__.py"):
        rel = pkg_init.relative_to(ROOT).as_posix()
        if rel.split("/")[0] in PACKAGES:
            assert rel in names, f"{rel} missing from the wheel"
    assert "placemine/commands/index.py" in names
    # data files the packages read at run time (the explorer's scripts, styles, basemap)
    for f in [*ROOT.glob("placemine/explore/assets/*"), *ROOT.glob("sfm/data/*.npz")]:
        assert f.relative_to(ROOT).as_posix() in names, f"{f.name} missing from the wheel"
    assert "sfm/data/popup_model.npz" in names  # the pop-up's classifier


def test_installed_cli_runs_outside_the_checkout(installed):
    r = subprocess.run([str(installed["py"]), "-c",
                        "import placemine, placemine.commands, index; "
                        "print(placemine.__file__); print(index.__file__)"],
                       capture_output=True, text=True, cwd=installed["tmp"], env=installed["env"])
    assert r.returncode == 0, r.stderr
    for line in r.stdout.split():
        assert Path(line).is_relative_to(installed["site"]), line  # the wheel's, not the checkout's
    r = _run(installed, "--help")
    assert r.returncode == 0, r.stderr
    assert "index" in r.stdout and "query" in r.stdout


def test_installed_cli_indexes_a_tiny_collection(installed):
    photos = installed["tmp"] / "photos"
    r = _run(installed, "synth", str(photos), "--places", "1", "--per-place", "5", "--size", "320x240",
             "--seed", "3", "--workers", "1")
    assert r.returncode == 0, r.stderr
    db = installed["tmp"] / "tiny.duckdb"
    r = _run(installed, "index", str(photos), "--db", str(db), "--workers", "1", "--json")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["ingest"]["new_images"] == 5
    assert report["match"]["verified"] >= 4
    r = _run(installed, "stats", "--db", str(db), "--json")
    assert r.returncode == 0, r.stderr
