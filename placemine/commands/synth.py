"""`placemine synth OUT`: write a synthetic place collection with its ground truth."""

from __future__ import annotations

import re
import time

import click

from placemine.commands.common import OutputPath, emit, is_tty, json_option, workers_option
from placemine.commands.options import config_options, make_config
from placemine.synth import SynthConfig


def _parse_size(value: str) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", value or "")
    if not m:
        raise click.BadParameter(f"{value!r} is not WIDTHxHEIGHT (e.g. 640x480)", param_hint="--size")
    return int(m.group(1)), int(m.group(2))


def register(cli: click.Group) -> None:
    @cli.command("synth")
    @click.argument("out", type=OutputPath("dir"))
    @config_options(SynthConfig, only=("places", "per_place", "regions", "distractors"))
    @click.option("--size", default=f"{SynthConfig.width}x{SynthConfig.height}", show_default=True,
                  metavar="WxH", help="Photo size.")
    @config_options(SynthConfig, exclude=("places", "per_place", "regions", "distractors"))
    @workers_option
    @json_option
    def synth(out, size, workers, as_json, **opts):
        """Generate a synthetic photo collection of places with exact ground truth."""
        from placemine.synth import GROUND_TRUTH, TAGS_CSV, generate

        width, height = _parse_size(size)
        cfg = make_config(SynthConfig, opts, width=width, height=height)
        try:
            cfg.validate()
        except ValueError as e:
            raise click.ClickException(str(e)) from None
        n_total = cfg.places * cfg.per_place + cfg.distractors
        bar = None
        if is_tty() and not as_json:
            from tqdm import tqdm

            bar = tqdm(total=n_total, unit="photo", desc="synth", leave=False)
        t0 = time.perf_counter()
        try:
            gt = generate(out, cfg, workers=workers, progress=bar.update if bar else None)
        except ValueError as e:
            raise click.ClickException(str(e)) from None
        finally:
            if bar is not None:
                bar.close()
        seconds = time.perf_counter() - t0
        n_gps = sum(1 for p in gt["photos"].values() if p["has_gps"])
        result = {"out": str(out), "ground_truth": f"{out}/{GROUND_TRUTH}",
                  "tags_csv": f"{out}/{TAGS_CSV}", "photos": len(gt["photos"]),
                  "places": len(gt["places"]), "regions": len(gt["regions"]),
                  "distractors": cfg.distractors, "with_gps": n_gps, "seconds": round(seconds, 2),
                  "photos_per_s": round(len(gt["photos"]) / max(seconds, 1e-9), 1)}
        emit(result, as_json, lambda r: (
            f"wrote {r['photos']} photos of {r['places']} places in {r['regions']} regions "
            f"({r['distractors']} distractors, {r['with_gps']} with GPS) to {r['out']} "
            f"in {r['seconds']:.1f} s ({r['photos_per_s']} photos/s)"))
