"""Time-lapses (issue 35): alignment, lasting change, stabilisation, speed.

Parts (``--part``, repeatable; default all):

- ``fixed``: a synthetic webcam (``placemine.synth.fixed_spot``: one fixed spot, shake,
  daylight and seasons, passing occluders in 30 % of the photos, a facade patch repainted
  half-way): alignment; the lasting change told apart by a detector on the generator-known
  patch (>= 95 % of the frames before its date without it, >= 95 % after with it,
  :func:`detect_changes`); the temporal filter against the occluder-free photos (``clean/``,
  warped the same way).
- ``time``: ``placemine synth --time-span --lasting-changes 4 --transients 0.3`` collections,
  one per seed of :data:`TIME_SEEDS` (tuning seeds and report seeds): alignment, every
  lasting change judged on the frames where it has >= 3 frames on each side of its date, the
  filter against the occluder-free twins.
- ``model``: a synthetic place photographed around one viewpoint (``placemine synth
  --viewpoints 1``, dated EXIF): photos in a model, warped through their shared 3D points.
- ``webcam``: the three real webcams of ``../shared/data/webcam_tilde`` (dated).
- ``internet``: Sacre Coeur and the phototourism sample (``../shared/data``), undated: the
  copies get dates assigned here (one per 10 days in file-name order) and say so.
- ``speed``: ``placemine timelapse`` on a 200-photo viewpoint cluster at 640x480 (a
  synthetic webcam), whole process: medians of ``--speed-runs`` runs, wall and CPU (the
  children's user + system time), with the load average of each.

Alignment: between each output frame and its reference frame (the reference photo at the
frame size), SIFT (OpenCV, ratio 0.8) matches, RANSAC homography inliers at 8 px, and the
median distance between the matched points of the inliers: 0 when the frame sits exactly on
the reference. Reported per time-lapse: the median over frames and the share of frames
within 2 px.

    .venv/bin/python bench/timelapse.py [--part fixed --part model ...] [--keep DIR] [--json out.json]
        [--speed-runs 5]
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from measure import loadavg, result_path, run_finished, run_started, timed  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
if not SHARED.is_dir():
    SHARED = Path("/work/shared/data")
PY = sys.executable


def placemine(*args: str) -> str:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([PY, "-m", "placemine", *args], capture_output=True, text=True, env=env)
    if r.returncode != 0:
        raise RuntimeError(f"placemine {' '.join(args)} failed: {r.stderr.strip()[-800:]}")
    return r.stdout


def index(photos: Path, db: Path, *extra: str) -> dict:
    if db.exists():
        return {"reused": True}
    t0 = time.perf_counter()
    placemine("index", str(photos), "--db", str(db), "--skip", "describe", *extra)
    return {"seconds": round(time.perf_counter() - t0, 1)}


def alignment_px(frame: np.ndarray, ref: np.ndarray) -> tuple[float, int]:
    """Median distance (px) between SIFT matches of a frame and its reference that are RANSAC
    homography inliers, and how many there are (NaN, 0 when fewer than 8)."""
    import cv2

    sift = cv2.SIFT_create(4000)
    g1 = cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY)
    g2 = cv2.cvtColor(ref, cv2.COLOR_RGB2GRAY)
    k1, d1 = sift.detectAndCompute(g1, None)
    k2, d2 = sift.detectAndCompute(g2, None)
    if d1 is None or d2 is None or len(k1) < 8 or len(k2) < 8:
        return float("nan"), 0
    pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d2, k=2)
    good = [m for m, n in (p for p in pairs if len(p) == 2) if m.distance < 0.8 * n.distance]
    if len(good) < 8:
        return float("nan"), 0
    p1 = np.float64([k1[m.queryIdx].pt for m in good])
    p2 = np.float64([k2[m.trainIdx].pt for m in good])
    H, mask = cv2.findHomography(p1, p2, cv2.RANSAC, 8.0)
    if H is None:
        return float("nan"), 0
    inl = mask.reshape(-1).astype(bool)
    if inl.sum() < 8:
        return float("nan"), int(inl.sum())
    return float(np.median(np.linalg.norm(p1[inl] - p2[inl], axis=1))), int(inl.sum())


def measure_alignment(db: Path) -> list[dict]:
    """Alignment of every stored time-lapse's frames."""
    from PIL import Image

    from index.imageio import load_image
    from index.images import read_images
    from index.store import Store
    from summarize.readers import read_timelapses

    out = []
    with Store(db, read_only=True) as store:
        tls = read_timelapses(store)
        im = read_images(store, None, ["path", "root"])
    files = {int(i): os.path.join(str(r), str(p)) for i, p, r in zip(im["image_id"], im["path"], im["root"], strict=True)}
    for t in tls:
        ref, _ = load_image(files[t["reference_image_id"]], max_size=max(t["width"], t["height"]))
        ref = ref[: t["height"], : t["width"]]
        per = []
        for f in t["frames"]:
            if f["image_id"] == t["reference_image_id"]:
                continue
            frame = np.asarray(Image.open(f["file"]).convert("RGB"))
            px, n = alignment_px(frame, ref)
            per.append({"photo": f["photo"], "warp": f["warp"], "alignment_px": round(px, 3), "inliers": n,
                        "residual_px": round(float(f["residual_px"]), 3)})
        vals = np.array([p["alignment_px"] for p in per if np.isfinite(p["alignment_px"])])
        warps: dict = {}
        for p in per:
            warps[p["warp"]] = warps.get(p["warp"], 0) + 1
        out.append({"place": t["place"], "view_cluster": t["view_cluster"], "reference": t["reference"],
                    "frames": t["n_frames"], "taken_from": str(t["taken_from"]), "taken_to": str(t["taken_to"]),
                    "warps": warps, "measured_frames": int(len(vals)),
                    "median_alignment_px": round(float(np.median(vals)), 3) if len(vals) else None,
                    "share_within_2px": round(float(np.mean(vals <= 2.0)), 3) if len(vals) else None,
                    "median_residual_px": round(float(np.median([p["residual_px"] for p in per])), 3) if per else None,
                    "per_frame": per})
    return out


def _print_alignment(name: str, rows: list[dict]) -> None:
    for r in rows:
        print(f"  {name}: place {r['place']} view {r['view_cluster']}: {r['frames']} frames "
              f"{r['taken_from'][:10]}..{r['taken_to'][:10]} warps {r['warps']}: median alignment "
              f"{r['median_alignment_px']} px over {r['measured_frames']} frames "
              f"({r['share_within_2px']} within 2 px), median fit residual {r['median_residual_px']} px")


def index_timelapse_align(name: str, photos: Path, work: Path, res: dict, *timelapse_args: str) -> Path:
    """Index ``photos`` into ``work/pm.duckdb`` (reused when there), make its time-lapses into
    ``work/tl`` and measure their alignment (into ``res``); returns the database."""
    db = work / "pm.duckdb"
    with timed(res, "index") as t:
        t.update(index(photos, db))
    with timed(res, "timelapse"):
        res["timelapse_text"] = placemine("timelapse", "--db", str(db), "--out", str(work / "tl"),
                                          *timelapse_args).splitlines()
    print(f"  {name}: " + f"\n  {name}: ".join(res["timelapse_text"]))
    res["alignment"] = measure_alignment(db)
    _print_alignment(name, res["alignment"])
    return db


# --- parts -------------------------------------------------------------------------------------


def part_fixed(base: Path, rep: dict) -> None:
    """Synthetic webcam: alignment, change detection, stabilisation."""
    from placemine.synth.fixed_spot import FixedSpotConfig, generate_fixed_spot

    work = base / "fixed"
    cfg = FixedSpotConfig(photos=40, width=640, height=480, days=240, transients=0.3, change_at=0.5, seed=1)
    gt = generate_fixed_spot(work, cfg) if not (work / "fixed_spot.json").exists() else \
        json.loads((work / "fixed_spot.json").read_text())
    res: dict = {"config": gt["config"]}
    db = index_timelapse_align("fixed", work / "images", work, res)
    res["change"] = change_detection(db, gt)
    c = res["change"]
    print(f"  fixed: lasting change ({c['detector']}): absent in {c['absent_before']:.1%} of "
          f"{c['frames_before']} frames before {c['date'][:10]}, present in {c['present_after']:.1%} of "
          f"{c['frames_after']} after")
    res["stabilisation"] = stabilisation(db, work, lambda p, f: str(work / gt["photos"]["images/" + p]["clean"]))
    s = res["stabilisation"]
    _print_stabilisation("fixed", s)
    rep["fixed"] = res


def _frames(db: Path, k: int = 0) -> tuple[dict, list[np.ndarray], dict]:
    from PIL import Image

    from index.images import read_images
    from index.store import Store
    from summarize.readers import read_timelapses

    with Store(db, read_only=True) as store:
        t = read_timelapses(store)[k]
        im = read_images(store, None, ["path"])
    paths = dict(zip(im["image_id"].tolist(), im["path"].tolist(), strict=True))
    return t, [np.asarray(Image.open(f["file"]).convert("RGB")) for f in t["frames"]], paths


def _grid_features(frame: np.ndarray, cells: np.ndarray, n_cells: int) -> np.ndarray:
    """Log mean colour of each grid cell of a region: (n_cells, 3) float64."""
    x = frame.reshape(-1, 3).astype(np.float64)
    sums = np.zeros((n_cells, 3))
    np.add.at(sums, cells[:, 1], x[cells[:, 0]])
    counts = np.bincount(cells[:, 1], minlength=n_cells)[:, None]
    return np.log(sums / np.maximum(counts, 1) + 1.0)


def _state_distance(F: np.ndarray, S: np.ndarray, P: np.ndarray, SP: np.ndarray) -> float:
    """How far a frame's region (cells ``F``) is from a state's (``P``), its light matched
    first: the per-channel gain (a log offset) that takes the frame's static cells ``S`` to
    the state's ``SP`` is their median difference. Mean absolute log difference."""
    g = np.median(SP - S, axis=0)
    return float(np.abs(F + g - P).mean())


def _region_cells(mask: np.ndarray, cell_px: int = 8, min_share: float = 0.6) -> tuple[np.ndarray, int]:
    """Pixels of ``mask`` (eroded by 2 px: alignment tolerance) grouped in ``cell_px`` cells
    the region fills to ``min_share``: ((P, 2) int (flat pixel, cell), number of cells)."""
    import cv2

    m = cv2.erode(mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    h, w = m.shape
    ys, xs = np.nonzero(m)
    cell = (ys // cell_px) * ((w + cell_px - 1) // cell_px) + xs // cell_px
    ids, inv, cnt = np.unique(cell, return_inverse=True, return_counts=True)
    keep = cnt >= min_share * cell_px * cell_px
    remap = np.full(len(ids), -1)
    remap[keep] = np.arange(keep.sum())
    c = remap[inv]
    sel = c >= 0
    return np.c_[(ys * w + xs)[sel], c[sel]], int(keep.sum())


DETECTOR = ("nearest state (log mean colour of 8 px cells, light matched on the static scene; leave-one-out "
            "medians) among the states of its own region")


def detect_changes(frames: list[np.ndarray], taken: list, changes: list[tuple[np.ndarray, dt.datetime]]) -> list[dict]:
    """Whether each lasting change is in each frame, told from its region of the frames.

    A region the generator knows (its mask in the frame) goes through a state per change that
    alters it: before the first, between each two, after the last. For change ``c`` its own
    region is its mask less the masks of later changes (they alter those pixels again; the
    whole mask when that leaves under 30 %), and the states it goes through are those of the
    changes whose masks overlap it. A frame's appearance there (log mean colour of 8 px
    cells) is compared with each state's (the per-cell median over the frames of that state,
    the frame itself left out): the nearest state (mean absolute difference) is the frame's,
    and ``c`` is present in it when that state comes on or after ``c``'s date. So each change
    is decided against the states just before and after its own date within its own region,
    not against whatever split the frames most (an earlier change, snow, dusk). Checked
    against the date: ``absent_before`` / ``present_after`` are the shares of the frames
    before / after it told right.

    Parameters
    ----------
    frames : list of (h, w, 3) uint8, in date order
    taken : list of datetime, per frame
    changes : list of (mask (h, w) bool, date)

    Returns
    -------
    list of dict, one per change (``measured`` False with ``why`` when its region is too small)
    """
    import cv2

    out = []
    # the static scene: away from every change, covered in every frame (its light, not its
    # content, differs between frames)
    anywhere = np.zeros(frames[0].shape[:2], np.uint8)
    for m, _ in changes:
        anywhere |= m.astype(np.uint8)
    covered = np.all([f.max(-1) > 0 for f in frames], axis=0)
    static = covered & ~cv2.dilate(anywhere, np.ones((31, 31), np.uint8)).astype(bool)
    static_cells, n_static = _region_cells(static)
    for mask, date in changes:
        later = np.zeros_like(mask)
        for m, d in changes:
            if d > date:
                later |= m
        own = mask & ~later
        whole = own.sum() < 0.3 * mask.sum()
        if whole:
            own = mask
        cells, n_cells = _region_cells(own)
        if n_cells < 4:
            out.append({"measured": False, "why": "region too small in the frame", "date": date.isoformat()})
            continue
        bounds = sorted({d for m, d in changes if (m & own).any()} | {date})
        state = np.array([sum(t >= d for d in bounds) for t in taken])
        mine = bounds.index(date) + 1  # the first state with c
        F = np.array([_grid_features(f, cells, n_cells) for f in frames])
        S = np.array([_grid_features(f, static_cells, n_static) for f in frames])
        present = np.zeros(len(frames), bool)
        nearest = np.zeros(len(frames), int)
        for k in range(len(frames)):
            best, best_s = np.inf, -1
            for s in np.unique(state):
                sel = (state == s) & (np.arange(len(frames)) != k)
                if not sel.any():
                    continue
                dist = _state_distance(F[k], S[k], np.median(F[sel], axis=0), np.median(S[sel], axis=0))
                if dist < best:
                    best, best_s = dist, s
            present[k] = best_s >= mine
            nearest[k] = best_s
        after = np.array([t >= date for t in taken])
        out.append({"measured": True, "detector": DETECTOR,
                    "date": date.isoformat(), "region_px": int(mask.sum()), "own_region_px": int(own.sum()),
                    "later_changes_excluded": not whole, "states": len(np.unique(state)),
                    "frames_before": int((~after).sum()), "frames_after": int(after.sum()),
                    "absent_before": round(float(np.mean(~present[~after])), 3) if (~after).any() else None,
                    "present_after": round(float(np.mean(present[after])), 3) if after.any() else None,
                    "state_per_frame": state.tolist(), "nearest_state_per_frame": nearest.tolist()})
    return out


def change_detection(db: Path, gt: dict) -> dict:
    """The synthetic webcam's repainted patch (its box mapped into the reference frame)."""
    t, frames, paths = _frames(db)[:3]
    M = np.array(gt["photos"]["images/" + paths[t["reference_image_id"]]]["view_to_photo"])
    x0, y0, x1, y1 = gt["change"]["box_view"]
    q = np.array([[x0, y0, 1], [x1, y0, 1], [x1, y1, 1], [x0, y1, 1]], float) @ M.T
    mask = _polygon_mask(q[:, :2] / q[:, 2:] * (t["width"] / gt["config"]["width"]), frames[0].shape[:2])
    return detect_changes(frames, [f["taken"] for f in t["frames"]],
                          [(mask, dt.datetime.fromisoformat(gt["change"]["date"]))])[0]


def _polygon_mask(px: np.ndarray, shape: tuple) -> np.ndarray:
    import cv2
    from scipy.spatial import ConvexHull

    hull = px[ConvexHull(px).vertices] if len(px) >= 3 else px
    m = np.zeros(shape, np.uint8)
    cv2.fillPoly(m, [np.round(hull).astype(np.int32)], 1)
    return m.astype(bool)


def stabilisation(db: Path, work: Path, clean_file) -> dict:
    """Filtered and unfiltered warped frames against the same photos without occluders
    (``clean_file(path) -> file``), warped and colour-matched by the same warps (mean
    absolute difference over the pixels every version covers, 0..255), on the largest
    viewpoint cluster."""
    from index.images import read_images
    from index.store import Store
    from summarize.timelapse import TimelapseConfig
    from summarize.timelapse_stage import plan_clusters, render_cluster

    cfg = TimelapseConfig()
    with Store(db, read_only=True) as store:
        plan = max(plan_clusters(store, cfg), key=lambda p: len(p.frames))
        im = read_images(store, None, ["path", "root"])
    files = {int(i): os.path.join(str(r), str(p)) for i, p, r in zip(im["image_id"], im["path"], im["root"], strict=True)}
    clean = {i: clean_file(str(p), files[i]) for i, p in zip(im["image_id"].tolist(), im["path"], strict=True)}
    got = render_cluster(plan, files, cfg, work / "stab" / "with", keep_warped=True)
    truth = render_cluster(plan, clean, cfg, work / "stab" / "clean", keep_warped=True)
    from PIL import Image

    filt = [np.asarray(Image.open(f).convert("RGB")) for f in got["files"]]
    e_f, e_u, e_fo, e_uo, s_f, s_u, e_fc, e_uc = [], [], [], [], [], [], [], []
    half = cfg.window // 2
    occluded = [got["valid"][k] & truth["valid"][k] & (np.abs(got["warped"][k].astype(np.float32)
                                                              - truth["warped"][k]).mean(-1) > 30)
                for k in range(len(plan.frames))]
    occ_any = [np.any(occluded[max(0, k - half):k + half + 1], axis=0) for k in range(len(plan.frames))]
    for k in range(len(plan.frames)):
        v = got["valid"][k] & truth["valid"][k]
        c = truth["warped"][k].astype(np.float32)
        df = np.abs(filt[k].astype(np.float32) - c).mean(-1)
        du = np.abs(got["warped"][k].astype(np.float32) - c).mean(-1)
        e_f.append(df[v].mean())
        e_u.append(du[v].mean())
        s_f.append(float((df[v] ** 2).mean()))
        s_u.append(float((du[v] ** 2).mean()))
        occ = v & (du > 30)  # where an occluder changed the warped photo
        if occ.any():
            e_fo.append(df[occ].mean())
            e_uo.append(du[occ].mean())
        # where the window's frames show no occluder: what the filter costs everywhere (the
        # median of several photos is none of them: their noise, light and resampling differ)
        calm = v & ~occ_any[k]
        e_fc.append(df[calm].mean())
        e_uc.append(du[calm].mean())
    f, u = float(np.mean(e_f)), float(np.mean(e_u))
    rf, ru = float(np.sqrt(np.mean(s_f))), float(np.sqrt(np.mean(s_u)))
    return {"filtered_mad": round(f, 3), "unfiltered_mad": round(u, 3), "ratio": round(f / u, 3),
            "filtered_rmse": round(rf, 3), "unfiltered_rmse": round(ru, 3), "ratio_rmse": round(rf / ru, 3),
            "filtered_mad_occluded": round(float(np.mean(e_fo)), 2) if e_fo else None,
            "unfiltered_mad_occluded": round(float(np.mean(e_uo)), 2) if e_uo else None,
            "filtered_mad_calm": round(float(np.mean(e_fc)), 3), "unfiltered_mad_calm": round(float(np.mean(e_uc)), 3),
            "window": cfg.window, "window_days": cfg.window_days, "frames": len(plan.frames)}


def _print_stabilisation(name: str, s: dict) -> None:
    print(f"  {name}: difference from the occluder-free photos over {s['frames']} frames: mean abs filtered "
          f"{s['filtered_mad']:.2f} vs unfiltered warped {s['unfiltered_mad']:.2f} (ratio {s['ratio']:.2f}); RMS "
          f"{s['filtered_rmse']:.2f} vs {s['unfiltered_rmse']:.2f} (ratio {s['ratio_rmse']:.2f}); in the pixels an "
          f"occluder changed: mean abs {s['filtered_mad_occluded']} vs {s['unfiltered_mad_occluded']}; where no frame of "
          f"the window has one: {s['filtered_mad_calm']} vs {s['unfiltered_mad_calm']}")


# Seeds of the synthtime collections: the detector and the filter's settings were chosen
# looking at the tuning seeds only; the report seeds were made and measured after.
TIME_SEEDS = {"tuning": (5, 6), "report": (7, 8)}
# A lasting change is judged where the time-lapse has this many frames on each side of its
# date: with fewer, a state of the place is no more frames than a passer-by is (the median's
# half window is 2) and a leave-one-out state of one frame has no frame left to stand for it.
MIN_SIDE_FRAMES = 3


def part_time(base: Path, rep: dict) -> None:
    """``placemine synth`` with time (daylight, seasons, four lasting changes per place,
    transients), one collection per seed of :data:`TIME_SEEDS`: the changes told apart on the
    frames, the filter against the occluder-free twins."""
    res: dict = {"synth": "1 place x 60 photos, --viewpoints 1, 640x480, --time-span 2015-01-01:2016-12-31, "
                          "--lasting-changes 4, --transients 0.3 --transient-truth",
                 "index_settings": "--skip describe --skip vanishing-points --max-features 1024 -k 8 "
                                   "(the machine's budget)",
                 "min_side_frames": MIN_SIDE_FRAMES, "seeds": {}}
    for role, seeds in TIME_SEEDS.items():
        for seed in seeds:
            print(f"  time: seed {seed} ({role})")
            res["seeds"][str(seed)] = {"role": role, **_time_seed(base / "time" / f"s{seed}", seed)}
    for role in TIME_SEEDS:
        rows = [c for r in res["seeds"].values() if r["role"] == role for c in r["changes"] if c.get("judged")]
        shares = [min(c["absent_before"], c["present_after"]) for c in rows]
        res[role] = {"seeds": list(TIME_SEEDS[role]), "changes_judged": len(rows),
                     "changes_passing": int(sum(v >= 0.95 for v in shares)),
                     "worst_share": round(min(shares), 3) if shares else None,
                     "changes_seen_not_judged": sum(1 for r in res["seeds"].values() if r["role"] == role
                                                    for c in r["changes"] if c.get("measured") and not c["judged"])}
        g = res[role]
        print(f"  time ({role} seeds {g['seeds']}): {g['changes_passing']} of {g['changes_judged']} changes with "
              f">= {MIN_SIDE_FRAMES} frames each side pass (>= 95 % absent before and present after; worst "
              f"{g['worst_share']}); {g['changes_seen_not_judged']} seen with fewer frames on a side")
    rep["time"] = res


def _time_seed(work: Path, seed: int) -> dict:
    if not (work / "ground_truth.json").exists():
        placemine("synth", str(work), "--places", "1", "--per-place", "60", "--regions", "1", "--viewpoints", "1",
                  "--seed", str(seed), "--size", "640x480", "--time-span", "2015-01-01:2016-12-31",
                  "--lasting-changes", "4", "--transients", "0.3", "--transient-truth")
    gt = json.loads((work / "ground_truth.json").read_text())
    res: dict = {}
    db = work / "pm.duckdb"
    with timed(res, "index") as t:
        t.update(index(work / "images", db, "--skip", "vanishing-points", "--max-features", "1024", "-k", "8"))
    index_timelapse_align(f"time s{seed}", work / "images", work, res)
    res["changes"] = synth_changes(db, gt)
    for c in res["changes"]:
        if c.get("measured"):
            c["judged"] = min(c["frames_before"], c["frames_after"]) >= MIN_SIDE_FRAMES
            ok = c["judged"] and min(c["absent_before"], c["present_after"]) >= 0.95
            print(f"  time s{seed}: view {c['view_cluster']}, {c['kind']} change on {c['date'][:10]} "
                  f"({c['own_region_px']} of {c['region_px']} px its own, {c['states']} states): absent in "
                  f"{c['absent_before']} of {c['frames_before']} frames before, present in {c['present_after']} of "
                  f"{c['frames_after']} after" + ("" if c["judged"] else " (not judged: too few frames on a side)")
                  + (" PASS" if ok else ""))
        else:
            print(f"  time s{seed}: view {c.get('view_cluster')}, change on {c.get('date', '')[:10]}: "
                  f"not measured ({c['why']})")

    def clean(path: str, file: str) -> str:
        rel = "images/" + path
        if gt["photos"][rel].get("transients"):
            return str(work / "clean" / Path(path).with_suffix(".png"))
        return file

    res["stabilisation"] = stabilisation(db, work, clean)
    _print_stabilisation(f"time s{seed}", res["stabilisation"])
    return res


def synth_changes(db: Path, gt: dict) -> list[dict]:
    """Every lasting change of the collection's place seen in a time-lapse's reference view
    (its corners projected with the reference's true camera, >= 80 % inside the frame)."""
    from index.store import Store
    from summarize.readers import read_timelapses

    with Store(db, read_only=True) as store:
        n = len(read_timelapses(store))
    out = []
    for k in range(n):
        t, frames, paths = _frames(db, k)
        cam = gt["photos"]["images/" + paths[t["reference_image_id"]]]
        rows, seen = change_masks(gt["places"][cam["place"]].get("changes", []), cam, t["width"], frames[0].shape[:2])
        got = iter(detect_changes(frames, [f["taken"] for f in t["frames"]], seen))
        out += [{"view_cluster": t["view_cluster"], **r, **(next(got) if r.pop("seen") else {})} for r in rows]
    return out


def change_masks(changes: list[dict], cam: dict, width: int, shape: tuple) -> tuple[list[dict], list]:
    """Each change's region in a reference view of ``width`` px (``cam``: its true camera):
    ``rows`` (kind, date, ``seen``, and ``measured``/``why`` when not seen) and the seen ones'
    ``(mask, date)``."""
    K, R, tt = np.array(cam["K"]), np.array(cam["R"]), np.array(cam["t"])
    rows, seen = [], []
    for ch in changes:
        xc = np.array(ch["corners_enu"], float) @ R.T + tt
        row = {"kind": ch["kind"], "date": ch["date"], "seen": False}
        rows.append(row)
        if (xc[:, 2] <= 0).any():
            row.update(measured=False, why="behind the reference camera")
            continue
        px = (xc @ K.T)[:, :2] / (xc @ K.T)[:, 2:] * (width / cam["width"])
        mask = _polygon_mask(px, shape)
        area = _polygon_area(px)
        if area <= 0 or mask.sum() < 0.8 * area:
            row.update(measured=False, why="not in the reference view")
            continue
        row["seen"] = True
        seen.append((mask, dt.datetime.fromisoformat(ch["date"])))
    return rows, seen


def _polygon_area(px: np.ndarray) -> float:
    from scipy.spatial import ConvexHull

    return float(ConvexHull(px).volume) if len(px) >= 3 else 0.0


def part_model(base: Path, rep: dict) -> None:
    work = base / "model"
    res: dict = {}
    if not (work / "images").is_dir():
        placemine("synth", str(work), "--places", "1", "--per-place", "40", "--regions", "1", "--viewpoints", "1",
                  "--seed", "3", "--size", "640x480")
    index_timelapse_align("model", work / "images", work, res)
    rep["model"] = res


def part_webcam(base: Path, rep: dict) -> None:
    src = SHARED / "webcam_tilde"
    if not src.is_dir():
        print("  webcam: ../shared/data/webcam_tilde is absent: skipped")
        return
    work = base / "webcam"
    db = work / "pm.duckdb"
    photos = work / "photos"
    if not photos.is_dir():
        # copies downscaled to 480 px (EXIF, with its DateTimeOriginal, kept): the machine's
        # budget, not the method's
        from PIL import Image

        for p in sorted(src.rglob("*.jpg")):
            d = photos / p.relative_to(src)
            d.parent.mkdir(parents=True, exist_ok=True)
            with Image.open(p) as im:
                exif = im.getexif()
                small = im.convert("RGB")
                small.thumbnail((480, 480), Image.LANCZOS)
                small.save(d, "JPEG", quality=92, exif=exif.tobytes())
    res: dict = {"photos": "copies downscaled to 480 px; index --max-features 1024 -k 8 --skip vanishing-points"}
    if not db.exists():
        with timed(res, "index_full"):
            placemine("index", str(photos), "--db", str(db), "--max-features", "1024", "-k", "8",
                      "--skip", "describe", "--skip", "vanishing-points")
    index_timelapse_align("webcam", photos, work, res)
    res["stats_text"] = placemine("stats", "--db", str(db)).splitlines()[:12]
    rep["webcam"] = res


def part_internet(base: Path, rep: dict) -> None:
    """Sacre Coeur and the phototourism photos with dates assigned here (EXIF rewritten)."""
    from PIL import Image

    work = base / "internet"
    photos = work / "photos"
    res: dict = {"dates": "assigned by this benchmark: one per 10 days from 2015-01-01 in file-name order "
                          "(the photos are undated)"}
    if not photos.is_dir():
        k = 0
        for sub in ("hloc_sacre_coeur/images", "superglue_phototourism_sample/images"):
            for p in sorted((SHARED / sub).rglob("*.jpg")):
                d = photos / sub.split("/")[0] / p.relative_to(SHARED / sub)
                d.parent.mkdir(parents=True, exist_ok=True)
                with Image.open(p) as im:
                    exif = im.getexif()
                    when = dt.datetime(2015, 1, 1, 12) + dt.timedelta(days=10 * k)
                    exif.get_ifd(0x8769)[0x9003] = f"{when:%Y:%m:%d %H:%M:%S}"
                    im.save(d, "JPEG", quality=95, exif=exif.tobytes())
                k += 1
    res["index_settings"] = "--max-image-size 800 --max-features 2048 (the machine's budget)"
    if not (work / "pm.duckdb").exists():
        with timed(res, "index_full"):
            placemine("index", str(photos), "--db", str(work / "pm.duckdb"), "--max-image-size", "800",
                      "--max-features", "2048", "--skip", "describe", "--skip", "vanishing-points")
    index_timelapse_align("internet", photos, work, res, "--min-photos", "3")
    rep["internet"] = res


SPEED_RUNS = 5  # whole-process runs of the speed part (``--speed-runs``): their medians


def part_speed(base: Path, rep: dict) -> None:
    from placemine.synth.fixed_spot import FixedSpotConfig, generate_fixed_spot

    work = base / "speed"
    if not (work / "fixed_spot.json").exists():
        generate_fixed_spot(work, FixedSpotConfig(photos=200, width=640, height=480, seed=2))
    db = work / "pm.duckdb"
    # Setup only (the time-lapse is what is timed): few features and candidate pairs, and the
    # mapper's first pair made impossible (a fixed spot has no model: it would try every pair
    # of 200 photos before saying so).
    res: dict = {"index_settings": "index --until tracks --max-features 1024 -k 8 --skip vanishing-points; "
                                   "reconstruct --init-min-num-inliers 100000; summarize"}
    with timed(res, "index") as t:
        if not db.exists():
            placemine("index", str(work / "images"), "--db", str(db), "--until", "tracks", "--max-features", "1024",
                      "-k", "8", "--skip", "vanishing-points")
            placemine("reconstruct", "--db", str(db), "--init-min-num-inliers", "100000", "--no-relax-init")
            placemine("summarize", "--db", str(db))
    runs = []
    for k in range(SPEED_RUNS):
        out = work / f"tl_run{k}"
        shutil.rmtree(out, ignore_errors=True)
        before = os.times()
        with timed({}, "run") as t:
            got = json.loads(placemine("timelapse", "--db", str(db), "--out", str(out), "--json"))
        after = os.times()
        t["cpu_seconds"] = round((after.children_user - before.children_user)
                                 + (after.children_system - before.children_system), 2)
        t["frames"] = [len(x["frames"]) for x in got]
        runs.append(t)
        print(f"  speed: run {k + 1}: {t['seconds']:.1f} s wall, {t['cpu_seconds']:.1f} s CPU, "
              f"load {t['loadavg_start']} -> {t['loadavg_end']}")
    res["runs"] = runs
    res["timelapse"] = {"runs": len(runs), "frames": runs[0]["frames"],
                        "median_seconds": round(float(np.median([r["seconds"] for r in runs])), 2),
                        "median_cpu_seconds": round(float(np.median([r["cpu_seconds"] for r in runs])), 2),
                        "loadavg_1min_median": round(float(np.median([r["loadavg_start"][0] for r in runs])), 2),
                        "goal_seconds": 60}
    s = res["timelapse"]
    print(f"  speed: `placemine timelapse` of a {s['frames']}-frame cluster at 640x480, median of {s['runs']} "
          f"whole-process runs: {s['median_seconds']:.1f} s wall, {s['median_cpu_seconds']:.1f} s CPU "
          f"(2 cores; 1-min load median {s['loadavg_1min_median']})")
    rep["speed"] = res


PARTS = {"fixed": part_fixed, "time": part_time, "model": part_model, "webcam": part_webcam, "internet": part_internet,
         "speed": part_speed}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--part", action="append", choices=sorted(PARTS))
    ap.add_argument("--keep", default=None, help="work in (and reuse) this folder")
    ap.add_argument("--json", default=str(result_path(__file__)))
    ap.add_argument("--speed-runs", type=int, default=SPEED_RUNS, help="runs of the speed part (medians)")
    args = ap.parse_args()
    globals()["SPEED_RUNS"] = max(1, args.speed_runs)
    with tempfile.TemporaryDirectory(prefix="timelapse-bench-") as tmp:
        base = Path(args.keep) if args.keep else Path(tmp)
        base.mkdir(parents=True, exist_ok=True)
        for name in args.part or list(PARTS):
            print(f"{name} (load {loadavg()})")
            run, got = run_started(), {}
            PARTS[name](base, got)
            if args.json and name in got:
                # each part keeps its own run header: parts are run (and rerun) separately
                path = Path(args.json)
                old = json.loads(path.read_text()) if path.exists() else {}
                old[name] = {**got[name], "run": run_finished(run)}
                old["not_measured"] = [p for p in PARTS if p not in old]
                path.write_text(json.dumps(old, indent=1, default=str))
        if not args.keep:
            shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()
