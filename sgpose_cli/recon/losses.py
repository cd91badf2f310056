"""Losses: L1 + D-SSIM (3DGS/2DGS: 11x11 Gaussian window, sigma 1.5, zero padding,
C1 = 0.01^2, C2 = 0.03^2; loss (1 - 0.2) L1 + 0.2 (1 - SSIM)), masked L1, normal consistency."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def _window(size: int = 11, sigma: float = 1.5, dtype=torch.float32) -> torch.Tensor:
    """The normalised 1D Gaussian (size,); the 2D window is its outer product."""
    g = torch.tensor([math.exp(-((x - size // 2) ** 2) / (2 * sigma ** 2)) for x in range(size)],
                     dtype=dtype)
    return g / g.sum()


def ssim_map(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Per-pixel SSIM of two (H,W,3) images in [0,1], averaged over channels -> (H,W)."""
    x = a.permute(2, 0, 1)
    y = b.permute(2, 0, 1)
    # the 5 local moments of the 3 channels in one grouped conv; the window is separable, so a
    # row pass and a column pass (22 taps) equal the 11x11 window (121 taps) with zero padding
    z = torch.cat([x, y, x * x, y * y, x * y], 0)[None]
    g = _window(dtype=a.dtype).to(a.device)
    c = z.shape[1]
    z = F.conv2d(z, g.view(1, 1, 1, -1).expand(c, 1, 1, -1), padding=(0, 5), groups=c)
    z = F.conv2d(z, g.view(1, 1, -1, 1).expand(c, 1, -1, 1), padding=(5, 0), groups=c)
    mx, my, exx, eyy, exy = z[0].split(3, 0)
    sxx = exx - mx * mx
    syy = eyy - my * my
    sxy = exy - mx * my
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    s = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))
    return s.mean(0)


def image_loss(pred: torch.Tensor, target: torch.Tensor, weight: torch.Tensor,
               lambda_dssim: float = 0.2) -> torch.Tensor:
    """(1 - l) L1 + l (1 - SSIM), both averaged over the pixels where weight = 1."""
    wsum = weight.sum().clamp(min=1.0)
    l1 = ((pred - target).abs().mean(-1) * weight).sum() / wsum
    ss = (ssim_map(pred, target) * weight).sum() / wsum
    return (1 - lambda_dssim) * l1 + lambda_dssim * (1 - ss)


def masked_l1(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """L1 over the valid pixels (the warp loss of a synthetic view)."""
    return ((pred - target).abs().mean(-1) * valid).sum() / valid.sum().clamp(min=1.0)


def normal_loss(out: dict[str, torch.Tensor]) -> torch.Tensor:
    """2DGS: mean(1 - <rendered normal, alpha.detach() * normal from depth>), world frame."""
    nd = out["normal_from_depth_world"] * out["alpha"].detach()[..., None]
    return (1 - (out["normal_world"] * nd).sum(-1)).mean()


def psnr(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None = None) -> float:
    """PSNR (dB, peak 1) over the pixels of mask (all pixels when None)."""
    err = (a - b) ** 2
    mse = err.mean() if mask is None else err[mask].mean()
    return float(10 * torch.log10(1.0 / mse.clamp(min=1e-12)))
