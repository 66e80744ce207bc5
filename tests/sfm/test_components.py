"""The image graph's components and the split where mapping cannot cross."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sfm.components import find_components, image_graph, split_unbridgeable


def _two_places(bridge_weights):
    """Two triangles (photos 0-2 and 10-12, 100 inliers per edge) and bridges 2 -> 10..."""
    a = [0, 1, 0, 10, 11, 10]
    b = [1, 2, 2, 11, 12, 12]
    w = [100] * 6
    for k, bw in enumerate(bridge_weights):
        a.append(2)
        b.append(10 + k)
        w.append(bw)
    return image_graph(np.array([0, 1, 2, 10, 11, 12, 20]), np.array(a), np.array(b), np.array(w))


def test_one_weak_bridge_splits_two_places():
    g = _two_places([16])
    whole = find_components(g, 3)
    assert whole["n_images"].tolist() == [6, 1]
    split = find_components(g, 3, min_bridge=20)
    assert split["n_images"].tolist() == [3, 3, 1]
    assert split["is_place"].tolist() == [True, True, False]
    got = dict(zip(split["image_id"].tolist(), split["component_id"].tolist(), strict=True))
    assert got[0] == got[1] == got[2] == 0 and got[10] == got[11] == got[12] == 1 and got[20] == 2
    # both parts lie in the first connected component; the bridge is no part's edge
    assert split["graph_component_id"].tolist() == [0, 0, 1]
    assert split["n_edges"].tolist() == [3, 3, 0]


def test_bridge_a_photo_can_register_across_is_kept():
    # one edge of 25 inliers, or two of 12 from the same photo (24 >= 20): photo 2 could
    # be registered into the other place's model, so mapping them apart could lose a model
    assert find_components(_two_places([25]), 3, min_bridge=20)["n_images"].tolist() == [6, 1]
    assert find_components(_two_places([12, 12]), 3, min_bridge=20)["n_images"].tolist() == [6, 1]
    # ...but two weak edges from different photos do not add up
    g = _two_places([12])
    g.add_edge(1, 11, weight=12)
    assert find_components(g, 3, min_bridge=20)["n_images"].tolist() == [3, 3, 1]


def test_chain_of_strong_edges_stays_one_part():
    # a street walk: consecutive photos share 40 inliers, nothing else
    n = 12
    g = image_graph(np.arange(n), np.arange(n - 1), np.arange(1, n), np.full(n - 1, 40))
    assert find_components(g, 3, min_bridge=20)["n_images"].tolist() == [n]


def test_parts_grow_until_no_photo_can_cross():
    # photo 3 has 15 inliers to 1 and 10 to 2: 25 into the part {0, 1, 2} -> joins it
    a = np.array([0, 1, 3, 3])
    b = np.array([1, 2, 1, 2])
    w = np.array([50, 50, 15, 10])
    assert split_unbridgeable(a, b, w, 4, 20).tolist() == [0, 0, 0, 0]
    assert split_unbridgeable(a, b, w, 4, 26).tolist() == [0, 0, 0, 1]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 14), st.integers(0, 14), st.integers(15, 60)), max_size=40),
       st.integers(16, 50))
def test_split_is_a_fixpoint(edges, min_bridge):
    """No photo has min_bridge inliers into another part; every part is connected."""
    edges = [(a, b, w) for a, b, w in edges if a != b]
    n = 15
    a = np.array([e[0] for e in edges], np.int64)
    b = np.array([e[1] for e in edges], np.int64)
    w = np.array([e[2] for e in edges], np.int64)
    lab = split_unbridgeable(a, b, w, n, min_bridge)
    into = {}
    for x, y, ww in zip(a.tolist(), b.tolist(), w.tolist(), strict=True):
        if lab[x] != lab[y]:
            into[(x, lab[y])] = into.get((x, lab[y]), 0) + ww
            into[(y, lab[x])] = into.get((y, lab[x]), 0) + ww
    assert all(v < min_bridge for v in into.values())
    import networkx as nx

    g = nx.Graph()
    g.add_nodes_from(range(n))
    g.add_edges_from(zip(a.tolist(), b.tolist(), strict=True))
    for p in np.unique(lab):
        assert nx.is_connected(g.subgraph(np.nonzero(lab == p)[0].tolist()))
    # labels are 0..P-1, numbered by each part's smallest node
    firsts = [int(np.nonzero(lab == p)[0].min()) for p in range(lab.max() + 1)]
    assert firsts == sorted(firsts)


def test_empty_graph():
    assert split_unbridgeable(np.zeros(0, int), np.zeros(0, int), np.zeros(0, int), 3, 20).tolist() == [0, 1, 2]
    g = image_graph(np.array([4, 5]), np.zeros(0, int), np.zeros(0, int), np.zeros(0, int))
    c = find_components(g, 3, min_bridge=20)
    assert c["n_images"].tolist() == [1, 1] and not c["is_place"].any()


@pytest.mark.parametrize("min_bridge", [None, 20])
def test_components_cover_every_image_once(min_bridge):
    c = find_components(_two_places([16]), 3, min_bridge)
    assert sorted(c["image_id"].tolist()) == [0, 1, 2, 10, 11, 12, 20]
    assert c["n_images"].sum() == 7


def test_stable_ids_keep_unchanged_and_grown_places():
    from sfm.components import stable_component_ids

    # stored: place 0 = {1, 2, 3}, place 1 = {4, 5}, lone photo 2 = {6}, place 3 = {7, 8}
    old_img, old_cid = np.array([1, 2, 3, 4, 5, 6, 7, 8]), np.array([0, 0, 0, 1, 1, 2, 3, 3])
    # fresh: {1, 2, 3, 9} (photo 9 joined place 0) is now largest; {4, 5, 7, 8} (places 1 and 3
    # merged), {6} unchanged, {10} a new lone photo
    img = np.array([4, 5, 7, 8, 1, 2, 3, 9, 6, 10])
    cid = np.array([0, 0, 0, 0, 1, 1, 1, 1, 2, 3])
    got = stable_component_ids(img, cid, old_img, old_cid)
    assert got["unchanged"].tolist() == [False, False, True, False]
    # the merged place takes the lower id of the two it joined (equal overlap), the grown
    # place keeps its own, the new lone photo gets an id no stored component had
    assert got["new_id"].tolist() == [1, 0, 2, 4]
    assert [o.tolist() for o in got["overlaps"]] == [[1, 3], [0], [2], []]
    same = stable_component_ids(old_img, old_cid, old_img, old_cid)
    assert same["unchanged"].all() and same["new_id"].tolist() == [0, 1, 2, 3]
