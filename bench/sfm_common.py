"""Shared helpers of the sfm benchmarks: run placemine's real stages, score camera centres."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from measure import timed

from index.store import Store


def run_placemine(db: Path, photos: Path, max_image_size: int = 1600, exhaustive: bool = False,
                  workers: int | None = None, k: int | None = None, extract_kw: dict | None = None,
                  match_kw: dict | None = None, **recon_kw) -> dict:
    """ingest -> extract -> (vocab + retrieve | exhaustive pairs) -> match -> tracks -> reconstruct.

    ``extract_kw`` / ``match_kw`` override fields of ``ExtractConfig`` / ``MatchConfig``;
    ``recon_kw`` those of ``ReconstructConfig``. Returns per-stage seconds and the stage summaries.
    """
    from index.features import ExtractConfig, run_extract
    from index.ingest import run_ingest
    from index.pairs import PairsConfig, run_retrieve
    from sfm.match import MatchConfig, run_match
    from sfm.reconstruct import ReconstructConfig, run_reconstruct
    from sfm.tracks import run_tracks

    out: dict = {"seconds": {}, "loadavg": {}}
    timing: dict = {}

    def stage(name):
        return timed(timing, name)

    store = Store(db)
    try:
        with stage("ingest"):
            run_ingest(store, photos, workers=workers)
        with stage("extract"):
            run_extract(store, ExtractConfig(**{"max_image_size": max_image_size, **(extract_kw or {})}), workers=workers)
        with stage("pairs"):
            if exhaustive:
                run_retrieve(store, PairsConfig(mode="exhaustive"), progress=False)
            else:
                from index.vocab import run_vocab
                from index.vocab_settings import VocabConfig

                run_vocab(store, VocabConfig())
                kw = {"k": k} if k else {}
                run_retrieve(store, PairsConfig(**kw), progress=False)
        with stage("match"):
            out["match"] = run_match(store, MatchConfig(**(match_kw or {})), workers=workers)
        with stage("tracks"):
            out["tracks"] = run_tracks(store)
        with stage("reconstruct"):
            out["reconstruct"] = run_reconstruct(store, ReconstructConfig(**recon_kw))
        out["models"] = models_of(store)
    finally:
        store.close()
        for name, rec in timing.items():
            out["seconds"][name] = rec["seconds"]
            out["loadavg"][name] = [rec["loadavg_start"], rec["loadavg_end"]]
    out["seconds"]["total"] = sum(v for k_, v in out["seconds"].items() if k_ != "ingest") + out["seconds"]["ingest"]
    return out


def models_of(store: Store) -> list[dict]:
    """Each stored model's image names, centres, focal lengths (px), distinct cameras and
    reprojection error, largest first."""
    recs = store.con.execute("SELECT reconstruction_id, mean_reproj_error_px, n_observations "
                             "FROM reconstructions ORDER BY n_images DESC").fetchall()
    out = []
    for rid, err, n_obs in recs:
        rows = store.con.execute(
            "SELECT i.path, p.cx, p.cy, p.cz, c.focal_px, c.params FROM image_poses p "
            "JOIN images i USING (image_id) JOIN cameras c USING (reconstruction_id, image_id) "
            "WHERE p.reconstruction_id = ? ORDER BY i.path", [rid]).fetchall()
        out.append({"names": [r[0] for r in rows], "centres": np.array([r[1:4] for r in rows]).reshape(-1, 3),
                    "focal_px": np.array([r[4] for r in rows], np.float64),
                    # photos with identical intrinsics share a camera (one COLMAP camera each)
                    "n_cameras": len({bytes(r[5]) for r in rows}),
                    "mean_reproj_error_px": err, "n_observations": n_obs})
    return out


def read_strecha_centres(gt_dir: Path) -> dict[str, np.ndarray]:
    """``{image name: camera centre}`` from Strecha ``*.camera`` files (K, distortion, R, C, size)."""
    out = {}
    for f in sorted(Path(gt_dir).glob("*.camera")):
        v = np.array(f.read_text().split(), float)
        out[f.name[: -len(".camera")]] = v[3 * 3 + 3 + 9: 3 * 3 + 3 + 9 + 3]
    return out


def read_strecha_focals(gt_dir: Path) -> dict[str, float]:
    """``{image name: mean focal length (px of the stored photo)}`` from Strecha ``*.camera`` files."""
    out = {}
    for f in sorted(Path(gt_dir).glob("*.camera")):
        v = np.array(f.read_text().split(), float)
        out[f.name[: -len(".camera")]] = float((v[0] + v[4]) / 2)
    return out


def centre_errors(names: list[str], centres: np.ndarray, gt: dict[str, np.ndarray]) -> np.ndarray | None:
    """Camera-centre errors (gt units) after a least-squares similarity alignment."""
    from sfm.colmap import sim3_from_points

    base = [Path(n).name for n in names]
    keep = [i for i, n in enumerate(base) if n in gt]
    if len(keep) < 3:
        return None
    src = centres[keep]
    tgt = np.array([gt[base[i]] for i in keep])
    s, r, t = sim3_from_points(src, tgt)
    return np.linalg.norm(s * src @ r.T + t - tgt, axis=1)
