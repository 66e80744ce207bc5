"""Imports flow one way: index <- sfm, geoloc <- summarize <- placemine (DESIGN.md)."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OURS = {"index", "sfm", "geoloc", "summarize", "placemine"}
ALLOWED = {
    "index": {"index"},
    "sfm": {"index", "sfm"},
    "geoloc": {"index", "geoloc"},
    "summarize": {"index", "sfm", "geoloc", "summarize"},
    "placemine": OURS,
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out & OURS


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_imports_flow_one_way(package):
    bad = {}
    for f in sorted((ROOT / package).rglob("*.py")):
        wrong = _imports(f) - ALLOWED[package]
        if wrong:
            bad[str(f.relative_to(ROOT))] = sorted(wrong)
    assert not bad, f"{package} imports what it may not: {bad}"


def test_pycolmap_only_in_the_sfm_adapter_and_index_features():
    # DESIGN.md: every pycolmap call of sfm lives behind one adapter module (sfm/colmap.py);
    # index may use pycolmap's SIFT as one of its extractors.
    users = set()
    for pkg in ("sfm", "geoloc", "summarize", "placemine"):
        for f in (ROOT / pkg).rglob("*.py"):
            tree = ast.parse(f.read_text())
            for node in ast.walk(tree):
                names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                         else [node.module] if isinstance(node, ast.ImportFrom) and node.module else [])
                if any(n and n.split(".")[0] == "pycolmap" for n in names):
                    users.add(str(f.relative_to(ROOT)))
    assert users <= {"sfm/colmap.py"}, users
