"""Renders of the surfel model in a training view (metres, crop intrinsics)."""

from __future__ import annotations

import numpy as np
import torch

from sgpose_cli.recon.data import View
from sgpose_cli.recon.model import Surfels
from sgpose_cli.splat.rasterize import rasterize_surfels


def tensor(a) -> torch.Tensor:
    """A float32 tensor of an array-like."""
    return torch.as_tensor(np.asarray(a), dtype=torch.float32)


def camera(view: View) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """K (3,3), R (3,3), t (3, m) of a view as float32 tensors."""
    return tensor(view.K), tensor(view.R), tensor(view.t)


def render(model: Surfels, view: View, degree: int, means2d: torch.Tensor | None = None,
           background: torch.Tensor | None = None, backend: str = "auto"
           ) -> dict[str, torch.Tensor]:
    """Every map of `rasterize_surfels` for one crop view (black background by default)."""
    h, w = view.mask.shape
    return rasterize_surfels(model.p["means"], model.p["quats"], model.scales, model.opacity,
                             model.sh(degree), *camera(view), w, h, sh_degree=degree,
                             means2d=means2d, background=background, backend=backend)
