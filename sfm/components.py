"""The image graph and its connected components (the places of a collection).

Nodes are images, edges the verified pairs weighted by their track-consistent inlier count.
A connected component of at least ``min_images`` photos is a *place* and gets reconstructed;
smaller ones (and isolated photos) are recorded as unregistered.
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


def find_components(g: nx.Graph, min_images: int = 3) -> dict:
    """Connected components, largest first (ties by smallest image id: ids are stable).

    Returns
    -------
    dict
        ``image_id``, ``component_id`` (N,) int64 for every node; ``n_images``, ``n_edges``
        (C,) int64 and ``is_place`` (C,) bool per component id ``0..C-1``.
    """
    comps = [sorted(c) for c in nx.connected_components(g)]
    comps.sort(key=lambda c: (-len(c), c[0]))
    img, cid, n_img, n_edge = [], [], [], []
    for k, c in enumerate(comps):
        img.extend(c)
        cid.extend([k] * len(c))
        n_img.append(len(c))
        n_edge.append(g.subgraph(c).number_of_edges())
    n_img_a = np.asarray(n_img, np.int64)
    return {"image_id": np.asarray(img, np.int64), "component_id": np.asarray(cid, np.int64),
            "n_images": n_img_a, "n_edges": np.asarray(n_edge, np.int64),
            "is_place": n_img_a >= min_images}
