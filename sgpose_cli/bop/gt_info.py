"""One `scene_gt_info.json` entry from an instance's masks, with bop_toolkit's keys and quirks
(`scripts/calc_gt_info.py`, `docs/bop_datasets_format.md`): bboxes are [x, y, w, h] with
w = max - min; `bbox_obj` and `px_count_all` come from the whole silhouette, parts outside the
image included (the toolkit renders a 3x canvas); both bboxes are [-1, -1, -1, -1] when no
pixel is visible; `visib_fract = px_count_visib / px_count_all` (0 when px_count_all is 0)."""

from __future__ import annotations

import numpy as np

from sgpose_cli.geometry.camera import EMPTY_BOX, bbox_from_mask


def gt_info_entry(px_count_all: int, bbox_obj: list[int], full_in_image: np.ndarray,
                  visib: np.ndarray, valid: np.ndarray | None = None) -> dict:
    """The entry of one instance: px_count_all and bbox_obj of its whole silhouette,
    full_in_image and visib (H,W bool) its full and visible masks in the image; valid (H,W
    bool) where the depth is valid (default: everywhere)."""
    px_valid = int((full_in_image & valid).sum()) if valid is not None else \
        int(full_in_image.sum())
    return gt_info_from_counts(px_count_all, bbox_obj, int(visib.sum()), px_valid,
                               bbox_from_mask(visib))


def gt_info_from_counts(px_count_all: int, bbox_obj: list[int], px_visib: int, px_valid: int,
                        bbox_visib: list[int]) -> dict:
    """The same entry from counts already made: bbox_visib [x, y, w, h] of the visible mask."""
    return {
        "bbox_obj": list(bbox_obj) if px_visib > 0 else list(EMPTY_BOX),
        "bbox_visib": list(bbox_visib) if px_visib > 0 else list(EMPTY_BOX),
        "px_count_all": int(px_count_all),
        "px_count_valid": int(px_valid),
        "px_count_visib": int(px_visib),
        "visib_fract": float(px_visib / px_count_all) if px_count_all > 0 else 0.0,
    }
