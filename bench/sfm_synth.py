"""A synthetic collection (>= 500 photos, >= 10 places): placemine's full pipeline vs ground truth.

Prints models per place, rotation / position errors of registered cameras after a similarity
alignment to each place's ENU frame, wall time, and pairs matched vs exhaustive.

    .venv/bin/python bench/sfm_synth.py [--places 10 --per-place 50 --json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sfm_common import run_placemine  # noqa: E402


def _rot_err_deg(a, b):
    return float(np.degrees(np.arccos(np.clip((np.trace(a.T @ b) - 1) / 2, -1, 1))))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--places", type=int, default=10)
    ap.add_argument("--per-place", type=int, default=50)
    ap.add_argument("--regions", type=int, default=3)
    ap.add_argument("--distractors", type=int, default=20)
    ap.add_argument("--size", type=int, nargs=2, default=[640, 480])
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    from index.store import Store
    from placemine.synth import SynthConfig, generate
    from sfm.colmap import quat_to_matrix, sim3_from_points

    with tempfile.TemporaryDirectory(prefix="sfm-synth-") as tmp:
        out = Path(tmp) / "synth"
        t = time.perf_counter()
        generate(out, SynthConfig(places=args.places, per_place=args.per_place, regions=args.regions,
                                  distractors=args.distractors, width=args.size[0], height=args.size[1],
                                  gps_fraction=1.0, seed=3))
        gen_s = time.perf_counter() - t
        gt = json.loads((out / "ground_truth.json").read_text())["photos"]
        t = time.perf_counter()
        pm = run_placemine(Path(tmp) / "pm.duckdb", out / "images", max(args.size), workers=args.workers)
        wall = time.perf_counter() - t
        store = Store(Path(tmp) / "pm.duckdb", read_only=True)
        n_img = store.count("images")
        n_pairs = store.count("candidate_pairs")
        paths = dict(store.con.execute("SELECT image_id, path FROM images").fetchall())

        def gt_of(path):
            for k in (path, f"images/{path}"):
                if k in gt:
                    return gt[k]
            return None

        rep = {"photos": n_img, "generate_s": round(gen_s, 1), "wall_s": round(wall, 1),
               "stage_s": {k: round(v, 1) for k, v in pm["seconds"].items()},
               "pairs_matched": n_pairs, "pairs_exhaustive": n_img * (n_img - 1) // 2,
               "pairs_ratio": n_pairs / max(1, n_img * (n_img - 1) // 2), "models": []}
        rot_all, pos_all = [], []
        for rid, in store.con.execute("SELECT reconstruction_id FROM reconstructions ORDER BY n_images DESC"
                                      ).fetchall():
            rows = store.con.execute("SELECT image_id, qw, qx, qy, qz, cx, cy, cz FROM image_poses "
                                     "WHERE reconstruction_id = ?", [rid]).fetchall()
            recs = [gt_of(paths[r[0]]) for r in rows]
            places = {g["place"] for g in recs if g}
            entry = {"reconstruction_id": rid, "images": len(rows), "places": sorted(map(str, places))}
            good = [(r, g) for r, g in zip(rows, recs, strict=True) if g and g["place"] is not None]
            if len(places) == 1 and len(good) >= 3:
                c_est = np.array([r[5:8] for r, _ in good])
                c_gt = np.array([-np.array(g["R"]).T @ np.array(g["t"]) for _, g in good])
                s, ra, tr = sim3_from_points(c_est, c_gt)
                pos = np.linalg.norm(s * c_est @ ra.T + tr - c_gt, axis=1)
                rot = [_rot_err_deg(quat_to_matrix(np.array(r[1:5])) @ ra.T, np.array(g["R"])) for r, g in good]
                entry.update(median_rot_err_deg=float(np.median(rot)), max_rot_err_deg=float(np.max(rot)),
                             median_pos_err_m=float(np.median(pos)), max_pos_err_m=float(np.max(pos)))
                rot_all += rot
                pos_all += pos.tolist()
            rep["models"].append(entry)
        per_place = {}
        for g in gt.values():
            if g["place"] is not None:
                per_place[g["place"]] = per_place.get(g["place"], 0) + 1
        rep["places"] = len(per_place)
        rep["places_with_a_model"] = len({m["places"][0] for m in rep["models"] if len(m["places"]) == 1})
        rep["models_mixing_places"] = sum(len(m["places"]) > 1 for m in rep["models"])
        rep["registered"] = int(store.con.execute("SELECT count(DISTINCT image_id) FROM image_poses").fetchall()[0][0])
        if rot_all:
            rep["median_rot_err_deg"] = float(np.median(rot_all))
            rep["median_pos_err_m"] = float(np.median(pos_all))
        store.close()
    print(json.dumps(rep, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(rep, indent=1))


if __name__ == "__main__":
    main()
