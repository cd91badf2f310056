"""`sgpose reconstruct` as a library call: views file -> trained surfels -> files and scores."""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from sgpose_cli.recon.config import ReconConfig
from sgpose_cli.recon.data import View, load_view
from sgpose_cli.recon.model import Surfels
from sgpose_cli.recon.report import heldout_scores, train_curve, views_sheet
from sgpose_cli.recon.trainer import Trainer
from sgpose_cli.recon.turntable import write_turntable
from sgpose_cli.splat.ply import write_splat_ply
from sgpose_cli.steps.atomic import atomic_write_text
from sgpose_cli.steps.config import to_toml

HELDOUT_MIN_VISIB = 0.9
HELDOUT_MAX = 10


@dataclass
class ReconResult:
    """What a finished reconstruction hands its caller: the metrics written to metrics.json,
    the trained model, the given views it was trained on and its final SH degree."""

    metrics: dict
    model: Surfels
    views: list[View]
    degree: int
    out_dir: Path


def heldout_records(doc: dict) -> list[dict]:
    """Held-out views with high visibility, evenly spread, at most HELDOUT_MAX."""
    recs = [r for r in doc["heldout"] if r.get("visib_fract", 0) >= HELDOUT_MIN_VISIB]
    if len(recs) > HELDOUT_MAX:
        idx = np.round(np.linspace(0, len(recs) - 1, HELDOUT_MAX)).astype(int)
        recs = [recs[i] for i in idx]
    return recs


def _load_views(root: Path, recs: list[dict], cfg: ReconConfig) -> list[View]:
    d = cfg.data
    return [load_view(root, r, d.resolution, d.crop_pad, d.min_resolution) for r in recs]


def write_metrics(out_dir: Path, metrics: dict) -> None:
    """(Re)write out_dir/metrics.json."""
    atomic_write_text(Path(out_dir) / "metrics.json", json.dumps(metrics, indent=1, default=float))


def reconstruct(doc: dict, out_dir: Path, cfg: ReconConfig,
                progress: Callable[[dict], None] | None = None,
                ply_sh_degree: int | None = 3, device: torch.device | str = "cpu"
                ) -> ReconResult:
    """Train one object from a views document; write the splat PLYs (mm; SH zero-padded to
    ply_sh_degree, None = the trained bands only), metrics.json, config.toml,
    train_curve.png, views.png and turntable.gif into out_dir."""
    root = Path(doc["dataset"])
    views = _load_views(root, doc["selected"], cfg)
    t0 = time.time()
    seed_points = None
    if cfg.seeding.init == "sfm":
        from sgpose_cli.recon.sfm import sfm_points
        seed_points = lambda: sfm_points(doc, root)   # noqa: E731 - only run without a ckpt
    tr = Trainer(views, cfg, ckpt_dir=out_dir / "ckpt", seed_points=seed_points, device=device)
    resumed_at = tr.it
    tr.train(progress)
    splat = tr.model.to_splat("mm")
    write_splat_ply(out_dir / "point_cloud.ply", splat, "3dgs", ply_sh_degree)
    write_splat_ply(out_dir / "point_cloud_2dgs.ply", splat, "2dgs", ply_sh_degree)
    held = _load_views(root, heldout_records(doc), cfg)
    metrics = {"obj_id": doc["obj_id"], "iterations": tr.it, "resumed_at": resumed_at,
               "train_minutes": tr.elapsed / 60.0, "wall_minutes": (time.time() - t0) / 60.0,
               "surfels": len(tr.model),
               "surfels_opaque": int((tr.model.opacity >= 0.5).sum()),
               "cuboid_mm": {"lo": (tr.lo * 1000).tolist(), "hi": (tr.hi * 1000).tolist()},
               "final": tr.log[-1] if tr.log else {}, "events": tr.events,
               **heldout_scores(tr.model, tr.degree(), held)}
    atomic_write_text(out_dir / "config.toml", to_toml("reconstruct", dataclasses.asdict(cfg)))
    write_metrics(out_dir, metrics)
    train_curve(tr.log, tr.events, out_dir / "train_curve.png")
    views_sheet(tr.model, tr.degree(), views, out_dir / "views.png")
    write_turntable(tr.model.to_splat("m"), [(v.R, v.t) for v in views],
                    out_dir / "turntable.gif")
    return ReconResult(metrics, tr.model, views, tr.degree(), out_dir)
