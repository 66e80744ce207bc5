"""`placemine export --geojson`: valid GeoJSON (checked by the geojson package) with every
photo position, its source and place, and the models' footprints."""

from __future__ import annotations

import json

import geojson
import numpy as np
from click.testing import CliRunner

from index.store import Store
from placemine.cli import cli
from placemine.explore.demo import ground_truth
from placemine.explore.geojson import footprint_lonlat


def _load(explore_db, tmp_path):
    out = tmp_path / "c.geojson"
    r = CliRunner().invoke(cli, ["export", "--db", str(explore_db), "--geojson", str(out), "--json"])
    assert r.exit_code == 0, r.output
    return json.loads(r.output), out


def test_geojson_is_valid_and_complete(explore_db, tmp_path):
    counts, out = _load(explore_db, tmp_path)
    fc = geojson.loads(out.read_text())
    assert fc.is_valid, fc.errors()
    assert all(f.is_valid for f in fc["features"])
    with Store(explore_db, read_only=True) as store:
        n_gps = store.con.execute("SELECT count(*) FROM images WHERE lat_deg IS NOT NULL").fetchall()[0][0]
        n_pose = store.con.execute("SELECT count(DISTINCT image_id) FROM image_poses WHERE lat_deg IS NOT NULL"
                                   ).fetchall()[0][0]
        n_img = store.count("images")
        n_geo_models = store.con.execute("SELECT count(*) FROM reconstructions WHERE geo_scale IS NOT NULL"
                                         ).fetchall()[0][0]
        known = {r[0] for r in store.con.execute(
            "SELECT image_id FROM images WHERE lat_deg IS NOT NULL UNION "
            "SELECT image_id FROM image_poses WHERE lat_deg IS NOT NULL").fetchall()}
    feats = fc["features"]
    by_src: dict[str, list] = {}
    for f in feats:
        by_src.setdefault(f["properties"].get("source", "footprint"), []).append(f)
    assert len(by_src["exif"]) == n_gps and len(by_src["pose"]) == n_pose
    assert n_gps < n_img                                   # some photos have no GPS ...
    knn = by_src.get("knn", [])
    assert {f["properties"]["image_id"] for f in knn} == set(range(1, n_img + 1)) - known  # ... kNN locates the rest
    assert all(0 < f["properties"]["confidence"] <= 1 for f in knn)
    assert len(by_src["footprint"]) == n_geo_models
    for f in feats:
        p = f["properties"]
        if "source" in p:
            assert isinstance(p["path"], str) and "place" in p
            lon, lat = f["geometry"]["coordinates"]
            assert -180 <= lon <= 180 and -90 <= lat <= 90
    assert counts["geojson_features"]["exif"] == n_gps


def test_positions_agree_with_ground_truth(explore_db, tmp_path):
    _, out = _load(explore_db, tmp_path)
    gt = ground_truth(explore_db)["photos"]
    from geoloc.geo import haversine_km

    fc = json.loads(out.read_text())
    errs = []
    for f in fc["features"]:
        p = f["properties"]
        if p.get("source") == "pose" and p["path"] in gt:
            lon, lat = f["geometry"]["coordinates"]
            t = gt[p["path"]]
            errs.append(float(haversine_km(lat, lon, t["lat_deg"], t["lon_deg"])) * 1000)
    assert errs and np.median(errs) < 10.0      # metres: a geo-registered pose is where the photo was taken
    # footprints hold their model's camera positions
    polys = [f for f in fc["features"] if f["geometry"]["type"] == "Polygon"]
    ring = np.array(polys[0]["geometry"]["coordinates"][0])
    assert (ring[0] == ring[-1]).all()
    x, y = ring[:-1, 0], ring[:-1, 1]
    assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0   # counter-clockwise (RFC 7946)


def test_footprint_of_a_square():
    xy = np.array([[0, 0], [100, 0], [100, 100], [0, 100], [50, 50]], float)
    ring = footprint_lonlat(xy, (45.0, 7.0, 0.0), trim_fraction=0)
    assert ring.shape == (5, 2) and (ring[0] == ring[-1]).all()
    assert np.isclose(ring[:, 0].max() - ring[:, 0].min(), 100 / (111_320 * np.cos(np.radians(45))), rtol=0.01)
    assert footprint_lonlat(np.array([[0, 0], [1, 1]], float), (45.0, 7.0, 0.0)) is None
