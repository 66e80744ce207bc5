"""Decoding photos the same way in every stage.

Every stage that looks at pixels (features, scene descriptors, summaries) calls
:func:`load_image`, so EXIF orientation, CMYK and 16-bit inputs and resizing are handled once.
Pixel coordinates in placemine are always in the *oriented* image at full resolution
(``images.width`` x ``images.height``).
"""

from __future__ import annotations

import os
import warnings

import cv2
import numpy as np
from PIL import Image, ImageOps

# Decompression bombs: refuse images above this many pixels (PIL's own default is ~179 MP,
# raised to a warning at half of it); 250 MP covers every real camera and panorama stitcher
# output we expect while refusing 40k x 40k bombs.
MAX_PIXELS = 250_000_000
Image.MAX_IMAGE_PIXELS = MAX_PIXELS
# Pillow warns at open above MAX_IMAGE_PIXELS; placemine checks the size itself and refuses
# (open_reduced, index.photofiles), so the warning would only repeat that on a user's terminal
# (a 108 MP photo printed it through `query` and `explore` where the limit was Pillow's 89 MP).
warnings.filterwarnings("ignore", category=Image.DecompressionBombWarning)


class ImageDecodeError(Exception):
    """The file could not be decoded as a photo (the message says why)."""


def bomb_message(e: Exception) -> str:
    """Our own words for Pillow's decompression-bomb refusal, with placemine's limit.

    Pillow warns above ``MAX_IMAGE_PIXELS`` and raises above twice that, and its message quotes
    whichever limit was hit (500 MP for the error); the limit a user can rely on is ours.
    """
    import re

    m = re.search(r"\((\d+) pixels\)", str(e))
    size = f"{int(m.group(1)) / 1e6:.0f} MP" if m else "the image"
    return f"decompression bomb refused: {size} > {MAX_PIXELS / 1e6:.0f} MP"


def _oriented_size(im: Image.Image) -> tuple[int, int]:
    """``(width, height)`` of ``im`` once its EXIF orientation is applied (5-8 swap them)."""
    w, h = im.size
    try:
        orientation = int(im.getexif().get(0x0112, 1))
    except Exception:  # a broken EXIF block: exif_transpose below ignores it too
        orientation = 1
    return (h, w) if orientation in (5, 6, 7, 8) else (w, h)


def open_reduced(path: str | os.PathLike, reduce_to: int | None = None) -> tuple[Image.Image, tuple[int, int]]:
    """Open a photo, decoding a JPEG at a reduced scale when that still gives enough pixels.

    A 108 MP JPEG decoded in full takes 324 MB and most of a query's time, only to be shrunk
    to 1,600 px; JPEG's DCT scaling (Pillow's ``draft``) decodes at 1/2, 1/4 or 1/8 directly.

    Parameters
    ----------
    path : path-like
    reduce_to : int, optional
        The longer side the caller needs at least; the decode is reduced (by the largest of
        1/2, 1/4, 1/8 that keeps the image at least this large) only for JPEGs.

    Returns
    -------
    image : PIL.Image
        EXIF orientation applied, 8-bit RGB.
    full_size : (width, height)
        The oriented size at full resolution (what ``images.width``/``height`` hold).

    Raises
    ------
    ImageDecodeError
        Undecodable, or larger than :data:`MAX_PIXELS` (a decompression bomb).
    """
    try:
        im = Image.open(path)
        w0, h0 = im.size
        if w0 * h0 > MAX_PIXELS:
            raise ImageDecodeError(f"decompression bomb refused: {w0}x{h0} = {w0 * h0 / 1e6:.0f} MP > "
                                   f"{MAX_PIXELS / 1e6:.0f} MP")
        full = _oriented_size(im)
        if reduce_to is not None and im.format in ("JPEG", "MPO"):
            # draft() keeps the image at least this size on both axes; ask by the longer side
            side = max(1, int(reduce_to))
            req = (side, max(1, side * h0 // w0)) if w0 >= h0 else (max(1, side * w0 // h0), side)
            im.draft(im.mode if im.mode in ("RGB", "L") else None, req)
        im.load()
    except Image.DecompressionBombError as e:
        raise ImageDecodeError(bomb_message(e)) from None
    except (OSError, ValueError, SyntaxError) as e:
        raise ImageDecodeError(f"cannot decode image: {e}") from None
    try:
        im = ImageOps.exif_transpose(im)
    except Exception:  # a broken orientation tag must not lose the photo
        pass
    return to_8bit_rgb(im), full


def open_oriented(path: str | os.PathLike, draft_size: int | None = None) -> Image.Image:
    """See :func:`open_oriented_scaled` (the image alone)."""
    return open_oriented_scaled(path, draft_size)[0]


def open_oriented_scaled(path: str | os.PathLike, draft_size: int | None = None) -> tuple[Image.Image, float]:
    """Open a photo with PIL, apply its EXIF orientation and return it in RGB.

    CMYK JPEGs (Adobe-inverted or not) are converted to RGB by PIL; 16-bit greyscale PNG/TIFF
    is scaled down to 8 bits, not clipped. With ``draft_size``, a JPEG is decoded at the
    smallest power-of-two reduction whose longer side is still at least ``draft_size``
    (libjpeg's DCT scaling: a 1,600-pixel photo decodes in a quarter of the time at half size;
    :func:`open_reduced`).

    Returns
    -------
    image : PIL.Image
    scale : float
        Decoded pixels per pixel of the file (1.0 without a draft), along the longer side.
    """
    im, (w, h) = open_reduced(path, draft_size)
    return im, ((im.size[0] / w) if w >= h else (im.size[1] / h))


def thumbnail_jpeg(path: str | os.PathLike, max_px: int, quality: int = 82) -> bytes:
    """A JPEG of the photo no larger than ``max_px`` on its longer side (EXIF orientation
    applied; decoded reduced, so a 108 MP photo costs about what a 2 MP one does).

    Raises
    ------
    ImageDecodeError
    """
    import io

    im, _ = open_reduced(path, reduce_to=2 * max_px)
    im.thumbnail((max_px, max_px), Image.Resampling.LANCZOS)
    buf = io.BytesIO()
    im.save(buf, "JPEG", quality=quality, optimize=True)
    return buf.getvalue()


def to_8bit_rgb(im: Image.Image) -> Image.Image:
    """Convert any PIL mode (CMYK, I;16, I, F, P, LA, RGBA) to 8-bit RGB."""
    if im.mode in ("I;16", "I;16B", "I;16L", "I", "F"):
        a = np.asarray(im, dtype=np.float64)
        hi = a.max() if a.size else 0
        # 16-bit data: scale by the type's range (not the image max) so exposure is kept.
        scale = 65535.0 if hi > 255 else 255.0
        a8 = np.clip(a / scale * 255.0 + 0.5, 0, 255).astype(np.uint8)
        im = Image.fromarray(a8, mode="L")
    if im.mode != "RGB":
        im = im.convert("RGB")
    return im


def load_image(path: str | os.PathLike, max_size: int | None = None, grey: bool = False,
               draft: bool = False) -> tuple[np.ndarray, float]:
    """Decode a photo for processing.

    Parameters
    ----------
    path : path-like
        The photo file.
    max_size : int, optional
        Downscale (area interpolation) so the longer side is at most this many pixels.
    grey : bool
        Return a single channel.
    draft : bool
        Let a JPEG decode at a reduced size down to ``max_size`` first (see
        :func:`open_reduced`): faster, and the area resize to ``max_size`` sees a slightly
        softer image. Without it, only a JPEG of more than twice ``max_size`` decodes reduced
        (to at least twice ``max_size``: 6,400 px at 1,600), so the features of ordinary
        photos do not change while a 108 MP photo is not decoded in full.

    Returns
    -------
    image : ndarray
        ``(H, W, 3) uint8`` RGB, or ``(H, W) uint8`` when ``grey``.
    scale : float
        ``processed_px / original_px`` (1.0 when not resized); divide processed pixel
        coordinates by it to get coordinates in the oriented full-resolution image.
    """
    reduce_to = None if max_size is None else (max_size if draft else 2 * max_size)
    im, (w, h) = open_reduced(path, reduce_to)
    a = np.asarray(im, dtype=np.uint8)
    scale = 1.0
    if max_size is not None and max(h, w) > max_size:
        s = max_size / float(max(h, w))
        # the size the full-resolution photo would be resized to, whatever the decode's scale
        nw, nh = max(1, round(w * s)), max(1, round(h * s))
        if (a.shape[1], a.shape[0]) != (nw, nh):
            a = cv2.resize(a, (nw, nh), interpolation=cv2.INTER_AREA)
        # use the realised scale along the longer side
        scale = (nw / w) if w >= h else (nh / h)
    if grey:
        a = cv2.cvtColor(a, cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(a), scale
