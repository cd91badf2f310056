"""Scores of a reconstruction against the GT mesh, read for scoring only (`reconstruct
--eval-model`): point-cloud accuracy / completeness of the opaque surfel centres and of the
rendered surface, and the rendered depth against the mesh's z-buffer depth in the given views.
Reconstruction itself never reads a mesh: the CLI layer calls this after `reconstruct`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from sgpose_cli.bop.io import load_ply, write_image
from sgpose_cli.meshrender.render import render_meshes
from sgpose_cli.metrics.recon_metrics import point_clouds_scores
from sgpose_cli.recon.data import View
from sgpose_cli.recon.model import Surfels
from sgpose_cli.recon.render import render
from sgpose_cli.recon.report import sheet_row, surface_points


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


def _diverging(e: np.ndarray, valid: np.ndarray, span: float) -> np.ndarray:
    """Blue (negative) - white - red (positive) colours of e / span, black where not valid."""
    t = np.clip(e / span, -1.0, 1.0)[..., None]
    white = np.ones(3)
    rgb = np.where(t > 0, white + t * (np.array([0.8, 0.0, 0.0]) - white),
                   white - t * (np.array([0.0, 0.2, 0.9]) - white))
    rgb[~valid] = 0.0
    return (rgb * 255).astype(np.uint8)


@torch.no_grad()
def depth_error_report(model: Surfels, degree: int, views: list[View],
                       gt_depths: list[np.ndarray],
                       path: Path | None = None, n: int = 5, tile: int = 128,
                       span_mm: float = 10.0) -> dict[str, float]:
    """Rendered median depth minus a reference depth (mm) over the given views' pixels with
    alpha > 0.5 inside the mask where the reference exists: signed median, median |error|,
    shares within 1 / 3 / 5 mm; the sheet (given view | error, blue = rendered surface in
    front, red = behind, saturating at span_mm) goes to `path`. The reference depth (mm) comes
    from the caller (the GT mesh when scoring)."""
    errs, rows = [], []
    for i, (v, g) in enumerate(zip(views, gt_depths)):
        out = render(model, v, degree)
        d = out["depth_median"].numpy() * 1000.0
        ok = (out["alpha"].numpy() > 0.5) & v.mask & (g > 0) & (d > 0)
        e = np.where(ok, d - g, 0.0)
        errs.append(e[ok])
        if path is not None and i < n:
            rows.append(sheet_row([(v.image * 255).astype(np.uint8),
                                   _diverging(e, ok, span_mm)], tile))
    if path is not None and rows:
        write_image(path, np.concatenate(rows, 0))
    e = np.concatenate(errs) if errs else np.zeros(0)
    if not len(e):
        return {}
    a = np.abs(e)
    return {"pixels": int(len(e)), "median_signed_mm": float(np.median(e)),
            "median_abs_mm": float(np.median(a)), **{f"within_{k}mm": float(np.mean(a < k))
                                                     for k in (1, 3, 5)}}
