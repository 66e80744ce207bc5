"""`placemine timelapse`: the store adapter around :mod:`summarize.timelapse`.

For each viewpoint cluster of a place (the photos of ``view_clusters`` that share a canonical
view) the reference is its canonical view and every dated member photo is warped into it:

- a photo in the reference's model: through the 3D points the two share (their keypoints in
  both photos), a homography where those points lie near one plane, else piecewise affine;
- a photo outside it with a verified match to the reference: through the match's inliers;
- a place most of whose photos no model holds (one fixed spot, a webcam: no parallax), is one
  viewpoint cluster: every photo is aligned by the homography of its verified matches with
  the reference, or chained through the verified matches of other photos of the place.

Frames go in date order through colour matching and the sliding per-pixel median, are
written as numbered PNGs and one animated WebP under ``OUT/place_<id>/view_<rank>/``, and
``timelapses`` / ``timelapse_frames`` record them (a rerun replaces a view cluster's
time-lapse).
"""

from __future__ import annotations

import os
import time
from collections import deque
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

from index.store import Store
from summarize import schema
from summarize.timelapse import (
    TimelapseConfig,
    Warp,
    fit_warp,
    identity_warp,
    match_colours,
    scale_matrix,
    sliding_median,
    to_scaled,
    warp_photo,
    write_webp,
)


@dataclass
class ClusterPlan:
    """One viewpoint cluster, planned: which photos become frames and how each is warped.

    Attributes
    ----------
    component_id, view_cluster : int
        The place and its canonical view's rank.
    reference : int
        Image id of the reference (the canonical view).
    frames : list of (image_id, taken_at numpy datetime64, Warp)
        In date order; warps map reference full-resolution px -> photo full-resolution px.
    skipped : dict
        Counts of members left out: ``undated``, ``unaligned``.
    fixed_spot : bool
        A place no model holds, aligned by homographies of verified matches as photos from
        one fixed spot are (a webcam; also a place with too few photos to reconstruct, for
        which a homography is an approximation).
    """

    component_id: int
    view_cluster: int
    reference: int
    frames: list
    skipped: dict
    fixed_spot: bool

    @property
    def n_members(self) -> int:
        return len(self.frames) + sum(self.skipped.values())


def _full_warp(ref_px: np.ndarray, photo_px: np.ndarray, cfg: TimelapseConfig, frame_scale: float,
               planar: bool) -> Warp | None:
    """A warp fitted in frame px of the reference (so ``plane_px`` and the residual are frame
    px), returned with its homography in full-resolution px of both photos."""
    w = fit_warp(to_scaled(ref_px, frame_scale), photo_px, cfg, planar=planar)
    if w is None:
        return None
    S = scale_matrix(frame_scale)
    return Warp(w.method, w.H @ S, (w.ref_px + 0.5) / frame_scale - 0.5 if len(w.ref_px) else w.ref_px,
                w.photo_px, w.residual_px, w.n_points)


def _shared_points(obs: dict, rid: int, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
    """Feature indexes ``(of a, of b)`` of the 3D points of model ``rid`` both photos observe."""
    sel = obs["reconstruction_id"] == rid
    ia = sel & (obs["image_id"] == a)
    ib = sel & (obs["image_id"] == b)
    pa_, fa = obs["point3d_id"][ia], obs["feature_idx"][ia]
    pb, fb = obs["point3d_id"][ib], obs["feature_idx"][ib]
    common, ka, kb = np.intersect1d(pa_, pb, return_indices=True)
    return fa[ka], fb[kb]


def _match_inliers(matches: dict, a: int, b: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Feature indexes ``(of a, of b)`` of the verified match of photos a and b, or None."""
    lo, hi = (a, b) if a < b else (b, a)
    k = np.flatnonzero((matches["image_id_a"] == lo) & (matches["image_id_b"] == hi))
    if not len(k) or matches["inliers"][k[0]] is None:
        return None
    inl = np.asarray(matches["inliers"][k[0]], np.int64).reshape(-1, 2)
    return (inl[:, 0], inl[:, 1]) if a < b else (inl[:, 1], inl[:, 0])


def _chained_homographies(ids: np.ndarray, ref: int, matches: dict, kps: dict,
                          cfg: TimelapseConfig) -> dict[int, tuple[np.ndarray, int]]:
    """Full-resolution homographies reference -> photo through the verified matches of a
    fixed spot's photos: along the path of most inliers from the reference (a maximum
    spanning tree of the match graph). ``{image_id: (H (3, 3), n_inliers of the weakest
    edge)}``."""
    import networkx as nx

    from summarize.timelapse import _homography

    g = nx.Graph()
    g.add_nodes_from(int(i) for i in ids)
    idset = set(int(i) for i in ids)
    for a, b, n in zip(matches["image_id_a"], matches["image_id_b"], matches["n_inliers"], strict=True):
        if int(a) in idset and int(b) in idset:
            g.add_edge(int(a), int(b), weight=int(n))
    if ref not in g:
        return {}
    tree = nx.maximum_spanning_tree(g)
    out = {ref: (np.eye(3), 1 << 30)}
    for parent, child in nx.bfs_edges(tree, ref):
        got = _match_inliers(matches, parent, child)
        if got is None:
            continue
        fp, fc = got
        kp, kc = kps.get(parent), kps.get(child)
        if kp is None or kc is None or len(fp) < cfg.min_points:
            continue
        H, inl = _homography(kp[fp, :2].astype(np.float64), kc[fc, :2].astype(np.float64), 4.0)
        if H is None or parent not in out:
            continue
        Hp, n = out[parent]
        out[child] = (H @ Hp, min(n, int(inl.sum())))
    out.pop(ref)
    return out


# Photo keypoints a guided match weighs per reference keypoint: those nearest its predicted
# place (a 12 px disc holds a handful at the frame sizes here).
GUIDED_CANDIDATES = 32


def _guided(H: np.ndarray, kp_ref: np.ndarray, kp_photo: np.ndarray, desc_ref: np.ndarray,
            desc_photo: np.ndarray, radius_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Correspondences reference -> photo found near where ``H`` predicts them: each
    reference keypoint's nearest photo keypoint in descriptor space among those within
    ``radius_px`` of its prediction (its ``GUIDED_CANDIDATES`` nearest there), kept when clearly
    nearer than the second (ratio 0.8). Returns (reference rows, photo rows)."""
    from scipy.spatial import cKDTree

    from summarize.timelapse import _project

    pred = _project(H, kp_ref[:, :2].astype(np.float64))
    ok = np.flatnonzero(np.isfinite(pred).all(1))
    n_photo = len(kp_photo)
    if not len(ok) or not n_photo:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    k = min(GUIDED_CANDIDATES, n_photo)
    _, cand = cKDTree(kp_photo[:, :2].astype(np.float64)).query(pred[ok], k=k, distance_upper_bound=radius_px)
    cand = cand.reshape(len(ok), k)
    real = cand < n_photo  # misses come back as n_photo
    dp = desc_photo.astype(np.float32)
    dr = desc_ref[ok].astype(np.float32)
    d = np.full(cand.shape, np.inf, np.float32)
    rows, cols = np.nonzero(real)
    d[rows, cols] = np.linalg.norm(dp[cand[rows, cols]] - dr[rows], axis=1)
    order = np.argsort(d, axis=1)
    r = np.arange(len(ok))
    best = d[r, order[:, 0]]
    second = d[r, order[:, 1]] if k > 1 else np.full(len(ok), np.inf, np.float32)
    keep = np.isfinite(best) & ~(best > 0.8 * second)
    return ok[keep].astype(np.int64), cand[r, order[:, 0]][keep].astype(np.int64)


def plan_clusters(store: Store, cfg: TimelapseConfig, component_ids=None) -> list[ClusterPlan]:  # noqa: C901 - reads, groups and plans every cluster in one pass over the places
    """Every viewpoint cluster of the places (all, or ``component_ids``) with its frames' warps.

    Reads view clusters and canonical views (summarize), registrations, observations and
    verified matches (sfm), keypoints and capture times (index).
    """
    from index.images import read_images
    from sfm.inputs import read_features, read_keypoints
    from sfm.match import read_matches
    from sfm.readers import read_observations, read_registrations
    from summarize.readers import read_canonical_views, read_view_clusters

    vc = read_view_clusters(store)
    cv = read_canonical_views(store)
    rank_of = {(int(c), int(i)): int(r) for c, i, r in zip(cv["component_id"], cv["image_id"], cv["rank"], strict=True)}
    comps = np.unique(vc["component_id"])
    if component_ids is not None:
        comps = np.intersect1d(comps, np.asarray(list(component_ids), np.int64))
    plans: list[ClusterPlan] = []
    for c in comps.tolist():
        sel = vc["component_id"] == c
        ids, canon = vc["image_id"][sel], vc["canonical_image_id"][sel]
        im = read_images(store, ids.tolist(), ["width", "height", "taken_at"])
        taken = dict(zip(im["image_id"].tolist(), np.asarray(im["taken_at"]).astype("datetime64[s]"), strict=True))
        size = {int(i): max(int(w), int(h)) for i, w, h in zip(im["image_id"], im["width"], im["height"], strict=True)}
        regs = read_registrations(store, ids.tolist())
        model_of: dict[int, int] = {}
        for i, r in zip(regs["image_id"].tolist(), regs["reconstruction_id"].tolist(), strict=True):
            model_of.setdefault(int(i), int(r))
        # Most photos outside every model: photos from one spot (a webcam's few registered
        # photos make a model of a handful of points triangulated over no baseline), or too
        # few to reconstruct. The whole place is one viewpoint cluster (its view clusters
        # split it by what their tracks see, light and season among it), referenced to its
        # largest view cluster's canonical view, aligned by verified matches' homographies.
        fixed_spot = len(model_of) < 0.5 * len(ids)
        if fixed_spot:
            ranked = sorted({int(x) for x in canon}, key=lambda i: rank_of.get((c, i), 1 << 30))
            groups = {ranked[0]: ids}
        else:
            groups = {int(r): ids[canon == r] for r in np.unique(canon)}
        obs = read_observations(store, ids.tolist(), with_feature_idx=True) if not fixed_spot else None
        matches = read_matches(store, verified_only=True, with_inliers=True, image_ids=ids.tolist())
        kps = read_keypoints(store, ids.tolist())
        for ref, members in sorted(groups.items(), key=lambda kv: rank_of.get((c, kv[0]), 1 << 30)):
            scale = min(1.0, cfg.max_size / max(size.get(ref, 1), 1))
            frames, skipped = [], {"undated": 0, "unaligned": 0}
            chained = None
            feats: dict = {}
            for m in sorted(int(x) for x in members):
                t = taken.get(m)
                if t is None or np.isnat(t):
                    skipped["undated"] += 1
                    continue
                if m == ref:
                    frames.append((m, t, identity_warp()))
                    continue
                warp = None
                kr, km = kps.get(ref), kps.get(m)
                if kr is None or km is None:
                    skipped["unaligned"] += 1
                    continue
                if not fixed_spot and m in model_of and model_of.get(m) == model_of.get(ref):
                    fr, fm = _shared_points(obs, model_of[m], ref, m)
                    warp = _full_warp(kr[fr, :2], km[fm, :2], cfg, scale, planar=False)
                if warp is None:
                    got = _match_inliers(matches, ref, m)
                    if got is not None:
                        warp = _full_warp(kr[got[0], :2], km[got[1], :2], cfg, scale, planar=fixed_spot)
                if warp is None and fixed_spot:
                    # no direct match with the reference: the chained homography, then the
                    # keypoints it brings together matched again and the homography refitted
                    if chained is None:
                        chained = _chained_homographies(members, ref, matches, kps, cfg)
                    if m in chained:
                        if not feats:
                            feats.update(read_features(store, [ref]))
                        fm_feats = read_features(store, [m]).get(m)
                        if fm_feats is not None and ref in feats:
                            a, b = _guided(chained[m][0], feats[ref][0], fm_feats[0], feats[ref][1], fm_feats[1],
                                           radius_px=12.0 / max(scale, 1e-6))
                            if len(a) >= cfg.min_points:
                                warp = _full_warp(feats[ref][0][a, :2], fm_feats[0][b, :2], cfg, scale, planar=True)
                if warp is None:
                    skipped["unaligned"] += 1
                    continue
                frames.append((m, t, warp))
            frames.sort(key=lambda f: (f[1], f[0]))
            plans.append(ClusterPlan(int(c), rank_of.get((c, ref), 0), int(ref), frames, skipped, fixed_spot))
    return plans


def _frame_size(width: int, height: int, max_size: int) -> tuple[tuple[int, int], float]:
    s = min(1.0, max_size / max(width, height, 1))
    return (max(1, round(width * s)), max(1, round(height * s))), s


def _warped_frame(file: str, warp: Warp, ref: tuple, cfg: TimelapseConfig) -> tuple[np.ndarray, np.ndarray]:
    """One photo warped into the reference frame (``ref``: its image, decode scale and the
    inverse of that scale's matrix), its colours matched to it with ``cfg.normalize``."""
    from index.imageio import load_image

    ref_img, ref_scale, S_ref_inv = ref
    h, w = ref_img.shape[:2]
    # the photo decoded at about the frame's resolution: its warp's output px map back into
    # it through its own decode scale
    photo, s = load_image(file, max_size=max(cfg.max_size, 16))
    H = scale_matrix(s) @ warp.H @ S_ref_inv
    ref_px = to_scaled(warp.ref_px, ref_scale) if len(warp.ref_px) else warp.ref_px
    photo_px = to_scaled(warp.photo_px, s) if len(warp.photo_px) else warp.photo_px
    frame, valid = warp_photo(photo, Warp(warp.method, H, ref_px, photo_px, warp.residual_px, warp.n_points),
                              (w, h))
    if cfg.normalize:
        frame = match_colours(frame, valid, ref_img)
    return frame, valid


def render_cluster(plan: ClusterPlan, files: dict[int, str], cfg: TimelapseConfig, out_dir: Path,
                   keep_warped: bool = False) -> dict:
    """Warp, normalise, filter and write one planned cluster's frames and video.

    Parameters
    ----------
    files : {image_id: photo file}
    keep_warped : bool
        Also return the unfiltered warped frames (benchmarks compare them).

    Returns
    -------
    dict
        ``frames_dir``, ``video``, ``size`` (w, h), ``files`` (PNG per frame), ``seconds``,
        and with ``keep_warped``, ``warped`` (list of (h, w, 3) uint8) and ``valid``.
    """
    from concurrent.futures import ThreadPoolExecutor

    from index.imageio import load_image
    from index.threads import default_workers

    t0 = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    for old in out_dir.glob("frame_*.png"):
        old.unlink()
    ref_img, ref_scale = load_image(files[plan.reference], max_size=cfg.max_size)
    h, w = ref_img.shape[:2]
    S_ref_inv = np.linalg.inv(scale_matrix(ref_scale))
    kept: dict = {"warped": [], "valid": []}
    workers = default_workers()

    def one(item):
        image_id, _, warp = item
        if image_id == plan.reference:
            return ref_img.copy(), np.ones((h, w), bool)
        return _warped_frame(files[image_id], warp, (ref_img, ref_scale, S_ref_inv), cfg)

    # Decoding, warping and colour matching (OpenCV, Pillow and numpy let go of the GIL) run
    # a few frames ahead on every core, the PNGs are written beside; the median and the
    # video take the frames in order. Measured on a 200-frame 640x480 fixed spot: see
    # bench/timelapse.py's speed part.
    with ThreadPoolExecutor(max_workers=workers) as pool:

        def warped():
            for frame, valid in _in_order_ahead(pool, one, plan.frames, 2 * workers):
                if keep_warped:
                    kept["warped"].append(frame)
                    kept["valid"].append(valid)
                yield frame, valid

        names, writes, video_frames = [], [], []
        for k, frame in enumerate(sliding_median(warped(), cfg.window, [t for _, t, _ in plan.frames], cfg.window_days)):
            p = out_dir / f"frame_{k + 1:04d}.png"
            writes.append(pool.submit(_write_png, p, frame))
            names.append(str(p))
            video_frames.append(frame)
        video = out_dir / "timelapse.webp"
        write_webp(iter(video_frames), video, cfg.fps)
        for f in writes:
            f.result()
    res = {"frames_dir": str(out_dir), "video": str(video), "size": (w, h), "files": names,
           "seconds": time.perf_counter() - t0}
    if keep_warped:
        res.update(kept)
    return res


def _in_order_ahead(pool, fn, items, depth: int):
    """``fn(item)`` for each item in order, computed on ``pool`` up to ``depth`` items ahead."""
    ahead: deque = deque()
    for item in items:
        ahead.append(pool.submit(fn, item))
        if len(ahead) > depth:
            yield ahead.popleft().result()
    while ahead:
        yield ahead.popleft().result()


def _write_png(path: Path, frame: np.ndarray) -> None:
    """A frame as a PNG (zlib level 1: a fifth of the time of the default for 10 % more bytes)."""
    import cv2

    if not cv2.imwrite(str(path), frame[..., ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 1]):
        raise OSError(f"cannot write {path}")


def _delete(store: Store, component_id: int, view_cluster: int) -> None:
    ids = [r[0] for r in store.con.execute(
        "SELECT timelapse_id FROM timelapses WHERE component_id = ? AND view_cluster = ?",
        [int(component_id), int(view_cluster)]).fetchall()]
    if ids:
        store.con.execute("DELETE FROM timelapse_frames WHERE timelapse_id IN (SELECT unnest(?::INTEGER[]))", [ids])
        store.con.execute("DELETE FROM timelapses WHERE timelapse_id IN (SELECT unnest(?::INTEGER[]))", [ids])


def _write(store: Store, plan: ClusterPlan, got: dict, cfg: TimelapseConfig, run_id: int) -> int:
    with store.transaction():
        _delete(store, plan.component_id, plan.view_cluster)
        tid = int(store.con.execute("SELECT coalesce(max(timelapse_id), 0) + 1 FROM timelapses").fetchall()[0][0])
        times = [np.datetime64(t, "us") for _, t, _ in plan.frames]
        w, h = got["size"]
        store.insert_arrow("timelapses", {
            "timelapse_id": pa.array([tid], pa.int32()), "component_id": pa.array([plan.component_id], pa.int32()),
            "view_cluster": pa.array([plan.view_cluster], pa.int32()),
            "reference_image_id": pa.array([plan.reference], pa.int32()),
            "n_frames": pa.array([len(plan.frames)], pa.int32()),
            "taken_from": pa.array([times[0]], pa.timestamp("us")), "taken_to": pa.array([times[-1]], pa.timestamp("us")),
            "width": pa.array([w], pa.int32()), "height": pa.array([h], pa.int32()),
            "fps": [float(cfg.fps)], "median_window": pa.array([cfg.window], pa.int32()),
            "frames_dir": [got["frames_dir"]], "video_file": [got["video"]], "run_id": pa.array([run_id], pa.int32())})
        n = len(plan.frames)
        store.insert_arrow("timelapse_frames", {
            "timelapse_id": pa.array(np.full(n, tid, np.int32)), "frame": pa.array(np.arange(n, dtype=np.int32)),
            "image_id": pa.array(np.array([i for i, _, _ in plan.frames], np.int32)),
            "taken_at": pa.array(np.array(times, "datetime64[us]")),
            "file": got["files"], "warp": [wp.method for _, _, wp in plan.frames],
            "n_points": pa.array(np.array([wp.n_points for _, _, wp in plan.frames], np.int32)),
            "residual_px": np.array([wp.residual_px for _, _, wp in plan.frames], np.float64)})
    return tid


def run_timelapse(store: Store, cfg: TimelapseConfig, out_dir: str | os.PathLike,
                  component_ids=None, progress=None) -> dict:
    """Time-lapses of every viewpoint cluster of the places with enough dated, aligned photos.

    Parameters
    ----------
    store : Store
        Open for writing; ``placemine summarize`` has run.
    cfg : TimelapseConfig
    out_dir : folder of the frames and videos (``place_<id>/view_<rank>/``)
    component_ids : iterable of int, optional
        Only these places.
    progress : callable, optional
        Called with a line of text per cluster done.

    Returns
    -------
    dict
        ``timelapses`` (ids written), ``clusters`` (list of ``{"place", "view_cluster",
        "reference", "photos", "dated_aligned", "undated", "unaligned", "fixed_spot",
        "timelapse_id" (None when too few)}``), ``frames``, ``seconds``.
    """
    from index.images import read_images

    schema.ensure(store)
    t0 = time.perf_counter()
    out = Path(out_dir)
    with store.run("timelapse", asdict(cfg)) as run:
        plans = plan_clusters(store, cfg, component_ids)
        ids = sorted({i for p in plans for i, _, _ in p.frames})
        im = read_images(store, ids, ["path", "root"])
        files = {int(i): os.path.join(str(r), str(p)) for i, p, r in zip(im["image_id"], im["path"], im["root"], strict=True)}
        clusters, written, n_frames = [], [], 0
        for plan in plans:
            row = {"place": plan.component_id, "view_cluster": plan.view_cluster, "reference": plan.reference,
                   "photos": plan.n_members, "dated_aligned": len(plan.frames), **plan.skipped,
                   "fixed_spot": plan.fixed_spot, "timelapse_id": None}
            if len(plan.frames) >= cfg.min_photos:
                got = render_cluster(plan, files, cfg, out / f"place_{plan.component_id}" / f"view_{plan.view_cluster}")
                row["timelapse_id"] = _write(store, plan, got, cfg, run.run_id)
                written.append(row["timelapse_id"])
                n_frames += len(plan.frames)
            clusters.append(row)
            if progress:
                progress(row)
        run.counts.update({"clusters": len(plans), "timelapses": len(written), "frames": n_frames})
    return {"timelapses": written, "clusters": clusters, "frames": n_frames,
            "seconds": round(time.perf_counter() - t0, 3)}
