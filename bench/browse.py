"""Browsing (issue 34) against synthetic collections' exact cameras and planes, on seeds kept
apart: annotation transfer (IoU of transferred boxes with the true projection), photos-of
recall and precision, related views' directions, paths, orbits and panoramas against ``synth
--capture``'s groups; and the commands' speed on a 1,000-photo indexed database.

    .venv/bin/python bench/browse.py [--tune-seeds 3] [--seeds 101,102,103] [--root /tmp/browse-seeds]
                                     [--captures mixed,orbit,panorama] [--capture-seeds S,...] [--boxes 6]
                                     [--jobs 1]
                                     [--db1000 DB --photos1000 DIR [--runs 3]] [--only accuracy|speed]
                                     [--street 0|1] [--ring N] [--out bench/results/browse.json]

Seeds. Every seed is a fresh world: ``synth --places 2 --per-place 25 --regions 1 --size
480x360 --seed S`` and one collection per capture pattern (``synth --capture C --places 2
--per-place 30 --regions 1 --size 480x360 --seed S``), each indexed to ``reconstruct`` (built
in ``--root``/<kind>-s<S> unless there). ``--tune-seeds`` are the seeds settings were chosen on
(the ``min_fraction`` sweep runs on them only); ``--seeds`` are the report seeds, never used for
choosing: each goal is reported per seed, with the report seeds' worst and mean beside the
tuning seeds'.

Truth: a box drawn on a source photo is sampled on a grid of pixels; each ray is intersected
with the true planes (the nearest hit); the other photo's true view of the box is the true
projection of the samples its true camera sees (occlusion by the planes included), and it truly
sees the box when at least ``--see`` of them are visible. The box centre's hit is the point
photos-of must find. Orbits and panoramas: each true group's share found in the detected group
holding most of it, whether any detected group holds photos of two true groups, and detected
groups of free photos only.

Speed (``--db1000``): the commands as whole processes on a copy of an indexed 1,000-photo
database (``related-views``, ``find-orbits``, ``photos-of`` and ``annotate`` of the largest
model's best-observed photo, the middle half of it as the box): wall and CPU (user + system of
the process) per run, medians, load averages; ``--only speed`` measures only these and
replaces the ``speed_1000`` part of ``--out``, keeping the rest. ``--street`` / ``--ring``
time the related-views and orbits cores on arrays of a synthetic street (:func:`synthetic_street`:
40 orbits, 20 panoramas and 50 viewpoint clusters of free photos, scored against its groups too)
and of a ring of cameras round a cylinder (:func:`synthetic_ring`).
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from measure import loadavg, result_path, run_started, write_report  # noqa: E402

PY = [sys.executable, "-m", "placemine"]


def build(root: Path, kind: str, seed: int) -> Path:
    """The collection of ``kind`` ('synth' or a capture pattern) and ``seed``, indexed to
    ``reconstruct``, in ``root``/<kind>-s<seed> (built unless its database is there)."""
    work = root / f"{kind}-s{seed}"
    db = work / "pm.duckdb"
    tmp = work / "building.duckdb"  # renamed when whole: an interrupted build is not taken for one
    while tmp.exists() and not db.exists() and time.time() - tmp.stat().st_mtime < 1800:
        time.sleep(10)  # another run is building it (a build writes its database every few minutes)
    if db.exists():
        return work
    shutil.rmtree(work, ignore_errors=True)
    shape = ["--per-place", "25"] if kind == "synth" else ["--per-place", "30", "--capture", kind]
    subprocess.run(PY + ["synth", str(work), "--places", "2", *shape, "--regions", "1", "--size", "480x360",
                         "--seed", str(seed)], check=True)
    subprocess.run(PY + ["index", str(work / "images"), "--db", str(tmp), "--until", "reconstruct"], check=True)
    tmp.rename(db)
    return work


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


def score_collection(work: Path, seed: int, boxes: int, see: float, fractions: list[float]) -> dict:
    """Related views, photos-of, annotation transfers and paths of one synthetic collection
    against its ground truth (on a copy of its database); ``fractions``: transfer
    ``min_fraction`` values also scored (the tuning seeds' sweep)."""
    from index.images import read_image_paths
    from index.store import Store
    from placemine.synth import read_ground_truth
    from placemine.synth.visibility import visible_mask
    from sfm.annotate import TransferConfig, annotate, transfers
    from sfm.paths import find_path
    from sfm.views import photo_model, photos_of, read_related, run_related

    report: dict = {"seed": seed}
    copy = Path(f"/tmp/browse-bench-{time.time_ns()}.duckdb")
    shutil.copy(work / "pm.duckdb", copy)
    gt = read_ground_truth(work)
    rng = np.random.default_rng(seed)
    low: list[dict] = []
    false_examples: list[dict] = []
    ious, false_transfers, n_not_seeing, n_seeing, missed = [], 0, 0, 0, 0
    po_tp = po_fp = po_fn = 0
    rel_ok: dict[str, list[bool]] = {}
    t_annotate, t_photos_of, t_transfer = [], [], []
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
            for _ in range(boxes):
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
                    sees = vis.mean() >= see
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
        by_model: dict = {}
        for i in registered:
            by_model.setdefault(photo_model(store, i), []).append(i)
        n_paths = good_paths = no_path = 0
        n_steps, t_path, bad_steps = [], [], []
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
                ok = [st["inliers"] >= 50 and st["angle_deg"] <= 45 for st in res["steps"]]
                good_paths += all(ok)
                bad_steps += [{"from": paths[a], "to": paths[b], **st}
                              for st, k in zip(res["steps"], ok, strict=True) if not k]
    copy.unlink()
    report["paths"] = {"asked": n_paths + no_path, "found": n_paths, "every_step_ok": good_paths,
                       "every_step_ok_share": round(good_paths / n_paths, 4) if n_paths else None,
                       "bad_steps": bad_steps[:8],
                       "mean_steps": round(float(np.mean(n_steps)), 2) if n_steps else None,
                       "seconds_median": round(float(np.median(t_path)), 4) if t_path else None}
    ious_a = np.asarray(ious)
    report["annotations"] = {
        "boxes": len(t_annotate), "photo_box_pairs_truly_seeing": n_seeing,
        "iou_ge_0.7_share": round(float((ious_a >= 0.7).mean()), 4) if len(ious_a) else None,
        "iou_median": round(float(np.median(ious_a)), 4) if len(ious_a) else None,
        "not_transferred_to_seeing": missed,
        "photo_box_pairs_not_seeing": n_not_seeing, "false_transfers": false_transfers,
        "false_transfer_share": round(false_transfers / n_not_seeing, 4) if n_not_seeing else None,
        "low_iou_examples": low[:8],
        "false_transfer_examples": false_examples[:8],
        "annotate_s_median": round(float(np.median(t_annotate)), 4) if t_annotate else None,
        "transfers_s_median": round(float(np.median(t_transfer)), 4) if t_transfer else None}
    if fractions:
        report["annotations"]["min_fraction_sweep"] = {str(f): {
            "iou_ge_0.7_share": round(float((np.asarray(v["iou"]) >= 0.7).mean()), 4) if v["iou"] else None,
            "false_transfer_share": round(v["false"] / n_not_seeing, 4) if n_not_seeing else None}
            for f, v in sweep.items()}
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
    return report


def score_capture(work: Path) -> dict:
    """The orbits stage on a copy of one ``synth --capture`` collection, against its groups."""
    from index.images import read_image_paths
    from index.store import Store
    from placemine.synth import read_ground_truth
    from sfm.readers import read_registrations
    from summarize.orbits import run_orbits
    from summarize.readers import read_capture_groups

    cgt = read_ground_truth(work)
    ccopy = Path(f"/tmp/browse-bench-{time.time_ns()}.duckdb")
    shutil.copy(work / "pm.duckdb", ccopy)
    with Store(ccopy) as store:
        t1 = time.perf_counter()
        counts = run_orbits(store)
        t_orb = time.perf_counter() - t1
        cpaths = read_image_paths(store)
        reg = set(read_registrations(store)["image_id"].tolist())
        found = [[cpaths[i] for i in g["image_ids"]] for g in read_capture_groups(store)]
    ccopy.unlink()
    ctruth = {p: cgt["photos"]["images/" + p].get("capture_group") for p in cpaths.values()}
    return {"photos": len(cpaths), "registered": len(reg), "stage_s": round(t_orb, 3),
            "found": {k: counts[k] for k in ("orbits", "panoramas", "photos")},
            **score_groups(ctruth, found, {cpaths[i] for i in reg})}


# (goal name, where in a seed's report, the goal's bound, True when at least / False when at most)
GOALS = [
    ("transfer_iou_ge_0.7_share", ("annotations", "iou_ge_0.7_share"), 0.9, True),
    ("false_transfer_share", ("annotations", "false_transfer_share"), 0.05, False),
    ("photos_of_recall", ("photos_of", "recall"), 0.9, True),
    ("photos_of_precision", ("photos_of", "precision"), 0.9, True),
    ("related_correct_share", ("related", "all_directional", "correct_share"), 0.9, True),
    ("paths_every_step_ok_share", ("paths", "every_step_ok_share"), 1.0, True),
    ("orbits_recovered_min", ("orbits", "recovered_min"), 0.9, True),
    ("orbits_groups_mixing_two", ("orbits", "mixing_two"), 0, False),
]


def _get(d: dict, keys: tuple):
    for k in keys:
        d = d.get(k) if isinstance(d, dict) else None
    return d


def goal_table(seeds: dict, tune: list[int], fresh: list[int]) -> dict:
    """Per goal: the value on every tuning and report seed, the report seeds' worst and mean,
    and whether the goal holds on every report seed it was measured on (listed)."""
    out = {}
    for name, keys, bound, at_least in GOALS:
        vals = {s: _get(seeds[str(s)], keys) for s in tune + fresh}
        rep = [vals[s] for s in fresh if vals[s] is not None]
        worst = (min(rep) if at_least else max(rep)) if rep else None
        out[name] = {"goal": (">= " if at_least else "<= ") + str(bound),
                     "tune": {str(s): vals[s] for s in tune}, "report": {str(s): vals[s] for s in fresh},
                     "report_worst": worst, "report_mean": round(float(np.mean(rep)), 4) if rep else None,
                     "report_seeds_measured": [s for s in fresh if vals[s] is not None],
                     "met_on_every_report_seed": (bool(rep) and
                                                  (worst >= bound if at_least else worst <= bound))}
    return out


def orbit_summary(per_capture: dict) -> dict:
    """One seed's capture patterns together: the smallest share of a true group recovered and
    the groups mixing two, over every pattern."""
    rec = [v["recovered_min"] for v in per_capture.values() if v["recovered_min"] is not None]
    return {"recovered_min": min(rec) if rec else None,
            "mixing_two": sum(v["mixing_two"] for v in per_capture.values()),
            "free_only": sum(v["free_only"] for v in per_capture.values()),
            "true_groups": sum(v["true_groups"] for v in per_capture.values()),
            "groups_recovered_ge_0.9": sum(v["groups_recovered_ge_0.9"] for v in per_capture.values()),
            "per_capture": per_capture}


def timed_process(cmd: list[str]) -> dict:
    """One whole process: wall seconds, CPU seconds (user + system, its children included) and
    the load averages at its start and end."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    load0 = loadavg()
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed: {r.stderr.strip()[-400:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_s": round(wall, 3), "cpu_s": round(cpu, 3), "loadavg_start": load0, "loadavg_end": loadavg(),
            "stdout": r.stdout}


def pick_photo(db: Path) -> tuple[str, tuple[float, float, float, float], int]:
    """The largest model's photo observing the most points, its middle half as the box (file
    pixels), and the model's size."""
    from index.images import read_image_paths
    from index.store import Store

    with Store(db, read_only=True) as store:
        rid, n = store.con.execute("SELECT reconstruction_id, count(*) FROM image_poses GROUP BY 1 "
                                   "ORDER BY 2 DESC, 1 LIMIT 1").fetchall()[0]
        iid = store.con.execute("SELECT o.image_id FROM observations o JOIN image_poses p USING "
                                "(reconstruction_id, image_id) WHERE o.reconstruction_id = ? GROUP BY 1 "
                                "ORDER BY count(*) DESC, 1 LIMIT 1", [rid]).fetchall()[0][0]
        w, h = store.con.execute("SELECT width, height FROM images WHERE image_id = ?", [iid]).fetchall()[0]
        path = read_image_paths(store, [iid])[iid]
    return path, (w / 4, h / 4, 3 * w / 4, 3 * h / 4), int(n)


def speed_db(db: Path, photos: Path, runs: int) -> dict:
    """The browse commands as whole processes on a copy of ``db`` (see the module doc)."""
    copy = Path(f"/tmp/browse-speed-{time.time_ns()}.duckdb")
    shutil.copy(db, copy)
    try:
        photo, box, model_photos = pick_photo(copy)
        with_db = ["--db", str(copy)]
        box_s = ",".join(f"{v:g}" for v in box)
        cmds = {"related-views": ["related-views", *with_db, "--json"],
                "find-orbits": ["find-orbits", *with_db, "--json"],
                "photos-of": ["photos-of", str(photos / photo), "--box", box_s, *with_db, "--json"],
                "annotate": ["annotate", str(photos / photo), "--box", box_s, "--label", "bench", *with_db, "--json"]}
        out: dict = {"db": str(db), "photos_dir": str(photos), "photo": photo, "box": [round(v, 2) for v in box],
                     "largest_model_photos": model_photos, "runs": runs,
                     "goal": "related-views + find-orbits <= 60 s on 2 cores; photos-of, annotate <= 1 s each"}
        for name, args in cmds.items():
            warm = timed_process(PY + args)  # the first run reads the copy from disk: not counted
            rec = [timed_process(PY + args) for _ in range(runs)]
            last = json.loads(rec[-1].pop("stdout"))
            for r in rec:
                r.pop("stdout", None)
            warm.pop("stdout")
            out[name] = {"wall_s_median": float(np.median([r["wall_s"] for r in rec])),
                         "cpu_s_median": float(np.median([r["cpu_s"] for r in rec])),
                         "runs": rec, "warm_up": warm,
                         "answer": ({"photos": len(last)} if isinstance(last, list) else
                                    {k: v for k, v in last.items() if isinstance(v, int | float | str)})}
        out["related_plus_orbits_wall_s"] = round(out["related-views"]["wall_s_median"] +
                                                  out["find-orbits"]["wall_s_median"], 3)
        out["related_plus_orbits_cpu_s"] = round(out["related-views"]["cpu_s_median"] +
                                                 out["find-orbits"]["cpu_s_median"], 3)
    finally:
        copy.unlink(missing_ok=True)
        Path(str(copy) + ".wal").unlink(missing_ok=True)
    return out


def speed_arrays(street: bool, ring: int) -> dict:
    """The related-views and orbits cores on a synthetic street and ring of cameras (arrays)."""
    from sfm.views import related_views, surface_normal, view_scores
    from summarize.orbits import capture_groups, scene_depths

    out = {}
    if street:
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
        out["speed_street"] = {"photos": len(cams.image_id), "observations": int(len(oi)), "points": int(len(xyz)),
                               "related_core_s": round(t_rel, 2), "relations": int(len(rel["image_id"])),
                               "orbits_core_s": round(t_orb, 2), "related_plus_orbits_s": round(t_rel + t_orb, 2),
                               "loadavg_end": loadavg(), **sc}
    if ring:
        cams, oi, op, xyz = synthetic_ring(ring)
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
        t1 = time.perf_counter()
        ring_groups = capture_groups(cams.centre, cams.R[:, 2, :], cams.R[:, 1, :],
                                     scene_depths(cams.R, cams.t, oi, op, xyz), points=xyz)
        t_orb = time.perf_counter() - t1
        out["speed_ring"] = {"photos": ring, "observations": int(len(oi)), "points": int(len(xyz)),
                             "related_core_s": round(t_rel, 2), "relations": int(len(rel["image_id"])),
                             "orbits_core_s": round(t_orb, 2), "related_plus_orbits_s": round(t_rel + t_orb, 2),
                             "ring_orbits_found": len(ring_groups), "view_scores_200_points_s": round(t_vs, 4),
                             "loadavg_end": loadavg()}
    return out


def score_seed(root: Path, seed: int, boxes: int, see: float, fractions: list[float], captures: list[str]) -> dict:
    """One seed's collections built (when absent) and scored; its record also written to
    ``root``/seed<S>.json for a look."""
    rec = score_collection(build(root, "synth", seed), seed, boxes, see, fractions)
    if captures:
        rec["orbits"] = orbit_summary({c: score_capture(build(root, c, seed)) for c in captures})
    rec["loadavg_end"] = loadavg()
    (root / f"seed{seed}.json").write_text(json.dumps(rec, indent=2) + "\n")
    return rec


def _seeds(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v.strip()]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tune-seeds", default="3", help="Seeds settings were chosen on (comma list).")
    ap.add_argument("--seeds", default="101,102,103", help="Report seeds, never used for choosing (comma list).")
    ap.add_argument("--root", default="/tmp/browse-seeds", help="Where the collections are built (kept).")
    ap.add_argument("--boxes", type=int, default=6, help="Boxes per source photo.")
    ap.add_argument("--jobs", type=int, default=1, help="Seeds scored side by side.")
    ap.add_argument("--see", type=float, default=0.2, help="Share of box samples a photo must truly see.")
    ap.add_argument("--fractions", default="0.2,0.25,0.3",
                    help="Transfer min_fraction values also scored, on the tuning seeds only.")
    ap.add_argument("--captures", default="mixed,orbit,panorama", help="Capture patterns scored ('' : none).")
    ap.add_argument("--capture-seeds", help="Seeds whose capture patterns are scored (default: every seed).")
    ap.add_argument("--db1000", type=Path, help="An indexed 1,000-photo database (copied, never written).")
    ap.add_argument("--photos1000", type=Path, help="Its photos folder (the path given to placemine index).")
    ap.add_argument("--runs", type=int, default=3, help="Runs per command of the speed part (median).")
    ap.add_argument("--street", type=int, default=0, help="Time the cores on the 1,000-camera street (1).")
    ap.add_argument("--ring", type=int, default=0, help="Cameras of the ring the cores are timed on (0: skip).")
    ap.add_argument("--only", choices=["accuracy", "speed"],
                    help="Run one part; --out's speed_1000 (its own run) is kept unless measured.")
    ap.add_argument("--out", default=str(result_path("browse.json")))
    args = ap.parse_args()
    if args.only != "accuracy" and (args.db1000 is None) != (args.photos1000 is None):
        ap.error("--db1000 and --photos1000 go together")
    if args.only == "speed" and args.db1000 is None:
        ap.error("--only speed needs --db1000 and --photos1000")

    old = json.loads(Path(args.out).read_text()) if Path(args.out).exists() else {}
    report = {"bench": "browse", **run_started()}
    if args.only == "speed":
        report = {**old, "speed_1000": {**run_started(), **speed_db(args.db1000, args.photos1000, args.runs),
                                        "finished": time.strftime("%Y-%m-%d %H:%M:%S"), "loadavg_end": loadavg()}}
        Path(args.out).write_text(json.dumps(report, indent=2, default=str) + "\n")
        print(json.dumps(report["speed_1000"], indent=2, default=str))
        return

    tune, fresh = _seeds(args.tune_seeds), _seeds(args.seeds)
    if set(tune) & set(fresh):
        ap.error(f"seeds {sorted(set(tune) & set(fresh))} are both tuning and report seeds")
    root = Path(args.root)
    fractions = [float(v) for v in args.fractions.split(",") if v]
    captures = [c for c in args.captures.split(",") if c]
    report.update({"tune_seeds": tune, "report_seeds": fresh, "captures": captures, "seeds": {}})
    cap_seeds = _seeds(args.capture_seeds) if args.capture_seeds is not None else tune + fresh
    report["capture_seeds"] = cap_seeds
    jobs = [(root, s, args.boxes, args.see, fractions if s in tune else [], captures if s in cap_seeds else [])
            for s in tune + fresh]
    if args.jobs > 1:  # seeds side by side (their timings then share the cores)
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(args.jobs) as ex:
            recs = list(ex.map(score_seed, *zip(*jobs, strict=True)))
    else:
        recs = [score_seed(*j) for j in jobs]
    for s, rec in zip(tune + fresh, recs, strict=True):
        report["seeds"][str(s)] = rec
    report["goals"] = goal_table(report["seeds"], tune, fresh)
    if "speed_1000" in old:  # its own run's figures (started, load), unless measured again below
        report["speed_1000"] = old["speed_1000"]
    if args.only != "accuracy" and args.db1000 is not None:
        report["speed_1000"] = {**run_started(), **speed_db(args.db1000, args.photos1000, args.runs),
                                "loadavg_end": loadavg()}
    report.update(speed_arrays(bool(args.street), args.ring))
    write_report(report, args.out)


if __name__ == "__main__":
    main()
