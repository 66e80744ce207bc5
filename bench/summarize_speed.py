"""Speed of `placemine summarize` on one 1,000-photo place (issue 10: <= 2 s).

Writes the sfm tables of a synthetic place directly (no pixels, no pycolmap): ``--photos``
photos in ``--viewpoints`` viewpoint clusters, one model holding all but 2 % of them (those are
summarized from their tracks), each photo observing ``--obs`` 3D points of its viewpoint's pool
(Photo Tourism-like: ~1,500 observations per photo, tracks of ~6 photos), plus GPS, times,
cameras and tags. Then times ``run_summarize`` (reading, similarity, greedy selection, writing,
geo clusters and tags) on a fresh store, and again on the same store (nothing to redo).

    .venv/bin/python bench/summarize_speed.py [--photos 1000 --obs 1500 --json out.json]
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa

sys.path.insert(0, str(Path(__file__).resolve().parent))
from measure import run_finished, run_started, timed  # noqa: E402


def build(path: Path, n: int, n_vp: int, obs: int, track_len: float, seed: int = 0):
    from index.store import Store
    from sfm import schema as sfm_schema

    rng = np.random.default_rng(seed)
    store = Store(path)
    sfm_schema.ensure(store)
    ids = np.arange(1, n + 1)
    vp = rng.integers(0, n_vp, n)
    pool = int(obs * np.bincount(vp).max() / track_len)  # points per viewpoint
    lat = 48.8584 + rng.normal(0, 1e-4, n)
    lon = 2.2945 + rng.normal(0, 1e-4, n)
    day0 = dt.datetime(2008, 1, 1)
    store.insert_arrow("images", {
        "image_id": pa.array(ids.astype(np.int32)), "path": [f"p/{i:05d}.jpg" for i in ids],
        "root": ["/nonexistent"] * n, "content_hash": [f"h{i}" for i in ids],
        "bytes": pa.array(np.zeros(n, np.int64)), "width": pa.array(np.full(n, 1024, np.int32)),
        "height": pa.array(np.full(n, 768, np.int32)), "lat_deg": lat, "lon_deg": lon,
        "taken_at": pa.array([day0 + dt.timedelta(days=int(d)) for d in rng.integers(0, 400, n)],
                             pa.timestamp("us")),
        "make": [f"make{m}" for m in rng.integers(0, 30, n)], "model": ["m"] * n})
    o_img, o_pt = [], []
    for i in range(n):
        pts = vp[i] * 10_000_000 + rng.choice(pool, size=obs, replace=False)
        o_img.append(np.full(obs, ids[i]))
        o_pt.append(pts)
    o_img, o_pt = np.concatenate(o_img), np.concatenate(o_pt)
    outside = rng.random(n) < 0.02
    in_model = ~outside[o_img - 1]
    u = np.unique(o_pt[in_model])
    reg = ids[~outside]
    z = np.zeros(len(reg))
    with store.transaction():
        store.insert_arrow("components", {"component_id": pa.array([0], pa.int32()),
                                          "n_images": pa.array([n], pa.int32()),
                                          "n_edges": pa.array([n * 20], pa.int32()), "is_place": [True],
                                          "status": ["done"], "n_models": pa.array([1], pa.int32()),
                                          "graph_component_id": pa.array([0], pa.int32())})
        store.insert_arrow("image_components", {"image_id": pa.array(ids.astype(np.int32)),
                                                "component_id": pa.array(np.zeros(n, np.int32))})
        store.insert_arrow("tracks", {"track_id": pa.array(o_pt.astype(np.int32)),
                                      "image_id": pa.array(o_img.astype(np.int32)),
                                      "feature_idx": pa.array(np.arange(len(o_pt), dtype=np.int32))})
        store.insert_arrow("reconstructions", {
            "reconstruction_id": pa.array([1], pa.int32()), "component_id": pa.array([0], pa.int32()),
            "mapper": ["incremental"], "n_images": pa.array([len(reg)], pa.int32()),
            "n_points3d": pa.array([len(u)], pa.int32()),
            "n_observations": pa.array([int(in_model.sum())], pa.int32())})
        k = len(u)
        store.insert_arrow("points3d", {
            "reconstruction_id": pa.array(np.ones(k, np.int32)), "point3d_id": pa.array(u.astype(np.int64)),
            "x": np.zeros(k), "y": np.zeros(k), "z": np.zeros(k), "r": pa.array(np.zeros(k, np.uint8)),
            "g": pa.array(np.zeros(k, np.uint8)), "b": pa.array(np.zeros(k, np.uint8)),
            "error_px": np.zeros(k), "track_id": pa.array(u.astype(np.int32)),
            "n_obs": pa.array(np.ones(k, np.int32))})
        store.insert_arrow("observations", {
            "reconstruction_id": pa.array(np.ones(int(in_model.sum()), np.int32)),
            "point3d_id": pa.array(o_pt[in_model].astype(np.int64)),
            "image_id": pa.array(o_img[in_model].astype(np.int32)),
            "feature_idx": pa.array(np.arange(int(in_model.sum()), dtype=np.int32))})
        store.insert_arrow("image_poses", {
            "reconstruction_id": pa.array(np.ones(len(reg), np.int32)),
            "image_id": pa.array(reg.astype(np.int32)), "qw": np.ones(len(reg)), "qx": z, "qy": z,
            "qz": z, "tx": rng.normal(size=len(reg)), "ty": z, "tz": z, "cx": z, "cy": z, "cz": z,
            "n_points3d": pa.array(np.full(len(reg), obs, np.int32)),
            "lat_deg": lat[reg - 1], "lon_deg": lon[reg - 1], "alt_m": z})
        tags = ["eiffel" if r < 0.6 else "paris" for r in rng.random(n)]
        store.insert_arrow("image_tags", {"image_id": pa.array(ids.astype(np.int32)), "tag": tags,
                                          "source": ["csv"] * n})
    return store, vp, len(o_pt), len(u)  # vp: the viewpoint of each photo (random points: no
    # spatial overlap structure, so this place times the stage and says nothing of quality)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--photos", type=int, default=1000)
    ap.add_argument("--viewpoints", type=int, default=5)
    ap.add_argument("--obs", type=int, default=1500, help="3D points observed per photo")
    ap.add_argument("--track-length", type=float, default=6.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    from summarize.stage import run_summarize

    rep = run_started()
    load0 = os.getloadavg()
    times, cpu, rerun = [], [], []
    timings: dict = {}  # every run with its load average at the start and the end
    with tempfile.TemporaryDirectory(prefix="summ-speed-") as tmp:
        for r in range(args.repeat):
            store, vp, n_obs, n_pts = build(Path(tmp) / f"s{r}.duckdb", args.photos, args.viewpoints,
                                            args.obs, args.track_length, seed=r)
            with timed(timings, f"summarize {r}"):
                c = time.process_time()
                s = run_summarize(store)
                cpu.append(time.process_time() - c)
            times.append(timings[f"summarize {r}"]["seconds"])
            with timed(timings, f"rerun {r}"):
                again = run_summarize(store)
            rerun.append(timings[f"rerun {r}"]["seconds"])
            store.close()
            assert again["places_done"] == 0
    load1 = os.getloadavg()
    print(f"one place of {args.photos} photos, {args.viewpoints} viewpoints, {n_obs:,} observations of "
          f"{n_pts:,} points ({args.obs} per photo): summarize {np.median(times):.2f} s wall, "
          f"{np.median(cpu):.2f} s CPU (median of {args.repeat}; wall {', '.join(f'{t:.2f}' for t in times)}; "
          f"goal <= 2 s), rerun with nothing to redo {np.median(rerun):.2f} s; "
          f"{s['canonical_views']} canonical views")
    print(f"load average at start {load0[0]:.1f}, at end {load1[0]:.1f}")
    if args.json:
        Path(args.json).write_text(json.dumps(run_finished(rep) | {"config": vars(args), "seconds": times, "rerun_seconds": rerun,
                                               "cpu_seconds": cpu, "observations": n_obs, "points": n_pts,
                                               "load_start": load0, "load_end": load1, "timings": timings},
                                              indent=1))


if __name__ == "__main__":
    sys.exit(main())
