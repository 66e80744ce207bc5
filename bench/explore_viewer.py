"""The model page's photo viewer at 1,000 photos: page bytes, load time, photos-of, path and
transition times in headless Chromium (issue 34 part 7).

    .venv/bin/python bench/explore_viewer.py [--photos 1000] [--points 150000] [--obs-per-photo 1500]
                                             [--pairs-per-photo 20] [--work DIR]
                                             [--out bench/results/explore_viewer.json]

Indexing 1,000 photos does not fit this machine's session, so the model is ``bench/browse.py``'s
synthetic ring (cameras around a cylinder of points, 30 % of the points each sees observed),
its related views computed by ``sfm.views.related_views``, its verified pairs the co-observed
pairs (inliers = shared points); the page is written by the explorer's own ``model_page`` and
``viewer_payload`` and loaded from disk with the network off. Every photo gets the same small
thumbnail (the page loads only the thumbnails it shows).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from browse import synthetic_ring  # noqa: E402
from measure import loadavg, result_path, run_started, write_report  # noqa: E402


def ring_model(n: int, n_points: int, obs_per_photo: int, pairs_per_photo: int):
    """The ring as the explorer's ModelView, sfm's ModelViews, related views and path graph.

    The ring's photos observe 30 % of what they see (track lengths of ~100); a real model's
    points are seen by a few neighbouring photos each, so a point keeps only the observations
    of the cameras near one of its observers, about ``obs_per_photo`` per photo, and each photo keeps its ``pairs_per_photo`` most co-observing
    others as verified pairs (retrieval keeps k candidates per photo, not every pair)."""
    from scipy import sparse
    from scipy.spatial.transform import Rotation

    from placemine.explore.data import ModelView
    from sfm.views import ModelViews, related_views

    cams, oi, op, xyz = synthetic_ring(n, n_points)
    # a point keeps the observations of the cameras beside one of its observers (a real track
    # links photos matched to each other, neighbours on the ring), the window sized to leave
    # about obs_per_photo observations per photo
    rng = np.random.default_rng(2)
    order = np.argsort(op, kind="stable")
    oi, op = oi[order], op[order]
    start = np.searchsorted(op, np.arange(len(xyz)))
    cnt = np.bincount(op, minlength=len(xyz))
    pick = start + np.floor(rng.random(len(xyz)) * np.maximum(cnt, 1)).astype(np.int64)
    anchor = oi[np.minimum(pick, len(oi) - 1)][op]
    gap = np.abs(oi - anchor)
    gap = np.minimum(gap, n - gap)
    for w in range(1, n):
        if (gap <= w).sum() >= obs_per_photo * n:
            break
    keep = gap <= w
    oi, op = oi[keep], op[keep]
    seen = np.unique(op)
    xyz, op = xyz[seen], np.searchsorted(seen, op)
    q = Rotation.from_matrix(cams.R).as_quat()  # x, y, z, w
    cfw = np.column_stack([q[:, 3], q[:, :3], cams.t])
    rng = np.random.default_rng(1)
    track = np.bincount(op, minlength=len(xyz))
    view = ModelView(1, {"reconstruction_id": 1, "component_id": 1, "enu_from_model": None, "n_images": n,
                         "n_points3d": len(xyz), "mean_reproj_error_px": 0.5, "mean_track_length": float(track.mean()),
                         "n_observations": len(oi), "mapper": "synthetic ring"},
                     xyz, rng.integers(0, 255, (len(xyz), 3)).astype(np.uint8), rng.uniform(0, 1.5, len(xyz)),
                     track, cams.image_id, cfw,
                     {"width": cams.width, "height": cams.height, "focal_px": cams.focal_px, "cx_px": cams.cx_px,
                      "cy_px": cams.cy_px}, cams.image_id, {}, {})
    mv = ModelViews(1, cams, np.arange(len(xyz)), xyz, np.arange(len(xyz)), oi, op, np.arange(len(oi)))
    t0 = time.perf_counter()
    rel = related_views(cams, oi, op, xyz)
    rel_s = time.perf_counter() - t0
    related: dict[int, dict[str, list[int]]] = {}
    for i, r, o in zip(rel["image_id"].tolist(), rel["relation"].tolist(), rel["other_image_id"].tolist(), strict=True):
        related.setdefault(i, {}).setdefault(r, []).append(o)
    A = sparse.csr_matrix((np.ones(len(oi)), (oi, op)), shape=(n, len(xyz)))
    S = (A @ A.T).tolil()
    S.setdiag(0)
    S = S.tocsr()
    pairs = {}
    for r in range(n):
        lo, hi = S.indptr[r], S.indptr[r + 1]
        cols, vals = S.indices[lo:hi], S.data[lo:hi]
        for k in np.argsort(-vals, kind="stable")[:pairs_per_photo]:
            if vals[k] >= 15:
                pairs[(min(r, int(cols[k])), max(r, int(cols[k])))] = int(vals[k])
    ab = np.array(sorted(pairs), np.int64).reshape(-1, 2)
    graph = {"image_id": cams.image_id, "axes": cams.R[:, 2, :], "a": ab[:, 0], "b": ab[:, 1],
             "inliers": np.array([pairs[tuple(p)] for p in ab.tolist()], np.int64)}
    return view, mv, related, graph, rel_s


def photos_table(n: int) -> dict:
    ids = np.arange(1, n + 1)
    return {"image_id": ids, "path": np.array([f"ring/{i:04d}.jpg" for i in ids], object),
            "root": np.array(["/nowhere"] * n, object), "content_hash": np.array([f"h{i:06d}" for i in ids], object),
            "gps_source": np.array([""] * n, object), "make": np.array([""] * n, object),
            "model": np.array([""] * n, object), "taken_at": np.array([""] * n, object),
            "lat_deg": np.full(n, np.nan), "lon_deg": np.full(n, np.nan), "width": np.full(n, 640),
            "height": np.full(n, 480), "component_id": np.ones(n, np.int64)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--photos", type=int, default=1000)
    ap.add_argument("--points", type=int, default=150000)
    ap.add_argument("--obs-per-photo", type=int, default=1500)
    ap.add_argument("--pairs-per-photo", type=int, default=20)
    ap.add_argument("--work", default=None, help="Output folder (default: a temporary one, deleted).")
    ap.add_argument("--out", default=str(result_path(__file__)))
    args = ap.parse_args()

    from PIL import Image

    from index.store import Store
    from placemine.explore.browser import Chromium, find_chromium
    from placemine.explore.html import write_assets
    from placemine.explore.pages import model_page
    from placemine.explore.viewer import viewer_payload, views_script, views_script_name

    report = run_started()
    report.update(photos=args.photos, points=args.points, obs_per_photo=args.obs_per_photo,
                  pairs_per_photo=args.pairs_per_photo)
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="explore-viewer-"))
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    view, mv, related, graph, rel_s = ring_model(args.photos, args.points, args.obs_per_photo, args.pairs_per_photo)
    report.update(model_seconds=round(time.perf_counter() - t0, 2), related_views_seconds=round(rel_s, 2),
                  observations=int(len(mv.obs_image)), points_observed=int(len(mv.xyz)),
                  mean_track_length=round(len(mv.obs_image) / max(len(mv.xyz), 1), 2), relations=int(sum(len(v) for r in related.values()
                                                                        for v in r.values())),
                  verified_pairs=int(len(graph["a"])))
    photos = photos_table(args.photos)
    write_assets(work)
    (work / "thumbs").mkdir(exist_ok=True)
    Image.new("RGB", (320, 240), (120, 140, 160)).save(work / "thumbs" / "one.jpg", quality=82)
    thumbs = {}
    for i in photos["image_id"].tolist():
        name = f"t{i}.jpg"
        shutil.copyfile(work / "thumbs" / "one.jpg", work / "thumbs" / name)
        thumbs[i] = name
    t0 = time.perf_counter()
    viewer = viewer_payload(view, mv, (related, graph), [], {int(i): p for i, p in zip(photos["image_id"], photos["path"],
                                                                                      strict=True)})
    (work / views_script_name(1)).write_text(views_script(mv), encoding="utf-8")
    viewer_s = time.perf_counter() - t0
    with Store(work / "empty.duckdb") as store:
        page = model_page(store, view, photos, thumbs, extras={"viewer": viewer})
    without = None
    with Store(work / "empty.duckdb") as store:
        without = model_page(store, view, photos, thumbs)
    (work / "model_1.html").write_text(page, encoding="utf-8")
    (work / "model_1_without_viewer.html").write_text(without, encoding="utf-8")
    report.update(viewer_python_seconds=round(viewer_s, 2), page_bytes=len(page.encode()),
                  page_bytes_without_viewer=len(without.encode()),
                  viewer_json_bytes=len(json.dumps(viewer, separators=(",", ":")).encode()),
                  views_file_bytes=(work / views_script_name(1)).stat().st_size)
    if find_chromium() is None:
        report["browser"] = "no chromium: not measured"
    else:
        with Chromium(width=1400, height=1000, timeout_s=1500) as b:   # the same page without the viewer
            cpu0, la = b.cpu_seconds(), loadavg()
            _, secs = b.open_offline((work / "model_1_without_viewer.html").as_uri(), "window.placemineReady === true",
                                     1500)
            report["browser_without_viewer"] = {"load_seconds": round(secs, 2),
                                                "load_cpu_seconds": round(b.cpu_seconds() - cpu0, 2),
                                                "loadavg_at_load": la}
        with Chromium(width=1400, height=1000, timeout_s=1500) as b:
            cpu0 = b.cpu_seconds()
            la = loadavg()
            p, secs = b.open_offline((work / "model_1.html").as_uri(),
                                     "window.placemineReady === true && window.placemineViewerReady === true", 1500)
            cpu1 = b.cpu_seconds()
            errors = p.console_errors() + p.network_requests()
            ids = viewer["cams"]["image_id"]
            src = ids[0]
            p.evaluate(f"placemineViewer.viewFrom({src})")

            def timed_js(expr: str) -> tuple[float, object]:
                r = p.evaluate("(async () => { const t0 = performance.now(); const v = await (" + expr + ");"
                               "return [performance.now() - t0, v]; })()", await_promise=True)
                return round(r[0] / 1000, 3), r[1]

            first, hits = timed_js(f"placemineViewer.photosOf({src}, [160, 120, 480, 360])")
            second, _ = timed_js(f"placemineViewer.photosOf({src}, [200, 150, 440, 330])")
            far = ids[len(ids) // 2]
            path_s, path = timed_js(f"Promise.resolve(placemineViewer.pathTo({src}, {far}))")
            rel = next((r for r in ("right", "left", "similar", "up", "down") if related.get(src, {}).get(r)), None)
            f0 = p.evaluate("placemineViewer.state().frames")
            step_s, _ = timed_js(f"placemineViewer.step('{rel}', 900)") if rel else (None, None)
            frames = p.evaluate("placemineViewer.state().frames") - f0
            report["browser"] = {
                "load_seconds": round(secs, 2), "load_cpu_seconds": round(cpu1 - cpu0, 2), "loadavg_at_load": la,
                "photos_of_first_seconds (loads the views file)": first, "photos_of_seconds": second,
                "photos_of_hits": len(hits or []), "path_seconds": path_s, "path_photos": len(path or []),
                "step_seconds (900 ms transition)": step_s, "step_frames": frames,
                "errors": errors}
    if not args.work:
        shutil.rmtree(work, ignore_errors=True)
    write_report(report, args.out)


if __name__ == "__main__":
    main()
