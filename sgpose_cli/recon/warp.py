"""Online synthetic view warping (paper: "Synthetic View Warping").

Pose perturbation in the GDR-Net form (GDRNPP `aug_poses_normal`): Euler angles ~ N(0, 15 deg) per
axis, each clamped to +-45 deg, R' = R_noise R; t' = t + N(0, (0.01, 0.01, 0.05)) m; resampled
until the object centre projects inside the crop (DeepIM's 16 px margin, at most a quarter of
a small crop) and the warp keeps at
least half of the source pixels. Forward warp with the rendered alpha-blended depth, a z-buffer
and a validity mask: x' = round(pi(K (R' R^T (d K^-1 x - t) + t'))).
"""

from __future__ import annotations

import numpy as np
import torch

from sgpose_cli.geometry.camera import backproject_pixels, nearest_pixels
from sgpose_cli.geometry.rotations import euler_xyz_matrix
from sgpose_cli.recon.config import ReconConfig
from sgpose_cli.recon.data import View
from sgpose_cli.recon.model import Surfels
from sgpose_cli.recon.render import render


def perturb_pose(R: np.ndarray, t: np.ndarray, rng: np.random.Generator, rot_std_deg: float,
                 rot_max_deg: float, t_std: tuple) -> tuple[np.ndarray, np.ndarray]:
    """One perturbed object-to-camera pose (t in metres)."""
    ang = np.clip(rng.normal(0, rot_std_deg, 3), -rot_max_deg, rot_max_deg)
    Rn = euler_xyz_matrix(*np.radians(ang))
    return Rn @ R, t + rng.normal(0, 1, 3) * np.asarray(t_std)


def forward_warp(image: np.ndarray, depth: np.ndarray, valid: np.ndarray, K: np.ndarray,
                 R: np.ndarray, t: np.ndarray, R2: np.ndarray, t2: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Warp image (h,w,3) with z-depth (m) from pose (R, t) to (R2, t2): (image, valid mask)."""
    h, w = depth.shape
    ys, xs = np.nonzero(valid & (depth > 0))
    d = depth[ys, xs]
    Xo = backproject_pixels(xs, ys, d, K, R, t)
    ok, u, v, z = nearest_pixels(Xo, K, R2, t2, w, h)
    lin = v[ok] * w + u[ok]
    z = z[ok]
    src = np.nonzero(ok)[0]
    zbuf = np.full(h * w, np.inf)
    np.minimum.at(zbuf, lin, z)
    win = z <= zbuf[lin]
    out = np.zeros((h * w, 3), image.dtype)
    mask = np.zeros(h * w, bool)
    out[lin[win]] = image[ys[src[win]], xs[src[win]]]
    mask[lin[win]] = True
    return out.reshape(h, w, 3), mask.reshape(h, w)


def synthetic_views(view: View, depth: np.ndarray, alpha: np.ndarray, n: int,
                    rng: np.random.Generator, rot_std_deg: float, rot_max_deg: float,
                    t_std: tuple, tries: int = 50) -> list[View]:
    """`n` warped views of a given view from its rendered depth (pixels with alpha > 0.5)."""
    src = view.mask & (alpha > 0.5) & (depth > 0)
    out: list[View] = []
    if src.sum() < 16:   # nothing trustworthy to warp
        return out
    h, w = depth.shape
    mx, my = min(16, w / 4), min(16, h / 4)   # DeepIM keeps the centre 16 px inside the image
    for _ in range(tries):
        if len(out) == n:
            break
        R2, t2 = perturb_pose(view.R, view.t, rng, rot_std_deg, rot_max_deg, t_std)
        c = view.K @ t2
        if not (mx <= c[0] / c[2] <= w - mx and my <= c[1] / c[2] <= h - my):
            continue
        img, valid = forward_warp(view.image, depth, src, view.K, view.R, view.t, R2, t2)
        if valid.sum() < 0.5 * src.sum():
            continue
        out.append(View(view.im_id, img, valid, np.zeros_like(valid), view.K, R2, t2,
                        synthetic=True))
    return out


@torch.no_grad()
def warp_from_model(model: Surfels, views: list[View], cfg: ReconConfig, degree: int,
                    size: float, rng: np.random.Generator) -> list[View]:
    """warp_per_view synthetic views of each given view from the model's rendered alpha-blended
    depth d^alpha / alpha (alpha > 0.5); with warp_depth_tol > 0, only pixels where it agrees
    with the peak depth within that share of the object's `size` (m)."""
    w = cfg.warping
    out: list[View] = []
    for v in views:
        r = render(model, v, degree)
        a = r["alpha"].numpy()
        depth = np.where(a > 0.5, r["depth_alpha"].numpy() / np.maximum(a, 1e-6), 0.0)
        if w.warp_depth_tol > 0:   # where the two depths disagree the surface is unsure
            far = np.abs(depth - r["depth_peak"].numpy()) > w.warp_depth_tol * size
            depth[far] = 0.0
        out += synthetic_views(v, depth, a, w.warp_per_view, rng, w.warp_rot_std_deg,
                               w.warp_rot_max_deg, w.warp_t_std_m)
    return out
