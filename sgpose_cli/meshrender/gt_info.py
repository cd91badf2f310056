"""Per-instance full masks, visible masks and `scene_gt_info` entries from meshes at GT poses.

Keys and quirks follow bop_toolkit `scripts/calc_gt_info.py` and `docs/bop_datasets_format.md`:
the full silhouette is rendered on the 3x canvas; bboxes are [x, y, w, h] with w = max - min and
both are [-1, -1, -1, -1] when no pixel is visible. Visibility comes from the instance-id
z-buffer of the modelled objects (exact, no depth-delta test); unmodelled occluders in real
images are not seen, so a dataset's stored `visib_fract` (from real depth) stays the truth.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from sgpose_cli.bop.io import Model
from sgpose_cli.bop.gt_info import gt_info_entry
from sgpose_cli.geometry.camera import EMPTY_BOX, bbox_from_mask
from sgpose_cli.meshrender.render import render_meshes, silhouette_window


def instance_gt(models: Sequence[Model], poses: Sequence[tuple[np.ndarray, np.ndarray]],
                K: np.ndarray, width: int, height: int, n_annotated: int | None = None,
                backend: str = "zbuffer") -> list[dict]:
    """For each annotated instance: `mask` and `mask_visib` (HxW bool) and its gt_info dict.

    Instances beyond `n_annotated` are occluders only (e.g. distractors of the example data).
    """
    n = len(models) if n_annotated is None else n_annotated
    scene = render_meshes(models, poses, K, width, height, backend=backend, maps=("inst",))
    inst = scene["inst"]
    out = []
    for i in range(n):
        R, t = poses[i]
        full_img = np.zeros((height, width), bool)
        px_all, bbox_obj_full = 0, list(EMPTY_BOX)
        win = silhouette_window(models[i], R, t, K, width, height)
        if win is not None:
            big = render_meshes([models[i]], [poses[i]], K, width, height, window=win,
                                backend=backend, maps=("inst",))["inst"] >= 0
            px_all = int(big.sum())
            bbox_obj_full = bbox_from_mask(big, offset=(win[0], win[1]))
            # Paste the in-image part of the window.
            x0, y0, w, h = win
            ix0, iy0 = max(x0, 0), max(y0, 0)
            ix1, iy1 = min(x0 + w, width), min(y0 + h, height)
            if ix1 > ix0 and iy1 > iy0:
                full_img[iy0:iy1, ix0:ix1] = big[iy0 - y0:iy1 - y0, ix0 - x0:ix1 - x0]
        visib = inst == i
        # No real depth: the rendered scene depth is valid wherever the silhouette is.
        info = gt_info_entry(px_all, bbox_obj_full, full_img, visib)
        out.append({"mask": full_img, "mask_visib": visib, "info": info})
    return out
