"""Views of points: which registered photos see a set of 3D points, how large and how frontal
(Photo Tourism's object-based browsing), and each photo's related views (left, right, up,
down, closer, wider, similar; Snavely, Seitz & Szeliski, SIGGRAPH 2006, section 5).

Pure cores over arrays (:func:`quat_to_rotations`, :func:`project`, :func:`view_scores`,
:func:`related_views`) and thin store adapters (:func:`read_model_views`,
:func:`run_related`, :func:`photos_of`).

Pixels. Boxes in and out are in the photo file's pixels (origin the top-left corner of the
top-left pixel, x right, y down), the convention COLMAP's cameras use; a camera stored at
another size than the file (features extracted on a downscaled copy) is scaled by
``file width / camera width``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from index.config import setting
from index.store import Store, decode_array

RELATIONS = ("left", "right", "up", "down", "closer", "wider", "similar")
# A box of a photo is sampled on a grid of this many pixels per side (and its centre), each
# sample lifted at the depth of its nearest point; a photo sees a sample where one of its
# BOX_NEAREST_POINTS nearest points is observed (a photo observes only some of the points it sees).
# 20, chosen on bench/browse.py's tuning seeds 3 and 101 only: transfers with IoU >= 0.7
# 0.947 / 0.872 at 6, 0.951 / 0.888 at 12, 0.953 / 0.891 at 20 (no false transfer at any;
# photos-of precision 0.998 / 0.995 -> 0.982 / 0.977); the report seeds' are in bench/README.md.
BOX_SAMPLES_PER_SIDE = 15
BOX_NEAREST_POINTS = 20


# --- pure geometry --------------------------------------------------------------------------------


def quat_to_rotations(q: np.ndarray) -> np.ndarray:
    """(N, 3, 3) float64 rotations of (N, 4) qw, qx, qy, qz unit quaternions."""
    q = np.asarray(q, np.float64).reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], 1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], 1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], 1)], 1)


@dataclass(frozen=True)
class Cameras:
    """Registered photos of one model as arrays (file pixels).

    Attributes
    ----------
    image_id : (R,) int64
    R : (R, 3, 3) float64 cam_from_world rotations ; t : (R, 3) float64 ; centre : (R, 3) float64
    focal_px, cx_px, cy_px : (R,) float64 in the file's pixels (COLMAP's pixel convention)
    k1, k2 : (R,) float64 radial distortion (0 for pinhole models)
    width, height : (R,) float64 the file's size
    """

    image_id: np.ndarray
    R: np.ndarray
    t: np.ndarray
    centre: np.ndarray
    focal_px: np.ndarray
    cx_px: np.ndarray
    cy_px: np.ndarray
    k1: np.ndarray
    k2: np.ndarray
    width: np.ndarray
    height: np.ndarray

    def row(self, image_id: int) -> int:
        """The row of ``image_id`` (KeyError when it is not in the model)."""
        k = np.flatnonzero(self.image_id == int(image_id))
        if not len(k):
            raise KeyError(image_id)
        return int(k[0])


def project(cams: Cameras, row: int, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project world points with camera ``row``.

    Returns
    -------
    px : (N, 2) float64 file pixels ; depth : (N,) float64 (<= 0 behind the camera)
    """
    X = np.asarray(xyz, np.float64).reshape(-1, 3) @ cams.R[row].T + cams.t[row]
    z = X[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = X[:, 0] / z, X[:, 1] / z
    r2 = u * u + v * v
    d = 1 + cams.k1[row] * r2 + cams.k2[row] * r2 * r2
    px = np.column_stack([cams.focal_px[row] * u * d + cams.cx_px[row], cams.focal_px[row] * v * d + cams.cy_px[row]])
    return px, z


def points_in_box(px: np.ndarray, depth: np.ndarray, box) -> np.ndarray:
    """(N,) bool: projections inside ``box`` (x0, y0, x1, y1) and in front of the camera."""
    x0, y0, x1, y1 = box
    return (depth > 0) & (px[:, 0] >= x0) & (px[:, 0] <= x1) & (px[:, 1] >= y0) & (px[:, 1] <= y1)


def check_box(box, width: float, height: float) -> tuple[float, float, float, float]:
    """A box as four floats, ``x0 < x1``, ``y0 < y1``, overlapping the image (ValueError)."""
    if len(box) != 4:
        raise ValueError("a box is X0,Y0,X1,Y1")
    x0, y0, x1, y1 = (float(v) for v in box)
    if not (x0 < x1 and y0 < y1):
        raise ValueError(f"box {x0:g},{y0:g},{x1:g},{y1:g}: needs X0 < X1 and Y0 < Y1")
    if x1 <= 0 or y1 <= 0 or x0 >= width or y0 >= height:
        raise ValueError(f"box {x0:g},{y0:g},{x1:g},{y1:g} is outside the photo ({width:g}x{height:g} px)")
    return x0, y0, x1, y1


def surface_normal(xyz: np.ndarray, towards: np.ndarray) -> np.ndarray | None:
    """(3,) unit normal of a point set's best plane, pointing to ``towards``; None when the
    points do not span a plane (fewer than 3, or collinear)."""
    if len(xyz) < 3:
        return None
    c = xyz - xyz.mean(0)
    _, s, vt = np.linalg.svd(c, full_matrices=False)
    if s[1] <= 1e-9 * max(s[0], 1e-300):
        return None
    n = vt[-1]
    return n if n @ (towards - xyz.mean(0)) >= 0 else -n


def view_scores(cams: Cameras, xyz: np.ndarray, seen: np.ndarray, normal: np.ndarray | None) -> dict[str, np.ndarray]:
    """How well each camera shows a set of points (Photo Tourism's view score, section 5.1.2).

    The score multiplies the share of the points the photo observes (``visible``), the
    square root of the share of the image their projected box covers (``size``: a view in
    which the object is larger shows it at higher resolution) and the cosine between the
    object's surface normal and the direction to the camera (``frontal``: 1 when the surface
    is seen head-on; 1 when the points have no plane).

    Parameters
    ----------
    cams : Cameras (R photos)
    xyz : (N, 3) float64 the points
    seen : (R, N) bool which photo observes which point (occluded points are not observed)
    normal : (3,) float64 or None

    Returns
    -------
    dict
        ``n_points`` (R,) int64, ``box`` (R, 4) float64 the observed points' projection
        clipped to the image (NaN where none), ``score``, ``visible``, ``size``, ``frontal``
        (R,) float64.
    """
    R = len(cams.image_id)
    n_pts = max(len(xyz), 1)
    box = np.full((R, 4), np.nan)
    size = np.zeros(R)
    frontal = np.ones(R)
    n = seen.sum(1).astype(np.int64)
    centre = xyz.mean(0) if len(xyz) else np.zeros(3)
    for r in np.flatnonzero(n):
        px, z = project(cams, r, xyz[seen[r]])
        px = px[z > 0]
        if not len(px):
            n[r] = 0
            continue
        w, h = cams.width[r], cams.height[r]
        b = np.array([np.clip(px[:, 0].min(), 0, w), np.clip(px[:, 1].min(), 0, h),
                      np.clip(px[:, 0].max(), 0, w), np.clip(px[:, 1].max(), 0, h)])
        box[r] = b
        size[r] = min(1.0, np.sqrt(max(b[2] - b[0], 0) * max(b[3] - b[1], 0) / (w * h)))
        if normal is not None:
            d = cams.centre[r] - centre
            frontal[r] = max(0.0, float(normal @ d) / max(np.linalg.norm(d), 1e-12))
    visible = n / n_pts
    return {"n_points": n, "box": box, "score": visible * size * frontal, "visible": visible,
            "size": size, "frontal": frontal}


# --- related views ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class RelatedConfig:
    """Settings of the related views stage.

    Parameters
    ----------
    min_shared : int
        Points two photos must both observe to be related at all.
    min_overlap : float
        Shared points over the photo's own points (each way) for a sideways move or a similar
        view: the other camera looks at what this one shows.
    min_offset : float
        A sideways move is a centre displacement, across the view, of at least this share of
        the photo's median scene depth (0.05: about 3 degrees of parallax).
    zoom_ratio : float
        A closer view shows the shared points at least this many times larger (a wider one at
        most its inverse).
    subset : float
        A closer view's points are (mostly) a subset of this photo's: at least this share of
        its points are shared (the reverse for wider).
    max_angle_deg : float
        Cameras whose optical axes differ by more are not related (they look elsewhere).
    per_relation : int
        Related photos kept per photo and relation, best first.
    """

    min_shared: int = setting(12, "Points two photos must share to be related.", min=1)
    min_overlap: float = setting(0.15, "Shared share of each photo's points for a sideways or similar view.",
                                 min=0.0, max=1.0)
    min_offset: float = setting(0.05, "Sideways move: centre displacement over the median scene depth.",
                                min=0.0, min_open=True)
    zoom_ratio: float = setting(1.3, "Closer: shared points appear at least this many times larger.",
                                min=1.0, min_open=True)
    subset: float = setting(0.6, "Closer: share of the closer photo's points that are shared.", min=0.0, max=1.0)
    max_angle_deg: float = setting(60.0, "Cameras whose optical axes differ more are not related.",
                                   min=0.0, max=180.0, min_open=True)
    per_relation: int = setting(5, "Related photos kept per photo and relation.", min=1)


def related_views(cams: Cameras, obs_image: np.ndarray, obs_point: np.ndarray, xyz: np.ndarray,
                  cfg: RelatedConfig = RelatedConfig()) -> dict[str, np.ndarray]:
    """Each photo's related views in one model.

    For a photo ``i`` and a photo ``j`` sharing at least ``min_shared`` points, with
    ``d = R_i (C_j - C_i) / depth_i`` the other centre in ``i``'s camera frame (x right, y
    down, z forward) over ``i``'s median point depth, and ``s`` the apparent size of the
    shared points in ``j`` over that in ``i`` (focal in image widths over their mean depth):

    - ``closer`` if ``s >= zoom_ratio`` and ``j``'s points are mostly shared (``subset``);
      ``wider`` if ``s <= 1 / zoom_ratio`` and ``i``'s points are mostly shared;
    - else, both overlapping by ``min_overlap``: ``right`` / ``left`` when ``|d_x| >= |d_y|``
      and ``|d_x| >= min_offset`` (sign of ``d_x``), ``down`` / ``up`` for ``d_y`` (y is
      down), ``similar`` otherwise.

    Ranked by the cosine overlap ``shared / sqrt(n_i n_j)``, best first.

    Parameters
    ----------
    cams : Cameras (R photos)
    obs_image, obs_point : (M,) int64 rows of ``cams`` and of ``xyz`` of each observation
    xyz : (P, 3) float64

    Returns
    -------
    dict
        ``image_id``, ``other_image_id`` (K,) int64, ``relation`` (K,) str, ``rank``,
        ``n_shared`` (K,) int64, ``score`` (K,) float64.
    """
    from scipy import sparse

    R = len(cams.image_id)
    out = {"image_id": [], "other_image_id": [], "relation": [], "rank": [], "n_shared": [], "score": []}
    if R < 2 or not len(obs_image):
        return {k: np.asarray(v, np.int64 if k != "score" and k != "relation" else None) for k, v in out.items()}
    A = sparse.csr_matrix((np.ones(len(obs_image), np.float32), (obs_image, obs_point)), shape=(R, len(xyz)))
    A.data[:] = 1.0  # a duplicated observation counts once
    A.sum_duplicates()
    A.data[:] = 1.0
    n_own = np.asarray(A.sum(1)).ravel()
    # per observation its depth; the shared points' summed depth in i of each pair (i, j) is
    # (D A^T)_ij and in j (A D^T)_ij: products with the pattern of the co-observation counts
    # A A^T, so the three line up entry for entry
    depth = np.einsum("mk,mk->m", xyz[obs_point], cams.R[obs_image, 2, :]) + cams.t[obs_image, 2]
    D = sparse.csr_matrix((np.maximum(depth, 1e-9), (obs_image, obs_point)), shape=(R, len(xyz)))
    D.sum_duplicates()
    n_obs = np.diff(D.indptr)
    med_depth = np.array([np.median(D.data[D.indptr[r]:D.indptr[r + 1]]) if n_obs[r] else np.nan
                          for r in range(R)])
    mats = []
    for m in (A @ A.T, D @ A.T, A @ D.T):
        m = m.tocsr()
        m.sort_indices()
        mats.append(m.tocoo())
    S, DA, AD = mats
    if not (np.array_equal(S.row, DA.row) and np.array_equal(S.col, DA.col) and np.array_equal(S.col, AD.col)):
        raise AssertionError("co-observation products do not line up")  # depths are > 0: they do
    keep = (S.row != S.col) & (S.data >= cfg.min_shared)
    ii, jj, shared = S.row[keep], S.col[keep], S.data[keep].astype(np.int64)
    sum_i, sum_j = DA.data[keep], AD.data[keep]
    axis = cams.R[:, 2, :]  # optical axes in the world frame
    cos_max = np.cos(np.radians(cfg.max_angle_deg))
    ok = (axis[ii] * axis[jj]).sum(1) >= cos_max
    ii, jj, shared, sum_i, sum_j = ii[ok], jj[ok], shared[ok], sum_i[ok], sum_j[ok]
    f_w = cams.focal_px / cams.width  # apparent size per unit at depth 1, in image widths
    d = np.einsum("kab,kb->ka", cams.R[ii], cams.centre[jj] - cams.centre[ii]) / med_depth[ii][:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(sum_j > 0, f_w[jj] * sum_i / (f_w[ii] * sum_j), 1.0)
    rel = np.empty(len(ii), object)
    frac_i, frac_j = shared / n_own[ii], shared / n_own[jj]
    closer = (scale >= cfg.zoom_ratio) & (frac_j >= cfg.subset)
    wider = (scale <= 1 / cfg.zoom_ratio) & (frac_i >= cfg.subset)
    both = (frac_i >= cfg.min_overlap) & (frac_j >= cfg.min_overlap)
    horiz = np.abs(d[:, 0]) >= np.abs(d[:, 1])
    moved = np.maximum(np.abs(d[:, 0]), np.abs(d[:, 1])) >= cfg.min_offset
    rel[:] = None
    rel[both & moved & horiz] = np.where(d[both & moved & horiz, 0] > 0, "right", "left")
    rel[both & moved & ~horiz] = np.where(d[both & moved & ~horiz, 1] > 0, "down", "up")
    rel[both & ~moved] = "similar"
    rel[wider] = "wider"
    rel[closer] = "closer"
    score = shared / np.sqrt(n_own[ii] * n_own[jj])
    has = np.array([r is not None for r in rel], bool)
    ii, jj, shared, score, rel = ii[has], jj[has], shared[has], score[has], rel[has].astype(str)
    # best first within (photo, relation); keep per_relation
    order = np.lexsort((jj, -score, rel, ii))
    ii, jj, shared, score, rel = ii[order], jj[order], shared[order], score[order], rel[order]
    key_change = np.r_[True, (ii[1:] != ii[:-1]) | (rel[1:] != rel[:-1])]
    start = np.maximum.accumulate(np.where(key_change, np.arange(len(ii)), 0))
    rank = np.arange(len(ii)) - start
    k = rank < cfg.per_relation
    return {"image_id": cams.image_id[ii[k]].astype(np.int64), "other_image_id": cams.image_id[jj[k]].astype(np.int64),
            "relation": rel[k], "rank": rank[k].astype(np.int64), "n_shared": shared[k], "score": score[k]}


# --- store adapters --------------------------------------------------------------------------------


def _ready(store: Store) -> bool:
    from sfm.readers import _ready as ready

    return ready(store)


def read_model_cameras_px(store: Store, reconstruction_id: int) -> Cameras:
    """The registered photos of one model as :class:`Cameras` in their files' pixels."""
    from index.images import read_images

    c = store.query_df(
        "SELECT p.image_id, p.qw, p.qx, p.qy, p.qz, p.tx, p.ty, p.tz, p.cx, p.cy, p.cz, c.model, c.width, "
        "c.height, c.focal_px, c.cx_px, c.cy_px, c.params FROM image_poses p JOIN cameras c "
        "USING (reconstruction_id, image_id) WHERE p.reconstruction_id = ? ORDER BY p.image_id",
        [int(reconstruction_id)])
    ids = np.asarray(c["image_id"], np.int64)
    files = read_images(store, ids, ("width", "height")) if len(ids) else {"image_id": ids, "width": [], "height": []}
    fw = dict(zip(np.asarray(files["image_id"], np.int64).tolist(), np.asarray(files["width"], np.float64), strict=True))
    fh = dict(zip(np.asarray(files["image_id"], np.int64).tolist(), np.asarray(files["height"], np.float64), strict=True))
    cw = np.asarray(c["width"], np.float64)
    ch = np.asarray(c["height"], np.float64)
    W = np.array([fw.get(int(i), w) for i, w in zip(ids, cw, strict=True)], np.float64)
    H = np.array([fh.get(int(i), h) for i, h in zip(ids, ch, strict=True)], np.float64)
    s = W / cw  # a camera stored at the size features were extracted at scales to the file
    k1 = np.zeros(len(ids))
    k2 = np.zeros(len(ids))
    for r, (model, params) in enumerate(zip(c["model"], c["params"], strict=True)):
        p = decode_array(params, np.float64).ravel()
        if model in ("SIMPLE_RADIAL", "RADIAL") and len(p) >= 4:
            k1[r] = p[3]
            k2[r] = p[4] if model == "RADIAL" and len(p) >= 5 else 0.0
    q = np.stack([c[k] for k in ("qw", "qx", "qy", "qz")], 1).astype(np.float64).reshape(-1, 4)
    return Cameras(image_id=ids, R=quat_to_rotations(q) if len(q) else np.zeros((0, 3, 3)),
                   t=np.stack([c[k] for k in ("tx", "ty", "tz")], 1).astype(np.float64).reshape(-1, 3),
                   centre=np.stack([c[k] for k in ("cx", "cy", "cz")], 1).astype(np.float64).reshape(-1, 3),
                   focal_px=np.asarray(c["focal_px"], np.float64) * s, cx_px=np.asarray(c["cx_px"], np.float64) * s,
                   cy_px=np.asarray(c["cy_px"], np.float64) * s, k1=k1, k2=k2, width=W, height=H)


@dataclass
class ModelViews:
    """One model's cameras, points and observations (rows into ``cams`` and ``xyz``)."""

    reconstruction_id: int
    cams: Cameras
    point3d_id: np.ndarray  # (P,) int64, sorted
    xyz: np.ndarray  # (P, 3) float64
    track_id: np.ndarray  # (P,) int64, -1 where none
    obs_image: np.ndarray  # (M,) int64 rows of cams
    obs_point: np.ndarray  # (M,) int64 rows of xyz
    obs_feature: np.ndarray  # (M,) int64 the photo's feature index

    def seen(self, points: np.ndarray) -> np.ndarray:
        """(R, N) bool: which photo observes which of the point rows ``points``."""
        out = np.zeros((len(self.cams.image_id), len(points)), bool)
        col = np.full(len(self.xyz), -1)
        col[points] = np.arange(len(points))
        m = col[self.obs_point] >= 0
        out[self.obs_image[m], col[self.obs_point[m]]] = True
        return out


def read_model_views(store: Store, reconstruction_id: int) -> ModelViews:
    """:class:`ModelViews` of one stored model."""
    cams = read_model_cameras_px(store, reconstruction_id)
    p = store.query_df("SELECT point3d_id, x, y, z, coalesce(track_id, -1) AS track_id FROM points3d "
                       "WHERE reconstruction_id = ? ORDER BY point3d_id", [int(reconstruction_id)])
    pid = np.asarray(p["point3d_id"], np.int64)
    o = store.query_df("SELECT image_id, point3d_id, feature_idx FROM observations WHERE reconstruction_id = ?",
                       [int(reconstruction_id)])
    oi = np.searchsorted(cams.image_id, np.asarray(o["image_id"], np.int64))
    op = np.searchsorted(pid, np.asarray(o["point3d_id"], np.int64))
    good = (oi < len(cams.image_id)) & (op < len(pid))
    good[good] &= (cams.image_id[oi[good]] == np.asarray(o["image_id"], np.int64)[good]) \
        & (pid[op[good]] == np.asarray(o["point3d_id"], np.int64)[good])
    return ModelViews(int(reconstruction_id), cams, pid,
                      np.stack([p["x"], p["y"], p["z"]], 1).astype(np.float64).reshape(-1, 3),
                      np.asarray(p["track_id"], np.int64), oi[good].astype(np.int64), op[good].astype(np.int64),
                      np.asarray(o["feature_idx"], np.int64)[good])


def photo_model(store: Store, image_id: int) -> int | None:
    """The largest model that registered ``image_id`` (None: the photo is not registered)."""
    if not _ready(store):
        return None
    r = store.con.execute("SELECT p.reconstruction_id FROM image_poses p JOIN reconstructions r "
                          "USING (reconstruction_id) WHERE p.image_id = ? ORDER BY r.n_images DESC, "
                          "p.reconstruction_id LIMIT 1", [int(image_id)]).fetchall()
    return int(r[0][0]) if r else None


def box_points(mv: ModelViews, image_id: int, box) -> np.ndarray:
    """Rows of ``mv.xyz`` the photo observes whose projection falls inside ``box`` (file px)."""
    cams = mv.cams
    r = cams.row(image_id)
    box = check_box(box, cams.width[r], cams.height[r])
    own = np.unique(mv.obs_point[mv.obs_image == r])
    px, z = project(cams, r, mv.xyz[own])
    return own[points_in_box(px, z, box)]


def box_samples(cams: Cameras, row: int, box, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A grid of the box's pixels lifted to 3D: each at the depth of the point nearest it in
    the image (the sparse points rarely reach the box's edges; the samples fill it).

    Parameters
    ----------
    cams : Cameras ; row : int the source photo ; box : (x0, y0, x1, y1) file pixels
    xyz : (N, 3) float64 the points inside the box (N >= 1)

    Returns
    -------
    samples : (S, 3) float64 world points, the box's centre first, then the grid's pixels
        (:data:`BOX_SAMPLES_PER_SIDE` per side) within twice the points' mean spacing of a
        point (S <= n * n + 1)
    nearest : (S, k) int64 rows of ``xyz`` nearest each sample in the image, the first of
        which gave its depth (``k`` = :data:`BOX_NEAREST_POINTS`, or N when fewer)
    """
    n, k = BOX_SAMPLES_PER_SIDE, BOX_NEAREST_POINTS
    x0, y0, x1, y1 = box
    gx, gy = np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n))
    g = np.vstack([[(x0 + x1) / 2, (y0 + y1) / 2], np.column_stack([gx.ravel(), gy.ravel()])])
    px, z = project(cams, row, xyz)
    d2 = ((g[:, None, :] - px[None, :, :]) ** 2).sum(-1)
    k = min(k, len(xyz))
    nearest = np.argsort(d2, axis=1, kind="stable")[:, :k]
    # a pixel far from every point (sky, a bare wall) is not part of what the points show:
    # farther than twice the points' mean spacing in the box, it is left out (the centre stays)
    spacing = np.sqrt(max(x1 - x0, 1e-9) * max(y1 - y0, 1e-9) / len(xyz))
    near = np.sqrt(d2[np.arange(len(g)), nearest[:, 0]]) <= 2.0 * spacing
    near[0] = True
    g, nearest = g[near], nearest[near]
    # back-project at that depth (the pinhole inverse: distortion is small at these sizes)
    ray = np.column_stack([(g[:, 0] - cams.cx_px[row]) / cams.focal_px[row],
                           (g[:, 1] - cams.cy_px[row]) / cams.focal_px[row], np.ones(len(g))])
    X_cam = ray * z[nearest[:, 0]][:, None]
    return (X_cam - cams.t[row]) @ cams.R[row], nearest


def sample_views(cams: Cameras, samples: np.ndarray, nearest: np.ndarray, seen: np.ndarray
                 ) -> dict[str, np.ndarray]:
    """Which photos see a box's samples: a sample is seen when it projects inside the photo and
    one of its nearest points is observed there (so occluded parts, whose points the photo does
    not observe, are not).

    Parameters
    ----------
    samples : (S, 3) float64, the box's centre first ; nearest : (S, k) int64 columns of ``seen``
    seen : (R, N) bool which photo observes which point

    Returns
    -------
    dict
        ``share`` (R,) float64 of the samples seen, ``centre`` (R,) bool the box's centre
        seen, ``box`` (R, 4) float64 the seen samples' projection clipped (NaN where none).
    """
    R = len(cams.image_id)
    share = np.zeros(R)
    centre = np.zeros(R, bool)
    box = np.full((R, 4), np.nan)
    for r in np.flatnonzero(seen.any(1)):
        px, z = project(cams, r, samples)
        w, h = cams.width[r], cams.height[r]
        ok = seen[r][nearest].any(1) & (z > 0) & (px[:, 0] >= 0) & (px[:, 0] <= w) & (px[:, 1] >= 0) & (px[:, 1] <= h)
        share[r] = ok.mean()
        centre[r] = ok[0]
        if ok.any():
            q = px[ok]
            box[r] = [q[:, 0].min(), q[:, 1].min(), q[:, 0].max(), q[:, 1].max()]
    return {"share": share, "centre": centre, "box": box}


def views_of(mv: ModelViews, points: np.ndarray, source_image_id: int | None,  # noqa: PLR0913 - the points, the source photo, the box and the thresholds of one lookup
             min_points: int, min_fraction: float, box=None, need_centre: bool = False) -> list[dict]:
    """The photos that see a set of points, best view first.

    Without ``box``: a photo observing at least ``max(min_points, min_fraction * N)`` of the
    point rows ``points``, its box the projection of those it observes. With the source
    photo's ``box`` (the points being those inside it), the box is sampled
    (:func:`box_samples`): a photo qualifies when it observes ``min_points`` of the points and
    sees ``min_fraction`` of the samples (and, with ``need_centre``, the box's centre), its
    box the projection of the samples it sees; the score's visibility is that share.

    Returns
    -------
    list of dict
        ``image_id``, ``score``, ``box`` [x0, y0, x1, y1] file pixels clipped to the photo,
        ``n_points`` (points it observes); the source photo is included like any other.
    """
    if not len(points):
        return []
    cams = mv.cams
    xyz = mv.xyz[points]
    seen = mv.seen(points)
    towards = (cams.centre[cams.row(source_image_id)] if source_image_id is not None
               else cams.centre[seen.sum(1).argmax()])
    sc = view_scores(cams, xyz, seen, surface_normal(xyz, towards))
    if box is not None and source_image_id is not None:
        sv = sample_views(cams, *box_samples(cams, cams.row(source_image_id), box, xyz), seen)
        ok = (sc["n_points"] >= min_points) & (sv["share"] >= min_fraction) & (sv["centre"] | (not need_centre))
        b = np.column_stack([np.clip(sv["box"][:, 0], 0, cams.width), np.clip(sv["box"][:, 1], 0, cams.height),
                             np.clip(sv["box"][:, 2], 0, cams.width), np.clip(sv["box"][:, 3], 0, cams.height)])
        size = np.sqrt(np.maximum(b[:, 2] - b[:, 0], 0) * np.maximum(b[:, 3] - b[:, 1], 0)
                       / (cams.width * cams.height))
        sc = {**sc, "box": b, "score": sv["share"] * np.minimum(np.nan_to_num(size), 1.0) * sc["frontal"]}
    else:
        ok = sc["n_points"] >= max(min_points, int(np.ceil(min_fraction * len(points))))
    rows = np.flatnonzero(ok)
    rows = rows[np.lexsort((cams.image_id[rows], -sc["score"][rows]))]
    return [{"image_id": int(cams.image_id[r]), "score": round(float(sc["score"][r]), 6),
             "box": [round(float(v), 2) for v in sc["box"][r]], "n_points": int(sc["n_points"][r])} for r in rows]


@dataclass(frozen=True)
class PhotosOfConfig:
    """Thresholds of :func:`photos_of` (``placemine photos-of``, the explorer's photos-of).

    Parameters
    ----------
    min_points : int
        Points inside the box a photo must observe.
    min_fraction : float
        Share of the box's samples a photo must see (:func:`views_of`). 0.2 lists the photos
        that see a fifth of the box; an annotation's transfer asks more
        (:class:`sfm.annotate.TransferConfig`, 0.25: a label is not shown where a photo sees
        18-19 % of its box).
    """

    min_points: int = 3
    min_fraction: float = 0.2

    def __post_init__(self) -> None:
        if self.min_points < 1:
            raise ValueError("min_points must be at least 1")
        if not 0.0 <= self.min_fraction <= 1.0:
            raise ValueError("min_fraction must be within [0, 1]")


def photos_of(store: Store, image_id: int, box, cfg: PhotosOfConfig = PhotosOfConfig()) -> list[dict]:
    """Photos that see the 3D points inside ``box`` of photo ``image_id``, and its centre (see
    :func:`views_of`, with ``cfg``'s thresholds).

    Raises
    ------
    LookupError
        The photo is in no model.
    ValueError
        A malformed box, or one outside the photo.
    """
    rid = photo_model(store, image_id)
    if rid is None:
        raise LookupError("not registered in any model")
    mv = read_model_views(store, rid)
    r = mv.cams.row(image_id)
    box = check_box(box, mv.cams.width[r], mv.cams.height[r])
    return views_of(mv, box_points(mv, image_id, box), image_id, cfg.min_points, cfg.min_fraction, box=box,
                    need_centre=True)


def run_related(store: Store, cfg: RelatedConfig = RelatedConfig()) -> dict:
    """Recompute the ``related_views`` table from the stored models (one transaction).

    Returns
    -------
    dict
        ``models``, ``photos`` (with at least one related view), ``relations`` (rows),
        ``seconds``.
    """
    from sfm import schema

    schema.ensure(store)
    t0 = time.perf_counter()
    rids = [int(r) for r, in store.con.execute("SELECT reconstruction_id FROM reconstructions "
                                               "ORDER BY reconstruction_id").fetchall()]
    with store.run("related", cfg) as run:
        parts = []
        for rid in rids:
            mv = read_model_views(store, rid)
            rel = related_views(mv.cams, mv.obs_image, mv.obs_point, mv.xyz, cfg)
            rel["reconstruction_id"] = np.full(len(rel["image_id"]), rid, np.int64)
            parts.append(rel)
        cols = ("reconstruction_id", "image_id", "relation", "rank", "other_image_id", "n_shared", "score")
        data = {k: (np.concatenate([p[k] for p in parts]) if parts else np.zeros(0)) for k in cols}
        with store.transaction():
            store.con.execute("DELETE FROM related_views")
            if len(data["image_id"]):
                store.insert_arrow("related_views", pa.table({
                    "reconstruction_id": pa.array(data["reconstruction_id"].astype(np.int32)),
                    "image_id": pa.array(data["image_id"].astype(np.int32)),
                    "relation": pa.array(data["relation"].astype(str).tolist(), pa.string()),
                    "rank": pa.array(data["rank"].astype(np.int32)),
                    "other_image_id": pa.array(data["other_image_id"].astype(np.int32)),
                    "n_shared": pa.array(data["n_shared"].astype(np.int32)),
                    "score": pa.array(data["score"].astype(np.float64)),
                    "run_id": pa.array(np.full(len(data["image_id"]), run.run_id, np.int64))}))
        counts = {"models": len(rids), "photos": int(len(np.unique(data["image_id"]))),
                  "relations": int(len(data["image_id"])), "seconds": round(time.perf_counter() - t0, 3)}
        run.counts.update(counts)
    return counts


def read_related(store: Store, image_id: int) -> dict[str, list[int]] | None:
    """``{relation: [other image id, ...]}`` best first for a photo of the largest model that
    registered it (None when no model registered it; LookupError before the related views
    stage ran on a read-only database of an older schema)."""
    rid = photo_model(store, image_id)
    if rid is None:
        return None
    if not store.has_table("related_views"):
        raise LookupError("no related views stored: run placemine related-views (or placemine index) first")
    out: dict[str, list[int]] = {r: [] for r in RELATIONS}
    for rel, other in store.con.execute(
            "SELECT relation, other_image_id FROM related_views WHERE reconstruction_id = ? AND image_id = ? "
            "ORDER BY relation, rank", [rid, int(image_id)]).fetchall():
        out[str(rel)].append(int(other))
    return out


def read_model_related(store: Store, reconstruction_id: int) -> dict[int, dict[str, list[int]]]:
    """Every photo's related views in one model: ``{image_id: {relation: [other image id, ...]}}``
    best first (only the relations a photo has; empty before the related views stage ran)."""
    if not _ready(store) or not store.has_table("related_views"):
        return {}
    out: dict[int, dict[str, list[int]]] = {}
    for iid, rel, other in store.con.execute(
            "SELECT image_id, relation, other_image_id FROM related_views WHERE reconstruction_id = ? "
            "ORDER BY image_id, relation, rank", [int(reconstruction_id)]).fetchall():
        out.setdefault(int(iid), {}).setdefault(str(rel), []).append(int(other))
    return out
