"""One source for every setting: config dataclass fields that describe their own CLI option.

Each stage's settings are a frozen dataclass; a field made with :func:`setting` carries, in
its metadata, the help text and the constraints its command-line option needs. The CLI
(``placemine/commands/options.py``) generates the options from these fields, so the
defaults of ``placemine index`` (the dataclasses) and of the stage commands cannot drift
apart. This module holds plain data only: no click, nothing the packages below the CLI would
have to import.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

_MISSING = dataclasses.MISSING


def setting(default: Any = _MISSING, help: str = "", *, flags: Sequence[str] | None = None,  # noqa: A002, PLR0913 - a field factory: dataclasses.field's keywords plus the CLI option's
            min: float | None = None, max: float | None = None,  # noqa: A002
            min_open: bool = False, choices: Sequence[str] | None = None,
            parse: Callable[[str], Any] | None = None, show: Callable[[Any], str] | None = None,
            metavar: str | None = None, none_flag: tuple[str, str] | None = None,
            default_help: str | None = None, cli: bool = True,
            default_factory: Any = _MISSING) -> Any:
    """A dataclass field whose metadata describes its command-line option.

    Parameters
    ----------
    default : any
        The field's default (the option's default too).
    help : str
        One-line help of the option (the numpydoc ``Parameters`` of the class keep the why).
    flags : sequence of str, optional
        Option names; default ``--field-name`` (``--name/--no-name`` for a bool). The first
        long name is the canonical one.
    min, max, min_open : optional
        Range of a number (``min_open``: ``min`` itself excluded).
    choices : sequence of str, optional
        Allowed values of a string.
    parse, show : callable, optional
        ``str -> value`` for types click has no type for (tuples), and ``value -> str`` for
        the default shown in the help.
    metavar : str, optional
    none_flag : (flag, help), optional
        An extra flag that sets an optional number to ``None`` (e.g. ``--no-nfa``).
    default_help : str, optional
        What a ``None`` default means, shown in place of the default.
    cli : bool
        False: never an option (internal or a nested config).
    """
    meta = {"help": help, "flags": tuple(flags) if flags else None, "min": min, "max": max,
            "min_open": min_open, "choices": tuple(choices) if choices else None, "parse": parse,
            "show": show, "metavar": metavar, "none_flag": none_flag, "default_help": default_help,
            "cli": cli}
    if default_factory is not _MISSING:
        return dataclasses.field(default_factory=default_factory, metadata={"setting": meta})
    return dataclasses.field(default=default, metadata={"setting": meta})


def setting_meta(f: dataclasses.Field) -> dict | None:
    """The :func:`setting` metadata of a field (None for a plain field)."""
    return f.metadata.get("setting") if f.metadata else None


def comma_tuple(value: str | Sequence[str]) -> tuple[str, ...]:
    """``"a, b,c"`` -> ``('a', 'b', 'c')`` (a parser for :func:`setting`)."""
    if isinstance(value, str):
        return tuple(v.strip() for v in value.split(",") if v.strip())
    return tuple(value)


def show_comma(value: Sequence[Any]) -> str:
    return ",".join(str(v) for v in value)
