"""`sgpose reconstruct` as a step: one unit per object, resumable from its checkpoint; with
an eval model, the GT-mesh scores are added to metrics.json after training."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from sgpose_cli.bop.names import obj_unit
from sgpose_cli.errors import UsageError
from sgpose_cli.pipeline.common import (Progress, StepFlags, StepRun, no_progress,
                                        resolve_objs)
from sgpose_cli.recon.checkpoint import ckpt_path
from sgpose_cli.recon.config import preset as make_preset
from sgpose_cli.recon.run import ReconResult, reconstruct, write_metrics
from sgpose_cli.steps.config import resolve_checked, save_run_config
from sgpose_cli.steps.engine import StepEngine, Unit
from sgpose_cli.views.views_file import load_views, views_path, workspace_obj_names

SUMMARY_KEYS = ("surfels", "train_minutes", "heldout_psnr", "heldout_mask_iou")


def splat_dir(workspace: Path, obj_id: int) -> Path:
    """Where an object's reconstruction is written: splats/obj_XXXXXX/."""
    return Path(workspace) / "splats" / obj_unit(obj_id)


def summary(metrics: dict) -> dict[str, Any]:
    """The figures a unit reports: counts, time, held-out scores and, when scored, accuracy."""
    keep = {k: metrics[k] for k in SUMMARY_KEYS if k in metrics}
    if "pointcloud" in metrics:
        keep.update(metrics["pointcloud"])
        keep.update({f"surface_{k}": v for k, v in metrics["surface"].items()})
    return keep


def score(res: ReconResult, eval_model: Path) -> dict:
    """Add the GT-mesh scores (read for scoring only) to a finished reconstruction."""
    from sgpose_cli.metrics.recon_eval import score_reconstruction

    res.metrics.update(score_reconstruction(res.model, res.degree, res.views, eval_model,
                                            res.out_dir / "depth_error.png"))
    write_metrics(res.out_dir, res.metrics)
    return res.metrics


def run_reconstruct(workspace: Path, objs: list[str], cli_values: dict[str, Any],
                    preset: str = "cpu", views_file: Path | None = None,
                    eval_model: Path | None = None, flags: StepFlags = StepFlags(),
                    progress: Progress = no_progress) -> StepRun:
    """Reconstruct each object from its views file (config: CLI > env > sgpose.toml > preset)."""
    cfg = resolve_checked("reconstruct", make_preset(preset), cli_values, workspace)
    obj_ids = resolve_objs(objs, workspace_obj_names(workspace))
    if views_file is not None and len(obj_ids) > 1:
        raise UsageError("--views names one object's views file; give one --obj")

    def make_unit(obj_id: int) -> Unit:
        vf = views_file or views_path(workspace, obj_id)
        out = splat_dir(workspace, obj_id)
        name = obj_unit(obj_id)

        def run() -> dict:
            doc = load_views(vf)
            res = reconstruct(doc, out, cfg, lambda rec: progress(
                f"reconstruct {name}", rec["it"], cfg.iterations,
                f"loss {rec['loss']:.4f} psnr {rec.get('psnr', float('nan')):.1f} "
                f"surfels {rec['surfels']}"))
            return summary(score(res, eval_model) if eval_model is not None else res.metrics)

        return Unit(name=name, params={**dataclasses.asdict(cfg), "views": str(vf),
                                       "eval_model": str(eval_model)},
                    inputs=[vf], outputs=[out / "point_cloud.ply", out / "metrics.json"],
                    run=run, seed=cfg.seed)

    eng = StepEngine(workspace, "reconstruct", force=flags.force, dry_run=flags.dry_run,
                     checksum=flags.checksum)
    if flags.force and not flags.dry_run:   # a forced run starts over instead of resuming
        for o in obj_ids:
            ckpt_path(splat_dir(workspace, o)).unlink(missing_ok=True)
    results = eng.run([make_unit(o) for o in obj_ids])
    if not flags.dry_run:
        save_run_config(workspace, "reconstruct", cfg)
    return StepRun(results, {"splats": [str(splat_dir(workspace, o)) for o in obj_ids]})
