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


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _module_graph() -> dict[str, set[str]]:
    """Library module -> the library modules it imports, function-level imports included."""
    files = {_module_name(f): f for pkg in OURS for f in (ROOT / pkg).rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for mod, f in files.items():
        deps = set()
        for node in ast.walk(ast.parse(f.read_text(), filename=str(f))):
            if isinstance(node, ast.Import):
                deps |= {a.name for a in node.names if a.name in files}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module in files:
                # `from pkg import module` names a module; `from module import name` the module
                subs = {f"{node.module}.{a.name}" for a in node.names} & files.keys()
                deps |= subs or {node.module}
        graph[mod] = deps - {mod}
    return graph


def test_no_import_circle_between_modules():
    # a circle hidden in function-level imports (index.hamming <-> index.vocab) still means
    # neither module can be read, tested or moved without the other: the shared piece
    # belongs in a module below both
    import networkx as nx

    g = nx.DiGraph([(m, d) for m, deps in _module_graph().items() for d in deps])
    circles = [sorted(c) for c in nx.strongly_connected_components(g) if len(c) > 1]
    assert not circles, f"import circles: {circles}"


def test_the_circle_check_sees_a_circle():
    # the check itself: a function-level import back is a circle (the explorer's pages and
    # plots were one until their shared HTML moved into placemine.explore.html)
    import networkx as nx

    graph = _module_graph()
    assert "placemine.explore.html" in graph["placemine.explore.pages"]
    graph["placemine.explore.html"] = graph["placemine.explore.html"] | {"placemine.explore.pages"}
    g = nx.DiGraph([(m, d) for m, deps in graph.items() for d in deps])
    assert [c for c in nx.strongly_connected_components(g) if len(c) > 1]


MAX_LINES = 700  # issue 37: a library file longer than this holds more than one concern


def test_no_library_file_over_700_lines():
    sizes = {str(f.relative_to(ROOT)): len(f.read_text().splitlines())
             for pkg in sorted(OURS) for f in (ROOT / pkg).rglob("*.py")}
    assert sizes, "no library file found"
    over = {f: n for f, n in sorted(sizes.items()) if n > MAX_LINES}
    assert not over, f"library files over {MAX_LINES} lines (split them by concern): {over}"


COMPLEXITY_BUDGET = 20  # issue 37: C901 (> 10 branches) + PLR0913 (> 6 arguments) in the library


def complexity_findings(root: Path = ROOT) -> list[str]:
    """ruff's C901 and PLR0913 findings in the library, the ``# noqa``'d ones included."""
    import json
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "ruff", "check", "--select", "C901,PLR0913", "--ignore-noqa",
                          "--output-format", "json", "--exit-zero", *sorted(OURS)],
                         cwd=root, capture_output=True, text=True, check=True).stdout
    return sorted(f"{Path(d['filename']).relative_to(root)}:{d['location']['row']}: {d['code']}"
                  for d in json.loads(out))


def test_complexity_findings_stay_within_the_budget():
    # each finding carries a noqa comment saying why (pyproject.toml); the budget keeps new
    # ones from being waved through that way
    found = complexity_findings()
    assert len(found) <= COMPLEXITY_BUDGET, f"{len(found)} C901/PLR0913 findings (budget {COMPLEXITY_BUDGET}):\n" + \
        "\n".join(found)
