"""Each table has one owner, the package whose schema creates it (DESIGN.md).

SQL names a table only in its owner or in a package that imports the owner
(``tests/test_layering.py``): ``sfm`` and ``geoloc`` read ``index``'s tables, ``summarize``
those of ``index``, ``sfm`` and ``geoloc``. ``placemine`` (CLI, explorer, stats, query) writes
no SQL on library tables: it calls the owners' typed readers (``index.readers``,
``sfm.readers``, ``geoloc.readers``, ``summarize.readers``) and never touches ``store.con``.

The tables come from the schema modules themselves (their ``CREATE TABLE`` statements), so a
new table is covered the day its migration is written.
"""

from __future__ import annotations

import ast
import functools
import importlib
import re
from pathlib import Path

import pytest

from tests.test_layering import ALLOWED

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("index", "sfm", "geoloc", "summarize", "placemine")
SCHEMAS = {"index": "INDEX_MIGRATIONS", "sfm": "SFM_MIGRATIONS", "geoloc": "GEOLOC_MIGRATIONS",
           "summarize": "SUMMARIZE_MIGRATIONS"}
_CREATE = re.compile(r"CREATE\s+TABLE\s+(?:IF\s+NOT\s+EXISTS\s+)?(\w+)", re.IGNORECASE)
_RENAME = re.compile(r"RENAME\s+TO\s+(\w+)", re.IGNORECASE)
# A string is SQL when it holds a statement's keywords (placemine writes them in capitals).
_SQL = re.compile(r"\b(SELECT|INSERT\s+(?:OR\s+\w+\s+)?INTO|UPDATE\s+\w+\s+SET|DELETE\s+FROM|"
                  r"CREATE\s+(?:TABLE|INDEX|SEQUENCE)|ALTER\s+TABLE|DROP\s+TABLE|DESCRIBE|COPY)\b")
# Store methods whose first argument is a table name (they build the SQL themselves).
TABLE_ARG_METHODS = {"count", "has_table", "insert_arrow"}
SQL_METHODS = {"execute", "query_df", "sql", "executemany"}


@functools.cache
def table_owners() -> dict[str, str]:
    """table -> owning package, from the packages' migrations and the store's bootstrap."""
    owners: dict[str, str] = {}
    for pkg, name in SCHEMAS.items():
        for script in getattr(importlib.import_module(f"{pkg}.schema"), name):
            for t in _CREATE.findall(script) + _RENAME.findall(script):
                owners.setdefault(t, pkg)
    # the store (index/store.py) creates its own bookkeeping tables: runs, schema_versions, ...
    for node in ast.walk(ast.parse((ROOT / "index" / "store.py").read_text())):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            for t in _CREATE.findall(node.value):
                owners.setdefault(t, "index")
    owners.pop("tracks_v4", None)  # a name inside one sfm migration only
    return owners


def readers_of(owner: str) -> set[str]:
    """The packages whose SQL may name ``owner``'s tables: the owner and its importers
    (placemine excepted: it goes through the readers)."""
    return {p for p, deps in ALLOWED.items() if owner in deps and p != "placemine"}


def _strings(node: ast.AST) -> str | None:
    """The literal text of a str constant or an f-string (its constant parts)."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value
    if isinstance(node, ast.JoinedStr):
        return " ".join(v.value for v in node.values
                        if isinstance(v, ast.Constant) and isinstance(v.value, str))
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add):
        a, b = _strings(node.left), _strings(node.right)
        if a is not None or b is not None:
            return (a or "") + " " + (b or "")
    return None


@functools.cache
def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(), filename=str(path))


@functools.cache
def sql_sites(path: Path) -> list[tuple[int, str, str]]:
    """``(line, kind, text)`` of every SQL text of a module: the string arguments of
    execute / query_df / sql calls, every other string literal that reads as SQL, and the
    table-name arguments of the store's count / has_table / insert_arrow (kind 'table')."""
    tree = _tree(path)
    docstrings = {id(n.body[0].value) for n in ast.walk(tree)
                  if isinstance(n, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef)
                  and n.body and isinstance(n.body[0], ast.Expr)}
    seen: set[int] = set()
    out: list[tuple[int, str, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.args:
            meth = node.func.attr
            if meth in SQL_METHODS or meth in TABLE_ARG_METHODS:
                text = _strings(node.args[0])
                if text is not None:
                    for sub in ast.walk(node.args[0]):
                        seen.add(id(sub))
                    out.append((node.lineno, "table" if meth in TABLE_ARG_METHODS else "sql", text))
    for node in ast.walk(tree):
        if id(node) in seen or id(node) in docstrings:
            continue
        text = _strings(node)
        if text is not None and _SQL.search(text):
            for sub in ast.walk(node):
                seen.add(id(sub))
            out.append((node.lineno, "sql", text))
    return out


_WRITE = re.compile(r"\b(?:INSERT\s+(?:OR\s+\w+\s+)?INTO|UPDATE|DELETE\s+FROM|ALTER\s+TABLE|DROP\s+TABLE"
                    r"(?:\s+IF\s+EXISTS)?|TRUNCATE)\s+(\w+)")


def tables_written(kind: str, text: str, tables: set[str]) -> set[str]:
    """The tables a SQL text (or a store call's table argument) writes."""
    if kind == "table":
        return set()  # count / has_table read; insert_arrow sites are found by the caller
    return set(_WRITE.findall(text)) & tables


def tables_named(kind: str, text: str, tables: set[str]) -> set[str]:
    if kind == "table":
        return {text.strip()} & tables
    # a word of the SQL, not a column of an alias (``p.tracks``) nor a part of a longer name
    words = set(re.findall(r"(?<![\w.])(\w+)\b", text))
    return words & tables


@functools.cache
def violations() -> tuple[str, ...]:
    owners = table_owners()
    tables = set(owners)
    bad = []
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            for line, kind, text in sql_sites(f):
                for t in sorted(tables_named(kind, text, tables)):
                    if pkg not in readers_of(owners[t]):
                        bad.append(f"{f.relative_to(ROOT)}:{line}: {t} (owned by {owners[t]})")
    return tuple(bad)


def test_a_table_is_written_only_by_its_owner():
    # one writing package per table (DESIGN.md): INSERT / UPDATE / DELETE / ALTER / DROP and the
    # store's insert_arrow name a table only in the package whose schema creates it
    owners = table_owners()
    tables = set(owners)
    bad = []
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            tree = _tree(f)
            arrow = {(n.lineno, _strings(n.args[0])) for n in ast.walk(tree)
                     if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)
                     and n.func.attr == "insert_arrow" and n.args and _strings(n.args[0])}
            written = [(line, t) for line, k, text in sql_sites(f) for t in tables_written(k, text, tables)]
            written += [(line, t) for line, t in arrow if t in tables]
            bad += [f"{f.relative_to(ROOT)}:{line}: writes {t} (owned by {owners[t]})"
                    for line, t in sorted(written) if owners[t] != pkg]
    assert not bad, "\n".join(bad)


def test_the_schemas_name_every_table():
    owners = table_owners()
    assert {"images", "features", "runs", "matches", "image_poses", "scene_descriptors",
            "canonical_views", "geo_clusters"} <= set(owners)
    assert owners["matches"] == "sfm" and owners["runs"] == "index"
    assert readers_of("sfm") == {"sfm", "summarize"}
    assert readers_of("index") == {"index", "sfm", "geoloc", "summarize"}


def test_the_scanner_finds_sql_outside_its_owner(tmp_path):
    # the scanner itself: a foreign table in an execute call, a SQL literal, an f-string and a
    # count() are each found; a docstring and a column named like a table are not
    src = tmp_path / "m.py"
    src.write_text('"""SELECT * FROM matches"""\n'
                   'def f(store, x):\n'
                   '    store.con.execute("SELECT count(*) FROM matches WHERE verified")\n'
                   '    q = "SELECT image_id FROM image_poses"\n'
                   '    store.query_df(f"SELECT {x} FROM tracks t JOIN images USING (image_id)")\n'
                   '    store.count("points3d")\n'
                   '    return store.query_df("SELECT p.matches FROM images p")\n')
    found = [(line, sorted(tables_named(k, t, {"matches", "image_poses", "tracks", "images",
                                              "points3d"}))) for line, k, t in sql_sites(src)]
    assert sorted(found) == [(3, ["matches"]), (4, ["image_poses"]), (5, ["images", "tracks"]),
                             (6, ["points3d"]), (7, ["images"])]
    tables = {"matches", "images", "tracks"}
    assert tables_written("sql", "INSERT OR REPLACE INTO matches SELECT * FROM images", tables) == {"matches"}
    assert tables_written("sql", "DELETE FROM tracks WHERE image_id IN (SELECT image_id FROM images)",
                          tables) == {"tracks"}
    assert tables_written("sql", "UPDATE images SET lat_deg = 0", tables) == {"images"}
    assert tables_written("sql", "SELECT count(*) FROM matches", tables) == set()


@pytest.mark.parametrize("package", PACKAGES)
def test_sql_names_a_table_only_in_its_owner_or_a_package_that_depends_on_it(package):
    bad = [v for v in violations() if v.startswith(package + "/")]
    assert not bad, "SQL on another package's tables (call its readers):\n" + "\n".join(bad)


def test_placemine_never_touches_the_raw_connection():
    # the CLI, the explorer and the pages reach the tables through the owners' readers
    bad = []
    for f in sorted((ROOT / "placemine").rglob("*.py")):
        for node in ast.walk(_tree(f)):
            if isinstance(node, ast.Attribute) and node.attr in ("con", "query_df"):
                bad.append(f"{f.relative_to(ROOT)}:{node.lineno}: .{node.attr}")
    assert not bad, "\n".join(bad)
