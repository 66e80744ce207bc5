"""Orbits and panoramas: the groups of photos people take around one object or from one spot
(Snavely, Garg, Seitz & Szeliski, "Finding Paths through the World's Photos", SIGGRAPH 2008,
section 5: scene-specific controls).

An **orbit** is a run of cameras circling a point of interest: every optical axis passes
close to one point, the cameras stand at about the same distance from it and their azimuths
around it (about the photos' mean up direction) follow each other without a wide gap over an
arc of at least ``min_arc_deg``. A **panorama** is a run of photos taken from one spot while
turning: their centres lie within a small share of the scene depth of each other and their
headings (about the up direction) cover at least ``min_turn_deg``.

Pure cores over arrays (:func:`find_panoramas`, :func:`find_orbits`, :func:`capture_groups`)
and the stage's adapter (:func:`run_orbits`) over the stored models; the readers are in
:mod:`summarize.readers` (``read_capture_groups``, ``read_photo_capture_groups``).

Scale. A model's units are arbitrary (metres only when geo-registered), so every distance
is relative to the cameras' scene depth: the median depth of the points each photo observes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from index.config import setting
from index.store import Store


@dataclass(frozen=True)
class OrbitsConfig:
    """Settings of the orbits and panoramas stage.

    Parameters
    ----------
    min_photos : int
        Photos a group needs (Finding Paths' controls are sequences, not pairs).
    spot_tol : float
        Panorama: the centres lie within this share of the scene depth of a neighbour (0.03:
        60 cm at 20 m, a hand-held pivot; photos from one popular viewpoint spread over
        several times that).
    min_turn_deg : float
        Panorama: headings covered.
    ray_miss_deg : float
        Orbit: largest angle between a camera's optical axis and its direction to the point
        of interest (people keep the object near the centre of the frame; Strecha's fountain-P11,
        an orbit of 11 photos by its true cameras, aims within 1.0-3.4 degrees of one point).
    radius_ratio : float
        Orbit: the cameras' distances to the point stay within this factor of their median
        (an orbit keeps its distance; a zoom-in towards the point is not one).
    min_arc_deg : float
        Orbit: azimuths covered around the point.
    near_share : float
        Orbit: the scene's nearest point to the point of interest lies within this share of
        the orbit's radius (the point is on something photographed).
    max_gap_deg : float
        Largest step of azimuth (orbit) or heading (panorama) between neighbours in order; a
        wider gap splits a group in two.
    gap_factor : float
        A step wider than this many times the group's median step splits it too: an orbit or
        a panorama is shot at a steady pace, while photos from two popular viewpoints aiming
        at one point form two tight clusters with a gap between them.
    """

    min_photos: int = setting(4, "Photos an orbit or a panorama needs.", min=2)
    spot_tol: float = setting(0.03, "Panorama: centres within this share of the scene depth.", min=0.0,
                              min_open=True)
    min_turn_deg: float = setting(30.0, "Panorama: headings covered (degrees).", min=0.0, max=360.0)
    ray_miss_deg: float = setting(4.0, "Orbit: largest angle between an axis and the direction to the point.",
                                  min=0.0, max=45.0, min_open=True)
    radius_ratio: float = setting(1.35, "Orbit: distances to the point within this factor of their median.",
                                  min=1.0, min_open=True)
    min_arc_deg: float = setting(25.0, "Orbit: azimuths covered around the point (degrees).", min=0.0, max=360.0)
    near_share: float = setting(0.1, "Orbit: the nearest 3D point within this share of the radius of the point.",
                                min=0.0, min_open=True)
    max_gap_deg: float = setting(30.0, "Largest azimuth / heading step between neighbours in a group.",
                                 min=0.0, max=180.0, min_open=True)
    gap_factor: float = setting(2.5, "A step wider than this many times the median step splits a group.",
                                min=1.0)

    def __post_init__(self) -> None:
        rules = ((self.min_photos < 2, "min_photos must be at least 2"),
                 (self.spot_tol <= 0, "spot_tol must be > 0"),
                 (not 0 <= self.min_turn_deg <= 360, "min_turn_deg must be within [0, 360]"),
                 (not 0 < self.ray_miss_deg <= 45, "ray_miss_deg must be within (0, 45]"),
                 (self.radius_ratio <= 1, "radius_ratio must be > 1"),
                 (not 0 <= self.min_arc_deg <= 360, "min_arc_deg must be within [0, 360]"),
                 (self.near_share <= 0, "near_share must be > 0"),
                 (not 0 < self.max_gap_deg <= 180, "max_gap_deg must be within (0, 180]"),
                 (self.gap_factor < 1, "gap_factor must be >= 1"))
        for broken, message in rules:
            if broken:
                raise ValueError(message)


def _up(down_axes: np.ndarray) -> np.ndarray:
    """(3,) the photos' mean up direction (cameras are held upright: -y of each camera)."""
    u = -down_axes.sum(0)
    return u / max(np.linalg.norm(u), 1e-12)


def _angles_about(vectors: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(N,) degrees of each vector's direction about ``up`` (in the plane normal to it)."""
    e1 = np.cross(up, [1.0, 0, 0]) if abs(up[0]) < 0.9 else np.cross(up, [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    return np.degrees(np.arctan2(vectors @ e2, vectors @ e1))


def _runs(rows: np.ndarray, angles: np.ndarray, max_gap: float, gap_factor: float
          ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Rows ordered by angle, cut at gaps wider than ``max_gap`` or than ``gap_factor`` times
    the median step (on the circle: the widest gap is where the order starts). Returns (rows,
    angles relative to the first) per run."""
    order = np.argsort(angles, kind="stable")
    a = angles[order]
    gaps = np.diff(np.r_[a, a[0] + 360.0])
    start = (int(np.argmax(gaps)) + 1) % len(a)  # open the circle at its widest gap
    order, a = np.roll(order, -start), np.roll(a, -start)
    a = np.unwrap(np.radians(a))
    a = np.degrees(a - a[0])
    steps = np.diff(a)
    limit = min(max_gap, gap_factor * float(np.median(steps))) if len(steps) else max_gap
    cut = np.flatnonzero(steps > limit) + 1
    return [(rows[order[s]], a[s] - a[s][0]) for s in np.split(np.arange(len(a)), cut)]


def find_panoramas(centre: np.ndarray, axis: np.ndarray, down: np.ndarray, depth: np.ndarray,
                   cfg: OrbitsConfig = OrbitsConfig()) -> list[dict]:
    """Panoramas among one model's photos.

    Photos are linked when their centres lie within ``spot_tol`` times the smaller of their
    scene depths; a linked set, ordered by heading about its mean up direction and cut at
    wide gaps (``max_gap_deg``, ``gap_factor``), is a panorama when it holds ``min_photos``
    and turns by ``min_turn_deg``.

    Parameters
    ----------
    centre, axis, down : (R, 3) float64 camera centres, optical axes, image-down axes (world)
    depth : (R,) float64 median depth of each photo's points (NaN: none; never grouped)

    Returns
    -------
    list of dict
        ``rows`` (N,) int64 in order, ``angle_deg`` (N,) float64 heading from the first,
        ``point`` (3,) the spot (mean centre), ``span_deg``.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    ok = np.flatnonzero(np.isfinite(depth) & (depth > 0))
    if len(ok) < cfg.min_photos:
        return []
    r_max = cfg.spot_tol * float(np.max(depth[ok]))
    pairs = cKDTree(centre[ok]).query_pairs(r_max, output_type="ndarray")
    if not len(pairs):
        return []
    i, j = ok[pairs[:, 0]], ok[pairs[:, 1]]
    near = np.linalg.norm(centre[i] - centre[j], axis=1) <= cfg.spot_tol * np.minimum(depth[i], depth[j])
    i, j = i[near], j[near]
    R = len(centre)
    n, label = connected_components(coo_matrix((np.ones(len(i)), (i, j)), shape=(R, R)), directed=False)
    out = []
    for c in np.flatnonzero(np.bincount(label, minlength=n) >= cfg.min_photos):
        rows = np.flatnonzero(label == c)
        up = _up(down[rows])
        for run, ang in _runs(rows, _angles_about(axis[rows], up), cfg.max_gap_deg, cfg.gap_factor):
            if len(run) >= cfg.min_photos and ang[-1] >= cfg.min_turn_deg:
                out.append({"rows": run.astype(np.int64), "angle_deg": ang, "point": centre[run].mean(0),
                            "span_deg": float(ang[-1])})
    return out


def _ray_meets(centre, axis, i, j):
    """Closest approach of the rays of pairs (i, j): depths along each ray, the midpoint,
    the gap between them."""
    w = centre[i] - centre[j]
    a, b = axis[i], axis[j]
    ab = (a * b).sum(1)
    den = np.maximum(1 - ab * ab, 1e-12)
    wa, wb = (w * a).sum(1), (w * b).sum(1)
    si = (ab * wb - wa) / den
    sj = (wb - ab * wa) / den
    pi, pj = centre[i] + si[:, None] * a, centre[j] + sj[:, None] * b
    return si, sj, (pi + pj) / 2, np.linalg.norm(pi - pj, axis=1), ab


def find_orbits(centre: np.ndarray, axis: np.ndarray, down: np.ndarray, depth: np.ndarray,  # noqa: C901, PLR0913 - the cameras' rays (centre, axis, down, depth), the voting loop over crossings
                cfg: OrbitsConfig = OrbitsConfig(), exclude: np.ndarray | None = None,
                points: np.ndarray | None = None, neighbours: int = 40) -> list[dict]:
    """Orbits among one model's photos.

    Every pair of photos whose optical axes cross in front of both (closer than
    ``ray_miss_deg`` at their depth, at 0.25-2x their scene depths -- a facade seen at a
    grazing angle has a median depth far beyond the point aimed at -- and within
    ``radius_ratio`` of each other, the axes at least 2 degrees apart so the crossing is
    defined) votes for its crossing point. The densest vote (a crossing with the most others
    within ``ray_miss_deg`` of it) is a candidate point of interest, the median of those
    votes. A point of interest is something seen: the scene's nearest point lies within
    ``near_share`` of the orbit's radius of it (the rays of photos of a facade also cross
    behind it, where nothing is). Its members are the photos aiming at it within
    ``ray_miss_deg`` at a distance within ``radius_ratio`` of the median, ordered by azimuth
    about their up direction and cut at wide gaps (``max_gap_deg``, ``gap_factor``); a run of
    ``min_photos`` over ``min_arc_deg`` is an orbit. The candidate's votes are used up either way and the next densest is tried.

    Parameters
    ----------
    centre, axis, down : (R, 3) float64 ; depth : (R,) float64 (see :func:`find_panoramas`)
    exclude : (R,) bool, optional
        Photos never put in an orbit (the panoramas' members).
    points : (P, 3) float64, optional
        The model's points (without them a point of interest is not checked for being seen).
    neighbours : int
        Each photo is paired with its nearest cameras only (an orbit's photos stand beside
        each other), so the votes grow with the photos, not their square.

    Returns
    -------
    list of dict
        ``rows`` (N,) int64 in order, ``angle_deg`` (N,) azimuth from the first, ``point``
        (3,) the point of interest, ``radius`` (median distance to it), ``span_deg``.
    """
    from scipy.spatial import cKDTree

    free = np.isfinite(depth) & (depth > 0)
    if exclude is not None:
        free &= ~exclude
    ok = np.flatnonzero(free)
    if len(ok) < cfg.min_photos:
        return []
    k = min(len(ok) - 1, neighbours)
    _, nn = cKDTree(centre[ok]).query(centre[ok], k + 1)
    i = np.repeat(np.arange(len(ok)), k)
    j = nn[:, 1:].ravel()
    i, j = np.minimum(i, j), np.maximum(i, j)
    keep = np.unique(i * len(ok) + j)
    i, j = keep // len(ok), keep % len(ok)
    i, j = ok[i], ok[j]
    tan_miss = np.tan(np.radians(cfg.ray_miss_deg))
    si, sj, mid, gap, cosang = _ray_meets(centre, axis, i, j)
    good = ((si > 0.25 * depth[i]) & (si < 2 * depth[i]) & (sj > 0.25 * depth[j]) & (sj < 2 * depth[j])
            & (gap <= tan_miss * np.minimum(si, sj)) & (np.maximum(si, sj) <= cfg.radius_ratio * np.minimum(si, sj))
            & (cosang <= np.cos(np.radians(2.0))))
    si, sj, mid = si[good], sj[good], mid[good]
    if not len(mid):
        return []
    scale = tan_miss * (si + sj) / 2  # how far two votes for one point may lie apart
    tree = cKDTree(mid)
    seen = cKDTree(points) if points is not None and len(points) else None
    counts = tree.query_ball_point(mid, scale, return_length=True)
    used = np.zeros(len(mid), bool)
    taken = np.zeros(len(centre), bool) if exclude is None else exclude.copy()
    out = []
    # a few candidates per cell of half the votes' typical spread: where every ray crosses near
    # every other (a ring of cameras round a tower), the votes are many and each has thousands
    # of neighbours; trying each would cost a query apiece for about the same point
    cell = float(np.median(scale)) / 2
    tried: dict = {}
    for v in np.argsort(-counts, kind="stable"):
        if counts[v] < cfg.min_photos - 1:  # n photos aiming at one point cast up to n (n - 1) / 2 votes
            break
        key = tuple(np.floor(mid[v] / cell).astype(np.int64))
        if used[v] or tried.get(key, 0) >= 3:
            continue
        tried[key] = tried.get(key, 0) + 1
        votes = np.asarray(tree.query_ball_point(mid[v], scale[v]), np.int64)
        votes = votes[~used[votes]]
        used[votes] = True
        used[v] = True
        if len(votes) < 2:
            continue
        P = np.median(mid[votes], axis=0)
        cand = np.flatnonzero(free & ~taken)
        to_p = P - centre[cand]
        dist = np.linalg.norm(to_p, axis=1)
        aim = (to_p * axis[cand]).sum(1) / np.maximum(dist, 1e-12)
        m = (aim >= np.cos(np.radians(cfg.ray_miss_deg))) & (dist > 0.25 * depth[cand]) & (dist < 2 * depth[cand])
        cand, dist = cand[m], dist[m]
        if len(cand) < cfg.min_photos:
            continue
        r_med = float(np.median(dist))
        if seen is not None and seen.query(P)[0] > cfg.near_share * r_med:
            continue
        m = (dist <= cfg.radius_ratio * r_med) & (dist >= r_med / cfg.radius_ratio)
        cand = cand[m]
        if len(cand) < cfg.min_photos:
            continue
        up = _up(down[cand])
        for run, ang in _runs(cand, _angles_about(centre[cand] - P, up), cfg.max_gap_deg, cfg.gap_factor):
            if len(run) >= cfg.min_photos and ang[-1] >= cfg.min_arc_deg:
                taken[run] = True
                out.append({"rows": run.astype(np.int64), "angle_deg": ang, "point": P,
                            "radius": float(np.median(np.linalg.norm(centre[run] - P, axis=1))),
                            "span_deg": float(ang[-1])})
    return out


def capture_groups(centre: np.ndarray, axis: np.ndarray, down: np.ndarray, depth: np.ndarray,
                   cfg: OrbitsConfig = OrbitsConfig(), points: np.ndarray | None = None) -> list[dict]:
    """Panoramas, then orbits among the other photos, of one model (``kind`` added to each;
    see :func:`find_panoramas`, :func:`find_orbits`). A photo is in one group at most."""
    panos = find_panoramas(centre, axis, down, depth, cfg)
    in_pano = np.zeros(len(centre), bool)
    for g in panos:
        in_pano[g["rows"]] = True
    orbits = find_orbits(centre, axis, down, depth, cfg, exclude=in_pano, points=points)
    return [{"kind": "panorama", "radius": None, **g} for g in panos] + [{"kind": "orbit", **g} for g in orbits]


def scene_depths(cam_R: np.ndarray, cam_t: np.ndarray, obs_image: np.ndarray, obs_point: np.ndarray,
                 xyz: np.ndarray) -> np.ndarray:
    """(R,) median depth of the points each photo observes (NaN for a photo with none).

    Parameters
    ----------
    cam_R : (R, 3, 3) ; cam_t : (R, 3) cam_from_world
    obs_image, obs_point : (M,) int64 rows of the cameras and of ``xyz`` ; xyz : (P, 3)
    """
    R = len(cam_R)
    out = np.full(R, np.nan)
    if not len(obs_image):
        return out
    z = np.einsum("mk,mk->m", xyz[obs_point], cam_R[obs_image, 2, :]) + cam_t[obs_image, 2]
    order = np.lexsort((z, obs_image))
    img, z = obs_image[order], z[order]
    starts = np.searchsorted(img, np.arange(R))
    ends = np.searchsorted(img, np.arange(R), side="right")
    has = ends > starts
    lo, hi = starts[has] + (ends[has] - starts[has] - 1) // 2, starts[has] + (ends[has] - starts[has]) // 2
    out[has] = (z[lo] + z[hi]) / 2
    return out


def run_orbits(store: Store, cfg: OrbitsConfig = OrbitsConfig()) -> dict:
    """Recompute ``capture_groups``, ``capture_group_members`` and ``capture_group_models`` (the
    models searched) from the stored models (one transaction).

    Returns
    -------
    dict
        ``models``, ``orbits``, ``panoramas``, ``photos`` (in a group), ``seconds``.
    """
    from sfm.readers import read_reconstructions
    from sfm.views import read_model_views
    from summarize import schema

    schema.ensure(store)
    t0 = time.perf_counter()
    models = read_reconstructions(store)
    with store.run("orbits", cfg) as run:
        groups, members, searched = [], [], []
        for m in sorted(models, key=lambda m: int(m["reconstruction_id"])):
            rid = int(m["reconstruction_id"])
            mv = read_model_views(store, rid)
            cams = mv.cams
            found = []
            if len(cams.image_id) >= cfg.min_photos:
                depth = scene_depths(cams.R, cams.t, mv.obs_image, mv.obs_point, mv.xyz)
                found = capture_groups(cams.centre, cams.R[:, 2, :], cams.R[:, 1, :], depth, cfg, mv.xyz)
            searched.append((rid, len(cams.image_id), sum(g["kind"] == "orbit" for g in found),
                             sum(g["kind"] == "panorama" for g in found)))
            for g in found:
                gid = len(groups) + 1
                p = np.asarray(g["point"], np.float64)
                groups.append((gid, g["kind"], rid, int(m["component_id"]), len(g["rows"]), g["span_deg"],
                               float(p[0]), float(p[1]), float(p[2]), g["radius"]))
                members += [(gid, k, int(cams.image_id[r]), float(a))
                            for k, (r, a) in enumerate(zip(g["rows"], g["angle_deg"], strict=True))]
        cols = list(zip(*groups, strict=True)) if groups else [[]] * 10
        mcols = list(zip(*members, strict=True)) if members else [[]] * 4
        with store.transaction():
            store.con.execute("DELETE FROM capture_group_members")
            store.con.execute("DELETE FROM capture_groups")
            store.con.execute("DELETE FROM capture_group_models")
            if searched:
                sc = list(zip(*searched, strict=True))
                store.insert_arrow("capture_group_models", pa.table({
                    "reconstruction_id": pa.array(sc[0], pa.int32()), "n_photos": pa.array(sc[1], pa.int32()),
                    "n_orbits": pa.array(sc[2], pa.int32()), "n_panoramas": pa.array(sc[3], pa.int32()),
                    "run_id": pa.array([run.run_id] * len(searched), pa.int64())}))
            if groups:
                store.insert_arrow("capture_groups", pa.table({
                    "group_id": pa.array(cols[0], pa.int32()), "kind": pa.array(cols[1], pa.string()),
                    "reconstruction_id": pa.array(cols[2], pa.int32()), "component_id": pa.array(cols[3], pa.int32()),
                    "n_photos": pa.array(cols[4], pa.int32()), "span_deg": pa.array(cols[5], pa.float64()),
                    "x": pa.array(cols[6], pa.float64()), "y": pa.array(cols[7], pa.float64()),
                    "z": pa.array(cols[8], pa.float64()), "radius": pa.array(cols[9], pa.float64()),
                    "run_id": pa.array([run.run_id] * len(groups), pa.int64())}))
                store.insert_arrow("capture_group_members", pa.table({
                    "group_id": pa.array(mcols[0], pa.int32()), "position": pa.array(mcols[1], pa.int32()),
                    "image_id": pa.array(mcols[2], pa.int32()), "angle_deg": pa.array(mcols[3], pa.float64())}))
        counts = {"models": len(models), "orbits": sum(g[1] == "orbit" for g in groups),
                  "panoramas": sum(g[1] == "panorama" for g in groups), "photos": len(members),
                  "seconds": round(time.perf_counter() - t0, 3)}
        run.counts.update(counts)
    return counts
