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


def bbox_from_mask(mask: np.ndarray, offset: tuple[int, int] = (0, 0)) -> list[int]:
    """[x, y, w, h] with w = max - min (bop_toolkit `misc.calc_2d_bbox`); [-1]*4 when empty."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return [-1, -1, -1, -1]
    x0, y0 = int(xs.min()) + offset[0], int(ys.min()) + offset[1]
    return [x0, y0, int(xs.max()) - int(xs.min()), int(ys.max()) - int(ys.min())]
