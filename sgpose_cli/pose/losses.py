"""GDRNPP's losses, all weights 1 (`gdrn_modeling/losses/`, lmo config): L1 on normalised XYZ
inside the visible mask, L1 on the visible and full mask probabilities, cross-entropy on the
surface regions inside the visible mask, the point-matching loss on the rotation (closest
symmetry of the GT to the prediction), L1 on the SITE centre offsets and on the relative
depth."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from sgpose_cli.pose import geometry as pg
from sgpose_cli.pose.data import RoiBatch


def predicted_pose(out: dict, batch: RoiBatch) -> tuple[torch.Tensor, torch.Tensor]:
    """(R ego (B,3,3), t (B,3) m) of Patch-PnP's outputs (out_rot6d, out_site) for the
    batch's ROIs."""
    t = pg.site_decode(out["out_site"], batch.K, batch.center, batch.box_wh.clamp_min(1.0),
                       batch.ratio)
    return pg.allo_to_ego(pg.rot6d_to_matrix(out["out_rot6d"]), t), t


def point_matching(R_pred: torch.Tensor, R_gt: torch.Tensor, points: torch.Tensor,
                   syms: list[torch.Tensor]) -> torch.Tensor:
    """Mean over the batch of 3 x mean |R_pred x - R_gt S x| over points (B,P,3) and the 3
    axes, with S the symmetry of the GT closest to the prediction."""
    losses = []
    for b in range(len(R_pred)):
        p = points[b]
        pred = p @ R_pred[b].T                                  # (P,3)
        gts = torch.einsum("sij,pj->spi", R_gt[b] @ syms[b], p)  # (S,P,3)
        d = (gts - pred[None]).abs().mean((1, 2))
        losses.append(3.0 * d.min())
    return torch.stack(losses).mean()


def gdrn_losses(out: dict, batch: RoiBatch, points: torch.Tensor, syms: list[torch.Tensor],
                vis_norm: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """Every loss term (a dict of scalars; their sum is the training loss) of the network's
    outputs `out` against the batch's targets. vis_norm: the normaliser of the per-pixel terms
    (default: the batch's visible pixels; under DDP the whole batch's over the world size)."""
    vis = batch.gt_vis.float()
    n_vis = vis.sum().clamp_min(1.0) if vis_norm is None else vis_norm
    xyz = (torch.sigmoid(out["out_xyz"]) - batch.gt_xyz).abs() * vis[:, None]
    region = F.cross_entropy(out["out_region"], batch.gt_region, reduction="none") * vis
    R, _ = predicted_pose(out, batch)
    return {
        "xyz": xyz.sum() / n_vis,
        "mask": (torch.sigmoid(out["out_vis"]) - vis).abs().mean(),
        "mask_full": (torch.sigmoid(out["out_full"]) - batch.gt_full.float()).abs().mean(),
        "region": region.sum() / n_vis,
        "pm": point_matching(R, batch.gt_R, points, syms),
        **site_losses(out["out_site"], batch.gt_site),
    }


def site_losses(site: torch.Tensor, site_gt: torch.Tensor) -> dict[str, torch.Tensor]:
    """L1 on the SITE centre offsets and on the relative depth, site (B,3)."""
    return {"centroid": (site[:, :2] - site_gt[:, :2]).abs().mean(),
            "z": (site[:, 2] - site_gt[:, 2]).abs().mean()}
