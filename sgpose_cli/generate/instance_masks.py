"""Masks and pixel counts of every instance of a joint render in one parallel pass (numba),
instead of a dozen full-image numpy passes per instance; boxes from the masks.

From the maps of `splat.instances.render_instances` and the threshold `thr`:
- owner (H,W) int32: the channel holding the largest share of the pixel's blend weight (the
  first one on ties, as `np.argmax`) where the scene's alpha > thr, -1 elsewhere;
- full (n,H,W) bool: instance i's own alpha > thr, or i owns the pixel (a full mask always
  holds the visible one);
- visib (n,H,W) bool: owner == i;
- per instance: visible / full / valid pixel counts (valid: full and the scene's depth > 0)
  and the inclusive in-image boxes [x0, y0, x1, y1] of the visible and full masks
  (`geometry.camera.mask_box_xyxy`, EMPTY_BOX when empty).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from sgpose_cli.geometry.camera import mask_box_xyxy

# columns of the per-row and per-instance counts
N_VIS, N_FULL, N_VALID = range(3)


@njit(cache=True, parallel=True)
def _rows(alpha, share, inst_alpha, depth, thr, n, owner, full, rows):
    H, W, C = share.shape
    for y in prange(H):
        for x in range(W):
            o = -1
            if alpha[y, x] > thr:
                o = 0
                for c in range(1, C):
                    if share[y, x, c] > share[y, x, o]:
                        o = c
            owner[y, x] = o
            for i in range(n):
                vis = o == i
                f = vis or inst_alpha[y, x, i] > thr
                full[i, y, x] = f
                if vis:
                    rows[y, i, N_VIS] += 1
                if f:
                    rows[y, i, N_FULL] += 1
                    if o >= 0 and depth[y, x] > 0:
                        rows[y, i, N_VALID] += 1


def instance_masks(alpha: np.ndarray, share: np.ndarray, inst_alpha: np.ndarray,
                   depth: np.ndarray, thr: float, n: int) -> dict:
    """owner (H,W), full and visib (n,H,W) and per instance `stats` dicts (counts, boxes) of
    the first n channels; alpha (H,W), share and inst_alpha (H,W,C), depth (H,W) the scene's."""
    H, W = alpha.shape
    owner = np.empty((H, W), np.int32)
    full = np.empty((n, H, W), np.bool_)
    rows = np.zeros((H, n, 3), np.int64)
    _rows(alpha, share, inst_alpha, depth, thr, n, owner, full, rows)
    visib = owner[None] == np.arange(n, dtype=np.int32)[:, None, None]
    counts = rows.sum(0)
    stats = [{"n_visib": int(counts[i, N_VIS]), "n_full": int(counts[i, N_FULL]),
              "n_valid": int(counts[i, N_VALID]), "box_visib": mask_box_xyxy(visib[i]),
              "box_full": mask_box_xyxy(full[i])} for i in range(n)]
    return {"owner": owner, "full": full, "visib": visib, "stats": stats}
