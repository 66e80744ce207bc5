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


def open_oriented(path: str | os.PathLike) -> Image.Image:
    """Open a photo with PIL, apply its EXIF orientation and return it in RGB or L mode.

    CMYK JPEGs (Adobe-inverted or not) are converted to RGB by PIL; 16-bit greyscale PNG/TIFF
    is scaled down to 8 bits, not clipped.
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            im = Image.open(path)
            im.load()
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
    return to_8bit_rgb(im)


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


def load_image(path: str | os.PathLike, max_size: int | None = None, grey: bool = False) -> tuple[np.ndarray, float]:
    """Decode a photo for processing.

    Parameters
    ----------
    path : path-like
        The photo file.
    max_size : int, optional
        Downscale (area interpolation) so the longer side is at most this many pixels.
    grey : bool
        Return a single channel.

    Returns
    -------
    image : ndarray
        ``(H, W, 3) uint8`` RGB, or ``(H, W) uint8`` when ``grey``.
    scale : float
        ``processed_px / original_px`` (1.0 when not resized); divide processed pixel
        coordinates by it to get coordinates in the oriented full-resolution image.
    """
    im = open_oriented(path)
    a = np.asarray(im, dtype=np.uint8)
    scale = 1.0
    h, w = a.shape[:2]
    if max_size is not None and max(h, w) > max_size:
        scale = max_size / float(max(h, w))
        nw, nh = max(1, round(w * scale)), max(1, round(h * scale))
        a = cv2.resize(a, (nw, nh), interpolation=cv2.INTER_AREA)
        # use the realised scale along the longer side
        scale = (nw / w) if w >= h else (nh / h)
    if grey:
        a = cv2.cvtColor(a, cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(a), scale
