"""Pinhole projection in the OpenCV convention (pixel centres at integer coordinates), and the
three box conventions with their converters:

- inclusive xyxy `[x0, y0, x1, y1]`: the first and last pixel column and row of a mask (GDRNPP's
  `xyxy` of an XYZ crop), in the image; `EMPTY_BOX` when the mask is empty;
- BOP xywh `[x, y, w, h]` with w = x1 - x0 (bop_toolkit `misc.calc_2d_bbox`, the `bbox_obj` and
  `bbox_visib` of scene_gt_info.json); `EMPTY_BOX` when empty, as bop_toolkit writes it;
- the sentinel `EMPTY_BOX = [-1, -1, -1, -1]` in both.
"""

from __future__ import annotations

import numpy as np


def transform_pts(pts: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """R x + t for points (N,3); t may be (3,) or (3,1)."""
    return pts @ np.asarray(R).T + np.asarray(t).reshape(1, 3)


def project_cam(pc: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixel coordinates (N,2) of camera-frame points (N,3), z > 0."""
    uvw = pc @ np.asarray(K).T
    return uvw[:, :2] / uvw[:, 2:3]


def project_pts(pts: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Pixel coordinates (N,2) of model points (N,3) under pose R, t (bop_toolkit `project_pts`)."""
    return project_cam(transform_pts(pts, R, t), K)


def project_centre(K: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(2,) pixel of the model origin at translation t (3,), any unit."""
    return project_cam(np.asarray(t, np.float64).reshape(1, 3), K)[0]


def camera_directions(poses: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """(n,3) distance (the unit of t), elevation over the model's XY plane and azimuth (rad;
    model frame, +Z up) of the camera centre -R^T t of each model-to-camera pose (R (3,3),
    t (3,))."""
    C = np.array([-np.asarray(R, float).reshape(3, 3).T @ np.asarray(t, float).reshape(3)
                  for R, t in poses]).reshape(-1, 3)
    d = np.linalg.norm(C, axis=1)
    return np.stack([d, np.arcsin(np.clip(C[:, 2] / d, -1, 1)),
                     np.arctan2(C[:, 1], C[:, 0])], 1)


def nearest_pixels(pts: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray, width: int,
                   height: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Nearest pixel of each point (N,3) of a width x height image: (ok, u, v, z), where ok
    marks the points in front of the camera (z > 0) whose pixel lies in the image, u and v are
    the pixel column and row (-1 for the others) and z the camera depth (the unit of t)."""
    pc = transform_pts(pts, R, t)
    z = pc[:, 2]
    ok = z > 0
    u = np.full(len(pts), -1, np.int64)
    v = np.full(len(pts), -1, np.int64)
    uvw = pc[ok] @ np.asarray(K).T
    u[ok] = np.round(uvw[:, 0] / uvw[:, 2])
    v[ok] = np.round(uvw[:, 1] / uvw[:, 2])
    ok &= (u >= 0) & (v >= 0) & (u < width) & (v < height)
    u[~ok] = -1
    v[~ok] = -1
    return ok, u, v, z


def backproject_pixels(xs: np.ndarray, ys: np.ndarray, z: np.ndarray, K: np.ndarray,
                       R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Model-frame points (N, 3) of pixels (xs, ys) at z-depth z (the unit of t)."""
    rays = np.linalg.solve(K, np.stack([xs, ys, np.ones_like(xs)]).astype(np.float64))
    cam = rays.T * np.asarray(z, np.float64)[:, None]
    return (cam - t) @ R                    # R^T (x_cam - t), row vectors


EMPTY_BOX = [-1, -1, -1, -1]


def mask_box_xyxy(mask: np.ndarray) -> list[int]:
    """Inclusive [x0, y0, x1, y1] of a mask's pixels (in the mask's own pixels, so never
    negative); EMPTY_BOX when the mask is empty."""
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    if len(rows) == 0:
        return list(EMPTY_BOX)
    return [int(cols[0]), int(rows[0]), int(cols[-1]), int(rows[-1])]


def xyxy_to_xywh(box: list[int]) -> list[int]:
    """BOP [x, y, w = x1 - x0, h = y1 - y0] of an inclusive in-image box; EMPTY_BOX stays."""
    if box[0] < 0:
        return list(EMPTY_BOX)
    return [box[0], box[1], box[2] - box[0], box[3] - box[1]]


def xywh_to_xyxy(box) -> list:
    """Inclusive [x0, y0, x1, y1] of a BOP [x, y, w, h] (w = x1 - x0); EMPTY_BOX stays."""
    if box[0] < 0:
        return list(EMPTY_BOX)
    return [box[0], box[1], box[0] + box[2], box[1] + box[3]]


def clip_xywh(box: np.ndarray, width: int, height: int) -> np.ndarray:
    """A BOP [x, y, w, h] box (float) cut to the image's pixels [0, width-1] x [0, height-1]."""
    b = np.asarray(box, np.float64).copy()
    b[2:] = np.minimum(b[:2] + b[2:], [width - 1, height - 1]) - np.maximum(b[:2], 0)
    b[:2] = np.maximum(b[:2], 0)
    return b


def box_iou_xywh(a, b) -> float:
    """Intersection over union of two [x, y, w, h] boxes as continuous rectangles."""
    x0, y0 = max(a[0], b[0]), max(a[1], b[1])
    x1, y1 = min(a[0] + a[2], b[0] + b[2]), min(a[1] + a[3], b[1] + b[3])
    inter = max(0.0, x1 - x0) * max(0.0, y1 - y0)
    return inter / max(1e-9, a[2] * a[3] + b[2] * b[3] - inter)


def bbox_from_mask(mask: np.ndarray, offset: tuple[int, int] = (0, 0)) -> list[int]:
    """BOP [x, y, w, h] with w = max - min (bop_toolkit `misc.calc_2d_bbox`) of a mask whose
    pixel (0, 0) is the image's (offset x, offset y), as a window beyond the image border;
    EMPTY_BOX when empty."""
    box = xyxy_to_xywh(mask_box_xyxy(mask))
    return box if box[0] < 0 else [box[0] + offset[0], box[1] + offset[1], box[2], box[3]]


def coco_bbox_from_mask(mask: np.ndarray) -> list[int]:
    """COCO [x, y, w, h] with w = max - min + 1 (pixel count across; bop_toolkit
    `pycoco_utils.bbox_from_binary_mask`, which `calc_gt_coco.py` uses), EMPTY_BOX when empty.
    BOP's own boxes (`bbox_from_mask`) are one pixel narrower."""
    box = bbox_from_mask(mask)
    return box if box[0] < 0 else [box[0], box[1], box[2] + 1, box[3] + 1]
