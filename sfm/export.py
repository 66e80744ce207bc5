"""Exports of the stored reconstructions: COLMAP models and coloured PLY point clouds.

A model is rebuilt from DuckDB alone (cameras, poses, points, observations, keypoints), so
what is exported is exactly what placemine stores. Image names are ``images.path``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from index.store import Store, decode_array
from sfm import colmap, schema
from sfm.inputs import read_image_table, read_keypoints


def reconstruction_ids(store: Store) -> list[int]:
    """Ids of every stored reconstruction, ascending."""
    schema.ensure(store)
    return [int(r[0]) for r in store.con.execute(
        "SELECT reconstruction_id FROM reconstructions ORDER BY reconstruction_id").fetchall()]


def load_model(store: Store, reconstruction_id: int):
    """Rebuild one stored model as a ``pycolmap.Reconstruction`` (image ids 1..R by image_id)."""
    schema.ensure(store)
    rid = int(reconstruction_id)
    cams = store.con.execute(
        "SELECT c.image_id, c.model, c.width, c.height, c.params, p.qw, p.qx, p.qy, p.qz, p.tx, p.ty, p.tz "
        "FROM cameras c JOIN image_poses p USING (reconstruction_id, image_id) "
        "WHERE c.reconstruction_id = ? ORDER BY c.image_id", [rid]).fetchall()
    if not cams:
        raise KeyError(f"no reconstruction {rid}")
    image_ids = np.array([c[0] for c in cams], np.int64)
    imgs = read_image_table(store, image_ids.tolist())
    names = dict(zip(imgs["image_id"].tolist(), imgs["path"].tolist(), strict=True))
    kps = read_keypoints(store, image_ids.tolist())
    pts = store.query_df("SELECT point3d_id, x, y, z, r, g, b FROM points3d WHERE reconstruction_id = ? "
                         "ORDER BY point3d_id", [rid])
    obs = store.query_df("SELECT point3d_id, image_id, feature_idx FROM observations "
                         "WHERE reconstruction_id = ? ORDER BY point3d_id, image_id", [rid])
    pid = np.asarray(pts["point3d_id"], np.int64)
    o_pid = np.asarray(obs["point3d_id"], np.int64)
    o_pos = np.searchsorted(image_ids, np.asarray(obs["image_id"], np.int64))
    o_feat = np.asarray(obs["feature_idx"], np.int64)
    bounds = np.searchsorted(o_pid, pid), np.searchsorted(o_pid, pid, side="right")
    point_obs = [(o_pos[s:e], o_feat[s:e]) for s, e in zip(*bounds, strict=True)]
    xyz = np.stack([pts["x"], pts["y"], pts["z"]], 1).astype(np.float64)
    rgb = np.stack([pts["r"], pts["g"], pts["b"]], 1).astype(np.uint8)
    return colmap.build_reconstruction(
        names=[str(names[int(i)]) for i in image_ids], camera_models=[c[1] for c in cams],
        camera_params=[decode_array(c[4], np.float64) for c in cams],
        widths=np.array([c[2] for c in cams]), heights=np.array([c[3] for c in cams]),
        cam_from_world=np.array([c[5:12] for c in cams], np.float64),
        keypoints=[kps[int(i)] for i in image_ids], point_xyz=xyz, point_rgb=rgb, point_obs=point_obs)


def export_colmap(store: Store, out_dir: str | os.PathLike, reconstruction_ids_: list[int] | None = None
                  ) -> list[str]:
    """Write each model as a COLMAP binary model under ``out_dir/<reconstruction_id>/``.

    Returns
    -------
    list of str
        The folders written.
    """
    ids = reconstruction_ids(store) if reconstruction_ids_ is None else list(reconstruction_ids_)
    written = []
    for rid in ids:
        d = Path(out_dir) / str(rid)
        colmap.write_model(load_model(store, rid), d)
        written.append(str(d))
    return written


def write_ply(path: str | os.PathLike, xyz: np.ndarray, rgb: np.ndarray) -> None:
    """Binary little-endian PLY of coloured points.

    Parameters
    ----------
    xyz : (P, 3) float
    rgb : (P, 3) uint8
    """
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    rgb = np.asarray(rgb, np.uint8).reshape(-1, 3)
    rec = np.empty(len(xyz), dtype=[("x", "<f8"), ("y", "<f8"), ("z", "<f8"),
                                    ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    rec["x"], rec["y"], rec["z"] = xyz.T
    rec["red"], rec["green"], rec["blue"] = rgb.T
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"element vertex {len(rec)}\n"
              "property double x\nproperty double y\nproperty double z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n")
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(rec.tobytes())


def export_ply(store: Store, path: str | os.PathLike, reconstruction_id: int | None = None) -> int:
    """Write the coloured points of one model (default: every model, each in its own frame).

    Returns
    -------
    int
        Points written.
    """
    schema.ensure(store)
    where, params = ("WHERE reconstruction_id = ?", [int(reconstruction_id)]) if reconstruction_id is not None \
        else ("", [])
    pts = store.query_df(f"SELECT x, y, z, r, g, b FROM points3d {where} ORDER BY reconstruction_id, point3d_id",
                         params)
    xyz = np.stack([pts["x"], pts["y"], pts["z"]], 1)
    rgb = np.stack([pts["r"], pts["g"], pts["b"]], 1)
    write_ply(path, xyz, rgb)
    return len(xyz)
