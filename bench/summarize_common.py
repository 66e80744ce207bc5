"""Scoring a summarized synthetic collection against its ground truth (bench/summarize_*.py)."""

from __future__ import annotations

from collections import Counter, defaultdict

import numpy as np
from sklearn.metrics import adjusted_rand_score

from index.store import Store


def evaluate(store: Store, gt_photos: dict, min_share: float = 0.10) -> dict:
    """View-cluster ARI, canonical-view coverage, geo-cluster purity and tags per place.

    Parameters
    ----------
    store : a summarized store of a synthetic collection indexed from its OUT folder (paths =
        ground-truth keys) or from OUT/images.
    gt_photos : ``ground_truth.json["photos"]``
    min_share : a viewpoint with at least this share of its place's photos must get a view.
    """
    paths = dict(store.con.execute("SELECT image_id, path FROM images").fetchall())

    def gt_of(iid):
        p = paths[iid]
        return gt_photos.get(p) or gt_photos.get(f"images/{p}")

    vc = {r[0]: (r[1], r[2]) for r in store.con.execute(
        "SELECT image_id, component_id, canonical_image_id FROM view_clusters").fetchall()}
    canon = [r[0] for r in store.con.execute("SELECT image_id FROM canonical_views").fetchall()]
    canon_vp = {(gt_of(i)["place"], gt_of(i)["viewpoint"]) for i in canon if gt_of(i)["place"]}
    by_place = defaultdict(list)
    for iid in paths:
        g = gt_of(iid)
        if g and g["place"] is not None:
            by_place[g["place"]].append(iid)
    per = {}
    for place, ids in sorted(by_place.items()):
        truth = [gt_of(i)["viewpoint"] for i in ids]
        pred = [vc.get(i, (-1, -i)) for i in ids]  # a photo in no place is its own cluster
        pred_lab = [hash(p) for p in pred]
        share = Counter(truth)
        big = [v for v, c in share.items() if c >= min_share * len(ids)]
        covered = [v for v in big if (place, v) in canon_vp]
        comps = Counter(vc[i][0] for i in ids if i in vc)
        per[place] = {"photos": len(ids), "in_places": sum(1 for i in ids if i in vc),
                      "components": len(comps), "ari": float(adjusted_rand_score(truth, pred_lab)),
                      "viewpoints": dict(sorted(share.items())), "big_viewpoints": len(big),
                      "covered": len(covered), "all_covered": len(covered) == len(big),
                      "canonical_views": sum(1 for i in canon if i in set(ids))}
    # components mixing places
    comp_places = defaultdict(Counter)
    for iid, (c, _) in vc.items():
        g = gt_of(iid)
        comp_places[c][g["place"] if g else None] += 1
    mixing = [c for c, cnt in comp_places.items() if len([p for p in cnt if p is not None]) > 1]
    # geo purity
    purity = {}
    for scale, key in (("landmark", "place"), ("city", "region")):
        rows = store.con.execute("SELECT image_id, cluster_id FROM image_geo_clusters WHERE scale = ?",
                                 [scale]).fetchall()
        cl = defaultdict(Counter)
        n = 0
        for iid, c in rows:
            g = gt_of(iid)
            if g and g["place"] is not None:
                cl[c][g[key]] += 1
                n += 1
        purity[scale] = {"photos": n, "clusters": len(cl),
                         "purity": (sum(max(v.values()) for v in cl.values()) / n) if n else None}
    # tags: the place's first tag is its name
    named = 0
    ps = store.con.execute("SELECT component_id, tags FROM place_summaries").fetchall()
    for c, tags in ps:
        major = comp_places[c].most_common(1)[0][0]
        named += bool(tags) and tags[0] == major
    aris = [p["ari"] for p in per.values()]
    return {"places": per, "ari_median": float(np.median(aris)) if aris else None,
            "ari_min": float(np.min(aris)) if aris else None,
            "coverage": float(np.mean([p["all_covered"] for p in per.values()])) if per else None,
            "mixing_components": len(mixing), "geo_purity": purity,
            "summaries": len(ps), "named_by_top_tag": named}
