"""Subcommands, one module per package; each module defines ``register(cli)``.

The options of a stage command are generated from its config dataclasses, so defining a
command imports its package (cv2, faiss, pycolmap: seconds). :class:`LazyGroup` imports a
command's module only when that command runs or shows its help; ``placemine --help`` lists
the commands from :data:`COMMANDS` (a test checks it against the modules).
"""

from __future__ import annotations

import importlib

import click

# Order is the order `placemine --help` lists them in groups of concern.
COMMAND_MODULES = ["core", "synth", "index", "sfm", "geoloc", "summarize", "explore"]

#: command name -> (module under placemine.commands, the one-line help `placemine --help` shows)
COMMANDS: dict[str, tuple[str, str]] = {
    "ingest": ("core", "Add the photos under PHOTOS (recursively) with their EXIF."),
    "index": ("core", "Run every stage on PHOTOS in order: ingest through reconstruction (resumable)."),
    "stats": ("core", "Counts per table, errors and the runs recorded."),
    "query": ("core", "Which place PHOTO shows, the photos of it, its camera pose and where it was taken."),
    "synth": ("synth", "Generate a synthetic photo collection of places with exact ground truth."),
    "extract": ("index", "Extract SIFT features of every ingested photo not done yet (resumable)."),
    "vocab": ("index", "Build the visual vocabulary (faiss k-means on RootSIFT descriptors)."),
    "retrieve": ("index", "Bag of words, tf-idf inverted file and the budgeted match graph -> candidate_pairs."),
    "match": ("sfm", "Match and verify (RANSAC F/E/H) every candidate pair not done yet (resumable)."),
    "tracks": ("sfm", "Build feature tracks from the verified matches (inconsistent tracks dropped)."),
    "reconstruct": ("sfm", "Reconstruct every place (component of >= 3 photos), bundle-adjust, geo-register."),
    "export": ("sfm", "Export reconstructions (COLMAP models readable by pycolmap, PLY points)."),
    "describe": ("geoloc", "Compute scene descriptors (Gist, tiny image, Lab histogram, ...) of every photo."),
    "geolocate": ("geoloc", "Estimate where PHOTO was taken from its nearest scenes in the database (im2gps)."),
    "geoloc-eval": ("geoloc", "Hold out geotagged photos and score 1-NN, kNN mean-shift and chance at "
                              "1/25/200/750/2500 km."),
}


def load_commands(cli: click.Group, modules: list[str]) -> None:
    """Register every command of these modules on ``cli`` now (imports them all)."""
    for name in modules:
        mod = importlib.import_module(f"placemine.commands.{name}")
        mod.register(cli)


class LazyGroup(click.Group):
    """A group whose commands' modules are imported on first use.

    Commands missing from :data:`COMMANDS` (a module's new command) are still found: listing
    or resolving an unknown name imports every module.
    """

    def __init__(self, *args, modules: list[str] | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self._modules = list(modules or COMMAND_MODULES)
        self._loaded: set[str] = set()

    def _load(self, module: str) -> None:
        if module not in self._loaded:
            self._loaded.add(module)
            importlib.import_module(f"placemine.commands.{module}").register(self)

    def load_all(self) -> None:
        for m in self._modules:
            self._load(m)

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(self.commands) | set(COMMANDS))

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in self.commands:
            if cmd_name in COMMANDS:
                self._load(COMMANDS[cmd_name][0])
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
                rows.append((name, click.utils.make_default_short_help(COMMANDS[name][1],
                                                                       formatter.width - 6 - len(name))))
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)
