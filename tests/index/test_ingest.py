import csv
import os
import shutil
import struct
import zlib
from fractions import Fraction

import numpy as np
import pytest
from PIL import Image

from index.imageio import load_image
from index.images import read_images
from index.ingest import (
    IngestConfig,
    focal_px_from_exif,
    parse_gps,
    run_ingest,
)
from index.store import Store


def _jpeg(path, w=64, h=48, exif=None, mode="RGB", seed=0):
    rng = np.random.default_rng(seed)
    a = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    im = Image.fromarray(a, "RGB")
    if mode != "RGB":
        im = im.convert(mode)
    kw = {"quality": 90}
    if exif is not None:
        kw["exif"] = exif
    im.save(path, "JPEG", **kw)


def _gps_exif(lat, lon, alt=None, lat_ref=None, lon_ref=None, extra=None):
    ex = Image.Exif()
    gps = {}

    def dms(x):
        x = abs(x)
        d = int(x)
        m = int((x - d) * 60)
        s = (x - d - m / 60) * 3600
        return (Fraction(d), Fraction(m), Fraction(s).limit_denominator(10000))

    if lat is not None:
        gps[2] = dms(lat)
        gps[1] = lat_ref if lat_ref is not None else ("N" if lat >= 0 else "S")
    if lon is not None:
        gps[4] = dms(lon)
        gps[3] = lon_ref if lon_ref is not None else ("E" if lon >= 0 else "W")
    if alt is not None:
        gps[6] = Fraction(abs(alt)).limit_denominator(100)
        gps[5] = 1 if alt < 0 else 0
    if extra:
        gps.update(extra)
    ex[0x8825] = {k: v for k, v in gps.items() if v != ""}
    return ex


def _png_header_only(path, w, h):
    def chunk(t, d):
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)

    data = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
    data += chunk(b"IDAT", zlib.compress(b"\x00" * 64)) + chunk(b"IEND", b"")
    path.write_bytes(data)


@pytest.fixture()
def corpus(tmp_path):
    root = tmp_path / "photos"
    (root / "sub" / "deeper").mkdir(parents=True)
    _jpeg(root / "good.jpg", exif=_gps_exif(48.8566, 2.3522, 35.0))
    _jpeg(root / "sub" / "south_west.JPG", exif=_gps_exif(-33.8568, -151.2153, -5.0), seed=1)
    _jpeg(root / "sub" / "deeper" / "nogps.jpeg", seed=2)
    shutil.copy(root / "good.jpg", root / "sub" / "copy_of_good.jpg")
    Image.fromarray(np.full((40, 50, 3), 128, np.uint8)).save(root / "plain.png")
    Image.fromarray(np.full((40, 50, 3), 99, np.uint8)).save(root / "pic.webp")
    Image.fromarray(np.full((40, 50, 3), 77, np.uint8)).save(root / "scan.tif")
    # tricky but valid: CMYK JPEG, 16-bit PNG, odd UTF-8 name
    _jpeg(root / "cmyk.jpg", mode="CMYK", seed=3)
    Image.fromarray(np.arange(40 * 50, dtype=np.uint16).reshape(40, 50) * 30).save(root / "deep16.png")
    _jpeg(root / "weird name é ñ 'q' & [1].jpg", seed=4)
    # bad files
    _jpeg(root / "truncated.jpg", w=400, h=300, seed=5)
    data = (root / "truncated.jpg").read_bytes()
    (root / "truncated.jpg").write_bytes(data[: len(data) // 2])
    (root / "empty.jpg").write_bytes(b"")
    (root / "text.jpg").write_text("this is not a photo\n")
    Image.new("RGB", (1, 1)).save(root / "pixel.png")
    _png_header_only(root / "bomb.png", 60000, 60000)
    os.symlink(root / "does-not-exist.jpg", root / "broken_link.jpg")
    bad_name = os.fsdecode(b"caf\xe9.jpg")
    _jpeg(os.path.join(os.fsencode(root), b"caf\xe9.jpg"), seed=6)
    # other files are skipped
    (root / "notes.txt").write_text("x")
    Image.new("RGB", (20, 20)).save(root / "anim.gif")
    return root, bad_name


def test_bad_file_corpus(corpus, tmp_path):
    root, _ = corpus
    with Store(tmp_path / "db.duckdb") as s:
        summ = run_ingest(s, root, workers=1)
        imgs = read_images(s)
        paths = set(imgs["path"])
        errors = dict(s.con.execute("SELECT path, reason FROM ingest_errors").fetchall())
    assert summ.skipped_other == 2  # .txt, .gif
    assert {"good.jpg", "sub/south_west.JPG", "sub/deeper/nogps.jpeg", "plain.png", "pic.webp",
            "scan.tif", "cmyk.jpg", "deep16.png", "weird name é ñ 'q' & [1].jpg"} == paths
    assert summ.duplicates == 1 and summ.new_images == 9
    assert "truncated" in errors["truncated.jpg"]
    assert "empty" in errors["empty.jpg"]
    assert "not an image" in errors["text.jpg"]
    assert "too small" in errors["pixel.png"]
    assert "decompression bomb" in errors["bomb.png"]
    assert "unreadable" in errors["broken_link.jpg"]
    assert "UTF-8" in errors["caf\\xe9.jpg"]
    assert summ.errors == len(errors) == 7


def test_tricky_valid_files_decode(corpus, tmp_path):
    root, _ = corpus
    rgb, scale = load_image(root / "cmyk.jpg")
    assert rgb.shape == (48, 64, 3) and rgb.dtype == np.uint8 and scale == 1.0
    deep, _ = load_image(root / "deep16.png")
    assert deep.shape == (40, 50, 3) and deep.dtype == np.uint8
    # 16-bit values are scaled into 8 bits, not clipped: the gradient survives
    assert deep[..., 0].max() > 200 and deep[..., 0].min() < 10 and len(np.unique(deep)) > 100


def test_exif_values_and_duplicates(corpus, tmp_path):
    root, _ = corpus
    with Store(tmp_path / "db.duckdb") as s:
        run_ingest(s, root, workers=1)
        rows = {r[0]: r[1:] for r in s.con.execute(
            "SELECT path, lat_deg, lon_deg, alt_m, gps_source FROM images").fetchall()}
        paths = s.con.execute(
            "SELECT p.path FROM image_paths p JOIN images i USING (image_id) WHERE i.path = 'good.jpg' "
            "ORDER BY p.path").fetchall()
    lat, lon, alt, src = rows["good.jpg"]
    assert abs(lat - 48.8566) < 1e-6 and abs(lon - 2.3522) < 1e-6 and abs(alt - 35) < 1e-6 and src == "exif"
    lat, lon, alt, _ = rows["sub/south_west.JPG"]
    assert abs(lat + 33.8568) < 1e-6 and abs(lon + 151.2153) < 1e-6 and abs(alt + 5) < 1e-6
    assert rows["sub/deeper/nogps.jpeg"][:3] == (None, None, None)
    assert [p[0] for p in paths] == ["good.jpg", "sub/copy_of_good.jpg"]


def test_rerun_adds_nothing_and_new_photos_only(corpus, tmp_path):
    root, _ = corpus
    db = tmp_path / "db.duckdb"
    with Store(db) as s:
        run_ingest(s, root, workers=1)
        n_img, n_err = s.count("images"), s.count("ingest_errors")
        again = run_ingest(s, root, workers=1)
        assert again.new_images == 0 and s.count("images") == n_img
        assert s.count("ingest_errors") == n_err  # errors are retried, not duplicated
        _jpeg(root / "sub" / "later.jpg", seed=42)
        third = run_ingest(s, root, workers=1)
        assert third.new_images == 1 and third.already == again.already
        assert s.count("images") == n_img + 1


def test_parallel_ingest_same_result(corpus, tmp_path):
    root, _ = corpus
    with Store(tmp_path / "a.duckdb") as a, Store(tmp_path / "b.duckdb") as b:
        run_ingest(a, root, workers=1)
        run_ingest(b, root, workers=2)
        q = "SELECT path, content_hash, width, height, lat_deg FROM images ORDER BY path"
        assert a.con.execute(q).fetchall() == b.con.execute(q).fetchall()


def test_orientation_swaps_dimensions(tmp_path):
    root = tmp_path / "p"
    root.mkdir()
    ex = Image.Exif()
    ex[0x0112] = 6  # rotate 90 CW to display
    _jpeg(root / "rot.jpg", w=80, h=40, exif=ex)
    with Store(tmp_path / "db.duckdb") as s:
        run_ingest(s, root, workers=1)
        w, h, o = s.con.execute("SELECT width, height, orientation FROM images").fetchall()[0]
    assert (w, h, o) == (40, 80, 6)
    a, _ = load_image(root / "rot.jpg")
    assert a.shape[:2] == (80, 40)


@pytest.mark.parametrize("gps, expect", [
    ({1: "N", 2: (48.0, 53.32358, float("nan")), 3: "E", 4: (21.0, 2.59507, float("nan"))},
     (48.888726, 21.043251)),  # Nikon: decimal minutes, 0/0 seconds
    ({2: (10.0, 0.0, 0.0), 4: (20.0, 0.0, 0.0)}, (None, None)),  # no hemisphere refs
    ({1: "N", 2: (95.0, 0.0, 0.0), 3: "E", 4: (20.0, 0.0, 0.0)}, (None, None)),  # out of range
    ({1: "N", 2: (0.0, 0.0, 0.0), 3: "E", 4: (0.0, 0.0, 0.0)}, (None, None)),  # no-fix zeros
    ({1: "S", 2: (1.0, 30.0, 0.0), 3: "W", 4: (2.0, 15.0, 0.0)}, (-1.5, -2.25)),
    ({1: "N", 2: "garbage", 3: "E", 4: (2.0, 0.0, 0.0)}, (None, None)),
])
def test_parse_gps_never_wrong(gps, expect):
    lat, lon, _ = parse_gps(gps)
    if expect[0] is None:
        assert lat is None and lon is None
    else:
        assert abs(lat - expect[0]) < 1e-5 and abs(lon - expect[1]) < 1e-5


def test_focal_px_from_exif():
    # focal plane: 5 mm lens, 200 px/mm sensor -> 1000 px, image at sensor resolution
    assert abs(focal_px_from_exif(4000, 3000, {"focal_mm": 5.0, "fp_xres": 2000.0, "fp_unit": 3}) - 1000.0) < 1e-9
    # same, image downscaled 4x relative to the EXIF pixel dimensions
    f = focal_px_from_exif(1000, 750, {"focal_mm": 5.0, "fp_xres": 2000.0, "fp_unit": 3, "exif_width": 4000, "exif_height": 3000})
    assert abs(f - 250.0) < 1e-9
    # 35 mm equivalent on a 3:2 frame: 36 mm across the long side
    assert abs(focal_px_from_exif(3600, 2400, {"focal_35mm": 36.0}) - 3600.0) < 1e-6
    assert focal_px_from_exif(640, 480, {}) is None


def test_gps_csv_fills_and_reports(tmp_path):
    root = tmp_path / "p"
    (root / "images").mkdir(parents=True)
    _jpeg(root / "images" / "a.jpg", exif=_gps_exif(1.0, 2.0))
    _jpeg(root / "images" / "b.jpg", seed=1)
    gps = tmp_path / "gps.csv"
    with open(gps, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["file", "lat_deg", "lon_deg"])
        w.writerows([["images/a.jpg", "10.5", "-20.25"], ["images/b.jpg", "-5", "100"],
                     ["images/missing.jpg", "1", "1"], ["images/b.jpg", "abc", "1"],
                     ["images/a.jpg", "91", "0"]])
    with Store(tmp_path / "db.duckdb") as s:
        summ = run_ingest(s, root, IngestConfig(gps_csv=str(gps)), workers=1)
        rows = dict((p, (la, lo, src)) for p, la, lo, src in s.con.execute(
            "SELECT path, lat_deg, lon_deg, gps_source FROM images").fetchall())
    assert rows["images/a.jpg"] == (10.5, -20.25, "csv")
    assert rows["images/b.jpg"] == (-5.0, 100.0, "csv")
    g = summ.gps_csv
    assert g["applied"] == 2 and g["unmatched"] == 1 and g["invalid"] == 2
    assert any("missing.jpg" in p for p in g["problems"])


@pytest.mark.shared
def test_geotagged_misc_against_ground_truth(shared_data, tmp_path):
    root = shared_data / "geotagged_misc"
    truth = list(csv.DictReader(open(root / "gps_ground_truth.csv")))
    with Store(tmp_path / "db.duckdb") as s:
        run_ingest(s, root)
        got = {p: (la, lo) for p, la, lo in s.con.execute(
            "SELECT path, lat_deg, lon_deg FROM images").fetchall()}
    assert len(truth) >= 50
    for r in truth:
        la, lo = got["images/" + r["file"]]
        assert la is not None, r["file"]
        assert abs(la - float(r["lat"])) < 1e-4 and abs(lo - float(r["lon"])) < 1e-4, r["file"]


@pytest.mark.shared
def test_index_csv_photos_and_gps(shared_data, tmp_path):
    rows = list(csv.DictReader(open(shared_data / "INDEX.csv")))
    with Store(tmp_path / "db.duckdb") as s:
        run_ingest(s, shared_data, workers=2)
        got = {p: (w, h, la, lo) for p, w, h, la, lo in s.con.execute(
            "SELECT path, width, height, lat_deg, lon_deg FROM images").fetchall()}
    for r in rows:
        w, h, la, lo = got[r["relpath"]]
        assert (w, h) == (int(r["width"]), int(r["height"])), r["relpath"]
        if r["gps_lat"]:
            assert abs(la - float(r["gps_lat"])) < 1e-5 and abs(lo - float(r["gps_lon"])) < 1e-5
        else:
            assert la is None


def test_interrupted_ingest_keeps_probed_photos_and_records_the_interruption(corpus, tmp_path, monkeypatch):
    import index.ingest as ingest

    root, _ = corpus
    calls = {"n": 0}
    real = ingest.probe_file

    def flaky(item):
        calls["n"] += 1
        if calls["n"] == 5:
            raise KeyboardInterrupt
        return real(item)

    monkeypatch.setattr(ingest, "probe_file", flaky)
    with Store(tmp_path / "db.duckdb") as s:
        with pytest.raises(KeyboardInterrupt):
            run_ingest(s, root, workers=1)
        kept_ok = s.count("image_paths")
        kept = kept_ok + s.count("ingest_errors")
        status = s.con.execute("SELECT status FROM runs ORDER BY run_id DESC LIMIT 1").fetchall()[0][0]
        assert kept == 4 and status == "interrupted"
        monkeypatch.setattr(ingest, "probe_file", real)
        again = run_ingest(s, root, workers=1)
        assert again.already == kept_ok  # stored photos are not probed again
        q = "SELECT count(*), count(DISTINCT path) FROM image_paths"
        n, distinct = s.con.execute(q).fetchall()[0]
        assert n == distinct == 10


def test_duplicate_keeps_smallest_path_whatever_the_order(tmp_path):
    root = tmp_path / "p"
    (root / "a").mkdir(parents=True)
    _jpeg(root / "z_original.jpg", seed=9)
    with Store(tmp_path / "db.duckdb") as s:
        run_ingest(s, root, workers=1)
        shutil.copy(root / "z_original.jpg", root / "a" / "copy.jpg")  # found later, sorts first
        run_ingest(s, root, workers=1)
        assert s.con.execute("SELECT path FROM images").fetchall() == [("a/copy.jpg",)]
        assert s.count("image_paths") == 2


def test_tags_csv_stores_tags_and_reruns_identically(tmp_path):
    from index.images import read_image_tags
    from index.ingest import parse_tags

    root = tmp_path / "p"
    root.mkdir()
    _jpeg(root / "a.jpg")
    _jpeg(root / "b.jpg", seed=1)
    _jpeg(root / "c.jpg", seed=2)
    (root / "a_copy.jpg").write_bytes((root / "a.jpg").read_bytes())  # same image, two paths
    tags = tmp_path / "tags.csv"
    with open(tags, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["path", "tags"])
        w.writerows([["a.jpg", "Eiffel Tower  paris"], ["./b.jpg", "louvre,paris;museum"],
                     ["a_copy.jpg", "paris,night"], ["gone.jpg", "x"], ["", "y"], ["c.jpg", ""]])
    with Store(tmp_path / "db.duckdb") as s:
        summ = run_ingest(s, root, IngestConfig(tags_csv=str(tags)), workers=1)
        ids = dict(s.con.execute("SELECT path, image_id FROM image_paths").fetchall())
        got = read_image_tags(s)
        first = sorted(zip(got["image_id"].tolist(), got["tag"].tolist(), strict=True))
        again = run_ingest(s, root, IngestConfig(tags_csv=str(tags)), workers=1)
        got2 = read_image_tags(s)
        second = sorted(zip(got2["image_id"].tolist(), got2["tag"].tolist(), strict=True))
    a, b = ids["a.jpg"], ids["b.jpg"]
    assert first == sorted([(a, "eiffel"), (a, "tower"), (a, "paris"), (a, "night"),
                            (b, "louvre"), (b, "paris"), (b, "museum")])
    assert second == first
    t = summ.tags_csv
    assert t["applied"] == 3 and t["tags"] == 7 and t["unmatched"] == 1
    assert any("gone.jpg" in p for p in t["problems"]) and any("empty path" in p for p in t["problems"])
    assert again.tags_csv["applied"] == 3
    assert parse_tags(" A,a  b;;#c ") == ["a", "b", "c"]


def test_tags_csv_without_tags_column_is_one_error(tmp_path, capsys):
    from placemine.cli import main

    root = tmp_path / "p"
    root.mkdir()
    _jpeg(root / "a.jpg")
    bad = tmp_path / "t.csv"
    bad.write_text("path,labels\na.jpg,x\n")
    with pytest.raises(SystemExit) as ex:
        main(["ingest", str(root), "--db", str(tmp_path / "db.duckdb"), "--tags-csv", str(bad)])
    code = ex.value.code
    err = capsys.readouterr().err
    assert code == 1 and "needs columns path (or file) and tags" in err
    assert len(err.strip().splitlines()) == 1


def test_older_database_opens_read_only_without_the_tags_table(tmp_path):
    from index.schema import INDEX_MIGRATIONS

    db = tmp_path / "old.duckdb"
    with Store(db) as s:  # make it look like a database written before v5 (and v6-v9)
        s.con.execute("DROP TABLE image_tags")
        s.con.execute("DROP TABLE feature_blocks")
        s.con.execute("DROP TABLE candidate_lists")
        s.con.execute("DROP TABLE inverted_file")
        s.con.execute("DROP TABLE he_projection")
        s.con.execute("DROP TABLE he_thresholds")
        for t, c in (("feature_words", "signatures"), ("candidate_pairs", "tfidf"), ("candidate_pairs", "n_inliers"),
                     ("candidate_pairs", "n_shared")):
            s.con.execute(f"ALTER TABLE {t} DROP COLUMN {c}")
        for t, c in (("vocabularies", "n_images"), ("vocabularies", "n_descriptors"), ("vocabularies", "quant_error"),
                     ("vocabularies", "settings_hash"), ("vocabularies", "assign_index"),
                     ("candidate_queries", "list_min_score"),
                     ("candidate_queries", "list_len"), ("candidate_queries", "in_graph"),
                     ("images", "artist"), ("images", "camera_serial")):
            s.con.execute(f"ALTER TABLE {t} DROP COLUMN {c}")
        s.con.execute("DELETE FROM schema_versions WHERE component = 'index' AND version >= 5")
    with Store(db, read_only=True) as s:
        from index.images import read_image_tags

        assert s.schema_version("index") == 4 and not s.has_table("image_tags")
        assert len(read_image_tags(s)["tag"]) == 0
    with Store(db) as s:
        assert s.schema_version("index") == len(INDEX_MIGRATIONS) and s.has_table("image_tags")


def test_artist_and_camera_serial_stored_and_added_to_an_older_database(tmp_path):
    """EXIF Artist and BodySerialNumber reach images (v11); a database from before gets the
    columns (NULL for its photos) and stores them for the photos ingested after."""
    from index.exif import TAG_ARTIST, TAG_BODY_SERIAL

    root = tmp_path / "photos"
    root.mkdir()
    _jpeg(root / "a.jpg", seed=1)
    db = tmp_path / "db.duckdb"
    with Store(db) as s:
        run_ingest(s, root, workers=1)
        s.con.execute("ALTER TABLE images DROP COLUMN artist")
        s.con.execute("ALTER TABLE images DROP COLUMN camera_serial")
        s.con.execute("DELETE FROM schema_versions WHERE component = 'index' AND version >= 11")
    ex = Image.Exif()
    ex[TAG_ARTIST] = "Ann Example"
    ex.get_ifd(0x8769)[TAG_BODY_SERIAL] = "SN-0042"
    rng = np.random.default_rng(2)
    Image.fromarray(rng.integers(0, 255, (64, 80, 3), dtype=np.uint8)).save(root / "b.jpg", exif=ex.tobytes())
    with Store(db) as s:
        run_ingest(s, root, workers=1)
        im = read_images(s, columns=["path", "artist", "camera_serial"])
    got = {p: (a, c) for p, a, c in zip(im["path"], im["artist"], im["camera_serial"], strict=True)}
    assert got == {"a.jpg": (None, None), "b.jpg": ("Ann Example", "SN-0042")}


# --- defects found in bad-input testing (issue 14) ---------------------------------------------


def _as_unprivileged_user() -> list[str] | None:
    """A command prefix that runs a process without root's permission bypass, or None.

    As root, chmod 000 does not stop reads, so the unreadable-folder case needs another user:
    ``setpriv`` to uid/gid 65534 (nobody), which also drops every capability.
    """
    if os.geteuid() != 0:
        return []
    setpriv = shutil.which("setpriv")
    return [setpriv, "--reuid=65534", "--regid=65534", "--clear-groups"] if setpriv else None


def test_unreadable_folder_is_recorded_with_its_reason():
    import json
    import subprocess
    import sys
    import tempfile

    prefix = _as_unprivileged_user()
    if prefix is None:
        pytest.skip("running as root without setpriv: chmod 000 cannot block this process's reads")
    here = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    probe = subprocess.run(prefix + [sys.executable, "-c", "import placemine"], capture_output=True, text=True,
                           env={**os.environ, "PYTHONPATH": here, "PYTHONDONTWRITEBYTECODE": "1"}, cwd="/")
    if probe.returncode:
        # a checkout (or venv) under a private folder, e.g. mktemp -d's 0700: the other user
        # cannot even start the interpreter, so there is nothing this test could observe
        pytest.skip(f"uid 65534 cannot run this checkout's python: {probe.stderr.strip().splitlines()[-1:]}")
    # Under /tmp and world-writable: the unprivileged user must reach it and write the database.
    work = tempfile.mkdtemp(prefix="pm_locked_")
    try:
        os.chmod(work, 0o777)
        root = os.path.join(work, "P")
        os.makedirs(os.path.join(root, "locked"))
        os.makedirs(os.path.join(root, "open"))
        _jpeg(os.path.join(root, "locked", "a.jpg"))
        _jpeg(os.path.join(root, "open", "b.jpg"), seed=1)
        for d in (root, os.path.join(root, "open")):
            os.chmod(d, 0o755)
        os.chmod(os.path.join(root, "locked"), 0o000)
        db = os.path.join(work, "db.duckdb")
        env = {**os.environ, "PYTHONPATH": here, "PYTHONDONTWRITEBYTECODE": "1"}
        r = subprocess.run(prefix + [sys.executable, "-m", "placemine", "ingest", root, "--db", db,
                                     "--workers", "1", "--json"],
                           capture_output=True, text=True, env=env, cwd=work, timeout=300)
        assert r.returncode == 0, r.stderr
        out = json.loads(r.stdout)
        assert out["new_images"] == 1 and out["unreadable_folders"] == 1 and out["errors"] == 1
        r = subprocess.run(prefix + [sys.executable, "-m", "placemine", "ingest", root, "--db", db,
                                     "--workers", "1"],
                           capture_output=True, text=True, env=env, cwd=work, timeout=300)
        assert "1 folder could not be read" in r.stdout
        os.chmod(os.path.join(root, "locked"), 0o755)
        with Store(db, read_only=True) as s:
            errors = s.con.execute("SELECT path, reason FROM ingest_errors").fetchall()
        assert errors == [("locked", "unreadable folder: Permission denied (its photos were not "
                                     "ingested)")]
        # Readable again: the rerun ingests its photo and forgets the error.
        with Store(db) as s:
            summ = run_ingest(s, root, workers=1)
            assert summ.new_images == 1 and summ.unreadable_folders == 0
            assert s.count("ingest_errors") == 0
    finally:
        for dirpath, dirnames, _ in os.walk(work):
            for d in dirnames:
                os.chmod(os.path.join(dirpath, d), 0o755)
        shutil.rmtree(work, ignore_errors=True)


def _write_csv(path, rows, header=("path", "lat_deg", "lon_deg")):
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        if header:
            w.writerow(header)
        w.writerows(rows)


def test_gps_csv_conflicts_are_reported_and_the_last_row_wins(tmp_path):
    root = tmp_path / "p"
    root.mkdir()
    _jpeg(root / "x.jpg")
    _jpeg(root / "y.jpg", seed=1)
    shutil.copy(root / "y.jpg", root / "y_copy.jpg")  # one photo, two paths
    gps = tmp_path / "gps.csv"
    _write_csv(gps, [["x.jpg", "10", "10"], ["x.jpg", "50", "50"], ["./x.jpg", "60", "60"],
                     ["y.jpg", "1", "1"], ["y_copy.jpg", "2", "2"], ["z.jpg", "3", "3"]])
    with Store(tmp_path / "db.duckdb") as s:
        summ = run_ingest(s, root, IngestConfig(gps_csv=str(gps)), workers=1)
        got = dict((p, (la, lo)) for p, la, lo in s.con.execute(
            "SELECT path, lat_deg, lon_deg FROM images").fetchall())
    g = summ.gps_csv
    assert got["x.jpg"] == (60.0, 60.0)  # line 4, the last of x.jpg
    assert got["y.jpg"] == (2.0, 2.0)  # line 6 (y_copy.jpg) is later than line 5
    assert g["applied"] == 2 and g["unmatched"] == 1 and g["conflicts"] == 2 and g["invalid"] == 0
    assert any("conflicting positions for x.jpg on lines 2, 3, 4; the last (line 4)" in p
               for p in g["problems"]), g["problems"]
    assert any("y.jpg, y_copy.jpg" in p and "lines 5, 6" in p for p in g["problems"]), g["problems"]
    assert any(p.endswith("line 7: no photo at z.jpg") for p in g["problems"]), g["problems"]


def test_gps_csv_zero_zero_is_no_position(tmp_path):
    root = tmp_path / "p"
    root.mkdir()
    _jpeg(root / "a.jpg", exif=_gps_exif(1.0, 2.0))
    gps = tmp_path / "gps.csv"
    _write_csv(gps, [["a.jpg", "0", "0"]])
    with Store(tmp_path / "db.duckdb") as s:
        summ = run_ingest(s, root, IngestConfig(gps_csv=str(gps)), workers=1)
        la, lo, src = s.con.execute("SELECT lat_deg, lon_deg, gps_source FROM images").fetchall()[0]
    assert src == "exif" and abs(la - 1.0) < 1e-5  # the EXIF position stays
    assert summ.gps_csv["invalid"] == 1
    assert "line 2: invalid coordinates (0, 0)" in summ.gps_csv["problems"][0]


@pytest.mark.parametrize("kind", ["utf16", "latin1", "columns", "empty"])
def test_bad_gps_csv_is_refused_before_the_walk(tmp_path, kind):
    root = tmp_path / "p"
    root.mkdir()
    _jpeg(root / "a.jpg")
    gps = tmp_path / "gps.csv"
    if kind == "utf16":
        gps.write_text("path,lat_deg,lon_deg\na.jpg,1,2\n", encoding="utf-16")
        expect = "the GPS CSV is UTF-16 text"
    elif kind == "latin1":
        gps.write_bytes("path,lat_deg,lon_deg\na.jpg,1,2\ncaf\u00e9.jpg,1,2\n".encode("latin-1"))
        expect = "line 3: the GPS CSV is not UTF-8"
    elif kind == "columns":
        _write_csv(gps, [["a.jpg", "1"]], header=("path", "lat_deg"))
        expect = "line 1: the GPS CSV lacks column lon_deg"
    else:
        gps.write_text("")
        expect = "line 1: the GPS CSV is empty"
    with Store(tmp_path / "db.duckdb") as s:
        with pytest.raises(ValueError) as e:
            run_ingest(s, root, IngestConfig(gps_csv=str(gps)), workers=1)
        assert str(e.value).startswith(str(gps)) and expect in str(e.value), str(e.value)
        # nothing was walked or committed
        assert s.count("images") == 0 and s.count("runs") == 0


def test_bad_gps_csv_is_one_line_from_the_cli(tmp_path):
    import subprocess
    import sys

    root = tmp_path / "p"
    root.mkdir()
    _jpeg(root / "a.jpg")
    gps = tmp_path / "gps.csv"
    gps.write_text("path,lat_deg,lon_deg\na.jpg,1,2\n", encoding="utf-16")
    for cmd in ("ingest", "index"):
        r = subprocess.run([sys.executable, "-m", "placemine", cmd, str(root), "--db",
                            str(tmp_path / "db.duckdb"), "--gps-csv", str(gps)],
                           capture_output=True, text=True)
        assert r.returncode == 1, r.stderr
        assert r.stderr.strip() == f"placemine: error: {gps}: the GPS CSV is UTF-16 text; save it as UTF-8"


def test_png_with_corrupt_data_stream_fails_in_ingest(tmp_path):
    import io

    root = tmp_path / "p"
    root.mkdir()
    a = np.random.default_rng(0).integers(0, 255, (200, 300, 3), dtype=np.uint8)
    buf = io.BytesIO()
    Image.fromarray(a).save(buf, "PNG")
    data = bytearray(buf.getvalue())
    i = data.find(b"IDAT")
    for k in range(i + 200, i + 400):  # inside the zlib stream; the chunk CRC is not checked
        data[k] ^= 0x5A
    (root / "corrupt.png").write_bytes(bytes(data))
    Image.fromarray(a).save(root / "good.png")
    with Store(tmp_path / "db.duckdb") as s:
        summ = run_ingest(s, root, workers=1)
        errors = dict(s.con.execute("SELECT path, reason FROM ingest_errors").fetchall())
    assert summ.new_images == 1 and summ.errors == 1
    assert errors["corrupt.png"].startswith("corrupt image:"), errors


@pytest.mark.parametrize("w,h", [(20000, 15000), (60000, 60000)])
def test_decompression_bomb_message_quotes_our_limit(tmp_path, w, h):
    # 300 MP trips Pillow's warning (quoting 250 MP), 3600 MP its error (quoting 500 MP)
    root = tmp_path / "p"
    root.mkdir()
    _png_header_only(root / "bomb.png", w, h)
    with Store(tmp_path / "db.duckdb") as s:
        run_ingest(s, root, workers=1)
        (reason,) = s.con.execute("SELECT reason FROM ingest_errors").fetchall()[0]
    assert reason == f"decompression bomb refused: {w * h / 1e6:.0f} MP > 250 MP"


def test_bad_tags_csv_is_refused_before_the_walk_with_file_and_line(tmp_path):
    root = tmp_path / "p"
    root.mkdir()
    _jpeg(root / "a.jpg")
    tags = tmp_path / "tags.csv"
    tags.write_text("path,tags\na.jpg,eiffel\n", encoding="utf-16")
    with Store(tmp_path / "db.duckdb") as s:
        with pytest.raises(ValueError, match=f"^{tags}: the tags CSV is UTF-16 text; save it as UTF-8$"):
            run_ingest(s, root, IngestConfig(tags_csv=str(tags)), workers=1)
        assert s.count("images") == 0
    tags.write_bytes(b"path,tags\na.jpg,caf\xe9\n")
    with Store(tmp_path / "db.duckdb") as s:
        with pytest.raises(ValueError, match="line 2: the tags CSV is not UTF-8 text"):
            run_ingest(s, root, IngestConfig(tags_csv=str(tags)), workers=1)


def test_no_sql_injection_through_paths_or_csv_values(tmp_path):
    root = tmp_path / "p"
    root.mkdir()
    evil = "x'); DROP TABLE images; --.jpg"
    _jpeg(root / evil)
    gps = tmp_path / "gps.csv"
    _write_csv(gps, [[evil, "10", "20"], ["y'; DELETE FROM images; --", "1", "2"],
                     ["z.jpg", "1); DROP TABLE runs; --", "2"]])
    with Store(tmp_path / "db.duckdb") as s:
        summ = run_ingest(s, root, IngestConfig(gps_csv=str(gps)), workers=1)
        assert s.con.execute("SELECT path, lat_deg, lon_deg FROM images").fetchall() == [(evil, 10.0, 20.0)]
        assert s.count("runs") == 1 and s.count("image_paths") == 1
    g = summ.gps_csv
    assert g["applied"] == 1 and g["unmatched"] == 1 and g["invalid"] == 1
