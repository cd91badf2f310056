"""The pruning passes of a reconstruction, each over the model and the given views: floater
pruning (paper, "Geometric-consistency Guided Online Pruning"), and this project's interior,
hull and hidden-surfel pruning (docs/reconstruct.md). Each returns how many surfels it removed,
or minus that count when it refused a prune that would gut the model."""

from __future__ import annotations

import numpy as np
import torch

from sgpose_cli.recon.config import ReconConfig
from sgpose_cli.recon.data import View
from sgpose_cli.recon.init import outside_masks
from sgpose_cli.recon.model import MIN_KEEP, Surfels
from sgpose_cli.recon.prune import (floater_pixels, interior_clearance, interior_surfels,
                                    surfels_to_prune)
from sgpose_cli.recon.render import camera, render
from sgpose_cli.splat.weights import pixel_contributions, surfel_weights


def _surfel_args(m: Surfels) -> tuple[torch.Tensor, ...]:
    return m.p["means"], m.p["quats"], m.scales, m.opacity


@torch.no_grad()
def prune_floaters(m: Surfels, views: list[View], cfg: ReconConfig, degree: int,
                   max_share: float = 0.2) -> int:
    """Remove the surfels that make the d^alpha / d^peak disagreement of the given views."""
    pr = cfg.pruning
    doomed: set[int] = set()
    for v in views:
        h, w = v.mask.shape
        out = render(m, v, degree)
        pix = floater_pixels(out["depth_alpha"].numpy(), out["alpha"].numpy(),
                             out["depth_peak"].numpy(), pr.prune_percentile)
        if not pix.any():
            continue
        pairs = (pixel_contributions(*_surfel_args(m), *camera(v), w, h, pix)
                 if pr.prune_mode == "front" else None)
        doomed.update(surfels_to_prune(out["peak_id"].numpy(), pix, pairs, pr.prune_power,
                                       pr.prune_mode).tolist())
    if not doomed or len(doomed) > max_share * len(m):
        return 0 if not doomed else -len(doomed)
    keep = torch.ones(len(m), dtype=torch.bool)
    keep[torch.as_tensor(sorted(doomed))] = False
    m.keep(keep)
    return len(doomed)


@torch.no_grad()
def prune_interior(m: Surfels, views: list[View], cfg: ReconConfig, degree: int, size: float,
                   max_share: float = 0.2, min_keep: int = MIN_KEEP) -> int:
    """Remove the surfels behind the model's own rendered surface in every given view, at most
    max_share of them per round, the deepest first (`size`: the object's scale, m)."""
    cams = []
    for v in views:
        out = render(m, v, degree)
        cams.append((v.K, v.R, v.t, out["alpha"].numpy(), out["depth_median"].numpy()))
    clear = interior_clearance(m.p["means"].detach().numpy().astype(np.float64), cams)
    doomed = interior_surfels(clear, cfg.pruning.interior_tol * size, max_share)
    n = int(doomed.sum())
    if n and len(m) - n < min_keep:
        return -n
    if n:
        m.keep(torch.as_tensor(~doomed))
    return n


@torch.no_grad()
def prune_outside_hull(m: Surfels, views: list[View], cfg: ReconConfig,
                       min_keep: int = MIN_KEEP) -> int:
    """Remove the surfels whose centre projects more than hull_margin_px outside the full mask
    of a given view (space that view sees empty)."""
    if not cfg.pruning.hull_prune:
        return 0
    out = outside_masks(views, m.p["means"].detach().numpy(), cfg.pruning.hull_margin_px)
    if int((~out).sum()) < min_keep:
        return 0
    m.keep(torch.as_tensor(~out))
    return int(out.sum())


@torch.no_grad()
def view_weights(m: Surfels, views: list[View]) -> torch.Tensor:
    """(N, V) blend weight of each surfel summed over each given view's pixels (px)."""
    return torch.stack([surfel_weights(*_surfel_args(m), *camera(v), v.mask.shape[1],
                                       v.mask.shape[0]) for v in views], 1)


@torch.no_grad()
def prune_hidden(m: Surfels, views: list[View], cfg: ReconConfig,
                 min_keep: int = MIN_KEEP) -> int:
    """Remove the surfels no given view sees (weight < hidden_weight_px in each)."""
    if cfg.pruning.hidden_weight_px <= 0:
        return 0
    seen = view_weights(m, views).max(1).values >= cfg.pruning.hidden_weight_px
    if int(seen.sum()) < min_keep:
        return 0
    m.keep(seen)
    return int((~seen).sum())
