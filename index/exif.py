"""EXIF of a photo as plain values (pure): GPS, focal length in pixels, time, camera.

The cores work on plain values: :func:`exif_fields` on the three EXIF directories as
``{tag number: value}`` mappings, :func:`parse_gps` on a GPS directory,
:func:`focal_px_from_exif` on numbers. :func:`parse_exif` only takes those directories out of
an opened PIL image. Nothing here touches the store or the file system. Anything missing or
malformed gives None, never a wrong number (see each function for the rules).
"""

from __future__ import annotations

import datetime as dt
import math
import warnings
from collections.abc import Mapping
from typing import Any

# EXIF tag numbers (EXIF 2.32); Pillow's names move between releases, the numbers do not.
TAG_MAKE, TAG_MODEL, TAG_ORIENTATION = 0x010F, 0x0110, 0x0112
TAG_DATETIME = 0x0132
TAG_ARTIST = 0x013B  # who took the photo (Flickr-era cameras let the owner set it)
TAG_BODY_SERIAL = 0xA431  # the camera's serial number (Exif 2.3 BodySerialNumber)
IFD_EXIF, IFD_GPS = 0x8769, 0x8825
TAG_DATETIME_ORIGINAL, TAG_OFFSET_ORIGINAL = 0x9003, 0x9011
TAG_FOCAL_LENGTH, TAG_FOCAL_35MM = 0x920A, 0xA405
TAG_FP_XRES, TAG_FP_YRES, TAG_FP_UNIT = 0xA20E, 0xA20F, 0xA210
TAG_PIXEL_X, TAG_PIXEL_Y = 0xA002, 0xA003
GPS_LAT_REF, GPS_LAT, GPS_LON_REF, GPS_LON, GPS_ALT_REF, GPS_ALT = 1, 2, 3, 4, 5, 6


FULL_FRAME_DIAGONAL_MM = math.hypot(36.0, 24.0)
# mm per FocalPlaneResolutionUnit (2 inch, 3 cm are the standard; 4 mm, 5 um seen in the wild)
_FP_UNIT_MM = {1: 25.4, 2: 25.4, 3: 10.0, 4: 1.0, 5: 0.001}

# The fields placemine stores, each None when absent.
EXIF_FIELDS = ("orientation", "lat_deg", "lon_deg", "alt_m", "taken_at", "focal_mm", "focal_35mm", "make",
               "model", "fp_xres", "fp_unit", "exif_width", "exif_height", "artist", "camera_serial")


def _num(v: Any) -> float | None:
    """A finite float from an EXIF number or rational, else None."""
    try:
        if isinstance(v, tuple) and len(v) == 2:  # old-style (num, den)
            if v[1] == 0:
                return None
            f = float(v[0]) / float(v[1])
        else:
            f = float(v)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return f if math.isfinite(f) else None


def _dms(v: Any) -> float | None:
    """Degrees from an EXIF (deg, min, sec) triple of rationals (or a single number)."""
    if v is None:
        return None
    if isinstance(v, list | tuple) and len(v) in (1, 2, 3) and not (
            len(v) == 2 and all(isinstance(x, int) for x in v)):
        parts = [_num(x) for x in v]
        # Nikon writes minutes as a decimal and seconds as 0/0: an undefined trailing part
        # means "not used", not an unknown position.
        while len(parts) > 1 and parts[-1] is None:
            parts[-1] = 0.0 if len(parts) == 3 or parts[-2] is not None else None
            break
        if any(p is None for p in parts):
            return None
        d, m, s = (parts + [0.0, 0.0])[:3]
        if m < 0 or s < 0 or m >= 60 or s >= 60 + 1e-6:
            return None
        return math.copysign(abs(d) + m / 60.0 + s / 3600.0, d) if d != 0 else m / 60.0 + s / 3600.0
    return _num(v)


def _ascii(v: Any) -> str | None:
    """An EXIF ASCII value as text without NULs, None when empty."""
    if v is None:
        return None
    if isinstance(v, bytes):
        v = v.decode("utf-8", "replace")
    s = str(v).replace("\x00", "").strip()
    return s or None


def _signed(value: float | None, ref: str | None, positive: str, negative: str) -> float | None:
    """A latitude or longitude signed by its hemisphere reference (``N``/``S``, ``E``/``W``).

    Without a reference the sign is unknown (None); a negative value is itself a sign.
    """
    if value is None:
        return None
    ref = (ref or "").upper()[:1]
    if ref not in (positive, negative) and value >= 0:
        return None
    return -abs(value) if ref == negative else value


def _altitude(gps: dict) -> float | None:
    """Altitude (m) of a GPS IFD, below sea level when its reference says so, None when absent
    or beyond plausible."""
    alt = _num(gps.get(GPS_ALT))
    if alt is None:
        return None
    ref = gps.get(GPS_ALT_REF)
    if isinstance(ref, bytes):
        ref = ref[:1][0] if ref else 0
    if ref in (1, "1"):
        alt = -abs(alt)
    return alt if -1000.0 <= alt <= 100_000.0 else None  # below the Dead Sea shore or above balloons


def parse_gps(gps: dict) -> tuple[float | None, float | None, float | None]:
    """Latitude, longitude (degrees, WGS84, N and E positive) and altitude (m) of a GPS IFD.

    Anything missing or malformed gives None, never a wrong number: an absent hemisphere
    reference, out-of-range values and the (0, 0) that receivers write without a fix. No
    position, no altitude.
    """
    lat = _signed(_dms(gps.get(GPS_LAT)), _ascii(gps.get(GPS_LAT_REF)), "N", "S")
    lon = _signed(_dms(gps.get(GPS_LON)), _ascii(gps.get(GPS_LON_REF)), "E", "W")
    if lat is None or lon is None or not (-90 <= lat <= 90) or not (-180 <= lon <= 180) or (
            lat == 0 and lon == 0):
        return None, None, None
    return lat, lon, _altitude(gps)


def parse_time(s: str | None) -> dt.datetime | None:
    """An EXIF date-time (``YYYY:MM:DD HH:MM:SS`` and the variants cameras write), or None
    when unparseable or outside 1900-2200 (a camera clock never set)."""
    if not s:
        return None
    for fmt in ("%Y:%m:%d %H:%M:%S", "%Y-%m-%d %H:%M:%S", "%Y:%m:%d %H:%M", "%Y-%m-%dT%H:%M:%S"):
        try:
            t = dt.datetime.strptime(s[:19].strip(), fmt)
        except ValueError:
            continue
        return t if 1900 <= t.year <= 2200 else None
    return None


def focal_px_from_exif(width: int, height: int, exif: Mapping[str, Any]) -> float | None:
    """Focal length in pixels of the (oriented) image from its EXIF, or None.

    Uses the focal-plane resolution with the true focal length when the EXIF has them (exact),
    otherwise the 35 mm-equivalent focal length scaled by the image diagonal. When both exist and
    disagree by more than 25 %, the focal-plane values are taken for bogus (common on phones).

    Parameters
    ----------
    width, height : int, the oriented image's size in pixels
    exif : mapping, as :func:`exif_fields` returns it
        ``focal_mm``, ``focal_35mm``, ``fp_xres``, ``fp_unit``, ``exif_width``,
        ``exif_height``; an absent key or None is a field the file lacks.
    """
    focal_mm, focal_35mm = exif.get("focal_mm"), exif.get("focal_35mm")
    fp_xres, fp_unit = exif.get("fp_xres"), exif.get("fp_unit")
    exif_width, exif_height = exif.get("exif_width"), exif.get("exif_height")
    long_px = float(max(width, height))
    f35 = None
    if focal_35mm is not None and focal_35mm > 0:
        # CIPA DC-004 defines the 35 mm equivalent by the angle of view on the diagonal, so
        # scale by the diagonals (43.27 mm for the 36x24 frame); on a 3:2 sensor this equals the
        # long-side ratio, on 4:3 it is ~4 % longer and matches calibrations (Sceaux: 2,865 px
        # from EXIF vs 2,906 px calibrated; the long-side rule gives 2,753).
        f35 = focal_35mm / FULL_FRAME_DIAGONAL_MM * math.hypot(width, height)
    fpl = None
    if focal_mm and focal_mm > 0 and fp_xres and fp_xres > 0 and fp_unit in _FP_UNIT_MM:
        px_per_mm = fp_xres / _FP_UNIT_MM[fp_unit]
        f_sensor_px = focal_mm * px_per_mm
        # The resolution is given for the sensor's full pixel width; rescale if the stored image
        # was resized relative to the EXIF pixel dimensions (orientation-agnostic: long sides).
        if exif_width and exif_height and exif_width > 0 and exif_height > 0:
            f_sensor_px *= long_px / float(max(exif_width, exif_height))
        fpl = f_sensor_px
    if fpl is not None and f35 is not None and abs(fpl - f35) > 0.25 * f35:
        fpl = None
    f = fpl if fpl is not None else f35
    if f is None or not (0.1 * long_px <= f <= 50.0 * long_px):
        return None
    return float(f)


def exif_fields(ifd0: Mapping[int, Any], exif_ifd: Mapping[int, Any] | None = None,
                gps_ifd: Mapping[int, Any] | None = None) -> dict[str, Any]:
    """The EXIF fields placemine stores, from the three EXIF directories.

    Parameters
    ----------
    ifd0 : mapping tag number -> value
        The main directory (orientation, make, model, date-time).
    exif_ifd : mapping, optional
        The Exif sub-directory (0x8769: original date-time, focal lengths, focal-plane
        resolution, pixel dimensions).
    gps_ifd : mapping, optional
        The GPS directory (0x8825), see :func:`parse_gps`.

    Returns
    -------
    dict
        ``orientation`` (int 1-8), ``lat_deg, lon_deg, alt_m`` (float), ``taken_at``
        (datetime), ``focal_mm, focal_35mm, fp_xres`` (float > 0), ``fp_unit`` (int),
        ``make, model, artist, camera_serial`` (str), ``exif_width, exif_height`` (int > 0);
        absent or malformed
        values are None.
    """
    sub = exif_ifd or {}
    gps = gps_ifd or {}
    out: dict[str, Any] = dict.fromkeys(EXIF_FIELDS)
    o = ifd0.get(TAG_ORIENTATION)
    out["orientation"] = int(o) if isinstance(o, int) and 1 <= o <= 8 else None
    out["make"], out["model"] = _ascii(ifd0.get(TAG_MAKE)), _ascii(ifd0.get(TAG_MODEL))
    out["artist"], out["camera_serial"] = _ascii(ifd0.get(TAG_ARTIST)), _ascii(sub.get(TAG_BODY_SERIAL))
    out["taken_at"] = parse_time(_ascii(sub.get(TAG_DATETIME_ORIGINAL)) or _ascii(ifd0.get(TAG_DATETIME)))
    f = _num(sub.get(TAG_FOCAL_LENGTH))
    out["focal_mm"] = f if f and f > 0 else None
    f35 = _num(sub.get(TAG_FOCAL_35MM))
    out["focal_35mm"] = f35 if f35 and f35 > 0 else None
    out["fp_xres"] = _num(sub.get(TAG_FP_XRES))
    u = sub.get(TAG_FP_UNIT)
    out["fp_unit"] = int(u) if isinstance(u, int) else None
    for key, tag in (("exif_width", TAG_PIXEL_X), ("exif_height", TAG_PIXEL_Y)):
        v = sub.get(tag)
        out[key] = int(v) if isinstance(v, int) and v > 0 else None
    if gps:
        out["lat_deg"], out["lon_deg"], out["alt_m"] = parse_gps(gps)
    return out


def parse_exif(im: Any) -> dict[str, Any]:
    """:func:`exif_fields` of an opened PIL image (no pixel decoding).

    A corrupt EXIF block gives no fields rather than an error: it must not lose the photo.
    """
    try:
        exif = im.getexif()
    except Exception:  # noqa: BLE001 - a corrupt EXIF block must not lose the photo
        return dict.fromkeys(EXIF_FIELDS)
    if not exif:
        return dict.fromkeys(EXIF_FIELDS)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            sub = exif.get_ifd(IFD_EXIF) or {}
        except Exception:  # noqa: BLE001
            sub = {}
        try:
            gps = exif.get_ifd(IFD_GPS) or {}
        except Exception:  # noqa: BLE001
            gps = {}
    return exif_fields(exif, sub, gps)


def oriented_size(width: int, height: int, orientation: int | None) -> tuple[int, int]:
    """(width, height) of the photo as shown: EXIF orientations 5-8 turn it by 90 degrees."""
    return (height, width) if (orientation or 1) in (5, 6, 7, 8) else (width, height)
