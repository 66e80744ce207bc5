"""Exports of the stored reconstructions: COLMAP models, PLY point clouds, NVM and Bundler files.

A model is rebuilt from DuckDB alone (cameras, poses, points, observations, keypoints), so
what is exported is exactly what placemine stores. Image names are ``images.path``.

``frame='enu'`` writes a geo-registered model in local east-north-up metres at its reference
(``reconstructions.ref_lat_deg``, ...), as COLMAP's ``model_aligner`` would: every model of a
collection then lines up with the others and with GPS. Models without geo-registration stay
in their own frame.

pycolmap 4.2 binds no NVM or Bundler writer (COLMAP's ``ExportNVM`` / ``ExportBundler`` are not
exposed), so :func:`write_nvm` and :func:`write_bundler` write those formats from the stored
arrays, in the conventions of VisualSfM's NVM_V3 and Bundler v0.3.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from index.store import Store, decode_array
from sfm import colmap, schema
from sfm.inputs import read_image_table, read_keypoints

FRAMES = ("model", "enu")


def reconstruction_ids(store: Store) -> list[int]:
    """Ids of every stored reconstruction, ascending."""
    schema.ensure(store)
    return [int(r[0]) for r in store.con.execute(
        "SELECT reconstruction_id FROM reconstructions ORDER BY reconstruction_id").fetchall()]


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _matrix_to_quat(r: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(r).as_quat()
    q = np.array([w, x, y, z])
    return q if w >= 0 else -q


@dataclass
class ModelArrays:
    """One stored model as arrays (COLMAP conventions: pixel centres at +0.5 in ``xy``)."""

    reconstruction_id: int
    names: list[str]                     # R image names (images.path)
    image_ids: np.ndarray                # (R,) int64
    camera_models: list[str]             # R COLMAP model names
    camera_params: list[np.ndarray]      # R (P,) float64
    widths: np.ndarray                   # (R,) int64
    heights: np.ndarray                  # (R,) int64
    camera_of_image: np.ndarray          # (R,) int64: images with equal intrinsics share an index
    cam_from_world: np.ndarray           # (R, 7) float64 qw qx qy qz tx ty tz
    keypoints: list[np.ndarray]          # R (N_i, 4) float32 placemine pixel convention
    xyz: np.ndarray                      # (P, 3) float64
    rgb: np.ndarray                      # (P, 3) uint8
    point_obs: list[tuple[np.ndarray, np.ndarray]]  # per point: image positions (k,), feature idx (k,)
    frame: str = "model"                 # 'model' or 'enu'
    enu_ref: tuple[float, float, float] | None = None  # lat, lon, alt of the ENU origin

    @property
    def centres(self) -> np.ndarray:
        """(R, 3) camera centres."""
        return np.array([-_quat_to_matrix(c[:4]).T @ c[4:] for c in self.cam_from_world]).reshape(-1, 3)

    def focal_px(self, k: int) -> float:
        """Mean focal length of image ``k`` (COLMAP's MeanFocalLength)."""
        from sfm.colmap import camera_focal_lengths

        return float(np.mean(camera_focal_lengths(self.camera_models[k], self.camera_params[k])))

    def principal_point(self, k: int) -> tuple[float, float]:
        from sfm.colmap import camera_principal_point

        return camera_principal_point(self.camera_models[k], self.camera_params[k])


def shared_camera_index(models: list[str], widths: np.ndarray, heights: np.ndarray,
                        params: list[np.ndarray]) -> np.ndarray:
    """Index of each image's camera: images whose model, size and parameters are identical
    (photos that shared intrinsics in bundle adjustment) get the same one.

    Returns
    -------
    (R,) int64, 0..C-1 in order of first appearance
    """
    keys: dict[tuple, int] = {}
    out = np.empty(len(models), np.int64)
    for k in range(len(models)):
        key = (models[k], int(widths[k]), int(heights[k]), np.asarray(params[k], np.float64).tobytes())
        out[k] = keys.setdefault(key, len(keys))
    return out


def enu_from_model(store: Store, reconstruction_id: int) -> dict | None:
    """The stored similarity ``enu = scale * R @ x + t`` of a model and its reference, or None."""
    row = store.con.execute(
        "SELECT geo_scale, geo_rotation, geo_translation, ref_lat_deg, ref_lon_deg, ref_alt_m "
        "FROM reconstructions WHERE reconstruction_id = ?", [int(reconstruction_id)]).fetchall()
    if not row or row[0][0] is None or row[0][1] is None:
        return None
    s, q, t, lat, lon, alt = row[0]
    return {"scale": float(s), "rotation": _quat_to_matrix(decode_array(q, np.float64)),
            "translation": decode_array(t, np.float64).reshape(3), "ref": (float(lat), float(lon), float(alt or 0.0))}


def transform_arrays(xyz: np.ndarray, cam_from_world: np.ndarray, scale: float, rotation: np.ndarray,
                     translation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Apply ``x' = scale * R @ x + t`` to points and poses (pure).

    Parameters
    ----------
    xyz : (P, 3) float ; cam_from_world : (R, 7) float qw qx qy qz tx ty tz
    scale : float ; rotation : (3, 3) ; translation : (3,)

    Returns
    -------
    xyz' (P, 3), cam_from_world' (R, 7): the same cameras seeing the same points, so every
    reprojection is unchanged. With x = R^T (x' - t) / s, a camera's x_c = Rc x + tc becomes
    (up to the metric scale of camera coordinates, which projection ignores)
    Rc R^T x' + s tc - Rc R^T t.
    """
    r = np.asarray(rotation, np.float64)
    t = np.asarray(translation, np.float64).reshape(3)
    xyz2 = scale * np.asarray(xyz, np.float64).reshape(-1, 3) @ r.T + t
    out = np.empty_like(np.asarray(cam_from_world, np.float64).reshape(-1, 7))
    for k, c in enumerate(np.asarray(cam_from_world, np.float64).reshape(-1, 7)):
        rc = _quat_to_matrix(c[:4])
        r2 = rc @ r.T
        out[k, :4] = _matrix_to_quat(r2)
        out[k, 4:] = scale * c[4:] - r2 @ t
    return xyz2, out


def read_model_arrays(store: Store, reconstruction_id: int, frame: str = "model") -> ModelArrays:
    """One stored model as :class:`ModelArrays` (``frame='enu'``: geo-registered models in
    local east-north-up metres; others unchanged, with ``frame`` left 'model')."""
    if frame not in FRAMES:
        raise ValueError(f"unknown frame {frame!r} ({', '.join(FRAMES)})")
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
    xyz = np.stack([pts["x"], pts["y"], pts["z"]], 1).astype(np.float64).reshape(-1, 3)
    rgb = np.stack([pts["r"], pts["g"], pts["b"]], 1).astype(np.uint8).reshape(-1, 3)
    models = [str(c[1]) for c in cams]
    params = [decode_array(c[4], np.float64) for c in cams]
    widths = np.array([c[2] for c in cams], np.int64)
    heights = np.array([c[3] for c in cams], np.int64)
    cfw = np.array([c[5:12] for c in cams], np.float64)
    out_frame, ref = "model", None
    if frame == "enu":
        g = enu_from_model(store, rid)
        if g is not None:
            xyz, cfw = transform_arrays(xyz, cfw, g["scale"], g["rotation"], g["translation"])
            out_frame, ref = "enu", g["ref"]
    return ModelArrays(rid, [str(names[int(i)]) for i in image_ids], image_ids, models, params, widths, heights,
                       shared_camera_index(models, widths, heights, params), cfw,
                       [kps[int(i)] for i in image_ids], xyz, rgb, point_obs, out_frame, ref)


def to_pycolmap(m: ModelArrays):
    """A ``pycolmap.Reconstruction`` of the arrays (shared intrinsics written once)."""
    return colmap.build_reconstruction(
        names=m.names, camera_models=m.camera_models, camera_params=m.camera_params, widths=m.widths,
        heights=m.heights, cam_from_world=m.cam_from_world, keypoints=m.keypoints, point_xyz=m.xyz,
        point_rgb=m.rgb, point_obs=m.point_obs, camera_of_image=m.camera_of_image)


def load_model(store: Store, reconstruction_id: int, frame: str = "model"):
    """Rebuild one stored model as a ``pycolmap.Reconstruction`` (image ids 1..R by image_id)."""
    return to_pycolmap(read_model_arrays(store, reconstruction_id, frame))


def _ids(store: Store, ids: list[int] | None) -> list[int]:
    return reconstruction_ids(store) if ids is None else [int(i) for i in ids]


def export_colmap(store: Store, out_dir: str | os.PathLike, reconstruction_ids_: list[int] | None = None,
                  frame: str = "model") -> list[str]:
    """Write each model as a COLMAP binary model under ``out_dir/<reconstruction_id>/``.

    Parameters
    ----------
    frame : 'model' (as reconstructed) or 'enu' (geo-registered models in local east-north-up
        metres at their reference; the reference is written to ``enu_reference.txt`` beside
        the model as ``lat_deg lon_deg alt_m``)

    Returns
    -------
    list of str
        The folders written.
    """
    written = []
    for rid in _ids(store, reconstruction_ids_):
        m = read_model_arrays(store, rid, frame)
        d = Path(out_dir) / str(rid)
        colmap.write_model(to_pycolmap(m), d)
        if m.enu_ref is not None:
            (d / "enu_reference.txt").write_text(
                "# lat_deg lon_deg alt_m of the origin of this model's east-north-up frame (metres)\n"
                f"{m.enu_ref[0]:.9f} {m.enu_ref[1]:.9f} {m.enu_ref[2]:.3f}\n")
        written.append(str(d))
    return written


def write_ply(path: str | os.PathLike, xyz: np.ndarray, rgb: np.ndarray, is_camera: np.ndarray | None = None
              ) -> None:
    """Binary little-endian PLY of coloured points.

    Parameters
    ----------
    xyz : (P, 3) float
    rgb : (P, 3) uint8
    is_camera : (P,) bool, optional; adds a ``uchar camera`` property (1 = a camera centre)
    """
    xyz = np.asarray(xyz, np.float64).reshape(-1, 3)
    rgb = np.asarray(rgb, np.uint8).reshape(-1, 3)
    fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if is_camera is not None:
        fields.append(("camera", "u1"))
    rec = np.empty(len(xyz), dtype=fields)
    rec["x"], rec["y"], rec["z"] = xyz.T
    rec["red"], rec["green"], rec["blue"] = rgb.T
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"element vertex {len(rec)}\n"
              "property double x\nproperty double y\nproperty double z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\n")
    if is_camera is not None:
        rec["camera"] = np.asarray(is_camera, bool).astype(np.uint8)
        header += "comment camera = 1 marks a camera centre (drawn red), 0 a 3D point\nproperty uchar camera\n"
    header += "end_header\n"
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


CAMERA_RGB = (255, 0, 0)


def export_ply_models(store: Store, out_dir: str | os.PathLike, reconstruction_ids_: list[int] | None = None,
                      frame: str = "model") -> list[str]:
    """One PLY per model, ``out_dir/<reconstruction_id>.ply``: the points with their colours,
    then the camera centres (red, ``camera`` = 1), in the model's frame or ENU (``frame``)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for rid in _ids(store, reconstruction_ids_):
        m = read_model_arrays(store, rid, frame)
        c = m.centres
        xyz = np.concatenate([m.xyz, c])
        rgb = np.concatenate([m.rgb, np.tile(np.array(CAMERA_RGB, np.uint8), (len(c), 1))])
        flag = np.concatenate([np.zeros(len(m.xyz), bool), np.ones(len(c), bool)])
        p = out / f"{rid}.ply"
        write_ply(p, xyz, rgb, flag)
        written.append(str(p))
    return written


def _radial_k1(model: str, params: np.ndarray) -> tuple[float, float]:
    """(k1, k2) of a COLMAP camera in Bundler's model (0 for pinhole models)."""
    p = np.asarray(params, np.float64)
    if model in ("SIMPLE_PINHOLE", "PINHOLE"):
        return 0.0, 0.0
    if model == "SIMPLE_RADIAL":
        return float(p[3]), 0.0
    if model == "RADIAL":
        return float(p[3]), float(p[4])
    raise ValueError(f"camera model {model} has no NVM/Bundler equivalent (pinhole or radial only)")


def _image_xy(m: ModelArrays, k: int, feat: np.ndarray) -> np.ndarray:
    """COLMAP pixel coordinates (pixel centres at +0.5) of image ``k``'s features."""
    return np.asarray(m.keypoints[k], np.float64)[np.asarray(feat, np.int64), :2] + colmap.COLMAP_PX_OFFSET


def write_nvm(m: ModelArrays, path: str | os.PathLike) -> None:
    """VisualSfM's NVM_V3: per camera ``name focal qw qx qy qz cx cy cz k 0`` (world-to-camera
    rotation, camera centre, radial distortion k = -k1), per point ``x y z r g b n`` then
    ``image feature x y`` per observation with x, y measured from the principal point."""
    lines = ["NVM_V3 ", " ", f"{len(m.names)}  "]
    for k, name in enumerate(m.names):
        k1, _ = _radial_k1(m.camera_models[k], m.camera_params[k])
        c = m.centres[k]
        q = m.cam_from_world[k, :4]
        lines.append(f"{name} {m.focal_px(k):.17g} {q[0]:.17g} {q[1]:.17g} {q[2]:.17g} {q[3]:.17g} "
                     f"{c[0]:.17g} {c[1]:.17g} {c[2]:.17g} {-k1:.17g} 0")
    lines += ["", f"{len(m.xyz)}"]
    pp = [m.principal_point(k) for k in range(len(m.names))]
    for p in range(len(m.xyz)):
        pos, feat = m.point_obs[p]
        _, first = np.unique(pos, return_index=True)   # NVM allows one observation per image
        obs = []
        for j in sorted(first):
            k, f = int(pos[j]), int(feat[j])
            x, y = _image_xy(m, k, [f])[0]
            obs.append(f"{k} {f} {x - pp[k][0]:.17g} {y - pp[k][1]:.17g}")
        x, y, z = m.xyz[p]
        r, g, b = (int(v) for v in m.rgb[p])
        lines.append(f"{x:.17g} {y:.17g} {z:.17g} {r} {g} {b} {len(obs)} " + " ".join(obs))
    lines += ["", "0", ""]   # no further models in the file
    Path(path).write_text("\n".join(lines))


def write_bundler(m: ModelArrays, path: str | os.PathLike, list_path: str | os.PathLike) -> None:
    """Bundler v0.3 (``bundle.out``) and its image list: per camera ``f k1 k2``, R and t with
    Bundler's camera looking down -z (rows 2 and 3 of COLMAP's R and t negated); per point
    position, colour and ``image feature x y`` with x right, y up from the principal point."""
    lines = ["# Bundle file v0.3", f"{len(m.names)} {len(m.xyz)}"]
    for k in range(len(m.names)):
        k1, k2 = _radial_k1(m.camera_models[k], m.camera_params[k])
        r = _quat_to_matrix(m.cam_from_world[k, :4]) * np.array([[1.0], [-1.0], [-1.0]])
        t = m.cam_from_world[k, 4:] * np.array([1.0, -1.0, -1.0])
        lines.append(f"{m.focal_px(k):.17g} {k1:.17g} {k2:.17g}")
        lines += [" ".join(f"{v:.17g}" for v in row) for row in r]
        lines.append(" ".join(f"{v:.17g}" for v in t))
    pp = [m.principal_point(k) for k in range(len(m.names))]
    for p in range(len(m.xyz)):
        pos, feat = m.point_obs[p]
        lines.append(" ".join(f"{v:.17g}" for v in m.xyz[p]))
        lines.append(" ".join(str(int(v)) for v in m.rgb[p]))
        obs = []
        for k, f in zip(pos.tolist(), feat.tolist(), strict=True):
            x, y = _image_xy(m, k, [f])[0]
            obs.append(f"{k} {f} {x - pp[k][0]:.17g} {pp[k][1] - y:.17g}")
        lines.append(f"{len(obs)} " + " ".join(obs))
    Path(path).write_text("\n".join(lines) + "\n")
    Path(list_path).write_text("".join(f"{n}\n" for n in m.names))


def export_nvm(store: Store, out_dir: str | os.PathLike, reconstruction_ids_: list[int] | None = None,
               frame: str = "model") -> list[str]:
    """``out_dir/<reconstruction_id>.nvm`` per model (see :func:`write_nvm`)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for rid in _ids(store, reconstruction_ids_):
        p = out / f"{rid}.nvm"
        write_nvm(read_model_arrays(store, rid, frame), p)
        written.append(str(p))
    return written


def export_bundler(store: Store, out_dir: str | os.PathLike, reconstruction_ids_: list[int] | None = None,
                   frame: str = "model") -> list[str]:
    """``out_dir/<reconstruction_id>/bundle.out`` and ``list.txt`` per model (see :func:`write_bundler`)."""
    written = []
    for rid in _ids(store, reconstruction_ids_):
        d = Path(out_dir) / str(rid)
        d.mkdir(parents=True, exist_ok=True)
        write_bundler(read_model_arrays(store, rid, frame), d / "bundle.out", d / "list.txt")
        written.append(str(d / "bundle.out"))
    return written
