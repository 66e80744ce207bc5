"""The vanishing point stage: every photo's lines analysed (:mod:`sfm.vanishing`) and stored.

``vanishing_points`` holds one row per analysed photo (its points, horizon, focal length,
principal point, rotation and vertical; NULL where the lines fix nothing),
``vanishing_errors`` one per photo that could not be decoded; both belong to ``sfm``
(:mod:`sfm.schema`). :func:`vanishing_chunks` is the stage's work for the runner,
:func:`read_vanishing` and :func:`stored_result` read it back.
"""

from __future__ import annotations

import numpy as np

from sfm.vanishing import VanishingConfig, VanishingResult, analyse_file


def _vanishing_task(item: tuple) -> VanishingResult:
    """``(image_id, file, width, height, focal_hint_px, cfg)`` -> result (a worker's task)."""
    _, path, w, h, hint, cfg = item
    return analyse_file(path, w, h, cfg, hint)


def _result_rows(image_ids: list[int], results: list[VanishingResult], hints: list, run_id: int | None) -> dict:
    import pyarrow as pa

    from index.store import encode_array

    def col(vals):
        return pa.array([None if v is None else float(v) for v in vals], pa.float64())

    pts = [np.column_stack([r.vanishing_points.reshape(-1, 4), r.axis.reshape(-1, 1).astype(np.float64)])
           for r in results]
    hz = [r.horizon if r.horizon is not None else (None, None, None) for r in results]
    up = [r.up_camera if r.up_camera is not None else (None, None, None) for r in results]
    pp = [r.principal_px if r.principal_px is not None else (None, None) for r in results]
    return {
        "image_id": pa.array(image_ids, pa.int32()),
        "n_segments": pa.array([r.n_segments for r in results], pa.int32()),
        "points": pa.array([encode_array(p, np.float64, (5,)) for p in pts], pa.binary()),
        "horizon_a": col([h[0] for h in hz]), "horizon_b": col([h[1] for h in hz]),
        "horizon_c": col([h[2] for h in hz]),
        "focal_px": col([r.focal_px for r in results]), "focal_std_px": col([r.focal_std_px for r in results]),
        "cx_px": col([p[0] for p in pp]), "cy_px": col([p[1] for p in pp]),
        "principal_std_px": col([r.principal_std_px for r in results]),
        "rotation": pa.array([None if r.rotation is None else encode_array(r.rotation, np.float64, (3,))
                              for r in results], pa.binary()),
        "rotation_std_deg": col([r.rotation_std_deg for r in results]),
        "up_x": col([u[0] for u in up]), "up_y": col([u[1] for u in up]), "up_z": col([u[2] for u in up]),
        "confidence": col([r.confidence for r in results]),
        "focal_hint_px": col(hints),
        "run_id": pa.array([run_id] * len(results), pa.int32()),
    }


STAGE = "vanishing-points"  # the stage's name (runs.stage, `placemine vanishing-points`, --until)


def images_not_vanished(store, cfg: VanishingConfig | None = None) -> np.ndarray:
    """Photos with neither vanishing points nor a recorded vanishing error (what a rerun of
    the stage would do), ascending ``(N,) int64``: none once the stage has run."""
    if not store.has_table("vanishing_points"):
        return np.zeros(0, np.int64)
    r = store.query_df("SELECT image_id FROM images WHERE image_id NOT IN (SELECT image_id FROM vanishing_points) "
                       "AND image_id NOT IN (SELECT image_id FROM vanishing_errors) ORDER BY image_id")
    return np.asarray(r["image_id"], np.int64)


def vanishing_chunks(store, cfg: VanishingConfig, run):
    """The stage's work for the runner (:class:`index.stage.Chunks`): every photo without a
    ``vanishing_points`` or ``vanishing_errors`` row (so a rerun resumes), analysed by
    :func:`_vanishing_task`, written a chunk of ``cfg.chunk_images`` photos at a time. A photo
    that cannot be decoded gets a ``vanishing_errors`` row and the run goes on.

    ``run.counts`` gets ``photos`` analysed, ``with_focal``, ``with_vertical``, ``errors`` and
    ``skipped_done``.
    """
    import os

    import pyarrow as pa

    from index.stage import Chunks
    from sfm import schema
    from sfm.inputs import read_image_table

    schema.ensure(store)
    images = read_image_table(store)
    done = set(int(i) for i, in store.con.execute(
        "SELECT image_id FROM vanishing_points UNION ALL SELECT image_id FROM vanishing_errors").fetchall())
    todo = [k for k, i in enumerate(images["image_id"]) if int(i) not in done]
    run.counts.update({"photos": 0, "with_focal": 0, "with_vertical": 0, "errors": 0,
                       "skipped_done": len(images["image_id"]) - len(todo)})

    def items():
        for k in todo:
            f = images["focal_px"][k]
            yield (int(images["image_id"][k]), os.path.join(str(images["root"][k]), str(images["path"][k])),
                   int(images["width"][k]), int(images["height"][k]),
                   float(f) if np.isfinite(f) and f > 0 else None, cfg)

    def write(ok, failed):
        if ok:
            # the EXIF focal is recorded where it gave the vertical (the lines fixed no focal)
            hints = [it[4] if r.focal_px is None and r.up_camera is not None else None for it, r in ok]
            store.insert_arrow("vanishing_points", _result_rows([it[0] for it, _ in ok], [r for _, r in ok],
                                                                hints, run.run_id), on_conflict="replace")
        if failed:
            store.insert_arrow("vanishing_errors", {
                "image_id": pa.array([it[0] for it, _ in failed], pa.int32()),
                "reason": [e.message[:500] for _, e in failed]}, on_conflict="replace")
        return {"photos": len(ok), "errors": len(failed),
                "with_focal": sum(r.focal_px is not None for _, r in ok),
                "with_vertical": sum(r.up_camera is not None for _, r in ok)}

    return Chunks(items(), _vanishing_task, write, chunk=cfg.chunk_images, total=len(todo), unit="img")


def run_vanishing(store, cfg: VanishingConfig = VanishingConfig(), workers: int | None = None,
                  dask_address: str | None = None, progress=False, redo: bool = False) -> dict:
    """Vanishing points of every photo not analysed yet (``vanishing_points``; resumable):
    :func:`vanishing_chunks` on the runner, after forgetting every stored analysis with ``redo``.

    Returns
    -------
    dict
        ``photos`` analysed now, ``with_focal``, ``with_vertical``, ``errors``, ``skipped_done``.
    """
    from index.stage import Execution, run_chunked
    from sfm import schema

    schema.ensure(store)
    with store.run(STAGE, cfg) as run:
        if redo:
            store.con.execute("DELETE FROM vanishing_points")
            store.con.execute("DELETE FROM vanishing_errors")
        run_chunked(store, run, vanishing_chunks(store, cfg, run), Execution(workers, dask_address, progress))
    return dict(run.counts)


def read_vanishing(store, image_ids=None) -> dict[str, np.ndarray]:
    """The stored analyses (ordered by image_id; NULLs as NaN).

    Returns
    -------
    dict
        ``image_id`` (N,) int64; ``focal_px``, ``focal_std_px``, ``confidence`` (N,) float64;
        ``horizon`` (N, 3), ``up_camera`` (N, 3), ``principal_px`` (N, 2) float64 (NaN rows
        where unknown); ``points`` list of (K, 5) float64 (x, y, w, n_segments, axis);
        ``rotation`` list of (3, 3) float64 or None; ``n_segments`` (N,) int64.
    """
    from index.store import decode_array
    from sfm.readers import _ready

    keys = ("image_id", "n_segments", "focal_px", "focal_std_px", "confidence")
    if not _ready(store) or not store.has_table("vanishing_points"):
        return {"image_id": np.zeros(0, np.int64), "n_segments": np.zeros(0, np.int64),
                "focal_px": np.zeros(0), "focal_std_px": np.zeros(0), "confidence": np.zeros(0),
                "horizon": np.zeros((0, 3)), "up_camera": np.zeros((0, 3)), "principal_px": np.zeros((0, 2)),
                "points": [], "rotation": []}
    sql = ("SELECT image_id, n_segments, focal_px, focal_std_px, confidence, horizon_a, horizon_b, horizon_c, "
           "up_x, up_y, up_z, cx_px, cy_px, points, rotation FROM vanishing_points")
    params: list = []
    if image_ids is not None:
        sql += " WHERE image_id IN (SELECT unnest(?::INTEGER[]))"
        params = [[int(i) for i in image_ids]]
    rows = store.con.execute(sql + " ORDER BY image_id", params).fetchall()

    def f64(vals):
        return np.array([np.nan if v is None else float(v) for v in vals], np.float64)

    cols = list(zip(*rows, strict=True)) if rows else [[] for _ in range(15)]
    out = {k: f64(cols[i]) for i, k in enumerate(keys) if k not in ("image_id", "n_segments")}
    out["image_id"] = np.asarray(cols[0], np.int64)
    out["n_segments"] = np.asarray(cols[1], np.int64)
    out["horizon"] = np.column_stack([f64(cols[5]), f64(cols[6]), f64(cols[7])]).reshape(-1, 3)
    out["up_camera"] = np.column_stack([f64(cols[8]), f64(cols[9]), f64(cols[10])]).reshape(-1, 3)
    out["principal_px"] = np.column_stack([f64(cols[11]), f64(cols[12])]).reshape(-1, 2)
    out["points"] = [decode_array(b, np.float64, (5,)) for b in cols[13]]
    out["rotation"] = [None if b is None else decode_array(b, np.float64, (3,)).reshape(3, 3) for b in cols[14]]
    return out


def stored_result(store, image_id: int) -> VanishingResult | None:
    """One photo's stored analysis as a :class:`VanishingResult` (None when not analysed)."""
    got = read_vanishing(store, [image_id])
    if not len(got["image_id"]):
        return None

    def opt(a):
        a = np.asarray(a, np.float64)
        return None if not np.all(np.isfinite(a)) else a

    pts = got["points"][0].reshape(-1, 5)
    f = float(got["focal_px"][0])
    return VanishingResult(vanishing_points=pts[:, :4], axis=pts[:, 4].astype(np.int8), horizon=opt(got["horizon"][0]),
                           focal_px=f if np.isfinite(f) else None,
                           focal_std_px=float(got["focal_std_px"][0]) if np.isfinite(got["focal_std_px"][0]) else None,
                           principal_px=opt(got["principal_px"][0]), rotation=got["rotation"][0],
                           up_camera=opt(got["up_camera"][0]), confidence=float(got["confidence"][0]),
                           n_segments=int(got["n_segments"][0]))
