"""Every default is written once: in its config dataclass (issue 37).

A library function whose parameter is named like a field of a stage's config dataclass and
carries a default of its own repeats that setting, and the two drift apart (``Vocabulary``'s
``n_iter=10`` against ``VocabConfig``'s 20; ``verify_two_view``'s ``min_trials=100`` against
``MatchConfig``'s 25). Such a parameter takes its config object, or has no default and its
caller passes the setting. A ``None`` default ("not given", the function falls back on
something) repeats no value and is not counted. The fields counted are those of the configs a
module may import (its own package and the ones below it, tests/test_layering.py).
"""

from __future__ import annotations

import ast
from pathlib import Path

from tests.test_layering import ALLOWED, OURS

ROOT = Path(__file__).resolve().parents[1]

# Left to do: parameters in files other helpers were editing when this test landed, or had
# just added (module, function, parameter). Remove an entry with its default; one that is gone already
# fails the test, so the list only shrinks.
KNOWN = {
    ('geoloc.geo', 'prior_position', 'seed'),
    ('geoloc.search', 'calibrate_uncertainty', 'seed'),
    ('placemine.explore.browser', '__init__', 'height'),
    ('placemine.explore.browser', '__init__', 'width'),
    ('placemine.explore.plots', 'canonical_views_html', 'max_views'),
    ('placemine.explore.plots', 'geolocation_holdout', 'holdout_fraction'),
    ('placemine.explore.plots', 'geolocation_holdout', 'seed'),
    ('placemine.explore.plots', 'match_graph', 'seed'),
    ('placemine.popup', 'overlay', 'alpha'),
}


def _files():
    for pkg in sorted(OURS):
        for f in sorted((ROOT / pkg).rglob("*.py")):
            yield pkg, ".".join(f.relative_to(ROOT).with_suffix("").parts), ast.parse(f.read_text())


def _is_dataclass(node: ast.ClassDef) -> bool:
    for d in node.decorator_list:
        d = d.func if isinstance(d, ast.Call) else d
        if (isinstance(d, ast.Name) and d.id == "dataclass") or (isinstance(d, ast.Attribute) and d.attr == "dataclass"):
            return True
    return False


def config_fields() -> dict[str, set[str]]:
    """Package -> the field names of its ``*Config`` dataclasses."""
    out: dict[str, set[str]] = {pkg: set() for pkg in OURS}
    for pkg, _, tree in _files():
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef) and node.name.endswith("Config") and _is_dataclass(node):
                out[pkg] |= {s.target.id for s in node.body
                             if isinstance(s, ast.AnnAssign) and isinstance(s.target, ast.Name)}
    return out


def repeated_defaults() -> set[tuple[str, str, str]]:
    fields = config_fields()
    found = set()
    for pkg, mod, tree in _files():
        names = set().union(*(fields[p] for p in ALLOWED[pkg]))
        for node in ast.walk(tree):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            a = node.args
            pos = a.posonlyargs + a.args
            with_default = list(zip(pos[len(pos) - len(a.defaults):], a.defaults, strict=True))
            with_default += [(k, d) for k, d in zip(a.kwonlyargs, a.kw_defaults, strict=True) if d is not None]
            for arg, default in with_default:
                if arg.arg in names and not (isinstance(default, ast.Constant) and default.value is None):
                    found.add((mod, node.name, arg.arg))
    return found


def test_no_function_repeats_a_config_default():
    found = repeated_defaults()
    new = sorted(found - KNOWN)
    assert not new, ("parameters named like a config field with a default of their own (take the config "
                     f"object, or no default): {new}")
    assert not sorted(KNOWN - found), f"fixed already, remove from KNOWN: {sorted(KNOWN - found)}"


def test_the_check_sees_a_repeated_default(tmp_path):
    # the check itself: a parameter repeating VocabConfig's n_iter is found, one without a
    # default or defaulting to None is not
    tree = ast.parse("def f(x, n_iter=10, seed=None, *, max_train):\n    pass\n")
    fn = tree.body[0]
    a = fn.args
    pos = a.posonlyargs + a.args
    named = [arg.arg for arg, d in zip(pos[len(pos) - len(a.defaults):], a.defaults, strict=True)
             if not (isinstance(d, ast.Constant) and d.value is None)]
    assert named == ["n_iter"] and "n_iter" in config_fields()["index"]
