"""Browsing (issue 34) against a synthetic collection's exact cameras and planes:
annotation transfer (IoU of transferred boxes with the true projection), photos-of recall and
precision, related views' directions, orbits and panoramas against ``synth --capture``'s
groups, and speed.

    .venv/bin/python bench/browse.py [--work /tmp/browse-synth] [--places 2] [--per-place 25]
                                     [--captures mixed,orbit,panorama] [--capture-work /tmp/browse-capture]
                                     [--out bench/results/browse.json]

The collection (``placemine synth`` + ``placemine index --until reconstruct``) is built in
``--work`` unless it is there. Truth: a box drawn on a source photo is sampled on a grid of
pixels; each ray is intersected with the true planes (the nearest hit); the other photo's
true view of the box is the true projection of the samples its true camera sees (occlusion by
the planes included), and it truly sees the box when at least ``--see`` of them are visible.
The box centre's hit is the point photos-of must find. Speed at 1,000 photos is measured on
arrays of a synthetic ring of 1,000 cameras around a cylinder of points (the core the stage
runs), since indexing 1,000 photos does not fit this machine's session.

Orbits and panoramas: a collection per capture pattern (``synth --capture C --places 2
--per-place 30 --regions 1 --size 480x360 --seed 3``, indexed to ``reconstruct``; built in
``--capture-work``/C unless there); each true group's share found in the detected group holding
most of it, whether any detected group holds photos of two true groups, and detected groups
of free photos only. Speed at 1,000 photos: related views and orbits on the arrays of a
synthetic street (:func:`synthetic_street`: 40 orbits, 20 panoramas and 50 viewpoint clusters
of free photos, 10 / 10 / 8 photos each), scored against its groups too.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from measure import result_path, run_started, write_report  # noqa: E402


def build(work: Path, places: int, per_place: int) -> Path:
    db = work / "pm.duckdb"
    if db.exists():
        return db
    py = [sys.executable, "-m", "placemine"]
    subprocess.run(py + ["synth", str(work), "--places", str(places), "--per-place", str(per_place),
                         "--regions", "1", "--size", "480x360", "--seed", "3"], check=True)
    subprocess.run(py + ["index", str(work / "images"), "--db", str(db), "--until", "reconstruct"], check=True)
    return db


def build_capture(work: Path, capture: str) -> Path:
    db = work / "pm.duckdb"
    if db.exists():
        return db
    py = [sys.executable, "-m", "placemine"]
    subprocess.run(py + ["synth", str(work), "--places", "2", "--per-place", "30", "--regions", "1",
                         "--size", "480x360", "--seed", "3", "--capture", capture], check=True)
    subprocess.run(py + ["index", str(work / "images"), "--db", str(db), "--until", "reconstruct"], check=True)
    return db


def score_groups(truth: dict, found: list[list], registered: set | None = None) -> dict:
    """Detected groups against true ones.

    truth : {photo: true group or None} ; found : [[photo, ...], ...] detected groups.
    Per true group: the share of its photos in the detected group holding most of them
    (``recovered``) and of its registered ones; a detected group ``mixes`` when it holds photos
    of two true groups; ``free_only`` groups hold no true group's photo; ``free_in_groups``
    counts free photos put in a group beside true members.
    """
    members: dict = {}
    for p, g in truth.items():
        if g is not None:
            members.setdefault(g, set()).add(p)
    per = {}
    for g, mem in sorted(members.items()):
        best = max((len(mem & set(f)) for f in found), default=0)
        reg = mem & registered if registered is not None else mem
        best_reg = max((len(reg & set(f)) for f in found), default=0)
        per[g] = {"photos": len(mem), "registered": len(reg), "recovered": round(best / len(mem), 4),
                  "recovered_of_registered": round(best_reg / len(reg), 4) if reg else None}
    labels = [{truth.get(p) for p in f} - {None} for f in found]
    rec = [v["recovered"] for v in per.values()]
    return {"true_groups": len(per), "found_groups": len(found),
            "groups_recovered_ge_0.9": sum(r >= 0.9 for r in rec),
            "recovered_min": min(rec) if rec else None,
            "recovered_mean": round(float(np.mean(rec)), 4) if rec else None,
            "mixing_two": sum(len(labs) > 1 for labs in labels),
            "free_only": sum(len(labs) == 0 for labs in labels),
            "free_in_groups": sum(truth.get(p) is None for f, labs in zip(found, labels, strict=True) if labs
                                  for p in f),
            "per_group": per}


def synthetic_street(n_orbits: int = 40, n_panoramas: int = 20, n_free: int = 50, seed: int = 0):
    """A street front (the plane y = 0, facades 12 m high) photographed by orbits of 10 cameras
    around a point on it (10-20 m, 60-90 degrees of arc), panoramas of 10 photos (one spot 15-25
    m out, 60-80 degrees of turn) and clusters of 8 free photos around a viewpoint (centres
    jittered by 7 % of the distance, aims by 5 %), each in a slot of its own 40 m of street.
    A camera observes 30 % of the street's points in its frame (focal 500 px, 640x480).

    Returns cams (:class:`sfm.views.Cameras`), obs rows (image, point), xyz and the true group
    (or None) of each camera row."""
    from sfm.views import Cameras, project

    rng = np.random.default_rng(seed)
    kinds = ["orbit"] * n_orbits + ["panorama"] * n_panoramas + ["free"] * n_free
    kinds = [kinds[i] for i in rng.permutation(len(kinds))]
    length = 40.0 * len(kinds)
    n_pts = int(length * 100)
    xyz = np.column_stack([rng.uniform(-20, length + 20, n_pts), np.zeros(n_pts), rng.uniform(0, 12, n_pts)])

    def look(c, target):
        fwd = (target - c) / np.linalg.norm(target - c)
        right = np.cross(fwd, [0, 0, 1.0])
        right /= np.linalg.norm(right)
        return np.stack([right, np.cross(fwd, right), fwd])

    C, R, truth = [], [], []
    for k, kind in enumerate(kinds):
        x0 = 40.0 * k + 20
        if kind == "orbit":
            P = np.array([x0, 0.0, rng.uniform(3, 6)])
            r, mid, span = rng.uniform(10, 20), rng.uniform(-15, 15), rng.uniform(60, 90)
            for a in np.radians(mid + np.linspace(-span / 2, span / 2, 10) + rng.normal(0, 1, 10)):
                c = P + r * (1 + rng.normal(0, 0.02)) * np.array([np.sin(a), -np.cos(a), 0])
                c[2] = 1.6
                C.append(c)
                R.append(look(c, P + rng.normal(0, 0.01 * r, 3)))
                truth.append(f"orbit{k}")
        elif kind == "panorama":
            spot = np.array([x0, -rng.uniform(15, 25), 1.6])
            mid, span = rng.uniform(-10, 10), rng.uniform(60, 80)
            for h in np.radians(mid + np.linspace(-span / 2, span / 2, 10) + rng.normal(0, 0.5, 10)):
                c = spot + rng.normal(0, 0.03, 3)
                C.append(c)
                R.append(look(c, c + [np.sin(h), np.cos(h), 0.05]))
                truth.append(f"panorama{k}")
        else:
            d = rng.uniform(12, 30)
            az = np.radians(rng.uniform(-40, 40))
            tgt = np.array([x0, 0.0, rng.uniform(3, 5)])
            for _ in range(8):
                c = tgt + d * np.array([np.sin(az), -np.cos(az), 0]) + rng.normal(0, 0.07 * d, 3) * [1, 1, 0]
                c[2] = 1.6
                C.append(c)
                R.append(look(c, tgt + rng.normal(0, 0.05 * d, 3) * [1, 1, 0.5]))
                truth.append(None)
    C, R = np.asarray(C), np.asarray(R)
    n = len(C)
    cams = Cameras(image_id=np.arange(1, n + 1), R=R, t=-np.einsum("kab,kb->ka", R, C), centre=C,
                   focal_px=np.full(n, 500.0), cx_px=np.full(n, 320.0), cy_px=np.full(n, 240.0),
                   k1=np.zeros(n), k2=np.zeros(n), width=np.full(n, 640.0), height=np.full(n, 480.0))
    order = np.argsort(xyz[:, 0])
    xs = xyz[order, 0]
    oi, op = [], []
    for r in range(n):
        lo, hi = np.searchsorted(xs, [C[r, 0] - 80, C[r, 0] + 80])
        near = order[lo:hi]
        px, z = project(cams, r, xyz[near])
        ok = (z > 0) & (px[:, 0] >= 0) & (px[:, 0] <= 640) & (px[:, 1] >= 0) & (px[:, 1] <= 480)
        keep = near[ok]
        keep = keep[rng.random(len(keep)) < 0.3]
        oi.append(np.full(len(keep), r))
        op.append(keep)
    return cams, np.concatenate(oi), np.concatenate(op), xyz, truth


def ray_hits(planes, K, R, t, px: np.ndarray) -> np.ndarray:
    """(N, 3) the nearest plane hit of each pixel's ray (NaN where none); px OpenCV pixels."""
    C = -R.T @ t
    d = (R.T @ (np.linalg.inv(K) @ np.column_stack([px, np.ones(len(px))]).T)).T
    best = np.full(len(px), np.inf)
    out = np.full((len(px), 3), np.nan)
    for pl in planes:
        o, u, v, n = (np.asarray(pl[k], np.float64) for k in ("origin", "u_axis", "v_axis", "normal"))
        w, h = pl["size_m"]
        den = d @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            s = ((o - C) @ n) / den
        X = C + s[:, None] * d
        a, b = (X - o) @ u, (X - o) @ v
        ok = np.isfinite(s) & (s > 1e-6) & (a >= 0) & (a <= w) & (b >= 0) & (b <= h) & (s < best)
        best[ok] = s[ok]
        out[ok] = X[ok]
    return out


def iou(a, b) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    ua = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / ua if ua > 0 else 0.0


def synthetic_ring(n: int = 1000, n_points: int = 20000, seed: int = 0):
    """A ring of ``n`` cameras around a cylinder of points, each looking at the axis, with 30 %
    of the points it sees (front side, inside the image) as observations."""
    from sfm.views import Cameras, project

    rng = np.random.default_rng(seed)
    a = rng.uniform(0, 2 * np.pi, n_points)
    xyz = np.column_stack([10 * np.cos(a), 10 * np.sin(a), rng.uniform(-5, 5, n_points)])
    normals = np.column_stack([np.cos(a), np.sin(a), np.zeros(n_points)])
    th = np.sort(rng.uniform(0, 2 * np.pi, n))
    rad = rng.uniform(25, 40, n)
    C = np.column_stack([rad * np.cos(th), rad * np.sin(th), rng.uniform(-2, 2, n)])
    Rs = []
    for c in C:
        z = -c / np.linalg.norm(c)
        x = np.cross(z, [0, 0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        Rs.append(np.stack([x, y, z]))
    R = np.asarray(Rs)
    cams = Cameras(image_id=np.arange(1, n + 1), R=R, t=-np.einsum("kab,kb->ka", R, C), centre=C,
                   focal_px=rng.uniform(400, 900, n), cx_px=np.full(n, 320.0), cy_px=np.full(n, 240.0),
                   k1=np.zeros(n), k2=np.zeros(n), width=np.full(n, 640.0), height=np.full(n, 480.0))
    oi, op = [], []
    for r in range(n):
        px, z = project(cams, r, xyz)
        ok = (z > 0) & (px[:, 0] >= 0) & (px[:, 0] <= 640) & (px[:, 1] >= 0) & (px[:, 1] <= 480) \
            & (((C[r] - xyz) * normals).sum(1) > 0)
        keep = np.flatnonzero(ok)
        keep = keep[rng.random(len(keep)) < 0.3]  # a photo observes some of the points it sees
        oi.append(np.full(len(keep), r))
        op.append(keep)
    return cams, np.concatenate(oi), np.concatenate(op), xyz


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--work", default="/tmp/browse-synth")
    ap.add_argument("--places", type=int, default=2)
    ap.add_argument("--per-place", type=int, default=25)
    ap.add_argument("--boxes", type=int, default=6, help="Boxes per source photo.")
    ap.add_argument("--see", type=float, default=0.2, help="Share of box samples a photo must truly see.")
    ap.add_argument("--fractions", default="0.2,0.25,0.3", help="Transfer min_fraction values also scored.")
    ap.add_argument("--ring", type=int, default=1000, help="Cameras of the speed ring (0: skip).")
    ap.add_argument("--captures", default="mixed,orbit,panorama", help="Capture patterns scored ('' : none).")
    ap.add_argument("--capture-work", default="/tmp/browse-capture")
    ap.add_argument("--street", type=int, default=1, help="Time related views + orbits on the 1,000-photo "
                                                          "street (0: skip).")
    ap.add_argument("--out", default=str(result_path("browse.json")))
    args = ap.parse_args()

    from index.images import read_image_paths
    from index.store import Store
    from placemine.synth import read_ground_truth
    from placemine.synth.visibility import visible_mask
    from sfm.annotate import TransferConfig, annotate, transfers
    from sfm.views import photo_model, photos_of, read_related, related_views, run_related

    report = {"bench": "browse", **run_started()}
    work = Path(args.work)
    db = build(work, args.places, args.per_place)
    copy = Path(f"/tmp/browse-bench-{time.time_ns()}.duckdb")
    shutil.copy(db, copy)
    gt = read_ground_truth(work)
    rng = np.random.default_rng(0)
    low: list[dict] = []
    false_examples: list[dict] = []
    ious, false_transfers, n_not_seeing, n_seeing, missed = [], 0, 0, 0, 0
    po_tp = po_fp = po_fn = 0
    rel_ok: dict[str, list[bool]] = {}
    t_annotate, t_photos_of, t_transfer = [], [], []
    fractions = [float(v) for v in args.fractions.split(",") if v]
    sweep = {f: {"iou": [], "false": 0} for f in fractions}
    with Store(copy) as store:
        t0 = time.perf_counter()
        counts = run_related(store)
        report["related_stage"] = {**counts, "seconds": round(time.perf_counter() - t0, 3)}
        paths = read_image_paths(store)
        truth = {iid: gt["photos"]["images/" + p] for iid, p in paths.items() if "images/" + p in gt["photos"]}
        registered = [i for i in sorted(truth) if photo_model(store, i) is not None]
        report["photos"] = len(truth)
        report["registered"] = len(registered)

        def cam(i):
            g = truth[i]
            return np.asarray(g["K"]), np.asarray(g["R"]), np.asarray(g["t"])

        # --- related views against the true centres -------------------------------------------
        for i in registered:
            K, R, t = cam(i)
            C = -R.T @ t
            planes = gt["places"][truth[i]["place"]]["planes"]
            xc = ray_hits(planes, K, R, t, np.array([[K[0, 2], K[1, 2]]]))[0]
            for name, others in read_related(store, i).items():
                for o in others:
                    Ko, Ro, to = cam(o)
                    Co = -Ro.T @ to
                    d = R @ (Co - C)
                    if name in ("left", "right", "up", "down"):
                        ok = {"right": d[0] > 0, "left": d[0] < 0, "down": d[1] > 0, "up": d[1] < 0}[name]
                    elif name in ("closer", "wider") and np.isfinite(xc).all():
                        size_s = K[0, 0] / truth[i]["width"] / np.linalg.norm(xc - C)
                        size_o = Ko[0, 0] / truth[o]["width"] / np.linalg.norm(xc - Co)
                        ok = size_o > size_s if name == "closer" else size_o < size_s
                    else:
                        continue
                    rel_ok.setdefault(name, []).append(bool(ok))

        # --- annotations and photos-of against the true projections -----------------------------
        sources = registered[:: max(1, len(registered) // 10)]
        for s in sources:
            K, R, t = cam(s)
            W, H = truth[s]["width"], truth[s]["height"]
            planes = gt["places"][truth[s]["place"]]["planes"]
            others = [o for o in registered if o != s and truth[o]["place"] == truth[s]["place"]]
            for _ in range(args.boxes):
                bw, bh = rng.uniform(0.2, 0.4) * W, rng.uniform(0.2, 0.4) * H
                x0, y0 = rng.uniform(0, W - bw), rng.uniform(0, H - bh)
                box = (x0, y0, x0 + bw, y0 + bh)
                gx, gy = np.meshgrid(np.linspace(x0, x0 + bw, 15), np.linspace(y0, y0 + bh, 15))
                X = ray_hits(planes, K, R, t, np.column_stack([gx.ravel(), gy.ravel()]) - 0.5)
                X = X[np.isfinite(X).all(1)]
                centre = ray_hits(planes, K, R, t, np.array([[x0 + bw / 2 - 0.5, y0 + bh / 2 - 0.5]]))[0]
                if len(X) < 20 or not np.isfinite(centre).all():
                    continue
                try:
                    t1 = time.perf_counter()
                    a = annotate(store, s, box, f"box{s}")
                    t_annotate.append(time.perf_counter() - t1)
                except ValueError:
                    continue  # too few reconstructed points in the box (sky, bare ground)
                t1 = time.perf_counter()
                got = {r["image_id"]: r for r in transfers(store, annotation_id=a["annotation_id"])}
                t_transfer.append(time.perf_counter() - t1)
                alt = {f: {r["image_id"]: r["box"] for r in transfers(store, cfg=TransferConfig(min_fraction=f),
                                                                     annotation_id=a["annotation_id"])}
                       for f in fractions}
                t1 = time.perf_counter()
                hits = {h["image_id"] for h in photos_of(store, s, box)} - {s}
                t_photos_of.append(time.perf_counter() - t1)
                for o in others:
                    Ko, Ro, to = cam(o)
                    cam_o = {"K": Ko, "R": Ro, "t": to, "width": truth[o]["width"], "height": truth[o]["height"]}
                    vis = visible_mask(planes, cam_o, X)
                    sees = vis.mean() >= args.see
                    if sees:
                        n_seeing += 1
                        px = (Ko @ (Ro @ X[vis].T + to[:, None])).T
                        px = px[:, :2] / px[:, 2:] + 0.5  # OpenCV -> corner-origin pixels
                        tb = [max(px[:, 0].min(), 0), max(px[:, 1].min(), 0),
                              min(px[:, 0].max(), truth[o]["width"]), min(px[:, 1].max(), truth[o]["height"])]
                        for f in fractions:
                            sweep[f]["iou"].append(iou(alt[f][o], tb) if o in alt[f] else 0.0)
                        if o in got:
                            ious.append(iou(got[o]["box"], tb))
                            if ious[-1] < 0.7:
                                low.append({"source": paths[s], "photo": paths[o], "box": [round(v, 1) for v in box],
                                            "got": got[o]["box"], "true": [round(float(v), 1) for v in tb],
                                            "true_share": round(float(vis.mean()), 3), "iou": round(ious[-1], 3)})
                        else:
                            missed += 1
                            ious.append(0.0)
                    else:
                        n_not_seeing += 1
                        false_transfers += o in got
                        for f in fractions:
                            sweep[f]["false"] += o in alt[f]
                        if o in got:
                            false_examples.append({"source": paths[s], "photo": paths[o], "box": [round(v, 1) for v in box],
                                                   "got": got[o]["box"], "n_points": got[o]["n_points"],
                                                   "true_share": round(float(vis.mean()), 3)})
                    cvis = bool(visible_mask(planes, cam_o, centre[None])[0])
                    po_tp += cvis and o in hits
                    po_fp += (not cvis) and o in hits
                    po_fn += cvis and o not in hits
        # --- paths: random pairs of photos of a model ------------------------------------------------
        from sfm.paths import find_path

        by_model: dict = {}
        for i in registered:
            by_model.setdefault(photo_model(store, i), []).append(i)
        n_paths = good_paths = no_path = 0
        n_steps, t_path = [], []
        for members in by_model.values():
            for _ in range(20 if len(members) > 1 else 0):
                a, b = (int(v) for v in rng.choice(members, 2, replace=False))
                t1 = time.perf_counter()
                try:
                    res = find_path(store, a, b)
                except LookupError:
                    no_path += 1
                    continue
                t_path.append(time.perf_counter() - t1)
                n_paths += 1
                n_steps.append(len(res["steps"]))
                good_paths += all(st["inliers"] >= 50 and st["angle_deg"] <= 45 for st in res["steps"])
        report["paths"] = {"asked": n_paths + no_path, "found": n_paths, "every_step_ok": good_paths,
                           "mean_steps": round(float(np.mean(n_steps)), 2) if n_steps else None,
                           "seconds_median": round(float(np.median(t_path)), 4) if t_path else None}
        ious_a = np.asarray(ious)
        report["annotations"] = {
            "boxes": len(t_annotate), "photo_box_pairs_truly_seeing": n_seeing,
            "iou_ge_0.7_share": round(float((ious_a >= 0.7).mean()), 4) if len(ious_a) else None,
            "iou_median": round(float(np.median(ious_a)), 4) if len(ious_a) else None,
            "not_transferred_to_seeing": missed,
            "photo_box_pairs_not_seeing": n_not_seeing,
            "false_transfer_share": round(false_transfers / n_not_seeing, 4) if n_not_seeing else None,
            "low_iou_examples": low[:8],
            "false_transfer_examples": false_examples[:8],
            "annotate_s_median": round(float(np.median(t_annotate)), 4) if t_annotate else None,
            "transfers_s_median": round(float(np.median(t_transfer)), 4) if t_transfer else None,
            "min_fraction_sweep": {str(f): {
                "iou_ge_0.7_share": round(float((np.asarray(v["iou"]) >= 0.7).mean()), 4) if v["iou"] else None,
                "false_transfer_share": round(v["false"] / n_not_seeing, 4) if n_not_seeing else None}
                for f, v in sweep.items()}}
        report["photos_of"] = {
            "recall": round(po_tp / (po_tp + po_fn), 4) if po_tp + po_fn else None,
            "precision": round(po_tp / (po_tp + po_fp), 4) if po_tp + po_fp else None,
            "tp": po_tp, "fp": po_fp, "fn": po_fn,
            "seconds_median": round(float(np.median(t_photos_of)), 4) if t_photos_of else None}
        report["related"] = {k: {"given": len(v), "correct_share": round(float(np.mean(v)), 4)}
                             for k, v in sorted(rel_ok.items())}
        allv = [x for v in rel_ok.values() for x in v]
        report["related"]["all_directional"] = {"given": len(allv),
                                                "correct_share": round(float(np.mean(allv)), 4) if allv else None}
    copy.unlink()

    report["orbits"] = {}
    for cap in [c for c in args.captures.split(",") if c]:
        from sfm.readers import read_registrations
        from summarize.orbits import run_orbits
        from summarize.readers import read_capture_groups

        cw = Path(args.capture_work) / cap
        cdb = build_capture(cw, cap)
        cgt = read_ground_truth(cw)
        ccopy = Path(f"/tmp/browse-bench-{time.time_ns()}.duckdb")
        shutil.copy(cdb, ccopy)
        with Store(ccopy) as store:
            t1 = time.perf_counter()
            counts = run_orbits(store)
            t_orb = time.perf_counter() - t1
            cpaths = read_image_paths(store)
            reg = set(read_registrations(store)["image_id"].tolist())
            found = [[cpaths[i] for i in g["image_ids"]] for g in read_capture_groups(store)]
        ccopy.unlink()
        ctruth = {p: cgt["photos"]["images/" + p].get("capture_group") for p in cpaths.values()}
        report["orbits"][cap] = {"photos": len(cpaths), "registered": len(reg), "stage_s": round(t_orb, 3),
                                 "found": {k: counts[k] for k in ("orbits", "panoramas", "photos")},
                                 **score_groups(ctruth, found, {cpaths[i] for i in reg})}

    if args.street:
        from summarize.orbits import capture_groups, scene_depths

        cams, oi, op, xyz, struth = synthetic_street()
        t1 = time.perf_counter()
        rel = related_views(cams, oi, op, xyz)
        t_rel = time.perf_counter() - t1
        t1 = time.perf_counter()
        groups = capture_groups(cams.centre, cams.R[:, 2, :], cams.R[:, 1, :],
                                scene_depths(cams.R, cams.t, oi, op, xyz), points=xyz)
        t_orb = time.perf_counter() - t1
        sc = score_groups(dict(enumerate(struth)), [list(g["rows"]) for g in groups])
        sc.pop("per_group")
        report["speed_street"] = {"photos": len(cams.image_id), "observations": int(len(oi)), "points": int(len(xyz)),
                                  "related_core_s": round(t_rel, 2), "relations": int(len(rel["image_id"])),
                                  "orbits_core_s": round(t_orb, 2), "related_plus_orbits_s": round(t_rel + t_orb, 2),
                                  **sc}

    if args.ring:
        from sfm.views import surface_normal, view_scores

        cams, oi, op, xyz = synthetic_ring(args.ring)
        t1 = time.perf_counter()
        rel = related_views(cams, oi, op, xyz)
        t_rel = time.perf_counter() - t1
        pts = op[oi == 0][:200]
        seen = np.zeros((len(cams.image_id), len(pts)), bool)
        col = np.full(len(xyz), -1)
        col[pts] = np.arange(len(pts))
        m = col[op] >= 0
        seen[oi[m], col[op[m]]] = True
        t1 = time.perf_counter()
        view_scores(cams, xyz[pts], seen, surface_normal(xyz[pts], cams.centre[0]))
        t_vs = time.perf_counter() - t1
        from summarize.orbits import capture_groups, scene_depths

        t1 = time.perf_counter()
        ring_groups = capture_groups(cams.centre, cams.R[:, 2, :], cams.R[:, 1, :],
                                     scene_depths(cams.R, cams.t, oi, op, xyz), points=xyz)
        t_orb = time.perf_counter() - t1
        report["speed_ring"] = {"photos": args.ring, "observations": int(len(oi)), "points": int(len(xyz)),
                                "related_core_s": round(t_rel, 2), "relations": int(len(rel["image_id"])),
                                "orbits_core_s": round(t_orb, 2), "related_plus_orbits_s": round(t_rel + t_orb, 2),
                                "ring_orbits_found": len(ring_groups),
                                "view_scores_200_points_s": round(t_vs, 4)}
    write_report(report, args.out)


if __name__ == "__main__":
    main()
