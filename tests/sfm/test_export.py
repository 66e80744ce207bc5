"""Exports read back by the tool each is for: pycolmap (COLMAP models), plyfile (PLY), and the
NVM / Bundler formats parsed from their specifications and reprojected."""

from __future__ import annotations

import json

import numpy as np
import pycolmap
import pytest
from click.testing import CliRunner

from placemine.cli import cli
from sfm import colmap
from sfm.export import (
    export_bundler,
    export_colmap,
    export_nvm,
    export_ply_models,
    read_model_arrays,
    shared_camera_index,
    transform_arrays,
)
from sfm.match import MatchConfig, run_match
from sfm.reconstruct import ReconstructConfig, run_reconstruct
from sfm.tracks import run_tracks


def _build(tmp_path_factory):
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("sfm_conftest", Path(__file__).with_name("conftest.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    path = tmp_path_factory.mktemp("export") / "export.duckdb"
    store, gt = mod.build_store(path, n_places=2, n_images=7, n_points=250, seed=3)
    run_match(store, MatchConfig(), workers=1)
    run_tracks(store)
    # one camera for every photo of a size: the export must write it once per model
    run_reconstruct(store, ReconstructConfig(camera_sharing="single"))
    store.close()
    return gt, path


@pytest.fixture(scope="module")
def store_gt(tmp_path_factory):
    from index.store import Store

    gt, path = _build(tmp_path_factory)
    store = Store(path, read_only=True)
    yield store, gt, path
    store.close()


def _rid_ids(store, rid):
    return [int(r[0]) for r in store.con.execute(
        "SELECT image_id FROM image_poses WHERE reconstruction_id = ? ORDER BY image_id", [rid]).fetchall()]


def test_colmap_model_frame_shares_intrinsics(store_gt, tmp_path):
    store, _, _ = store_gt
    dirs = export_colmap(store, tmp_path / "m")
    assert len(dirs) == 2
    for rid, d in enumerate(dirs, 1):
        rec = pycolmap.Reconstruction(d)
        assert rec.num_reg_images() == len(_rid_ids(store, rid))
        assert rec.num_cameras() == 1          # shared intrinsics written once
        assert len({im.camera_id for im in rec.images.values()}) == 1
        stored = store.con.execute("SELECT mean_reproj_error_px FROM reconstructions WHERE reconstruction_id = ?",
                                   [rid]).fetchall()[0][0]
        assert abs(rec.compute_mean_reprojection_error() - stored) < 1e-3


def test_colmap_enu_frame_matches_gps(store_gt, tmp_path):
    store, gt, _ = store_gt
    dirs = export_colmap(store, tmp_path / "enu", frame="enu")
    for rid, d in enumerate(dirs, 1):
        rec = pycolmap.Reconstruction(d)
        ref = tuple(float(v) for v in (tmp_path / "enu" / str(rid) / "enu_reference.txt").read_text().split("\n")[1].split())
        by_name = dict(store.con.execute("SELECT path, image_id FROM images").fetchall())
        errs = []
        for im in rec.images.values():
            c = np.asarray(im.projection_center())
            lat, lon, alt = gt[by_name[im.name]]["lla"]
            truth = colmap.geodetic_to_enu(np.array([lat]), np.array([lon]), np.array([alt]), ref)[0]
            errs.append(np.linalg.norm(c - truth))
        assert np.median(errs) < 1.0       # metres: the model is in ENU, not its own frame
        # the same cameras see the same points: reprojection is unchanged by the similarity
        stored = store.con.execute("SELECT mean_reproj_error_px FROM reconstructions WHERE reconstruction_id = ?",
                                   [rid]).fetchall()[0][0]
        assert abs(rec.compute_mean_reprojection_error() - stored) < 1e-3


def test_transform_arrays_keeps_projections():
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(20, 3)) + [0, 0, 6]
    q = np.array([0.9, 0.1, -0.2, 0.3])
    q /= np.linalg.norm(q)
    cfw = np.array([[*q, 0.3, -0.1, 0.5]])
    from scipy.spatial.transform import Rotation

    r = Rotation.from_euler("xyz", [10, -30, 70], degrees=True).as_matrix()
    xyz2, cfw2 = transform_arrays(xyz, cfw, 3.5, r, np.array([10.0, -4.0, 2.0]))

    def project(x, c):
        rc = Rotation.from_quat([c[1], c[2], c[3], c[0]]).as_matrix()
        p = x @ rc.T + c[4:]
        return p[:, :2] / p[:, 2:]

    assert np.allclose(project(xyz, cfw[0]), project(xyz2, cfw2[0]), atol=1e-9)


def test_shared_camera_index():
    p = [np.array([500.0, 320, 240, 0.01]), np.array([500.0, 320, 240, 0.01]), np.array([510.0, 320, 240, 0.0])]
    assert shared_camera_index(["SIMPLE_RADIAL"] * 3, np.array([640] * 3), np.array([480] * 3), p).tolist() == [0, 0, 1]


def test_ply_per_model_read_by_plyfile(store_gt, tmp_path):
    from plyfile import PlyData

    store, _, _ = store_gt
    files = export_ply_models(store, tmp_path / "ply")
    assert [f.rsplit("/", 1)[1] for f in files] == ["1.ply", "2.ply"]
    for rid, f in enumerate(files, 1):
        v = PlyData.read(f)["vertex"].data
        n_pts = store.con.execute("SELECT count(*) FROM points3d WHERE reconstruction_id = ?", [rid]).fetchall()[0][0]
        n_cam = len(_rid_ids(store, rid))
        assert len(v) == n_pts + n_cam and int(v["camera"].sum()) == n_cam
        cams = v[v["camera"] == 1]
        assert (cams["red"] == 255).all() and (cams["green"] == 0).all()
        stored = store.query_df("SELECT cx, cy, cz FROM image_poses WHERE reconstruction_id = ? ORDER BY image_id",
                                [rid])
        assert np.allclose(np.column_stack([cams["x"], cams["y"], cams["z"]]),
                           np.column_stack([stored["cx"], stored["cy"], stored["cz"]]), atol=1e-9)
        pts = store.query_df("SELECT r, g, b FROM points3d WHERE reconstruction_id = ? ORDER BY point3d_id", [rid])
        assert (v[v["camera"] == 0]["red"] == pts["r"]).all()


def _parse_nvm(path):
    tok = open(path).read().split()
    assert tok[0] == "NVM_V3"
    i = 1
    n_cam = int(tok[i])
    i += 1
    cams = []
    for _ in range(n_cam):
        name = tok[i]
        f, qw, qx, qy, qz, cx, cy, cz, k, zero = map(float, tok[i + 1:i + 11])
        cams.append({"name": name, "f": f, "q": np.array([qw, qx, qy, qz]), "c": np.array([cx, cy, cz]), "k": k})
        i += 11
    n_pts = int(tok[i])
    i += 1
    pts = []
    for _ in range(n_pts):
        xyz = np.array(list(map(float, tok[i:i + 3])))
        n = int(tok[i + 6])
        i += 7
        obs = []
        for _ in range(n):
            obs.append((int(tok[i]), int(tok[i + 1]), float(tok[i + 2]), float(tok[i + 3])))
            i += 4
        pts.append((xyz, obs))
    return cams, pts


def _rot(q):
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()


def test_nvm_reprojects(store_gt, tmp_path):
    store, _, _ = store_gt
    files = export_nvm(store, tmp_path / "nvm")
    cams, pts = _parse_nvm(files[0])
    m = read_model_arrays(store, 1)
    assert [c["name"] for c in cams] == m.names and len(pts) == len(m.xyz)
    errs = []
    for xyz, obs in pts:
        for ci, _f, mx, my in obs:
            c = cams[ci]
            p = _rot(c["q"]) @ (xyz - c["c"])
            proj = c["f"] * p[:2] / p[2]
            # NVM: the measurement, undistorted by (1 + k r^2) with r in focal units, is the pinhole projection
            r2 = (mx * mx + my * my) / c["f"] ** 2
            errs.append(np.hypot(*(proj - np.array([mx, my]) * (1 + c["k"] * r2))))
    assert np.median(errs) < 0.5 and np.percentile(errs, 95) < 2.0


def test_bundler_reprojects(store_gt, tmp_path):
    store, _, _ = store_gt
    files = export_bundler(store, tmp_path / "b")
    tok = open(files[0]).read().split("\n", 1)[1].split()
    assert open(files[0]).readline().startswith("# Bundle file v0.3")
    n_cam, n_pts = int(tok[0]), int(tok[1])
    vals = tok[2:]
    i, cams = 0, []
    for _ in range(n_cam):
        f, k1, k2 = map(float, vals[i:i + 3])
        r = np.array(list(map(float, vals[i + 3:i + 12]))).reshape(3, 3)
        t = np.array(list(map(float, vals[i + 12:i + 15])))
        cams.append((f, k1, k2, r, t))
        i += 15
    names = (tmp_path / "b" / "1" / "list.txt").read_text().split("\n")[:-1]
    assert names == read_model_arrays(store, 1).names and len(cams) == len(names)
    errs = []
    for _ in range(n_pts):
        xyz = np.array(list(map(float, vals[i:i + 3])))
        n = int(vals[i + 6])
        i += 7
        for _ in range(n):
            ci, mx, my = int(vals[i]), float(vals[i + 2]), float(vals[i + 3])
            i += 4
            f, k1, k2, r, t = cams[ci]
            p = r @ xyz + t
            q = -p[:2] / p[2]                      # Bundler's camera looks down -z
            n2 = q @ q
            proj = f * (1 + k1 * n2 + k2 * n2 * n2) * q
            errs.append(np.hypot(*(proj - [mx, my])))  # x right, y up, from the principal point
    assert np.median(errs) < 0.5 and np.percentile(errs, 95) < 2.0


def test_cli_export_options_combine(store_gt, tmp_path):
    _, _, path = store_gt
    r = CliRunner().invoke(cli, ["export", "--db", str(path), "--colmap", str(tmp_path / "c"), "--frame", "enu",
                                 "--ply", str(tmp_path / "p"), "--nvm", str(tmp_path / "n"), "--bundler",
                                 str(tmp_path / "b"), "--geojson", str(tmp_path / "g.geojson"),
                                 "--reconstruction", "2", "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    assert [len(out[k]) for k in ("colmap", "ply", "nvm", "bundler")] == [1, 1, 1, 1]
    assert out["colmap"][0].endswith("/2") and pycolmap.Reconstruction(out["colmap"][0]).num_reg_images() == 7
    assert json.loads((tmp_path / "g.geojson").read_text())["type"] == "FeatureCollection"
    r = CliRunner().invoke(cli, ["export", "--db", str(path), "--ply", str(tmp_path / "x.ply")])
    assert r.exit_code != 0 and "folder" in r.output
