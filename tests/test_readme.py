"""The README is for users: short, no folders they lack, and every command and option it lists
is one the CLI has (a renamed option fails here, not in a user's shell). The commands' detail
(`docs/commands.md`) is held to the same: its sections name commands, their options exist."""

from __future__ import annotations

import re
from pathlib import Path

from placemine.cli import cli

README = Path(__file__).resolve().parents[1] / "README.md"
COMMANDS_DOC = README.parent / "docs" / "commands.md"
OPTION = r"(?<![\w-])(--[a-z][a-z0-9-]*|-[a-z])\b"


def _rows(text: str) -> list[tuple[str, str]]:
    """(command, the row's text) of every row of the Commands table."""
    section = text.split("\n## Commands", 1)[1].split("\n## ", 1)[0]
    out = []
    for line in section.splitlines():
        m = re.match(r"\| `([a-z][a-z-]*)[^`]*` \|", line)
        if m:
            out.append((m.group(1), line))
    return out


def _options(name: str) -> set[str]:
    cmd = cli.commands[name]
    return {o for p in cmd.params for o in (*p.opts, *p.secondary_opts)}


def test_readme_is_short_and_names_no_sibling_folders():
    text = README.read_text()
    assert len(text.splitlines()) <= 300
    assert "../shared" not in text and "/work/" not in text
    # the quickstart is the two commands a fresh machine needs
    quick = text.split("## Quickstart", 1)[1].split("```", 2)[1]
    assert [line.strip() for line in quick.strip().splitlines()] == ["make demo", "make test"]


def test_every_command_and_option_the_readme_lists_exists():
    cli.load_all()
    text = README.read_text()
    rows = _rows(text)
    listed = {name for name, _ in rows}
    assert listed == set(cli.commands), (sorted(set(cli.commands) - listed), sorted(listed - set(cli.commands)))
    for name, row in rows:
        opts = _options(name)
        for opt in re.findall(OPTION, row):
            assert opt in opts, f"README lists {opt} for `placemine {name}`, which has no such option"
    # commands named anywhere in the text exist too
    for name in re.findall(r"`placemine ([a-z][a-z-]+)", text):
        assert name in cli.commands, name


def test_the_commands_doc_names_real_commands_and_their_options():
    cli.load_all()
    text = COMMANDS_DOC.read_text()
    assert "docs/commands.md" in README.read_text()  # the README points to it
    sections = text.split("\n## ")[1:]
    assert len(sections) >= 5
    covered = set()
    for section in sections:
        title, body = section.split("\n", 1)
        names = re.findall(r"`([a-z][a-z-]*)`", title.split(":", 1)[0])
        assert names, title
        for name in names:
            assert name in cli.commands, f"docs/commands.md: section {title!r} names no command {name}"
        covered.update(names)
        opts = set().union(*(_options(name) for name in names))
        for opt in re.findall(OPTION, body):
            assert opt in opts, f"docs/commands.md: {opt} is no option of {', '.join(names)} (section {title!r})"
        for name in re.findall(r"`placemine ([a-z][a-z-]+)", body):
            assert name in cli.commands, name
    # the commands whose output the README leaves to this file
    assert {"query", "similar", "geolocate", "vanishing", "measure", "popup", "related", "explore"} <= covered
