"""Farthest-point sampling of a point cloud (the one copy: the pose network's surface regions
and the export's GDRNPP `fps_points.pkl`)."""

from __future__ import annotations

import numpy as np

STARTS = ("centroid", "box_centre")


def farthest_points(points: np.ndarray, n: int, start: str = "centroid") -> np.ndarray:
    """(n,3) farthest-point samples of points (M,3), in their units: every distance starts as
    the distance to `start` (the points' centroid, or their box centre (max + min) / 2 as
    GDRNPP's `init_center` sampling in `core/csrc/fps`), then the farthest point is taken and
    the distances lowered to it, n times (first maximum on ties). Deterministic; each prefix is
    the sample of that size; the start itself is not returned."""
    if start not in STARTS:
        raise ValueError(f"start {start!r} is not one of {STARTS}")
    pts = np.asarray(points, float)
    origin = pts.mean(0) if start == "centroid" else (pts.max(0) + pts.min(0)) / 2
    d = np.linalg.norm(pts - origin, axis=1)
    out = []
    for _ in range(min(n, len(pts))):
        i = int(np.argmax(d))
        out.append(pts[i])
        d = np.minimum(d, np.linalg.norm(pts - pts[i], axis=1))
    return np.array(out).reshape(-1, 3)
