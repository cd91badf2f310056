"""GDRNPP's dense 2D-3D correspondence files, `{im:06d}_{gt:06d}-xyz.pkl` (GDRNPP
`tools/*/..._gen_xyz.py`): a pickled {"xyz_crop": float16 (y1-y0+1, x1-x0+1, 3), model-frame
metres, zero off the object; "xyxy": [x0, y0, x1, y1] inclusive, the full mask's box}. An
instance with an empty mask gets a zero crop of the whole image.

Files are `bop.portable_pickle` pickles: they load under numpy 1.x (GDRNPP's) and 2.x, and
reading never runs code from the file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sgpose_cli.bop import portable_pickle
from sgpose_cli.errors import InvalidInputError
from sgpose_cli.geometry.camera import mask_box_xyxy


def encode(xyz: np.ndarray, mask: np.ndarray, box: list[int] | None = None) -> dict:
    """The pickle content of one instance from its (H,W,3) XYZ map (m) and full mask; box:
    the mask's inclusive [x0, y0, x1, y1] when known (found from the mask otherwise)."""
    h, w = mask.shape
    if box is None:
        box = mask_box_xyxy(mask)
    if box[0] < 0:
        return {"xyz_crop": np.zeros((h, w, 3), np.float16), "xyxy": [0, 0, w - 1, h - 1]}
    x1, y1, x2, y2 = (int(v) for v in box)
    return {"xyz_crop": xyz[y1:y2 + 1, x1:x2 + 1].astype(np.float16), "xyxy": [x1, y1, x2, y2]}


def write(path: Path, xyz: np.ndarray, mask: np.ndarray, box: list[int] | None = None) -> None:
    """Write one instance's file atomically (a portable pickle)."""
    portable_pickle.dump(path, encode(xyz, mask, box))


def load(path: Path) -> dict:
    """One file's {"xyz_crop": float16 array, "xyxy": [x0, y0, x1, y1]} (exit 3 naming the
    file when it is missing, not such a pickle, or names anything but numpy arrays)."""
    path = Path(path)
    crop = portable_pickle.load(path, "XYZ crop")
    if not isinstance(crop, dict) or not isinstance(crop.get("xyz_crop"), np.ndarray) or \
            len(crop.get("xyxy", ())) != 4:
        raise InvalidInputError(path, "expected {xyz_crop: array, xyxy: [x0, y0, x1, y1]}")
    return crop


def full_map(crop: dict, height: int, width: int, scale: float = 1.0,
             origin: tuple[int, int] = (0, 0)) -> np.ndarray:
    """(H,W,3) float32 XYZ map of a crop, times scale (1: metres, 1000: mm), zero outside it;
    the map's pixel (0, 0) is the image's pixel origin (x, y): a window of the full map."""
    out = np.zeros((height, width, 3), np.float32)
    x1, y1, x2, y2 = (int(v) for v in crop["xyxy"])
    ox, oy = origin
    a, b = max(x1, ox), max(y1, oy)                      # the crop inside the window
    c, d = min(x2 + 1, ox + width), min(y2 + 1, oy + height)
    if c > a and d > b:
        out[b - oy:d - oy, a - ox:c - ox] = \
            crop["xyz_crop"][b - y1:d - y1, a - x1:c - x1].astype(np.float32) * scale
    return out
