"""Subcommands, one module per package; each module defines ``register(cli)``."""

from __future__ import annotations

import importlib

import click

# Order is the order `placemine --help` lists them in groups of concern.
COMMAND_MODULES = ["core", "synth", "index", "sfm", "geoloc", "summarize", "explore"]


def load_commands(cli: click.Group, modules: list[str]) -> None:
    for name in modules:
        mod = importlib.import_module(f"placemine.commands.{name}")
        mod.register(cli)
