"""Masks, pixel counts and boxes of every instance of a joint render in one parallel pass
(numba), instead of a dozen full-image numpy passes per instance.

From the maps of `splat.instances.render_instances` and the threshold `thr`:
- owner (H,W) int32: the channel holding the largest share of the pixel's blend weight (the
  first one on ties, as `np.argmax`) where the scene's alpha > thr, -1 elsewhere;
- full (n,H,W) bool: instance i's own alpha > thr, or i owns the pixel (a full mask always
  holds the visible one);
- per instance: visible / full / valid pixel counts (valid: full and the scene's depth > 0)
  and the inclusive in-image boxes [x0, y0, x1, y1] of the visible and full masks ([-1]*4
  when empty).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

# columns of the per-row and per-instance statistics
N_VIS, N_FULL, N_VALID, VX0, VX1, FX0, FX1 = range(7)


@njit(cache=True, parallel=True)
def _rows(alpha, share, inst_alpha, depth, thr, n, owner, full, rows):
    H, W, C = share.shape
    for y in prange(H):
        for i in range(n):
            rows[y, i, VX0] = W
            rows[y, i, FX0] = W
            rows[y, i, VX1] = -1
            rows[y, i, FX1] = -1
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
                    rows[y, i, VX0] = min(rows[y, i, VX0], x)
                    rows[y, i, VX1] = x
                if f:
                    rows[y, i, N_FULL] += 1
                    rows[y, i, FX0] = min(rows[y, i, FX0], x)
                    rows[y, i, FX1] = x
                    if o >= 0 and depth[y, x] > 0:
                        rows[y, i, N_VALID] += 1


def _box(rows: np.ndarray, count: int, x0: int, x1: int) -> list[int]:
    """Inclusive [x0, y0, x1, y1] of the rows with pixels; [-1]*4 when none."""
    ys = np.flatnonzero(rows[:, count] > 0)
    if len(ys) == 0:
        return [-1, -1, -1, -1]
    return [int(rows[ys, x0].min()), int(ys[0]), int(rows[ys, x1].max()), int(ys[-1])]


def instance_masks(alpha: np.ndarray, share: np.ndarray, inst_alpha: np.ndarray,
                   depth: np.ndarray, thr: float, n: int) -> dict:
    """owner (H,W), full (n,H,W) and per instance `stats` dicts (counts, boxes) of the first
    n channels; alpha (H,W), share and inst_alpha (H,W,C), depth (H,W) the scene's."""
    H, W = alpha.shape
    owner = np.empty((H, W), np.int32)
    full = np.empty((n, H, W), np.bool_)
    rows = np.zeros((H, n, 7), np.int64)
    _rows(alpha, share, inst_alpha, depth, thr, n, owner, full, rows)
    stats = []
    for i in range(n):
        r = rows[:, i]
        stats.append({"n_visib": int(r[:, N_VIS].sum()), "n_full": int(r[:, N_FULL].sum()),
                      "n_valid": int(r[:, N_VALID].sum()),
                      "box_visib": _box(r, N_VIS, VX0, VX1),
                      "box_full": _box(r, N_FULL, FX0, FX1)})
    return {"owner": owner, "full": full, "stats": stats}
