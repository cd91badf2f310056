"""Blend weights of surfels in one view: per surfel summed over the pixels, and per
(pixel, surfel) pair along chosen pixels' rays.

Inputs as `rasterize_surfels` (the caller's units; reconstruction uses metres): means (N,3),
quats (N,4) wxyz, scales (N,2), opacities (N), K (3,3) OpenCV with integer pixel centres,
world-to-camera R (3,3), t (3). The blend weight of surfel i at a pixel is
w_i = alpha_i prod_{j<i} (1 - alpha_j) along the pixel's depth-sorted pairs (2DGS / gsplat).
"""

from __future__ import annotations

import numpy as np
import torch

from sgpose_cli.splat.constants import T_THRESHOLD
from sgpose_cli.splat.fast import build_pairs_fast
from sgpose_cli.splat.project import project
from sgpose_cli.splat.rasterize import rasterize_surfels
from sgpose_cli.splat.reference import eval_pairs
from sgpose_cli.splat.sh import C0


@torch.no_grad()
def surfel_weights(means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor,
                   opacities: torch.Tensor, K: torch.Tensor, R: torch.Tensor, t: torch.Tensor,
                   width: int, height: int) -> torch.Tensor:
    """(N,) blend weight of each surfel summed over every pixel of the view (px)."""
    # rgb = sum_i w_i c_i, so d(sum of the red channel) / d(c_i) = sum over pixels of w_i;
    # sh0 = 0.5 / C0 makes every colour 1 (inside the clamp, so the derivative is exact)
    sh0 = torch.full((len(means), 1, 3), 0.5 / C0, requires_grad=True)
    with torch.enable_grad():
        out = rasterize_surfels(means.detach(), quats.detach(), scales.detach(),
                                opacities.detach(), sh0, K, R, t, width, height, sh_degree=0)
        out["rgb"][..., 0].sum().backward()
    return sh0.grad[:, 0, 0] / C0


@torch.no_grad()
def pixel_contributions(means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor,
                        opacities: torch.Tensor, K: torch.Tensor, R: torch.Tensor,
                        t: torch.Tensor, width: int, height: int, pixels: np.ndarray
                        ) -> dict[str, np.ndarray]:
    """Every (pixel, surfel) pair on the rays of the chosen pixels, front to back.

    pixels: (H,W) bool. Returns flat arrays over the pairs: pix (flat pixel index y*W+x),
    gid (surfel index), rank (0 for a pixel's front pair), alpha, power (the Gaussian's exponent
    -rho/2, below the 0.99 alpha clamp) and weight (blend weight, 0 past the rasterizer's
    transmittance stop); pairs culled by its alpha or near-plane tests are not listed.
    """
    dt = means.dtype
    rgb = torch.zeros(len(means), 3, dtype=dt)
    P = project(means, quats, scales, opacities, rgb, K.to(dt), R.to(dt), t.to(dt), width,
                height)
    start, gids, _ = build_pairs_fast(P, width, height)
    pix = np.flatnonzero(pixels.reshape(-1))
    n = start[pix + 1] - start[pix]
    if n.sum() == 0:
        z = np.zeros(0)
        return {"pix": z.astype(np.int64), "gid": z.astype(np.int64), "rank": z.astype(np.int64),
                "alpha": z, "power": z, "weight": z}
    first = np.repeat(start[pix], n)
    rank = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
    pix_rep = np.repeat(pix, n)
    g = torch.as_tensor(gids[first + rank].astype(np.int64))
    pt = torch.as_tensor(pix_rep)
    M, c2d, o = P.M.detach(), P.c2d.detach(), P.opacity.detach()
    alpha, _, _ = eval_pairs(M, c2d, o, g, (pt % width).to(M.dtype), (pt // width).to(M.dtype))
    power = torch.log((alpha / o[g]).clamp(min=1e-30))
    a = alpha.double().numpy()
    # transmittance before each pair: exclusive cumulative product within each pixel's run
    log_t = np.log1p(-a)
    cum = np.cumsum(log_t)
    seg0 = np.repeat(np.cumsum(n) - n, n)
    before = cum - log_t - np.where(seg0 > 0, cum[seg0 - 1], 0.0)
    alive = before + log_t >= np.log(T_THRESHOLD)   # the rasterizer stops there
    return {"pix": pix_rep.astype(np.int64), "gid": g.numpy(), "rank": rank.astype(np.int64),
            "alpha": alpha.numpy(), "power": power.numpy(),
            "weight": a * np.exp(before) * alive}
