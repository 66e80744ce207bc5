"""Decoding photos the same way in every stage.

Every stage that looks at pixels (features, scene descriptors, summaries) calls
:func:`load_image`, so EXIF orientation, CMYK and 16-bit inputs and resizing are handled once.
Pixel coordinates in placemine are always in the *oriented* image at full resolution
(``images.width`` x ``images.height``).
"""

from __future__ import annotations

import math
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


def open_oriented(path: str | os.PathLike, draft_size: int | None = None) -> Image.Image:
    """See :func:`open_oriented_scaled` (the image alone)."""
    return open_oriented_scaled(path, draft_size)[0]


def open_oriented_scaled(path: str | os.PathLike, draft_size: int | None = None) -> tuple[Image.Image, float]:
    """Open a photo with PIL, apply its EXIF orientation and return it in RGB or L mode.

    CMYK JPEGs (Adobe-inverted or not) are converted to RGB by PIL; 16-bit greyscale PNG/TIFF
    is scaled down to 8 bits, not clipped. With ``draft_size``, a JPEG is decoded at the
    smallest power-of-two reduction whose longer side is still at least ``draft_size``
    (libjpeg's DCT scaling: a 1,600-pixel photo decodes in a quarter of the time at half size).

    Returns
    -------
    image : PIL.Image
    scale : float
        Decoded pixels per pixel of the file (1.0 without a draft), along the longer side.
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            im = Image.open(path)
            w0, h0 = im.size
            if draft_size is not None and im.format == "JPEG":
                k = max(1.0, max(w0, h0) / float(draft_size))
                im.draft(im.mode, (math.ceil(w0 / k), math.ceil(h0 / k)))
            im.load()
            scale = (im.size[0] / w0) if w0 >= h0 else (im.size[1] / h0)
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as e:
        raise ImageDecodeError(bomb_message(e)) from None
    except OSError as e:
        raise ImageDecodeError(f"cannot decode image: {e}") from None
    except (ValueError, SyntaxError) as e:
        raise ImageDecodeError(f"cannot decode image: {e}") from None
    try:
        im = ImageOps.exif_transpose(im)
    except Exception:  # a broken orientation tag must not lose the photo
        pass
    return to_8bit_rgb(im), scale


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
        Let a JPEG decode at a reduced size first (see :func:`open_oriented`): faster, and
        the area resize to ``max_size`` sees a slightly softer image.

    Returns
    -------
    image : ndarray
        ``(H, W, 3) uint8`` RGB, or ``(H, W) uint8`` when ``grey``.
    scale : float
        ``processed_px / original_px`` (1.0 when not resized); divide processed pixel
        coordinates by it to get coordinates in the oriented full-resolution image.
    """
    im, scale = open_oriented_scaled(path, max_size if draft else None)
    a = np.asarray(im, dtype=np.uint8)
    h, w = a.shape[:2]
    if max_size is not None and max(h, w) > max_size:
        s = max_size / float(max(h, w))
        nw, nh = max(1, round(w * s)), max(1, round(h * s))
        a = cv2.resize(a, (nw, nh), interpolation=cv2.INTER_AREA)
        # use the realised scale along the longer side
        scale *= (nw / w) if w >= h else (nh / h)
    if grey:
        a = cv2.cvtColor(a, cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(a), scale
