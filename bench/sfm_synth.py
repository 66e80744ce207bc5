"""A synthetic collection (>= 500 photos, >= 10 places): placemine's full pipeline vs ground truth.

Prints, per place: photos, registered photos, models, rotation / position errors of the
registered cameras after a similarity alignment to the place's metric ENU frame (ground-truth
camera centres), and the geo-registration error (metres between each registered camera's
lat/lon/alt and its ground-truth position); then models mixing places, wall time per stage,
and pairs matched vs exhaustive n(n-1)/2.

    .venv/bin/python bench/sfm_synth.py [--places 10 --per-place 50 --json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from measure import result_path, run_finished, run_started, timed  # noqa: E402
from sfm_common import run_placemine  # noqa: E402


def _rot_err_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(a.T @ b) - 1) / 2, -1, 1))))


def _stats(x) -> dict:
    x = np.asarray(x, float)
    return {"median": round(float(np.median(x)), 4), "max": round(float(np.max(x)), 4)} if len(x) else None


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--places", type=int, default=10)
    ap.add_argument("--per-place", type=int, default=50)
    ap.add_argument("--regions", type=int, default=3)
    ap.add_argument("--distractors", type=int, default=10)
    ap.add_argument("--size", type=int, nargs=2, default=[640, 480])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--keep", default=None, help="generate into / keep the database in this folder")
    ap.add_argument("--json", default=str(result_path(__file__)))
    args = ap.parse_args()
    from index.store import Store
    from placemine.synth import SynthConfig, generate
    from sfm.colmap import geodetic_to_enu, quat_to_matrix, sim3_from_points

    head = run_started()
    timing: dict = {}
    with tempfile.TemporaryDirectory(prefix="sfm-synth-") as tmp:
        base = Path(args.keep) if args.keep else Path(tmp)
        base.mkdir(parents=True, exist_ok=True)
        out = base / "synth"
        with timed(timing, "generate"):
            if not (out / "ground_truth.json").exists():
                generate(out, SynthConfig(places=args.places, per_place=args.per_place, regions=args.regions,
                                          distractors=args.distractors, width=args.size[0], height=args.size[1],
                                          seed=args.seed))
        gen_s = timing["generate"]["seconds"]
        gt = json.loads((out / "ground_truth.json").read_text())["photos"]
        db = base / "pm.duckdb"
        if db.exists():
            db.unlink()
        with timed(timing, "placemine"):
            pm = run_placemine(db, out / "images", max(args.size), workers=args.workers)
        wall = timing["placemine"]["seconds"]
        store = Store(db, read_only=True)
        n_img = store.count("images")
        n_pairs = store.count("candidate_pairs")
        paths = dict(store.con.execute("SELECT image_id, path FROM images").fetchall())

        def gt_of(path: str):
            return gt.get(f"images/{path}", gt.get(path))

        n_place = Counter(g["place"] for g in gt.values() if g["place"] is not None)
        per = defaultdict(lambda: {"models": 0, "registered": 0, "rot": [], "pos": [], "geo": []})
        models = []
        for rid, err in store.con.execute("SELECT reconstruction_id, mean_reproj_error_px FROM reconstructions "
                                          "ORDER BY n_images DESC").fetchall():
            rows = store.con.execute("SELECT image_id, qw, qx, qy, qz, cx, cy, cz, lat_deg, lon_deg, alt_m "
                                     "FROM image_poses WHERE reconstruction_id = ?", [rid]).fetchall()
            recs = [gt_of(paths[r[0]]) for r in rows]
            labels = Counter(g["place"] if g else "?" for g in recs)
            major = labels.most_common(1)[0][0]
            models.append({"reconstruction_id": rid, "images": len(rows), "places": dict(labels),
                           "mean_reproj_error_px": round(err, 3)})
            if major is None or major == "?":
                continue
            p = per[major]
            p["models"] += 1
            good = [(r, g) for r, g in zip(rows, recs, strict=True) if g and g["place"] == major]
            p["registered"] += len(good)
            if len(good) < 3:
                continue
            c_est = np.array([r[5:8] for r, _ in good], float)
            c_gt = np.array([g["center_enu"] for _, g in good], float)
            s, ra, tr = sim3_from_points(c_est, c_gt)
            p["pos"] += np.linalg.norm(s * c_est @ ra.T + tr - c_gt, axis=1).tolist()
            # cam_from_world R_est maps model -> camera; world_gt = s ra model + tr, so
            # R_gt should equal R_est ra^T.
            p["rot"] += [_rot_err_deg(quat_to_matrix(np.array(r[1:5], float)) @ ra.T, np.array(g["R"], float))
                         for r, g in good]
            geo = [(r, g) for r, g in good if r[8] is not None and np.isfinite(r[8])]
            if geo:
                ref = (good[0][1]["lat_deg"], good[0][1]["lon_deg"], good[0][1]["alt_m"])
                est = geodetic_to_enu(*np.array([r[8:11] for r, _ in geo], float).T, ref)
                tru = geodetic_to_enu(*np.array([[g["lat_deg"], g["lon_deg"], g["alt_m"]] for _, g in geo],
                                                float).T, ref)
                p["geo"] += np.linalg.norm(est - tru, axis=1).tolist()
        places = {}
        for name in sorted(n_place):
            p = per.get(name, {"models": 0, "registered": 0, "rot": [], "pos": [], "geo": []})
            places[name] = {"photos": n_place[name], "registered": p["registered"], "models": p["models"],
                            "rot_err_deg": _stats(p["rot"]), "pos_err_m": _stats(p["pos"]),
                            "geo_err_m": _stats(p["geo"]), "geo_registered": len(p["geo"])}
        rot_all = [x for p in per.values() for x in p["rot"]]
        pos_all = [x for p in per.values() for x in p["pos"]]
        geo_all = [x for p in per.values() for x in p["geo"]]
        exhaustive = n_img * (n_img - 1) // 2
        rep = {**head, "photos": n_img, "places": len(n_place), "generate_s": round(gen_s, 1),
               "wall_s": round(wall, 1), "timing": timing,
               "stage_s": {k: round(v, 1) for k, v in pm["seconds"].items()}, "stage_loadavg": pm["loadavg"],
               "pairs_matched": n_pairs, "pairs_verified": pm["match"].get("verified"),
               "pairs_exhaustive": exhaustive, "pairs_matched/exhaustive": round(n_pairs / max(1, exhaustive), 4),
               "places_with_one_model": sum(p["models"] == 1 for p in places.values()),
               "models": len(models),
               "models_mixing_places": sum(len(m["places"]) > 1 for m in models),
               "registered": sum(m["images"] for m in models),
               "registered_place_photos": sum(p["registered"] for p in places.values()),
               "rot_err_deg": _stats(rot_all), "pos_err_m": _stats(pos_all), "geo_err_m": _stats(geo_all),
               "per_place": places, "model_detail": models}
        store.close()
    run_finished(rep)
    print(json.dumps(rep, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(rep, indent=1))


if __name__ == "__main__":
    main()
