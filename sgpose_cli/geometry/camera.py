"""Pinhole projection in the OpenCV convention (pixel centres at integer coordinates)."""

from __future__ import annotations

import numpy as np


def transform_pts(pts: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """R x + t for points (N,3); t may be (3,) or (3,1)."""
    return pts @ np.asarray(R).T + np.asarray(t).reshape(1, 3)


def project_pts(pts: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Pixel coordinates (N,2) of model points (N,3) under pose R, t (bop_toolkit `project_pts`)."""
    pc = transform_pts(pts, R, t)
    uvw = pc @ np.asarray(K).T
    return uvw[:, :2] / uvw[:, 2:3]


def backproject_pixels(xs: np.ndarray, ys: np.ndarray, z: np.ndarray, K: np.ndarray,
                       R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Model-frame points (N, 3) of pixels (xs, ys) at z-depth z (the unit of t)."""
    rays = np.linalg.solve(K, np.stack([xs, ys, np.ones_like(xs)]).astype(np.float64))
    cam = rays.T * np.asarray(z, np.float64)[:, None]
    return (cam - t) @ R                    # R^T (x_cam - t), row vectors


def bbox_from_mask(mask: np.ndarray, offset: tuple[int, int] = (0, 0)) -> list[int]:
    """[x, y, w, h] with w = max - min (bop_toolkit `misc.calc_2d_bbox`); [-1]*4 when empty."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return [-1, -1, -1, -1]
    x0, y0 = int(xs.min()) + offset[0], int(ys.min()) + offset[1]
    return [x0, y0, int(xs.max()) - int(xs.min()), int(ys.max()) - int(ys.min())]
