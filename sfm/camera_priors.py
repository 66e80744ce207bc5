"""What a component's cameras start from: each photo's focal prior and which photos share one
camera (pure functions over the image table's arrays)."""

from __future__ import annotations

import os

import numpy as np


def focal_priors(mode: str, exif_focal_px: np.ndarray, vanishing_focal_px: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Each photo's focal length prior and where it comes from (see ``focal_prior``).

    Parameters
    ----------
    mode : {'auto', 'exif', 'none'}
    exif_focal_px, vanishing_focal_px : (N,) float
        NaN where unknown.

    Returns
    -------
    focal_px : (N,) float64
        NaN: no prior.
    source : (N,) object
        'exif', 'vanishing' or 'none'.
    """
    ex = np.asarray(exif_focal_px, np.float64)
    vp = np.asarray(vanishing_focal_px, np.float64)
    has_ex = np.isfinite(ex) & (ex > 0)
    has_vp = np.isfinite(vp) & (vp > 0)
    if mode == "none":
        return np.full(len(ex), np.nan), np.full(len(ex), "none", dtype=object)
    use_vp = ~has_ex & has_vp if mode == "auto" else np.zeros(len(ex), bool)
    focal = np.where(has_ex, ex, np.where(use_vp, vp, np.nan))
    source = np.where(has_ex, "exif", np.where(use_vp, "vanishing", "none")).astype(object)
    return focal, source


def camera_groups(mode: str, cams: dict, folder: np.ndarray | None = None) -> list[int]:
    """Camera group of each photo (same group = shared intrinsics); see ``camera_sharing``.

    In 'auto' mode photos share a camera when their size and EXIF focal length agree and so do
    their EXIF make and model. A photo whose EXIF names no make or model (stripped by a resize,
    or a camera that never wrote them, as the Lund street sequence's) shares only with photos
    of the same folder that name none either (COLMAP's ``single_camera_per_folder`` for such
    photos): one sequence of one camera gets one set of intrinsics to refine instead of one
    per photo, which is what lets a walk along a street register as one model. A photo
    without an EXIF focal length has a camera of its own.

    Parameters
    ----------
    cams : dict of the photos' image-table columns
        ``width``, ``height`` (N,) int; ``focal_px`` (N,) float (NaN unknown); ``make``,
        ``model`` (N,) str.
    folder : (N,) str, optional
        Each photo's folder (root and directory of its path); None: every photo without make
        and model has a camera of its own.
    """
    width, height, focal_px = cams["width"], cams["height"], cams["focal_px"]
    make, model = cams["make"], cams["model"]
    n = len(width)
    if mode == "per-image":
        return list(range(n))
    keys: dict[tuple, int] = {}
    out = []
    for k in range(n):
        if mode == "single":
            key = (int(width[k]), int(height[k]))
        elif not np.isfinite(focal_px[k]):
            key = ("own", k)
        elif make[k] and model[k]:
            key = (int(width[k]), int(height[k]), round(float(focal_px[k]), 3), make[k], model[k])
        elif folder is not None and not make[k] and not model[k]:
            key = (int(width[k]), int(height[k]), round(float(focal_px[k]), 3), "folder", folder[k])
        else:
            key = ("own", k)
        out.append(keys.setdefault(key, len(keys)))
    return out


def photo_folders(root: np.ndarray, path: np.ndarray) -> np.ndarray:
    """(N,) object: the folder of each photo (its root and the directory of its path)."""
    return np.array([f"{r}/{os.path.dirname(p)}" for r, p in zip(root, path, strict=True)], dtype=object)
