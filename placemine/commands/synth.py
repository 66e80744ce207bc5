"""`placemine synth OUT`: write a synthetic place collection with its ground truth."""

from __future__ import annotations

import re
import time

import click

from placemine.commands.common import emit, is_tty, json_option, workers_option


def _parse_size(value: str) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", value or "")
    if not m:
        raise click.BadParameter(f"{value!r} is not WIDTHxHEIGHT (e.g. 640x480)", param_hint="--size")
    return int(m.group(1)), int(m.group(2))


def _parse_quality(value: str) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", value or "")
    if not m:
        raise click.BadParameter(f"{value!r} is not LOW-HIGH (e.g. 80-95)", param_hint="--jpeg-quality")
    lo = int(m.group(1))
    return lo, int(m.group(2) or lo)


def register(cli: click.Group) -> None:
    @cli.command("synth")
    @click.argument("out", type=click.Path(file_okay=False))
    @click.option("--places", type=click.IntRange(min=0), default=4, show_default=True,
                  help="Number of places (3D scenes).")
    @click.option("--per-place", type=click.IntRange(min=1), default=20, show_default=True,
                  help="Photos per place.")
    @click.option("--regions", type=click.IntRange(min=1, max=60), default=2, show_default=True,
                  help="Regions: places of one region look alike; regions are > 1000 km apart.")
    @click.option("--distractors", type=click.IntRange(min=0), default=0, show_default=True,
                  help="Photos of random textures that belong to no place.")
    @click.option("--size", default="640x480", show_default=True, metavar="WxH", help="Photo size.")
    @click.option("--gps-fraction", type=click.FloatRange(0.0, 1.0), default=1.0, show_default=True,
                  help="Share of place photos with EXIF GPS.")
    @click.option("--gps-noise-m", type=click.FloatRange(min=0.0), default=0.0, show_default=True,
                  help="Noise (metres, per axis) added to the EXIF GPS; ground truth stays exact.")
    @click.option("--jpeg-quality", default="80-95", show_default=True, metavar="LO-HI",
                  help="Range of JPEG qualities.")
    @click.option("--appearance-overlap", type=click.FloatRange(0.0, 1.0), default=0.0, show_default=True,
                  help="Probability that each part of a place's look (facade palette, sky, ground, "
                       "lighting, ...) comes from one other region instead of its own: 0 keeps "
                       "regions visually distinct, higher values tie appearance to region only "
                       "statistically (im2gps-like).")
    @click.option("--viewpoints", type=click.IntRange(0, 12), default=0, show_default=True,
                  help="V > 0: V well-separated viewpoint clusters per place (distinct parts of "
                       "the place seen from their own directions, sharing few points), recorded "
                       "as photos[path].viewpoint in ground_truth.json; 0: two to four popular "
                       "viewpoints in front of the main facade.")
    @click.option("--seed", type=int, default=0, show_default=True, help="Everything derives from it.")
    @workers_option
    @json_option
    def synth(out, places, per_place, regions, distractors, size, gps_fraction, gps_noise_m,
              jpeg_quality, appearance_overlap, viewpoints, seed, workers, as_json):
        """Generate a synthetic photo collection of places with exact ground truth."""
        from placemine.synth import GROUND_TRUTH, TAGS_CSV, SynthConfig, generate

        width, height = _parse_size(size)
        quality = _parse_quality(jpeg_quality)
        if workers is not None and workers < 1:
            raise click.BadParameter("must be >= 1", param_hint="--workers")
        cfg = SynthConfig(places=places, per_place=per_place, regions=regions,
                          distractors=distractors, width=width, height=height,
                          gps_fraction=gps_fraction, seed=seed, gps_noise_m=gps_noise_m,
                          jpeg_quality=quality, appearance_overlap=appearance_overlap,
                          viewpoints=viewpoints)
        try:
            cfg.validate()
        except ValueError as e:
            raise click.ClickException(str(e)) from None
        n_total = places * per_place + distractors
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
                  "distractors": distractors, "with_gps": n_gps, "seconds": round(seconds, 2),
                  "photos_per_s": round(len(gt["photos"]) / max(seconds, 1e-9), 1)}
        emit(result, as_json, lambda r: (
            f"wrote {r['photos']} photos of {r['places']} places in {r['regions']} regions "
            f"({r['distractors']} distractors, {r['with_gps']} with GPS) to {r['out']} "
            f"in {r['seconds']:.1f} s ({r['photos_per_s']} photos/s)"))
