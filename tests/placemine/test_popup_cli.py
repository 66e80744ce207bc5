"""`placemine popup PHOTO --out DIR --json`: the contract, the files, a photo with no ground."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from placemine.cli import main
from placemine.synth import SynthConfig, generate
from sfm.popup_model import DEFAULT_MODEL

pytestmark = pytest.mark.skipif(not DEFAULT_MODEL.is_file(), reason="no shipped pop-up model")


@pytest.fixture(scope="module")
def photo(tmp_path_factory):
    out = tmp_path_factory.mktemp("popup_cli")
    gt = generate(out, SynthConfig(places=1, per_place=1, regions=1, width=320, height=240, seed=21,
                                   labels=True), workers=1)
    rel = next(iter(gt["photos"]))
    return out / rel, out / gt["photos"][rel]["labels"]


def _run(capsys, *args) -> tuple[int, str, str]:
    try:
        main(list(args))
        code = 0
    except SystemExit as e:
        code = int(e.code or 0)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_json_contract_and_files(photo, tmp_path, capsys):
    from plyfile import PlyData

    src, truth = photo
    code, out, err = _run(capsys, "popup", str(src), "--out", str(tmp_path / "o"), "--json")
    assert code == 0, err
    r = json.loads(out)
    assert r["photo"] == str(src)
    assert set(r["shares"]) == {"ground", "vertical", "sky"}
    assert sum(r["shares"].values()) == pytest.approx(1.0, abs=1e-5)
    lab = np.asarray(Image.open(r["labels"]))
    assert lab.shape == (240, 320) and lab.dtype == np.uint8 and set(np.unique(lab).tolist()) <= {0, 1, 2}
    for k, name in enumerate(("ground", "vertical", "sky")):
        assert r["shares"][name] == pytest.approx(float((lab == k).mean()), abs=1e-5)
    # The labels are right where the generator says (a photo of a world no model saw).
    assert float((lab == np.asarray(Image.open(truth))).mean()) >= 0.85
    assert r["focal_source"] in ("exif", "vanishing") and r["focal_px"] > 0
    ply = PlyData.read(r["mesh"])
    v, f = ply["vertex"], ply["face"]
    assert len(v) == r["vertices"] > 0 and len(f) == r["faces"] > 0
    idx = np.stack(f["vertex_indices"])
    assert idx.shape[1] == 3 and idx.min() >= 0 and idx.max() < len(v)
    assert np.asarray(v["y"]).min() >= -1e-6  # nothing below the ground
    assert r["page"].endswith(".html") and "mesh3d" in open(r["page"], encoding="utf-8").read()


def test_uniform_photo_is_handled_honestly(tmp_path, capsys):
    p = tmp_path / "grey.png"
    rng = np.random.default_rng(0)  # a flat frame with sensor noise
    Image.fromarray(np.clip(128 + rng.normal(0, 0.8, (150, 200, 3)), 0, 255).astype(np.uint8)).save(p)
    code, out, err = _run(capsys, "popup", str(p), "--out", str(tmp_path / "o"), "--json", "--no-page")
    assert code == 0, err
    r = json.loads(out)
    assert sum(r["shares"].values()) == pytest.approx(1.0, abs=1e-5)
    assert r["focal_source"] == "default" and r["page"] is None
    assert r["mesh"] is None and r["faces"] == 0 and "featureless" in r["note"]
    assert not list((tmp_path / "o").glob("*.ply"))


def test_missing_photo_is_one_error_line(tmp_path, capsys):
    code, out, err = _run(capsys, "popup", str(tmp_path / "nope.jpg"), "--out", str(tmp_path / "o"),
                          "--db", str(tmp_path / "none.duckdb"))
    assert code != 0 and out == ""
    assert err.strip().count("\n") == 0 and "no such photo" in err


def test_not_an_image_is_one_error_line(tmp_path, capsys):
    p = tmp_path / "bad.jpg"
    p.write_bytes(b"not a jpeg")
    code, _, err = _run(capsys, "popup", str(p), "--out", str(tmp_path / "o"))
    assert code != 0 and err.strip().count("\n") == 0 and "bad.jpg" in err


def test_a_labelling_without_ground_gives_no_mesh_and_says_why(photo, tmp_path, capsys, monkeypatch):
    import placemine.popup as P

    def no_ground(rgb, model, cfg=None, horizon=None):
        lab = np.full(rgb.shape[:2], 1, np.uint8)
        lab[: rgb.shape[0] // 3] = 2
        return lab

    monkeypatch.setattr(P, "label_photo", no_ground)
    code, out, err = _run(capsys, "popup", str(photo[0]), "--out", str(tmp_path / "o"), "--json")
    assert code == 0, err
    r = json.loads(out)
    assert r["mesh"] is None and "no ground" in r["note"] and r["shares"]["ground"] == 0
    assert r["faces"] == 0 and r["page"] and "no folded model" in open(r["page"], encoding="utf-8").read()
    assert not list((tmp_path / "o").glob("*.ply"))


def test_a_stored_photo_by_image_id_and_by_path(photo, tmp_path, capsys):
    src, _ = photo
    root = src.parents[2]  # the synthetic collection's folder
    db = tmp_path / "pm.duckdb"
    code, _, err = _run(capsys, "ingest", str(root), "--db", str(db))
    assert code == 0, err
    rel = str(src.relative_to(root)).replace("\\", "/")
    for name in ("1", rel):
        code, out, err = _run(capsys, "popup", name, "--db", str(db), "--out", str(tmp_path / name.replace("/", "_")),
                              "--json", "--no-page")
        assert code == 0, err
        r = json.loads(out)
        assert r["photo"] == str(root / rel) and r["focal_source"] == "stored" and r["mesh"]
    code, _, err = _run(capsys, "popup", "999", "--db", str(db), "--out", str(tmp_path / "x"))
    assert code != 0 and "no such photo" in err
