"""The loss of one iteration (paper, eq. 9): L_image (or the masked L1 of a synthetic view)
+ lambda_geo L_geo + lambda_normal L_normal, each switched on at its milestone."""

from __future__ import annotations

import torch

from sgpose_cli.recon import losses
from sgpose_cli.recon.config import ReconConfig


def step_loss(out: dict[str, torch.Tensor], target: torch.Tensor, mask: torch.Tensor,
              ignore: torch.Tensor, synthetic: bool, cfg: ReconConfig, it: int
              ) -> tuple[torch.Tensor, dict[str, float]]:
    """(loss, {term: value}) of a render `out` against target (h,w,3) in [0,1], mask and ignore
    (h,w) float; a synthetic (warped) view is scored by L1 inside its valid mask only."""
    lo = cfg.loss
    if synthetic:
        loss = losses.masked_l1(out["rgb"], target, mask)
    else:
        loss = losses.image_loss(out["rgb"], target, 1.0 - ignore, lo.lambda_dssim)
    terms = {"image": float(loss.detach())}
    if lo.geo and it >= cfg.at(lo.geo_from):
        geo = out["distortion"].mean()
        loss = loss + lo.lambda_geo * geo
        terms["geo"] = float(geo.detach())
    if lo.normal and it >= cfg.at(lo.normal_from):
        nl = losses.normal_loss(out)
        loss = loss + lo.lambda_normal * nl
        terms["normal"] = float(nl.detach())
    return loss, terms
