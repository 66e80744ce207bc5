"""The image graph and its connected components (the places of a collection).

Nodes are images, edges the verified pairs weighted by their track-consistent inlier count.
A connected component of at least ``min_images`` photos is a *place* and gets reconstructed;
smaller ones (and isolated photos) are recorded as unregistered. Before that, a connected
component is split where incremental mapping could never cross (:func:`split_unbridgeable`:
no photo has enough inliers into the other part to be registered from it), so that places
joined only by a few spurious matches are mapped, and relaxed, one by one.
"""

from __future__ import annotations

import networkx as nx
import numpy as np


def image_graph(image_ids: np.ndarray, pair_a: np.ndarray, pair_b: np.ndarray,
                weights: np.ndarray) -> nx.Graph:
    """The image graph.

    Parameters
    ----------
    image_ids : (N,) int
        Every image (isolated ones become degree-0 nodes).
    pair_a, pair_b : (E,) int
        Edge endpoints.
    weights : (E,) int
        Inlier counts (edge attribute ``weight``).
    """
    g = nx.Graph()
    g.add_nodes_from(int(i) for i in image_ids)
    g.add_weighted_edges_from(zip(np.asarray(pair_a).tolist(), np.asarray(pair_b).tolist(),
                                  np.asarray(weights).tolist(), strict=True))
    return g


def find_components(g: nx.Graph, min_images: int = 3, min_bridge: int | None = None) -> dict:
    """Components of the image graph, largest first (ties by smallest image id).

    These ids are what a first run stores; a later run maps them onto the stored ones with
    :func:`stable_component_ids`, so a place keeps its id as the collection grows.

    Parameters
    ----------
    g : nx.Graph
        The image graph (:func:`image_graph`).
    min_images : int
        Components of at least this many photos are places.
    min_bridge : int, optional
        Split each connected component into the parts that incremental mapping cannot join
        (:func:`split_unbridgeable` with this many inliers); the parts are then the
        components. ``None`` keeps the connected components whole.

    Returns
    -------
    dict
        ``image_id``, ``component_id`` (N,) int64 for every node; ``n_images``, ``n_edges``
        (C,) int64, ``is_place`` (C,) bool and ``graph_component_id`` (C,) int64 (the
        connected component holding it, numbered the same way) per component id ``0..C-1``.
    """
    conn = [sorted(c) for c in nx.connected_components(g)]
    conn.sort(key=lambda c: (-len(c), c[0]))
    nodes = np.asarray([i for c in conn for i in c], np.int64)
    conn_of = np.repeat(np.arange(len(conn)), [len(c) for c in conn]).astype(np.int64)
    pos = {int(i): k for k, i in enumerate(nodes)}
    e = np.array([(pos[u], pos[v], int(d.get("weight", 1))) for u, v, d in g.edges(data=True)],
                 np.int64).reshape(-1, 3)
    if min_bridge is not None and len(e):
        part = split_unbridgeable(e[:, 0], e[:, 1], e[:, 2], len(nodes), min_bridge)
    else:
        part = conn_of
    n_part = int(part.max()) + 1 if len(part) else 0
    size = np.bincount(part, minlength=n_part)
    first = np.full(n_part, np.iinfo(np.int64).max)
    np.minimum.at(first, part, nodes)
    order = np.lexsort((first, -size))  # largest first, then smallest image id
    new_id = np.empty(n_part, np.int64)
    new_id[order] = np.arange(n_part)
    cid = new_id[part]
    o = np.lexsort((nodes, cid))
    n_edge = np.zeros(n_part, np.int64)
    if len(e):
        inside = cid[e[:, 0]] == cid[e[:, 1]]
        n_edge = np.bincount(cid[e[inside, 0]], minlength=n_part).astype(np.int64)
    graph_cid = np.zeros(n_part, np.int64)
    graph_cid[cid] = conn_of
    n_img = np.bincount(cid, minlength=n_part).astype(np.int64)
    return {"image_id": nodes[o], "component_id": cid[o], "n_images": n_img, "n_edges": n_edge,
            "is_place": n_img >= min_images, "graph_component_id": graph_cid}


def split_unbridgeable(node_a: np.ndarray, node_b: np.ndarray, weight: np.ndarray, n_nodes: int,
                       min_bridge: int) -> np.ndarray:
    """Split the image graph into parts that incremental mapping can never join.

    The incremental mapper registers a photo into a model by absolute pose from at least
    ``abs_pose_min_num_inliers`` 2D-3D correspondences, and each of them comes from one of
    the photo's inlier matches to a photo already in the model (COLMAP registers from direct
    correspondences). So a photo whose inliers to a set of photos sum to less than that can
    never join a model lying inside the set. Parts are grown until no photo has
    ``min_bridge`` inliers into another part: then no model can start in one part and reach
    another, and mapping the parts one by one loses no model the mapper could build, while
    each part gets its own initial pair and its own relaxed retry. What this cuts is the
    weak links between places: repeated facades, a shared poster, a few spurious matches
    (15-16 inliers each on the mixed collection) that make one connected component of
    several places.

    Parameters
    ----------
    node_a, node_b : (E,) int
        Edges between nodes ``0 .. n_nodes - 1``.
    weight : (E,) int
        Inliers of each edge.
    n_nodes : int
    min_bridge : int
        Inliers a photo needs into a part to join it (``abs_pose_min_num_inliers``).

    Returns
    -------
    (n_nodes,) int64
        Part label of each node, ``0 .. P-1`` (numbered by each part's smallest node).
    """
    from scipy import sparse
    from scipy.sparse.csgraph import connected_components

    a = np.asarray(node_a, np.int64)
    b = np.asarray(node_b, np.int64)
    w = np.asarray(weight, np.int64)
    label = np.arange(n_nodes, dtype=np.int64)
    while True:
        la, lb = label[a], label[b]
        cross = la != lb
        if not cross.any():
            break
        # inliers of each (node, other part), over both directions of every crossing edge
        node = np.r_[a[cross], b[cross]]
        other = np.r_[lb[cross], la[cross]]
        key, inv = np.unique(node * n_nodes + other, return_inverse=True)
        total = np.bincount(inv.ravel(), weights=np.r_[w[cross], w[cross]])
        join = total >= min_bridge
        if not join.any():
            break
        ja, jb = label[key[join] // n_nodes], key[join] % n_nodes
        merge = sparse.coo_matrix((np.ones(len(ja)), (ja, jb)), shape=(n_nodes, n_nodes))
        _, comp = connected_components(merge, directed=False)
        label = comp[label].astype(np.int64)
    # number parts by their smallest node (stable across runs)
    first = np.full(label.max() + 1 if n_nodes else 0, n_nodes, np.int64)
    np.minimum.at(first, label, np.arange(n_nodes))
    used = np.unique(label)
    rank = np.zeros(len(first), np.int64)
    rank[used[np.argsort(first[used], kind="stable")]] = np.arange(len(used))
    return rank[label]


def stable_component_ids(image_id: np.ndarray, component_id: np.ndarray, old_image_id: np.ndarray,
                         old_component_id: np.ndarray) -> dict:
    """Carry stored component ids over to freshly found components (a rerun on a grown graph).

    A fresh component with exactly the photos of a stored one is *unchanged* and keeps its
    id. Every other (changed) component, in fresh order (largest first), takes the id of the
    stored component it shares most photos with, when no other component took it yet (a
    place that gained photos, or that two places merged into, stays the place it was); a
    component sharing no photo with an unclaimed stored one gets a new id after every id
    used so far.

    Parameters
    ----------
    image_id, component_id : (N,) int
        Fresh components (:func:`find_components`), ids ``0 .. C-1``.
    old_image_id, old_component_id : (M,) int
        The stored ones.

    Returns
    -------
    dict
        ``new_id`` (C,) int64 -- the id of each fresh component; ``unchanged`` (C,) bool;
        ``overlaps`` -- list of C sorted (k,) int64 arrays: the stored components sharing
        photos with each.
    """
    image_id = np.asarray(image_id, np.int64)
    component_id = np.asarray(component_id, np.int64)
    old_image_id = np.asarray(old_image_id, np.int64)
    old_component_id = np.asarray(old_component_id, np.int64)
    n_c = int(component_id.max()) + 1 if len(component_id) else 0
    o = np.argsort(old_image_id)
    oi, oc = old_image_id[o], old_component_id[o]
    old_of = np.full(len(image_id), -1, np.int64)
    if len(oi):
        pos = np.minimum(np.searchsorted(oi, image_id), len(oi) - 1)
        hit = oi[pos] == image_id
        old_of[hit] = oc[pos[hit]]
    old_size = dict(zip(*(x.tolist() for x in np.unique(old_component_id, return_counts=True)), strict=True))
    new_id = np.full(n_c, -1, np.int64)
    unchanged = np.zeros(n_c, bool)
    overlaps: list[np.ndarray] = []
    counts: list[tuple[np.ndarray, np.ndarray]] = []
    order = np.argsort(component_id, kind="stable")
    bounds = np.searchsorted(component_id[order], np.arange(n_c + 1))
    for c in range(n_c):
        olds = old_of[order[bounds[c]:bounds[c + 1]]]
        known = olds[olds >= 0]
        u, k = np.unique(known, return_counts=True)
        overlaps.append(u.astype(np.int64))
        counts.append((u, k))
        if len(u) == 1 and len(known) == len(olds) and old_size.get(int(u[0])) == len(olds):
            new_id[c] = int(u[0])
            unchanged[c] = True
    taken = set(new_id[unchanged].tolist())
    next_id = max([*old_size.keys(), -1]) + 1
    for c in range(n_c):
        if unchanged[c]:
            continue
        u, k = counts[c]
        for j in np.lexsort((u, -k)):
            if int(u[j]) not in taken:
                new_id[c] = int(u[j])
                break
        if new_id[c] < 0:
            new_id[c] = next_id
            next_id += 1
        taken.add(int(new_id[c]))
    return {"new_id": new_id, "unchanged": unchanged, "overlaps": overlaps}
