"""The two helper steps of `make demo` around `placemine index`.

``holdout DEMO``: move one photo of each of the first places out of the collection into
``DEMO/queries`` (so the demo asks about photos the index has never seen).
``query DEMO``: run `placemine query` on each held-out photo and print the ground truth beside
the answer.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

from click.testing import CliRunner

from placemine.cli import cli


def holdout(demo: Path, n_places: int = 2) -> list[Path]:
    gt = json.loads((demo / "photos" / "ground_truth.json").read_text())
    by_place: dict[str, list[str]] = {}
    for p, v in sorted(gt["photos"].items()):
        if v["place"]:
            by_place.setdefault(v["place"], []).append(p)
    out = demo / "queries"
    out.mkdir(parents=True, exist_ok=True)
    moved = []
    for place in sorted(by_place)[:n_places]:
        rel = by_place[place][len(by_place[place]) // 2]
        dst = out / f"{place}_{Path(rel).name}"
        shutil.move(str(demo / "photos" / rel), dst)
        (out / (dst.name + ".truth.json")).write_text(json.dumps({"path": rel, **gt["photos"][rel]}))
        moved.append(dst)
    print(f"held out {len(moved)} photos into {out}: " + ", ".join(p.name for p in moved))
    return moved


def query(demo: Path) -> int:
    db = str(demo / "placemine.duckdb")
    rc = 0
    for photo in sorted((demo / "queries").glob("*.jpg")):
        truth = json.loads((photo.parent / (photo.name + ".truth.json")).read_text())
        print(f"\n$ placemine query {photo} --db {db}")
        res = CliRunner().invoke(cli, ["query", str(photo), "--db", db], catch_exceptions=False)
        print(res.output.rstrip())
        print(f"  ground truth: place {truth['place']} (photos under images/{truth['place']}/), "
              f"camera at {truth['lat_deg']:.6f}, {truth['lon_deg']:.6f}")
        rc = rc or res.exit_code
    return rc


if __name__ == "__main__":
    step, demo_dir = sys.argv[1], Path(sys.argv[2] if len(sys.argv) > 2 else "demo")
    if step == "holdout":
        holdout(demo_dir)
        sys.exit(0)
    sys.exit(query(demo_dir))
