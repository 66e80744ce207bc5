"""The match graph's last tier: pairs kept and verified pairs lost, per probability floor and
per connection target.

The retrieval score (logistic fusion, the default) is the probability that two photos show
one place. Two settings of ``index.pairs.PairsConfig`` decide what happens to the pairs of the
last tier (neither spatially verified nor sharing verified neighbours):

- ``min_pair_probability`` (``select_pairs``' ``min_score``) leaves out those below a floor,
  however much room the budget has; each photo's ``min_pairs_per_image`` best stay. The floors
  are replayed with the budget filled by score (``connected_pairs_per_image=None``), as they
  were chosen;
- ``connected_pairs_per_image`` (``connected_pairs``) gives them only to photos with fewer
  connections (verified, 2-hop or probability >= 0.5 pairs) than the target, each taking as
  many of its best as it is short. Replayed at the default floor.

This replays the default selection (``index.pairs.select_from_lists``) on a database's stored
neighbour lists (``candidate_lists``) -- no retrieval or matching is rerun -- and prints the
pairs kept and, given the pairs known to verify, the verified pairs kept. Known pairs come from
``--truth`` (the TSV ``bench/retrieval_pruning.py`` writes, ``a b n_putative n_inliers
verified``), ``--truth-db`` (another database of the photos, e.g. one matched with
``placemine retrieve --mode exhaustive``: its verified matches, photos matched by path) or
``--truth-synth`` (a synthetic collection's ``ground_truth.json``: every pair of one place).
``--prefix-groups`` counts the kept pairs by the first folder of each photo's path (e.g.
``im2gps3k`` / ``mixed`` in the database ``bench/distractors.py`` builds).

    .venv/bin/python bench/pair_floor.py --db DB [--truth TSV | --truth-db DB2 [--truth-prefix P]
        | --truth-synth GT.json] [--prefix-groups] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.measure import run_finished, run_started  # noqa: E402
from index.pair_store import read_candidate_lists  # noqa: E402
from index.pairs import PairsConfig, select_from_lists  # noqa: E402
from index.store import Store  # noqa: E402

FLOORS = (None, 0.001, 0.005, 0.01, 0.02, 0.05, 0.1)  # 0.005 is PairsConfig's default
CONNECTED = (None, 5, 8, 10, 12, 15, 20)  # PairsConfig.connected_pairs_per_image; 10 is the default


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--db", required=True)
    ap.add_argument("--truth", default=None)
    ap.add_argument("--prefix-groups", action="store_true")
    ap.add_argument("--truth-db", default=None,
                    help="another database of (some of) the photos: its verified matches are the verified pairs "
                         "known, photos matched by path (with --truth-prefix prepended)")
    ap.add_argument("--truth-prefix", default="")
    ap.add_argument("--truth-synth", default=None,
                    help="a synthetic collection's ground_truth.json: the pairs of one place are the pairs known")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    cfg = PairsConfig()
    with Store(args.db, read_only=True) as store:
        p = read_candidate_lists(store)
        # the photos the graph covers (the ones queried), as run_retrieve counts them
        n_images = store.count("candidate_queries")
        paths = dict(store.con.execute("SELECT image_id, path FROM images").fetchall())
    truth = None
    if args.truth:
        t = np.loadtxt(args.truth, dtype=np.int64, ndmin=2)
        v = t[t[:, 4] == 1]
        truth = set(zip(np.minimum(v[:, 0], v[:, 1]).tolist(), np.maximum(v[:, 0], v[:, 1]).tolist(), strict=True))
    if args.truth_synth:
        # a synthetic collection's ground truth: every pair of photos of one place is "known"
        gt = json.loads(Path(args.truth_synth).read_text())["photos"]
        place = {pid: gt.get("images/" + path, {}).get("place") for pid, path in paths.items()}
        by_place: dict = {}
        for pid, pl in place.items():
            if pl is not None:
                by_place.setdefault(pl, []).append(pid)
        truth = {(min(x, y), max(x, y)) for ids in by_place.values() for i, x in enumerate(ids) for y in ids[i + 1:]}
    if args.truth_db:
        with Store(args.truth_db, read_only=True) as other:
            rows = other.con.execute(
                "SELECT ia.path, ib.path FROM matches m JOIN images ia ON ia.image_id = m.image_id_a "
                "JOIN images ib ON ib.image_id = m.image_id_b WHERE m.verified").fetchall()
        id_of = {v: k for k, v in paths.items()}
        truth = set()
        for pa_, pb_ in rows:
            ia, ib = id_of.get(args.truth_prefix + pa_), id_of.get(args.truth_prefix + pb_)
            if ia is not None and ib is not None:
                truth.add((min(ia, ib), max(ia, ib)))
    rep = {**run_started(), "db": args.db, "images": n_images, "listed_pairs": len(p["image_id_a"]),
           "verified_pairs_known": None if truth is None else len(truth), "floors": []}
    print(f"{args.db}: {n_images} photos, {len(p['image_id_a'])} listed pairs"
          + (f", {len(truth)} verified pairs known" if truth is not None else ""))
    def evaluate(c: PairsConfig, row: dict) -> dict:
        sel = select_from_lists(p, c, n_images)
        row.update({"pairs": int(len(sel["image_id_a"])),
                    "pairs_per_photo": round(len(sel["image_id_a"]) / max(1, n_images), 2),
                    "pairs_per_tier": dict(zip(("minimum", "verified", "shared_neighbours", "other"),
                                               np.bincount(sel["tier"], minlength=4).tolist(), strict=True))})
        if truth is not None:
            kept = set(zip(sel["image_id_a"].tolist(), sel["image_id_b"].tolist(), strict=True))
            row["verified_kept"] = len(kept & truth)
            row["recall"] = round(row["verified_kept"] / max(1, len(truth)), 4)
        if args.prefix_groups:
            g = Counter("-".join(sorted((paths[int(a)].split("/")[0], paths[int(b)].split("/")[0])))
                        for a, b in zip(sel["image_id_a"], sel["image_id_b"], strict=True))
            row["by_folder"] = dict(g)
        print(f"  {row['label']:>26}: {row['pairs']:6d} pairs ({row['pairs_per_photo']:.2f} per photo)"
              + (f", verified kept {row['verified_kept']} of {len(truth)} ({row['recall']:.4f})" if truth else "")
              + (f", {row['by_folder']}" if args.prefix_groups else ""))
        return row

    # the floors with the budget filled by score (as they were chosen), then the connection rule
    for floor in FLOORS:
        rep["floors"].append(evaluate(replace(cfg, min_pair_probability=floor, connected_pairs_per_image=None),
                                      {"floor": floor, "label": f"floor {floor}, no connected"}))
    rep["connected"] = [evaluate(replace(cfg, connected_pairs_per_image=t),
                                 {"connected_pairs_per_image": t, "floor": cfg.min_pair_probability,
                                  "label": f"connected {t}" + (" (default)" if t == cfg.connected_pairs_per_image
                                                               else "")})
                        for t in CONNECTED]
    run_finished(rep)
    if args.json:
        Path(args.json).write_text(json.dumps(rep, indent=1))


if __name__ == "__main__":
    main()
