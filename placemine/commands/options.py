"""Click options generated from the config dataclasses (one source for every setting).

A stage command declares ``@config_options(ExtractConfig)`` and builds its config with
``make_config(ExtractConfig, kwargs)``; the option names, types, ranges, choices, defaults and
help come from the fields (see :func:`index.config.setting`). ``placemine index`` forwards a
chosen few with ``only=...`` and a ``prefix`` that keeps two stages' ``seed`` apart.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Callable, Iterable
from typing import Any

import click

from index.config import setting_meta


def _fields(cls, only: Iterable[str] | None, exclude: Iterable[str]) -> list[dataclasses.Field]:
    fields = {f.name: f for f in dataclasses.fields(cls)}
    exclude = set(exclude)
    if only is not None:
        only = list(only)
        unknown = [n for n in only if n not in fields]
        if unknown:
            raise AttributeError(f"{cls.__name__} has no field(s) {unknown}")
        names = only
    else:
        names = list(fields)
    out = []
    for n in names:
        meta = setting_meta(fields[n])
        if n in exclude or meta is None or not meta["cli"]:
            continue
        out.append(fields[n])
    return out


def _base_type(hint: Any) -> tuple[Any, bool]:
    """``int | None`` -> ``(int, True)``."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return (args[0] if len(args) == 1 else str), True
    return hint, False


def _click_type(base: Any, meta: dict) -> Any:
    if meta["choices"]:
        return click.Choice(list(meta["choices"]))
    bounds = {k: meta[k] for k in ("min", "max") if meta[k] is not None}
    if base is int:
        return click.IntRange(**bounds, min_open=meta["min_open"]) if bounds else int
    if base is float:
        return click.FloatRange(**bounds, min_open=meta["min_open"]) if bounds else float
    return str


def param_name(prefix: str, name: str) -> str:
    return f"{prefix}{name}"


def _option(f: dataclasses.Field, hint: Any, prefix: str, help_text: str | None = None) -> Callable:
    meta = setting_meta(f)
    base, optional = _base_type(hint)
    dash = f.name.replace("_", "-")
    name = param_name(prefix, f.name)
    default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
    help_ = help_text or meta["help"]
    if base is bool and not meta["parse"]:
        flags = meta["flags"] or (f"--{dash}/--no-{dash}",)
        return click.option(*flags, name, default=bool(default), show_default=True, help=help_)
    flags = meta["flags"] or (f"--{dash}",)
    kw: dict[str, Any] = {"metavar": meta["metavar"]} if meta["metavar"] else {}
    if meta["parse"]:
        parse = meta["parse"]

        def _cb(ctx, param, value, parse=parse):
            if value is None:
                return None
            try:
                return parse(value)
            except ValueError as e:
                raise click.BadParameter(str(e)) from None

        show = meta["show"] or str
        kw.update(type=str, callback=_cb, default=None if default is None else show(default))
    else:
        kw.update(type=_click_type(base, meta), default=default)
    if default is None:
        if meta["default_help"]:
            help_ = f"{help_}  [default: {meta['default_help']}]"
    else:
        kw["show_default"] = True
    opt = click.option(*flags, name, help=help_, **kw)
    if meta["none_flag"] is None:
        return opt
    none_opt = click.option(meta["none_flag"][0], f"{name}__none", is_flag=True, help=meta["none_flag"][1])

    def both(fn):
        return opt(none_opt(fn))

    return both


def config_options(cls, only: Iterable[str] | None = None, exclude: Iterable[str] = (),
                   prefix: str = "", help: dict[str, str] | None = None) -> Callable:  # noqa: A002
    """A decorator adding one click option per :func:`~index.config.setting` field of ``cls``.

    Parameters
    ----------
    cls : dataclass type
    only : iterable of str, optional
        These fields, in this order (default: every setting field, in field order).
    exclude : iterable of str
        Fields left out (a command that sets them itself).
    prefix : str
        Prepended to the parameter names the command function receives.
    help : dict, optional
        Field name -> help text where this command says it differently (defaults, types and
        ranges still come from the field).
    """
    fields = _fields(cls, only, exclude)
    hints = typing.get_type_hints(cls)

    def deco(fn):
        for f in reversed(fields):
            fn = _option(f, hints[f.name], prefix, (help or {}).get(f.name))(fn)
        return fn

    return deco


def make_config(cls, kwargs: dict, prefix: str = "", **overrides: Any) -> Any:
    """Build ``cls`` from the options :func:`config_options` added (popped from ``kwargs``).

    ``overrides`` win over the options (a command's own flags); a ``ValueError`` of the
    config's checks becomes a usage error.
    """
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        name = param_name(prefix, f.name)
        if name in kwargs:
            values[f.name] = kwargs.pop(name)
        if kwargs.pop(f"{name}__none", False):
            values[f.name] = None
    values.update(overrides)
    try:
        return cls(**values)
    except ValueError as e:
        raise click.UsageError(str(e)) from None


def option_flag(cls, name: str) -> str:
    """The canonical long flag of a field's option (for messages)."""
    f = {f.name: f for f in dataclasses.fields(cls)}[name]
    meta = setting_meta(f) or {}
    flags = meta.get("flags") or (f"--{name.replace('_', '-')}",)
    longs = [x.split("/")[0] for x in flags if x.startswith("--")]
    return longs[0] if longs else flags[0]


# --- a registered stage's options (placemine.registry) ----------------------------------------


def _compose(decorators: list[Callable]) -> Callable:
    def deco(fn):
        for d in reversed(decorators):
            fn = d(fn)
        return fn

    return deco


def stage_options(spec) -> Callable:
    """The options of stage ``spec``'s command: its config's settings, then each part's
    (parameter names prefixed ``<part>__``)."""
    parts = spec.part_classes()
    return _compose([config_options(spec.config_class())]
                    + [config_options(parts[p.field], only=p.only, exclude=p.exclude, prefix=f"{p.field}__")
                       for p in spec.parts])


def stage_config(spec, opts: dict, prefix: str = "") -> Any:
    """Stage ``spec``'s config from the options :func:`stage_options` added (popped from
    ``opts``); the registry's ``build`` when it has one."""
    build = spec.builder()
    if build is not None:
        return build(opts, prefix)
    parts = {p.field: make_config(cls, opts, prefix=f"{prefix}{p.field}__")
             for p, cls in zip(spec.parts, spec.part_classes().values(), strict=True)}
    return make_config(spec.config_class(), opts, prefix=prefix, **parts)


def _index_fields(spec) -> dict[str, list[str]]:
    """``index_options`` of ``spec`` by part ('' for the config's own fields), in order."""
    out: dict[str, list[str]] = {}
    for name in spec.index_options:
        part, _, fname = name.rpartition(".")
        out.setdefault(part, []).append(fname)
    return out


def index_options(specs) -> Callable:
    """The options ``placemine index`` forwards: each stage's ``index_options`` with the
    parameter names prefixed ``<stage>__`` (``<stage>__<part>__`` for a part's), so two
    stages' settings of the same name stay apart."""
    decorators = []
    for spec in specs:
        if not spec.index_options:
            continue  # (its config is loaded when it runs)
        classes = {"": spec.config_class(), **spec.part_classes()}
        help_ = dict(spec.index_help)
        for part, names in _index_fields(spec).items():
            prefix = f"{spec.name}__{part}__" if part else f"{spec.name}__"
            decorators.append(config_options(classes[part], only=names, prefix=prefix, help=help_))
    return _compose(decorators)


def index_configs(specs, opts: dict) -> dict[str, Any]:
    """Stage name -> config for each stage with ``index_options``, from the options of
    :func:`index_options` (the other settings keep their defaults)."""
    out = {}
    for spec in specs:
        fields = _index_fields(spec)
        if not fields:
            continue
        parts = {p: make_config(cls, opts, prefix=f"{spec.name}__{p}__")
                 for p, cls in spec.part_classes().items() if p in fields}
        out[spec.name] = make_config(spec.config_class(), opts, prefix=f"{spec.name}__", **parts)
    return out
