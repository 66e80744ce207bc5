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


def _repeats(mod: str, tree: ast.AST, names: set[str]) -> set[tuple[str, str, str]]:
    """``(module, function, parameter)`` of each parameter of ``tree`` named in ``names`` with a
    default other than None (positional or keyword-only)."""
    found = set()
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


def repeated_defaults() -> set[tuple[str, str, str]]:
    fields = config_fields()
    found = set()
    for pkg, mod, tree in _files():
        found |= _repeats(mod, tree, set().union(*(fields[p] for p in ALLOWED[pkg])))
    return found


def test_no_function_repeats_a_config_default():
    found = sorted(repeated_defaults())
    assert not found, ("parameters named like a config field with a default of their own (take the config "
                       f"object, or no default): {found}")


def test_the_check_sees_a_repeated_default():
    # the check itself: parameters repeating VocabConfig's n_iter (positional or keyword-only)
    # are found, ones without a default or defaulting to None are not
    names = config_fields()["index"]
    assert {"n_iter", "seed", "max_train"} <= names
    tree = ast.parse("def f(x, n_iter=10, seed=None, *, max_train, k_means=3):\n    pass\n"
                     "def g(*, n_iter=20):\n    pass\n")
    assert _repeats("m", tree, names) == {("m", "f", "n_iter"), ("m", "g", "n_iter")}
