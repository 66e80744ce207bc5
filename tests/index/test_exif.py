"""EXIF fields from plain tag mappings (no file, no store)."""

import datetime as dt
import io
import math
from fractions import Fraction

import numpy as np
import pytest
from PIL import Image

from index.exif import (
    EXIF_FIELDS,
    FULL_FRAME_DIAGONAL_MM,
    GPS_ALT,
    GPS_ALT_REF,
    GPS_LAT,
    GPS_LAT_REF,
    GPS_LON,
    GPS_LON_REF,
    IFD_EXIF,
    TAG_DATETIME,
    TAG_DATETIME_ORIGINAL,
    TAG_FOCAL_35MM,
    TAG_FOCAL_LENGTH,
    TAG_FP_UNIT,
    TAG_FP_XRES,
    TAG_MAKE,
    TAG_MODEL,
    TAG_ORIENTATION,
    TAG_PIXEL_X,
    TAG_PIXEL_Y,
    exif_fields,
    focal_px_from_exif,
    oriented_size,
    parse_exif,
    parse_gps,
    parse_time,
)


def _gps(lat, lon, lat_ref="N", lon_ref="E"):
    def dms(x):
        d = int(x)
        m = int((x - d) * 60)
        s = Fraction((x - d - m / 60) * 3600).limit_denominator(10000)
        return (Fraction(d), Fraction(m), s)

    return {GPS_LAT_REF: lat_ref, GPS_LAT: dms(lat), GPS_LON_REF: lon_ref, GPS_LON: dms(lon)}


def test_every_field_from_the_three_directories():
    ifd0 = {TAG_ORIENTATION: 6, TAG_MAKE: b"Canon\x00\x00", TAG_MODEL: " EOS 5D ", TAG_DATETIME: "2001:01:01 00:00:00"}
    sub = {TAG_DATETIME_ORIGINAL: "2019:07:14 18:30:05", TAG_FOCAL_LENGTH: (240, 10), TAG_FOCAL_35MM: 35,
           TAG_FP_XRES: Fraction(4000, 1), TAG_FP_UNIT: 2, TAG_PIXEL_X: 4368, TAG_PIXEL_Y: 2912}
    gps = {**_gps(48.8584, 2.2945), GPS_ALT: Fraction(35, 1), GPS_ALT_REF: b"\x00"}
    f = exif_fields(ifd0, sub, gps)
    assert set(f) == set(EXIF_FIELDS)
    assert f["orientation"] == 6 and f["make"] == "Canon" and f["model"] == "EOS 5D"
    # the original time wins over the file's modification time
    assert f["taken_at"] == dt.datetime(2019, 7, 14, 18, 30, 5)
    assert f["focal_mm"] == pytest.approx(24.0) and f["focal_35mm"] == 35
    assert (f["fp_xres"], f["fp_unit"], f["exif_width"], f["exif_height"]) == (4000.0, 2, 4368, 2912)
    assert f["lat_deg"] == pytest.approx(48.8584, abs=1e-4) and f["lon_deg"] == pytest.approx(2.2945, abs=1e-4)
    assert f["alt_m"] == 35.0


def test_malformed_values_are_none_not_wrong():
    f = exif_fields({TAG_ORIENTATION: 9, TAG_MAKE: b"\x00", TAG_DATETIME: "2019:07:14 18:30:05"},
                    {TAG_FOCAL_LENGTH: (24, 0), TAG_FOCAL_35MM: 0, TAG_FP_UNIT: "2", TAG_PIXEL_X: -5})
    assert f["orientation"] is None and f["make"] is None
    assert f["taken_at"] == dt.datetime(2019, 7, 14, 18, 30, 5)  # DateTime when no original
    assert f["focal_mm"] is None and f["focal_35mm"] is None and f["fp_unit"] is None
    assert f["exif_width"] is None and f["lat_deg"] is None
    assert exif_fields({}) == dict.fromkeys(EXIF_FIELDS)


@pytest.mark.parametrize("text, expect", [
    ("2019:07:14 18:30:05", dt.datetime(2019, 7, 14, 18, 30, 5)),
    ("2019-07-14 18:30:05", dt.datetime(2019, 7, 14, 18, 30, 5)),
    ("2019-07-14T18:30:05+02:00", dt.datetime(2019, 7, 14, 18, 30, 5)),
    ("2019:07:14 18:30", dt.datetime(2019, 7, 14, 18, 30)),
    ("0000:00:00 00:00:00", None),   # the clock was never set
    ("1850:01:01 00:00:00", None),
    ("yesterday", None), ("", None), (None, None)])
def test_parse_time(text, expect):
    assert parse_time(text) == expect


def test_gps_hemispheres_nikon_minutes_and_no_fix():
    la, lo, _ = parse_gps(_gps(33.8688, 151.2093, "S", "W"))
    assert la == pytest.approx(-33.8688, abs=1e-4) and lo == pytest.approx(-151.2093, abs=1e-4)
    # Nikon: decimal minutes, seconds 0/0 -> the seconds are unused, not unknown
    nikon = {GPS_LAT_REF: "N", GPS_LAT: (Fraction(55), Fraction(3051, 100), (0, 0)),
             GPS_LON_REF: "E", GPS_LON: (Fraction(13), Fraction(1152, 100), (0, 0))}
    la, lo, _ = parse_gps(nikon)
    assert la == pytest.approx(55 + 30.51 / 60) and lo == pytest.approx(13 + 11.52 / 60)
    assert parse_gps({GPS_LAT: (0, 0, 0), GPS_LAT_REF: "N", GPS_LON: (0, 0, 0), GPS_LON_REF: "E"})[0] is None
    # no hemisphere and a positive value: the sign is unknown
    no_ref = _gps(10.0, 20.0)
    del no_ref[GPS_LAT_REF]
    assert parse_gps(no_ref) == (None, None, None)
    # altitude below sea level, and without a position no altitude
    g = {**_gps(31.5, 35.5), GPS_ALT: 430.0, GPS_ALT_REF: 1}
    assert parse_gps(g)[2] == -430.0
    assert parse_gps({GPS_ALT: 100.0}) == (None, None, None)


def test_focal_px_rules():
    # 35 mm equivalent scales by the image diagonal (CIPA DC-004)
    f = focal_px_from_exif(4000, 3000, {"focal_35mm": 28.0})
    assert f == pytest.approx(28.0 / FULL_FRAME_DIAGONAL_MM * 5000.0)
    # focal-plane resolution is exact and follows a resize of the stored image
    f = focal_px_from_exif(2000, 1500, {"focal_mm": 10.0, "fp_xres": 4000.0, "fp_unit": 3, "exif_width": 4000, "exif_height": 3000})
    assert f == pytest.approx(10.0 * 400.0 * 0.5)
    # the two disagree by more than 25 %: the focal-plane values are taken for bogus
    bogus = focal_px_from_exif(4000, 3000, {"focal_mm": 4.0, "focal_35mm": 28.0, "fp_xres": 100000.0, "fp_unit": 3})
    assert bogus == pytest.approx(28.0 / FULL_FRAME_DIAGONAL_MM * 5000.0)
    assert focal_px_from_exif(4000, 3000, {}) is None
    assert focal_px_from_exif(4000, 3000, {"focal_35mm": 0.01}) is None  # absurd: 0.2 px


def test_oriented_size():
    assert oriented_size(640, 480, 6) == (480, 640)
    assert oriented_size(640, 480, 8) == (480, 640)
    assert oriented_size(640, 480, 3) == (640, 480)
    assert oriented_size(640, 480, None) == (640, 480)


def test_parse_exif_of_a_pil_image_equals_the_mapping_core():
    ex = Image.Exif()
    ex[TAG_ORIENTATION] = 3
    ex[TAG_MAKE] = "Nikon"
    ex.get_ifd(IFD_EXIF)[TAG_FOCAL_LENGTH] = 18.0
    buf = io.BytesIO()
    Image.fromarray(np.zeros((20, 30, 3), np.uint8)).save(buf, "JPEG", exif=ex)
    im = Image.open(io.BytesIO(buf.getvalue()))
    got = parse_exif(im)
    assert got["orientation"] == 3 and got["make"] == "Nikon" and math.isclose(got["focal_mm"], 18.0)
    exif = im.getexif()
    assert got == exif_fields(exif, exif.get_ifd(IFD_EXIF), {})
    # no EXIF at all
    buf = io.BytesIO()
    Image.fromarray(np.zeros((20, 30, 3), np.uint8)).save(buf, "PNG")
    assert parse_exif(Image.open(buf)) == dict.fromkeys(EXIF_FIELDS)
