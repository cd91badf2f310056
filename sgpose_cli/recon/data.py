"""Training views: object crops of the selected images with background masked out, K exact.

Crop [x0, y0, x0 + w) x [y0, y0 + h) resized by s with cv2.resize: K' = `geometry.roi.warp_K`
of `resize_matrix(x0, y0, s)` (fx' = s fx, cx' = s (cx - x0 + 0.5) - 0.5 at integer pixel
centres). Poses are converted to metres here.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sgpose_cli.bop import io
from sgpose_cli.errors import InvalidInputError
from sgpose_cli.geometry.roi import resize_matrix, warp_K


@dataclass
class View:
    """One crop: image (h,w,3) in [0,1] with background 0, visible mask, ignore mask (object
    pixels hidden by something else: no loss there), K of the crop, pose (R, t in metres)."""

    im_id: int
    image: np.ndarray
    mask: np.ndarray
    ignore: np.ndarray
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    full_mask: np.ndarray | None = None
    synthetic: bool = False


def crop_box(mask: np.ndarray, pad: float) -> tuple[int, int, int]:
    """Square box (x0, y0, side) around a mask, grown by `pad` of its size on each side."""
    ys, xs = np.nonzero(mask)
    x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
    side = int(np.ceil(max(x1 - x0, y1 - y0) * (1 + 2 * pad)))
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    return int(np.floor(cx - side / 2)), int(np.floor(cy - side / 2)), side


def _crop(img: np.ndarray, x0: int, y0: int, side: int) -> np.ndarray:
    """Crop with zero padding where the box leaves the image."""
    h, w = img.shape[:2]
    out = np.zeros((side, side) + img.shape[2:], img.dtype)
    ix0, iy0, ix1, iy1 = max(x0, 0), max(y0, 0), min(x0 + side, w), min(y0 + side, h)
    if ix1 > ix0 and iy1 > iy0:
        out[iy0 - y0:iy1 - y0, ix0 - x0:ix1 - x0] = img[iy0:iy1, ix0:ix1]
    return out


def crop_size(side: int, resolution: int, min_resolution: int = 0) -> int:
    """Training side (px) of a native crop of `side` px: `resolution` if > 0, else the native
    side raised to `min_resolution` (small objects are upsampled, larger ones stay native)."""
    if resolution > 0:
        return resolution
    return max(side, min_resolution)


def load_view(ds_root: Path, rec: dict[str, Any], resolution: int, pad: float,
              min_resolution: int = 0) -> View:
    """Crop one views-file record; needs its `mask_visib` (and uses `mask` when present)."""
    import cv2

    mpath = ds_root / rec["mask_visib"]
    if not mpath.is_file():
        raise InvalidInputError(mpath, "visible mask is missing (run `sgpose masks` to render "
                                       "masks from the dataset's meshes)")
    img = io.read_image(ds_root / rec["rgb"])
    vis = io.read_mask(mpath)
    fpath = ds_root / rec["mask"]
    full = io.read_mask(fpath) if fpath.is_file() else vis
    if not vis.any():
        raise InvalidInputError(mpath, "visible mask is empty")
    x0, y0, side = crop_box(full | vis, pad)
    size = crop_size(side, resolution, min_resolution)
    s = size / side
    K = warp_K(np.asarray(rec["cam_K"], float).reshape(3, 3), resize_matrix(x0, y0, s))
    ci = _crop(img, x0, y0, side)
    cv = _crop(vis.astype(np.float32), x0, y0, side)
    cf = _crop(full.astype(np.float32), x0, y0, side)
    if size != side:
        interp = cv2.INTER_AREA if size < side else cv2.INTER_LINEAR
        ci = cv2.resize(ci, (size, size), interpolation=interp)
        cv = cv2.resize(cv, (size, size), interpolation=interp)
        cf = cv2.resize(cf, (size, size), interpolation=interp)
    mask = cv > 0.5
    fullm = cf > 0.5
    image = ci.astype(np.float32) / 255.0 * mask[..., None]
    R = np.asarray(rec["cam_R_m2c"], float).reshape(3, 3)
    t = np.asarray(rec["cam_t_m2c"], float).reshape(3) / 1000.0
    return View(int(rec["im_id"]), image, mask, fullm & ~mask, K, R, t, full_mask=fullm)
