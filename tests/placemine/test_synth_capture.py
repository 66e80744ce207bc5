"""`synth --capture`: orbit and panorama groups with their ground truth (issue 34, part 5)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from placemine.synth import SynthConfig, generate
from placemine.synth.capture import group_sizes

CFG = dict(places=2, per_place=20, regions=2, width=128, height=96, seed=4)


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*.jpg"))}


@pytest.fixture(scope="module")
def worlds(tmp_path_factory):
    free = tmp_path_factory.mktemp("cap_free")
    mixed = tmp_path_factory.mktemp("cap_mixed")
    return (free, generate(free, SynthConfig(**CFG), workers=1),
            mixed, generate(mixed, SynthConfig(**CFG, capture="mixed"), workers=1))


def test_free_is_the_default_and_records_nothing(worlds):
    _, gt, _, _ = worlds
    assert "capture" not in gt["config"]
    assert all("capture_group" not in p for p in gt["photos"].values())
    assert all("capture_groups" not in p for p in gt["places"].values())


def test_mixed_records_one_orbit_and_one_panorama_per_place(worlds):
    _, _, _, gt = worlds
    assert gt["config"]["capture"] == "mixed"
    n = group_sizes(CFG["per_place"])
    assert n == [6, 6]
    for name, place in gt["places"].items():
        groups = place["capture_groups"]
        assert [g["kind"] for g in groups] == ["orbit", "panorama"]
        for g in groups:
            assert len(g["photos"]) == 6 and len(set(g["photos"])) == 6
            for k, path in enumerate(g["photos"]):
                rec = gt["photos"][path]
                assert rec["place"] == name and rec["capture_group"] == g["id"] and rec["capture_order"] == k
                assert rec["viewpoint"] is None
    free = [p for p in gt["photos"].values() if p["capture_group"] is None]
    assert len(free) == 2 * (20 - 12) and all(p["capture_order"] is None for p in free)


def _cams(gt, paths):
    R = np.array([gt["photos"][p]["R"] for p in paths])
    t = np.array([gt["photos"][p]["t"] for p in paths])
    return R, t, -np.einsum("kba,kb->ka", R, t)


def test_orbits_circle_their_point_and_panoramas_turn_on_their_spot(worlds):
    _, _, _, gt = worlds
    for place in gt["places"].values():
        for g in place["capture_groups"]:
            R, t, C = _cams(gt, g["photos"])
            axis = R[:, 2, :]
            yaw = np.degrees(np.unwrap(np.arctan2(axis[:, 0], axis[:, 1])))
            if g["kind"] == "orbit":
                P = np.array(g["poi_enu"])
                to_p = (P - C) / np.linalg.norm(P - C, axis=1, keepdims=True)
                assert np.degrees(np.arccos(np.clip((to_p * axis).sum(1), -1, 1))).max() < 3.0
                r = np.linalg.norm((P - C)[:, :2], axis=1)
                assert r.max() / r.min() < 1.3
                az = np.degrees(np.unwrap(np.arctan2(*(C - P)[:, :2].T[::-1])))
                assert np.ptp(az) > 55 and np.all(np.diff(az) * np.sign(az[-1] - az[0]) > 0)  # in order
            else:
                S = np.array(g["spot_enu"])
                assert np.linalg.norm(C - S, axis=1).max() < 0.2
                assert np.ptp(yaw) > 29 and np.all(np.diff(yaw) * np.sign(yaw[-1] - yaw[0]) > 0)


def test_free_photos_keep_their_bytes(worlds):
    """The free photos of a mixed collection are the free collection's (same streams)."""
    free, gt_free, mixed, gt = worlds
    a, b = _files(free), _files(mixed)
    same = {p for p, rec in gt["photos"].items() if rec["capture_group"] is None}
    assert same and all(a[p] == b[p] for p in same)
    assert all(a[p] != b[p] for p in gt["photos"] if p not in same)


@pytest.mark.parametrize("bad, msg", [(dict(capture="spiral"), "capture must be one of"),
                                      (dict(capture="orbit", per_place=5), "per_place >= 6"),
                                      (dict(capture="panorama", viewpoints=2), "do not combine")])
def test_bad_capture_is_one_clear_error(bad, msg):
    with pytest.raises(ValueError, match=msg):
        SynthConfig(**{**CFG, **bad}).validate()


def test_cli_capture_option(tmp_path):
    from click.testing import CliRunner

    from placemine.cli import cli

    res = CliRunner().invoke(cli, ["synth", str(tmp_path / "o"), "--places", "1", "--per-place", "8",
                                   "--size", "96x72", "--capture", "panorama", "--workers", "1"])
    assert res.exit_code == 0, res.output
    gt = json.loads((tmp_path / "o" / "ground_truth.json").read_text())
    (g,) = gt["places"]["r0_p0"]["capture_groups"]
    assert g["kind"] == "panorama" and len(g["photos"]) == 4 and math.isfinite(g["spot_enu"][0])
    res = CliRunner().invoke(cli, ["synth", str(tmp_path / "p"), "--capture", "spiral"])
    assert res.exit_code != 0
