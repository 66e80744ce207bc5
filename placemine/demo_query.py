"""The query step of `make demo`: ask about one photo of the demo collection.

Runs `placemine query` on a photo of the first place when that command exists, so the demo
shows the answer a user gets; otherwise says which stages are in the database.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from click.testing import CliRunner

from placemine.cli import cli


def main(demo_dir: str) -> int:
    demo = Path(demo_dir)
    gt = json.loads((demo / "photos" / "ground_truth.json").read_text())
    placed = sorted(p for p, v in gt["photos"].items() if v["place"])
    photo = demo / "photos" / placed[0]
    db = str(demo / "placemine.duckdb")
    if "query" not in cli.commands:
        print(f"(placemine query is not built yet; the database {db} holds the indexed collection)")
        return 0
    print(f"$ placemine query {photo} --db {db}")
    print(f"  (ground truth: place {gt['photos'][placed[0]]['place']}, "
          f"lat {gt['photos'][placed[0]]['lat_deg']:.5f}, lon {gt['photos'][placed[0]]['lon_deg']:.5f})")
    res = CliRunner().invoke(cli, ["query", str(photo), "--db", db], catch_exceptions=False)
    print(res.output)
    return res.exit_code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "demo"))
