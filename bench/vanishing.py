"""Vanishing points, calibration from lines, the focal prior and single view metrology, measured.

1. **Accuracy** on a synthetic collection (exact K and R, 1,600 x 1,200 photos): the share of
   photos with a focal length, the share of those within 5 % of the truth, the vertical within
   2 degrees among photos reporting it (lines alone, and with the EXIF focal as the hint the
   stage gets), and the time per photo on one core (CPU seconds of this process, and wall).
2. **Metrology** on the same photos: for each photo whose lines give the vertical vanishing
   point and the horizon, the tallest facade edge in view is the reference and every other
   facade edge (known heights, ground truth ``planes``) a target, their pixels projected from
   the true camera: relative height errors.
3. **Calibration prior**: one synthetic collection rendered twice, with and without its EXIF
   focal length (``synth --exif-focal-fraction 0``), indexed through reconstruct; the one
   without EXIF reconstructed with ``--focal-prior exif`` (no prior: COLMAP's guess) and
   ``auto`` (the vanishing points' focal): registered photos, median camera-centre error
   after a similarity to the true centres, median focal error, side by side.
4. **Real photos with EXIF focal** (``../shared/data``: Lund, Sceaux, Berlin, Maupertuis and
   the geotagged set): the vanishing-point focal length against EXIF's.

    .venv/bin/python bench/vanishing.py [--json bench/results/vanishing.json] [--skip-prior]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from measure import close_report, result_path, run_started, timed  # noqa: E402

REAL_SETS = ("opensfm_lund", "sceaux_castle", "opensfm_berlin", "kapture_maupertuis", "geotagged_misc")


def _angle_deg(a, b) -> float:
    return math.degrees(math.acos(min(1.0, abs(float(np.dot(a, b))) / float(np.linalg.norm(a) * np.linalg.norm(b)))))


def _pct(x, ndigits=3):
    return round(float(x), ndigits)


def _facade_edges(place: dict) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """(bottom, top, height_m) of the left and right vertical edges of every facade."""
    out = []
    for pl in place["planes"]:
        if pl["kind"] != "facade":
            continue
        o, u, v = (np.asarray(pl[k], np.float64) for k in ("origin", "u_axis", "v_axis"))
        w, h = pl["size_m"]
        for top in (o, o + w * u):
            out.append((top + h * v, top, float(h)))
    return out


def accuracy_and_metrology(root: Path, cfg) -> dict:
    import cv2

    from placemine.synth import read_ground_truth
    from sfm import metrology
    from sfm.vanishing import analyse_file

    cv2.setNumThreads(1)
    gt = read_ground_truth(root)
    rows = []
    rel_err = []
    for rel, rec in gt["photos"].items():
        if rec["R"] is None:
            continue
        K, R, t = (np.asarray(rec[k], np.float64) for k in ("K", "R", "t"))
        w, h = rec["width"], rec["height"]
        c0, t0 = time.process_time(), time.perf_counter()
        res = analyse_file(str(root / rel), w, h, cfg)
        cpu, wall = time.process_time() - c0, time.perf_counter() - t0
        hinted = analyse_file(str(root / rel), w, h, cfg, focal_hint_px=rec["focal_px"])
        up = R @ [0, 0, 1.0]
        row = {"cpu_s": cpu, "wall_s": wall,
               "focal_err": None if res.focal_px is None else abs(res.focal_px / rec["focal_px"] - 1),
               "up_err_deg": None if res.up_camera is None else _angle_deg(res.up_camera, up),
               "up_err_hint_deg": None if hinted.up_camera is None else _angle_deg(hinted.up_camera, up)}
        rows.append(row)
        # metrology: pixels of the true facade edges, heights from the tallest one in view
        vert = res.vanishing_points[res.axis == 2] if len(res.vanishing_points) else np.zeros((0, 4))
        if not len(vert) or res.horizon is None:
            continue
        edges = []
        for b, tp, hgt in _facade_edges(gt["places"][rec["place"]]):
            pts = np.stack([b, tp]) @ R.T + t
            if np.any(pts[:, 2] < 1.0):
                continue
            px = pts @ K.T
            px = px[:, :2] / px[:, 2:3]
            if np.all((px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= -0.5 * h) & (px[:, 1] < 1.5 * h)):
                edges.append((px[0], px[1], hgt))
        heights = sorted({round(e[2], 3) for e in edges})
        if len(heights) < 2:
            continue
        ref = max(edges, key=lambda e: e[2])
        targets = [e for e in edges if abs(e[2] - ref[2]) > 1e-3]
        got = metrology.heights_from_reference((ref[0], ref[1]), ref[2], [(e[0], e[1]) for e in targets],
                                               vert[0, :3], res.horizon)
        rel_err += [abs(g / e[2] - 1) for g, e in zip(got, targets, strict=True) if np.isfinite(g)]
    n = len(rows)
    fe = np.array([r["focal_err"] for r in rows if r["focal_err"] is not None])
    ue = np.array([r["up_err_deg"] for r in rows if r["up_err_deg"] is not None])
    uh = np.array([r["up_err_hint_deg"] for r in rows if r["up_err_hint_deg"] is not None])
    cpu = np.array([r["cpu_s"] for r in rows])
    wall = np.array([r["wall_s"] for r in rows])
    rel = np.array(rel_err)
    return {
        "photos": n, "size": [gt["config"]["width"], gt["config"]["height"]],
        "focal_reported_share": _pct(len(fe) / n), "focal_within_5pct_share": _pct(np.mean(fe < 0.05)),
        "focal_median_rel_err": _pct(np.median(fe), 4),
        "vertical_reported_share": _pct(len(ue) / n), "vertical_within_2deg_share": _pct(np.mean(ue < 2.0)),
        "vertical_median_err_deg": _pct(np.median(ue)),
        "with_exif_hint": {"vertical_reported_share": _pct(len(uh) / n),
                           "vertical_within_2deg_share": _pct(np.mean(uh < 2.0)),
                           "vertical_median_err_deg": _pct(np.median(uh))},
        "seconds_per_photo": {"cpu_median": _pct(np.median(cpu)), "cpu_p90": _pct(np.percentile(cpu, 90)),
                              "wall_median": _pct(np.median(wall))},
        "metrology": {"measurements": int(len(rel)), "median_rel_err": _pct(np.median(rel), 4) if len(rel) else None,
                      "within_3pct_share": _pct(np.mean(rel < 0.03)) if len(rel) else None,
                      "p90_rel_err": _pct(np.percentile(rel, 90), 4) if len(rel) else None},
    }


def _model_errors(db: Path, gt: dict) -> dict:
    """Registered photos, median camera-centre error (similarity to the truth per model), and the
    median relative error of the reconstructed focal lengths."""
    from index.store import Store
    from sfm.colmap import sim3_from_points

    with Store(db, read_only=True) as store:
        rows = store.con.execute(
            "SELECT p.reconstruction_id, i.path, p.cx, p.cy, p.cz, c.focal_px, c.focal_prior FROM image_poses p "
            "JOIN images i USING (image_id) JOIN cameras c USING (reconstruction_id, image_id)").fetchall()
    by_rec: dict = {}
    for rid, path, x, y, z, f, prior in rows:
        by_rec.setdefault(rid, []).append(("images/" + path, np.array([x, y, z]), f, prior))
    errs, ferrs, priors = [], [], {}
    for items in by_rec.values():
        truth = np.array([gt["photos"][p]["center_enu"] for p, *_ in items])
        est = np.array([c for _, c, _, _ in items])
        for p, _, f, prior in items:
            ferrs.append(abs(f / gt["photos"][p]["focal_px"] - 1))
            priors[prior] = priors.get(prior, 0) + 1
        if len(items) >= 3:
            s, R, t = sim3_from_points(est, truth)
            errs += np.linalg.norm(est @ R.T * s + t - truth, axis=1).tolist()
    return {"registered": len(rows), "models": len(by_rec),
            "median_centre_err_m": _pct(np.median(errs), 4) if errs else None,
            "median_focal_rel_err": _pct(np.median(ferrs), 4) if ferrs else None, "focal_priors": priors}


def model_check(db: Path, root: Path) -> dict:
    """`measure`'s check from the model: heights of facade edges (pixels projected from the
    true camera, >= 90 % of each edge visible) from the geo-registered model's points alone."""
    from index.images import image_ids_with_hash
    from index.photofiles import probe_bytes
    from index.store import Store
    from placemine.synth import build_scene, read_ground_truth, texture_detail
    from placemine.synth.visibility import visible_mask
    from sfm import read_photo_model
    from sfm.metrology import heights_from_photo_model

    gt = read_ground_truth(root)
    cfg = gt["config"]
    errs, n_edges = [], 0
    with Store(db, read_only=True) as store:
        for rel, rec in gt["photos"].items():
            with open(root / rel, "rb") as fh:
                ids = image_ids_with_hash(store, probe_bytes(fh.read())["content_hash"])
            model = read_photo_model(store, ids[0]) if ids else None
            if model is None:
                continue
            K, R, t = (np.asarray(rec[k], np.float64) for k in ("K", "R", "t"))
            w, h = rec["width"], rec["height"]
            place = next(int(k) for k in range(cfg["places"]) if _place_name(k, cfg["regions"]) == rec["place"])
            planes = build_scene(cfg["seed"], cfg["regions"], place, texture_detail(w)).planes
            for pl in gt["places"][rec["place"]]["planes"]:
                if pl["kind"] != "facade":
                    continue
                o, u, v = (np.asarray(pl[k], np.float64) for k in ("origin", "u_axis", "v_axis"))
                for frac in (0.2, 0.4, 0.6, 0.8):  # vertical lines across the facade
                    top = o + frac * pl["size_m"][0] * u
                    bottom = top + pl["size_m"][1] * v
                    pts = np.stack([bottom, top]) @ R.T + t
                    if np.any(pts[:, 2] < 1.0):
                        continue
                    px = pts @ K.T
                    px = px[:, :2] / px[:, 2:3]
                    if not np.all((px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)):
                        continue
                    along = [bottom + (top - bottom) * q for q in np.linspace(0.02, 0.98, 9)]
                    if visible_mask(planes, {"K": K, "R": R, "t": t, "width": w, "height": h},
                                    np.array(along)).mean() < 0.9:
                        continue
                    n_edges += 1
                    got = heights_from_photo_model(model, [(px[0], px[1])])[0]
                    if got is not None:
                        errs.append(abs(got["height_m"] / pl["size_m"][1] - 1))
    e = np.array(errs)
    return {"visible_edges": n_edges, "with_model_height": int(len(e)),
            "median_rel_err": _pct(np.median(e), 4) if len(e) else None,
            "within_5pct_share": _pct(np.mean(e < 0.05)) if len(e) else None}


def _place_name(place: int, regions: int) -> str:
    from placemine.synth import place_name

    return place_name(place, regions)


def calibration_prior(work: Path, args, timing: dict) -> dict:
    from sfm_common import run_placemine

    from index.store import Store
    from placemine.synth import SynthConfig, generate
    from sfm.reconstruct import ReconstructConfig, run_reconstruct
    from sfm.vanishing import VanishingConfig
    from sfm.vanishing_stage import run_vanishing

    out: dict = {}
    base = dict(places=args.prior_places, per_place=args.prior_per_place, regions=2, width=1024, height=768,
                seed=args.seed + 1)
    gts = {}
    for name, frac in (("exif", 1.0), ("no_exif", 0.0)):
        with timed(timing, f"prior_{name}_generate"):
            gts[name] = generate(work / name, SynthConfig(**base, exif_focal_fraction=frac), workers=args.workers)
        for p in (work / f"{name}.duckdb", work / f"{name}.duckdb.wal"):
            p.unlink(missing_ok=True)  # a fresh index (a kept folder of an earlier run)
        with timed(timing, f"prior_{name}_index"):
            # exhaustive pairs, as `placemine index` matches a collection this small
            run_placemine(work / f"{name}.duckdb", work / name / "images", max_image_size=1024, exhaustive=True,
                          workers=args.workers, focal_prior="exif")
    out["with_exif"] = _model_errors(work / "exif.duckdb", gts["exif"])
    with timed(timing, "model_check"):
        out["model_check"] = model_check(work / "exif.duckdb", work / "exif")
    out["no_exif_no_prior"] = _model_errors(work / "no_exif.duckdb", gts["no_exif"])
    with Store(work / "no_exif.duckdb") as store:
        with timed(timing, "prior_vanishing"):
            vp = run_vanishing(store, VanishingConfig(), workers=args.workers)
        with timed(timing, "prior_reconstruct_auto"):
            run_reconstruct(store, ReconstructConfig(focal_prior="auto"), workers=args.workers, redo=True)
    out["no_exif_vanishing_prior"] = _model_errors(work / "no_exif.duckdb", gts["no_exif"])
    out["no_exif_vanishing_prior"]["vanishing_focal_share"] = _pct(vp["with_focal"] / max(1, vp["photos"]))
    out["photos"] = args.prior_places * args.prior_per_place
    out["size"] = [1024, 768]
    return out


def real_sets(data: Path, cfg) -> dict:
    from index.photofiles import probe_bytes
    from sfm.vanishing import analyse_file

    out = {}
    for ds in REAL_SETS:
        d = data / ds
        if not d.is_dir():
            continue
        rows = []
        for dp, _, files in os.walk(d):
            for fn in sorted(files):
                if not fn.lower().endswith((".jpg", ".jpeg")):
                    continue
                path = os.path.join(dp, fn)
                with open(path, "rb") as fh:
                    probe = probe_bytes(fh.read())
                if not probe.get("ok") or not probe.get("focal_px"):
                    continue
                res = analyse_file(path, probe["width"], probe["height"], cfg)
                rows.append((probe["focal_px"], res.focal_px))
        got = np.array([abs(v / e - 1) for e, v in rows if v is not None])
        out[ds] = {"photos_with_exif_focal": len(rows), "vp_focal_reported": int(len(got)),
                   "median_rel_diff": _pct(np.median(got), 4) if len(got) else None,
                   "within_5pct": int(np.sum(got < 0.05)), "within_10pct": int(np.sum(got < 0.10))}
    return out


def _true_focals(data: Path) -> dict[str, dict[str, float]]:
    """``{set: {photo file: true focal (px)}}`` of the real sets with calibrated intrinsics:
    Strecha's ground-truth cameras and Sceaux's ``K.txt``."""
    out: dict[str, dict[str, float]] = {}
    for scene in ("fountain-P11", "Herz-Jesus-P8"):
        d = data / "strecha" / scene
        if (d / "gt_cameras").is_dir():
            out[f"strecha/{scene}"] = {
                str(d / "images" / f.name.removesuffix(".camera")):
                    float(np.mean([float(v) for v in np.array((d / "gt_cameras" / f.name).read_text().split()[:9],
                                                              float)[[0, 4]]]))
                for f in sorted((d / "gt_cameras").iterdir()) if f.name.endswith(".camera")}
    k = data / "sceaux_castle" / "K.txt"
    if k.is_file():
        vals = [float(v) for v in k.read_text().split()]
        f = (vals[0] + vals[4]) / 2
        out["sceaux_castle"] = {str(p): f for p in sorted((data / "sceaux_castle" / "images").iterdir())
                                if p.suffix.lower() in (".jpg", ".jpeg")}
    return out


def real_truth(data: Path, cfg) -> dict:
    """The vanishing-point focal length against calibrated intrinsics (and EXIF's where any)."""
    from index.photofiles import probe_bytes
    from sfm.vanishing import analyse_file

    out = {}
    for name, photos in _true_focals(data).items():
        vp, ex = [], []
        for path, f_true in photos.items():
            with open(path, "rb") as fh:
                probe = probe_bytes(fh.read())
            res = analyse_file(path, probe["width"], probe["height"], cfg)
            if res.focal_px is not None:
                vp.append(abs(res.focal_px / f_true - 1))
            if probe.get("focal_px"):
                ex.append(abs(probe["focal_px"] / f_true - 1))
        vp_a = np.array(vp)
        out[name] = {"photos": len(photos), "vp_focal_reported": len(vp),
                     "vp_median_rel_err": _pct(np.median(vp_a), 4) if len(vp) else None,
                     "vp_within_5pct": int(np.sum(vp_a < 0.05)), "vp_within_10pct": int(np.sum(vp_a < 0.10)),
                     "exif_median_rel_err": _pct(np.median(ex), 4) if ex else None}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--places", type=int, default=8)
    ap.add_argument("--per-place", type=int, default=8)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--prior-places", type=int, default=3)
    ap.add_argument("--prior-per-place", type=int, default=12)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--skip-prior", action="store_true")
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[1] / ".." / "shared" / "data"))
    ap.add_argument("--keep", default=None)
    ap.add_argument("--json", default=str(result_path(__file__)))
    args = ap.parse_args()
    from placemine.synth import SynthConfig, generate
    from sfm.vanishing import VanishingConfig

    cfg = VanishingConfig()
    report = run_started()
    report["config"] = {k: getattr(cfg, k) for k in cfg.__dataclass_fields__}
    timing: dict = {}
    report["timing"] = timing
    work = Path(args.keep or tempfile.mkdtemp(prefix="vanishing-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    acc = work / "accuracy"
    with timed(timing, "accuracy_generate"):
        if not (acc / "ground_truth.json").exists():
            generate(acc, SynthConfig(places=args.places, per_place=args.per_place, regions=4, width=1600,
                                      height=1200, seed=args.seed), workers=args.workers)
    with timed(timing, "accuracy"):
        report["synthetic"] = accuracy_and_metrology(acc, cfg)
    with timed(timing, "real"):
        report["real_exif"] = real_sets(Path(args.data).resolve(), cfg)
        report["real_calibrated"] = real_truth(Path(args.data).resolve(), cfg)
    if not args.skip_prior:
        report["calibration_prior"] = calibration_prior(work, args, timing)
    close_report(report, args.json, work=work, keep=bool(args.keep))


if __name__ == "__main__":
    main()
