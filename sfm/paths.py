"""A path through the photos from one to another (Snavely, Garg, Seitz & Szeliski, "Finding
Paths through the World's Photos", SIGGRAPH 2008): a sequence of registered photos of one
model in which each step is a small, well-supported move.

The graph's vertices are a model's photos; an edge joins two photos whose match was verified
with at least ``min_inliers`` inliers and whose optical axes differ by at most
``max_angle_deg``. Its cost, like the paper's transition cost, grows with the turn and falls
with the support: ``(angle / max_angle)^2 + min_inliers / inliers + step``, where the
constant ``step`` keeps a path from zig-zagging through many near-identical photos. The
cheapest path (Dijkstra) is returned, not the one with the fewest hops.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from index.store import Store


@dataclass(frozen=True)
class PathConfig:
    """Settings of a path.

    Parameters
    ----------
    min_inliers : int
        Verified inliers a step needs (the issue's bar: 50).
    max_angle_deg : float
        Largest turn of the optical axis in one step.
    step : float
        Cost of a step itself.
    """

    min_inliers: int = 50
    max_angle_deg: float = 45.0
    step: float = 0.2

    def __post_init__(self) -> None:
        if self.min_inliers < 1:
            raise ValueError("min_inliers must be at least 1")
        if not 0 < self.max_angle_deg <= 180:
            raise ValueError("max_angle_deg must be within (0, 180]")
        if self.step < 0:
            raise ValueError("step must be >= 0")


def path_edges(axes: np.ndarray, pair_a: np.ndarray, pair_b: np.ndarray, inliers: np.ndarray,
               cfg: PathConfig = PathConfig()) -> dict[str, np.ndarray]:
    """The path graph's edges: the verified pairs a step may take, with their transition cost.

    Parameters
    ----------
    axes : (R, 3) float64 unit optical axes in the world frame
    pair_a, pair_b : (E,) int64 rows of the verified pairs ; inliers : (E,) int64

    Returns
    -------
    dict
        ``a``, ``b`` (K,) int64 rows, ``inliers`` (K,) int64, ``angle_deg``, ``cost`` (K,)
        float64: the pairs with ``min_inliers`` inliers turning at most ``max_angle_deg``.
    """
    pair_a, pair_b = np.asarray(pair_a, np.int64), np.asarray(pair_b, np.int64)
    inliers = np.asarray(inliers, np.int64)
    cosang = np.clip((axes[pair_a] * axes[pair_b]).sum(1), -1, 1)
    angle = np.degrees(np.arccos(cosang))
    ok = (inliers >= cfg.min_inliers) & (angle <= cfg.max_angle_deg) & (pair_a != pair_b)
    a, b, n, ang = pair_a[ok], pair_b[ok], inliers[ok], angle[ok]
    cost = (ang / cfg.max_angle_deg) ** 2 + cfg.min_inliers / n + cfg.step
    return {"a": a, "b": b, "inliers": n, "angle_deg": ang, "cost": cost}


def plan_path(graph: dict, start: int, goal: int, cfg: PathConfig = PathConfig()) -> tuple[list[int], list[dict]] | None:
    """The cheapest path between two photos (rows), or None when none exists.

    Parameters
    ----------
    graph : dict, as :func:`read_path_graph` returns it
        ``axes`` (R, 3) float64 unit optical axes in the world frame; ``a``, ``b`` (E,) int64
        rows of the verified pairs; ``inliers`` (E,) int64.
    start, goal : int rows

    Returns
    -------
    rows : list of int, start first ; steps : list of dict ``inliers``, ``angle_deg`` per step
    """
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    axes = graph["axes"]
    R = len(axes)
    e = path_edges(axes, graph["a"], graph["b"], graph["inliers"], cfg)
    a, b, n, ang, cost = e["a"], e["b"], e["inliers"], e["angle_deg"], e["cost"]
    G = csr_matrix((np.r_[cost, cost], (np.r_[a, b], np.r_[b, a])), shape=(R, R))
    dist, pred = dijkstra(G, indices=start, return_predecessors=True)
    if not np.isfinite(dist[goal]):
        return None
    rows = [int(goal)]
    while rows[-1] != start:
        rows.append(int(pred[rows[-1]]))
    rows.reverse()
    lookup = {(int(x), int(y)): (int(m), float(g)) for x, y, m, g in zip(a, b, n, ang, strict=True)}
    lookup.update({(y, x): v for (x, y), v in list(lookup.items())})
    steps = [{"inliers": lookup[(p, q)][0], "angle_deg": round(lookup[(p, q)][1], 2)}
             for p, q in zip(rows[:-1], rows[1:], strict=True)]
    return rows, steps


def read_path_graph(store: Store, reconstruction_id: int) -> dict[str, np.ndarray]:
    """One model's photos and the verified pairs among them, as :func:`plan_path` takes them.

    Returns
    -------
    dict
        ``image_id`` (R,) int64 by id, ``axes`` (R, 3) float64 optical axes (model frame),
        ``a``, ``b`` (E,) int64 rows of the verified pairs, ``inliers`` (E,) int64.
    """
    from sfm.readers import read_verified_pairs
    from sfm.views import read_model_cameras_px

    cams = read_model_cameras_px(store, reconstruction_id)
    pairs = read_verified_pairs(store, cams.image_id)
    return {"image_id": cams.image_id, "axes": cams.R[:, 2, :],
            "a": np.searchsorted(cams.image_id, pairs["image_id_a"]),
            "b": np.searchsorted(cams.image_id, pairs["image_id_b"]), "inliers": pairs["n_inliers"]}


def find_path(store: Store, image_a: int, image_b: int, cfg: PathConfig = PathConfig()) -> dict:
    """The path from photo ``image_a`` to ``image_b`` in the largest model registering both.

    Returns
    -------
    dict
        ``image_ids`` list of int, ``steps`` list of {``inliers``, ``angle_deg``}.

    Raises
    ------
    LookupError
        A photo is not registered, the two are in no common model, or no path joins them.
    """
    from sfm.readers import read_reconstructions, read_registrations

    reg = read_registrations(store, [image_a, image_b])
    models = {i: set(reg["reconstruction_id"][reg["image_id"] == i].tolist()) for i in (image_a, image_b)}
    for i in (image_a, image_b):
        if not models[i]:
            raise LookupError(f"photo {i} is not registered in any model")
    common = models[image_a] & models[image_b]
    if not common:
        raise LookupError("the two photos are in different models: no path joins them")
    rid = next(int(m["reconstruction_id"]) for m in read_reconstructions(store) if m["reconstruction_id"] in common)
    g = read_path_graph(store, rid)
    ids = g["image_id"]
    res = plan_path(g, int(np.searchsorted(ids, image_a)), int(np.searchsorted(ids, image_b)), cfg)
    if res is None:
        raise LookupError(f"no path: no chain of steps with >= {cfg.min_inliers} inliers and turns <= "
                          f"{cfg.max_angle_deg:g} degrees joins the two photos")
    rows, steps = res
    return {"image_ids": [int(ids[r]) for r in rows], "steps": steps}
