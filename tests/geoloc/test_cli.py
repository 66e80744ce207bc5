import json
import subprocess
import sys

import numpy as np
import pytest

from placemine.cli import main


def run_main(capsys, *argv):
    """The real entry point in-process: (exit code, stdout, stderr)."""
    code = 0
    try:
        main(list(argv))
    except SystemExit as e:
        code = e.code
    out = capsys.readouterr()
    return code, out.out, out.err


def test_describe_geolocate_eval_json(toy_store, capsys, tmp_path):
    store, root, info = toy_store
    store.close()
    db = str(info["db_path"])
    code, out, err = run_main(capsys, "describe", "--db", db, "--workers", "1", "--json")
    assert code == 0, err
    r = json.loads(out)
    assert r["described"] == 18 and r["errors"] == 1

    png, gj = tmp_path / "map.png", tmp_path / "map.geojson"
    code, out, err = run_main(capsys, "geolocate", str(info["query"]), "--db", db, "--k", "5",
                              "--weighting", "uniform", "--json", "--map-png", str(png), "--geojson", str(gj))
    assert code == 0, err
    r = json.loads(out)
    for key in ("lat_deg", "lon_deg", "method", "confidence", "neighbours_used", "uncertainty_km", "knn"):
        assert key in r
    assert r["method"] in ("1nn", "knn") and r["neighbours_used"] == 5  # no SIFT index: a scene level
    # 15 photos at 3 places: the radius is mostly the know-nothing prior, not the toy's metres
    assert r["uncertainty_km"] > 300 and r["calibration"]["places"] <= 6
    assert abs(r["lat_deg"] - -33.87) < 1 and abs(r["lon_deg"] - 151.21) < 1
    assert png.stat().st_size > 1000
    # the map has the explorer's Natural Earth coastlines (light grey) and labels (white text)
    import cv2

    img = cv2.imread(str(png))
    coast = (np.abs(img.astype(int) - 200).max(-1) <= 12).sum()
    assert coast > 1200, coast  # ~2,300 at 1,440 px; a bare probability map with its graticule has none
    assert (img[-20:, :, :].min(-1) > 200).sum() > 100  # the longitude labels along the bottom
    g = json.loads(gj.read_text())
    assert g["type"] == "FeatureCollection" and g["features"][0]["properties"]["role"] == "estimate"

    code, out, err = run_main(capsys, "geoloc-eval", "--db", db, "--holdout-fraction", "0.2", "--seed", "3",
                              "--k", "5", "--json")
    assert code == 0, err
    r = json.loads(out)
    assert {"n", "median_km", "within_km", "within_uncertainty", "method"} <= set(r) and isinstance(r["n"], int)
    assert set(r["within_km"]) == {"auto", "knn", "1nn", "prior", "chance"}
    assert set(r["median_km"]) == {"auto", "knn", "1nn", "prior", "chance"}
    assert r["method"] == "auto" and 0 <= r["within_uncertainty"] <= 1
    assert "too few" in err  # a database of 3 places cannot stand for the world: it says so
    assert r["n"] == 3  # 20 % of the 15 photos with GPS and descriptors
    for m in ("auto", "knn", "1nn", "prior", "chance"):
        w = r["within_km"][m]
        assert list(w) == ["1", "25", "200", "750", "2500"]
        assert all(0 <= v <= 100 for v in w.values()) and list(w.values()) == sorted(w.values())
    # three looks 10,000+ km apart: every held-out photo lands in its own region, chance does not
    assert r["within_km"]["knn"]["2500"] == 100 and r["median_km"]["knn"] < 50
    assert r["within_km"]["auto"]["2500"] == 100
    assert r["within_km"]["chance"]["2500"] < 50

    q = tmp_path / "queries.txt"
    q.write_text("r2/0.png\nr2/1.png\nnot/there.png\n")
    code, out, err = run_main(capsys, "geoloc-eval", "--db", db, "--queries", str(q), "--k", "5")
    assert code == 0 and "2 queries against 13 photos" in out
    assert "warning: 1 listed photo" in err and "within their uncertainty_km" in out
    code, out, err = run_main(capsys, "geoloc-eval", "--db", db, "--queries", str(q), "--k", "5", "--json")
    r = json.loads(out)
    assert r["n"] == 2 and r["within_km"]["knn"]["2500"] == 100  # both Tokyo photos placed in Tokyo
    code, out, err = run_main(capsys, "geoloc-eval", "--db", db, "--queries", str(q), "--k", "5",
                              "--method", "knn", "--json")
    r = json.loads(out)
    assert code == 0 and r["method"] == "knn" and r["methods_used"]["knn"] == 2
    code, out, err = run_main(capsys, "geolocate", str(info["query"]), "--db", db, "--method", "1nn", "--json")
    assert code == 0 and json.loads(out)["method"] == "1nn"

    # errors: one clear line, non-zero exit
    q.write_text("not/there.png\n")
    from PIL import Image

    tiny = tmp_path / "tiny.png"
    Image.new("RGB", (1, 1)).save(tiny)
    code, out, err = run_main(capsys, "geolocate", str(tiny), "--db", db)
    assert code == 1 and "too small" in err  # refused as ingest and query refuse it
    for argv in (("geoloc-eval", "--db", db, "--queries", str(q)),
                 ("geoloc-eval", "--db", db, "--holdout-fraction", "1.5"),
                 ("geolocate", str(tmp_path / "missing.jpg"), "--db", db),
                 ("geolocate", str(info["query"]), "--db", db, "--kinds", "gist,nope"),
                 ("geolocate", str(info["query"]), "--db", db, "--method", "best"),
                 ("geolocate", str(tiny), "--db", db),
                 ("geolocate", str(info["query"]), "--db", str(tmp_path / "none.duckdb")),
                 ("describe", "--db", str(tmp_path / "none.duckdb"))):
        code, out, err = run_main(capsys, *argv)
        assert code not in (0, None), argv
        assert "Traceback" not in err and len(err.strip().splitlines()) <= 2, (argv, err)


def test_geolocate_without_descriptors_fails_cleanly(toy_store):
    store, _, info = toy_store
    store.close()
    r = subprocess.run([sys.executable, "-m", "placemine", "geolocate", str(info["query"]), "--db",
                        str(info["db_path"])], capture_output=True, text=True)
    assert r.returncode == 1 and "placemine describe" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("cmd", ["describe", "geolocate", "geoloc-eval"])
def test_help(cmd, capsys):
    code, out, _ = run_main(capsys, cmd, "--help")
    assert code == 0 and "--db" in out and "--json" in out
