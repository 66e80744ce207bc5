"""Photo pop-up: regions, the boosted trees as arrays, the classifier against a baseline on
held-out synthetic worlds, and the fold's geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.ndimage import label as cc_label
from threadpoolctl import threadpool_limits

from placemine.popup import labelled_collection, read_labels, read_rgb, region_training_rows
from placemine.synth import build_scene, look_at, render_view, texture_detail
from sfm.popup import (
    GROUND,
    SKY,
    VERTICAL,
    FoldError,
    PopupConfig,
    contact_rows,
    fold,
    label_photo,
    load_model,
    shares,
)
from sfm.popup_model import DEFAULT_MODEL, GeometricClassifier
from sfm.regions import FEATURE_NAMES, region_features, slic


def test_slic_regions_cover_the_image_each_connected():
    rng = np.random.default_rng(0)
    img = np.zeros((90, 120, 3), np.uint8)
    img[:40] = (60, 120, 220)
    img[40:] = (120, 100, 80)
    img = np.clip(img + rng.normal(0, 6, img.shape), 0, 255).astype(np.uint8)
    reg = slic(img, region_px=10, compactness=PopupConfig().compactness)
    R = int(reg.max()) + 1
    assert set(np.unique(reg).tolist()) == set(range(R)) and 40 <= R <= 200
    for r in range(R):
        assert cc_label(reg == r)[1] == 1
    # The colour edge at row 40 is a region boundary: no region straddles it by much.
    top = np.bincount(reg[:40].ravel(), minlength=R)
    bottom = np.bincount(reg[40:].ravel(), minlength=R)
    assert (np.minimum(top, bottom) <= 12).all()
    F = region_features(img, reg)
    assert F.shape == (R, len(FEATURE_NAMES)) and np.isfinite(F).all()


def test_trees_as_arrays_predict_what_scikit_learn_predicts(tmp_path):
    from sklearn.ensemble import HistGradientBoostingClassifier

    rng = np.random.default_rng(1)
    X = rng.normal(size=(600, 5))
    y = np.digitize(X[:, 0] + 0.5 * X[:, 1] ** 2, [-0.3, 0.8])
    with threadpool_limits(1):  # OpenMP threads only wait on each other on a busy machine
        m = GeometricClassifier(max_iter=20, learning_rate=0.1, max_leaf_nodes=7, l2_regularization=1.0, seed=0)
        assert m.fit(X, y) is m
        ref = HistGradientBoostingClassifier(max_iter=20, max_leaf_nodes=7, l2_regularization=1.0,
                                             early_stopping=False, random_state=0).fit(X, y)
    np.testing.assert_allclose(m.predict_proba(X), ref.predict_proba(X), atol=1e-9)
    m.save(tmp_path / "m.npz", note="test")
    with np.load(tmp_path / "m.npz", allow_pickle=False) as z:  # numbers only: no pickle
        assert "feature_" in z.files
    m2 = GeometricClassifier.load(tmp_path / "m.npz")
    np.testing.assert_array_equal(m2.predict(X), m.predict(X))
    assert m2.meta_["note"] == "test"
    with pytest.raises(ValueError, match="features"):
        m.predict_proba(X[:, :4])


def _rows(tmp, seed):
    from placemine.synth import SynthConfig

    pairs = labelled_collection(tmp / f"s{seed}", SynthConfig(places=3, per_place=2, regions=3, width=320,
                                                              height=240, seed=seed), workers=1)
    out = [region_training_rows(read_rgb(p), read_labels(lab)) for p, lab in pairs]
    return pairs, out


@pytest.fixture(scope="module")
def held_out(tmp_path_factory):
    """6 photos of a world no model saw (seed 1500), with their true labels."""
    pairs, _ = _rows(tmp_path_factory.mktemp("popup_heldout"), 1500)
    return [(read_rgb(p), read_labels(lab)) for p, lab in pairs]


def test_classifier_fitted_on_two_worlds_beats_the_majority_class_on_a_third(tmp_path, held_out):
    Xs, ys, ws = [], [], []
    for seed in (11, 12):
        for X, y, w in _rows(tmp_path, seed)[1]:
            Xs.append(X)
            ys.append(y)
            ws.append(w)
    with threadpool_limits(1):
        m = GeometricClassifier(max_iter=40, learning_rate=0.1, max_leaf_nodes=15, l2_regularization=1.0,
                                seed=0).fit(np.concatenate(Xs), np.concatenate(ys), np.concatenate(ws))
    pred = np.concatenate([label_photo(rgb, m).ravel() for rgb, _ in held_out])
    truth = np.concatenate([t.ravel() for _, t in held_out])
    acc = float((pred == truth).mean())
    majority = float(np.bincount(truth, minlength=3).max() / len(truth))
    assert acc >= 0.85 and acc >= majority + 0.08, (acc, majority)


@pytest.mark.skipif(not DEFAULT_MODEL.is_file(), reason="no shipped model")
def test_shipped_model_labels_a_held_out_world(held_out):
    m = load_model()
    pred = np.concatenate([label_photo(rgb, m).ravel() for rgb, _ in held_out])
    truth = np.concatenate([t.ravel() for _, t in held_out])
    assert float((pred == truth).mean()) >= 0.9
    for k in (GROUND, VERTICAL, SKY):  # every class found where it is
        assert (pred[truth == k] == k).mean() >= 0.7


def _street_labels(h=120, w=160):
    lab = np.full((h, w), SKY, np.uint8)
    lab[30:, :] = VERTICAL
    rows = 80 + (np.abs(np.arange(w) - 80) * 0.25).astype(int)  # a V-shaped contact (two facades)
    for x in range(w):
        lab[rows[x]:, x] = GROUND
    return lab


def test_mesh_is_valid_ground_flat_billboards_vertical():
    lab = _street_labels()
    m = fold(lab, focal_px=150.0)
    V, F = m.vertices, m.faces
    assert F.min() >= 0 and F.max() < len(V) and len(F) == len(m.face_class)
    assert m.uv.shape == (len(V), 2)
    g = F[m.face_class == GROUND]
    v = F[m.face_class == VERTICAL]
    assert len(g) and len(v) and len(m.fold_lines) >= 2
    assert np.abs(V[np.unique(g), 1]).max() < 1e-9  # the ground is y = 0
    a, b, c = V[v[:, 0]], V[v[:, 1]], V[v[:, 2]]
    n = np.cross(b - a, c - a)
    nn = np.linalg.norm(n, axis=1)
    assert (nn > 0).all()
    assert np.abs(n[:, 1] / nn).max() < 1e-6  # billboards: normals horizontal
    assert V[np.unique(v), 1].min() >= 0 and V[np.unique(v), 1].min() < 0.05  # standing on the ground
    # Faces point at the camera (counter-clockwise seen from it).
    cam = np.array([0.0, 1.6, 0.0])
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    facing = (np.cross(b - a, c - a) * (cam - a)).sum(1)
    assert (facing > 0).mean() > 0.99


def test_fold_recovers_the_ground_of_a_pitched_synthetic_camera():
    w, h, f = 320, 240, 300.0
    sc = build_scene(2, 2, 0, texture_detail(w))
    tgt = sc.viewpoints[0]["target"]
    C = np.array(sc.viewpoints[0]["center"])
    C[2] = 3.0
    R, t = look_at(C, tgt + np.array([0, 0, 4.0]), 0.0)  # looking up: horizon below the centre
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    lab = np.empty((h, w), np.uint8)
    render_view(sc, (K, R, t), (w, h), labels_out=lab)
    fwd = R[2].copy()
    fwd[2] = 0
    x = K @ (R @ (fwd / np.linalg.norm(fwd)))
    horizon = x[1] / x[2]
    assert horizon > h / 2 + 5  # the camera is pitched up
    m = fold(lab, f, PopupConfig(camera_height_m=3.0, max_distance_m=60.0), horizon_row_px=horizon)
    gv = np.unique(m.faces[m.face_class == GROUND])
    assert len(gv) > 100
    # The true ground point of each ground vertex's pixel, and its distance from the camera's foot.
    uv = m.uv[gv]
    d = (np.column_stack([uv, np.ones(len(uv))]) @ np.linalg.inv(K).T) @ R  # world rays
    ok = d[:, 2] < -1e-3
    s = -C[2] / d[ok, 2]
    true_dist = np.hypot(s * d[ok, 0], s * d[ok, 1])
    got = np.hypot(m.vertices[gv][ok, 0], m.vertices[gv][ok, 2])
    rel = np.abs(got - true_dist) / true_dist
    assert np.median(rel) < 0.01 and np.percentile(rel, 95) < 0.03


def test_no_ground_is_refused_and_contacts_need_vertical_above_ground():
    lab = np.full((60, 80), VERTICAL, np.uint8)
    lab[:20] = SKY
    with pytest.raises(FoldError, match="no ground"):
        fold(lab)
    assert np.isnan(contact_rows(lab)).all()
    lab[50:, :40] = GROUND
    cr = contact_rows(lab)
    assert (cr[:40] == 50).all() and np.isnan(cr[40:]).all()
    s = shares(lab)
    assert math.isclose(sum(s.values()), 1.0, abs_tol=1e-5) and s["ground"] == pytest.approx(400 / 4800, abs=1e-5)


@pytest.mark.skipif(not DEFAULT_MODEL.is_file(), reason="no shipped model")
def test_the_horizon_forbids_ground_above_it_and_sky_below_it(held_out):
    m = load_model()
    rgb, truth = next((r, t) for r, t in held_out if (t == GROUND).mean() > 0.05 and (t == SKY).mean() > 0.05)
    h = rgb.shape[0]
    free = label_photo(rgb, m)
    assert (free == GROUND).any() and (free == SKY).any()
    everything = PopupConfig(horizon_veto_max=1.0)
    high = label_photo(rgb, m, everything, horizon=np.array([0.0, 1.0, 100.0]))  # y = -100: all below it
    low = label_photo(rgb, m, everything, horizon=np.array([0.0, 1.0, -(h + 100.0)]))  # all above it
    assert not (high == SKY).any() and not (low == GROUND).any()
    # by default a horizon that would take away all the sky (or ground) is not believed
    assert (label_photo(rgb, m, horizon=np.array([0.0, 1.0, 100.0])) == free).all()
    # where it forbids nothing, nothing changes
    mid = -float(np.flatnonzero((truth == SKY).any(1)).max() + np.flatnonzero((truth == GROUND).any(1)).min()) / 2
    kept = label_photo(rgb, m, horizon=np.array([0.0, 1.0, mid]))
    assert (kept == free).mean() > 0.97
