"""Subcommands, one module per package; each module defines ``register(cli)``.

The options of a stage command are generated from its config dataclasses, so defining a
command imports its package (cv2, faiss, pycolmap: seconds). :class:`LazyGroup` imports a
command's module only when that command runs or shows its help; ``placemine --help`` lists
the commands from their modules' source (:func:`scan_commands`; a test checks it against
registering them). The registered stages without a hand-written command get a generated one
(:mod:`placemine.commands.stages`), listed from :mod:`placemine.registry`.
"""

from __future__ import annotations

import importlib
import re

import click

# Order is the order `placemine --help` lists them in groups of concern.
COMMAND_MODULES = ["core", "query", "synth", "index", "similar", "sfm", "photo", "popup", "browse", "geoloc", "summarize", "explore", "stages"]
# the module that generates the commands of registered stages (listed from the registry)
GENERATED = "stages"


def _generated_commands() -> dict[str, str]:
    """Generated stage command -> its help, from the registry (imports no stage package)."""
    from placemine.registry import command_help, generated_stages

    return {spec.cli_name: command_help(spec) for spec in generated_stages()}


def scan_commands(modules: list[str] | None = None) -> dict[str, tuple[str, str]]:
    """``{command name: (module, help text)}`` read from the modules' source, not imported.

    A command is a function decorated ``@<group>.command("name")`` or ``@click.command("name")``;
    its help is its docstring (what click shows). Reading the source keeps ``placemine --help``
    from importing cv2, faiss and pycolmap; a test checks it finds what registering finds.
    """
    import ast
    import inspect
    from pathlib import Path

    here = Path(__file__).resolve().parent
    out: dict[str, tuple[str, str]] = {}
    for module in modules or COMMAND_MODULES:
        path = here / f"{module}.py"
        if module == GENERATED:
            out.update({name: (module, text) for name, text in _generated_commands().items()})
            continue
        if not path.is_file():
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            for dec in node.decorator_list:
                if (isinstance(dec, ast.Call) and isinstance(dec.func, ast.Attribute) and dec.func.attr == "command"
                        and dec.args and isinstance(dec.args[0], ast.Constant) and isinstance(dec.args[0].value, str)):
                    out[dec.args[0].value] = (module, inspect.cleandoc(ast.get_docstring(node) or ""))
    return out


# `@<group>.command("name"` / `@click.command("name"`: what scan_commands finds, by text
_COMMAND_RE = re.compile(r"""^\s*@\w+\.command\(\s*["']([^"']+)["']""", re.MULTILINE)


def command_modules(modules: list[str] | None = None) -> dict[str, str]:
    """``{command name: module}`` from the modules' source by a regular expression.

    What running one command needs: :func:`scan_commands` parses every module (its help
    texts are for the listing), 40 ms of a cold `placemine query`'s start.
    """
    from pathlib import Path

    here = Path(__file__).resolve().parent
    out: dict[str, str] = {}
    for module in modules or COMMAND_MODULES:
        path = here / f"{module}.py"
        if module == GENERATED:
            out.update({name: module for name in _generated_commands() if name not in out})
        elif path.is_file():
            for name in _COMMAND_RE.findall(path.read_text(encoding="utf-8")):
                out.setdefault(name, module)
    return out


def command_module(name: str, modules: list[str] | None = None) -> str | None:
    """The module of command ``name`` as :func:`command_modules` finds it (the first module
    that defines it), reading the modules' source only up to that one: the registry of
    generated stage commands (last in the list) is not imported for a hand-written command
    such as `placemine query`."""
    for module in modules or COMMAND_MODULES:
        if name in command_modules([module]):
            return module
    return None


def load_commands(cli: click.Group, modules: list[str]) -> None:
    """Register every command of these modules on ``cli`` now (imports them all)."""
    for name in modules:
        mod = importlib.import_module(f"placemine.commands.{name}")
        mod.register(cli)


class LazyGroup(click.Group):
    """A group whose commands' modules are imported on first use.

    A command the source scan misses is still found: resolving an unknown name imports every
    module.
    """

    def __init__(self, *args, modules: list[str] | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self._modules = list(modules or COMMAND_MODULES)
        self._loaded: set[str] = set()
        self._scanned: dict[str, tuple[str, str]] | None = None

    @property
    def scanned(self) -> dict[str, tuple[str, str]]:
        if self._scanned is None:
            self._scanned = scan_commands(self._modules)
        return self._scanned

    def _load(self, module: str) -> None:
        if module not in self._loaded:
            self._loaded.add(module)
            importlib.import_module(f"placemine.commands.{module}").register(self)

    def load_all(self) -> None:
        for m in self._modules:
            self._load(m)

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(self.commands) | set(self.scanned))

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in self.commands:
            module = command_module(cmd_name, self._modules)
            if module is not None:
                self._load(module)
            if cmd_name not in self.commands:
                self.load_all()
        return self.commands.get(cmd_name)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = []
        for name in self.list_commands(ctx):
            cmd = self.commands.get(name)
            if cmd is not None:
                if cmd.hidden:
                    continue
                rows.append((name, cmd.get_short_help_str(formatter.width - 6 - len(name))))
            else:
                rows.append((name, click.utils.make_default_short_help(self.scanned[name][1],
                                                                       formatter.width - 6 - len(name))))
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)
