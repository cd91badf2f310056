"""`sgpose reconstruct` as a library call: views file -> trained surfels -> files and scores."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from sgpose_cli.recon.config import ReconConfig
from sgpose_cli.recon.data import load_view
from sgpose_cli.recon.report import (depth_error_report, heldout_scores, surface_points,
                                     train_curve, views_sheet)
from sgpose_cli.recon.trainer import Trainer
from sgpose_cli.splat.ply import write_splat_ply
from sgpose_cli.steps.atomic import atomic_write_text
from sgpose_cli.steps.config import to_toml

HELDOUT_MIN_VISIB = 0.9
HELDOUT_MAX = 10


def heldout_records(doc: dict) -> list[dict]:
    """Held-out views with high visibility, evenly spread, at most HELDOUT_MAX."""
    recs = [r for r in doc["heldout"] if r.get("visib_fract", 0) >= HELDOUT_MIN_VISIB]
    if len(recs) > HELDOUT_MAX:
        idx = np.round(np.linspace(0, len(recs) - 1, HELDOUT_MAX)).astype(int)
        recs = [recs[i] for i in idx]
    return recs


def reconstruct(doc: dict, out_dir: Path, cfg: ReconConfig, eval_model: Path | None = None,
                progress: Callable[[dict], None] | None = None) -> dict:
    """Train one object from a views document; write everything into out_dir; return metrics."""
    root = Path(doc["dataset"])
    views = [load_view(root, r, cfg.resolution, cfg.crop_pad, cfg.min_resolution)
             for r in doc["selected"]]
    t0 = time.time()
    tr = Trainer(views, cfg, ckpt_dir=out_dir / "ckpt")
    if cfg.init == "sfm" and tr.it == 0:
        from sgpose_cli.recon.sfm import sfm_points
        pts = sfm_points(doc, root)
        rgb = np.tile(np.mean([v.image[v.mask].mean(0) for v in views], 0), (len(pts), 1))
        from sgpose_cli.recon.model import Surfels
        tr.model = Surfels.from_points(pts, rgb, cfg, tr.extent,
                                       torch.Generator().manual_seed(cfg.seed))
    resumed_at = tr.it
    tr.train(progress)
    splat = tr.model.to_splat("mm")
    write_splat_ply(out_dir / "point_cloud.ply", splat, layout="3dgs")
    write_splat_ply(out_dir / "point_cloud_2dgs.ply", splat, layout="2dgs")
    held = [load_view(root, r, cfg.resolution, cfg.crop_pad, cfg.min_resolution)
            for r in heldout_records(doc)]
    metrics = {"obj_id": doc["obj_id"], "iterations": tr.it, "resumed_at": resumed_at,
               "train_minutes": tr.elapsed / 60.0, "wall_minutes": (time.time() - t0) / 60.0,
               "surfels": len(tr.model),
               "surfels_opaque": int((tr.model.opacity >= 0.5).sum()),
               "cuboid_mm": {"lo": (tr.lo * 1000).tolist(), "hi": (tr.hi * 1000).tolist()},
               "final": tr.log[-1] if tr.log else {}, "events": tr.events,
               **heldout_scores(tr, held)}
    if eval_model is not None:  # the GT mesh, read for scoring only
        from sgpose_cli.bop.io import load_ply
        from sgpose_cli.metrics.recon_metrics import point_clouds_scores
        gt = load_ply(eval_model)
        keep = splat.opacities >= 0.5
        from sgpose_cli.meshrender.render import render_meshes
        gt_depths = [render_meshes([gt], [(v.R, v.t * 1000.0)], v.K, v.mask.shape[1],
                                   v.mask.shape[0], maps=("depth",))["depth"] for v in views]
        cams = [(v.K, v.R, v.t * 1000.0, v.mask.astype(bool), d) for v, d in zip(views, gt_depths)]
        metrics.update(point_clouds_scores({"pointcloud": splat.means[keep],
                                            "surface": surface_points(tr, views)},
                                           gt.pts, gt.faces, cams=cams))
        metrics["depth_vs_gt"] = depth_error_report(tr, views, gt_depths,
                                                    out_dir / "depth_error.png")
        metrics["eval_model"] = str(eval_model)
    atomic_write_text(out_dir / "config.toml", to_toml("reconstruct", dataclasses.asdict(cfg)))
    atomic_write_text(out_dir / "metrics.json", json.dumps(metrics, indent=1, default=float))
    train_curve(tr, out_dir / "train_curve.png")
    views_sheet(tr, views, out_dir / "views.png")
    return metrics
