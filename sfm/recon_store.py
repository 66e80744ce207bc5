"""The reconstruct stage's tables: components, models, cameras, poses, points and observations.

:func:`run_reconstruct` (:mod:`sfm.reconstruct`) writes through these: the image graph's
components (kept stable across reruns), each finished component's models in one transaction,
and the models a rerun replaces deleted first; a stored model is read back here as the
mapper's starting point when new photos join a component.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from index.store import Store

RECON_TABLES = ("reconstructions", "cameras", "image_poses", "points3d", "observations")


def stored_model(store: Store, component_id: int, ids: np.ndarray):
    """The largest stored model among those this (changed) component replaces, when all its
    photos are in the component: the model to continue mapping from (or None)."""
    from sfm.export import read_model_arrays

    rep = store.con.execute("SELECT replaces FROM components WHERE component_id = ?", [component_id]).fetchall()
    if not rep or not rep[0][0]:
        return None
    rows = store.con.execute(
        "SELECT reconstruction_id FROM reconstructions WHERE component_id IN (SELECT unnest(?::INTEGER[])) "
        "ORDER BY n_images DESC, reconstruction_id", [list(rep[0][0])]).fetchall()
    for (rid,) in rows:
        posed = np.asarray(store.query_df("SELECT image_id FROM image_poses WHERE reconstruction_id = ?",
                                          [rid])["image_id"], np.int64)
        if len(posed) >= 2 and np.isin(posed, ids).all():
            return read_model_arrays(store, int(rid))
    return None


def write_components(store: Store, comp: dict, edges: dict, reset: bool, stable: dict | None = None) -> dict:
    """Store the components (in one transaction); returns what changed.

    ``reset``: every sfm output from components on is rebuilt, ids as found. Otherwise
    ``stable`` (:func:`sfm.components.stable_component_ids`) gives each fresh component its
    stored id: unchanged components keep their rows (status, models, unregistered photos),
    changed ones become ``pending`` with the stored components they replace, whose models stay
    until they are mapped again (:func:`_write_models` replaces them). Returns ``changed`` (ids
    of changed components) and ``unchanged`` (count).
    """
    img, cid = comp["image_id"], comp["component_id"]
    n_c = len(comp["n_images"])
    place = comp["is_place"][cid]
    linked = np.isin(img, np.concatenate([edges["image_id_a"], edges["image_id_b"]]))
    reason = np.where(linked, "small component", "no verified match")
    new_id = np.arange(n_c, dtype=np.int64) if stable is None else stable["new_id"]
    unchanged = np.zeros(n_c, bool) if stable is None else stable["unchanged"]
    status = ["pending" if p else "skipped" for p in comp["is_place"]]
    n_models = np.zeros(n_c, np.int64)
    replaces: list[list[int] | None] = [None] * n_c
    drop_models: set[int] = set()
    if stable is not None:
        rows = store.con.execute("SELECT component_id, status, n_models, replaces FROM components").fetchall()
        old = {int(r[0]): (r[1], int(r[2]), list(r[3] or [])) for r in rows}
        for c in range(n_c):
            if unchanged[c]:
                status[c], n_models[c], replaces[c] = old[int(new_id[c])][0], old[int(new_id[c])][1], \
                    old[int(new_id[c])][2] or None
                continue
            # the stored components it overlaps, and those they were still to replace
            rep: set[int] = set()
            for o in stable["overlaps"][c].tolist():
                rep.add(int(o))
                if o in old and old[o][0] != "done":
                    rep.update(old[o][2])
            if comp["is_place"][c]:
                replaces[c] = sorted(rep)
            else:
                drop_models.update(rep)  # its photos are no place any more: their models go now
    with store.transaction():
        if reset:
            for t in (*RECON_TABLES, "components", "image_components", "unregistered"):
                store.con.execute(f"DELETE FROM {t}")
        else:
            delete_models(store, sorted(drop_models))
            changed_imgs = img[~unchanged[cid]]
            store.con.execute("DELETE FROM unregistered WHERE image_id IN (SELECT unnest(?::INTEGER[]))",
                              [changed_imgs.astype(int).tolist()])
            store.con.execute("DELETE FROM components")
            store.con.execute("DELETE FROM image_components")
        store.insert_arrow("components", pa.table({
            "component_id": pa.array(new_id.astype(np.int32)),
            "n_images": pa.array(comp["n_images"].astype(np.int32)),
            "n_edges": pa.array(comp["n_edges"].astype(np.int32)),
            "is_place": pa.array(comp["is_place"]),
            "status": pa.array(status, pa.string()),
            "n_models": pa.array(n_models.astype(np.int32)),
            "graph_component_id": pa.array(comp["graph_component_id"].astype(np.int32)),
            "replaces": pa.array(replaces, pa.list_(pa.int32()))}))
        store.insert_arrow("image_components", {"image_id": pa.array(img.astype(np.int32)),
                                                "component_id": pa.array(new_id[cid].astype(np.int32))})
        fresh = ~place & ~unchanged[cid]
        store.insert_arrow("unregistered", {"image_id": pa.array(img[fresh].astype(np.int32)),
                                            "reason": reason[fresh].tolist()}, on_conflict="replace")
    return {"changed": new_id[~unchanged].tolist(), "unchanged": int(unchanged.sum())}


def delete_models(store: Store, component_ids: list[int]) -> list[tuple[int, int]]:
    """Delete the models of these components; returns their (reconstruction_id, n_images),
    largest first (inside the caller's transaction)."""
    if not component_ids:
        return []
    rows = store.con.execute(
        "SELECT reconstruction_id, n_images FROM reconstructions WHERE component_id IN "
        "(SELECT unnest(?::INTEGER[])) ORDER BY n_images DESC, reconstruction_id", [component_ids]).fetchall()
    rids = [int(r[0]) for r in rows]
    if rids:
        for t in RECON_TABLES:
            store.con.execute(f"DELETE FROM {t} WHERE reconstruction_id IN (SELECT unnest(?::INTEGER[]))", [rids])
    return [(int(r[0]), int(r[1])) for r in rows]
