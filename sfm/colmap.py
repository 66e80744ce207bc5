"""The one module of placemine that calls pycolmap (tested against pycolmap 4.2.x).

pycolmap's Python API moves between releases (quaternion order, rigs and frames, option
names), so every call sits here behind plain numpy-in, numpy-out functions. Everything else in
``sfm`` sees arrays and dicts only.

Pixel convention: placemine keypoints follow OpenCV (the centre of the top-left pixel is
``(0, 0)``); COLMAP puts it at ``(0.5, 0.5)``. Functions here take and return placemine
coordinates and shift by :data:`COLMAP_PX_OFFSET` at the boundary.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from index.processes import keep_signal_handlers

with keep_signal_handlers():  # glog's SIGTERM handler would print a C stack trace
    import pycolmap

COLMAP_PX_OFFSET = 0.5
# A focal length guess when EXIF gives none: COLMAP's own default (1.2 x the longer side).
DEFAULT_FOCAL_FACTOR = 1.2


def quiet(level: int = 2) -> None:
    """Silence pycolmap's glog output below ``level`` (0 info, 1 warning, 2 error, 3 fatal)."""
    pycolmap.logging.minloglevel = level
    pycolmap.logging.stderrthreshold = max(level, 2)


quiet()


@dataclass(frozen=True)
class CameraSpec:
    """A photo's camera as placemine knows it before reconstruction (picklable).

    ``focal_px`` is the EXIF prior in pixels of the oriented image, or ``None``.
    """

    width: int
    height: int
    focal_px: float | None = None
    model: str = "SIMPLE_RADIAL"


def make_camera(spec: CameraSpec) -> pycolmap.Camera:
    """A pycolmap camera with the EXIF focal prior where known (COLMAP's guess otherwise)."""
    prior = spec.focal_px is not None and np.isfinite(spec.focal_px) and spec.focal_px > 0
    f = float(spec.focal_px) if prior else DEFAULT_FOCAL_FACTOR * max(spec.width, spec.height)
    cam = pycolmap.Camera.create_from_model_name(0, spec.model, f, int(spec.width), int(spec.height))
    cam.has_prior_focal_length = bool(prior)
    return cam


def rigid_to_array(rig) -> np.ndarray:
    """(7,) float64 qw, qx, qy, qz, tx, ty, tz of a pycolmap Rigid3d (quat is xyzw there)."""
    x, y, z, w = np.asarray(rig.rotation.quat, dtype=np.float64)
    return np.array([w, x, y, z, *np.asarray(rig.translation, dtype=np.float64)])


def _array_to_rigid(a: np.ndarray) -> pycolmap.Rigid3d:
    w, x, y, z = a[:4]
    return pycolmap.Rigid3d(pycolmap.Rotation3d(np.array([x, y, z, w], dtype=np.float64)),
                            np.asarray(a[4:7], dtype=np.float64))


# --- database and mapping ----------------------------------------------------------------------


def write_database(path: str | os.PathLike, names: list[str], cameras: list[CameraSpec],  # noqa: PLR0913 - a COLMAP database's tables, aligned per photo
                   keypoints: list[np.ndarray], pairs: list[tuple],
                   camera_groups: list[int] | None = None,
                   gravity: list[np.ndarray | None] | None = None) -> dict[int, int]:
    """Write a COLMAP database for one component.

    Parameters
    ----------
    path : path
        The new database file (must not exist).
    names : list of str
        Image names (``images.path``), one per photo.
    cameras : list of CameraSpec
        One camera per photo (a photo's own intrinsics: Internet photos share none).
    keypoints : list of (N_i, 2+) float32
        Each photo's keypoints, all of them, so COLMAP point2D index == placemine feature index.
    pairs : list of (i, j, inliers, config, model, geometry)
        Verified pairs as positions into ``names``; ``inliers`` (K, 2) feature indexes;
        ``model`` 'E', 'F' or 'H' and ``geometry`` its (3, 3) matrix or None (the global
        mapper decomposes it into a relative pose).
    gravity : list of (3,) float or None, optional
        Per photo, the direction of gravity (down) in its camera frame (OpenCV axes), or None:
        written as COLMAP pose priors, which the global mapper's rotation averaging uses
        when ``mapper.rotation_averaging.use_gravity`` is set (:func:`gravity_options`).

    Returns
    -------
    dict
        COLMAP image id -> position into ``names``.
    """
    db = pycolmap.Database.open(str(path))
    try:
        colmap_ids = []
        groups = camera_groups if camera_groups is not None else list(range(len(names)))
        group_cam: dict[int, int] = {}
        for name, spec, kp, grp in zip(names, cameras, keypoints, groups, strict=True):
            if grp not in group_cam:
                group_cam[grp] = db.write_camera(make_camera(spec))
            cid = group_cam[grp]
            iid = db.write_image(pycolmap.Image(name=name, camera_id=cid))
            xy = np.ascontiguousarray(np.asarray(kp, np.float32)[:, :2] + COLMAP_PX_OFFSET)
            db.write_keypoints(iid, xy)
            colmap_ids.append(iid)
            g = gravity[len(colmap_ids) - 1] if gravity is not None else None
            if g is not None:
                prior = pycolmap.PosePrior()
                prior.corr_data_id = pycolmap.data_t(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, int(cid)), int(iid))
                prior.gravity = np.asarray(g, np.float64) / np.linalg.norm(g)
                db.write_pose_prior(prior)
        for i, j, inl, config, model, geometry in pairs:
            tvg = pycolmap.TwoViewGeometry()
            tvg.config = getattr(pycolmap.TwoViewGeometryConfiguration, config)
            if geometry is not None and model in ("E", "F", "H"):
                setattr(tvg, model, np.asarray(geometry, np.float64).reshape(3, 3))
            tvg.inlier_matches = np.ascontiguousarray(inl, dtype=np.uint32).reshape(-1, 2)
            db.write_two_view_geometry(colmap_ids[i], colmap_ids[j], tvg)
    finally:
        db.close()
    return {cid: k for k, cid in enumerate(colmap_ids)}


def gravity_options(mapper: str) -> dict:
    """The mapper options that make it use the gravity priors of :func:`write_database`
    (pycolmap 4.2: the global mapper's rotation averaging only; the incremental mapper has
    no gravity option, so nothing)."""
    if mapper == "global":
        return {"mapper": {"rotation_averaging": {"use_gravity": True}}}
    return {}


# pycolmap's option class per mapper: options are checked against these, key by key.
MAPPER_OPTION_CLASSES = {"incremental": pycolmap.IncrementalPipelineOptions,
                         "global": pycolmap.GlobalPipelineOptions}


def _check_options(given: Mapping, default: dict, where: str) -> dict:
    """``given`` merged over ``default`` (a pycolmap ``todict()``), every key and type checked."""
    out = dict(default)
    for key, value in given.items():
        name = f"{where}.{key}"
        if key not in default:
            raise ValueError(f"unknown pycolmap option {name} (known: {', '.join(sorted(default))})")
        ref = default[key]
        if isinstance(ref, dict):
            if not isinstance(value, Mapping):
                raise ValueError(f"pycolmap option {name} takes a mapping of its own options, got {value!r}")
            out[key] = _check_options(value, ref, name)
            continue
        if isinstance(ref, bool):
            ok = isinstance(value, (bool, np.bool_))
            value = bool(value) if ok else value
        elif isinstance(ref, int):
            ok = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
            value = int(value) if ok else value
        elif isinstance(ref, float):
            ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
            value = float(value) if ok else value
        elif isinstance(ref, str):
            ok = isinstance(value, str)
        else:  # enums, paths, sets: pycolmap converts them itself when the options are built
            ok = True
        if not ok:
            raise ValueError(f"pycolmap option {name} must be {type(ref).__name__} (default {ref!r}), "
                             f"got {value!r}")
        out[key] = value
    return out


@dataclass(frozen=True)
class MapperOptions:
    """The options of one mapper run, by pycolmap's own names (as hloc passes them).

    Parameters
    ----------
    mapper : {'incremental', 'global'}
        pycolmap's incremental mapper (COLMAP, ``IncrementalPipelineOptions``) or global
        mapper (GLOMAP, ``GlobalPipelineOptions``).
    options : mapping
        Fields of that class, nested for its sub-options, e.g. ``{"min_model_size": 3,
        "mapper": {"init_min_num_inliers": 100}, "triangulation": {"min_angle": 1.5}}``.
        Every key and value type is checked against pycolmap's class when the object is made
        (a misspelt or moved option is a ``ValueError``, not silently ignored); the others keep
        COLMAP's defaults.

    Models of fewer than ``min_model_size`` photos are dropped after mapping (COLMAP keeps its
    first model whatever its size, e.g. a lone two-view model). ``extract_colors`` is always
    off: COLMAP's reader ignores EXIF orientation, so :mod:`sfm.reconstruct` samples colours
    from placemine's decoder.
    """

    mapper: str = "incremental"
    options: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        if self.mapper not in MAPPER_OPTION_CLASSES:
            raise ValueError(f"unknown mapper {self.mapper!r} (incremental or global)")
        cls = MAPPER_OPTION_CLASSES[self.mapper]
        checked = _check_options(self.options, cls().todict(), cls.__name__)
        # Keep only what was given (checked and converted), so the object prints what it changes.
        object.__setattr__(self, "options", _given(self.options, checked))

    def merged(self, options: Mapping[str, Any]) -> MapperOptions:
        """A copy with ``options`` (same form) laid over these, sub-options merged key by key."""
        return MapperOptions(self.mapper, _merge(self.options, options))

    def to_pycolmap(self):
        """The pycolmap options object (``IncrementalPipelineOptions`` or ``GlobalPipelineOptions``)."""
        opts = dict(self.options)
        if self.mapper == "incremental":
            opts["extract_colors"] = False
        return MAPPER_OPTION_CLASSES[self.mapper](opts)


def _given(given: Mapping, checked: dict) -> dict:
    return {k: _given(v, checked[k]) if isinstance(v, Mapping) else checked[k] for k, v in given.items()}


def _merge(a: Mapping, b: Mapping) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) else v
    return out


def database_ids(database_path: str | os.PathLike) -> dict[str, tuple[int, int]]:
    """``{image name: (COLMAP image id, camera id)}`` of a database from :func:`write_database`."""
    db = pycolmap.Database.open(str(database_path))
    try:
        return {im.name: (int(im.image_id), int(im.camera_id)) for im in db.read_all_images()}
    finally:
        db.close()


def run_mapper(database_path: str | os.PathLike, work_dir: str | os.PathLike,
               options: MapperOptions = MapperOptions(), out_name: str = "sparse",
               input_model: pycolmap.Reconstruction | None = None) -> list[pycolmap.Reconstruction]:
    """Run COLMAP's incremental (or global, GLOMAP) mapper, then a final bundle adjustment
    and COLMAP's filters (:func:`finish_models`: bogus cameras out, each photo in one model).

    Parameters
    ----------
    database_path : path
        A database from :func:`write_database`.
    work_dir : path
        The model folders go to ``work_dir/out_name``.
    options : MapperOptions
        Which mapper and its pycolmap options.
    input_model : pycolmap.Reconstruction, optional
        A model to continue from (incremental mapper only): its image and camera ids must be
        the database's (:func:`database_ids`, :func:`build_reconstruction` ``image_ids`` /
        ``camera_ids``). COLMAP then registers the database's other photos into it (and maps
        what it cannot reach as further models), which costs a fraction of mapping the place
        again.

    Returns
    -------
    list of pycolmap.Reconstruction
        The models of at least ``min_model_size`` photos, largest first, no photo in two.
        Colours are not extracted here (see :class:`MapperOptions`).
    """
    # glog re-reads its flags when first used in a process: set them again. Errors too are
    # silenced while mapping: "Failed to create any sparse model" is an outcome placemine
    # records (the photos stay unregistered) or retries (sfm.reconstruct's relax_init).
    quiet(3)
    try:
        out = Path(work_dir) / out_name
        out.mkdir(parents=True, exist_ok=True)
        opts = options.to_pycolmap()
        if options.mapper == "global":
            recs = pycolmap.global_mapping(str(database_path), str(work_dir), str(out), opts)
        elif input_model is not None:
            inp = Path(work_dir) / f"{out_name}-input"
            inp.mkdir(parents=True, exist_ok=True)
            input_model.write(str(inp))
            recs = pycolmap.incremental_mapping(str(database_path), str(work_dir), str(out), opts,
                                                input_path=str(inp))
        else:
            recs = pycolmap.incremental_mapping(str(database_path), str(work_dir), str(out), opts)
        return finish_models(list(recs.values()), opts)
    finally:
        quiet()


def _filter_settings(opts) -> dict:
    """The filter thresholds of a pycolmap pipeline options object (COLMAP's own checks)."""
    mapper = getattr(opts, "mapper", None)
    return {"min_focal_ratio": float(getattr(opts, "min_focal_length_ratio", 0.1)),
            "max_focal_ratio": float(getattr(opts, "max_focal_length_ratio", 10.0)),
            "max_extra_param": float(getattr(opts, "max_extra_param", 1.0)),
            "max_reproj_error_px": float(getattr(mapper, "filter_max_reproj_error", 4.0)),
            "min_tri_angle_deg": float(getattr(mapper, "filter_min_tri_angle", 1.5))}


def filter_model(rec: pycolmap.Reconstruction, min_focal_ratio: float = 0.1, max_focal_ratio: float = 10.0,  # noqa: PLR0913 - COLMAP's filter thresholds, as its own options name them
                 max_extra_param: float = 1.0, max_reproj_error_px: float = 4.0,
                 min_tri_angle_deg: float = 1.5, max_rounds: int = 3) -> int:
    """Bundle-adjust a model and apply COLMAP's filters after it, until nothing changes (in place).

    The mapper's models can hold cameras with bogus intrinsics (a focal length outside
    ``[min_focal_ratio, max_focal_ratio]`` times the larger image side, or a distortion
    parameter beyond ``max_extra_param``), which the final bundle adjustment can push
    further: on the 226-photo mixed collection one photo of a 5-photo Lund model came out of
    the relaxed retry with focal 1.3e8 px and k = -1.5e8; after the final adjustment its
    points reprojected 4e153 px off and the model's ``mean_reproj_error_px`` read 5.6e152.
    COLMAP de-registers such photos after each global adjustment (``FilterFrames``) and
    drops observations whose reprojection error exceeds ``filter_max_reproj_error`` or whose
    points are seen under too small an angle; this does the same after placemine's final
    adjustment: bogus photos out, adjust, filter points, and again while a photo turns bogus.

    Returns
    -------
    int
        Photos de-registered.
    """
    n_dereg = 0
    for _ in range(max_rounds):
        # bogus cameras leave before an adjustment: one of them drags the others' intrinsics
        # (and the points they share) with it
        om = pycolmap.ObservationManager(rec)
        bad = om.filter_frames(float(min_focal_ratio), float(max_focal_ratio), float(max_extra_param), 0)
        for frame_id in bad:
            om.deregister_frame(int(frame_id))
        n_dereg += len(bad)
        if rec.num_reg_images() < 2:
            break
        bundle_adjust(rec)
        om = pycolmap.ObservationManager(rec)
        om.filter_all_points3D(float(max_reproj_error_px), float(min_tri_angle_deg))
        if not om.filter_frames(float(min_focal_ratio), float(max_focal_ratio), float(max_extra_param), 0):
            break
    rec.update_point_3d_errors()
    return n_dereg


def drop_shared_images(models: list[pycolmap.Reconstruction]) -> None:
    """Keep each photo in the first model that registered it (in place; pass largest first).

    COLMAP lets a later model of the same database register photos an earlier one holds
    (up to ``max_model_overlap`` of them): a photo would then have two poses and belong to
    two places. It stays in the earlier (larger) model; in the later one it is
    de-registered with its observations (points left with fewer than two go with them).
    """
    seen: set[int] = set()
    for rec in models:
        om = None
        for image_id in sorted(rec.reg_image_ids()):
            if int(image_id) in seen:
                om = om or pycolmap.ObservationManager(rec)
                om.deregister_frame(int(rec.images[image_id].frame_id))
        seen.update(int(i) for i in rec.reg_image_ids())
        if om is not None:
            rec.update_point_3d_errors()


def finish_models(recs: list[pycolmap.Reconstruction], opts=None) -> list[pycolmap.Reconstruction]:
    """The mapper's models after the final bundle adjustment and filters, each photo in one.

    Parameters
    ----------
    recs : list of pycolmap.Reconstruction
        What the mapper returned.
    opts : pycolmap pipeline options, optional
        Where ``min_model_size`` and the filter thresholds come from (COLMAP's defaults
        otherwise).

    Returns
    -------
    list of pycolmap.Reconstruction
        Models of at least ``min_model_size`` photos and at least one 3D point, largest
        first, no photo in two.

    Notes
    -----
    A model whose points all went in the filters is no model: photos from one fixed spot (a
    webcam: no parallax) register by rotation alone, and every point triangulated between
    them is seen under less than ``filter_min_tri_angle``. Stored, it counted its photos as
    registered with poses nothing constrains ("1 models of 3 places, 6 photos registered, 0
    3D points" from the three webcam sets); dropped here, its photos stay unregistered and
    their place is summarized from its tracks.
    """
    min_size = max(1, int(getattr(opts, "min_model_size", 1)))
    fs = _filter_settings(opts)

    def accepted(rec: pycolmap.Reconstruction) -> bool:
        return rec.num_reg_images() >= min_size and rec.num_points3D() > 0

    models = [r for r in recs if accepted(r)]
    for rec in models:
        filter_model(rec, **fs)
    models = [r for r in models if accepted(r)]
    models.sort(key=lambda r: -r.num_reg_images())
    drop_shared_images(models)
    models = [r for r in models if accepted(r)]
    models.sort(key=lambda r: -r.num_reg_images())
    return models


def bundle_adjust(rec: pycolmap.Reconstruction, refine_focal: bool = True) -> None:
    """Global bundle adjustment of every camera, pose and point (in place)."""
    quiet()
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length = bool(refine_focal)
    opts.refine_extra_params = True
    opts.print_summary = False
    # The adjuster itself, not pycolmap.bundle_adjustment: that controller logs a heading and
    # its time through glog whatever the log level (two lines per model on the CLI's stderr).
    config = pycolmap.BundleAdjustmentConfig()
    for image_id in rec.reg_image_ids():
        config.add_image(image_id)
    config.fix_gauge(pycolmap.BundleAdjustmentGauge.THREE_POINTS)
    pycolmap.create_default_bundle_adjuster(opts, config, rec).solve()
    rec.update_point_3d_errors()


def reconstruction_arrays(rec: pycolmap.Reconstruction, colmap_to_pos: dict[int, int]) -> dict:
    """Flatten a pycolmap model into arrays (positions are those of :func:`write_database`).

    Returns
    -------
    dict
        ``image_pos`` (R,) int64; ``cam_from_world`` (R, 7) float64 qw..qz, tx..tz;
        ``centres`` (R, 3); ``n_points3d`` (R,) int64; ``camera_model`` list[str];
        ``camera_params`` list of (P,) float64; ``focal_px``, ``cx_px``, ``cy_px`` (R,);
        ``width``, ``height`` (R,) int64; ``has_prior_focal`` (R,) bool;
        ``point3d_id`` (P,) int64, ``xyz`` (P, 3) float64, ``error_px`` (P,);
        ``obs_point3d_id``, ``obs_image_pos``, ``obs_feature_idx`` (O,) int64;
        ``mean_reproj_error_px``, ``mean_track_length`` floats.
    """
    ids = sorted(rec.reg_image_ids())
    pos, poses, centres, npts = [], [], [], []
    models, params, f, cx, cy, w, h, prior = [], [], [], [], [], [], [], []
    for iid in ids:
        im = rec.images[iid]
        cam = rec.cameras[im.camera_id]
        pos.append(colmap_to_pos[iid])
        poses.append(rigid_to_array(im.cam_from_world()))
        centres.append(np.asarray(im.projection_center(), np.float64))
        npts.append(im.num_points3D)
        models.append(cam.model.name)
        params.append(np.asarray(cam.params, np.float64))
        f.append(cam.mean_focal_length())
        cx.append(cam.principal_point_x)
        cy.append(cam.principal_point_y)
        w.append(cam.width)
        h.append(cam.height)
        prior.append(bool(cam.has_prior_focal_length))
    p_ids, xyz, err, o_pid, o_img, o_feat = [], [], [], [], [], []
    for pid, pt in rec.points3D.items():
        p_ids.append(pid)
        xyz.append(np.asarray(pt.xyz, np.float64))
        err.append(pt.error)
        for el in pt.track.elements:
            o_pid.append(pid)
            o_img.append(colmap_to_pos[el.image_id])
            o_feat.append(el.point2D_idx)
    i64 = np.int64
    return {
        "image_pos": np.asarray(pos, i64), "cam_from_world": np.asarray(poses, np.float64).reshape(-1, 7),
        "centres": np.asarray(centres, np.float64).reshape(-1, 3), "n_points3d": np.asarray(npts, i64),
        "camera_model": models, "camera_params": params, "focal_px": np.asarray(f, np.float64),
        "cx_px": np.asarray(cx, np.float64), "cy_px": np.asarray(cy, np.float64),
        "width": np.asarray(w, i64), "height": np.asarray(h, i64),
        "has_prior_focal": np.asarray(prior, bool),
        "point3d_id": np.asarray(p_ids, i64), "xyz": np.asarray(xyz, np.float64).reshape(-1, 3),
        "error_px": np.asarray(err, np.float64),
        "obs_point3d_id": np.asarray(o_pid, i64), "obs_image_pos": np.asarray(o_img, i64),
        "obs_feature_idx": np.asarray(o_feat, i64),
        "mean_reproj_error_px": float(rec.compute_mean_reprojection_error()),
        "mean_track_length": float(rec.compute_mean_track_length()),
    }


def build_reconstruction(names: list[str], camera_models: list[str], camera_params: list[np.ndarray],  # noqa: PLR0913 - a pycolmap Reconstruction's parts, aligned per photo and per point
                         widths: np.ndarray, heights: np.ndarray, cam_from_world: np.ndarray,
                         keypoints: list[np.ndarray], point_xyz: np.ndarray, point_rgb: np.ndarray,
                         point_obs: list[tuple[np.ndarray, np.ndarray]],
                         camera_of_image: np.ndarray | None = None,
                         image_ids: np.ndarray | None = None) -> pycolmap.Reconstruction:
    """Assemble a pycolmap model from stored arrays (for export).

    Parameters
    ----------
    names : list of str, one per image.
    camera_models, camera_params : COLMAP model names and (P,) float64 parameters.
    widths, heights : (R,) int
    cam_from_world : (R, 7) float64 qw, qx, qy, qz, tx, ty, tz
    keypoints : list of (N_i, 2) float, placemine pixel convention (all features of each image)
    point_xyz : (P, 3) float64 ; point_rgb : (P, 3) uint8
    point_obs : list of (image_pos (k,), feature_idx (k,)) per point
    camera_of_image : (R,) int, optional
        Index of each image's camera (images with the same index share one COLMAP camera, whose
        model and parameters come from the first of them; its COLMAP camera id is the index
        + 1); default: one camera per image.
    image_ids : (R,) int, optional
        COLMAP image ids (default ``1..R``), e.g. those of a database to continue mapping in.
    """
    rec = pycolmap.Reconstruction()
    cam_idx = np.arange(len(names)) if camera_of_image is None else np.asarray(camera_of_image, np.int64)
    iids = np.arange(1, len(names) + 1) if image_ids is None else np.asarray(image_ids, np.int64)
    made: set[int] = set()
    for k in range(len(names)):
        cid = int(cam_idx[k]) + 1
        if cid not in made:
            cam = pycolmap.Camera.create_from_model_name(
                cid, camera_models[k], 1.0, int(widths[k]), int(heights[k]))
            cam.params = np.asarray(camera_params[k], np.float64)
            rec.add_camera_with_trivial_rig(cam)
            made.add(cid)
        xy = np.asarray(keypoints[k], np.float64)[:, :2] + COLMAP_PX_OFFSET
        im = pycolmap.Image(name=names[k], keypoints=xy, camera_id=cid, image_id=int(iids[k]))
        rec.add_image_with_trivial_frame(im, _array_to_rigid(cam_from_world[k]))
    for p in range(len(point_xyz)):
        img_pos, feat = point_obs[p]
        track = pycolmap.Track([pycolmap.TrackElement(int(iids[i]), int(f)) for i, f in zip(img_pos, feat, strict=True)])
        rec.add_point3D(np.asarray(point_xyz[p], np.float64), track, np.asarray(point_rgb[p], np.uint8))
    rec.update_point_3d_errors()
    return rec


def _camera(model: str, params: np.ndarray) -> pycolmap.Camera:
    cam = pycolmap.Camera.create_from_model_name(1, model, 1.0, 1, 1)
    cam.params = np.asarray(params, np.float64)
    return cam


def camera_focal_lengths(model: str, params: np.ndarray) -> tuple[float, float]:
    """(fx, fy) of a COLMAP camera model's parameter vector."""
    cam = _camera(model, params)
    return float(cam.focal_length_x), float(cam.focal_length_y)


def camera_principal_point(model: str, params: np.ndarray) -> tuple[float, float]:
    """(cx, cy) in COLMAP pixels (centres at +0.5) of a COLMAP camera's parameter vector."""
    cam = _camera(model, params)
    return float(cam.principal_point_x), float(cam.principal_point_y)


def camera_rays(model: str, params: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """(N, 3) float64 ``[x, y, 1]`` camera-frame rays of pixels (N, 2) (placemine convention),
    the camera's distortion undone."""
    px = np.asarray(pixels, np.float64).reshape(-1, 2) + COLMAP_PX_OFFSET
    xy = np.asarray(_camera(model, params).cam_from_img(px), np.float64).reshape(-1, 2)
    return np.column_stack([xy, np.ones(len(xy))])


def write_model(rec: pycolmap.Reconstruction, out_dir: str | os.PathLike) -> None:
    """Write a model in COLMAP's binary format (cameras.bin, images.bin, points3D.bin, ...)."""
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    rec.write(str(out_dir))


def read_model(path: str | os.PathLike) -> pycolmap.Reconstruction:
    """Read a COLMAP model folder."""
    return pycolmap.Reconstruction(str(path))


def registered_image_ids(rec: pycolmap.Reconstruction) -> np.ndarray:
    """(R,) int64 sorted COLMAP image ids registered in a model (see :func:`write_database`)."""
    return np.array(sorted(rec.reg_image_ids()), np.int64)


# --- similarity, geodesy, absolute pose --------------------------------------------------------


def sim3_from_points(src: np.ndarray, tgt: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity (Umeyama) ``tgt ~ scale * R @ src + t``; returns (scale, R, t)."""
    sim = pycolmap.estimate_sim3d(np.asarray(src, np.float64), np.asarray(tgt, np.float64))
    if sim is None:
        raise ValueError("degenerate point sets: no similarity")
    return float(sim.scale), np.asarray(sim.rotation.matrix(), np.float64), np.asarray(sim.translation, np.float64)


_GPS = None


def _gps():
    global _GPS
    if _GPS is None:
        _GPS = pycolmap.GPSTransform()  # WGS84 (GRS80 differs by < 0.1 mm)
    return _GPS


def geodetic_to_enu(lat_deg: np.ndarray, lon_deg: np.ndarray, alt_m: np.ndarray,
                    ref: tuple[float, float, float]) -> np.ndarray:
    """(M, 3) float64 east, north, up metres of WGS84 points around ``ref`` (lat, lon, alt)."""
    lla = np.stack([lat_deg, lon_deg, alt_m], axis=1).astype(np.float64)
    return np.asarray(_gps().ellipsoid_to_enu(lla, *map(float, ref)), np.float64)


def enu_to_geodetic(enu: np.ndarray, ref: tuple[float, float, float]) -> np.ndarray:
    """(M, 3) float64 lat_deg, lon_deg, alt_m of ENU points around ``ref``."""
    return np.asarray(_gps().enu_to_ellipsoid(np.asarray(enu, np.float64).reshape(-1, 3),
                                               *map(float, ref)), np.float64)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of a qw, qx, qy, qz quaternion."""
    w, x, y, z = np.asarray(q, np.float64)
    return np.asarray(pycolmap.Rotation3d(np.array([x, y, z, w])).matrix(), np.float64)
