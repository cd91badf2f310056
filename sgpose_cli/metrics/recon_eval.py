"""Scores of a reconstruction against the GT mesh, read for scoring only (`reconstruct
--eval-model`): point-cloud accuracy / completeness of the opaque surfel centres and of the
rendered surface, and the rendered depth against the mesh's z-buffer depth in the given views.
Reconstruction itself never reads a mesh: the CLI layer calls this after `reconstruct`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from sgpose_cli.bop.io import load_ply
from sgpose_cli.meshrender.render import render_meshes
from sgpose_cli.metrics.recon_metrics import point_clouds_scores
from sgpose_cli.recon.data import View
from sgpose_cli.recon.model import Surfels
from sgpose_cli.recon.render import render
from sgpose_cli.recon.report import surface_points


def score_reconstruction(model: Surfels, degree: int, views: list[View], gt_path: Path,
                         sheet: Path | None = None) -> dict:
    """{pointcloud, surface, depth_vs_gt, eval_model} of a trained model against the GT mesh at
    gt_path (mm); the depth-error sheet goes to `sheet`."""
    gt = load_ply(gt_path)
    splat = model.to_splat("mm")
    keep = splat.opacities >= 0.5
    gt_depths = [render_meshes([gt], [(v.R, v.t * 1000.0)], v.K, v.mask.shape[1],
                               v.mask.shape[0], maps=("depth",))["depth"] for v in views]
    cams = [(v.K, v.R, v.t * 1000.0, v.mask.astype(bool), d) for v, d in zip(views, gt_depths)]
    out = point_clouds_scores({"pointcloud": splat.means[keep],
                               "surface": surface_points(model, degree, views)},
                              gt.pts, gt.faces, cams=cams)
    out["depth_vs_gt"] = depth_error_report(model, degree, views, gt_depths, sheet)
    out["eval_model"] = str(gt_path)
    return out


@torch.no_grad()
def depth_error_report(model: Surfels, degree: int, views: list[View],
                       gt_depths: list[np.ndarray], path: Path | None = None, n: int = 5,
                       span_mm: float = 10.0) -> dict[str, float]:
    """Rendered median depth minus a reference depth (mm) over the given views' pixels with
    alpha > 0.5 inside the mask where the reference exists: signed median, median |error|,
    shares within 1 / 3 / 5 mm; the sheet (given view | error, blue = rendered surface in
    front, red = behind, saturating at span_mm, with its colour bar) goes to `path`. The
    reference depth (mm) comes from the caller (the GT mesh when scoring)."""
    from sgpose_cli.figures import Panel, save_grid

    errs, rows = [], []
    for i, (v, g) in enumerate(zip(views, gt_depths)):
        out = render(model, v, degree)
        d = out["depth_median"].numpy() * 1000.0
        ok = (out["alpha"].numpy() > 0.5) & v.mask & (g > 0) & (d > 0)
        e = np.where(ok, d - g, 0.0)
        errs.append(e[ok])
        if path is not None and i < n:
            rows.append([Panel((v.image * 255).astype(np.uint8)),
                         Panel(e, cmap="RdBu_r", vmin=-span_mm, vmax=span_mm, mask=ok)])
    if path is not None and rows:
        save_grid(path, rows, ["given view", "rendered - GT depth"],
                  colorbars={1: "rendered - GT depth (mm)"},
                  row_labels=[f"image {v.im_id}" for v in views[:n]])
    e = np.concatenate(errs) if errs else np.zeros(0)
    if not len(e):
        return {}
    a = np.abs(e)
    return {"pixels": int(len(e)), "median_signed_mm": float(np.median(e)),
            "median_abs_mm": float(np.median(a)), **{f"within_{k}mm": float(np.mean(a < k))
                                                     for k in (1, 3, 5)}}
