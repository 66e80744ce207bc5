"""The EXIF block (focal length, GPS, time) and JPEG writing of the synthetic photos.
"""

from __future__ import annotations

import io
import math
import os
from pathlib import Path

import numpy as np
from PIL import Image
from PIL.TiffImagePlugin import IFDRational

from index.exif import FULL_FRAME_DIAGONAL_MM

# Sensor width behind the EXIF focal length (a 1/1.7" compact); any value works as long as
# FocalPlaneXResolution is written consistently with it.
SENSOR_WIDTH_MM = 7.6
# EXIF tags.
TAG_MAKE, TAG_MODEL, TAG_ORIENTATION = 0x010F, 0x0110, 0x0112
TAG_ARTIST = 0x013B
IFD_EXIF, IFD_GPS = 0x8769, 0x8825
TAG_DATETIME_ORIGINAL = 0x9003
TAG_FOCAL_LENGTH = 0x920A
TAG_FP_XRES, TAG_FP_YRES, TAG_FP_UNIT = 0xA20E, 0xA20F, 0xA210
TAG_FOCAL_35MM = 0xA405
TAG_PIXEL_X, TAG_PIXEL_Y = 0xA002, 0xA003


def _dms(value_deg: float) -> tuple[IFDRational, IFDRational, IFDRational]:
    v = abs(value_deg)
    d = int(v)
    m = int((v - d) * 60)
    s = (v - d - m / 60.0) * 3600.0
    s_num = round(s * 10000)
    if s_num >= 600000:  # rounding carried into the next minute
        s_num -= 600000
        m += 1
        if m == 60:
            m, d = 0, d + 1
    return IFDRational(d, 1), IFDRational(m, 1), IFDRational(s_num, 10000)


def make_exif(size: tuple[int, int], focal_px: float | None, taken_at: str,
              gps: tuple[float, float, float] | None, model: str = "synthcam",
              artist: str | None = None) -> bytes:
    """EXIF bytes: Make/Model, Orientation, DateTimeOriginal, focal length and, optionally, GPS
    and Artist (``placemine synth --time-span`` names each photo's photographer and camera).

    ``focal_px = FocalLength_mm * FocalPlaneXResolution / 10`` (resolution in pixels per cm);
    ``focal_px`` None writes no focal length tag at all (nor the focal plane resolution and the
    35 mm equivalent), as a photo whose EXIF lost it.
    """
    width, height = size
    ex = Image.Exif()
    ex[TAG_MAKE] = "placemine"
    ex[TAG_MODEL] = model
    ex[TAG_ORIENTATION] = 1
    if artist is not None:
        ex[TAG_ARTIST] = artist
    e = ex.get_ifd(IFD_EXIF)
    e[TAG_DATETIME_ORIGINAL] = taken_at
    if focal_px is not None:
        _focal_tags(e, width, height, focal_px)
    e[TAG_PIXEL_X] = int(width)
    e[TAG_PIXEL_Y] = int(height)
    if gps is not None:
        lat, lon, alt = gps
        g = ex.get_ifd(IFD_GPS)
        g[0] = b"\x02\x03\x00\x00"  # GPSVersionID 2.3
        g[1] = "N" if lat >= 0 else "S"
        g[2] = _dms(lat)
        g[3] = "E" if lon >= 0 else "W"
        g[4] = _dms(lon)
        g[5] = b"\x00" if alt >= 0 else b"\x01"
        g[6] = IFDRational(round(abs(alt) * 1000), 1000)
    return ex.tobytes()


def _focal_tags(e, width: int, height: int, focal_px: float) -> None:
    e[TAG_FOCAL_LENGTH] = IFDRational(round(focal_px * SENSOR_WIDTH_MM / width * 10000), 10000)
    res = IFDRational(round(width * 10.0 / SENSOR_WIDTH_MM * 1000), 1000)  # pixels per cm
    e[TAG_FP_XRES] = res
    e[TAG_FP_YRES] = res
    e[TAG_FP_UNIT] = 3
    # CIPA DC-004: the 35 mm equivalent keeps the diagonal angle of view (43.27 mm diagonal).
    e[TAG_FOCAL_35MM] = round(focal_px * FULL_FRAME_DIAGONAL_MM / math.hypot(width, height))


def save_jpeg(path: Path, pix: np.ndarray, quality: int, exif: bytes) -> None:
    buf = io.BytesIO()
    Image.fromarray(pix).save(buf, "JPEG", quality=int(quality), exif=exif)
    tmp = path.with_suffix(".tmp")
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)
