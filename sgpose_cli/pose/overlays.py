"""Pose overlays: predicted (green) and GT (blue) 3D boxes of the object projected into the
image, cropped to the object, as a PNG sheet."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sgpose_cli.geometry.camera import project_pts


def box_corners(lo: np.ndarray, size: np.ndarray) -> np.ndarray:
    """(8,3) corners of a box (m)."""
    return np.array([[lo[0] + i * size[0], lo[1] + j * size[1], lo[2] + k * size[2]]
                     for i in (0, 1) for j in (0, 1) for k in (0, 1)])


EDGES = [(0, 1), (0, 2), (1, 3), (2, 3), (4, 5), (4, 6), (5, 7), (6, 7), (0, 4), (1, 5),
         (2, 6), (3, 7)]


@dataclass
class PoseOverlay:
    """One estimate to draw: the image (H,W,3 uint8), K, the estimated and GT poses (R, t mm),
    the ROI box [x, y, w, h] px, the object's box corners (8,3) m, a label."""

    img: np.ndarray
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    R_gt: np.ndarray
    t_gt: np.ndarray
    bbox: list
    corners: np.ndarray
    label: str


def overlay_sheet(path: Path, items: list[PoseOverlay], n: int = 6) -> None:
    """The first n items with their GT (blue) and estimated (green) boxes, cropped to the
    object, one row each."""
    import cv2

    from sgpose_cli.figures import Panel, save_grid
    tiles = []
    for it in items[:n]:
        img = it.img.copy()
        for (R, t), col in (((it.R_gt, it.t_gt), (40, 90, 255)), ((it.R, it.t), (40, 220, 40))):
            uv = project_pts(it.corners, it.K, R, np.asarray(t).reshape(3) / 1000.0)
            for a, b in EDGES:
                cv2.line(img, tuple(int(v) for v in uv[a]), tuple(int(v) for v in uv[b]), col, 2)
        x, y, w, h = (int(v) for v in it.bbox)
        m = max(w, h)
        cy, cx = y + h // 2, x + w // 2
        crop = img[max(0, cy - m):cy + m, max(0, cx - m):cx + m]
        tiles.append(Panel(cv2.resize(crop, (256, 256))))
    if tiles:
        save_grid(path, [tiles], [it.label for it in items[:n]], tile_in=2.4)
