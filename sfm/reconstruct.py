"""One bundle-adjusted reconstruction per place (`placemine reconstruct`).

The image graph of the verified, track-consistent matches is split into connected
components; each component of at least ``min_component_images`` photos is written to its
own COLMAP database (one camera per photo with its EXIF focal prior, all keypoints, the
two-view geometries restricted to inliers inside consistent tracks), mapped by pycolmap
(incremental by default, global as an option), bundle-adjusted, coloured from the photos and
read back into DuckDB; then geo-registered where its photos carry GPS.

Each component commits on its own, so an interrupted run resumes with the next component.
"""

from __future__ import annotations

import os
import tempfile
import time
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from index.config import setting
from index.executor import default_workers
from index.stage import Chunks, Execution, Progress, run_chunked
from index.store import Store, encode_array
from sfm import colmap, schema
from sfm.camera_priors import camera_groups, focal_priors, photo_folders
from sfm.colmap import CameraSpec
from sfm.components import find_components, image_graph, stable_component_ids
from sfm.georegister import GeoConfig, georegister
from sfm.inputs import read_image_table, read_keypoints
from sfm.match import camera_specs, iter_matches
from sfm.recon_store import delete_models, stored_model, write_components
from sfm.tracks import _SHIFT, flatten_matches

FOCAL_PRIORS = ("auto", "exif", "none")


@dataclass(frozen=True)
class ReconstructConfig:
    """Settings of components and reconstruction.

    Parameters
    ----------
    min_component_images : int
        Components with at least this many photos are places (3: the smallest set a model
        with a unique scale-free structure can come from).
    min_edge_inliers : int
        An image pair is an edge when this many of its inliers survive the track check.
    mapper : {'incremental', 'global'}
        pycolmap's incremental mapper (COLMAP) or global mapper (GLOMAP).
    init_min_num_inliers : int
        Inliers the initial pair needs (COLMAP: 100; lowered so small places start).
    abs_pose_min_num_inliers : int
        2D-3D inliers to register a further photo (COLMAP: 30).
    relax_init : bool
        When the incremental mapper leaves photos of a component unregistered or spreads
        them over several models, map it again with relaxed checks for walks and forward
        motion -- any forward motion and 8 instead of 16 degrees of triangulation angle for
        the initial pair, 0.75 instead of 1.5 degrees for every point -- and keep the run
        whose largest model (then whose registered photos) is larger. COLMAP's own
        relaxation only starts when no model at all came out; its forward-motion check
        (``init_max_forward_motion`` 0.95) rejects every initial pair of a walk along a
        street: Lund (29 photos, exhaustive pairs) registered 2 photos at COLMAP's checks and
        all 29 relaxed, piazza_san_marco (5 Internet photos) 3 and 5. With the retrieved pairs
        of the mixed collection Lund came out as two overlapping models (17 + 15 photos) at
        1.5 degrees and as one of all 29 at 0.75: points ahead of a camera moving forward are
        seen under small angles.
    split_components : bool
        Map each connected component as the parts that no photo can be registered across
        (fewer than ``abs_pose_min_num_inliers`` inliers into the other part, see
        :func:`sfm.components.split_unbridgeable`): places joined by a few weak matches get
        their own initial pair and relaxed retry. No model is lost by it: the mapper could
        never have crossed.
    extend : bool
        A place that gained photos since it was mapped is mapped by COLMAP's incremental
        mapper continuing from its stored (largest) model: the new photos are registered into
        it and the model bundle-adjusted, instead of mapping every photo again. When that
        leaves photos out, the relaxed retry maps the place from scratch and the run that
        covers more is kept.
    color_max_size : int
        Photos are decoded at this longer side to sample point colours.
    camera_sharing : {'auto', 'per-image', 'single'}
        'auto' shares one camera (intrinsics) between photos whose EXIF make, model, size and
        focal length agree (COLMAP's AUTO camera mode), and between photos of one folder with
        the same size and focal length whose EXIF names no make or model (Lund's street
        sequence: 18 of 29 photos registered in 2 models with a camera per photo, all 29 in
        one with one camera; see :func:`camera_groups`); 'per-image' gives every photo its own
        (Internet collections where EXIF is unreliable); 'single' one camera per image size
        in a component (one camera took every photo, as in the Strecha sets).
    seed : int
        Mapper seed.
    chunk_pairs : int
        Verified pairs read at a time to build the image graph and each component's inputs
        (memory follows the chunk, not every match).
    focal_prior : {'auto', 'exif', 'none'}
        Where each camera's focal length prior comes from. 'auto': the EXIF focal length,
        else the one the photo's vanishing points give (``vanishing_points.focal_px``, where
        the vanishing point stage found three or two orthogonal directions that fix it);
        'exif': EXIF only (a photo without it starts from COLMAP's guess, 1.2 x its longer
        side, unconstrained); 'none': no prior for any photo. The choice per photo is
        ``cameras.focal_prior``.
    gravity_prior : bool
        With the global mapper, each photo whose vanishing points give its vertical
        (``vanishing_points.up_*``) gets gravity (down) in its camera frame as a COLMAP pose
        prior, and rotation averaging uses it (``use_gravity``): the model comes out with
        gravity along its +y axis. pycolmap 4.2's incremental mapper has no gravity option.
    geo : GeoConfig
        Geo-registration settings.
    """

    min_component_images: int = setting(3, "Smallest component reconstructed as a place.",
                                        flags=("--min-images", "--min-component-images"), min=2)
    min_edge_inliers: int = setting(15, "Track-consistent inliers an image-graph edge needs.",
                                    flags=("--min-edge-inliers", "--min-inliers"), min=5)
    mapper: str = setting("incremental", "pycolmap incremental (COLMAP) or global (GLOMAP) mapping.",
                          choices=("incremental", "global"))
    init_min_num_inliers: int = setting(50, "Inliers the mapper's initial pair needs (COLMAP: 100).", min=5)
    abs_pose_min_num_inliers: int = setting(20, "2D-3D inliers to register a further photo (COLMAP: 30).",
                                            min=4)
    relax_init: bool = setting(True, "Map a component again with relaxed checks (forward motion allowed; "
                                     "8 degree initial and 0.75 degree point triangulation angles) when "
                                     "photos are left out or split over several models.")
    split_components: bool = setting(True, "Map each connected component as the parts that no photo can "
                                           "be registered across, instead of whole.",
                                     flags=("--split/--no-split",))
    extend: bool = setting(True, "Map a place that gained photos by registering them into its stored model "
                                 "(the mapper continues from it) instead of from scratch.")
    color_max_size: int = setting(1024, "Longer side photos are decoded at to colour the points.", min=16)
    camera_sharing: str = setting("auto", "Share intrinsics between photos with identical EXIF camera and "
                                          "focal, or one folder's photos of one focal that name no camera "
                                          "(auto), never (per-image), or between all photos of one size "
                                          "(single).", choices=("auto", "per-image", "single"))
    seed: int = setting(0, "Mapper seed.")
    chunk_pairs: int = setting(4096, "Verified pairs read per chunk for the image graph.", flags=("--chunk",),
                               min=1)
    gravity_prior: bool = setting(True, "Give the global mapper each photo's vertical from its vanishing points "
                                        "as a gravity prior (the incremental mapper has no such option).")
    focal_prior: str = setting("auto", "Focal length prior per photo: EXIF, else the vanishing points' (auto), "
                                       "EXIF only (exif), or none.", choices=FOCAL_PRIORS)
    geo: GeoConfig = setting(cli=False, default_factory=GeoConfig)

    def __post_init__(self):
        if self.focal_prior not in FOCAL_PRIORS:
            raise ValueError(f"unknown focal_prior {self.focal_prior!r} (auto, exif or none)")
        if self.mapper not in ("incremental", "global"):
            raise ValueError(f"unknown mapper {self.mapper!r} (incremental or global)")
        if self.camera_sharing not in ("auto", "per-image", "single"):
            raise ValueError(f"unknown camera_sharing {self.camera_sharing!r} (auto, per-image or single)")
        if self.min_component_images < 2:
            raise ValueError("min_component_images must be at least 2")


# --- the pure core -----------------------------------------------------------------------------


def consistent_edges(image_id_a: np.ndarray, image_id_b: np.ndarray, inliers: list[np.ndarray],
                     track_image: np.ndarray, track_feat: np.ndarray) -> list[np.ndarray]:
    """Each pair's inliers restricted to matches inside consistent tracks.

    Both features of an inlier lie in one track component, so checking the first feature is
    enough: it is in ``tracks`` exactly when its track was kept.

    Returns
    -------
    list of (K_i, 2) uint32
    """
    a, fa, _, _ = flatten_matches(image_id_a, image_id_b, inliers)
    keys = np.sort(np.asarray(track_image, np.int64) * _SHIFT + np.asarray(track_feat, np.int64))
    q = a * _SHIFT + fa
    pos = np.searchsorted(keys, q)
    ok = (pos < len(keys)) & (keys[np.minimum(pos, len(keys) - 1)] == q) if len(keys) else np.zeros(len(q), bool)
    out, s = [], 0
    for x in inliers:
        n = len(x)
        out.append(np.asarray(x, np.uint32).reshape(-1, 2)[ok[s:s + n]])
        s += n
    return out


def sample_colours(files: list[str], keypoints: list[np.ndarray],
                   obs: tuple[np.ndarray, np.ndarray, np.ndarray], n_points: int,
                   max_size: int = 1024) -> np.ndarray:
    """Mean RGB of each point over its observations, read through placemine's decoder.

    Parameters
    ----------
    files : list of str, one per image position
    keypoints : list of (N_i, 4) float32
    obs : (obs_pos, obs_feat, obs_point), each (O,) int64
        Image position, feature index and point row of every observation.
    n_points : int

    Returns
    -------
    (n_points, 3) uint8 (128 grey where no photo could be read)
    """
    from index.imageio import ImageDecodeError, load_image

    obs_pos, obs_feat, obs_point = obs
    acc = np.zeros((n_points, 3), np.float64)
    cnt = np.zeros(n_points, np.float64)
    for p in np.unique(obs_pos):
        sel = obs_pos == p
        try:
            im, scale = load_image(files[p], max_size=max_size)
        except (ImageDecodeError, OSError):
            continue
        xy = keypoints[p][obs_feat[sel], :2].astype(np.float64)
        px = np.rint((xy + 0.5) * scale - 0.5).astype(np.int64)
        px[:, 0] = np.clip(px[:, 0], 0, im.shape[1] - 1)
        px[:, 1] = np.clip(px[:, 1], 0, im.shape[0] - 1)
        np.add.at(acc, obs_point[sel], im[px[:, 1], px[:, 0]].astype(np.float64))
        np.add.at(cnt, obs_point[sel], 1.0)
    rgb = np.full((n_points, 3), 128.0)
    has = cnt > 0
    rgb[has] = acc[has] / cnt[has, None]
    return np.clip(np.rint(rgb), 0, 255).astype(np.uint8)


def _coverage(models: list) -> tuple[int, int]:
    """(photos in the largest model, photos registered in any) of a mapper's models."""
    ids = [colmap.registered_image_ids(rec) for rec in models]
    if not ids:
        return (0, 0)
    return (max(len(i) for i in ids), len(np.unique(np.concatenate(ids))))


# The relaxed retry of ReconstructConfig.relax_init (pycolmap's IncrementalPipelineOptions names):
# any forward motion and 8 instead of 16 degrees for the initial pair, 0.75 instead of 1.5
# degrees of triangulation angle for creating and for keeping every point.
RELAXED_INIT = {"mapper": {"init_max_forward_motion": 1.0, "init_min_tri_angle": 8.0,
                           "filter_min_tri_angle": 0.75},
                "triangulation": {"min_angle": 0.75}}


def mapper_options(cfg: ReconstructConfig, num_threads: int = -1) -> colmap.MapperOptions:
    """The pycolmap mapper options of ``cfg`` (checked against pycolmap's option classes)."""
    opts: dict = {"min_model_size": cfg.min_component_images, "min_num_matches": cfg.min_edge_inliers,
                  "random_seed": cfg.seed, "num_threads": num_threads}
    if cfg.mapper == "incremental":
        opts["mapper"] = {"init_min_num_inliers": cfg.init_min_num_inliers,
                          "abs_pose_min_num_inliers": cfg.abs_pose_min_num_inliers}
    return colmap.MapperOptions(cfg.mapper, opts)


@dataclass(frozen=True)
class Component:
    """What the mapper needs of one component (picklable: it travels to a worker). The
    per-photo lists are aligned: position ``k`` of each is one photo.

    Parameters
    ----------
    names : list of str
        Image names (``images.path``).
    cameras : list of CameraSpec
    keypoints : list of (N_i, 4) float32
    pairs : list of (i, j, inliers (K, 2) uint32, config str, model str, geometry (3, 3) or None)
        Verified edges as positions into ``names``.
    files : list of str, optional
        Photo files to sample point colours from (grey without).
    groups : list of int, optional
        Camera group per photo (:func:`camera_groups`); default one camera each.
    init : sfm.export.ModelArrays, optional
        A stored model of some of these photos to continue from (``cfg.extend``): its photos
        keep their poses as a start, the others are registered into it.
    gravity : list of (3,) float or None, optional
        Per photo, gravity (down) in its camera frame (the vanishing points' vertical): a
        pose prior for the mappers that can use one (:func:`sfm.colmap.gravity_options`).
    """

    names: list[str]
    cameras: list[CameraSpec]
    keypoints: list[np.ndarray]
    pairs: list[tuple]
    files: list[str] | None = None
    groups: list[int] | None = None
    init: object = None
    gravity: list[np.ndarray | None] | None = None


def reconstruct_component(c: Component, cfg: ReconstructConfig = ReconstructConfig(),
                          num_threads: int = -1) -> list[dict]:
    """Map one component with pycolmap.

    Parameters
    ----------
    c : Component
    cfg : ReconstructConfig
    num_threads : int
        The mapper's threads (-1: every core).

    Returns
    -------
    list of dict
        One per model, largest first: :func:`sfm.colmap.reconstruction_arrays` plus ``rgb``
        (P, 3) uint8 and ``obs_point_row`` (O,) int64 (row of ``point3d_id`` per observation).
    """
    names, keypoints, gravity, init = c.names, c.keypoints, c.gravity, c.init
    with tempfile.TemporaryDirectory(prefix="placemine-sfm-") as tmp:
        db_path = os.path.join(tmp, "database.db")
        c2p = colmap.write_database(db_path, names, c.cameras, keypoints, c.pairs, c.groups, gravity)
        opts = mapper_options(cfg, num_threads)
        if gravity is not None and any(g is not None for g in gravity):
            opts = opts.merged(colmap.gravity_options(cfg.mapper))
        models = None
        if init is not None and cfg.mapper == "incremental":
            try:
                models = colmap.run_mapper(db_path, tmp, opts, out_name="extended",
                                           input_model=_input_model(init, colmap.database_ids(db_path)))
            except Exception:  # noqa: BLE001 - COLMAP refused the stored model: map from scratch
                models = None
        extended = models is not None
        if models is None:
            models = colmap.run_mapper(db_path, tmp, opts)
        if cfg.relax_init and cfg.mapper == "incremental" and _coverage(models)[0] < len(names):
            # photos left out or split over several models (COLMAP's models may overlap)
            relaxed = colmap.run_mapper(db_path, tmp, opts.merged(RELAXED_INIT), out_name="relaxed")
            if _coverage(relaxed) > _coverage(models):
                models, extended = relaxed, False
        out = []
        for rec in models:
            arr = colmap.reconstruction_arrays(rec, c2p)
            order = np.argsort(arr["point3d_id"], kind="stable")
            # point3d_id from a dict is not necessarily sorted: sort the point columns.
            for k in ("point3d_id", "xyz", "error_px"):
                arr[k] = arr[k][order]
            row = np.searchsorted(arr["point3d_id"], arr["obs_point3d_id"])
            arr["obs_point_row"] = row
            arr["extended"] = extended  # continued from the stored model
            if c.files is not None:
                arr["rgb"] = sample_colours(c.files, keypoints, (arr["obs_image_pos"], arr["obs_feature_idx"], row),
                                            len(arr["point3d_id"]), cfg.color_max_size)
            else:
                arr["rgb"] = np.full((len(arr["point3d_id"]), 3), 128, np.uint8)
            out.append(arr)
        return out


def _input_model(m, ids: dict[str, tuple[int, int]]):
    """A stored model (:class:`sfm.export.ModelArrays`) as a pycolmap model with the image and
    camera ids of the component's COLMAP database (photos it does not hold are left out)."""
    keep = [k for k, n in enumerate(m.names) if n in ids]
    if len(keep) < 2:
        raise ValueError("the stored model shares fewer than two photos with the component")
    pos = np.full(len(m.names), -1, np.int64)
    pos[keep] = np.arange(len(keep))
    obs = []
    for img_pos, feat in m.point_obs:
        ok = pos[img_pos] >= 0
        obs.append((pos[img_pos[ok]], feat[ok]))
    has = np.array([len(o[0]) >= 2 for o in obs], bool)
    return colmap.build_reconstruction(
        names=[m.names[k] for k in keep], camera_models=[m.camera_models[k] for k in keep],
        camera_params=[m.camera_params[k] for k in keep], widths=m.widths[keep], heights=m.heights[keep],
        cam_from_world=m.cam_from_world[keep], keypoints=[m.keypoints[k] for k in keep],
        point_xyz=m.xyz[has], point_rgb=m.rgb[has], point_obs=[o for o, h in zip(obs, has, strict=True) if h],
        camera_of_image=np.array([ids[m.names[k]][1] - 1 for k in keep], np.int64),
        image_ids=np.array([ids[m.names[k]][0] for k in keep], np.int64))


def _reconstruct_task(item: dict) -> dict:
    t0 = time.perf_counter()
    models = reconstruct_component(item["component"], item["cfg"], item["num_threads"])
    return {"models": models, "seconds": time.perf_counter() - t0, "extended": any(m["extended"] for m in models)}


# --- the adapter -------------------------------------------------------------------------------


def _consistent(store: Store, m: dict, cfg: ReconstructConfig) -> tuple[list[np.ndarray], np.ndarray]:
    """Track-consistent inliers of a chunk of verified pairs, and which pairs are edges."""
    from sfm.tracks import read_tracks

    tr = read_tracks(store, np.unique(m["image_id_a"]).tolist())  # the first feature decides
    inl = consistent_edges(m["image_id_a"], m["image_id_b"], m["inliers"], tr["image_id"], tr["feature_idx"])
    n = np.array([len(x) for x in inl], np.int64)
    return inl, n >= cfg.min_edge_inliers


def _edges(store: Store, cfg: ReconstructConfig) -> dict:
    """Edges of the image graph: verified pairs with enough track-consistent inliers.

    Read in chunks of pairs; only ``(image_id_a, image_id_b, n_inliers)`` of each edge is kept
    (the inliers a component's mapping needs are read again per component,
    :func:`_component_pairs`), so memory follows the chunk, not every match.
    """
    a, b, n = [], [], []
    for m in iter_matches(store, verified_only=True, chunk_pairs=cfg.chunk_pairs):
        inl, keep = _consistent(store, m, cfg)
        a.append(m["image_id_a"][keep])
        b.append(m["image_id_b"][keep])
        n.append(np.array([len(x) for x in inl], np.int64)[keep])
    cat = [np.concatenate(x) if x else np.zeros(0, np.int64) for x in (a, b, n)]
    return {"image_id_a": cat[0], "image_id_b": cat[1], "n_inliers": cat[2]}


def _component_pairs(store: Store, ids: np.ndarray, cfg: ReconstructConfig) -> list[tuple]:
    """The edges inside one component as the mapper's two-view inputs.

    ``ids`` sorted; returns ``(pos_a, pos_b, inliers (K, 2) uint32, config, model, geometry)``
    with positions into ``ids``. An edge between two parts of a split connected component (a
    weak link the mapper could not cross) has an image outside ``ids`` and is left out.
    """
    pos = {int(i): k for k, i in enumerate(ids)}
    out = []
    for m in iter_matches(store, verified_only=True, chunk_pairs=cfg.chunk_pairs, image_ids=ids.tolist()):
        inl, keep = _consistent(store, m, cfg)
        for e in np.nonzero(keep)[0]:
            out.append((pos[int(m["image_id_a"][e])], pos[int(m["image_id_b"][e])], inl[e],
                        str(m["config"][e]), str(m["model"][e]), m["geometry"][e]))
    return out


def _camera_priors(store: Store, images: dict, cfg: ReconstructConfig
                   ) -> tuple[dict[int, CameraSpec], np.ndarray, dict[int, np.ndarray]]:
    """Each photo's :class:`CameraSpec` with its focal prior (``cfg.focal_prior``), the
    prior's source per row of ``images``, and ``{image_id: gravity in the camera frame}``
    where the global mapper gets a gravity prior (``cfg.gravity_prior``)."""
    from sfm.vanishing_stage import read_vanishing

    vp = np.full(len(images["image_id"]), np.nan)
    down: dict[int, np.ndarray] = {}
    want_gravity = cfg.gravity_prior and cfg.mapper == "global"
    if cfg.focal_prior == "auto" or want_gravity:
        got = read_vanishing(store)
        if len(got["image_id"]):
            pos = np.searchsorted(got["image_id"], images["image_id"])
            pos = np.minimum(pos, len(got["image_id"]) - 1)
            hit = got["image_id"][pos] == images["image_id"]
            if cfg.focal_prior == "auto":
                vp[hit] = got["focal_px"][pos[hit]]
            if want_gravity:
                for i, p in zip(images["image_id"][hit], pos[hit], strict=True):
                    up = got["up_camera"][p]
                    if np.all(np.isfinite(up)):
                        down[int(i)] = -up
    focal, source = focal_priors(cfg.focal_prior, images["focal_px"], vp)
    specs = camera_specs({**images, "focal_px": focal})
    return specs, source, down


class _ModelWriter:
    """Writes components' models (and their unregistered photos), in the runner's transaction:
    the run's context (store, image table, config, run, focal-prior sources) once, a
    component per call."""

    def __init__(self, store: Store, images: dict, cfg: ReconstructConfig, run_id: int,
                 prior_source: np.ndarray | None = None):
        self.store, self.images, self.cfg = store, images, cfg
        self.run_id, self.prior_source = run_id, prior_source

    def __call__(self, component_id: int, models: list[dict], image_ids: np.ndarray, seconds: float) -> dict:
        """Write one component's models; its counts."""
        store, images, cfg, run_id, prior_source = self.store, self.images, self.cfg, self.run_id, self.prior_source
        from sfm.tracks import read_tracks

        tr = read_tracks(store, image_ids.tolist())
        tkeys = tr["image_id"] * _SHIFT + tr["feature_idx"]
        torder = np.argsort(tkeys)
        tkeys, tids = tkeys[torder], tr["track_id"][torder]
        img_row = {int(i): k for k, i in enumerate(images["image_id"])}
        counts = {"models": 0, "registered": 0, "points3d": 0, "geo_registered": 0}
        registered = set()
        base = int(store.con.execute("SELECT coalesce(max(reconstruction_id), 0) FROM reconstructions"
                                     ).fetchall()[0][0])
        # the models this component replaces (itself before it changed, places merged into it):
        # deleted now, their ids given to the new models largest first, so `export` folder names
        # of a place that grew stay
        rep = store.con.execute("SELECT replaces FROM components WHERE component_id = ?", [component_id]).fetchall()
        reuse = [r for r, _ in delete_models(store, sorted({*(rep[0][0] or []), component_id}) if rep else
                                              [component_id])]
        for k, arr in enumerate(models):
            rid = reuse[k] if k < len(reuse) else base + 1 + k - len(reuse)
            iids = image_ids[arr["image_pos"]]
            registered.update(iids.tolist())
            rows = np.array([img_row[int(i)] for i in iids], np.int64)
            geo = georegister(arr["centres"], images["lat_deg"][rows], images["lon_deg"][rows],
                              images["alt_m"][rows], cfg.geo, seed=cfg.seed)
            n_gps = int((np.isfinite(images["lat_deg"][rows]) & np.isfinite(images["lon_deg"][rows])).sum())
            store.insert_arrow("reconstructions", {
                "reconstruction_id": pa.array([rid], pa.int32()),
                "component_id": pa.array([component_id], pa.int32()),
                "mapper": [cfg.mapper], "n_images": pa.array([len(iids)], pa.int32()),
                "n_points3d": pa.array([len(arr["point3d_id"])], pa.int32()),
                "n_observations": pa.array([len(arr["obs_point3d_id"])], pa.int32()),
                "mean_reproj_error_px": [arr["mean_reproj_error_px"]],
                "mean_track_length": [arr["mean_track_length"]],
                "seconds": [seconds if k == 0 else 0.0],
                "geo_n_gps": pa.array([n_gps], pa.int32()),
                "geo_n_inliers": pa.array([geo["n_inliers"] if geo else None], pa.int32()),
                "geo_rmse_m": pa.array([geo["rmse_m"] if geo else None], pa.float64()),
                "geo_scale": pa.array([geo["scale"] if geo else None], pa.float64()),
                "geo_rotation": pa.array([encode_array(geo["quat"], np.float64) if geo else None], pa.binary()),
                "geo_translation": pa.array([encode_array(geo["translation"], np.float64) if geo else None],
                                            pa.binary()),
                "ref_lat_deg": pa.array([geo["ref"][0] if geo else None], pa.float64()),
                "ref_lon_deg": pa.array([geo["ref"][1] if geo else None], pa.float64()),
                "ref_alt_m": pa.array([geo["ref"][2] if geo else None], pa.float64()),
                "run_id": pa.array([run_id], pa.int32())})
            r = len(iids)
            store.insert_arrow("cameras", {
                "reconstruction_id": pa.array(np.full(r, rid, np.int32)),
                "image_id": pa.array(iids.astype(np.int32)), "model": arr["camera_model"],
                "width": pa.array(arr["width"].astype(np.int32)),
                "height": pa.array(arr["height"].astype(np.int32)),
                "focal_px": arr["focal_px"], "cx_px": arr["cx_px"], "cy_px": arr["cy_px"],
                "params": pa.array([encode_array(p, np.float64) for p in arr["camera_params"]], pa.binary()),
                "has_prior_focal": pa.array(arr["has_prior_focal"]),
                "focal_prior": pa.array([None if prior_source is None else str(prior_source[img_row[int(i)]])
                                         for i in iids], pa.string())})
            lla = geo["lla"] if geo else np.full((r, 3), np.nan)
            q = arr["cam_from_world"]
            store.insert_arrow("image_poses", {
                "reconstruction_id": pa.array(np.full(r, rid, np.int32)),
                "image_id": pa.array(iids.astype(np.int32)),
                "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3],
                "tx": q[:, 4], "ty": q[:, 5], "tz": q[:, 6],
                "cx": arr["centres"][:, 0], "cy": arr["centres"][:, 1], "cz": arr["centres"][:, 2],
                "n_points3d": pa.array(arr["n_points3d"].astype(np.int32)),
                "lat_deg": pa.array(lla[:, 0], from_pandas=True),
                "lon_deg": pa.array(lla[:, 1], from_pandas=True),
                "alt_m": pa.array(lla[:, 2], from_pandas=True)})
            # Track of each point: the track of its first observation (all its observations
            # lie in one track, since COLMAP only saw correspondences inside tracks).
            o_img = image_ids[arr["obs_image_pos"]]
            o_key = o_img * _SHIFT + arr["obs_feature_idx"]
            if len(tkeys):
                pos = np.minimum(np.searchsorted(tkeys, o_key), len(tkeys) - 1)
                o_track = np.where(tkeys[pos] == o_key, tids[pos], -1)
            else:
                o_track = np.full(len(o_key), -1, np.int64)
            n_pts = len(arr["point3d_id"])
            first = np.full(n_pts, -1, np.int64)
            first[arr["obs_point_row"][::-1]] = o_track[::-1]
            n_obs = np.bincount(arr["obs_point_row"], minlength=n_pts)
            store.insert_arrow("points3d", {
                "reconstruction_id": pa.array(np.full(n_pts, rid, np.int32)),
                "point3d_id": pa.array(arr["point3d_id"]),
                "x": arr["xyz"][:, 0], "y": arr["xyz"][:, 1], "z": arr["xyz"][:, 2],
                "r": pa.array(arr["rgb"][:, 0]), "g": pa.array(arr["rgb"][:, 1]), "b": pa.array(arr["rgb"][:, 2]),
                "error_px": arr["error_px"],
                "track_id": pa.array(np.where(first >= 0, first, 0).astype(np.int32), mask=first < 0),
                "n_obs": pa.array(n_obs.astype(np.int32))})
            store.insert_arrow("observations", {
                "reconstruction_id": pa.array(np.full(len(o_img), rid, np.int32)),
                "point3d_id": pa.array(arr["obs_point3d_id"]),
                "image_id": pa.array(o_img.astype(np.int32)),
                "feature_idx": pa.array(arr["obs_feature_idx"].astype(np.int32))})
            counts["models"] += 1
            counts["points3d"] += n_pts
            counts["geo_registered"] += int(geo is not None)
        missing = [int(i) for i in image_ids if int(i) not in registered]
        store.con.execute("DELETE FROM unregistered WHERE image_id IN (SELECT unnest(?::INTEGER[]))",
                          [sorted(registered)])
        store.insert_arrow("unregistered", {"image_id": pa.array(missing, pa.int32()),
                                            "reason": ["not registered"] * len(missing)},
                           on_conflict="replace")
        store.con.execute("UPDATE components SET status = 'done', n_models = ?, replaces = NULL WHERE component_id = ?",
                          [len(models), component_id])
        counts["registered"] = len(registered)
        return counts


def images_not_placed(store: Store, cfg: ReconstructConfig | None = None) -> np.ndarray:
    """Photos with features that the reconstruct stage has not accounted for, ascending
    ``(N,) int64``: none once it has run. Every such photo is in a component, and one of a
    component that is done is posed or listed in ``unregistered`` with its reason (a failed
    or skipped component records why in its status)."""
    if not store.has_table("image_components"):
        return np.zeros(0, np.int64)
    r = store.query_df("""
        SELECT f.image_id FROM features f
        LEFT JOIN image_components ic USING (image_id)
        LEFT JOIN components c USING (component_id)
        WHERE f.n_features > 0 AND (
            c.component_id IS NULL OR c.status = 'pending'
            OR (c.status = 'done' AND f.image_id NOT IN (SELECT image_id FROM image_poses)
                AND f.image_id NOT IN (SELECT image_id FROM unregistered)))
        ORDER BY f.image_id""")
    return np.asarray(r["image_id"], np.int64)


def run_reconstruct(store: Store, cfg: ReconstructConfig = ReconstructConfig(),
                    workers: int | None = None, dask_address: str | None = None,
                    progress: Progress = False, redo: bool = False) -> dict:
    """Components of the image graph, then one reconstruction per place.

    Components whose reconstruction is already stored are skipped. When the image graph has
    changed (photos added, new matches), the components are found again and matched to the
    stored ones (:func:`sfm.components.stable_component_ids`): a component with the same
    photos keeps its id, status and models (so its reconstruction ids, and `export` folder
    names, stay); a changed one keeps the id of the stored component it overlaps most and is
    mapped again, its new models replacing the old ones under their reconstruction ids
    (largest first); a new one gets a new id. With ``redo`` every sfm output from components
    on is rebuilt. A photo is in one model at most (:func:`sfm.colmap.finish_models`).

    Returns
    -------
    dict
        ``components``, ``places``, ``models``, ``registered``, ``points3d``,
        ``geo_registered``, ``failed``, ``seconds``.
    """
    from index.store import config_hash
    from sfm.tracks import last_run, matches_state

    schema.ensure(store)
    t0 = time.perf_counter()
    # Nothing to do when the graph's inputs (matches, photos) are those of the last run with
    # these settings and every place is mapped: the graph is not even read.
    state = config_hash({"matches": matches_state(store), "images": store.count("images"),
                         "tracks": store.count("tracks")})
    prev = last_run(store, "reconstruct", cfg)
    open_places = store.con.execute("SELECT count(*) FROM components WHERE is_place AND status <> 'done'"
                                    ).fetchall()[0][0]
    if not redo and prev is not None and prev.get("input_state") == state and not open_places \
            and store.count("components"):
        places = store.con.execute("SELECT count(*), count(*) FILTER (WHERE is_place) FROM components").fetchall()[0]
        return {"components": int(places[0]), "places": int(places[1]), "models": 0, "registered": 0,
                "points3d": 0, "geo_registered": 0, "failed": 0, "skipped_done": int(places[1]),
                "unchanged": True, "seconds": round(time.perf_counter() - t0, 3)}
    with store.run("reconstruct", cfg) as run:
        counts = run.counts
        counts["input_state"] = state
        counts.update({"components": 0, "places": 0, "models": 0, "registered": 0, "points3d": 0,
                       "geo_registered": 0, "failed": 0, "skipped_done": 0})
        images = read_image_table(store)
        edges = _edges(store, cfg)
        g = image_graph(images["image_id"], edges["image_id_a"], edges["image_id_b"], edges["n_inliers"])
        comp = find_components(g, cfg.min_component_images,
                               cfg.abs_pose_min_num_inliers if cfg.split_components else None)
        if redo or store.count("components") == 0:
            write_components(store, comp, edges, reset=True)
            new_id = np.arange(len(comp["n_images"]), dtype=np.int64)
        else:
            old = store.query_df("SELECT image_id, component_id FROM image_components")
            st = stable_component_ids(comp["image_id"], comp["component_id"], old["image_id"],
                                      old["component_id"])
            new_id = st["new_id"]
            if not st["unchanged"].all():
                w = write_components(store, comp, edges, reset=False, stable=st)
                counts["components_changed"] = len(w["changed"])
        counts["components"] = len(comp["n_images"])
        counts["places"] = int(comp["is_place"].sum())
        status = dict(store.con.execute("SELECT component_id, status FROM components").fetchall())
        # places in fresh order (largest first), by their stored ids
        todo = [(int(new_id[c]), c) for c in np.nonzero(comp["is_place"])[0].tolist()
                if status.get(int(new_id[c])) != "done"]
        counts["skipped_done"] = counts["places"] - len(todo)
        specs, prior_source, down = _camera_priors(store, images, cfg)
        counts["focal_priors"] = {k: int(np.sum(prior_source == k)) for k in ("exif", "vanishing", "none")}
        img_row = {int(i): k for k, i in enumerate(images["image_id"])}
        # Unset, all cores: one process per place up to the cores (a place's incremental mapping
        # is mostly serial, so places in parallel use the cores better than one mapper's
        # threads); one place gets one process with every thread.
        ex_workers = workers if workers is not None else max(1, min(default_workers(), len(todo)))
        threads = -1 if ex_workers <= 1 and not dask_address else 1

        def items():
            for stored_id, c in todo:
                ids = np.sort(comp["image_id"][comp["component_id"] == c])
                init = stored_model(store, stored_id, ids) if cfg.extend else None
                kps = read_keypoints(store, ids.tolist())
                pairs = _component_pairs(store, ids, cfg)
                rows = [img_row[int(i)] for i in ids]
                component = Component(
                    names=[str(images["path"][r]) for r in rows],
                    cameras=[specs[int(i)] for i in ids],
                    keypoints=[kps.get(int(i), np.zeros((0, 4), np.float32)) for i in ids],
                    pairs=pairs,
                    files=[os.path.join(str(images["root"][r]), str(images["path"][r])) for r in rows],
                    groups=camera_groups(cfg.camera_sharing,
                                         {k: images[k][rows] for k in ("width", "height", "focal_px", "make", "model")},
                                         photo_folders(images["root"][rows], images["path"][rows])),
                    init=init, gravity=[down.get(int(i)) for i in ids] if down else None)
                yield {"component_id": stored_id, "image_ids": ids, "component": component, "cfg": cfg,
                       "num_threads": threads}

        write_models = _ModelWriter(store, images, cfg, run.run_id, prior_source)

        def write(done: list, failed: list) -> dict:
            got = {"failed": len(failed)}
            for item, err in failed:
                store.con.execute("UPDATE components SET status = ? WHERE component_id = ?",
                                  [f"failed: {err.message}"[:500], item["component_id"]])
            for item, res in done:
                got["extended"] = got.get("extended", 0) + int(bool(res.get("extended")))
                for k, v in write_models(item["component_id"], res["models"], item["image_ids"],
                                         res["seconds"]).items():
                    got[k] = got.get(k, 0) + v
            return got

        # one component per chunk, committed in component order (reconstruction ids are given
        # as models are written: the same graph gives the same ids, locally or on Dask)
        work = Chunks(items(), _reconstruct_task, write, chunk=1, total=len(todo), unit="place", ordered=True)
        run_chunked(store, run, work, Execution(ex_workers, dask_address, progress, max_pending=max(1, ex_workers)))
        counts["seconds"] = round(time.perf_counter() - t0, 3)
    return dict(counts)
