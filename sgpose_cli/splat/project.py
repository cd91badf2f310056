"""Per-surfel projection for one camera (differentiable, O(N)): the splat-to-pixel homography M,
the surfel normal, the screen centre and opacity-aware AABB, and the colour.

Reference: diff-surfel-rasterization `cuda_rasterizer/forward.cu` (`compute_transmat`:
M = K [R s_u t_u | R s_v t_v | R p + t]; `compute_aabb`: the dual conic of the projected cutoff
circle; normals flipped toward the camera), with an opacity-aware cutoff
c = min(3, sqrt(2 ln(255 o))): beyond it alpha < 1/255, so no pair is lost (docs/rasterizer.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from sgpose_cli.splat.constants import (ALPHA_THRESHOLD, FILTER_SIZE, NEAR_N, SIGMA_CUTOFF)
from sgpose_cli.splat.sh import eval_sh


def quat_to_rotmat(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (N,3,3) of quaternions (N,4) in w, x, y, z order (normalised here)."""
    q = q / torch.linalg.norm(q, dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1).reshape(-1, 3, 3)


def cutoff_sigmas(opacities: torch.Tensor) -> torch.Tensor:
    """Opacity-aware cutoff min(3, sqrt(2 ln(255 o))) (N) in sigmas: beyond it alpha < 1/255."""
    return torch.sqrt(torch.clamp(2 * torch.log(torch.clamp(opacities / ALPHA_THRESHOLD,
                                                            min=1.0)), min=0.0)
                      ).clamp(max=SIGMA_CUTOFF)


@dataclass
class Projected:
    """Per-surfel quantities of one view. Rows of M are m_x, m_y, m_w (m_w . (u,v,1) = depth)."""

    M: torch.Tensor          # (N,3,3)
    c2d: torch.Tensor        # (N,2) pixel centre of the AABB (the low-pass centre)
    normal: torch.Tensor     # (N,3) camera frame, flipped toward the camera
    opacity: torch.Tensor    # (N,)
    rgb: torch.Tensor        # (N,3)
    depth: torch.Tensor      # (N,) camera z of the centre (sort key)
    rect: torch.Tensor       # (N,4) int64 pixel rect x0, y0, x1, y1 (inclusive), no grad
    radius: torch.Tensor     # (N,) int64 screen radius of the 3-sigma AABB (0 = culled)
    valid: torch.Tensor      # (N,) bool: in front of the near plane, finite AABB, on screen
    means2d: torch.Tensor    # (N,2) zero offset whose gradient is the screen-space statistic


def _conic_box(mx: torch.Tensor, my: torch.Tensor, mw: torch.Tensor, cutoff: torch.Tensor):
    """Centre and half extents (px) of the projected `cutoff`-sigma circle (dual conic) of
    surfels with rows m_x, m_y, m_w (N,3) and cutoff (N); also the conic's d (0 = degenerate)."""
    c2 = (cutoff * cutoff).unsqueeze(-1)
    tv = torch.cat([c2, c2, -torch.ones_like(c2)], -1)
    d = (tv * mw * mw).sum(-1)
    d_safe = torch.where(d.abs() > 1e-12, d, torch.ones_like(d))
    f = tv / d_safe.unsqueeze(-1)
    cx = (f * mx * mw).sum(-1)
    cy = (f * my * mw).sum(-1)
    hx = torch.sqrt(torch.clamp(cx * cx - (f * mx * mx).sum(-1), min=1e-4))
    hy = torch.sqrt(torch.clamp(cy * cy - (f * my * my).sum(-1), min=1e-4))
    return cx, cy, hx, hy, d


@torch.no_grad()
def _pixel_rects(M: torch.Tensor, opacities: torch.Tensor, c2d: torch.Tensor,
                 hx3: torch.Tensor, hy3: torch.Tensor, d: torch.Tensor, z: torch.Tensor,
                 width: int, height: int, near: float):
    """(rect (N,4) int64 inclusive x0 y0 x1 y1, radius (N) int64, valid (N) bool) of surfels
    with their 3-sigma half extents hx3, hy3 around c2d, conic d and camera depth z."""
    cx, cy = c2d[:, 0], c2d[:, 1]
    # Opacity-aware cutoff (9.1): beyond it alpha < 1/255 in both branches, so the tight
    # rect holds exactly the pixels the 3-sigma box would keep after the alpha test.
    o = opacities.detach()
    cut = cutoff_sigmas(o)
    tx, ty, hx, hy, _ = _conic_box(M[:, 0], M[:, 1], M[:, 2], cut)
    reach = cut * FILTER_SIZE                        # the low-pass branch's reach
    x0 = torch.minimum(tx - hx, cx - reach).detach()
    x1 = torch.maximum(tx + hx, cx + reach).detach()
    y0 = torch.minimum(ty - hy, cy - reach).detach()
    y1 = torch.maximum(ty + hy, cy + reach).detach()
    # ... and never beyond the 3-sigma box (with its low-pass extension).
    r3x = torch.maximum(hx3, torch.full_like(hx3, SIGMA_CUTOFF * FILTER_SIZE))
    r3y = torch.maximum(hy3, torch.full_like(hy3, SIGMA_CUTOFF * FILTER_SIZE))
    x0 = torch.ceil(torch.maximum(x0, cx - r3x)).clamp(min=0)
    x1 = torch.floor(torch.minimum(x1, cx + r3x)).clamp(max=width - 1)
    y0 = torch.ceil(torch.maximum(y0, cy - r3y)).clamp(min=0)
    y1 = torch.floor(torch.minimum(y1, cy + r3y)).clamp(max=height - 1)
    finite = torch.isfinite(x0) & torch.isfinite(x1) & torch.isfinite(y0) & torch.isfinite(y1)
    valid = ((z > near) & (d.abs() > 1e-12) & finite & (o >= ALPHA_THRESHOLD)
             & (x0 <= x1) & (y0 <= y1))
    rect = torch.stack([x0, y0, x1, y1], -1).nan_to_num(0).to(torch.int64)
    rect[~valid] = torch.tensor([0, 0, -1, -1])
    # Screen radius of the 3-sigma box, as 2DGS reports it (used by densification).
    radius = torch.ceil(torch.maximum(torch.maximum(hx3, hy3),
                                      torch.full_like(hx3, SIGMA_CUTOFF * FILTER_SIZE)))
    radius = torch.where(valid, radius.nan_to_num(0), torch.zeros_like(radius)).to(torch.int64)
    return rect, radius, valid


def project(means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor,
            opacities: torch.Tensor, colors: torch.Tensor, K: torch.Tensor, R: torch.Tensor,
            t: torch.Tensor, width: int, height: int, sh_degree: int | None = None,
            near: float = NEAR_N, means2d: torch.Tensor | None = None) -> Projected:
    """Project N surfels into one camera (world-to-camera R, t; OpenCV K, integer pixel centres).

    `colors` is (N,3) RGB, or SH coefficients (N,(d+1)^2,3) when `sh_degree` = d is given.
    `means2d` (N,2), if given, shifts each surfel in screen space (pass a zero tensor that
    requires grad to collect the densification statistic).
    """
    dt = means.dtype
    Rk = quat_to_rotmat(quats)
    U = (R @ (Rk[:, :, 0] * scales[:, 0:1]).T).T        # camera-frame tangent vectors
    V = (R @ (Rk[:, :, 1] * scales[:, 1:2]).T).T
    c = means @ R.T + t.reshape(1, 3)
    Mcam = torch.stack([U, V, c], -1)                    # (N,3,3): columns U, V, c
    M = K.to(dt) @ Mcam                                  # rows m_x, m_y, m_w
    if means2d is not None:                              # screen shift x' = x + d*w
        M = M + torch.stack([means2d[:, 0:1] * M[:, 2], means2d[:, 1:2] * M[:, 2],
                             torch.zeros_like(M[:, 2])], 1)
    n = (R @ Rk[:, :, 2].T).T
    flip = ((c * n).sum(-1, keepdim=True) > 0).to(dt)    # -(c . n) < 0 -> flip toward camera
    n = n * (1 - 2 * flip)
    # The low-pass centre is the centre of the 3-sigma box, as in 2DGS (differentiable).
    three = torch.full_like(opacities, SIGMA_CUTOFF)
    cx, cy, hx3, hy3, d = _conic_box(M[:, 0], M[:, 1], M[:, 2], three)
    c2d = torch.stack([cx, cy], -1)
    rect, radius, valid = _pixel_rects(M, opacities, c2d, hx3, hy3, d, c[:, 2], width, height,
                                       near)
    if sh_degree is not None:
        cam_center = -(R.T @ t.reshape(3))
        dirs = means - cam_center
        dirs = dirs / torch.linalg.norm(dirs, dim=-1, keepdim=True).clamp_min(1e-12)
        rgb = eval_sh(sh_degree, colors, dirs)
    else:
        rgb = colors
    return Projected(M=M, c2d=c2d, normal=n, opacity=opacities, rgb=rgb, depth=c[:, 2],
                     rect=rect, radius=radius, valid=valid,
                     means2d=means2d if means2d is not None else torch.zeros_like(c2d))
