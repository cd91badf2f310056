"""Pose parametrisations of GDR-Net / GDRNPP: the continuous 6D rotation (Zhou et al. 2019) as
an allocentric rotation, the scale-invariant translation (SITE), dynamic zoom-in ROI boxes and
their crops (GDRNPP `core/utils/data_utils.py`, `lib/pysixd/RT_transform.py`); the crop itself
and its intrinsics are `geometry.roi`'s.

Conventions: OpenCV camera, row-major R, translations in metres inside the network code.
"""

from __future__ import annotations

import numpy as np
import torch

from sgpose_cli.geometry.camera import project_centre
from sgpose_cli.geometry.roi import roi_window

EPS = 1e-8


def rot6d_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """(B,6) -> (B,3,3): x = a1/|a1|, z = x cross a2 normalised, y = z cross x, columns x y z."""
    a1, a2 = d6[:, 0:3], d6[:, 3:6]
    x = a1 / a1.norm(dim=1, keepdim=True).clamp_min(EPS)
    z = torch.linalg.cross(x, a2, dim=1)
    z = z / z.norm(dim=1, keepdim=True).clamp_min(EPS)
    y = torch.linalg.cross(z, x, dim=1)
    return torch.stack([x, y, z], dim=2)


def matrix_to_rot6d(R: torch.Tensor) -> torch.Tensor:
    """(B,3,3) -> (B,6): the first column then the second (the inverse of rot6d_to_matrix on
    rotations)."""
    return torch.cat([R[:, :, 0], R[:, :, 1]], dim=1)


def ray_rotation(t: torch.Tensor) -> torch.Tensor:
    """(B,3) -> (B,3,3) the rotation taking the optical axis z to the ray through t
    (by acos(z . t/|t|) about z cross t): R_ego = R_ray R_allo."""
    tn = t / t.norm(dim=1, keepdim=True).clamp_min(EPS)
    z = torch.zeros_like(tn)
    z[:, 2] = 1.0
    axis = torch.linalg.cross(z, tn, dim=1)
    s = axis.norm(dim=1)
    c = tn[:, 2].clamp(-1.0, 1.0)
    k = axis / s.clamp_min(EPS)[:, None]
    Kx = torch.zeros(len(t), 3, 3, dtype=t.dtype, device=t.device)
    Kx[:, 0, 1], Kx[:, 0, 2], Kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    Kx = Kx - Kx.transpose(1, 2)
    eye = torch.eye(3, dtype=t.dtype, device=t.device).expand(len(t), 3, 3)
    R = eye + s[:, None, None] * Kx + (1 - c)[:, None, None] * (Kx @ Kx)   # Rodrigues
    return torch.where((s < 1e-6)[:, None, None], eye, R)


def allo_to_ego(R_allo: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Egocentric rotation of an allocentric one for an object at t (B,3)."""
    return ray_rotation(t) @ R_allo


def ego_to_allo(R_ego: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Allocentric rotation (as the object looks when moved onto the optical axis)."""
    return ray_rotation(t).transpose(1, 2) @ R_ego


def site_encode(t: np.ndarray, K: np.ndarray, center: np.ndarray, box_wh: np.ndarray,
                resize_ratio: float) -> np.ndarray:
    """SITE (dx, dy, dz) of translation t (3,) m: dx = (o_x - c_x) / w, dy = (o_y - c_y) / h
    with o = the projected object centre, c the ROI centre, (w, h) the box size, and
    dz = t_z / r with r = output size / ROI scale."""
    o = project_centre(K, t)
    return np.array([(o[0] - center[0]) / box_wh[0], (o[1] - center[1]) / box_wh[1],
                     t[2] / resize_ratio])


def site_decode(site: torch.Tensor, K: torch.Tensor, center: torch.Tensor,
                box_wh: torch.Tensor, resize_ratio: torch.Tensor) -> torch.Tensor:
    """(B,3) translations (m) of SITE predictions (B,3) for ROIs with K (B,3,3), centres and
    box sizes (B,2) and resize ratios (B)."""
    ox = site[:, 0] * box_wh[:, 0] + center[:, 0]
    oy = site[:, 1] * box_wh[:, 1] + center[:, 1]
    tz = site[:, 2] * resize_ratio
    tx = (ox - K[:, 0, 2]) * tz / K[:, 0, 0]
    ty = (oy - K[:, 1, 2]) * tz / K[:, 1, 1]
    return torch.stack([tx, ty, tz], 1)


ZOOM_SCALE = 0.25
"""Dynamic zoom-in: the ROI scale is drawn in (1 +- ZOOM_SCALE) x the box's (GDRNPP DZI)."""
ZOOM_SHIFT = 0.25
"""Dynamic zoom-in: the ROI centre is shifted by up to ZOOM_SHIFT of the box's size."""
ROI_PAD = 1.5
"""ROI side over the box's larger side."""


def roi_box(bbox_xywh: np.ndarray, im_wh: tuple[int, int], rng: np.random.Generator | None,
            scale_ratio: float = ZOOM_SCALE, shift_ratio: float = ZOOM_SHIFT,
            pad: float = ROI_PAD) -> tuple[np.ndarray, float]:
    """(centre (2,), scale) of the square ROI of a box: dynamic zoom-in when rng is given
    (scale x (1 + 0.25 U(-1, 1)), centre shifted by 0.25 U(-1, 1) of the box), the plain box at
    test; scale = max side x 1.5, at most the image's larger side."""
    x, y, w, h = (float(v) for v in bbox_xywh)
    c = np.array([x + w / 2, y + h / 2])
    s = max(w, h)
    if rng is not None:
        c = c + np.array([w, h]) * shift_ratio * rng.uniform(-1, 1, 2)
        s = s * (1 + scale_ratio * rng.uniform(-1, 1))
    return c, float(min(s * pad, max(im_wh)))


TTA_SHIFTS = (-0.2, 0.0, 0.2)
"""Test-time augmentation (`roi_grid`): ROI centre shifts, in box sizes along x and y; within
the training zoom's ZOOM_SHIFT."""
TTA_SCALES = (0.85, 1.0, 1.15)
"""Test-time augmentation: ROI scales over the plain box's; within 1 +- ZOOM_SCALE."""


def roi_grid(bbox_xywh: np.ndarray, im_wh: tuple[int, int],
             shifts: tuple[float, ...] = TTA_SHIFTS, scales: tuple[float, ...] = TTA_SCALES,
             pad: float = ROI_PAD) -> list[tuple[np.ndarray, float]]:
    """(centre (2,), scale) of the plain ROI of a box (`roi_box` at test), then of every
    shift x shift x scale combination of the grid except the plain one: deterministic draws
    of the dynamic zoom-in that the network trained on (each `roi_box` of the shifted box
    with the pad scaled, so the same cap at the image's side)."""
    x, y, w, h = (float(v) for v in bbox_xywh)
    jitters = [(sx, sy, k) for sy in shifts for sx in shifts for k in scales
               if (sx, sy, k) != (0, 0, 1)]
    return [roi_box(bbox_xywh, im_wh, None, pad=pad)] + \
        [roi_box(np.array([x + sx * w, y + sy * h, w, h]), im_wh, None, pad=pad * k)
         for sx, sy, k in jitters]


def roi_bound(bbox_xywh: np.ndarray, im_wh: tuple[int, int]) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1), end exclusive: an image window holding `geometry.roi.roi_window` of
    every ROI that `roi_box` can draw for the box, the union of the windows of its largest
    scale at the two extreme shifts (a window only grows with the scale and moves with the
    centre), so that a loader can keep that part of an image for all of an instance's
    samples."""
    x, y, w, h = (float(v) for v in bbox_xywh)
    s = min(max(w, h) * (1 + ZOOM_SCALE) * ROI_PAD, max(im_wh))
    c, reach = np.array([x + w / 2, y + h / 2]), np.abs([w, h]) * ZOOM_SHIFT
    a, b = roi_window(c - reach, s, *im_wh), roi_window(c + reach, s, *im_wh)
    return min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])


def pnp_ransac(xyz: np.ndarray, uv: np.ndarray, K: np.ndarray, reproj_px: float = 3.0,
               iterations: int = 100, seed: int = 0) -> tuple[np.ndarray, np.ndarray, int]:
    """(R, t in the units of xyz, inliers) from 2D-3D correspondences: EPnP in RANSAC, then a
    Levenberg-Marquardt refinement on the inliers (as GDRNPP's PnP-RANSAC baseline)."""
    import cv2

    cv2.setRNGSeed(seed)
    xyz = np.ascontiguousarray(xyz, np.float64)
    uv = np.ascontiguousarray(uv, np.float64)
    ok, rvec, tvec, inl = cv2.solvePnPRansac(xyz, uv, K.astype(np.float64), None,
                                             iterationsCount=iterations,
                                             reprojectionError=reproj_px,
                                             flags=cv2.SOLVEPNP_EPNP)
    if not ok or inl is None or len(inl) < 4:
        return np.eye(3), np.zeros(3), 0
    inl = inl.ravel()
    rvec, tvec = cv2.solvePnPRefineLM(xyz[inl], uv[inl], K.astype(np.float64), None, rvec, tvec)
    R, _ = cv2.Rodrigues(rvec)
    return R, tvec.ravel(), len(inl)
